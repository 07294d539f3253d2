"""The fan-limited circle audit: passive case exact, monotone in the gain, realisable."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tcawrist.analysis.audit import circle_min_error
from tcawrist.analysis.fans import (
    circle_frequency_limit_within_fans,
    circle_min_error_fans,
    fan_bound,
    required_fan_gain,
)
from tcawrist.model import WristModel
from tcawrist.model.thermal import ThermalStep
from tcawrist.params import load

THETA = math.radians(15.0)
TOL = math.radians(3.0)


@pytest.fixture(scope="module")
def cal() -> WristModel:
    return WristModel(load("calibrated"))


def test_zero_gain_is_the_passive_audit(cal: WristModel) -> None:
    for f in (0.05, 0.09):
        assert circle_min_error_fans(cal, THETA, f, 0.0, K=60) == circle_min_error(
            cal, THETA, f, K=60)


def test_error_falls_with_the_gain(cal: WristModel) -> None:
    errs = [circle_min_error_fans(cal, THETA, 0.12, g, K=60) for g in (0, 0.35, 0.7, 1.5, math.inf)]
    assert all(b <= a + 1e-12 for a, b in zip(errs, errs[1:], strict=False))
    assert errs[0] > TOL > errs[-1]


def test_fan_schedule_realises_the_lp_temperatures(cal: WristModel) -> None:
    """Each step of the LP's optimum is reached by a heater power in [0, P_max] and a fan
    multiplier in [1, 1 + g_max] through the exact thermal step."""
    g, f, K = 0.7, 0.1, 60
    err, dT = circle_min_error_fans(cal, THETA, f, g, K=K, return_solution=True)
    assert err < TOL and dT is not None
    p = cal.params
    step = ThermalStep.of(p, 1.0 / f / K)
    step0 = ThermalStep(step.lam, step.c_th, 0.0, step.h)
    used_fan = False
    for k in range(K):
        now, nxt = dT[k], dT[(k + 1) % K]
        P = np.clip(step0.power_for(now, nxt), 0.0, None)
        m = np.ones(3)
        cool = nxt < step0.a * now - 1e-12
        if np.any(cool):
            used_fan = True
            ratio = np.clip(nxt[cool] / now[cool], 1e-300, 1.0)
            m[cool] = -step.c_th[cool] * np.log(ratio) / (step.h * step.lam[cool])
            P[cool] = 0.0
        assert np.all(m <= 1 + g + 1e-6) and np.all(P <= p.max_power_W + 1e-6)
        np.testing.assert_allclose(step0.step_with(now, P, m), nxt, atol=1e-7)
    assert used_fan


def test_fan_limit_at_least_passive_and_grows(cal: WristModel) -> None:
    lims = [circle_frequency_limit_within_fans(cal, THETA, TOL, g, rel_tol=0.05, K=40)
            for g in (0.0, 0.7, 2.0)]
    assert lims[0] <= lims[1] <= lims[2]
    assert lims[1] > 1.3 * lims[0]


def test_required_gain_reaches_the_target(cal: WristModel) -> None:
    g = required_fan_gain(cal, THETA, TOL, 0.12, rel_tol=0.05, K=40)
    assert 0 < g < 5
    assert circle_min_error_fans(cal, THETA, 0.12, g, K=40) <= TOL
    assert circle_min_error_fans(cal, THETA, 0.12, 0.8 * g, K=40) > TOL


@pytest.mark.slow
def test_calibrated_fan_bound() -> None:
    r = fan_bound(load("calibrated"), 0.7)
    assert r.passive_limit_Hz == pytest.approx(0.066, rel=0.03)
    assert r.passive_limit_Hz < r.fan_limit_Hz < r.limit_instant_cooling_Hz
    assert r.fan_limit_Hz == pytest.approx(0.111, rel=0.03)
    assert r.gain_for_target == pytest.approx(0.83, rel=0.05)
