"""The fan NMPC's step in one compiled call equals its numpy reference (docs/fans.md, 9).

The QP data of :func:`tcawrist.control.fan_ocp.fan_step_function` against
``FanNmpcController._qp`` (the numpy chains), the compiled update of ``FanThermalEkf``
against its numpy update, ``DenseQp.set_matrix`` against setting the QP up again, and the
closed loops of both paths.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from tcawrist import params
from tcawrist.control.base import Reference, Status
from tcawrist.control.fan_estimator import FanThermalEkf, _speed_lag
from tcawrist.control.fan_nmpc import FanNmpcController
from tcawrist.control.loop import run_closed_loop
from tcawrist.control.nmpc_qp import DenseQp
from tcawrist.experiments.scenario import Scenario
from tcawrist.model import WristModel
from tcawrist.model.fan import FanModel
from tcawrist.params import FanParams, FanPlacement

FANS = [FanParams(max_gain=1.5, neighbour_fraction=0.05),
        FanParams(max_gain=1.5, placement=FanPlacement.SHARED)]
IDS = ["per-tca-coupled", "shared"]


def _fan_params(fan: FanParams) -> params.WristParams:
    return params.load("calibrated").replace(fan=fan)


def _random_step(ctrl: FanNmpcController, rng: np.random.Generator) -> dict:
    """A step's inputs away from every special case (fans half on, guard rows near)."""
    N, p, nf = ctrl.N, ctrl.p, ctrl.nf
    U = np.column_stack([rng.uniform(0, 7.2, (N, 3)), rng.uniform(0, 1, (N, nf))])
    th = rng.uniform(0.05, 0.3, p)
    ph = rng.uniform(0, 2 * math.pi, p)
    return {"T0": rng.uniform(40, 140, 3), "g0": rng.uniform(0, 1, nf),
            "u_sent": np.concatenate([rng.uniform(0, 7.2, 3), rng.uniform(0, 1, nf)]), "U": U,
            "reference": Reference(th[0], ph[0], np.column_stack([th, ph])),
            "measurement": (rng.uniform(0.05, 0.3), rng.uniform(0, 2 * math.pi)),
            "offset": rng.normal(0, 0.01, 2),
            "u_prev": np.concatenate([rng.uniform(0, 7.2, 3), rng.uniform(0, 1, nf)])}


@pytest.mark.parametrize("fan", FANS, ids=IDS)
@pytest.mark.parametrize("compiled", [True, "interpreted"])
def test_one_call_qp_data_equals_the_numpy_reference(fan: FanParams,
                                                     compiled: bool | str) -> None:
    """H, g, the guard rows and their bounds, the prediction, the cost, the output
    disturbance and the guard copy's advance of one call are the numpy reference's
    (``FanGuard.advance``, then ``_qp`` with the numpy chains), at scaled constants."""
    ctrl = FanNmpcController(WristModel(_fan_params(fan)), compiled=compiled)
    est = ctrl.estimator
    rng = np.random.default_rng(3)
    cfg = ctrl.config
    alpha = ctrl.dt / (cfg.output_bias_time_s + ctrl.dt)
    for _ in range(4):
        d = _random_step(ctrl, rng)
        est._x[est._is], est._x[est._im] = rng.uniform(0.8, 1.2, 2)
        ctrl._residual = rng.normal(0, 0.01, 2)
        guard = ctrl.guard
        guard.reset(rng.uniform(60, 150, 3))
        guard.fan_speed_bound = rng.uniform(0, 1, nf := ctrl.nf)
        ctrl._load_step(**d)
        H, g, A, ub, T, cost = ctrl._step_qp()
        # the guard copy, advanced in numpy
        guard.advance(d["u_sent"])
        np.testing.assert_allclose(ctrl._out_Tg, guard.temperatures, rtol=1e-14)
        np.testing.assert_allclose(ctrl._out_sb, guard.fan_speed_bound, rtol=1e-14, atol=0)
        np.testing.assert_allclose(ctrl._out_limit, guard.limit(), rtol=1e-12, atol=1e-12)
        Tg0 = guard.temperatures
        gg0 = np.clip(guard.fan_speed_bound, 0, 1) ** ctrl.fan.exponent
        assert nf == d["g0"].size
        # the reference: the disturbance filter, then _qp with the numpy chains
        th, ph = d["measurement"]
        z_meas = np.array([th * math.cos(ph), th * math.sin(ph)])
        z_model = ctrl._static1(d["T0"], ctrl._p_vec)[1].ravel()
        res = ctrl._residual + alpha * (z_meas - z_model - d["offset"] - ctrl._residual)
        bias = d["offset"] + res
        np.testing.assert_allclose(ctrl._out_res, res, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(ctrl._out_bias, bias, rtol=1e-12, atol=1e-15)
        ref = ctrl._reference(d["reference"])
        H0, g0, A0, ub0, T0, cost0 = ctrl._qp(d["T0"], d["g0"], Tg0, gg0, d["U"], ref,
                                              d["u_prev"], bias)
        scale = np.abs(H0).max()
        np.testing.assert_allclose(H, H0, rtol=1e-10, atol=1e-12 * scale)
        np.testing.assert_allclose(g, g0, rtol=1e-10, atol=1e-12 * np.abs(g0).max())
        np.testing.assert_allclose(A, A0, rtol=1e-10, atol=1e-12 * np.abs(A0).max())
        np.testing.assert_allclose(ub, ub0, rtol=1e-12, atol=1e-10)
        np.testing.assert_allclose(T, T0, rtol=1e-12)
        assert cost == pytest.approx(cost0, rel=1e-10)
        # data that says something: fans and heaters in J, active and relaxed guard rows
        nP = 3 * ctrl.N
        assert np.abs(H[nP:, nP:] - ctrl.H_reg[nP:, nP:]).max() > 1.0
        assert np.abs(A[:, nP:]).max() > 1.0 and cost > 1.0


@pytest.mark.parametrize("fan", FANS, ids=IDS)
def test_compiled_fan_ekf_equals_its_numpy_update(fan: FanParams) -> None:
    """Fan speeds, multiplier, state, covariance and innovation of the compiled update are
    the numpy code's, over a run with the fans switched."""
    model = WristModel(_fan_params(fan))
    fast = FanThermalEkf(model, 0.1, estimate_thermal_mass=True)
    ref = FanThermalEkf(model, 0.1, estimate_thermal_mass=True, compiled=False)
    assert fast._fan_compiled is not None and ref._fan_compiled is None
    rng = np.random.default_rng(4)
    u = None
    for k in range(60):
        y = (0.15 + 0.05 * math.sin(0.1 * k), 1.0 + 0.01 * k)
        for e in (fast, ref):
            e.update(u, y)
        np.testing.assert_allclose(fast.fan_speeds, ref.fan_speeds, rtol=1e-14, atol=0)
        np.testing.assert_allclose(fast.multiplier, ref.multiplier, rtol=1e-14)
        np.testing.assert_allclose(fast._x, ref._x, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(fast.covariance, ref.covariance, rtol=1e-8, atol=1e-14)
        np.testing.assert_allclose(fast.innovation, ref.innovation, atol=1e-12)
        u = np.concatenate([rng.uniform(0, 7.2, 3), rng.choice([0.0, 0.3, 1.0], fast.n_fans)])
    assert fast.multiplier.max() > 1.2 and fast.conductance_scale != 1.0  # it did something


@pytest.mark.parametrize("spin_up", [0.25, 0.0])
def test_the_compiled_speed_step_is_the_fan_models(spin_up: float) -> None:
    """The lag constants of the compiled update reproduce ``FanModel.speed_step`` (with a
    lag and without one)."""
    fan = FanModel.of(FanParams(spin_up_s=spin_up))
    e, rho = _speed_lag(fan, 0.1)
    s, v = np.array([0.0, 0.4, 1.0]), np.array([1.0, 0.4, 0.2])
    s_next, s_mean = fan.speed_step(s, v, 0.1)
    np.testing.assert_allclose(v + (s - v) * e, s_next, rtol=1e-15, atol=1e-16)
    np.testing.assert_allclose(v + (s - v) * rho, s_mean, rtol=1e-15, atol=1e-16)
    assert (e > 0) == (spin_up > 0)


@pytest.mark.parametrize("rows", [0, 3])
def test_set_matrix_solves_as_setting_the_qp_up_again(rows: int) -> None:
    """Replacing A in place (workspaces and working set kept) gives the solutions of a QP
    set up from scratch, with and without active rows; with ``rows`` slots too, where rows
    are added to the slots and where more are needed than there are slots."""
    rng = np.random.default_rng(5)
    n, m = 12, 8
    kept, fresh = DenseQp(n, m, rows=rows), DenseQp(n, m)
    lbx, ubx = np.zeros(n), np.ones(n)
    kept.set_constant(np.zeros((m, n)), lbx, ubx)
    active = many = 0
    for _ in range(30):
        M = rng.normal(size=(n, n))
        H = M @ M.T + n * np.eye(n)
        g = rng.normal(size=n) * 10
        A = rng.normal(size=(m, n))
        ub = rng.uniform(0.05, 1.0, m)
        kept.set_matrix(A)
        x = kept.solve(H, g, None, ub, None, None, np.zeros(n)).x
        x0 = fresh.solve(H, g, A, ub, lbx, ubx, np.zeros(n)).x
        np.testing.assert_allclose(x, x0, rtol=1e-9, atol=1e-11)
        assert np.all(A @ x <= ub + 1e-9) and np.all((x >= -1e-12) & (x <= 1 + 1e-12))
        n_active = int(np.sum(A @ x > ub - 1e-9))
        active += n_active > 0
        many += n_active > 3
    assert 5 < active < 30 and many > 0  # all kinds of solve
    with pytest.raises(ValueError, match="want A"):
        kept.set_matrix(np.zeros((m + 1, n)))
    with pytest.raises(ValueError, match="set_constant first"):
        DenseQp(n, m).set_matrix(np.zeros((m, n)))


def _closed_loop(fan: FanParams, compiled: bool | str, failure=None):  # noqa: ANN001, ANN202
    sc = Scenario(model=_fan_params(fan), controller="nmpc-fans", trajectory="bandwidth",
                  trajectory_options=(("theta_deg", 15.0), ("frequency_hz", 0.1),
                                      ("cycles", 1.0)), lead_in_s=20.0)
    ctrl, plant, ref, x0 = sc.build()
    ctrl = FanNmpcController(ctrl.model, ctrl.config, ctrl.dt, compiled=compiled,
                             failure=failure)
    return run_closed_loop(ctrl, plant, ref, sc.run_duration_s, x0=x0), ctrl


def test_closed_loop_of_the_one_call_equals_the_numpy_reference() -> None:
    """The same inputs within 1e-9 W (and duty), the same statuses, with failures injected
    (fallbacks, then the plan picked up again), the guard rows active; the interpreted call
    gives the same loop. (Three coupled fans only: a closed loop of the shared fan would
    compile its plant's library for the default suite; its QP data are tested above.)"""
    fan = FANS[0]

    def failure(t: float) -> bool:
        return 22.0 <= t < 23.0

    fast, ctrl = _closed_loop(fan, True, failure)
    ref, _ = _closed_loop(fan, False, failure)
    assert fast.u.shape == ref.u.shape and fast.u.shape[0] == 301
    np.testing.assert_allclose(fast.u, ref.u, rtol=0, atol=1e-9)
    assert list(fast.status) == list(ref.status)
    assert Status.FALLBACK_SHIFTED in set(fast.status)
    assert ctrl.qp._impl.full_solves > 20  # the guard rows mattered
    interp, _ = _closed_loop(fan, "interpreted", failure)
    np.testing.assert_allclose(interp.u, fast.u, rtol=0, atol=1e-9)
