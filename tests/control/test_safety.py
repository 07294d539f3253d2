"""ThermalGuard: the host-side thermal model never exceeds T_max."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from tcawrist.control.safety import ThermalGuard


def _true_thermal(params, T0, U, dt):
    """Eq. (1) integrated independently (tight RK45) with the powers held per period."""
    lam, C = 0.0235, 0.8236
    T_amb = params.environment.ambient_C
    T, out = np.array(T0, float), []
    for u in U:
        sol = solve_ivp(lambda t, x, u=u: (u - lam * (x - T_amb)) / C, (0, dt), T,
                        rtol=1e-10, atol=1e-10, dense_output=True)
        dense = sol.sol(np.linspace(0, dt, 11))
        out.append(dense.max(axis=1))
        T = sol.y[:, -1]
    return np.array(out)


def test_constant_max_demand_never_exceeds_tmax(paper_params):
    g = ThermalGuard(paper_params, dt=0.1)
    sent = []
    for _ in range(3000):  # 300 s, ~8.6 time constants
        sent.append(g.apply([7.2, 7.2, 7.2]))
        assert np.all(g.temperatures <= 150.0 + 1e-9)
    sent = np.array(sent)
    assert np.all(sent >= 0) and np.all(sent <= 7.2)
    assert np.allclose(sent[:10], 7.2)  # cold: the full power goes through
    assert g.temperatures == pytest.approx([150.0] * 3, abs=1e-6)
    assert sent[-1] == pytest.approx([0.0235 * 125] * 3, rel=1e-6)  # lambda (T_max - T_amb)
    peaks = _true_thermal(paper_params, [25.0] * 3, sent[:1200], 0.1)  # independent check
    assert peaks.max() <= 150.0 + 1e-6 and peaks.max() >= 149.9


def test_true_model_stays_below_tmax(paper_params):
    g = ThermalGuard(paper_params, dt=0.1)
    rng = np.random.default_rng(0)
    U = np.array([g.apply(rng.uniform(0, 7.2, 3) + 7.2 * (k % 50 < 25))
                  for k in range(1500)])
    peaks = _true_thermal(paper_params, [25.0] * 3, U, 0.1)
    assert peaks.max() <= 150.0 + 1e-6
    assert peaks.max() >= 149.0  # the demand really pushed it to the limit


def test_nan_negative_and_pmax(paper_params):
    g = ThermalGuard(paper_params, dt=0.1)
    u = g.apply([np.nan, -3.0, 100.0])
    assert np.array_equal(u, [0.0, 0.0, 7.2])
    assert list(g.clipped) == [True, True, True]
    u = g.apply([1.0, np.inf, 2.0])
    assert u[1] == 0.0 and u[0] == 1.0 and u[2] == 2.0
    assert list(g.clipped) == [False, True, False]


def test_margin_and_hot_start(paper_params):
    g = ThermalGuard(paper_params, dt=0.1, margin_K=10.0)
    for _ in range(4000):
        g.apply([7.2] * 3)
    assert g.temperatures.max() <= 140.0 + 1e-9
    g.reset([160.0, 25.0, 25.0])  # hotter than allowed: no power until it cooled down
    assert g.apply([7.2] * 3)[0] == 0.0
    with pytest.raises(ValueError, match="margin_K"):
        ThermalGuard(paper_params, margin_K=200.0)


def test_two_tcas_per_side(paper_params):
    p2 = paper_params.replace(tca={"count_per_side": 2})
    g = ThermalGuard(p2, dt=0.1)
    assert g.p_max == pytest.approx(14.4)
    assert g.apply([20.0] * 3) == pytest.approx([14.4] * 3)
    for _ in range(4000):
        u = g.apply([20.0] * 3)
    assert u == pytest.approx([2 * 0.0235 * 125] * 3, rel=1e-6)
