"""The paper's experiments on the twin: validation errors, presets, bandwidth vs physics."""

from __future__ import annotations

import json
import math
from importlib import resources

import numpy as np
import pytest

from tcawrist import params
from tcawrist.analysis.audit import circle_frequency_limit_within, circle_min_error, reach
from tcawrist.experiments.tracking import Case, bandwidth_search, run_case
from tcawrist.experiments.validation import run_validation
from tcawrist.model import WristModel


@pytest.fixture(scope="module")
def calibrated() -> params.WristParams:
    return params.load("calibrated")


def test_validation_errors_are_of_the_papers_size(calibrated: params.WristParams) -> None:
    from tcawrist.experiments.common import fitted_sine_peak

    rows, runs = run_validation(calibrated, sine_peak_W=fitted_sine_peak())
    assert [r.name for r in rows] == ["EXP#1", "EXP#2", "EXP#3", "EXP#4"]
    for r in rows:
        # paper: theta RMSE 0.35-0.82 deg, 2.3-6.6 % of amplitude
        assert 0.2 < r.theta_rmse < 1.2, r
        assert 1.0 < r.theta_rmse_pct < 8.0, r
        assert r.theta_mae <= r.theta_rmse
    meas, pred = runs["EXP#4"]
    assert not np.array_equal(meas.x, pred.x)  # the twin is not the model


def test_calibrated_preset_reproduces_its_fit_record(calibrated: params.WristParams) -> None:
    fit = json.loads((resources.files("tcawrist") / "presets" / "calibrated_fit.json")
                     .read_text())
    r = reach(WristModel(calibrated), n_phi=9)
    assert math.degrees(r.full_circle_theta_rad) == pytest.approx(
        fit["predicted"]["reach_full_circle_deg"], abs=0.1)
    assert abs(fit["relative_residual_pct"]["reach_full_circle_deg"]) < 1.0
    assert calibrated.tca.thermal_force_N_per_K == pytest.approx(
        fit["fitted"]["thermal_force_mN_per_K"] * 1e-3)


def test_mini_preset_scaling_gives_the_papers_range() -> None:
    mini = params.load("mini")
    # plate diameter scaled by 45/90
    assert mini.geometry.plate_radius_m == pytest.approx(0.050 * 45 / 90, rel=1e-9)
    r = reach(WristModel(mini), n_phi=9)
    assert math.degrees(r.full_circle_theta_rad) == pytest.approx(40.0, abs=1.5)  # paper: 40°


def test_min_error_is_zero_below_the_exact_limit(calibrated: params.WristParams) -> None:
    m = WristModel(calibrated)
    th = math.radians(15)
    assert circle_min_error(m, th, 0.03) == pytest.approx(0.0, abs=1e-9)
    e1, e2 = circle_min_error(m, th, 0.06), circle_min_error(m, th, 0.08)
    assert 0 < e1 < e2


@pytest.mark.slow
def test_closed_loop_bandwidth_never_beats_physics() -> None:
    """The PID's tracked bandwidth is below the audit's limit for the same tolerance."""
    mini = params.load("mini")
    f_cl, trials = bandwidth_search(mini, "pid", theta_deg=10.0, f_lo=0.004, rel_tol=0.3)
    f_phys = circle_frequency_limit_within(WristModel(mini), math.radians(10.0),
                                           math.radians(2.0))
    assert f_phys > 0
    assert f_cl <= f_phys
    assert any(ok for _, _, ok, *_ in trials) == (f_cl > 0)
    assert all(fb == 0 for _, _, _, fb, _ in trials)  # the PID never falls back


def test_tracking_case_respects_bounds(calibrated: params.WristParams) -> None:
    res = run_case(calibrated, Case("pid", "circle", load_g=50.0), "calibrated", cycles=0.5)
    assert res.u.max() <= calibrated.max_power_W + 1e-9 and res.u.min() >= 0
    assert res.x[:, 4:].max() <= calibrated.supply.max_temperature_C + 1e-6
    m = res.metrics_from(res.meta["metrics_from_s"])  # after the 30 s lead-in
    assert res.meta["metrics_from_s"] == 30.0
    assert math.degrees(m.theta_rmse) < 1.5


def test_reproduction_tasks_are_deterministic() -> None:
    from tcawrist.experiments.scenario import ControllerKind
    from tcawrist.experiments.tasks import TrackKey, TrackTask

    task = TrackTask(TrackKey("calibrated", ControllerKind.NMPC_PAPER, "square"), cycles=0.25)
    a, b = task.run(), task.run()
    assert a.key == b.key == task.key
    assert a.data.metrics == b.data.metrics
    assert np.array_equal(a.data.theta, b.data.theta)
    assert a.data.fallbacks == 0 and a.data.guard_clips >= 0


def test_validation_percent_is_the_papers_definition(calibrated: params.WristParams) -> None:
    """Each error over the largest value of its quantity in one period, averaged over all
    four experiments; EXP#4's phi amplitude is the full circle, EXP#3's is TCA 2's 210°."""
    from tcawrist.experiments.common import fitted_sine_peak
    from tcawrist.experiments.validation import percent_row

    rows, _ = run_validation(calibrated, quick=True, sine_peak_W=fitted_sine_peak())
    by = {r.name: r for r in rows}
    assert 340.0 < by["EXP#4"].phi_amplitude <= 360.0
    assert 180.0 < by["EXP#3"].phi_amplitude <= 215.0
    assert 60.0 < by["EXP#1"].phi_amplitude <= 95.0  # one TCA at 90°
    pct = percent_row(rows)
    assert pct.phi_mae == pytest.approx(np.mean([100 * r.phi_mae / r.phi_amplitude
                                                 for r in rows]))
    assert pct.theta_rmse == pytest.approx(np.mean([100 * r.theta_rmse
                                                    / r.theta_amplitude_period for r in rows]))
