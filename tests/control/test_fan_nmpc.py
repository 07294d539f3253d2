"""The NMPC with heaters and fans: exact bilinear prediction, bounds, guard, estimator."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tcawrist import params
from tcawrist.control.base import Reference, Status
from tcawrist.control.estimators import ThermalEkf
from tcawrist.control.fan_estimator import FanThermalEkf
from tcawrist.control.fan_nmpc import FanNmpcConfig, FanNmpcController, lag_matrix
from tcawrist.experiments.scenario import Scenario
from tcawrist.interfaces import PlantSpec
from tcawrist.model import WristModel
from tcawrist.model.thermal import ThermalStep
from tcawrist.params import FanParams
from tcawrist.sim import SimulatedPlant


@pytest.fixture(scope="module")
def fan_params() -> params.WristParams:
    return params.load("calibrated").replace(fan=FanParams(max_gain=1.5))


@pytest.fixture(scope="module")
def ctrl(fan_params: params.WristParams) -> FanNmpcController:
    return FanNmpcController(WristModel(fan_params))


def test_lag_matrix_is_the_exact_zoh_lag() -> None:
    rng = np.random.default_rng(0)
    h, tau, p = 0.4, 0.5, 12
    Gam, free = lag_matrix(h, tau, p)
    w, x0 = rng.uniform(0, 1, p), 0.3
    e, rho = math.exp(-h / tau), (1 - math.exp(-h / tau)) * tau / h
    x, mean = x0, []
    for k in range(p):
        mean.append(w[k] + (x - w[k]) * rho)
        x = w[k] + (x - w[k]) * e
    np.testing.assert_allclose(free * x0 + Gam @ w, mean, rtol=1e-13)
    G0, f0 = lag_matrix(h, 0.0, p)
    assert np.array_equal(G0, np.eye(p)) and not f0.any()


def test_bilinear_prediction_is_exact_and_its_jacobian_is_right(
        ctrl: FanNmpcController) -> None:
    rng = np.random.default_rng(1)
    N, p = ctrl.N, ctrl.p
    U = np.column_stack([rng.uniform(0, 7, (N, 3)), rng.uniform(0, 1, (N, 3))])
    T0, g0 = np.array([90.0, 60.0, 120.0]), np.array([0.3, 0.0, 0.9])
    lam, cth = ctrl.thermal.lam, ctrl.thermal.c_th
    chain = ctrl._model_chain

    def predict(x: np.ndarray) -> np.ndarray:
        Uu = np.column_stack([x[:3 * N].reshape(N, 3), x[3 * N:].reshape(N, 3)])
        return chain.run(lam, cth, T0, g0, ctrl.E1 @ Uu[:, :3], ctrl.E1 @ Uu[:, 3:])

    x = np.concatenate([U[:, :3].ravel(), U[:, 3:].ravel()])
    T, KP, KW = predict(x)
    # the exact step of Eq. (1) with the multiplier held over each grid step
    step = ThermalStep(lam, cth, ctrl.thermal.ambient, ctrl.h)
    wbar = np.clip(chain.free[:, None] * g0 + chain.Gam @ (ctrl.E1 @ U[:, 3:]), 0, 1)
    Tk, want = T0, []
    for k in range(p):
        Tk = step.step_with(Tk, (ctrl.E1 @ U[:, :3])[k], 1 + 1.5 * wbar[k])
        want.append(Tk)
    np.testing.assert_allclose(T, want, rtol=1e-13)
    J = ctrl._jacobian(KP, KW).reshape(3 * p, -1)
    eps = 1e-6
    for i in rng.choice(x.size, 12, replace=False):
        d = np.zeros_like(x)
        d[i] = eps
        fd = (predict(x + d)[0] - predict(x - d)[0]).ravel() / (2 * eps)
        np.testing.assert_allclose(J[:, i], fd, rtol=1e-5, atol=1e-6)


def test_fan_estimator_follows_a_conductance_that_moves_on_purpose(
        fan_params: params.WristParams) -> None:
    model = WristModel(fan_params)
    plant = SimulatedPlant(model, method="rk4")
    meas = plant.reset()
    fan_ekf = FanThermalEkf(model, 0.1, estimate_thermal_mass=True)
    plain = ThermalEkf(model, 0.1, estimate_thermal_mass=True)
    err_fan, err_plain = [], []
    u_prev = None
    for k in range(900):  # 90 s: heaters on, fans switched every 10 s
        t = 0.1 * k
        u = np.array([3.0, 1.0, 2.0, float((t // 10) % 2), 0.0, float((t // 5) % 2)])
        T_f = fan_ekf.update(u_prev, meas)
        T_p = plain.update(None if u_prev is None else u_prev[:3], meas)
        if t > 40:
            err_fan.append(np.abs(T_f - plant.state[4:7]).max())
            err_plain.append(np.abs(T_p - plant.state[4:7]).max())
        u_prev = plant.apply(u)
        meas = plant.advance()
    assert max(err_fan) < 1.0
    assert np.mean(err_plain) > 5 * np.mean(err_fan)
    assert fan_ekf.conductance_scale == pytest.approx(1.0, abs=0.05)
    np.testing.assert_allclose(fan_ekf.fan_speeds, plant.fan_speeds, atol=1e-4)  # ZOH vs RK4


def test_tracks_a_fast_circle_inside_its_bounds_and_the_guard(
        fan_params: params.WristParams) -> None:
    f = 0.08
    opts = (("theta_deg", 15.0), ("frequency_hz", f), ("cycles", 2.0))
    runs = {}
    for kind in ("nmpc-adaptive", "nmpc-fans"):
        r = Scenario(model=fan_params, controller=kind, trajectory="bandwidth",
                     trajectory_options=opts, lead_in_s=30.0).run()
        runs[kind] = r
    r = runs["nmpc-fans"]
    res = r.result
    err = math.degrees(res.metrics_from(30.0 + 1 / f).topview_me)
    passive = math.degrees(runs["nmpc-adaptive"].result.metrics_from(30.0 + 1 / f).topview_me)
    assert err < 3.0 < passive and err < 0.6 * passive
    P, v = res.powers, res.fan_duty
    assert P.min() >= 0 and P.max() <= fan_params.max_power_W + 1e-12 and P.max() > 7.0
    assert v.min() >= 0 and v.max() <= 1.0 and v.max() == pytest.approx(1.0)
    assert np.array_equal(res.u, res.u_requested)  # planned inside the guard: no clip
    assert res.guard_clips == 0 and r.row()["t_max_violations"] == 0
    assert res.fallbacks == 0


def test_failures_fall_back_and_never_raise(fan_params: params.WristParams) -> None:
    ctrl = FanNmpcController(WristModel(fan_params), failure=lambda t: t >= 0.3)
    ctrl.attach(PlantSpec(dt=0.1, n_channels=6, max_power_W=[7.2] * 3 + [1.0] * 3,
                          n_fans=3))
    ref = Reference(math.radians(10), 1.0)
    status = []
    for k in range(160):  # the plan (12 s) runs out: zero heating
        rec = ctrl(0.1 * k, (0.0, 0.0), ref)
        assert rec.u.shape == (6,) and np.all(np.isfinite(rec.u))
        status.append(rec.status)
    assert status[:3] == [Status.OK] * 3
    assert status[3] is Status.FALLBACK_SHIFTED and "injected failure" in rec.extra["error"]
    assert status[-1] is Status.FALLBACK_ZERO
    assert rec.u.tolist() == [0.0, 0.0, 0.0, 1.0, 1.0, 1.0]  # no plan: heat off, fans on


def test_configuration_and_attach_errors(fan_params: params.WristParams) -> None:
    with pytest.raises(ValueError, match="no \\[fan\\] section"):
        FanNmpcController(WristModel(params.load("calibrated")))
    with pytest.raises(ValueError, match="control_steps"):
        FanNmpcConfig(control_steps=40)
    with pytest.raises(ValueError, match="fan_weight or fan_rate_weight"):
        FanNmpcConfig(fan_weight=0.0, fan_rate_weight=0.0)
    ctrl = FanNmpcController(WristModel(fan_params))
    with pytest.raises(ValueError, match="3 heaters and 1 fans, the model 3 and 3"):
        ctrl.attach(PlantSpec(dt=0.1, n_channels=4, max_power_W=[7.2] * 3 + [1.0],
                              n_fans=1))
