"""Plants: what a controller acts on. `SimulatedPlant` is the digital twin in simulation.

Every plant offers the interface of :mod:`tcawrist.interfaces` (the rig in
:mod:`tcawrist.hardware.rig` implements it too): ``spec``, ``reset(x0)``, ``apply(u)``
(returns the powers actually applied), ``advance()`` (returns the measurement at the end
of the period) and ``t``.

A model with fans (a ``[fan]`` section) gives a plant with ``3 + n_fans`` channels: the
three heater powers (W), then the fan duties in [0, 1] (``PlantSpec.n_fans``); ``apply``
returns the duties the fans run at (0 for a fan the plant knows to be stalled).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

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
        Largest power a heater channel applies (W; default: the supply's
        ``P_max = V^2 / R``); e.g. a duty cap below 100 %.
    max_fan_duty
        Largest duty of a fan channel (models with fans only).
    stalled_fans
        Indices (0-based) of fans that do not turn: the plant drives them at duty 0 and
        reports 0 as applied, as a rig does that reads the fan's tachometer
        (docs/fans.md, "The guard with fans").
    """

    def __init__(self, model: WristModel, dt: float = 0.1, method: Method | str = "adaptive",
                 substeps: int = 20, imu: ImuModel | None = None, seed: int = 0,
                 max_power_W: float | None = None, max_fan_duty: float = 1.0,
                 stalled_fans: Sequence[int] = ()) -> None:
        self.model, self.dt = model, float(dt)
        self.integrator = IntervalIntegrator(model, dt, method, substeps)
        self.sensor = ImuSensor(imu, seed)
        self.seed = seed
        p_max = model.params.max_power_W if max_power_W is None else float(max_power_W)
        nf = model.n_fans
        self.n_fans = nf
        if nf:
            if not 0 < max_fan_duty <= 1:
                raise ValueError(f"max_fan_duty must be in (0, 1], got {max_fan_duty}")
            bad = [i for i in stalled_fans if not 0 <= int(i) < nf]
            if bad:
                raise ValueError(f"stalled_fans: fan index {bad[0]} out of range 0..{nf - 1}")
            limits = np.concatenate([np.full(3, p_max), np.full(nf, float(max_fan_duty))])
            self.spec = PlantSpec(dt=self.dt, n_modules=1, n_channels=3 + nf,
                                  max_power_W=limits, n_fans=nf)
        else:
            if stalled_fans:
                raise ValueError("stalled_fans: the model has no fans")
            self.spec = PlantSpec(dt=self.dt, n_modules=1, n_channels=3, max_power_W=p_max)
        self._p_max = self.spec.max_power_W
        self._running = np.ones(self.spec.n_channels)
        for i in stalled_fans:
            self._running[3 + int(i)] = 0.0
        self.stalled_fans = tuple(int(i) for i in stalled_fans)
        self.t = 0.0
        # one compiled call per period (RK4); holds the state in both coordinates
        self._stepper = self.integrator.stepper()
        self._u = np.zeros(self.spec.n_channels)

    @property
    def state(self) -> np.ndarray:
        """True polar state ``[theta, phi, dtheta, dphi, T1, T2, T3]`` (a copy)."""
        return self._stepper.x[:7].copy()

    @property
    def fan_speeds(self) -> np.ndarray:
        """True fan speeds (fraction of full; the applied duties where the model has no
        spin-up lag); empty without fans."""
        if self._stepper.x.size > 7:
            return self._stepper.x[7:].copy()
        return self._u[3:].copy()

    def _measure(self) -> np.ndarray:
        x = self._stepper.x
        return np.array(self.sensor.measure(float(x[0]), float(x[1])))

    def reset(self, x0: np.ndarray | None = None) -> np.ndarray:
        """Set the true state (default: at rest, straight, ambient) and the clock to 0.

        ``x0`` has 7 entries (fans at rest) or, for a model with fan speeds, ``model.n_x``.
        """
        x0 = self.model.rest_state() if x0 is None else np.asarray(x0, dtype=float)
        if x0.shape not in ((7,), (self.model.n_x,)):
            raise ValueError(f"x0 must have 7 entries, got shape {x0.shape}")
        self._stepper.reset(self.model.to_internal(self.model.full_state(x0)))
        self.t = 0.0
        self._u = np.zeros(self.spec.n_channels)
        self.sensor.reset(self.seed)
        return self._measure()

    def apply(self, u: np.ndarray) -> np.ndarray:
        """Hold ``u`` over the coming period; returns it clipped to ``[0, P_max]`` (heaters,
        W) and ``[0, max duty]`` (fans), with 0 for a stalled fan."""
        u = np.asarray(u, dtype=float)
        n = self.spec.n_channels
        if u.shape != (n,) or not all(map(math.isfinite, u.tolist())):
            what = "3 finite powers in W" if n == 3 else (
                f"3 finite powers in W and {self.n_fans} fan duties")
            raise ValueError(f"u must be {what}, got {u!r}")
        self._u = np.minimum(np.maximum(u, 0.0), self._p_max)
        if self.stalled_fans:
            self._u *= self._running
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
