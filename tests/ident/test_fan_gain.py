"""Fan-gain identification from a simulated log of fan steps."""

from __future__ import annotations

import numpy as np
import pytest

from tcawrist.ident.fans import fan_step_inputs, fit_fan_gain
from tcawrist.model.fan import FanModel, simulate_thermal
from tcawrist.model.thermal import ThermalStep
from tcawrist.params import FanPlacement, load

TRUE = FanModel(0.7, 0.5, 0.5, 1.0, FanPlacement.PER_TCA)


def _log(seed: int, fan: FanModel = TRUE, h: float = 0.2, noise_K: float = 0.3,
         duties: tuple[float, ...] = (0.3, 0.6, 1.0)):
    step = ThermalStep.of(load("calibrated"), h)
    P, v = fan_step_inputs(fan.count, h, [1.0, 1.5, 2.0], duties=duties)
    run = simulate_thermal(step, fan, P, v, np.full(3, 25.0))
    rng = np.random.default_rng(seed)
    return step, P, v, run.T + rng.normal(0.0, noise_K, run.T.shape)


def test_fan_gain_recovered_within_its_interval() -> None:
    step, P, v, T = _log(14)
    fit = fit_fan_gain(T, P, v, step, FanModel(0.2, 0.5, 0.5, 1.0))
    assert fit.contains(0.7)
    lo, hi = fit.max_gain_interval
    assert 0 < hi - lo < 0.02
    assert fit.rms_K == pytest.approx(0.3, rel=0.1)


def test_gain_and_exponent_recovered() -> None:
    step, P, v, T = _log(15)
    fit = fit_fan_gain(T, P, v, step, FanModel(0.3, 0.8, 0.5, 1.0), fit_exponent=True)
    assert fit.contains(0.7)
    assert fit.exponent_interval is not None
    assert fit.exponent_interval[0] <= 0.5 <= fit.exponent_interval[1]


def test_shared_fan_single_duty() -> None:
    shared = FanModel(1.2, 0.5, 0.5, 1.0, FanPlacement.SHARED)
    step, P, v, T = _log(16, shared, duties=(1.0,))
    fit = fit_fan_gain(T, P, v, step, FanModel(0.5, 0.5, 0.5, 1.0, FanPlacement.SHARED))
    assert fit.contains(1.2)


@pytest.mark.slow
def test_interval_coverage() -> None:
    hits = 0
    for seed in range(40):
        step, P, v, T = _log(100 + seed, h=0.5)
        hits += fit_fan_gain(T, P, v, step, FanModel(0.3, 0.5, 0.5, 1.0)).contains(0.7)
    assert hits >= 34  # 95 % nominal; 34/40 is its binomial 1st percentile
