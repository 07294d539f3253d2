"""The arm on the rig: 3N channels and N IMUs (issue 13 item 4).

The module poses from N IMUs (each module's end plate against its base), their calibration
files, the link's channel map, the emulated arm's IMU streams, the one closed loop through
``RigPlant`` against the emulator compared with the same loop in simulation, and
``tcawrist rig run --arm`` end to end."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from tcawrist.arm_params import load_arm
from tcawrist.hardware import protocol as proto
from tcawrist.hardware.emulator import (
    TICK_S,
    TWIN_THERM,
    Emulator,
    EmulatorConfig,
    EmulatorProcess,
    therm_args,
)
from tcawrist.hardware.link import LinkConfig, RigLink
from tcawrist.hardware.orientation import (
    Calibration,
    CalibrationError,
    load_calibrations,
    plate_quaternion,
    quat_from_axis_angle,
    quat_mul,
    relative_poses,
    save_calibrations,
)
from tcawrist.hardware.rig import RigPlant, StaleImuError
from tcawrist.hardware.runlog import RunLog, rig_columns

SPEED = 5.0
DT = 0.1
FULL = proto.DUTY_FULL_SCALE


def _base(heading_deg: float, tilt_deg: float) -> np.ndarray:
    return quat_mul(quat_from_axis_angle((0, 0, 1), math.radians(heading_deg)),
                    quat_from_axis_angle((1, 0, 0), math.radians(tilt_deg)))


def _imu_readings(poses: np.ndarray, q_base: np.ndarray, yaws_deg: list[float]) -> list:
    """What N100 i reads: the base, the plate of module i (modules 1..i composed), M_i."""
    out, plate = [], np.array([1.0, 0.0, 0.0, 0.0])
    for (th, ph), yaw in zip(poses, yaws_deg, strict=True):
        plate = quat_mul(plate, plate_quaternion(th, ph))
        mount = quat_from_axis_angle((0, 0, 1), math.radians(yaw))
        out.append(quat_mul(quat_mul(q_base, plate), mount))
    return out


def test_relative_poses_recover_every_module_against_its_base() -> None:
    poses = np.radians([[12.0, 30.0], [5.0, 200.0], [20.0, 95.0]])
    q_b, yaws = _base(75.0, 3.0), [40.0, -10.0, 120.0]
    cals = [Calibration.with_mount_yaw(quat_mul(q_b, quat_from_axis_angle(
        (0, 0, 1), math.radians(y))), y) for y in yaws]
    got = relative_poses(cals, _imu_readings(poses, q_b, yaws))
    np.testing.assert_allclose(got, poses.ravel(), atol=1e-12)
    # the absolute pose of IMU 3's plate is not module 3's pose (the modules below tilt it)
    th3, _ = cals[2].pose(_imu_readings(poses, q_b, yaws)[2])
    assert abs(th3 - poses[2, 0]) > math.radians(3)
    # one module: the wrist's calibration
    np.testing.assert_allclose(relative_poses(cals[:1], _imu_readings(poses[:1], q_b, yaws[:1])),
                               cals[0].pose(_imu_readings(poses[:1], q_b, yaws[:1])[0]))
    with pytest.raises(CalibrationError, match="2 calibrations for 3 IMUs"):
        relative_poses(cals[:2], _imu_readings(poses, q_b, yaws))


@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_arm_calibration_file_round_trip_and_errors(tmp_path: Path, suffix: str) -> None:
    cals = [Calibration.with_mount_yaw(tuple(quat_from_axis_angle((0, 0, 1), 0.1 * i)),
                                       10.0 * i, samples=20 + i, note=f"imu {i}")
            for i in range(3)]
    path = save_calibrations(cals, tmp_path / f"arm{suffix}")
    back = load_calibrations(path, 3)
    assert back == cals
    with pytest.raises(CalibrationError, match="calibrates 3 IMU\\(s\\), the arm has 2"):
        load_calibrations(path, 2)
    single = cals[0].save(tmp_path / f"one{suffix}")
    assert load_calibrations(single, 1) == [cals[0]]
    with pytest.raises(CalibrationError, match="a calibration of one IMU; the arm has 3"):
        load_calibrations(single, 3)


def test_link_config_of_an_arm() -> None:
    a = load_arm("arm3")
    cfg = LinkConfig.from_arm(a)
    assert cfg.channels == tuple(range(9)) and cfg.n_modules == 3 and cfg.needs_configure
    # 3 / 2 / 1 TCAs in parallel per side: R / n per channel, P_max = V^2 / (R / n)
    r = [m.wrist.tca.resistance_ohm / m.count_per_side for m in a.modules]
    np.testing.assert_allclose(cfg.resistance_ohm, np.repeat(r, 3))
    np.testing.assert_allclose(cfg.max_power_W, np.repeat([m.wrist.max_power_W
                                                           for m in a.modules], 3))
    assert not LinkConfig().needs_configure  # a wrist without fans: no CONFIGURE
    with pytest.raises(ValueError, match="need 3 distinct channels \\(9 for a 3-module arm"):
        LinkConfig.from_arm(a, channels=tuple(range(8)))
    mods = list(a.modules)
    mods[1] = dataclasses.replace(mods[1], wrist=mods[1].wrist.replace(
        supply={"supply_voltage_V": 24.0}))
    with pytest.raises(ValueError, match="modules have supply voltages .*, 24.0\\] V"):
        LinkConfig.from_arm(a.with_modules(mods))


def test_emulated_arm_sends_one_imu_per_module() -> None:
    """In-process: module 2's TCA 1 heated for 3 s; TELEMETRY and IMU_TELEMETRY give
    quaternions from which relative_poses recovers the twin's module poses."""
    a = load_arm("arm3")
    emu = Emulator(EmulatorConfig(arm=a, base_heading_deg=75.0, base_tilt_deg=3.0,
                                  mount_yaw_deg=40.0))
    duty = round(0.3 * FULL)
    k = 0
    emu.handle(proto.Configure(n_imus=3, seq=1), 0.0)
    for k in range(1, 301):
        if k % 10 == 1:
            emu.handle(proto.SetPowers(duties=(0, 0, 0, duty)), k * TICK_S)
        emu.tick(k * TICK_S)
    sent = [m for _, f in emu.outq for m in proto.Decoder().feed(f)]
    tel = [m for m in sent if isinstance(m, proto.Telemetry)][-1]
    imus = [m for m in sent if isinstance(m, proto.ImuTelemetry)][-1]
    assert imus.indices == (1, 2) and imus.time_ms == tel.time_ms and max(imus.ages_ms) == 0
    q_b = _base(75.0, 3.0)
    cal = Calibration.with_mount_yaw(quat_mul(q_b, quat_from_axis_angle(
        (0, 0, 1), math.radians(40.0))), 40.0)
    got = relative_poses([cal] * 3, [tel.quaternion, *imus.quaternions])
    np.testing.assert_allclose(got, np.ravel(emu.pose), atol=2e-6)  # float32 on the wire
    th = np.degrees(got[0::2])
    assert th[1] > 2.0 and th[1] > 3 * max(th[0], th[2])  # module 2 bends, not the others
    assert not tel.faults & proto.FaultFlag.IMU_STALE
    # a host asking for more IMUs than the arm has: the extra one never reports, stale
    two = Emulator(EmulatorConfig(arm=load_arm("arm3").with_modules(a.modules[:2])))
    two.handle(proto.Configure(n_imus=3, seq=1), 0.0)
    two.tick(TICK_S)
    sent = [m for _, f in two.outq for m in proto.Decoder().feed(f)]
    assert [m for m in sent if isinstance(m, proto.ImuTelemetry)][-1].ages_ms == (0, 0xFFFF)
    assert [m for m in sent if isinstance(m, proto.Telemetry)][-1].faults & \
        proto.FaultFlag.IMU_STALE
    with pytest.raises(ValueError, match="at most 3 IMUs"):
        EmulatorConfig(arm=load_arm("arm3").with_modules(list(a.modules) * 2))


def test_arm_loop_over_the_link_matches_the_simulation(tmp_path: Path) -> None:
    """The paper's PID per module on arm3 for 6 s (2 s lead-in) through RigPlant, the link
    and the emulated arm twin, against the same loop on ArmPlant with the firmware's 80 %
    cap: each module's theta RMSE within 0.2 deg and the tip's RMSE within 1 mm of the
    simulation's (the PID switches between 0 and full power, so a period's timing moves
    single samples by up to ~2 deg), and a rig log of the loop's columns."""
    from tcawrist.control.arm_safety import ArmThermalGuard
    from tcawrist.control.loop import run_closed_loop
    from tcawrist.experiments.arm import ArmController, ArmScenario, arm_twin
    from tcawrist.model.arm import ArmModel
    from tcawrist.sim.arm_plant import ArmPlant

    a = load_arm("arm3")
    sc = ArmScenario(model=a, controller=ArmController.PID_PAPER, trajectory="circle",
                     lead_in_s=2.0, dt_s=DT)
    ref, model = sc.reference(), ArmModel(a)
    log_path = tmp_path / "arm.csv"
    with EmulatorProcess("--speed", str(SPEED), "--arm", "arm3", *therm_args(TWIN_THERM)) as emu, \
            RigLink(emu.path, LinkConfig.from_arm(a)) as link:
        plant = RigPlant(link, Calibration(), DT, time_scale=SPEED, stale_s=0.5,
                         device_bound=TWIN_THERM)
        assert (plant.spec.n_modules, plant.spec.n_channels) == (3, 9)
        cols = rig_columns(3, 9, plant.telemetry_columns)
        with RunLog(log_path, columns=cols) as log:
            res = run_closed_loop(sc.make_controller(model), plant, ref, 6.0,
                                  guard=ArmThermalGuard(a, DT), observers=[log])
    assert res.completed, res.stop_reason
    assert tuple(res.columns()) == cols  # the log's header is the loop's schema
    # the same duty cap as the firmware's (80 %)
    sim = ArmPlant(ArmModel(arm_twin(a)), DT, max_power_W=0.8 * LinkConfig.from_arm(a).max_power_W)
    sres = run_closed_loop(sc.make_controller(model), sim, ref, 6.0,
                           guard=ArmThermalGuard(a, DT), x0=sim.settled_state())
    from tcawrist.control.arm_metrics import arm_metrics

    rig_m, sim_m = arm_metrics(res, model), arm_metrics(sres, model)
    for r, s in zip(rig_m.modules, sim_m.modules, strict=True):
        assert math.degrees(abs(r.theta_rmse - s.theta_rmse)) < 0.2
    assert abs(rig_m.tip_rmse_mm - sim_m.tip_rmse_mm) < 1.0
    assert np.degrees(res.measurement[-2, 0::2]).min() > 3.0  # the arm does bend
    rows = log_path.read_text().splitlines()
    assert rows[0].split(",") == list(cols) and len(rows) == len(res.t) + 1
    assert np.max(res.u) > 1.0 and res.u.shape[1] == 9


@pytest.mark.slow
def test_a_module_without_an_imu_is_named(tmp_path: Path) -> None:
    """A 2-module emulated arm behind a host configured for 3: module 3's IMU never
    reports and the plant refuses to start, naming it."""
    two = tmp_path / "two_module_arm.toml"
    a = load_arm("arm3")
    with EmulatorProcess("--speed", str(SPEED), "--arm", str(_two_module_file(two))) as emu, \
            RigLink(emu.path, LinkConfig.from_arm(a)) as link:
        plant = RigPlant(link, Calibration(), DT, time_scale=SPEED, stale_s=0.5)
        with pytest.raises(StaleImuError, match="IMU of module 3 stale: .* was never .*RX3 = D15"):
            plant.reset()


def _two_module_file(path: Path) -> Path:
    text = (Path(__file__).resolve().parents[2] / "src" / "tcawrist" / "presets" /
            "arm3.toml").read_text()
    head, *mods = text.split("[[module]]")
    path.write_text(head + "[[module]]" + "[[module]]".join(mods[:2]))
    return path


@pytest.fixture
def _thermal_memory_in_tmp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import tcawrist.cli.rig as rig_cli

    monkeypatch.setattr(rig_cli, "_memory_path", lambda port: tmp_path / "thermal.json")


@pytest.mark.slow
@pytest.mark.usefixtures("_thermal_memory_in_tmp")
def test_cli_rig_calibrate_and_run_an_arm_against_the_emulator(tmp_path: Path) -> None:
    from tcawrist.cli.rig import make_app

    app, runner = make_app(), CliRunner()
    emu_args = ("--speed", str(SPEED), "--arm", "arm3", "--heading-deg", "60",
                "--mount-yaw-deg", "25", *therm_args(TWIN_THERM))
    with EmulatorProcess(*emu_args) as emu:
        r = runner.invoke(app, ["calibrate", "--port", emu.path, "--arm", "arm3", "--out",
                                str(tmp_path / "arm_calib.toml"), "--seconds", "1",
                                "--mount-yaw-deg", "25", "--speed", str(SPEED)])
        assert r.exit_code == 0, r.output
    cals = load_calibrations(tmp_path / "arm_calib.toml", 3)
    assert all(c.samples >= 5 and abs(c.mount_yaw_deg - 25.0) < 1e-9 for c in cals)
    with EmulatorProcess(*emu_args) as emu:
        r = runner.invoke(app, [
            "run", "--port", emu.path, "--arm", "arm3", "--controller", "pid-tuned",
            "--trajectory", "square", "--duration", "8", "--lead-in", "2", "--speed",
            str(SPEED), "--calibration", str(tmp_path / "arm_calib.toml"), "--therm",
            "c_min_J_per_K=0.76", "--therm", "lambda_min_W_per_K=0.0214",
            "--out", str(tmp_path / "run")])
    assert r.exit_code == 0, r.output
    out = tmp_path / "run"
    header = (out / "rig_square_pid-tuned.csv").read_text().splitlines()[0].split(",")
    assert header[:7] == ["t_s", "meas_theta1_deg", "meas_phi1_deg", "meas_theta2_deg",
                          "meas_phi2_deg", "meas_theta3_deg", "meas_phi3_deg"]
    assert "P9_W" in header and "ref_phi3_deg" in header and "theta_deg" not in header
    summary = json.loads((out / "rig_square_pid-tuned_metrics.json").read_text())
    assert summary["modules"] == 3 and summary["stop_reason"] == "completed"
    assert 0 < summary["arm_metrics"]["tip_rmse_mm"] < 30
    meta = json.loads((out / "rig_square_pid-tuned.meta.json").read_text())
    assert meta["arm"] == "arm3" and meta["channels"] == list(range(9))
    assert (out / "rig_square_pid-tuned_top_view.png").stat().st_size > 1000


@pytest.mark.parametrize(("args", "message"), [
    (["--arm", "nope"], "--arm:"),
    (["--arm", "arm3", "--model", "calibrated"], "--model: with --arm"),
    (["--arm", "arm3", "--imu-port", "/dev/ttyUSB0"], "--imu-port: an arm's IMUs"),
    (["--arm", "arm3", "--fan-duty", "1"], "fans are for one wrist"),
    (["--arm", "arm3", "--channels", "0,1,2,3"], "--channels: need 9 distinct channels"),
    (["--arm", "arm3", "--controller", "lqr"], "--controller: expected one of"),
    (["--arm", "arm3", "--trajectory", "star"], "--trajectory: an arm follows one of"),
    (["--lead-in", "5"], "--lead-in: only with --arm"),
])
def test_cli_arm_options_are_one_line_errors(tmp_path: Path, args: list[str],
                                             message: str) -> None:
    from tcawrist.cli.rig import make_app

    r = CliRunner().invoke(make_app(), ["run", "--port", "/dev/ttyNOPE", "--out",
                                        str(tmp_path / "o"), *args])
    assert r.exit_code == 2, r.output
    assert message in r.output and "Traceback" not in r.output
    assert not (tmp_path / "o").exists()


def test_cli_arm_with_too_many_modules(tmp_path: Path) -> None:
    from tcawrist.cli.rig import make_app

    text = (Path(__file__).resolve().parents[2] / "src" / "tcawrist" / "presets" /
            "arm3.toml").read_text()
    head, *mods = text.split("[[module]]")
    four = tmp_path / "arm4.toml"
    four.write_text(head + "[[module]]" + "[[module]]".join([*mods, mods[-1]]))
    for cmd in (["run", "--port", "/dev/ttyNOPE"], ["emulate", "--die-after", "0.01"]):
        r = CliRunner().invoke(make_app(), [*cmd, "--arm", str(four)])
        assert r.exit_code == 2 and "has 4 modules; a rig reads at most 3 IMUs" in r.output
