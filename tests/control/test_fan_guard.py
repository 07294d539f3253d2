"""The guard with fans: safe on a twin whose fans cool 30 % worse and with a stalled fan."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tcawrist import params
from tcawrist.control.base import StepRecord
from tcawrist.control.fan_guard import FanGuard
from tcawrist.control.loop import LoopError, run_closed_loop
from tcawrist.control.references import make_reference
from tcawrist.control.safety import ThermalGuard
from tcawrist.model import WristModel
from tcawrist.params import FanParams, twin_fan
from tcawrist.sim import SimulatedPlant

T_MAX = 150.0


@pytest.fixture(scope="module")
def fan_params() -> params.WristParams:
    return params.load("calibrated").replace(fan=FanParams(max_gain=1.5))


class Greedy:
    """Asks for full heat on every TCA, fans on and off every 5 s (the worst heater)."""

    dt = 0.1

    def __init__(self, model: WristModel) -> None:
        self.model = model

    def reset(self) -> None:
        pass

    def __call__(self, t: float, meas: np.ndarray, ref: object) -> StepRecord:
        on = 1.0 if int(t // 5) % 2 == 0 else 0.0
        return StepRecord(u=np.array([9.0, 9.0, 9.0, on, on, on]))


def _run(model_params: params.WristParams, plant_params: params.WristParams,
         guard: FanGuard, stalled: tuple[int, ...] = (), duration: float = 90.0):
    plant = SimulatedPlant(WristModel(plant_params), method="rk4", stalled_fans=stalled)
    ref = make_reference("circle", radius_deg=5.0, period_s=60.0)
    return run_closed_loop(Greedy(WristModel(model_params)), plant, ref, duration,
                           guard=guard)


def test_safe_with_fans_30_percent_weaker_and_with_a_stalled_fan(
        fan_params: params.WristParams) -> None:
    twin = params.load("twin").twin
    weak = twin_fan(fan_params.fan)
    weak = dataclasses.replace(weak, gain_scale=tuple(0.7 * k for k in weak.gain_scale))
    plant = dataclasses.replace(fan_params, twin=twin, fan=weak)
    hottest = []
    for stalled in ((), (0,)):
        guard = FanGuard.for_model_error(fan_params, 0.1, 0.3)
        assert guard.credit == pytest.approx(0.8 * 0.7)
        res = _run(fan_params, plant, guard, stalled)
        T = res.x[:, 4:7]
        assert np.max(T) <= T_MAX
        assert np.max(res.temperature_estimate) <= T_MAX + 1e-9
        hottest.append(float(np.max(T)))
        if stalled:
            assert np.all(res.fan_duty[:, 0] == 0.0)  # the plant reports the stall
    # the guard lets the greedy heater close to T_max (it is not the passive guard)
    assert max(hottest) > 100.0  # (the guard takes lambda, C_th at 0.7: 112.5 °C steady)


def test_the_default_credit_is_safe_on_the_twins_fans(fan_params: params.WristParams
                                                       ) -> None:
    """Credit 0.8 covers the twin's spread (down to 0.92) and coupling (own share 0.9)."""
    plant = dataclasses.replace(fan_params, twin=params.load("twin").twin,
                                fan=twin_fan(fan_params.fan))
    nominal_twin = dataclasses.replace(plant, twin=dataclasses.replace(
        plant.twin, convection_per_K=0.0, conductance_scale=(1.0, 1.0, 1.0),
        thermal_mass_scale=(1.0, 1.0, 1.0)))  # only the fans differ from the model
    for pp in (plant, nominal_twin):
        res = _run(fan_params, pp, FanGuard(fan_params, 0.1), duration=150.0)
        assert np.max(res.x[:, 4:7]) <= T_MAX + 1e-6
        assert np.max(res.x[:, 4:7]) > 140.0


def test_an_unseen_stall_needs_credit_zero(fan_params: params.WristParams) -> None:
    """A fan that stops without the plant knowing: only the passive guard is safe."""
    dead = dataclasses.replace(fan_params, fan=dataclasses.replace(
        fan_params.fan, gain_scale=(0.0, 1.0, 1.0)))
    res = _run(fan_params, dead, FanGuard(fan_params, 0.1, credit=0.0), duration=150.0)
    # the nominal TCA meets T_max exactly (the guard's model is its own): RK4 round-off
    assert np.max(res.x[:, 4:7]) <= T_MAX + 1e-6


def test_credit_zero_is_the_passive_guard_and_credit_cools_the_estimate(
        fan_params: params.WristParams) -> None:
    rng = np.random.default_rng(5)
    passive = ThermalGuard(fan_params, 0.1)
    zero = FanGuard(fan_params, 0.1, credit=0.0)
    half = FanGuard(fan_params, 0.1, credit=0.5)
    for g in (passive, zero, half):
        g.reset([80.0, 60.0, 40.0])
    for _ in range(300):
        P = rng.uniform(0, 7.2, 3)
        duty = (rng.random(3) > 0.5).astype(float)
        u = np.r_[P, duty]
        assert np.array_equal(zero.filter(u)[:3], passive.filter(P))
        passive.advance(P)
        zero.advance(u)
        half.advance(u)
        assert np.array_equal(zero.temperatures, passive.temperatures)
        assert np.all(half.temperatures <= zero.temperatures)
    assert np.all(half.temperatures < zero.temperatures - 1.0)


def test_fan_channels_clipped_and_nonfinite_means_full_fan(
        fan_params: params.WristParams) -> None:
    g = FanGuard(fan_params, 0.1, max_duty=0.8)
    g.reset()
    out = g.filter([np.nan, 3.0, -1.0, np.inf, np.nan, 1.5])
    assert out.tolist() == [0.0, 3.0, 0.0, 0.8, 0.8, 0.8]
    assert g.clipped.tolist() == [True, False, True, True, True, True]
    assert g.filter([0, 0, 0, -0.5, 0.3, 0.0]).tolist()[3:] == [0.0, 0.3, 0.0]
    g.set_power_limits([5.0, 5.0, 5.0, 0.5, 0.5, 0.5])
    assert g.filter([9, 9, 9, 1, 1, 1]).tolist() == [5.0] * 3 + [0.5] * 3
    with pytest.raises(ValueError, match="no \\[fan\\] section"):
        FanGuard(params.load("calibrated"), 0.1)
    with pytest.raises(ValueError, match="credit"):
        FanGuard(fan_params, 0.1, credit=1.5)


def test_speed_bound_lags_up_and_drops_at_once(fan_params: params.WristParams) -> None:
    g = FanGuard(fan_params, 0.1)
    g.reset()
    for _ in range(10):  # 1 s at full duty: the bound rises with 2 x 0.5 s
        g.advance([0, 0, 0, 1.0, 0.0, 0.0])
    assert g.fan_speed_bound[0] == pytest.approx(1 - np.exp(-1.0), rel=1e-12)
    g.advance([0, 0, 0, 0.2, 0.0, 0.0])
    assert g.fan_speed_bound[0] == 0.2  # no credit for spinning down


def test_set_time_scale_still_relaxes_the_heaters(fan_params: params.WristParams) -> None:
    g = FanGuard.for_model_error(fan_params, 0.1, 0.3)
    g.reset([149.5, 149.5, 149.5])
    before = g.limit().copy()
    g.set_time_scale(0.5)  # the plant is known to cool twice as fast
    assert np.all(g.limit() > before)
    g.advance([1.0, 1.0, 1.0, 1.0, 1.0, 1.0])  # the relaxed step is the one the fans scale
    ref = ThermalGuard.for_model_error(fan_params, 0.1, 0.3)
    ref.reset([149.5, 149.5, 149.5])
    ref.set_time_scale(0.5)
    mean_speed = 1 - (1 - np.exp(-0.1)) / 0.1  # bound from rest, lag 2 x 0.5 s, 0.1 s
    m = 1 + 0.8 * 0.7 * 1.5 * mean_speed ** 0.5  # credit 0.8 (1 - 0.3) of g_max s^m
    want = ref.thermal.step_with([149.5] * 3, [1.0] * 3, m)
    np.testing.assert_allclose(g.temperatures, want, rtol=1e-12)


def test_loop_needs_a_fan_guard_on_a_fan_plant(fan_params: params.WristParams) -> None:
    plant = SimulatedPlant(WristModel(fan_params), method="rk4")
    ctrl = Greedy(WristModel(fan_params))
    ref = make_reference("circle", radius_deg=5.0, period_s=60.0)
    with pytest.raises(LoopError, match="3 of them fans: use a FanGuard"):
        run_closed_loop(ctrl, plant, ref, 1.0, guard=ThermalGuard(fan_params, 0.1))
    res = run_closed_loop(ctrl, plant, ref, 2.0)  # default: a FanGuard of the model
    cols = res.columns()
    assert [c for c in cols if c.startswith("fan")] == [
        "fan1_duty", "fan2_duty", "fan3_duty", "fan1_req_duty", "fan2_req_duty",
        "fan3_req_duty"]
    assert cols["fan1_duty"][:5].tolist() == [1.0] * 5
    assert "P4_W" not in cols and "T4_est_C" not in cols and "T4_C" not in cols
    s = res.summary()
    assert s["max_power_W"] <= 7.2 + 1e-9 and s["max_fan_duty"] == 1.0


def test_the_credit_is_what_keeps_weak_fans_safe(fan_params: params.WristParams) -> None:
    """Fans that cool at half the model's gain: a guard crediting half is safe, one crediting
    the full gain lets the greedy heater past T_max (the credit is a safety parameter)."""
    weak = dataclasses.replace(fan_params, fan=dataclasses.replace(
        fan_params.fan, gain_scale=(0.5, 0.5, 0.5)))
    safe = _run(fan_params, weak, FanGuard(fan_params, 0.1, credit=0.5), duration=150.0)
    assert np.max(safe.x[:, 4:7]) <= T_MAX + 1e-6
    unsafe = _run(fan_params, weak, FanGuard(fan_params, 0.1, credit=1.0), duration=150.0)
    assert np.max(unsafe.x[:, 4:7]) > T_MAX + 1.0
