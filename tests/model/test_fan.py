"""Fan model: fans off equals no fans bit for bit; gain law, spin-up lag, [fan] section."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tcawrist.model.fan import FanModel, simulate_thermal
from tcawrist.model.thermal import ThermalStep
from tcawrist.params import FanPlacement, ParameterError, load, loads, to_toml


@pytest.fixture(scope="module")
def step() -> ThermalStep:
    return ThermalStep.of(load("calibrated"), 0.1)


def test_step_with_unit_multiplier_is_step_bit_for_bit(step: ThermalStep) -> None:
    rng = np.random.default_rng(1)
    for _ in range(50):
        T = 25.0 + 120.0 * rng.random(3)
        P = 7.2 * rng.random(3)
        assert np.array_equal(step.step_with(T, P, np.ones(3)), step.step(T, P))
        assert np.array_equal(step.step_with(T, P, 1.0), step.step(T, P))
        assert np.array_equal(step.step_with(T, P, 1.7), step.step(T, P, 1.7))


def test_fans_off_equal_no_fans_bit_for_bit(step: ThermalStep) -> None:
    rng = np.random.default_rng(2)
    P = 2.0 * rng.random((200, 3))
    T0 = np.array([25.0, 60.0, 90.0])
    bare = simulate_thermal(step, None, P, None, T0)
    for placement in FanPlacement:
        fan = FanModel(0.7, 0.5, 0.5, 1.0, placement)
        off = simulate_thermal(step, fan, P, np.zeros((200, fan.count)), T0)
        assert np.array_equal(off.T, bare.T)
        assert np.array_equal(off.conductance, np.broadcast_to(step.lam, (200, 3)))
    manual = [T0]
    for k in range(200):
        manual.append(step.step(manual[-1], P[k]))
    assert np.array_equal(bare.T, np.asarray(manual))


def test_conductance_monotone_and_reaches_its_maximum() -> None:
    fan = FanModel(0.7, 0.5, 0.0, 1.0)
    lam0 = np.array([0.02, 0.0235, 0.03])
    duty = np.linspace(0.0, 1.0, 101)
    lam = np.array([fan.conductance(lam0, d) for d in duty])
    assert np.all(np.diff(lam, axis=0) > 0)
    assert np.array_equal(lam[0], lam0)
    np.testing.assert_allclose(lam[-1], lam0 * 1.7, rtol=1e-15)
    np.testing.assert_allclose(fan.conductance(lam0, 1.5), lam0 * 1.7, rtol=1e-15)  # clipped
    assert fan.gain(0.25) == pytest.approx(0.7 * 0.5)  # 0.25^0.5


def test_spin_up_lag_is_first_order() -> None:
    fan = FanModel(0.7, 0.5, 0.8, 1.0)
    h = 0.05
    s = np.zeros(1)
    t = 0.0
    for _ in range(32):  # 1.6 s = 2 tau
        s, _ = fan.speed_step(s, 1.0, h)
        t += h
    assert s[0] == pytest.approx(1.0 - math.exp(-t / 0.8), rel=1e-12)
    _, mean = fan.speed_step(np.zeros(1), 1.0, 0.8)
    assert mean[0] == pytest.approx(1.0 - (1.0 - math.exp(-1.0)), rel=1e-12)  # e^-1
    instant = FanModel(0.7, 0.5, 0.0, 1.0)
    assert instant.speed_step(np.zeros(1), np.array([0.4]), h)[0][0] == 0.4


def test_fan_cools_faster_and_shared_fan_cools_all() -> None:
    step = ThermalStep.of(load("calibrated"), 0.1)
    P = np.zeros((300, 3))
    T0 = np.full(3, 100.0)
    passive = simulate_thermal(step, None, P, None, T0)
    per = FanModel(0.7, 0.5, 0.5, 1.0)
    v = np.zeros((300, 3))
    v[:, 0] = 1.0
    run = simulate_thermal(step, per, P, v, T0)
    assert run.T[-1, 0] < passive.T[-1, 0]
    assert np.array_equal(run.T[:, 1:], passive.T[:, 1:])
    shared = FanModel(0.7, 0.5, 0.0, 1.0, FanPlacement.SHARED)
    run = simulate_thermal(step, shared, P, np.ones(300), T0)
    # with no lag, the time constant is C/(1.7 lambda): exact at the step instants
    tau = step.time_constant_s / 1.7
    np.testing.assert_allclose(run.T[-1] - 25.0, 75.0 * np.exp(-30.0 / tau), rtol=1e-9)
    assert run.fan_power.shape == (300, 1) and run.fan_power.max() == 1.0
    assert shared.electrical_power(0.5) == pytest.approx(0.125)


def test_fan_section_round_trip_and_errors() -> None:
    p = load("calibrated")
    assert p.fan is None and FanModel.of(p) is None
    text = to_toml(p) + '\n[fan]\nplacement = "shared"\nmax_gain = 0.7\nexponent = 0.5\n'
    q = loads(text)
    assert q.fan is not None and q.fan.count == 1 and q.fan.max_gain == 0.7
    assert loads(to_toml(q)) == q
    assert FanModel.of(q) == FanModel(0.7, 0.5, 0.5, 1.0, FanPlacement.SHARED)
    for bad, key in [('placement = "ceiling"', "fan.placement"),
                     ("max_gain = -0.1", "fan.max_gain"), ("exponent = 4", "fan.exponent"),
                     ("spin_up_s = -1", "fan.spin_up_s"),
                     ("power_W = 1e3", "fan.power_W"), ("gain = 1", "fan.gain")]:
        with pytest.raises(ParameterError, match=key.replace(".", r"\.")):
            loads(to_toml(p) + f"\n[fan]\n{bad}\n")
