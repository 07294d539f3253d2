"""The closed loop: limits, fallback on controller failure, preview, logs, plot, CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from tcawrist.cli.track import LoadError, parse_load, parse_options, register
from tcawrist.control.base import Status, StepRecord
from tcawrist.control.loop import STATUS_CODES, run_closed_loop
from tcawrist.control.openloop import OpenLoopController
from tcawrist.control.pid import PidController
from tcawrist.control.references import Circle, make_reference
from tcawrist.model import WristModel
from tcawrist.model.statics import settled_rest_state
from tcawrist.params import load
from tcawrist.sim import SimulatedPlant, read_log

D = math.pi / 180


@pytest.fixture(scope="module")
def pid_circle(model):
    plant = SimulatedPlant(model, 0.1, method="rk4")
    return run_closed_loop(PidController(model), plant, Circle(), 60.0)


def test_pid_circle_nominal_respects_limits_and_tracks(pid_circle, paper_params):
    r = pid_circle
    assert r.t.shape == (601,) and r.x.shape == (601, 7)
    assert np.all(r.u >= 0.0) and np.all(r.u <= paper_params.max_power_W + 1e-12)
    assert np.all(r.x[:, 4:7] <= paper_params.supply.max_temperature_C + 1e-6)
    m = r.metrics
    # measured (plant = model = paper, rk4, full 60 s lap from the straight pose):
    # theta RMSE 0.530°, phi RMSE 4.21°; the start transient (3° at t = 0) is the ME
    assert math.degrees(m.theta_rmse) < 0.6
    assert math.degrees(m.phi_rmse) < 5.0
    assert math.degrees(m.theta_me) == pytest.approx(3.0, abs=1e-9)
    late = r.metrics_from(30.0)  # second half lap: settled
    assert math.degrees(late.theta_rmse) < 0.25
    assert all(s is Status.OK for s in r.status) and not r.events
    # the plant's temperatures equal the guard's model (same Eq. (1), same parameters)
    assert np.allclose(r.x[:, 4:7], r.temperature_estimate, atol=1e-6)


class Flaky:
    """A PID that raises in period 5, returns a wrong shape in 8 and a NaN in 11."""

    def __init__(self, inner):
        self.inner, self.dt, self.model = inner, inner.dt, inner.model
        self.k = 0

    def reset(self):
        self.k = 0
        self.inner.reset()

    def __call__(self, t, measurement, reference):
        self.k += 1
        if self.k == 6:
            raise RuntimeError("solver exploded")
        if self.k == 9:
            return StepRecord(u=np.zeros(2))
        if self.k == 12:
            return StepRecord(u=np.array([np.nan, 1.0, 1.0]))
        return self.inner(t, measurement, reference)


def test_controller_exception_gives_zero_power_and_event(model):
    plant = SimulatedPlant(model, 0.1, method="rk4")
    r = run_closed_loop(Flaky(PidController(model)), plant, Circle(), 2.0)
    assert len(r.t) == 21
    assert [(e.step, e.kind) for e in r.events] == [(5, "controller_exception"),
                                                  (8, "invalid_output"),
                                                  (11, "nonfinite_output")]
    assert np.array_equal(r.u[11], [0.0, 1.0, 1.0]) and r.status[11] is Status.OK
    assert "solver exploded" in r.events[0].message
    assert r.events[0].t == pytest.approx(0.5)
    assert np.all(r.u[5] == 0.0) and np.all(r.u[8] == 0.0)
    assert r.status[5] is Status.FALLBACK_ZERO and r.status[8] is Status.FALLBACK_ZERO
    assert np.any(r.u[4] > 0) and np.any(r.u[6] > 0)  # before and after: the PID acts
    assert r.summary()["status_counts"]["fallback_zero"] == 2


class Previewer:
    dt = 0.1
    preview_times = np.array([0.1, 0.5, 1.0])

    def __init__(self):
        self.seen = []

    def reset(self):
        self.seen.clear()

    def __call__(self, t, measurement, reference):
        self.seen.append((t, reference.preview))
        return StepRecord(u=np.zeros(3))


def test_preview_at_controller_times(model):
    c, ref = Previewer(), Circle(period_s=10.0)
    run_closed_loop(c, SimulatedPlant(model, 0.1, method="rk4"), ref, 1.0)
    t, prev = c.seen[3]
    assert t == pytest.approx(0.3) and prev.shape == (3, 2)
    th, ph = ref.at(t + c.preview_times)
    assert np.allclose(prev, np.column_stack([th, ph]))


def test_open_loop_guarded_and_logs(model, paper_params, tmp_path):
    ctl = OpenLoopController(lambda t: [7.2, 0.0, 0.0])
    plant = SimulatedPlant(model, 0.1, method="rk4")
    r = run_closed_loop(ctl, plant, Circle(), 60.0)
    assert r.status[0] is Status.OPEN_LOOP
    assert r.x[:, 4].max() <= 150.0 + 1e-6 and r.x[:, 4].max() > 149.0
    assert r.u[-2, 0] < 7.2 and np.all(r.u_requested[:-1, 0] == 7.2)
    assert np.all(r.u[-1] == 0.0)  # the final row: zero power from the end on
    path = r.save(tmp_path / "log.csv")
    back = read_log(path)
    assert np.allclose(back.theta, r.x[:, 0], atol=1e-9)
    assert np.allclose(back.u, r.u, atol=1e-9)
    header = path.read_text().splitlines()[0].split(",")
    for col in ("ref_theta_deg", "meas_phi_deg", "P1_req_W", "T1_est_C", "status_code"):
        assert col in header
    assert STATUS_CODES[Status.OPEN_LOOP] == 3
    from tcawrist.viz.plots import plot_top_view_result

    png = plot_top_view_result(r, tmp_path / "top.png", title="open loop")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="differs from plant dt"):
        run_closed_loop(OpenLoopController(lambda t: [0, 0, 0], dt=0.2), plant, Circle(), 1.0)


def test_parse_load_and_options():
    assert parse_load("50g") == pytest.approx(0.05)
    assert parse_load("0.05kg") == pytest.approx(0.05)
    assert parse_load(" 150 g") == pytest.approx(0.15)
    for bad in ("50", "50 lb", "-5g", "2kg"):
        with pytest.raises(LoadError):
            parse_load(bad)
    assert parse_options(["radius_deg=4", "period_s=90"]) == {"radius_deg": 4.0,
                                                              "period_s": 90.0}
    with pytest.raises(ValueError, match="key=value"):
        parse_options(["radius_deg"])


@pytest.fixture(scope="module")
def app():
    a = typer.Typer()
    register(a)

    @a.callback()
    def _root() -> None:  # keep `track` a subcommand
        pass

    return a


def test_cli_track_pid(app, tmp_path):
    res = CliRunner().invoke(app, ["track", "--controller", "pid", "--trajectory", "square",
                                   "--duration", "3", "--lead-in", "1", "--method", "rk4",
                                   "--load", "150g", "--wind", "1.5", "--out", str(tmp_path),
                                   "-o", "side_deg=4", "--skip", "1"])
    assert res.exit_code == 0, res.output
    assert "bending angle" in res.output and "RMSE" in res.output
    assert "after the 1 s lead-in" in res.output
    js = json.loads((tmp_path / "track_square_pid_metrics.json").read_text())
    assert js["meta"]["tcas_per_side"] == 2 and js["meta"]["wind_factor"] == 1.5
    assert js["max_power_W"] <= 14.4 + 1e-9  # two TCAs per side: P_max = 14.4 W
    assert "theta_rmse_deg" in js["metrics"] and "metrics_from_2s" in js
    assert js["metrics_from_s"] == 1.0 and js["lead_in_s"] == 1.0
    # the metrics exclude the lead-in: 20 samples after t = 1 s (of 41 rows)
    assert js["metrics"]["n_samples"] < js["metrics_whole_run"]["n_samples"]
    assert (js["model"], js["plant"], js["controller"]) == (
        "calibrated", "calibrated+twin", "pid-paper")
    assert js["trajectory_options"] == {"side_deg": 4.0, "period_s": 60.0}
    log = read_log(tmp_path / "track_square_pid.csv")
    assert len(log.t) == 41
    assert (tmp_path / "track_square_pid_top_view.png").stat().st_size > 1000
    # a second run into the same folder refuses before computing, the first run intact
    before = (tmp_path / "track_square_pid.csv").read_bytes()
    again = CliRunner().invoke(app, ["track", "--controller", "pid", "--trajectory", "square",
                                     "--duration", "3", "--out", str(tmp_path)])
    assert again.exit_code == 2 and "pass --overwrite" in again.output
    assert (tmp_path / "track_square_pid.csv").read_bytes() == before


def test_cli_track_defaults_are_the_headline_comparison(app):
    """With no options: the paper's circle (20°, 60 s) after a 30 s lead-in, NMPC with the
    EKF on the calibrated model, against the twin of that model."""
    import typer.main

    from tcawrist.cli.track import TWIN_OF_MODEL

    cmd = typer.main.get_command(app).commands["track"]
    d = {p.name: p.default for p in cmd.params}
    assert (d["trajectory"], d["controller"], d["model"], d["plant"], d["sizes"],
            d["lead_in"]) == ("circle", "nmpc", "calibrated", TWIN_OF_MODEL, "calibrated",
                              30.0)
    from tcawrist.experiments.scenario import ControllerKind
    from tcawrist.experiments.tracking import track_options

    assert ControllerKind.parse("nmpc") is ControllerKind.NMPC_ADAPTIVE
    assert dict(track_options("calibrated", "circle")) == {"radius_deg": 20.0,
                                                           "period_s": 60.0}


def test_cli_track_names_model_plant_and_controller(app, tmp_path):
    res = CliRunner().invoke(app, ["track", "--duration", "0.5", "--lead-in", "0.5",
                                   "--method", "rk4", "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    flat = " ".join(res.output.split())
    assert "controller nmpc-adaptive (estimator: adaptive EKF" in flat
    assert "model calibrated, plant calibrated+twin" in flat
    assert "after a 0.5 s lead-in (excluded from the metrics)" in flat
    assert "radius_deg=20, period_s=60" in flat
    js = json.loads((tmp_path / "track_circle_nmpc_metrics.json").read_text())
    assert (js["controller"], js["model"], js["plant"]) == ("nmpc-adaptive", "calibrated",
                                                            "calibrated+twin")
    assert "EKF" in js["estimator"] and js["meta"]["plant_params"] == "calibrated+twin"


def test_cli_warns_unreachable_and_validates(app, tmp_path, monkeypatch):
    run = CliRunner()
    res = run.invoke(app, ["track", "--trajectory", "steps", "--duration", "0.5", "--method",
                           "rk4", "--lead-in", "0", "--model", "paper", "--plant", "twin",
                           "--controller", "pid", "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    assert "warning" in res.output and "leaves the quasi-static reachable set" in res.output
    bad = run.invoke(app, ["track", "--load", "50 lb", "--out", str(tmp_path)])
    assert bad.exit_code == 2 and "--load" in bad.output
    bad = run.invoke(app, ["track", "-o", "radius=3", "--out", str(tmp_path)])
    assert bad.exit_code == 2 and "unknown option 'radius'" in bad.output
    bad = run.invoke(app, ["track", "--trajectory", "spiral", "--out", str(tmp_path)])
    assert bad.exit_code == 2 and "--trajectory" in bad.output
    bad = run.invoke(app, ["track", "--controller", "lqr", "--out", str(tmp_path)])
    assert bad.exit_code == 2 and "unknown 'lqr'" in bad.output
    bad = run.invoke(app, ["track", "--duration", "1e9", "--out", str(tmp_path / "x")])
    assert bad.exit_code == 2 and "the limit is 1,000,000 periods" in bad.output
    bad = run.invoke(app, ["track", "--skip", "1000", "--out", str(tmp_path / "x")])
    assert bad.exit_code == 2 and "--skip: 1000 s is not inside the run" in bad.output
    bad = run.invoke(app, ["track", "--duration", "0.01", "--lead-in", "0",
                           "--out", str(tmp_path / "x")])
    assert bad.exit_code == 2 and "shorter than one period" in bad.output
    assert not (tmp_path / "x").exists()


def test_make_reference_used_by_loop_is_strict():
    with pytest.raises(ValueError, match="unknown option"):
        make_reference("star", tips=5)


def test_settled_rest_state(model):
    assert np.array_equal(settled_rest_state(model), model.rest_state())
    twin = WristModel(load("twin"))
    x0 = settled_rest_state(twin)
    assert math.degrees(x0[0]) == pytest.approx(0.69, abs=0.01)  # 1 % stiffness spread
    assert np.allclose(twin.dynamics(x0, [0.0, 0.0, 0.0])[:4], 0.0, atol=1e-8)  # at rest
