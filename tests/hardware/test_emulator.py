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
from tcawrist.hardware.emulator import (
    THERM,
    TWIN_THERM,
    EmulatorConfig,
    EmulatorProcess,
    ThermalBound,
    therm_args,
)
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

    # a firmware built for the twin (the default worst cases cut 5 W after 6.2 s)
    with EmulatorProcess("--speed", "10", *therm_args(TWIN_THERM)) as emu, \
            RigLink(emu.path) as link:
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


def _config_h() -> dict[str, float]:
    """The THERM_* defaults of firmware/src/config.h."""
    import re

    text = (Path(__file__).resolve().parents[2] / "firmware" / "src" / "config.h").read_text()
    return {m.group(1): float(m.group(2))
            for m in re.finditer(r"#define (THERM_\w+) (\d+)u?\b", text)}


def test_thermal_bound_uses_the_firmware_worst_cases() -> None:
    h = _config_h()
    assert THERM["lambda_min_W_per_K"] == h["THERM_LAMBDA_MIN_UW_PER_K"] * 1e-6
    assert THERM["c_min_J_per_K"] == h["THERM_C_MIN_MJ_PER_K"] * 1e-3
    assert THERM["c_max_J_per_K"] == h["THERM_C_MAX_MJ_PER_K"] * 1e-3
    assert THERM["v_max_V"] == h["THERM_V_MAX_MV"] * 1e-3
    assert THERM["r_min_ohm"] == h["THERM_R_MIN_MOHM"] * 1e-3
    for key, name in (("t_amb_max_C", "T_AMB_MAX_C"), ("t_max_C", "T_MAX_C"),
                      ("margin_K", "MARGIN_K"), ("hyst_K", "HYST_K")):
        assert THERM[key] == h[f"THERM_{name}"], key
    assert THERM["step_s"] == h["THERM_STEP_MS"] * 1e-3
    # full duty (the 80 % cap, OCR 800): cut after 5.27 s (docs/hardware.md), stepped
    b = ThermalBound(12)
    assert b.cut_time_s(52428) == pytest.approx(5.27, abs=0.005)
    steps = 0
    while not b.step([52428] + [0] * 11):
        steps += 1
    assert (steps + 1) * 0.01 == pytest.approx(b.cut_time_s(52428), abs=0.011)
    assert b.held == 1 and b.temperature_C(0) >= 140.0
    # below 21 % duty the bound never reaches the cut; released 20 K below it
    assert math.isinf(b.cut_time_s(int(0.2 * 65535)))
    while b.held:
        b.step([0] * 12)
    assert b.temperature_C(0) < 120.0
    with pytest.raises(ValueError, match="unknown key"):
        EmulatorConfig(therm=(("lambda", 1.0),))


def test_device_thermal_limit_cuts_at_full_duty_and_survives_a_dtr_reset() -> None:
    """The host heartbeats with 80 % on channel 0: the emulated firmware cuts it after
    5.27 s of device time (THERMAL_LIMIT), refuses power for it, and keeps the cut across
    the DTR reset of the next open."""
    with EmulatorProcess("--speed", "4") as emu:
        raw = Raw(emu.path)
        raw.hello()
        raw.send(proto.SetPowers(duties=(52428,)))
        on = raw.until(lambda m: tel(m) and m.duties[0] == 52428)
        end = time.monotonic() + 5.0
        cut = None
        while cut is None and time.monotonic() < end:
            raw.send(proto.Heartbeat())
            for m in raw.pump(0.02):
                if tel(m) and m.faults & proto.FaultFlag.THERMAL_LIMIT:
                    cut = m
                    break
        assert cut is not None, "no THERMAL_LIMIT"
        assert cut.duties[0] == 0
        assert not cut.faults & proto.FaultFlag.WATCHDOG_TRIPPED
        assert (cut.time_ms - on.time_ms) / 1e3 == pytest.approx(5.27, abs=0.05)
        raw.send(proto.ClearFaults())
        raw.until(lambda m: isinstance(m, proto.Ack))
        raw.send(proto.SetPowers(duties=(30000, 1000)))
        again = raw.until(lambda m: tel(m) and m.duties[1] == 1000)
        assert again.duties[0] == 0 and again.faults & proto.FaultFlag.THERMAL_LIMIT
        raw.ser.close()
        time.sleep(0.1)
        raw = Raw(emu.path)  # DTR reset: the bound is kept (.noinit), so is the cut
        raw.hello()
        after = raw.until(tel)
        assert after.faults & proto.FaultFlag.THERMAL_LIMIT
        raw.ser.close()
