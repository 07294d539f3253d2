"""Fan gain from the pose alone (a rig measures no temperature): the static map of the
model turns the fan-aware thermal run into the top view, and the fit recovers the gain."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from tcawrist import params
from tcawrist.ident.fans import (
    FanFitError,
    fan_step_inputs,
    fit_fan_gain_pose,
    static_top_view,
)
from tcawrist.model import WristModel
from tcawrist.model.fan import FanModel, simulate_thermal
from tcawrist.model.thermal import ThermalStep

H = 0.2
NOISE_DEG = 0.05  # the IMU noise the identification is designed for (docs/identification.md)


@pytest.fixture(scope="module")
def cal() -> params.WristParams:
    return params.load("calibrated")


def _log(p: params.WristParams, fan: FanModel, powers: list[float], seed: int,
         c_scale: float = 1.0, offset_deg: tuple[float, float] = (0.0, 0.0),
         duties: tuple[float, ...] = (0.5, 1.0)) -> tuple[np.ndarray, ...]:
    """A pose log of fan steps: the temperatures of the fan-aware thermal run mapped by the
    static map of a wrist whose heat force is ``c_scale`` times the model's, with an IMU
    offset and white noise."""
    step = ThermalStep.of(p, H)
    P, v = fan_step_inputs(fan.count, H, powers, duties=duties)
    T = simulate_thermal(step, fan, P, v, [p.environment.ambient_C] * 3).T
    truth = static_top_view(WristModel(p.replace(tca={
        "thermal_force_N_per_K": c_scale * p.tca.thermal_force_N_per_K})))
    rng = np.random.default_rng(seed)
    z = np.array([truth(t)[0] for t in T]) + np.radians(offset_deg)
    return z + rng.normal(0.0, math.radians(NOISE_DEG), z.shape), P, v, step


def test_gain_recovered_from_the_pose_within_its_interval(cal: params.WristParams) -> None:
    """True g_max = 0.7, a heat force 5 % off the model's and a 0.3° IMU offset: the
    nuisance parameters take both, the interval holds the true gain and is narrow."""
    true = FanModel(0.7, 0.5, 0.5, 1.0)
    z, P, v, step = _log(cal, true, [1.0, 1.5, 2.0], seed=1, c_scale=1.05,
                         offset_deg=(0.3, -0.2))
    fit = fit_fan_gain_pose(z, P, v, step, replace(true, max_gain=0.3),
                            static_top_view(WristModel(cal)))
    assert fit.contains(0.7), fit
    lo, hi = fit.max_gain_interval
    assert hi - lo < 0.02
    assert fit.heat_scale == pytest.approx(1.05, abs=0.01)
    assert np.degrees(fit.offset_rad) == pytest.approx([0.3, -0.2], abs=0.05)
    # the residual is the noise: nothing left unexplained
    assert fit.rms_rad == pytest.approx(math.radians(NOISE_DEG), rel=0.1)


def test_gain_and_exponent_from_two_duties(cal: params.WristParams) -> None:
    true = FanModel(1.1, 0.45, 0.5, 1.0)
    z, P, v, step = _log(cal, true, [2.0, 1.0, 1.5], seed=2, duties=(0.4, 1.0))
    fit = fit_fan_gain_pose(z, P, v, step, replace(true, max_gain=0.5, exponent=0.8),
                            static_top_view(WristModel(cal)), fit_exponent=True)
    assert fit.contains(1.1), fit
    assert fit.exponent_interval is not None
    assert fit.exponent_interval[0] <= 0.45 <= fit.exponent_interval[1]


def test_equal_powers_do_not_see_the_fans(cal: params.WristParams) -> None:
    true = FanModel(0.7, 0.5, 0.5, 1.0)
    z, P, v, step = _log(cal, true, [1.5, 1.5, 1.5], seed=3)
    with pytest.raises(FanFitError, match="unequal powers"):
        fit_fan_gain_pose(z, P, v, step, true, static_top_view(WristModel(cal)))


def test_a_log_without_fan_steps_is_refused(cal: params.WristParams) -> None:
    true = FanModel(0.7, 0.5, 0.5, 1.0)
    z, P, v, step = _log(cal, true, [1.0, 1.5, 2.0], seed=4)
    with pytest.raises(FanFitError, match="no fan step"):
        fit_fan_gain_pose(z, P, np.zeros_like(v), step, true, static_top_view(WristModel(cal)))
    with pytest.raises(FanFitError, match="one more sample"):
        fit_fan_gain_pose(z[:-1], P, v, step, true, static_top_view(WristModel(cal)))
