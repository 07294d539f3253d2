"""The guard relaxed by a learned time-constant bound (docs/robust_control.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tcawrist import params
from tcawrist.control.loop import run_closed_loop
from tcawrist.control.safety import MIN_TIME_SCALE, ThermalGuard, relaxed_conductance_scale
from tcawrist.experiments.scenario import Scenario
from tcawrist.model.thermal import ThermalStep
from tcawrist.sim.sensors import ImuModel

CAL = params.load("calibrated")


def scaled(p: params.WristParams, **f: float) -> params.WristParams:
    t = p.tca
    names = {"k": "stiffness_N_per_m", "c": "thermal_force_N_per_K",
             "lam": "conductance_W_per_K", "cth": "thermal_mass_J_per_K"}
    return p.replace(tca={names[k]: getattr(t, names[k]) * v for k, v in f.items()})


@pytest.mark.parametrize(("r", "expected"), [
    (None, 0.7), (math.nan, 0.7), (-1.0, 0.7), (1.0, 0.7), (2.0, 0.7),  # no relaxation
    (0.5, 1.4), (0.7, 1.0), (0.1, 0.7 / MIN_TIME_SCALE)])
def test_relaxed_scale_is_the_mass_bound_over_the_time_bound(r, expected):
    assert relaxed_conductance_scale(0.7, 0.7, r) == pytest.approx(expected)


def _true_max(guard: ThermalGuard, plant: ThermalStep, time_scale: float, seed: int) -> float:
    """Requests through the guard into a plant (channel 1: full power all the time; 2 and
    3: random bursts and pauses); the plant's highest temperature."""
    rng = np.random.default_rng(seed)
    guard.reset()
    T = np.full(3, plant.ambient)
    hottest = plant.ambient
    for k in range(3000):
        guard.set_time_scale(time_scale)
        burst = rng.choice([0.0, 50.0]) * rng.random(2) if k % 40 < 25 else np.zeros(2)
        req = np.concatenate([[50.0], burst])
        u = guard.filter(req)
        guard.advance(u)
        T = plant.step(T, u)
        hottest = max(hottest, float(T.max()))
    return hottest


@pytest.mark.parametrize("seed", [0, 1])
def test_a_true_bound_keeps_every_plant_of_the_family_below_t_max(seed):
    """Plants with C_th >= 0.7 C_th0 and tau <= r tau0 (airflow: lambda up to 2.6x): the
    relaxed guard keeps them below T_max whatever is requested; a bound that claims a
    shorter time constant than the plant's does not (the test can fail)."""
    rng = np.random.default_rng(seed)
    nominal = ThermalStep.of(CAL, 0.1)
    t_max = CAL.supply.max_temperature_C
    for _ in range(6):
        c = rng.uniform(0.7, 1.3)
        lam = c / rng.uniform(0.38, 1.0)  # tau / tau0 in [0.38, 1]
        plant = ThermalStep(nominal.lam * lam, nominal.c_th * c, nominal.ambient, 0.1)
        tau = c / lam
        guard = ThermalGuard.for_model_error(CAL, 0.1, 0.3)
        assert _true_max(guard, plant, tau, seed) <= t_max + 1e-6
        assert guard.active_conductance_scale == pytest.approx(max(0.7, 0.7 / tau))
    # the lowest-mass plant with a bound 40 % too short: past T_max
    plant = ThermalStep(nominal.lam * 0.7 / 0.4, nominal.c_th * 0.7, nominal.ambient, 0.1)
    guard = ThermalGuard.for_model_error(CAL, 0.1, 0.3)
    assert _true_max(guard, plant, 0.4 * 0.6, seed) > t_max + 5.0


def test_reset_returns_to_the_guards_own_model():
    guard = ThermalGuard.for_model_error(CAL, 0.1, 0.3)
    hot = [149.8, 149.8, 149.8]  # near T_max: the bound is below P_max and shows the model
    guard.reset(hot)
    own = guard.limit().copy()
    assert np.all(own < guard.p_max)
    guard.set_time_scale(0.5)
    assert np.all(guard.limit() > own + 0.05) and guard.active_conductance_scale == 1.4
    guard.reset(hot)
    assert guard.active_conductance_scale == 0.7
    np.testing.assert_array_equal(guard.limit(), own)


def test_the_ekf_bound_starts_wide_and_closes_on_the_plants_time_constant():
    """An airflow plant (lambda x 1.5, tau / tau0 = 0.667): the adaptive NMPC's bound starts
    above 3 (nothing learned), ends within 20 % above 0.667; the loop hands it to the guard,
    which ends relaxed, and the true temperature stays below T_max."""
    sc = Scenario(model=CAL, plant=scaled(CAL, lam=1.5), controller="nmpc-adaptive",
                  trajectory="circle", trajectory_options=(("radius_deg", 25.0),
                                                           ("period_s", 60.0)),
                  imu=ImuModel(noise_deg=0.2), guard_model_error=0.3)
    ctrl, plant, ref, x0 = sc.build()
    assert ctrl.guard_time_scale() > 3.0
    guard = ThermalGuard.for_model_error(CAL, sc.dt_s, 0.3)
    res = run_closed_loop(ctrl, plant, ref, 60.0, x0=x0, guard=guard)
    r = ctrl.guard_time_scale()
    assert 1 / 1.5 <= r <= 1.2 / 1.5
    assert guard.active_conductance_scale == pytest.approx(0.7 / r, rel=0.01)
    assert float(np.max(res.x[:, 4:7])) <= CAL.supply.max_temperature_C + 1e-6
    # the OCP plans inside that guard: its bound follows the relaxed scale
    assert ctrl.ocp.guard_scale == pytest.approx(0.7 / r, rel=0.01)


def test_without_thermal_mass_learning_there_is_no_bound():
    sc = Scenario(model=CAL, controller="nmpc-ekf")
    ctrl = sc.build()[0]
    assert ctrl.guard_time_scale() is None


def test_a_remembered_estimate_cools_with_the_guards_own_model(tmp_path):
    """A rig restarted after a run whose guard was relaxed: the memory cools the TCAs at the
    guard's own (slower) rate, not at the learned one."""
    from tcawrist.control.safety import ThermalMemory

    now = [1000.0]
    memory = ThermalMemory(tmp_path / "thermal.json", clock=lambda: now[0])
    guard = ThermalGuard.for_model_error(CAL, 0.1, 0.3)
    memory.save([120.0, 90.0, 25.0])
    now[0] += 10.0
    own = memory.recall(guard)
    guard.set_time_scale(0.4)
    assert memory.recall(guard).tolist() == own.tolist()
    assert own[0] == pytest.approx(guard.base_thermal.cool(np.array([120.0] * 3), 10.0)[0])
    assert own[0] > guard.thermal.cool(np.array([120.0] * 3), 10.0)[0] + 5.0


def test_a_failing_controller_leaves_the_guard_on_its_own_model():
    """A controller that relaxed the guard and then raises: from that period on the guard
    is back on its own model (the bound came with the call that failed)."""
    from tcawrist.control.base import StepRecord
    from tcawrist.control.references import Circle
    from tcawrist.model import WristModel
    from tcawrist.sim import SimulatedPlant

    class Flaky:
        dt = 0.1

        def __init__(self):
            self.calls = 0

        def reset(self):
            self.calls = 0

        def guard_time_scale(self):
            return 0.5

        def __call__(self, t, measurement, reference):
            self.calls += 1
            if self.calls > 5:
                raise RuntimeError("solver lost")
            return StepRecord(u=np.full(3, 1.0))

    seen = []

    class Watch(ThermalGuard):
        def filter(self, u):
            seen.append(self.active_conductance_scale)
            return super().filter(u)

    guard = Watch(CAL, 0.1, 0.0, 0.7, 0.7)
    plant = SimulatedPlant(WristModel(CAL), method="rk4")
    run_closed_loop(Flaky(), plant, Circle(), 1.0, guard=guard)
    assert seen[:5] == [pytest.approx(1.4)] * 5
    assert seen[5:] == [pytest.approx(0.7)] * (len(seen) - 5)
