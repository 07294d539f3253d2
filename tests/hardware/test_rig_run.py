"""Closed loop over the serial link against the emulated rig, with injected faults.

The emulator runs 4x faster than real time (``--speed 4``; ``RigPlant(time_scale=4)``), so
30 s of rig time take 7.5 s. The reference is the simulation of the same controller on the
same twin (``run_closed_loop`` with ``SimulatedPlant(twin)``, powers capped at 80 % like
the firmware): over the link the tracking error must stay within 0.1° (RMSE of theta and
of the top-view distance) of it.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tcawrist.control.loop import run_closed_loop
from tcawrist.control.references import make_reference
from tcawrist.hardware.emulator import TWIN_THERM, EmulatorProcess, therm_args
from tcawrist.hardware.link import RigLink
from tcawrist.hardware.orientation import Calibration
from tcawrist.hardware.rig import RigPlant, TimingStats, timing_stats
from tcawrist.hardware.runlog import RIG_COLUMNS, RunLog
from tcawrist.model import WristModel
from tcawrist.params import load
from tcawrist.sim import SimulatedPlant, read_log

SPEED = 4.0
#: The timing claims (deadline misses, p99 of the controller's period) are judged only on a
#: machine whose own scheduling is this good: p99 overshoot of a 5 ms sleep (s).
HOST_JITTER_LIMIT_S = 0.004


def host_sleep_jitter(n: int = 200, sleep_s: float = 0.005) -> float:
    """p99 of how late ``time.sleep(sleep_s)`` wakes up on this machine now (s): what the
    host's scheduler adds to any real-time loop, whatever the loop does."""
    late = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        time.sleep(sleep_s)
        late[i] = time.perf_counter() - t0 - sleep_s
    return float(np.quantile(late, 0.99))


def judge_timing_here() -> None:
    """Skip the rest of a test (its timing claims) where the host itself is the jitter."""
    jitter = host_sleep_jitter()
    if jitter > HOST_JITTER_LIMIT_S:
        pytest.skip(f"timing not judged: this machine's own 5 ms sleep overshoots by "
                    f"{jitter * 1e3:.1f} ms (p99) > {HOST_JITTER_LIMIT_S * 1e3:g} ms")
#: Pose-age limit of the comparison runs (device s): generous, so that a loaded test
#: machine descheduling the emulator for a few tens of ms does not end a run.
STALE_S = 0.5
DT = 0.1
CAP_W = 0.8 * 7.2
MARGIN_DEG = 0.1
#: The emulated firmware built with the twin's worst cases: the runs compared with a
#: simulation of the twin (which has no device thermal limit) are not cut.
TWIN = therm_args(TWIN_THERM)


@dataclass
class RigOutcome:
    """A rig run through the one loop, with the rig plant's statistics."""

    result: Any
    timing: TimingStats
    link: dict
    events: list

    @property
    def stop_reason(self) -> str:
        return self.result.stop_reason

    @property
    def completed(self) -> bool:
        return self.result.completed


class _Observer:
    def __init__(self, fn) -> None:  # noqa: ANN001
        self.fn = fn

    def on_period(self, row: dict) -> None:
        self.fn(row)


def run_rig(controller, plant: RigPlant, ref, duration: float, *, log=None,  # noqa: ANN001
            on_period=None, memory=None) -> RigOutcome:  # noqa: ANN001
    """The rig's closed loop: the one loop with the run log and a callback as observers."""
    obs = [o for o in (log, _Observer(on_period) if on_period else None) if o is not None]
    res = run_closed_loop(controller, plant, ref, duration, observers=obs, memory=memory)
    d = res.diagnostics
    return RigOutcome(res, plant.timing(), d["link"], d["rig_events"])


@pytest.fixture(autouse=True)
def _thermal_memory_in_tmp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``rig run`` remembers TCA temperatures per port: keep that out of the user's cache."""
    import tcawrist.cli.rig as rig_cli

    monkeypatch.setattr(rig_cli, "_memory_path", lambda port: tmp_path / "thermal.json")


def _pid():  # noqa: ANN202
    from tcawrist.control.pid import PidController

    return PidController(WristModel(load("paper")), dt=DT)


@pytest.fixture(scope="module")
def sim_metrics() -> dict[float, dict[str, float]]:
    """Pure simulation of the same loop: metrics for 30 s and 10 s runs."""
    from tcawrist.control.loop import run_closed_loop

    out = {}
    for dur in (30.0, 10.0):
        plant = SimulatedPlant(WristModel(load("twin")), dt=DT, method="rk4", max_power_W=CAP_W)
        res = run_closed_loop(_pid(), plant, make_reference("circle"), dur)
        out[dur] = res.metrics.to_dict(degrees=True)
    return out


def trace(path: Path) -> list[dict]:
    return [json.loads(x) for x in path.read_text().splitlines() if x.strip()]


def last_applied(tr: Path) -> list[int]:
    """Duties the device held last (after the last host frame or watchdog event)."""
    ev = [e for e in trace(tr) if "duties" in e and e.get("event") != "exit"]
    return ev[-1]["duties"]


def rig_run(tmp_path: Path, duration: float, *emu_args: str, reconnect_s: float = 3.0,
            port: str | None = None, on_period=None,  # noqa: ANN001
            stale_s: float = STALE_S) -> tuple[RigOutcome, Path, Path]:
    tr = tmp_path / "trace.jsonl"
    log_path = tmp_path / "run.csv"
    with EmulatorProcess("--speed", str(SPEED), "--trace", tr, *TWIN, *emu_args) as emu:
        with RigLink(port or emu.path) as link:
            plant = RigPlant(link, Calibration(), DT, time_scale=SPEED, reconnect_s=reconnect_s,
                             stale_s=stale_s, device_bound=TWIN_THERM)
            with RunLog(log_path, meta={"test": True}) as log:
                res = run_rig(_pid(), plant, make_reference("circle"), duration, log=log,
                              on_period=on_period)
    return res, log_path, tr


def final_zero_time(tr: Path) -> float:
    """Emulated time of the run's final zero SET_POWERS (before STOP)."""
    rx = [e for e in trace(tr) if "rx" in e]
    assert rx[-1]["rx"] == "STOP" and rx[-2]["rx"] == "SET_POWERS"
    assert rx[-2]["duties"] == [0] * 12
    return rx[-2]["t"]


def check_log(log_path: Path, res: RigOutcome) -> np.ndarray:
    """The log is readable, has one row per period plus the final zero-power row."""
    header = log_path.read_text().splitlines()[0].split(",")
    assert tuple(header) == RIG_COLUMNS
    lg = read_log(log_path)
    assert lg.meta["pose_source"] == "measured"  # a rig log has no true state
    assert np.all(np.isnan(lg.temperatures))  # the guard's estimate is not a measurement
    n = len(res.result.t)
    assert len(lg.t) == n
    np.testing.assert_allclose(lg.t, res.result.t, atol=1e-9)
    np.testing.assert_allclose(lg.u[-1], 0.0)  # last commanded power: zero
    np.testing.assert_allclose(lg.u, res.result.u, atol=1e-8)
    meta = json.loads(log_path.with_name("run.meta.json").read_text())
    assert meta["stop_reason"] == res.stop_reason and meta["rows"] == n
    return lg.t


@pytest.mark.slow
def test_closed_loop_over_the_link_matches_the_simulation(tmp_path: Path,
                                                          sim_metrics: dict) -> None:
    res, log_path, tr = rig_run(tmp_path, 30.0)
    assert res.completed, res.stop_reason
    # the emulator kept emulated time (else the comparison would be meaningless)
    assert res.timing.device_clock_ratio == pytest.approx(1.0, abs=0.03), \
        "the emulator could not keep emulated time (machine overloaded)"
    t = check_log(log_path, res)
    assert 29.8 < t[-2] <= 30.0
    m = res.result.metrics.to_dict(degrees=True)
    ref = sim_metrics[30.0]
    for key in ("theta_rmse_deg", "topview_rmse_deg"):
        assert abs(m[key] - ref[key]) < MARGIN_DEG, (key, m[key], ref[key])
    assert m["topview_rmse_deg"] < 1.0
    assert res.link["frames_lost"] == 0 and res.link["naks"] == 0
    assert last_applied(tr) == [0] * 12
    assert [e for e in trace(tr) if "rx" in e][-1]["rx"] == "STOP"
    # on an idle machine 0 misses and p99 jitter < 1 ms; allow a loaded test machine some
    judge_timing_here()
    assert res.timing.deadline_misses <= 6
    assert res.timing.n >= 294 and res.timing.p50_s < 0.1 * DT / SPEED


@pytest.mark.slow
def test_drop_10_percent_of_frames(tmp_path: Path, sim_metrics: dict) -> None:
    res, log_path, tr = rig_run(tmp_path, 10.0, "--drop", "0.1", "--seed", "1")
    assert res.completed, res.stop_reason
    check_log(log_path, res)
    lk = res.link
    frac = lk["frames_lost"] / (lk["frames_lost"] + lk["telemetry"])
    assert 0.065 < frac < 0.135
    m, ref = res.result.metrics.to_dict(degrees=True), sim_metrics[10.0]
    # a lost SET_POWERS holds the previous powers for one more period: small effect
    assert abs(m["topview_rmse_deg"] - ref["topview_rmse_deg"]) < 1.5 * MARGIN_DEG
    assert last_applied(tr) == [0] * 12


@pytest.mark.slow
def test_corrupted_bytes_are_rejected_and_the_loop_recovers(tmp_path: Path,
                                                            sim_metrics: dict) -> None:
    res, log_path, tr = rig_run(tmp_path, 10.0, "--corrupt", "0.002", "--seed", "2")
    assert res.completed, res.stop_reason
    check_log(log_path, res)
    lk = res.link
    assert lk["frames_rejected"] > 20  # telemetry with bit errors, dropped by the host
    assert lk["naks"] >= 1  # the device rejected host frames (and zeroed its outputs)
    rejected_by_device = sum(1 for e in trace(tr) if e.get("rx") == "REJECTED")
    assert rejected_by_device >= lk["naks"] - 2
    m, ref = res.result.metrics.to_dict(degrees=True), sim_metrics[10.0]
    # each rejected command costs one period at zero power; the next one restores it
    assert abs(m["topview_rmse_deg"] - ref["topview_rmse_deg"]) < 3 * MARGIN_DEG
    assert last_applied(tr) == [0] * 12


@pytest.mark.slow
def test_delayed_replies(tmp_path: Path, sim_metrics: dict) -> None:
    res, log_path, tr = rig_run(tmp_path, 10.0, "--delay-ms", "40")
    assert res.completed, res.stop_reason
    check_log(log_path, res)
    m, ref = res.result.metrics.to_dict(degrees=True), sim_metrics[10.0]
    # 40 ms of extra sensing latency against a 60 s circle: within the margin
    assert abs(m["topview_rmse_deg"] - ref["topview_rmse_deg"]) < 1.5 * MARGIN_DEG
    assert last_applied(tr) == [0] * 12


def test_stale_imu_ends_the_run_with_zero_power(tmp_path: Path) -> None:
    res, log_path, tr = rig_run(tmp_path, 10.0, "--imu-stall-after", "4", stale_s=0.1)
    assert not res.completed
    assert "IMU stale" in res.stop_reason
    check_log(log_path, res)
    # in device time: the host's zero command came 100 ms (the limit) plus at most
    # about two periods after the stall
    t_zero = final_zero_time(tr)
    assert 4.1 <= t_zero <= 4.1 + 2.5 * DT, t_zero
    assert last_applied(tr) == [0] * 12
    assert [e for e in trace(tr) if "rx" in e][-1]["rx"] == "STOP"


def test_emulator_killed_mid_run(tmp_path: Path) -> None:
    res, log_path, tr = rig_run(tmp_path, 10.0, "--die-after", "4", reconnect_s=0.5)
    assert not res.completed
    assert "LinkLostError" in res.stop_reason and "did not come back" in res.stop_reason
    t = check_log(log_path, res)
    # complete up to the fault: every period is logged, and every command the device
    # received before it vanished is in the log (the last row's may have been lost)
    received = [e for e in trace(tr) if e.get("rx") == "SET_POWERS"][1:]  # [0]: reset()
    assert len(t) - 1 in (len(received), len(received) + 1)
    last_req = [round(p / 7.2 * 65535) for p in read_log(log_path).u[len(received) - 1]]
    assert received[-1]["req"][:3] == last_req
    assert np.allclose(np.diff(t[:-1]), DT) or res.timing.deadline_misses > 0
    # the device vanished while powered; the firmware watchdog would zero it in 500 ms
    assert [e.get("event") for e in trace(tr)][-2:] == ["die", "exit"]


def test_unplug_and_replug_reconnects_and_continues(tmp_path: Path) -> None:
    sym = str(tmp_path / "ttyRIG")
    res, log_path, tr = rig_run(tmp_path, 10.0, "--link", sym, "--replug-after", "4",
                                "--replug-downtime", "0.5", reconnect_s=3.0, port=sym)
    assert res.completed, res.stop_reason
    assert res.link["reconnects"] == 1
    assert any("reconnected" in e for e in res.events)
    t = check_log(log_path, res)
    # the periods while unplugged are missing from the log and counted as misses
    assert res.timing.deadline_misses >= 4
    gaps = np.diff(t[:-1])
    # one gap of at least the downtime (a loaded machine may miss a period elsewhere too,
    # each counted below)
    assert gaps.max() >= 0.5 and np.sum(gaps >= 0.5) == 1
    assert np.sum(np.round(gaps / DT) - 1) == res.timing.deadline_misses
    assert last_applied(tr) == [0] * 12
    boots = [e for e in trace(tr) if e.get("event") == "boot"]
    assert len(boots) >= 2


@pytest.mark.slow
def test_mcu_reboot_mid_run_is_rehandshaked(tmp_path: Path) -> None:
    res, log_path, tr = rig_run(tmp_path, 10.0, "--reboot-after", "4", "--boot-delay", "0.2")
    assert res.completed, res.stop_reason
    assert res.link["reboots"] == 1
    assert any("device rebooted" in e for e in res.events)
    check_log(log_path, res)
    ev = trace(tr)
    k = max(i for i, e in enumerate(ev) if e.get("event") == "boot")
    assert ev[k]["reset_cause"] == 8  # WDRF
    after = [e.get("rx") for e in ev[k:] if "rx" in e]
    # faults cleared and caps restored right after the boot announcement, then power again
    assert after[:3].count("CLEAR_FAULTS") == 1 and "SET_CAPS" in after[:4]
    assert any(e.get("rx") == "SET_POWERS" and any(e["duties"]) for e in ev[k:])
    assert last_applied(tr) == [0] * 12


def test_ctrl_c_commands_zero_then_stop(tmp_path: Path) -> None:
    def interrupt(row: dict) -> None:
        if row["t_s"] >= 3.0:
            raise KeyboardInterrupt

    res, log_path, tr = rig_run(tmp_path, 10.0, on_period=interrupt)
    assert res.stop_reason == "interrupted"
    t = check_log(log_path, res)
    assert t[-2] == pytest.approx(3.0, abs=1e-9)
    rx = [e for e in trace(tr) if "rx" in e]
    assert rx[-2]["rx"] == "SET_POWERS" and rx[-2]["duties"] == [0] * 12
    assert rx[-1]["rx"] == "STOP"


def test_timing_stats_quantiles() -> None:
    periods = np.full(100, 0.1)
    periods[::10] += 0.002
    s = timing_stats(periods, np.zeros(100), 0.1, deadline_misses=2)
    assert s.p50_s == pytest.approx(0.0, abs=1e-12)
    assert s.p99_s == pytest.approx(0.002, abs=1e-9) and s.max_s == pytest.approx(0.002)
    assert s.to_dict()["deadline_misses"] == 2


def test_runlog_is_crash_safe(tmp_path: Path) -> None:
    p = tmp_path / "x.csv"
    log = RunLog(p)
    for k in range(5):
        log.write({"t_s": 0.1 * k, "meas_theta_deg": 1.0, "meas_phi_deg": 2.0, "P1_W": 0.5,
                   "P2_W": 0.0, "P3_W": 0.0})
    # simulate a crash in the middle of a line: no close, a partial line appended
    log._fh.write("0.5,1.0,2")
    log._fh.flush()
    r = read_log(p)
    assert len(r.t) == 5 and math.isnan(r.x[0, 2])
    assert r.meta["pose_source"] == "measured"
    with pytest.raises(ValueError, match="unknown column"):
        log.write({"bogus": 1})
    log.close()
    # a second log into the same file never truncates the first
    from tcawrist.hardware.runlog import RunLogExistsError

    before = p.read_bytes()
    with pytest.raises(RunLogExistsError, match="never overwritten"):
        RunLog(p)
    assert p.read_bytes() == before


@pytest.mark.slow
def test_cli_run_and_calibrate_against_the_emulator(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from tcawrist.cli.rig import make_app

    app = make_app()
    runner = CliRunner()
    cal = tmp_path / "calib.toml"
    with EmulatorProcess("--speed", "2", "--mount-yaw-deg", "40", "--heading-deg", "75",
                         "--settle", "3") as emu:
        r = runner.invoke(app, ["calibrate", "--port", emu.path, "--out", str(cal),
                                "--seconds", "1", "--probe-power", "5", "--probe-time", "6",
                                "--speed", "2"])
        assert r.exit_code == 0, r.output
        c = Calibration.load(cal)
        assert c.samples >= 5
        assert c.mount_yaw_deg == pytest.approx(40.0, abs=5.0)
        # a second calibration into the same file is refused before connecting
        before = cal.read_bytes()
        r = runner.invoke(app, ["calibrate", "--port", emu.path, "--out", str(cal),
                                "--seconds", "1", "--speed", "2"])
        assert r.exit_code == 2 and "pass --overwrite" in r.output
        assert cal.read_bytes() == before
    # the probe heated TCA 1 to within seconds of the device's thermal cut (its bound
    # survives the DTR reset of the next open): the run goes on a freshly powered board
    with EmulatorProcess("--speed", "2", "--mount-yaw-deg", "40", "--heading-deg", "75",
                         "--settle", "3") as emu:
        out = tmp_path / "run"
        r = runner.invoke(app, ["run", "--port", emu.path, "--duration", "4", "--speed", "2",
                                "--stale-ms", "500", "--calibration", str(cal), "--out",
                                str(out)])
        assert r.exit_code == 0, r.output
        assert "acknowledged by the device" not in r.output  # said only on an early end
    summary = json.loads((out / "rig_circle_pid_metrics.json").read_text())
    assert summary["stop_reason"] == "completed"
    assert summary["shutdown_acknowledged"] is True
    assert summary["timing"]["periods"] + summary["timing"]["deadline_misses"] == 40, \
        summary["timing"]
    assert (out / "rig_circle_pid_top_view.png").stat().st_size > 1000
    # one row per period run (a loaded machine may skip a few: deadline misses) + the end
    assert len(read_log(out / "rig_circle_pid.csv").t) == summary["timing"]["periods"] + 1


def test_cli_errors_are_messages_not_tracebacks(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from tcawrist.cli.rig import make_app

    runner = CliRunner()
    r = runner.invoke(make_app(), ["run", "--port", "/dev/ttyNOPE3", "--duration", "1",
                                   "--out", str(tmp_path)])
    assert r.exit_code == 1
    assert "no such device" in r.output and "Traceback" not in r.output
    r = runner.invoke(make_app(), ["run", "--port", "x", "--controller", "lqr"])
    assert r.exit_code == 2 and "unknown 'lqr'" in r.output
    bad = tmp_path / "c.toml"
    bad.write_text("nope = 1\n")
    r = runner.invoke(make_app(), ["run", "--port", "x", "--calibration", str(bad)])
    assert r.exit_code == 2 and "missing key 'rest_quaternion'" in r.output


@pytest.mark.slow
def test_closed_loop_in_real_time_30s(tmp_path: Path, sim_metrics: dict) -> None:
    """The same comparison at speed 1 (30 s of wall time)."""
    global SPEED
    old, SPEED = SPEED, 1.0
    try:
        res, log_path, tr = rig_run(tmp_path, 30.0)
    finally:
        SPEED = old
    assert res.completed
    m, ref = res.result.metrics.to_dict(degrees=True), sim_metrics[30.0]
    for key in ("theta_rmse_deg", "topview_rmse_deg"):
        assert abs(m[key] - ref[key]) < MARGIN_DEG
    judge_timing_here()
    assert res.timing.p99_s < 0.005


@pytest.mark.slow
def test_nmpc_over_the_link_matches_the_simulation(tmp_path: Path) -> None:
    from tcawrist.control import nmpc

    def make():  # noqa: ANN202
        return nmpc.NmpcController(WristModel(load("paper")), dt=DT)

    ref = make_reference("circle")
    plant = SimulatedPlant(WristModel(load("twin")), dt=DT, method="rk4", max_power_W=CAP_W)
    sim = run_closed_loop(make(), plant, ref, 15.0).metrics.to_dict(degrees=True)
    tr = tmp_path / "trace.jsonl"
    with EmulatorProcess("--speed", str(SPEED), "--trace", tr, *TWIN) as emu, \
            RigLink(emu.path) as link:
        rp = RigPlant(link, Calibration(), DT, time_scale=SPEED, stale_s=STALE_S,
                      device_bound=TWIN_THERM)
        res = run_rig(make(), rp, ref, 15.0)
    assert res.completed, res.stop_reason
    assert res.timing.device_clock_ratio == pytest.approx(1.0, abs=0.02), \
        "the emulator could not keep emulated time (machine overloaded)"
    m = res.result.metrics.to_dict(degrees=True)
    for key in ("theta_rmse_deg", "topview_rmse_deg"):
        assert abs(m[key] - sim[key]) < MARGIN_DEG, (key, m[key], sim[key])
    # deadline misses depend on machine load: the log must account for every one of them
    assert len(res.result.t) - 1 + res.timing.deadline_misses == 150
    assert last_applied(tr) == [0] * 12


@pytest.mark.slow
def test_imu_on_its_own_port(tmp_path: Path) -> None:
    """``rig run --imu-port``: the N100 read by the host; the firmware's IMU_STALE ignored."""
    from typer.testing import CliRunner

    from tcawrist.cli.rig import make_app

    with EmulatorProcess("--speed", str(SPEED), "--imu-pty", *TWIN) as emu:
        out = tmp_path / "run"
        r = CliRunner().invoke(make_app(), [
            "run", "--port", emu.path, "--imu-port", emu.imu_path, "--duration", "6",
            "--speed", str(SPEED), "--stale-ms", "500", "--out", str(out)])
        assert r.exit_code == 0, r.output
    summary = json.loads((out / "rig_circle_pid_metrics.json").read_text())
    assert summary["stop_reason"] == "completed"
    lg = read_log(out / "rig_circle_pid.csv")
    assert len(lg.t) + summary["timing"]["deadline_misses"] == 61
    # the pose came from the N100 frames: the wrist moved toward the 3 deg circle
    assert 1.0 < math.degrees(lg.theta[-1]) < 5.0
    raw = np.genfromtxt(out / "rig_circle_pid.csv", delimiter=",", names=True)
    assert np.all(raw["faults"][:-1].astype(int) & 0x04)  # firmware: no IMU of its own
    assert np.nanmax(raw["imu_age_s"]) < 0.5


def _rig_cli(*args: str):  # noqa: ANN202
    from typer.testing import CliRunner

    from tcawrist.cli.rig import make_app

    return CliRunner().invoke(make_app(), list(args))


def test_cli_run_limits_are_validated_before_connecting(tmp_path: Path) -> None:
    for extra, msg in [
        (["--stale-ms", "1e9"], "--stale-ms: must be in [1, 2000] ms"),
        (["--stale-ms", "0"], "--stale-ms: must be in [1, 2000] ms"),
        (["--reconnect-s", "1e6"], "--reconnect-s: must be in [0, 60] s"),
        (["--speed", "inf"], "--speed: must be in [0.01, 100]"),
        (["--rate", "1000"], "--rate: must be in [0.5, 200] Hz"),
        (["--imu-baud", "12345"], "--imu-baud: expected one of"),
        (["--duration", "1e9"], "the limit is 1,000,000 periods"),
        (["--duration", "0.01"], "shorter than one period"),
    ]:
        r = _rig_cli("run", "--port", "/dev/ttyNOPE9", "--out", str(tmp_path / "o"), *extra)
        assert r.exit_code == 2, (extra, r.output)
        assert msg in r.output and "Traceback" not in r.output, (extra, r.output)
    assert not (tmp_path / "o").exists()


def test_cli_second_run_into_the_same_folder_keeps_the_first_log(tmp_path: Path) -> None:
    out = tmp_path / "run"
    out.mkdir()
    first = out / "rig_circle_pid.csv"
    first.write_text("t_s,meas_theta_deg\n0,1\n")
    before = first.read_bytes()
    r = _rig_cli("run", "--port", "/dev/ttyNOPE9", "--out", str(out))
    assert r.exit_code == 2 and "never overwritten" in r.output, r.output
    assert first.read_bytes() == before and sorted(p.name for p in out.iterdir()) == [
        first.name]


def test_cli_run_refuses_a_speed_the_device_clock_does_not_run_at(tmp_path: Path) -> None:
    with EmulatorProcess("--speed", "4") as emu:
        r = _rig_cli("run", "--port", emu.path, "--duration", "2", "--speed", "1",
                     "--out", str(tmp_path / "o"))
    assert r.exit_code == 2, r.output
    flat = " ".join(r.output.split())
    assert "--speed 1: the device's clock runs" in flat and "pass --speed 4" in flat, flat
    assert not (tmp_path / "o").exists()


def test_cli_run_stops_on_the_device_thermal_limit(tmp_path: Path) -> None:
    """A model that believes the TCAs cool 10x faster lets the controller hold the cap, and
    the host is told a device bound 10x more tolerant than the firmware's (a misconfigured
    --therm): the emulated firmware's own bound cuts the channel after ~5.3 s and the run
    stops."""
    from tcawrist import params as tp

    cold = tp.load("paper").replace(tca={"conductance_W_per_K": 0.235})
    model = tmp_path / "cold.toml"
    model.write_text(tp.to_toml(cold.replace(name="cold")))
    out = tmp_path / "o"
    with EmulatorProcess("--speed", "5") as emu:
        r = _rig_cli("run", "--port", emu.path, "--duration", "20", "--speed", "5",
                     "--stale-ms", "500", "--model", str(model), "-o", "radius_deg=80",
                     "--therm", "lambda_min_W_per_K=0.1645", "--out", str(out))
    flat = " ".join(r.output.split())
    assert r.exit_code == 1, flat
    assert "warning" in flat and "model 'cold'" in flat  # 80° is out of reach
    assert "DeviceThermalLimitError" in flat and "THERMAL_LIMIT" in flat, flat
    assert "zero power and STOP were commanded and acknowledged by the device" in flat
    log = read_log(out / "rig_circle_pid.csv")
    # cut at 5.27 s of device time from a cold bound (closed form), seen one period later
    assert 4.0 < log.t[-1] < 8.0, log.t[-1]
    assert np.all(log.u[-1] == 0)
    summary = json.loads((out / "rig_circle_pid_metrics.json").read_text())
    assert "DeviceThermalLimitError" in summary["stop_reason"]


def test_cli_run_keeps_below_the_device_cut_when_the_host_tracks_it(tmp_path: Path) -> None:
    """The same cold model with the firmware's own worst cases on the host: the host caps
    the powers before the device must cut, and the run completes."""
    from tcawrist import params as tp

    cold = tp.load("paper").replace(tca={"conductance_W_per_K": 0.235})
    model = tmp_path / "cold.toml"
    model.write_text(tp.to_toml(cold.replace(name="cold")))
    out = tmp_path / "o"
    with EmulatorProcess("--speed", "5") as emu:
        r = _rig_cli("run", "--port", emu.path, "--duration", "12", "--speed", "5",
                     "--stale-ms", "500", "--model", str(model), "-o", "radius_deg=80",
                     "--out", str(out))
    flat = " ".join(r.output.split())
    assert r.exit_code == 0, flat
    summary = json.loads((out / "rig_circle_pid_metrics.json").read_text())
    assert summary["stop_reason"] == "completed"
    assert summary["device_bound_clips"] > 0
    raw = np.genfromtxt(out / "rig_circle_pid.csv", delimiter=",", names=True)
    assert not np.any(raw["faults"].astype(int) & 0x100)  # THERMAL_LIMIT never raised


@pytest.mark.slow
def test_cli_run_says_when_stop_could_not_be_delivered(tmp_path: Path) -> None:
    with EmulatorProcess("--speed", "4", "--die-after", "40", *TWIN) as emu:
        r = _rig_cli("run", "--port", emu.path, "--duration", "80", "--speed", "4",
                     "--stale-ms", "500", "--reconnect-s", "0", "--out", str(tmp_path / "o"))
    flat = " ".join(r.output.split())
    assert r.exit_code == 1, flat
    assert "run ended early" in flat and "could not be delivered" in flat, flat
    assert "acknowledged by the device" not in flat


def test_host_tracks_the_device_bound_so_the_device_never_cuts() -> None:
    """Full power asked for 60 s: the capped powers keep the firmware's bound below its cut."""
    from tcawrist.hardware.therm import THERM, HostBoundLimiter, ThermalBound

    dt, p_full = 0.1, 7.2
    host = HostBoundLimiter(3, p_full, dt)
    device = ThermalBound(3, THERM)
    sent_total = 0.0
    for _ in range(600):
        sent = np.minimum(np.array([7.2, 3.0, 0.0]), host.cap())
        host.advance(sent)
        duty = [int(round(p / p_full * 65535)) for p in sent]
        for _ in range(10):  # the firmware's 10 ms steps over one control period
            assert device.step(duty) == 0  # never cut
        sent_total += sent[0] * dt
    assert device.rise[0] > device.cut_K - 3.0  # ... and the channel is used up to it
    np.testing.assert_allclose(host.rise, device.rise, atol=0.3)
    assert sent_total < 7.2 * 60 * 0.5  # full power could not be held


def test_the_device_bound_refuses_impossible_worst_cases() -> None:
    from tcawrist.hardware.therm import HostBoundLimiter, ThermalBound

    for bad in ({"c_min_J_per_K": 0.0}, {"lambda_min_W_per_K": -1.0}, {"lambda": 1.0}):
        with pytest.raises(ValueError, match="device bound"):
            HostBoundLimiter(3, 7.2, 0.1, bad)
        with pytest.raises(ValueError, match="device bound"):
            ThermalBound(3, bad)
