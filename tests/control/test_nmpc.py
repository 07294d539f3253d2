"""NMPC: tracking on the nominal model, bounds, T_max, fallbacks, phi wrap, warm start."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tcawrist import params
from tcawrist.control.base import Controller, Reference, Status
from tcawrist.control.nmpc import NmpcConfig, NmpcController
from tcawrist.control.nmpc_model import ThermalStep, static_function
from tcawrist.model import WristModel
from tcawrist.sim import SimulatedPlant

DT = 0.1
#: generous timeout: a loaded test machine must not turn a slow solve into a fallback
CFG = NmpcConfig(timeout_s=5.0)


@pytest.fixture(scope="module")
def model() -> WristModel:
    return WristModel(params.load("paper"))


def circle(theta_deg: float, period_s: float, phase: float = 0.0):
    def ref(t: float) -> tuple[float, float]:
        return math.radians(theta_deg), (phase + 2 * math.pi * t / period_s) % (2 * math.pi)
    return ref


def run(controller: NmpcController, plant_model: WristModel, ref, duration: float) -> dict:
    """Drive the plant with the controller; log true pose, inputs, temperatures."""
    plant = SimulatedPlant(plant_model, dt=DT, method="rk4")
    meas = plant.reset()
    controller.reset()
    n = round(duration / DT)
    out = {k: [] for k in ("t", "x", "ref", "u", "status", "solve", "rec")}
    for i in range(n):
        t = i * DT
        preview = np.array([ref(t + s) for s in controller.preview_times])
        rec = controller(t, meas, Reference(*ref(t), preview=preview))
        out["t"].append(t)
        out["x"].append(plant.state)
        out["ref"].append(ref(t))
        out["u"].append(rec.u)
        out["status"].append(rec.status)
        out["solve"].append(rec.solve_time_s)
        out["rec"].append(rec)
        meas = plant.step(rec.u)
    for k in ("t", "x", "ref", "u", "solve"):
        out[k] = np.asarray(out[k])
    return out


def top_view_error_deg(log: dict) -> np.ndarray:
    x, r = log["x"], log["ref"]
    zt = x[:, 0:1] * np.c_[np.cos(x[:, 1]), np.sin(x[:, 1])]
    zr = r[:, 0:1] * np.c_[np.cos(r[:, 1]), np.sin(r[:, 1])]
    return np.degrees(np.linalg.norm(zt - zr, axis=1))


@pytest.fixture(scope="module")
def nominal_circle(model: WristModel) -> dict:
    """2.5 deg circle, 60 s period, plant = model = paper: two periods."""
    return run(NmpcController(model, CFG, dt=DT, record_prediction=True), model,
               circle(2.5, 60.0), 120.0)


def test_protocol_and_preview_times(model: WristModel) -> None:
    c = NmpcController(model, NmpcConfig(step_s=1.0, prediction_steps=30, control_steps=10))
    assert isinstance(c, Controller)
    np.testing.assert_allclose(c.preview_times, np.arange(1, 31) * 1.0)
    assert c.dt == DT


def test_tracks_reachable_circle(nominal_circle: dict) -> None:
    log = nominal_circle
    late = log["t"] >= 60.0
    th_err = np.degrees(log["x"][late, 0] - log["ref"][late, 0])
    rmse = float(np.sqrt(np.mean(th_err**2)))
    # measured 0.117 deg (the S weight trades ~0.1 deg for ~40 K less common-mode heat)
    assert rmse < 0.2
    assert float(np.sqrt(np.mean(top_view_error_deg(log)[late] ** 2))) < 0.25


def test_bounds_and_temperature_never_violated(model: WristModel, nominal_circle: dict) -> None:
    u, x = nominal_circle["u"], nominal_circle["x"]
    assert u.min() >= 0.0
    assert u.max() <= model.params.max_power_W + 1e-12
    assert u.max() > 0.9 * model.params.max_power_W  # the bound is reached, not idle
    assert x[:, 4:].max() <= model.params.supply.max_temperature_C
    assert all(s is Status.OK for s in nominal_circle["status"])


def test_temperature_constraint_is_active_inside_ocp(model: WristModel) -> None:
    """A 3.5 deg circle needs more than 100 C: with T_max = 100 C the plant stays below."""
    cfg = NmpcConfig(max_temperature_C=100.0, timeout_s=5.0)
    log = run(NmpcController(model, cfg), model, circle(3.5, 60.0), 60.0)
    T = log["x"][:, 4:]
    assert T.max() <= 100.0 + 0.05  # quasi-static model: exact thermal part, 1 s grid
    assert T.max() > 99.0  # and it is used
    free = run(NmpcController(model, CFG), model, circle(3.5, 60.0), 60.0)
    assert free["x"][:, 4:].max() > 105.0


def test_injected_failure_falls_back_safely(model: WristModel) -> None:
    fail = {"on": False}
    c = NmpcController(model, CFG, failure=lambda t: fail["on"] or 20.0 <= t < 23.0)
    ref = circle(2.5, 60.0)
    log = run(c, model, ref, 30.0)
    st = np.array([s.value for s in log["status"]])
    t = log["t"]
    window = (t >= 20.0 - 1e-9) & (t < 23.0 - 1e-9)
    assert np.all(st[window] == Status.FALLBACK_SHIFTED.value)
    assert np.all(st[~window] == Status.OK.value)
    assert "injected failure" in log["rec"][int(np.argmax(window))].extra["error"]
    assert log["u"].max() <= model.params.max_power_W
    # the shifted plan keeps heating the active TCA: tracking degrades only slightly
    err = top_view_error_deg(log)
    assert err[window].max() < 0.25  # measured 0.17 (0.14 before the failure)
    # no plan at all: zero power
    c0 = NmpcController(model, CFG, failure=lambda t: True)
    log0 = run(c0, model, ref, 1.0)
    assert all(s is Status.FALLBACK_ZERO for s in log0["status"])
    assert np.all(log0["u"] == 0.0)
    # a plan that has run out (older than the horizon) also gives zero
    c1 = NmpcController(model, CFG, failure=lambda t: t >= 1.0)
    log1 = run(c1, model, ref, 1.0 + c1.config.horizon_s + 0.5)
    assert log1["status"][-1] is Status.FALLBACK_ZERO
    assert log1["status"][15] is Status.FALLBACK_SHIFTED


def test_timeout_falls_back_in_real_time_only(model: WristModel) -> None:
    from tcawrist.interfaces import PlantSpec

    sim = NmpcController(model, NmpcConfig(timeout_s=1e-9))
    sim_log = run(sim, model, circle(2.5, 60.0), 0.5)
    assert all(s is Status.OK for s in sim_log["status"])  # simulation: iteration cap only
    c = NmpcController(model, NmpcConfig(timeout_s=1e-9))
    c.attach(PlantSpec(dt=0.1, max_power_W=model.params.max_power_W, realtime=True))
    log = run(c, model, circle(2.5, 60.0), 0.5)
    assert log["status"][0] is Status.FALLBACK_ZERO
    assert "timeout" in log["rec"][0].extra["error"]
    assert np.all(log["u"] == 0.0)


def test_phi_wrap_has_no_error_spike(model: WristModel) -> None:
    """A circle crossing phi = 0/360 deg at t = 60 s: the error there is like elsewhere."""
    log = run(NmpcController(model, CFG), model, circle(2.5, 60.0, phase=0.0), 75.0)
    err = top_view_error_deg(log)
    t = log["t"]
    around = (t > 55) & (t < 65)
    before = (t > 40) & (t < 55)
    assert err[around].max() < 1.5 * err[before].max() + 0.02
    # the power is continuous across the wrap (no jump in the input either)
    du = np.abs(np.diff(log["u"], axis=0))
    assert du[(t[1:] > 55) & (t[1:] < 65)].max() < 1.5 * du[(t[1:] > 40) & (t[1:] < 55)].max()


def test_line_through_the_straight_pose(model: WristModel) -> None:
    """A reference along a line through theta = 0 (phi flips by 180 deg there)."""
    def ref(t: float) -> tuple[float, float]:
        x = math.radians(2.0) * math.cos(2 * math.pi * t / 60.0)
        return abs(x), 0.0 if x >= 0 else math.pi

    log = run(NmpcController(model, CFG), model, ref, 75.0)
    err = top_view_error_deg(log)
    t = log["t"]
    crossing = (np.abs(t - 15.0) < 3.0) | (np.abs(t - 45.0) < 3.0)
    late = t > 10.0
    assert np.all(np.isfinite(log["u"]))
    assert err[crossing].max() <= err[late].max() + 1e-9
    assert err[late].max() < 0.3


def test_theta_zero_is_regular(model: WristModel) -> None:
    """Holding the straight pose (phi undefined) with any phi gives zero power, no NaN."""
    c = NmpcController(model, CFG)
    for phi in (0.0, 1.0, 5.0):
        rec = c(0.0, (0.0, phi), Reference(0.0, phi))
        assert rec.status is Status.OK
        assert np.all(np.isfinite(rec.u))
        assert rec.u.max() < 1e-6


def test_hold_reference_without_preview(model: WristModel) -> None:
    """A constant target with no preview: the pose settles on it (step response)."""
    c = NmpcController(model, CFG, record_prediction=True)
    plant = SimulatedPlant(model, dt=DT, method="rk4")
    meas = plant.reset()
    target = (math.radians(3.0), math.radians(200.0))
    for i in range(600):
        rec = c(i * DT, meas, Reference(*target))
        meas = plant.step(rec.u)
    x = plant.state
    err = math.degrees(math.hypot(x[0] * math.cos(x[1]) - target[0] * math.cos(target[1]),
                                  x[0] * math.sin(x[1]) - target[0] * math.sin(target[1])))
    assert err < 0.05
    assert rec.prediction is not None and rec.prediction.shape == (c.ocp.p, 2)


def test_record_contents(nominal_circle: dict, model: WristModel) -> None:
    rec = nominal_circle["rec"][700]
    assert rec.prediction.shape == (30, 2)
    assert rec.iterations == 1  # RTI: one SQP iteration
    assert rec.extra["predicted_temperatures_C"].shape == (30, 3)
    assert rec.extra["predicted_temperatures_C"].max() <= 150.0 + 1e-6
    assert 0 < rec.solve_time_s < 5.0
    # the prediction 1 s ahead is close to what happened (nominal model)
    th_pred = rec.prediction[0]
    x_later = nominal_circle["x"][710]
    assert abs(math.degrees(th_pred[0] - x_later[0])) < 0.1


def test_sqp_converges_to_rti_solution(model: WristModel) -> None:
    """Several SQP iterations change the first move by < 1 % vs a single RTI step."""
    T0 = np.array([90.0, 40.0, 30.0])
    ref = Reference(math.radians(3.0), math.radians(100.0))
    est = {}
    for it in (1, 10):
        cfg = NmpcConfig(sqp_iterations=it, output_bias_time_s=0.0, timeout_s=5.0)
        c = NmpcController(model, cfg)
        c.estimator.reset(T0)
        for _ in range(30):  # warm start: RTI iterates across calls
            c.estimator.reset(T0)
            rec = c(0.0, (0.0, 0.0), ref)
        est[it] = rec.u
    np.testing.assert_allclose(est[1], est[10], atol=0.01 * model.params.max_power_W)


def test_quasi_static_model_error(model: WristModel) -> None:
    """Full model (RK4, 20 substeps) vs static pose of its own temperatures: < 0.02 deg."""
    plant = SimulatedPlant(model, dt=DT, method="rk4")
    plant.reset()
    rng = np.random.default_rng(0)
    f = static_function(1)
    errs = []
    u = np.zeros(3)
    for i in range(600):
        if i % 10 == 0:  # a new random input every second (harsher than the NMPC's)
            u = rng.uniform(0, 3.0, 3)
        plant.step(u)
        x = plant.state
        z = np.asarray(f(x[4:], model.p)[1]).ravel()
        zt = x[0] * np.array([math.cos(x[1]), math.sin(x[1])])
        errs.append(math.degrees(np.linalg.norm(z - zt)))
    errs = np.array(errs)
    assert errs.max() < 0.05
    assert np.sqrt(np.mean(errs**2)) < 0.02


def test_thermal_discretisation_is_exact(model: WristModel) -> None:
    th = ThermalStep.of(model.params, 1.0)
    plant = SimulatedPlant(model, dt=0.1, method="adaptive")
    plant.reset()
    T = np.full(3, 25.0)
    u = np.array([2.0, 0.5, 0.0])
    for _ in range(10):
        plant.step(u)
    np.testing.assert_allclose(plant.state[4:], th.step(T, u), atol=1e-6)


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="control_steps"):
        NmpcConfig(prediction_steps=5, control_steps=6)
    with pytest.raises(ValueError, match="q_weight"):
        NmpcConfig(q_weight=(1.0,))
    with pytest.raises(ValueError):
        NmpcConfig(angle_unit="grad")


def test_bad_preview_shape_is_rejected(model: WristModel) -> None:
    c = NmpcController(model, CFG)
    with pytest.raises(ValueError, match="preview"):
        c(0.0, (0.0, 0.0), Reference(0.01, 0.0, preview=np.zeros((3, 2))))


def test_runs_in_the_shared_closed_loop(model: WristModel) -> None:
    """Through ``control.loop.run_closed_loop`` (preview filled from preview_times)."""
    from tcawrist.control import loop
    from tcawrist.control import references as refs

    ref = refs.Circle(radius_rad=math.radians(2.5), period_s=60.0, cycles=1)
    res = loop.run_closed_loop(NmpcController(model, CFG), SimulatedPlant(model, method="rk4"),
                               ref, 60.0)
    late = res.t >= 30.0
    th_err = np.degrees(res.x[late, 0] - res.reference[late, 0])
    assert float(np.sqrt(np.mean(th_err**2))) < 0.2
    assert not res.events
    assert all(s is Status.OK for s in res.status)


def test_top_view_series_matches_asin() -> None:
    from tcawrist.control.nmpc_model import asin_ratio

    rho = np.linspace(1e-6, 0.3, 50)  # up to theta = 35 deg
    np.testing.assert_allclose(asin_ratio(rho**2), np.arcsin(rho) / rho, rtol=1e-8)
    assert asin_ratio(0.0) == 1.0
