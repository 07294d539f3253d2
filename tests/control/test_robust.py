"""Control on a plant the controller does not know (docs/robust_control.md)."""

from __future__ import annotations

import json
import math
from importlib import resources

import numpy as np
import pytest

from tcawrist import params
from tcawrist.control.loop import run_closed_loop
from tcawrist.control.openloop import OpenLoopController
from tcawrist.control.references import Circle
from tcawrist.control.safety import ThermalGuard
from tcawrist.experiments.scenario import Scenario, twin_of
from tcawrist.model import WristModel
from tcawrist.sim import SimulatedPlant
from tcawrist.sim.sensors import ImuModel

CAL = params.load("calibrated")
CIRCLE = (("radius_deg", 20.0), ("period_s", 60.0))


def scaled(p: params.WristParams, **f: float) -> params.WristParams:
    t = p.tca
    names = {"k": "stiffness_N_per_m", "c": "thermal_force_N_per_K",
             "lam": "conductance_W_per_K", "cth": "thermal_mass_J_per_K"}
    return p.replace(tca={names[k]: getattr(t, names[k]) * v for k, v in f.items()})


def test_adaptive_estimator_learns_a_conductance_error_within_one_period() -> None:
    """λ 25 % low: after the 30 s lead-in and one 60 s circle the scale is within 8 %."""
    plant = scaled(CAL, lam=0.75)  # no twin convection: the true scale is exactly 0.75
    sc = Scenario(model=CAL, plant=plant, controller="nmpc-adaptive", trajectory="circle",
                  trajectory_options=CIRCLE, imu=ImuModel(noise_deg=0.2))
    ctrl, pl, ref, x0 = sc.build()
    res = run_closed_loop(ctrl, pl, ref, sc.run_duration_s, x0=x0)
    s, m = ctrl.estimator.conductance_scale, ctrl.estimator.thermal_mass_scale
    assert s == pytest.approx(0.75, rel=0.08)
    # the time constant m C / (s lambda) is the plant's (C_th nominal): m / s = 1 / 0.75
    assert m / s == pytest.approx(1 / 0.75, rel=0.10)
    learned = ctrl.learned_params()
    assert learned.tca.conductance_W_per_K == pytest.approx(0.75 * CAL.tca.conductance_W_per_K,
                                                            rel=0.08)
    # and it tracks about as on the nominal twin (the paper's NMPC does not)
    m_ad = res.metrics_from(sc.lead_in_s).to_dict(degrees=True)
    paper = Scenario(model=CAL, plant=plant, controller="nmpc-paper", trajectory="circle",
                     trajectory_options=CIRCLE, imu=ImuModel(noise_deg=0.2)).run()
    assert m_ad["theta_rmse_deg"] < 0.5 < paper.metrics.to_dict(degrees=True)["theta_rmse_deg"]


@pytest.mark.parametrize("disturbance", ["stiffness", "imu_bias"])
def test_offset_free_a_constant_disturbance_leaves_no_steady_error(disturbance: str) -> None:
    """Hold 15° at φ = 90° for 150 s on a plant with a constant model error."""
    plant = twin_of(CAL)
    imu = ImuModel()
    if disturbance == "stiffness":
        plant = scaled(plant, k=1.25)
    else:
        imu = ImuModel(bias_deg=(0.8, -0.5))
    sc = Scenario(model=CAL, plant=plant, controller="nmpc-adaptive", imu=imu, lead_in_s=0.0)
    from tcawrist.control.references import Steps

    ctrl, pl, _, x0 = sc.build()
    ref = Steps(start_rad=math.radians(15.0), stop_rad=math.radians(15.0), hold_s=150.0)
    res = run_closed_loop(ctrl, pl, ref, 150.0, x0=x0)
    last = res.t >= 120.0
    meas_err = np.degrees(res.measurement[last, 0] - res.reference[last, 0])
    assert np.max(np.abs(meas_err)) < 0.05  # the measured pose sits on the reference
    if disturbance == "stiffness":  # a perfect IMU: the true pose too
        true_err = np.degrees(res.x[last, 0] - res.reference[last, 0])
        assert np.max(np.abs(true_err)) < 0.05


def test_the_guard_is_safe_on_a_plant_that_cools_30_percent_worse() -> None:
    """Full power asked on TCA 1 of a plant with λ and C_th 30 % below the model's."""
    plant = SimulatedPlant(WristModel(scaled(CAL, lam=0.7, cth=0.7)), method="rk4")
    ctrl = OpenLoopController(lambda t: [7.2, 0.0, 0.0])
    nominal = run_closed_loop(ctrl, plant, Circle(), 150.0, guard=ThermalGuard(CAL, 0.1))
    assert nominal.x[:, 4].max() > 180.0  # the nominal guard trusts the model: unsafe
    robust = run_closed_loop(ctrl, plant, Circle(), 150.0,
                             guard=ThermalGuard.for_model_error(CAL, 0.1, 0.3))
    assert 140.0 < robust.x[:, 4].max() <= 150.0 + 1e-6


def test_tuned_pid_gains_come_from_the_committed_procedure() -> None:
    rec = json.loads((resources.files("tcawrist") / "presets" / "pid_tuned.json").read_text())
    assert rec["procedure"].startswith("scripts/tune_pid.py")
    assert rec["objective_topview_rmse_deg"] < rec["paper_gains_objective_topview_rmse_deg"]
    from tcawrist.control.pid import PidGains

    g = PidGains.tuned()
    assert g.derivative_filter_s > 0 and g.kp_W_per_mm < 48.0


@pytest.mark.slow
def test_tuned_pid_gains_are_reproducible() -> None:
    """Re-running the documented search gives the committed gains (deterministic)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "scripts" / "tune_pid.py"
    spec = importlib.util.spec_from_file_location("tune_pid", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)  # type: ignore[union-attr]
    rec = json.loads((resources.files("tcawrist") / "presets" / "pid_tuned.json").read_text())
    g, f, _ = mod.tune(rec["maxiter"])
    for name, v in rec["gains"].items():
        assert getattr(g, name) == pytest.approx(v, rel=1e-6), name
    assert f == pytest.approx(rec["objective_topview_rmse_deg"], rel=1e-6)
