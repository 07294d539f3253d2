"""The emulator behaves like the firmware (docs/protocol.md) and drives the digital twin."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
import serial

from tcawrist.hardware import protocol as proto
from tcawrist.hardware.emulator import EmulatorConfig, EmulatorProcess
from tcawrist.hardware.link import RigLink
from tcawrist.hardware.orientation import Calibration, quat_from_axis_angle, quat_mul

P_MAX = 7.2


class Raw:
    """A bare protocol session on a port (no RigLink), reading every frame."""

    def __init__(self, path: str) -> None:
        self.ser = serial.Serial(path, 250000, timeout=0.01)
        self.dec = proto.Decoder()
        self.seq = 0
        self.frames: list[tuple[float, proto.Message]] = []

    def send(self, msg: proto.Message | bytes) -> None:
        if isinstance(msg, bytes):
            self.ser.write(msg)
            return
        self.ser.write(proto.encode(type(msg)(**{**msg.__dict__, "seq": self.seq})))
        self.seq = (self.seq + 1) & 0xFF

    def pump(self, seconds: float) -> list[proto.Message]:
        end, out = time.monotonic() + seconds, []
        while time.monotonic() < end:
            for m in self.dec.feed(self.ser.read(4096)):
                self.frames.append((time.monotonic(), m))
                out.append(m)
        return out

    def hello(self) -> proto.HelloReply:
        """The boot reply, or (if the emulator missed a quick close/reopen) a HELLO's."""
        try:
            return self.until(lambda m: isinstance(m, proto.HelloReply), timeout=0.6)
        except AssertionError:
            self.send(proto.Hello())
            return self.until(lambda m: isinstance(m, proto.HelloReply))

    def until(self, pred, timeout: float = 2.0) -> proto.Message:  # noqa: ANN001
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for m in self.pump(0.01):
                if pred(m):
                    return m
        raise AssertionError("expected frame did not arrive")


def tel(m: proto.Message) -> bool:
    return isinstance(m, proto.Telemetry)


@pytest.fixture(scope="module")
def emu():  # noqa: ANN201
    with EmulatorProcess("--speed", "1") as e:
        yield e


def test_boot_reply_after_open_then_telemetry_every_10_ms(emu: EmulatorProcess) -> None:
    raw = Raw(emu.path)
    first = raw.until(lambda m: isinstance(m, proto.HelloReply))
    assert first.reset_cause == proto.ResetCause.EXTERNAL and first.n_channels == 12
    msgs = [m for m in raw.pump(0.5) if tel(m)]
    assert 40 <= len(msgs) <= 55
    dt = np.diff([m.time_ms for m in msgs])
    assert set(dt.tolist()) <= {10, 20}  # 10 ms (20 only if a frame got lost)
    assert np.median(dt) == 10
    assert all(m.duties == (0,) * 12 and m.imu_age_ms <= 10 for m in msgs)
    raw.ser.close()


def test_command_watchdog_zeroes_duty_after_500_ms(emu: EmulatorProcess) -> None:
    raw = Raw(emu.path)
    raw.hello()
    raw.send(proto.SetPowers(duties=(20000, 0, 30000)))
    on = raw.until(lambda m: tel(m) and m.duties[0] == 20000)
    t_on = on.time_ms
    off = raw.until(lambda m: tel(m) and m.duties[0] == 0, timeout=1.5)
    # between 500 ms and 500 ms + one telemetry period after the command
    assert 490 <= off.time_ms - t_on <= 520, off.time_ms - t_on
    assert off.faults & proto.FaultFlag.WATCHDOG_TRIPPED
    # a heartbeat keeps it alive beyond 500 ms
    raw.send(proto.ClearFaults())
    raw.send(proto.SetPowers(duties=(1000,)))
    raw.until(lambda m: tel(m) and m.duties[0] == 1000)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 0.9:
        raw.send(proto.Heartbeat())
        raw.pump(0.2)
    last = raw.until(tel)
    assert last.duties[0] == 1000 and not last.faults & proto.FaultFlag.WATCHDOG_TRIPPED
    raw.send(proto.Stop())
    ack = raw.until(lambda m: isinstance(m, proto.Ack))
    assert ack.acked_type == proto.MsgType.STOP
    assert raw.until(tel).duties == (0,) * 12
    raw.ser.close()


def test_rejected_frames_nak_and_zero_outputs(emu: EmulatorProcess) -> None:
    raw = Raw(emu.path)
    raw.hello()
    raw.send(proto.SetPowers(duties=(5000, 5000)))
    raw.until(lambda m: tel(m) and m.duties[1] == 5000)
    frame = bytearray(proto.encode(proto.SetPowers(duties=(9000,), seq=77)))
    frame[3] ^= 0x10  # bit error
    raw.send(bytes(frame))
    nak = raw.until(lambda m: isinstance(m, proto.Nak))
    assert nak.code in (proto.NakCode.BAD_CRC, proto.NakCode.BAD_FRAMING,
                        proto.NakCode.BAD_LENGTH)
    t = raw.until(lambda m: tel(m) and m.rx_rejected >= 1)
    assert t.duties == (0,) * 12 and t.faults & proto.FaultFlag.PROTOCOL_ERROR
    raw.send(proto.encode(proto.Heartbeat(seq=1), version=3))  # wrong version
    nak = raw.until(lambda m: isinstance(m, proto.Nak))
    assert nak.code == proto.NakCode.BAD_VERSION
    raw.send(proto.SetPowers(duties=(1,) * 13))  # too many channels
    nak = raw.until(lambda m: isinstance(m, proto.Nak))
    assert nak.code == proto.NakCode.BAD_CHANNEL_COUNT
    raw.send(proto.ClearFaults())
    raw.until(lambda m: isinstance(m, proto.Ack))
    assert not raw.until(tel).faults & proto.FaultFlag.PROTOCOL_ERROR
    raw.ser.close()


def test_caps_clamp_and_hello_zeroes(emu: EmulatorProcess) -> None:
    raw = Raw(emu.path)
    raw.hello()
    raw.send(proto.SetCaps(duties=(60000, 10000)))
    raw.until(lambda m: isinstance(m, proto.Ack))
    raw.send(proto.SetPowers(duties=(65535, 65535, 65535)))
    t = raw.until(lambda m: tel(m) and m.duties[0] > 0)
    assert t.duties[:3] == (52428, 10000, 52428)  # hard cap 80 %, set cap, hard cap
    assert t.faults & proto.FaultFlag.DUTY_CAPPED
    raw.send(proto.Hello())
    rep = raw.until(lambda m: isinstance(m, proto.HelloReply))
    assert rep.max_duty == 52428
    assert raw.until(tel).duties == (0,) * 12
    raw.ser.close()


def test_twin_behind_the_protocol_matches_the_simulation() -> None:
    """5 W on TCA 1 for 10 s (emulated at 10x): the same bend as SimulatedPlant."""
    from tcawrist.model import WristModel
    from tcawrist.params import load
    from tcawrist.sim import SimulatedPlant

    with EmulatorProcess("--speed", "10") as emu, RigLink(emu.path) as link:
        link.set_powers([5.0, 0.0, 0.0])
        t_end = time.monotonic() + 2.0
        while (tel0 := link.latest()[0]).duties[0] == 0 and time.monotonic() < t_end:
            time.sleep(0.002)
        assert tel0.duties[0] > 0
        t_start = tel0.time_ms
        while True:  # keep the watchdog fed for 10 s of device time
            link.set_powers([5.0, 0.0, 0.0])
            time.sleep(0.01)
            tel_, _ = link.latest()
            if tel_.time_ms - t_start >= 10000:
                break
        n_ticks = (tel_.time_ms - t_start) // 10
        th, ph = Calibration().pose(tel_.quaternion)
    sim = SimulatedPlant(WristModel(load("twin")), dt=0.01, method="rk4")
    sim.reset()
    duty = round(5.0 / P_MAX * 65535)
    for _ in range(n_ticks + 30):  # + the zero-power time before the command (~0.3 s)
        pose = sim.step(np.array([duty / 65535 * P_MAX, 0, 0]))
    # the same bend, within the few ticks of uncertainty of the start (thermal tau = 35 s)
    assert math.degrees(th) == pytest.approx(math.degrees(pose[0]), rel=0.03)
    assert math.degrees(ph) == pytest.approx(math.degrees(pose[1]), abs=3.0)
    assert 60 < math.degrees(ph) < 120  # heating TCA 1 bends toward phi = 90 deg
    assert math.degrees(th) > 1.5


def test_quaternion_carries_base_heading_and_mounting(tmp_path: Path) -> None:
    with EmulatorProcess("--heading-deg", "75", "--base-tilt-deg", "3", "--mount-yaw-deg",
                         "40", "--settle", "2") as emu, RigLink(emu.path) as link:
        time.sleep(0.05)
        q = np.asarray(link.latest()[0].quaternion)
    q_base = quat_mul(quat_from_axis_angle((0, 0, 1), math.radians(75)),
                      quat_from_axis_angle((1, 0, 0), math.radians(3)))
    cal = Calibration.with_mount_yaw(quat_mul(q_base, quat_from_axis_angle(
        (0, 0, 1), math.radians(40))), 40.0)
    th, _ = cal.pose(q)
    # the settled twin hangs slightly off straight at zero power (< 2 deg)
    assert 0.0 < math.degrees(th) < 2.0
    assert abs(np.linalg.norm(q) - 1) < 1e-6


def test_die_after_ends_the_process_and_removes_the_pty(tmp_path: Path) -> None:
    tr = tmp_path / "t.jsonl"
    with EmulatorProcess("--speed", "4", "--die-after", "2", "--trace", tr) as emu:
        t0 = time.monotonic()
        emu.proc.wait(5)
        assert 0.4 < time.monotonic() - t0 < 1.5
        assert emu.proc.returncode == 0
    events = [json.loads(x) for x in tr.read_text().splitlines()]
    assert events[-2]["event"] == "die" and events[-1]["event"] == "exit"
    assert events[-2]["t"] == pytest.approx(2.0, abs=0.05)


def test_config_rejects_bad_values() -> None:
    with pytest.raises(ValueError, match="speed"):
        EmulatorConfig(speed=0)
    with pytest.raises(ValueError, match="drop_fraction"):
        EmulatorConfig(drop_fraction=1.5)
    with pytest.raises(ValueError, match="channels"):
        EmulatorConfig(channels=(0, 0, 1))
