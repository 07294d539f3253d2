"""Plants: what a controller acts on. `SimulatedPlant` is the digital twin in simulation.

Every plant offers the same small interface (the hardware link in
:mod:`tcawrist.hardware` implements it too): ``reset(x0)``, ``step(u) -> (theta, phi)``
(apply the powers for one control period, then read the IMU) and ``dt``.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from tcawrist.model.wrist import WristModel
from tcawrist.sim.integrators import IntervalIntegrator, Method
from tcawrist.sim.sensors import ImuModel, ImuSensor

__all__ = ["Plant", "SimulatedPlant"]


@runtime_checkable
class Plant(Protocol):
    """The plant-facing interface shared by simulation and hardware."""

    dt: float

    def reset(self, x0: np.ndarray | None = None) -> tuple[float, float]:
        """Start a run; return the first measurement ``(theta, phi)`` (rad)."""
        ...

    def step(self, u: np.ndarray) -> tuple[float, float]:
        """Apply powers ``u`` (W) for one period; return the measurement at its end."""
        ...


class SimulatedPlant:
    """A wrist model integrated in time, with an IMU model on top.

    Parameters
    ----------
    model
        The plant's model (for a digital twin: built from a parameter set with a
        ``[twin]`` section, different from the controller's).
    dt
        Control period (s).
    method, substeps
        Integrator (see :class:`~tcawrist.sim.integrators.IntervalIntegrator`).
    imu
        IMU error model (default: perfect).
    seed
        Seed of the IMU noise.
    """

    def __init__(self, model: WristModel, dt: float = 0.1, method: Method | str = "adaptive",
                 substeps: int = 20, imu: ImuModel | None = None, seed: int = 0) -> None:
        self.model, self.dt = model, float(dt)
        self.integrator = IntervalIntegrator(model, dt, method, substeps)
        self.sensor = ImuSensor(imu, seed)
        self.seed = seed
        self.t = 0.0
        self._xi = model.to_internal(model.rest_state())

    @property
    def state(self) -> np.ndarray:
        """True polar state ``[theta, phi, dtheta, dphi, T1, T2, T3]``."""
        return self.model.to_polar(self._xi)

    def reset(self, x0: np.ndarray | None = None) -> tuple[float, float]:
        """Set the true state (default: at rest, straight, ambient) and the clock to 0."""
        x0 = self.model.rest_state() if x0 is None else np.asarray(x0, dtype=float)
        if x0.shape != (7,):
            raise ValueError(f"x0 must have 7 entries, got shape {x0.shape}")
        self._xi = self.model.to_internal(x0)
        self.t = 0.0
        self.sensor.reset(self.seed)
        x = self.state
        return self.sensor.measure(float(x[0]), float(x[1]))

    def step(self, u: np.ndarray) -> tuple[float, float]:
        """Hold ``u`` (W) for one period; return the IMU reading at its end."""
        u = np.asarray(u, dtype=float)
        if u.shape != (3,) or not np.all(np.isfinite(u)):
            raise ValueError(f"u must be 3 finite powers in W, got {u!r}")
        self._xi = self.integrator.step(self._xi, u)
        self.t += self.dt
        x = self.state
        return self.sensor.measure(float(x[0]), float(x[1]))
