"""RigLink against the emulator over real pseudo-terminals: handshake, powers, errors."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import pytest

from tcawrist.hardware import protocol as proto
from tcawrist.hardware.emulator import EmulatorProcess
from tcawrist.hardware.link import (
    FirmwareMismatchError,
    HandshakeTimeoutError,
    LinkConfig,
    LinkLostError,
    N100Reader,
    PortBusyError,
    PortNotFoundError,
    RigLink,
)

P_MAX = 12.0**2 / 20.0  # W, paper/twin: 7.2 W per channel


def trace(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def wait_for(pred, timeout: float = 2.0, step: float = 0.005):  # noqa: ANN001, ANN201
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        time.sleep(step)
    return pred()


def fresh_telemetry(link: RigLink, after: float, timeout: float = 1.0) -> proto.Telemetry:
    def get():  # noqa: ANN202
        tel, t = link.latest()
        return tel if tel is not None and t > after else None

    tel = wait_for(get, timeout)
    assert tel is not None, "no telemetry"
    return tel


def test_handshake_waits_for_boot_reply_after_dtr_reset(tmp_path: Path) -> None:
    tr = tmp_path / "t.jsonl"
    with EmulatorProcess("--speed", "2", "--trace", tr) as emu:
        link = RigLink(emu.path)
        t0 = time.monotonic()
        with link:
            hello = link.hello
            assert hello is not None
            assert hello.protocol_version == proto.PROTOCOL_VERSION
            assert hello.n_channels == 12 and hello.max_duty == 52428
            assert hello.cmd_timeout_ms == 500 and hello.telemetry_period_ms == 10
            assert hello.reset_cause == proto.ResetCause.EXTERNAL  # the DTR reset
            assert time.monotonic() - t0 < 1.5
            tel = fresh_telemetry(link, time.monotonic())
            assert len(tel.duties) == 12
            assert link.cap_duty == 52428
    rx = [e.get("rx") for e in trace(tr) if "rx" in e]
    # the boot reply came unasked: the host never sent HELLO, then cleared faults and set caps
    assert rx[:2] == ["CLEAR_FAULTS", "SET_CAPS"]
    assert "HELLO" not in rx
    caps = next(e for e in trace(tr) if e.get("rx") == "SET_CAPS")["req"]
    assert caps == [52428, 52428, 52428] + [0] * 9
    assert rx[-1] == "STOP"


def test_handshake_sends_hello_when_board_does_not_reset(tmp_path: Path) -> None:
    tr = tmp_path / "t.jsonl"
    with EmulatorProcess("--no-dtr-reset", "--trace", tr) as emu:
        t0 = time.monotonic()
        with RigLink(emu.path) as link:
            # telemetry shows the application runs: HELLO at once, not after the 3 s wait
            assert time.monotonic() - t0 < 1.0
            assert link.hello is not None
            assert link.hello.reset_cause == proto.ResetCause.POWER_ON
    rx = [e["rx"] for e in trace(tr) if "rx" in e]
    assert rx[0] == "HELLO"


@pytest.fixture(scope="module")
def shared_emu():  # noqa: ANN201
    """One emulator for the tests that need no special configuration (each connection
    reboots it, like the Mega's DTR reset)."""
    with EmulatorProcess("--speed", "2") as emu:
        yield emu


def test_set_powers_converts_watts_to_capped_duty(shared_emu: EmulatorProcess) -> None:
    with RigLink(shared_emu.path) as link:
        cmd = link.set_powers([1.0, 2.5, 7.0])
        expected = [round(1.0 / P_MAX * 65535), round(2.5 / P_MAX * 65535), 52428]
        np.testing.assert_allclose(cmd, [1.0, 2.5, 0.8 * P_MAX], atol=1e-4)
        tel = fresh_telemetry(link, time.monotonic() + 0.02)
        assert list(tel.duties[:3]) == expected
        assert tel.duties[3:] == (0,) * 9
        assert not tel.faults & proto.FaultFlag.DUTY_CAPPED  # the host capped, not the device
        link.set_powers([float("nan"), -3.0, 0.5])
        tel = fresh_telemetry(link, time.monotonic() + 0.02)
        assert list(tel.duties[:3]) == [0, 0, round(0.5 / P_MAX * 65535)]


def test_host_duty_cap_and_channel_map(shared_emu: EmulatorProcess) -> None:
    cfg = LinkConfig(channels=(3, 7, 11), duty_cap=0.5)
    with RigLink(shared_emu.path, cfg) as link:
        assert link.cap_duty == round(0.5 * 65535)
        np.testing.assert_allclose(link.max_power_W, 0.5 * P_MAX, rtol=1e-4)
        link.set_powers([7.0, 1.0, 0.0])
        tel = fresh_telemetry(link, time.monotonic() + 0.02)
        d = tel.duties
        assert d[3] == round(0.5 * 65535) and d[7] == round(1.0 / P_MAX * 65535)
        assert d[11] == 0 and sum(d) == d[3] + d[7]
        # the device caps unused channels at 0 (SET_CAPS at the handshake)
        link.set_duties([40000] * 12)
        tel = fresh_telemetry(link, time.monotonic() + 0.02)
        assert tel.duties[0] == 0 and tel.duties[3] == round(0.5 * 65535)
        assert tel.faults & proto.FaultFlag.DUTY_CAPPED


def test_exit_commands_zero_and_stop_even_after_an_exception(tmp_path: Path) -> None:
    tr = tmp_path / "t.jsonl"
    with EmulatorProcess("--speed", "2", "--trace", tr) as emu:
        with pytest.raises(ZeroDivisionError), RigLink(emu.path) as link:
            link.set_powers([3.0, 3.0, 3.0])
            time.sleep(0.05)
            _ = 1 / 0
        time.sleep(0.1)
    events = [e for e in trace(tr) if "rx" in e]
    assert events[-2]["rx"] == "SET_POWERS" and events[-2]["duties"] == [0] * 12
    assert events[-1]["rx"] == "STOP" and events[-1]["duties"] == [0] * 12
    assert any(e.get("req") == [round(3.0 / P_MAX * 65535)] * 3 for e in events)


def test_wrong_port_is_a_clear_error() -> None:
    with pytest.raises(PortNotFoundError, match=r"/dev/ttyNOPE9: no such device"):
        RigLink("/dev/ttyNOPE9").open()


def test_busy_port_is_a_clear_error(shared_emu: EmulatorProcess) -> None:
    with RigLink(shared_emu.path) as link:
        assert link.is_open
        with pytest.raises(PortBusyError, match="busy: another process has it open"):
            RigLink(shared_emu.path).open()


def test_wrong_protocol_version_is_a_clear_error() -> None:
    with EmulatorProcess("--protocol-version", "2") as emu:
        with pytest.raises(FirmwareMismatchError,
                           match=r"speaks protocol version 2, this host speaks version 1"):
            RigLink(emu.path).open()


def test_silent_device_times_out_with_a_clear_error() -> None:
    cfg = LinkConfig(boot_wait_s=0.3, hello_timeout_s=0.5)
    with EmulatorProcess("--silent") as emu:
        t0 = time.monotonic()
        with pytest.raises(HandshakeTimeoutError, match="no HELLO_REPLY within .* received "
                           "nothing at all"):
            RigLink(emu.path, cfg).open()
        assert 0.75 < time.monotonic() - t0 < 1.5


def test_garbage_at_the_wrong_baud_is_named(tmp_path: Path) -> None:
    # corrupting every byte makes every frame invalid, like a wrong baud rate
    cfg = LinkConfig(boot_wait_s=0.3, hello_timeout_s=0.4)
    with EmulatorProcess("--corrupt", "0.9") as emu:
        with pytest.raises(HandshakeTimeoutError, match="bytes but no valid frame"):
            RigLink(emu.path, cfg).open()


def test_dropped_frames_are_counted_from_sequence_gaps() -> None:
    with EmulatorProcess("--speed", "10", "--drop", "0.1", "--seed", "3") as emu:
        with RigLink(emu.path) as link:
            wait_for(lambda: link.stats.telemetry > 1000, timeout=5.0)
            s = link.stats
            frac = s.frames_lost / (s.frames_lost + s.telemetry + 3)
            assert 0.07 < frac < 0.13, s


def test_reconnect_gives_up_when_the_device_stays_away() -> None:
    with EmulatorProcess("--speed", "2", "--die-after", "0.8") as emu:
        link = RigLink(emu.path)
        link.open()
        assert wait_for(lambda: link.lost, timeout=3.0)
        t0 = time.monotonic()
        with pytest.raises(LinkLostError, match="did not come back within 0.5 s"):
            link.reconnect(timeout_s=0.5)
        assert time.monotonic() - t0 < 1.5
        assert link.shutdown() is False  # nothing to talk to; never raises


def test_n100_reader_on_its_own_port() -> None:
    with EmulatorProcess("--speed", "2", "--imu-pty", "--heading-deg", "30") as emu:
        assert emu.imu_path is not None
        with RigLink(emu.path) as link:
            imu = N100Reader(emu.imu_path, 115200)
            imu.open()
            try:
                ahrs, t = imu.latest()
                q = np.asarray(ahrs.quaternion)
                # straight plate, base heading 30 deg: a pure yaw of 30 deg
                assert math.degrees(2 * math.atan2(q[3], q[0])) == pytest.approx(30, abs=0.1)
                assert math.degrees(ahrs.heading) == pytest.approx(30, abs=0.1)
                n0 = imu.parser.frames_ok
                time.sleep(0.5)
                assert 60 < imu.parser.frames_ok - n0 < 140  # 100 Hz x 2 (speed) x 0.5 s
                tel = fresh_telemetry(link, time.monotonic())
                assert tel.imu_age_ms == 0xFFFF and tel.faults & proto.FaultFlag.IMU_STALE
            finally:
                imu.close()


def test_n100_reader_errors() -> None:
    with pytest.raises(PortNotFoundError, match="IMU port /dev/ttyNOPE8: no such device"):
        N100Reader("/dev/ttyNOPE8").open()
    with EmulatorProcess("--silent") as emu:  # a port that sends no FDILink frames
        with pytest.raises(HandshakeTimeoutError, match="no valid N100 AHRS frame"):
            N100Reader(emu.path).open(first_frame_timeout_s=0.3)


def test_a_loopback_port_is_named_as_such() -> None:
    """A port that sends back what it gets (TX wired to RX) is not 'a device that sends
    telemetry': the handshake error says loopback."""
    import os
    import threading

    from tcawrist.hardware.link import HandshakeTimeoutError, LinkConfig

    master, slave = os.openpty()
    path = os.ttyname(slave)
    stop = threading.Event()

    def echo() -> None:
        while not stop.is_set():
            try:
                data = os.read(master, 4096)
            except OSError:
                time.sleep(0.01)
                continue
            os.write(master, data)

    th = threading.Thread(target=echo, daemon=True)
    th.start()
    try:
        cfg = LinkConfig(boot_wait_s=0.1, hello_timeout_s=0.5, exclusive=False)
        with pytest.raises(HandshakeTimeoutError, match="loopback") as exc:
            RigLink(path, cfg).open()
        assert "sends telemetry" not in str(exc.value)
    finally:
        stop.set()
        os.close(slave)
        os.close(master)
