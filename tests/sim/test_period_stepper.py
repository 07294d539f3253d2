"""The compiled RK4 period and the plant's stepper: same numbers as the per-step path."""

from __future__ import annotations

import math
import platform

import casadi as ca
import numpy as np
import pytest

from tcawrist.model import WristModel
from tcawrist.sim import ImuModel, SimulatedPlant
from tcawrist.sim.integrators import IntegrationError, IntervalIntegrator, PeriodStepper
from tcawrist.sim.sensors import ImuSensor

X86 = platform.machine().lower() in ("x86_64", "amd64")


def _states(model: WristModel, n: int = 60, seed: int = 0) -> list[np.ndarray]:
    """Polar states over the workspace, with the edge cases theta = 0 and phi near 0/2 pi."""
    rng = np.random.default_rng(seed)
    out = [model.rest_state(), model.rest_state(0.2, 0.0),
           model.rest_state(0.2, np.nextafter(2 * np.pi, 0.0)), model.rest_state(0.3, 1e-300)]
    for _ in range(n):
        x = model.rest_state(rng.uniform(0, 0.6), rng.uniform(0, 2 * np.pi))
        x[2:4] = rng.normal(size=2) * 0.3
        x[4:] += rng.uniform(0, 50, 3)
        out.append(x)
    x = model.rest_state()
    x[2:4] = 0.1, -0.2  # straight but moving: the rate branch at theta = 0
    out.append(x)
    return out


def test_period_function_is_substeps_rk4_steps(model: WristModel) -> None:
    one = model.rk4_step
    period = model.rk4_period(20)
    rng = np.random.default_rng(1)
    for x in _states(model, 20):
        xi, u = model.to_internal(x), rng.uniform(0, 7, 3)
        want = ca.DM(xi)
        for _ in range(20):
            want = one(want, u, model.p, 0.005)
        got = np.asarray(period(xi, u, model.p, 0.005)).ravel()
        want = np.asarray(want).ravel()
        if X86:  # same operations, no contraction: bit-identical
            assert np.array_equal(got, want)
        else:
            assert np.allclose(got, want, rtol=1e-13, atol=1e-15)


def test_stepper_state_matches_the_model_conversion(model: WristModel,
                                                   paper_model: WristModel) -> None:
    for m in (model, paper_model):
        st = PeriodStepper(IntervalIntegrator(m, 0.1, "rk4"))
        for x in _states(m):
            st.reset(m.to_internal(x))
            want = m.to_polar(st.xi)
            assert np.array_equal(st.x[:2], want[:2])  # the measured pose: bit for bit
            assert np.allclose(st.x, want, rtol=1e-14, atol=1e-15)
            assert np.array_equal(st.x[4:], want[4:])


@pytest.mark.parametrize("method", ["rk4", "adaptive"])
def test_stepper_matches_step(model: WristModel, method: str) -> None:
    integ = IntervalIntegrator(model, 0.1, method)
    st = integ.stepper()
    xi = model.to_internal(model.rest_state())
    st.reset(xi)
    for k in range(15):
        u = np.array([3.0, 1.0 + 0.1 * k, 0.0])
        xi = integ.step(xi, u)
        st.advance(u)
        assert np.array_equal(st.xi, xi)
        assert np.allclose(st.x, model.to_polar(xi), rtol=1e-14, atol=1e-15)


def test_a_nonfinite_period_raises_and_keeps_the_state(model: WristModel) -> None:
    st = IntervalIntegrator(model, 0.1, "rk4").stepper()
    st.advance(np.array([2.0, 0.0, 0.0]))
    xi, x = st.xi.copy(), st.x.copy()
    with pytest.raises(IntegrationError, match="NaN"):
        st.advance(np.array([math.nan, 0.0, 0.0]))
    assert np.array_equal(st.xi, xi) and np.array_equal(st.x, x)


def test_plant_state_is_a_copy_and_the_perfect_imu_is_the_true_pose(model: WristModel) -> None:
    plant = SimulatedPlant(model, method="rk4")
    plant.reset()
    y = plant.step(np.array([4.0, 0.0, 1.0]))
    x = plant.state
    assert np.array_equal(y, x[:2])
    x[0] = 99.0
    assert plant.state[0] != 99.0


def test_sensor_notices_a_replaced_model() -> None:
    s = ImuSensor(seed=3)
    assert s.measure(0.1, 0.2) == (0.1, 0.2)
    s.model = ImuModel(bias_deg=(1.0, 0.0))
    th, _ = s.measure(0.1, 0.0)
    assert th == pytest.approx(0.1 + math.radians(1.0))
