"""Plants: what a controller acts on. `SimulatedPlant` is the digital twin in simulation.

Every plant offers the interface of :mod:`tcawrist.interfaces` (the rig in
:mod:`tcawrist.hardware.rig` implements it too): ``spec``, ``reset(x0)``, ``apply(u)``
(returns the powers actually applied), ``advance()`` (returns the measurement at the end
of the period) and ``t``.
"""

from __future__ import annotations

import math

import numpy as np

from tcawrist.interfaces import Plant, PlantSpec
from tcawrist.model.wrist import WristModel
from tcawrist.sim.integrators import IntervalIntegrator, Method
from tcawrist.sim.sensors import ImuModel, ImuSensor

__all__ = ["Plant", "SimulatedPlant"]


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
    max_power_W
        Largest power a channel applies (W; default: the supply's ``P_max = V^2 / R``);
        e.g. a duty cap below 100 %.
    """

    def __init__(self, model: WristModel, dt: float = 0.1, method: Method | str = "adaptive",
                 substeps: int = 20, imu: ImuModel | None = None, seed: int = 0,
                 max_power_W: float | None = None) -> None:
        self.model, self.dt = model, float(dt)
        self.integrator = IntervalIntegrator(model, dt, method, substeps)
        self.sensor = ImuSensor(imu, seed)
        self.seed = seed
        p_max = model.params.max_power_W if max_power_W is None else float(max_power_W)
        self.spec = PlantSpec(dt=self.dt, n_modules=1, n_channels=3, max_power_W=p_max)
        self._p_max = self.spec.max_power_W
        self.t = 0.0
        # one compiled call per period (RK4); holds the state in both coordinates
        self._stepper = self.integrator.stepper()
        self._u = np.zeros(3)

    @property
    def state(self) -> np.ndarray:
        """True polar state ``[theta, phi, dtheta, dphi, T1, T2, T3]`` (a copy)."""
        return self._stepper.x.copy()

    def _measure(self) -> np.ndarray:
        x = self._stepper.x
        return np.array(self.sensor.measure(float(x[0]), float(x[1])))

    def reset(self, x0: np.ndarray | None = None) -> np.ndarray:
        """Set the true state (default: at rest, straight, ambient) and the clock to 0."""
        x0 = self.model.rest_state() if x0 is None else np.asarray(x0, dtype=float)
        if x0.shape != (7,):
            raise ValueError(f"x0 must have 7 entries, got shape {x0.shape}")
        self._stepper.reset(self.model.to_internal(x0))
        self.t = 0.0
        self._u = np.zeros(3)
        self.sensor.reset(self.seed)
        return self._measure()

    def apply(self, u: np.ndarray) -> np.ndarray:
        """Hold ``u`` (W) over the coming period; returns it clipped to ``[0, P_max]``."""
        u = np.asarray(u, dtype=float)
        if u.shape != (3,) or not all(map(math.isfinite, u.tolist())):
            raise ValueError(f"u must be 3 finite powers in W, got {u!r}")
        self._u = np.minimum(np.maximum(u, 0.0), self._p_max)
        return self._u.copy()

    def advance(self) -> np.ndarray:
        """Integrate one period under the applied powers; return the IMU reading at its end."""
        self._stepper.advance(self._u)
        self.t += self.dt
        return self._measure()

    def step(self, u: np.ndarray) -> np.ndarray:
        """:meth:`apply` then :meth:`advance`."""
        self.apply(u)
        return self.advance()
