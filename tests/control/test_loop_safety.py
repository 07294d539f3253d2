"""Safety paths of the one closed loop, pinned so that deleting the line they protect fails.

Each test names the mutation it kills (docs/architecture.md lists them all).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from tcawrist import params
from tcawrist.control.base import Reference, Status, StepRecord
from tcawrist.control.loop import EventKind, run_closed_loop
from tcawrist.control.nmpc import NmpcController
from tcawrist.control.nmpc_config import NmpcConfig
from tcawrist.control.openloop import OpenLoopController
from tcawrist.control.references import Circle
from tcawrist.control.safety import ThermalGuard, ThermalMemory
from tcawrist.model import WristModel
from tcawrist.model.thermal import ThermalStep
from tcawrist.sim import SimulatedPlant
from tcawrist.sim.sensors import ImuModel, ImuSensor


@pytest.fixture(scope="module")
def paper() -> params.WristParams:
    return params.load("paper")


class _Raising:
    """Asks for 3 W on TCA 1, and raises in periods 5..9."""

    dt = 0.1

    def reset(self) -> None:
        self.k = 0

    def __call__(self, t: float, measurement, reference: Reference) -> StepRecord:  # noqa: ANN001
        self.k += 1
        if 6 <= self.k <= 10:
            raise RuntimeError("solver exploded")
        return StepRecord(u=np.array([3.0, 0.0, 0.0]))


class _NoStatePlant:
    """A plant without a true state (as the rig), over a simulated one."""

    def __init__(self, inner: SimulatedPlant) -> None:
        self.inner, self.spec = inner, inner.spec
        self.model = inner.model
        self.stopped = 0

    @property
    def t(self) -> float:
        return self.inner.t

    def reset(self, x0=None):  # noqa: ANN001, ANN201
        return self.inner.reset(x0)

    def apply(self, u):  # noqa: ANN001, ANN201
        return self.inner.apply(u)

    def advance(self):  # noqa: ANN201
        return self.inner.advance()

    def stop(self) -> None:
        self.stopped += 1


@pytest.mark.parametrize("has_state", [True, False])
def test_a_raising_controller_gets_zero_power_and_the_run_goes_on(paper, has_state) -> None:
    """Kills: an exception ending the run, or sending anything but zero, on either path."""
    sim = SimulatedPlant(WristModel(paper), method="rk4")
    plant = sim if has_state else _NoStatePlant(sim)
    res = run_closed_loop(_Raising(), plant, Circle(), 2.0, guard=ThermalGuard(paper, 0.1))
    assert res.completed and len(res.t) == 21
    assert [e.step for e in res.events] == [5, 6, 7, 8, 9]
    assert all(e.kind is EventKind.CONTROLLER_EXCEPTION for e in res.events)
    np.testing.assert_array_equal(res.u[5:10], 0.0)
    assert all(res.status[k] is Status.FALLBACK_ZERO for k in range(5, 10))
    np.testing.assert_allclose(res.u[10:20, 0], 3.0)  # and control resumes
    if not has_state:
        assert plant.stopped == 1  # zero power commanded at the end


def test_the_guard_holds_the_true_temperature_below_t_max(paper) -> None:
    """Kills: the thermal guard bypassed (full power would reach 330 °C)."""
    plant = SimulatedPlant(WristModel(paper), method="rk4")
    res = run_closed_loop(OpenLoopController(lambda t: [7.2, 7.2, 0.0]), plant, Circle(), 120.0)
    assert 149.0 < res.x[:, 4].max() <= 150.0 + 1e-6
    assert res.guard_clips > 0 and np.all(res.u[:-1, 0] <= 7.2)


class _SecretCap(SimulatedPlant):
    """A plant that applies at most 3 W per channel without saying so in its spec
    (a device-side per-channel cap the host did not set)."""

    def apply(self, u):  # noqa: ANN001, ANN201
        return super().apply(np.minimum(np.asarray(u, float), 3.0))


def test_the_estimator_follows_the_applied_input(paper) -> None:
    """Kills: the controller's estimator fed its commanded instead of the applied powers."""
    model = WristModel(paper)
    plant = _SecretCap(model, method="rk4")
    ctrl = NmpcController(model, NmpcConfig(output_bias_time_s=0.0))
    ref = Circle(radius_rad=math.radians(6.0), period_s=60.0)  # beyond reach: saturates
    res = run_closed_loop(ctrl, plant, ref, 20.0)
    assert np.max(res.u_requested) > 5.0 and np.max(res.u) <= 3.0 + 1e-12
    # the open-loop estimate is Eq. (1) driven by the applied powers, exactly
    step = ThermalStep.of(paper, 0.1)
    T = np.full(3, 25.0)
    for u in res.u[:-2]:  # the last call advanced with the period before it
        T = step.step(T, u)
    np.testing.assert_allclose(ctrl.estimator.temperatures, T, atol=1e-9)
    # ... which is also the plant's true temperature then (same thermal model)
    np.testing.assert_allclose(res.x[-2, 4:7], T, atol=1e-3)


def test_a_hot_rig_starts_from_the_remembered_estimate(paper, tmp_path) -> None:
    """Kills: the guard started at ambient right after a hot run."""
    now = [1000.0]
    memory = ThermalMemory(tmp_path / "thermal.json", clock=lambda: now[0])
    plant = SimulatedPlant(WristModel(paper), method="rk4")
    hot = run_closed_loop(OpenLoopController(lambda t: [7.2, 0.0, 0.0]), plant, Circle(), 60.0,
                          memory=memory)
    T_end = hot.temperature_estimate[-1]
    assert T_end[0] > 120.0
    now[0] += 10.0  # the next run starts 10 s later
    second = run_closed_loop(OpenLoopController(lambda t: [0.0, 0.0, 0.0]), plant, Circle(),
                             1.0, memory=memory)
    step = ThermalStep.of(paper, 0.1)
    expected = step.cool(T_end, 10.0)
    np.testing.assert_allclose(second.temperature_estimate[0], expected, rtol=1e-9)
    assert second.temperature_estimate[0, 0] > 100.0
    # a guard started hot clips full power sooner than a cold one
    def periods_to_clip(start) -> int:  # noqa: ANN001
        g = ThermalGuard(paper, 0.1)
        g.reset(start)
        k = 0
        while g.apply([7.2, 0.0, 0.0])[0] == 7.2:
            k += 1
        return k

    assert periods_to_clip(expected) < 0.5 * periods_to_clip(None)


def test_thermal_memory_errors_name_the_file(paper, tmp_path) -> None:
    bad = tmp_path / "m.json"
    bad.write_text("{not json")
    from tcawrist.control.safety import ThermalMemoryError

    with pytest.raises(ThermalMemoryError, match="m.json"):
        ThermalMemory(bad).recall(ThermalGuard(paper, 0.1))
    assert ThermalMemory(tmp_path / "none.json").recall(ThermalGuard(paper, 0.1)) is None


def test_imu_latency_delays_the_measurement() -> None:
    """Kills: IMU latency ignored."""
    s = ImuSensor(ImuModel(latency_steps=3, noise_deg=1e-9))
    out = [s.measure(math.radians(k), 0.0)[0] for k in range(8)]
    np.testing.assert_allclose(np.degrees(out[3:]), [0, 1, 2, 3, 4], atol=1e-6)
    np.testing.assert_allclose(np.degrees(out[:3]), 0.0, atol=1e-6)


def test_imu_bias_shifts_the_top_view() -> None:
    """Kills: IMU bias dropped."""
    s = ImuSensor(ImuModel(bias_deg=(1.0, -2.0)))
    th, ph = s.measure(0.0, 0.0)
    assert math.degrees(th) * math.cos(ph) == pytest.approx(1.0, abs=1e-12)
    assert math.degrees(th) * math.sin(ph) == pytest.approx(-2.0, abs=1e-12)
