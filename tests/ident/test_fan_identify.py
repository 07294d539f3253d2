"""`tcawrist identify LOG --fit fan_gain`: the fan gain from a log of fan steps, from the
pose (a rig) or from measured temperatures, and its one-line errors."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from tcawrist import params
from tcawrist.cli.main import app
from tcawrist.ident.fans import fan_step_inputs, static_top_view
from tcawrist.model import WristModel
from tcawrist.model.fan import FanModel, simulate_thermal
from tcawrist.model.thermal import ThermalStep

runner = CliRunner()
H = 0.2
TRUE_GAIN = 0.9


def _write(path: Path, cols: dict[str, np.ndarray]) -> Path:
    np.savetxt(path, np.column_stack(list(cols.values())), delimiter=",",
               header=",".join(cols), comments="")
    return path


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A rig-style pose log (measured pose, guard estimates, no temperature) and an
    open-loop log with measured temperatures, of the same fan steps (seeded noise), and a
    start set with a [fan] section whose gain is off."""
    d = tmp_path_factory.mktemp("fan_logs")
    p = params.load("calibrated")
    step = ThermalStep.of(p, H)
    P, v = fan_step_inputs(3, H, [1.0, 1.5, 2.0], duties=(0.5, 1.0), on_s=25.0, off_s=25.0)
    T = simulate_thermal(step, FanModel(TRUE_GAIN, 0.5, 0.5, 1.0), P, v, [25.0] * 3).T
    tv = static_top_view(WristModel(p))
    rng = np.random.default_rng(7)
    z = np.array([tv(x)[0] for x in T]) + rng.normal(0, math.radians(0.05), (len(T), 2))
    th, ph = np.degrees(np.hypot(z[:, 0], z[:, 1])), np.degrees(np.arctan2(z[:, 1], z[:, 0]))
    Pf, vf = np.vstack([P, np.zeros((1, 3))]), np.vstack([v, np.zeros((1, 3))])
    t = H * np.arange(len(T))
    power = {f"P{i + 1}_W": Pf[:, i] for i in range(3)}
    fans = {f"fan{i + 1}_duty": vf[:, i] for i in range(3)}
    rig = _write(d / "rig.csv", {"t_s": t, "meas_theta_deg": th, "meas_phi_deg": ph % 360,
                                 **power, **fans,
                                 **{f"T{i + 1}_est_C": T[:, i] for i in range(3)}})
    temps = _write(d / "temps.csv", {"t_s": t, "theta_deg": th, "phi_deg": ph % 360,
                                     **{f"T{i + 1}_C": T[:, i] + rng.normal(0, 0.3, len(t))
                                        for i in range(3)}, **power, **fans})
    nofan = _write(d / "nofan.csv", {"t_s": t, "meas_theta_deg": th, "meas_phi_deg": ph % 360,
                                     **power})
    start = d / "cal_fans.toml"
    start.write_text(params.to_toml(p.replace(name="cal_fans",
                                              fan=params.FanParams(max_gain=0.4))))
    return {"rig": rig, "temps": temps, "nofan": nofan, "start": start}


@pytest.mark.parametrize("kind", ["rig", "temps"])
def test_fan_gain_recovered_within_its_interval(logs: dict[str, Path], tmp_path: Path,
                                                kind: str) -> None:
    out = tmp_path / "fit.toml"
    r = runner.invoke(app, ["identify", str(logs[kind]), "--params", str(logs["start"]),
                            "--fit", "fan_gain", "--out", str(out)])
    assert r.exit_code == 0, r.output
    doc = json.loads(out.with_suffix(".json").read_text())
    assert doc["method"] == ("pose" if kind == "rig" else "temperatures")
    lo, hi = doc["max_gain_interval"]
    assert lo <= TRUE_GAIN <= hi and hi - lo < 0.05, doc
    assert doc["rmse_fitted"] < 0.2 * doc["rmse_start"]
    fitted = params.load(out)
    assert fitted.fan.max_gain == pytest.approx(doc["max_gain"])
    assert fitted.tca == params.load(logs["start"]).tca  # everything else held
    assert out.with_suffix(".png").stat().st_size > 10_000


@pytest.mark.parametrize(("log", "argv", "needles"), [
    ("rig", ["--params", "calibrated"], ("no [fan] section",)),
    ("nofan", [], ("no fan duty columns",)),
    ("rig", ["--fit", "c,fan_gain"], ("--fit", "on its own")),
    ("rig", ["--fit", "fan_exponent"], ("--fit", "fan_gain always")),
    ("rig", ["--pose", "true"], ("--pose true",)),
])
def test_fan_fit_errors_write_nothing(logs: dict[str, Path], tmp_path: Path, log: str,
                                      argv: list[str], needles: tuple, one_line_error) -> None:
    argv = ["--params", str(logs["start"]), "--fit", "fan_gain", *argv]
    r = runner.invoke(app, ["identify", str(logs[log]), *argv, "--out",
                            str(tmp_path / "fit.toml")])
    one_line_error(r, *needles)
    assert list(tmp_path.iterdir()) == []


def test_exponent_needs_two_duties(tmp_path: Path, logs: dict[str, Path], one_line_error) -> None:
    p = params.load("calibrated")
    step = ThermalStep.of(p, H)
    P, v = fan_step_inputs(1, H, [1.0, 1.5, 2.0], duties=(1.0,))
    T = simulate_thermal(step, FanModel(TRUE_GAIN, 0.5, 0.5, 1.0, params.FanPlacement.SHARED),
                         P, v, [25.0] * 3).T
    t = H * np.arange(len(T))
    Pf, vf = np.vstack([P, np.zeros((1, 3))]), np.concatenate([v[:, 0], [0.0]])
    log = _write(tmp_path / "one.csv", {"t_s": t, "theta_deg": np.zeros_like(t),
                                        "phi_deg": np.zeros_like(t),
                                        **{f"T{i + 1}_C": T[:, i] for i in range(3)},
                                        **{f"P{i + 1}_W": Pf[:, i] for i in range(3)},
                                        "fan1_duty": vf})
    # the per-TCA start set does not match a log of one shared fan
    r = runner.invoke(app, ["identify", str(log), "--params", str(logs["start"]), "--fit",
                            "fan_gain", "--out", str(tmp_path / "a.toml")])
    one_line_error(r, "1 fan duty column", "3 fan(s)")
    shared = tmp_path / "shared.toml"
    shared.write_text(params.to_toml(p.replace(name="shared", fan=params.FanParams(
        placement=params.FanPlacement.SHARED, max_gain=0.4))))
    r = runner.invoke(app, ["identify", str(log), "--params", str(shared), "--fit",
                            "fan_gain,fan_exponent", "--out", str(tmp_path / "b.toml")])
    one_line_error(r, "two or more duties")
    r = runner.invoke(app, ["identify", str(log), "--params", str(shared), "--fit",
                            "fan_gain", "--out", str(tmp_path / "c.toml")])
    assert r.exit_code == 0, r.output
    doc = json.loads((tmp_path / "c.json").read_text())
    assert doc["method"] == "temperatures"
    assert doc["max_gain"] == pytest.approx(TRUE_GAIN, rel=1e-3)  # noise-free temperatures


def test_fan_step_of_the_simulated_wrist_recovers_the_gain(tmp_path: Path) -> None:
    """The full simulated wrist with fans (the one CasADi model: fan duties as inputs, lagged
    fan speeds, the Lagrangian mechanics) logs a fan-step experiment; the gain identified
    from its temperatures (through the command) and from its pose alone lies within its
    interval."""
    from tcawrist.ident.fans import FanLog, identify_fans
    from tcawrist.sim import simulate

    p = params.load("calibrated").replace(name="cal_fans",
                                          fan=params.FanParams(max_gain=TRUE_GAIN))
    P, v = fan_step_inputs(3, H, [1.0, 1.5, 2.0], duties=(0.5, 1.0), on_s=25.0, off_s=25.0)
    res = simulate(WristModel(p), np.column_stack([P, v]), duration=P.shape[0] * H, dt=H,
                   method="rk4")
    rng = np.random.default_rng(11)
    truth = res.x.copy()
    res.x[:, 4:7] += rng.normal(0.0, 0.3, res.x[:, 4:7].shape)  # a thermometer's noise
    log = res.save(tmp_path / "fan_steps.csv")
    start = tmp_path / "start.toml"
    start.write_text(params.to_toml(p.replace(name="start", fan={"max_gain": 0.4})))
    r = runner.invoke(app, ["identify", str(log), "--params", str(start), "--fit",
                            "fan_gain", "--out", str(tmp_path / "fit.toml")])
    assert r.exit_code == 0, r.output
    doc = json.loads((tmp_path / "fit.json").read_text())
    assert doc["method"] == "temperatures"
    lo, hi = doc["max_gain_interval"]
    assert lo <= TRUE_GAIN <= hi and hi - lo < 0.01, doc
    # the pose alone, with IMU noise (what a rig measures)
    th, ph = truth[:, 0], truth[:, 1]
    z = np.column_stack([th * np.cos(ph), th * np.sin(ph)])
    z += rng.normal(0.0, math.radians(0.05), z.shape)
    fit = identify_fans(FanLog(res.t, z, None, res.u, res.fan_duty, {}),
                        params.load(start), ["fan_gain"])
    assert fit.method == "pose" and fit.fit.contains(TRUE_GAIN), fit.fit
    assert fit.fit.heat_scale == pytest.approx(1.0, abs=0.005)
