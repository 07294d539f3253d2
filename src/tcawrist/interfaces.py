"""The wires of the closed loop: what a plant offers and what flows between the blocks.

Every plant — the simulated twin (:class:`tcawrist.sim.SimulatedPlant`), the rig
(:class:`tcawrist.hardware.rig.RigPlant`) and, through it, the emulator — offers the same
interface to the one closed loop (:func:`tcawrist.control.loop.run_closed_loop`):

* ``spec`` — a :class:`PlantSpec`: control period, number of modules and channels, the
  largest power each channel can apply (after duty caps) and whether time is real;
* ``reset(x0=None) -> measurement`` — start a run, return the first measurement;
* ``apply(u) -> applied`` — command powers (W) for the coming period; returns what the
  actuator chain actually applies after its own limits (duty caps, ``P_max``);
* ``advance() -> measurement`` — let the period pass (integrate, or wait for the boundary)
  and return the measurement at its end;
* ``t`` — nominal time of the latest measurement (s), a whole multiple of ``dt``.

Optional: ``state`` (the true state, simulation only), ``telemetry()`` (per-period extra
log columns), ``diagnostics()`` (end-of-run statistics), ``stop()`` (command zero power
at once; hardware). A measurement is a flat array ``[theta_1, phi_1, ..., theta_n, phi_n]``
(rad) of the ``n`` module poses; a wrist has ``n = 1``, so it unpacks as ``theta, phi``.

This module imports nothing of the package: every layer may use it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["PlantSpec", "Plant", "PlantError"]


class PlantError(RuntimeError):
    """The plant cannot go on (a lost link, a stale sensor, a failed integration)."""


@dataclass(frozen=True)
class PlantSpec:
    """What the loop and the controllers need to know of a plant.

    Attributes
    ----------
    dt : float
        Control period (s).
    n_modules : int
        Poses measured (wrist modules).
    n_channels : int
        Input channels: the heaters first, then ``n_fans`` fan commands.
    max_power_W : ndarray (n_channels,)
        Largest power each heater channel can apply (W), after every limit of the actuator
        chain (supply, duty caps); for a fan channel, its largest duty (at most 1).
    realtime : bool
        True where time is real (the rig): controllers may then use wall-clock budgets.
    n_fans : int
        Fan channels, the last ``n_fans`` of the input: a PWM duty in ``[0, 1]`` each, not
        a power (docs/fans.md). 0: no fans (every plant without a ``[fan]`` section).
    """

    dt: float
    n_modules: int = 1
    n_channels: int = 3
    max_power_W: np.ndarray = field(default_factory=lambda: np.full(3, np.inf))
    realtime: bool = False
    n_fans: int = 0

    @property
    def n_heaters(self) -> int:
        """Heater channels (the first ``n_channels - n_fans``)."""
        return self.n_channels - self.n_fans

    def __post_init__(self) -> None:
        mp = np.asarray(self.max_power_W, float).reshape(-1)
        if mp.size == 1:
            mp = np.full(self.n_channels, float(mp[0]))
        if mp.shape != (self.n_channels,) or np.any(mp <= 0) or np.any(np.isnan(mp)):
            raise ValueError(f"PlantSpec: max_power_W must be {self.n_channels} powers > 0 W, "
                             f"got {self.max_power_W!r}")
        object.__setattr__(self, "max_power_W", mp)
        if not self.dt > 0:
            raise ValueError(f"PlantSpec: dt must be > 0 s, got {self.dt}")
        if not 0 <= self.n_fans < self.n_channels:
            raise ValueError(f"PlantSpec: n_fans must be in [0, n_channels), got "
                             f"{self.n_fans} of {self.n_channels} channels")
        if self.n_fans and np.any(mp[self.n_heaters:] > 1):
            raise ValueError(f"PlantSpec: a fan channel's largest duty is at most 1, got "
                             f"{mp[self.n_heaters:].tolist()}")


@runtime_checkable
class Plant(Protocol):
    """The plant-facing interface shared by simulation and hardware."""

    spec: PlantSpec
    t: float

    def reset(self, x0: np.ndarray | None = None) -> np.ndarray:
        """Start a run; return the first measurement (rad)."""
        ...

    def apply(self, u: np.ndarray) -> np.ndarray:
        """Command powers ``u`` (W) for the coming period; return the applied powers (W)."""
        ...

    def advance(self) -> np.ndarray:
        """Let the period pass; return the measurement at its end (rad)."""
        ...
