"""Controllers on a plant with fans: heaters only (fans off), and the PID's fan policy.

A plant with fans has ``3 + n_fans`` channels (heater powers, then fan duties; docs/fans.md).

* :class:`HeatersOnly` runs any heater controller (PID, NMPC) on such a plant with the fans
  off: the passive baseline on the same plant.
* :class:`FanPid` is the fan policy a competent engineer puts around the per-TCA PID
  (:class:`~tcawrist.control.pid.PidController`): the fan of a TCA runs when that TCA's
  length error says "cool" — the TCA is shorter than the reference wants by more than
  ``on_mm``, i.e. hotter than needed, which no heater can undo — and stops once the error
  is back above ``-off_mm`` (hysteresis: no chatter on IMU noise). The PID keeps the
  heaters; its output is already zero while the TCA is too short. One shared fan runs
  while any TCA says "cool".
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from tcawrist.control.base import Reference, StepRecord
from tcawrist.interfaces import PlantSpec

__all__ = ["HeatersOnly", "FanPolicy", "FanPid", "heater_spec"]


def heater_spec(spec: PlantSpec) -> PlantSpec:
    """The heater part of a plant spec (the first ``n_heaters`` channels, no fans)."""
    if spec.n_fans == 0:
        return spec
    return replace(spec, n_channels=spec.n_heaters,
                   max_power_W=spec.max_power_W[:spec.n_heaters], n_fans=0)


class HeatersOnly:
    """A heater controller on a plant with ``n_fans`` fans, the fans off.

    Every attribute of the inner controller is reachable through this one (``model``,
    ``preview_times``, ``guard_time_scale``, ``seed_temperatures`` ...); ``attach`` gives
    it the heater part of the plant's spec and ``applied`` the heater powers.

    Parameters
    ----------
    inner
        The heater controller (returns 3 powers).
    n_fans
        Fan channels of the plant.
    """

    def __init__(self, inner: Any, n_fans: int) -> None:
        if n_fans < 1:
            raise ValueError(f"HeatersOnly: n_fans must be >= 1, got {n_fans}")
        self.inner = inner
        self.n_fans = int(n_fans)
        self.dt = inner.dt

    def __getattr__(self, name: str) -> Any:
        if name == "inner":  # not yet set (unpickling)
            raise AttributeError(name)
        return getattr(self.inner, name)

    def __repr__(self) -> str:
        return f"HeatersOnly({self.inner!r}, n_fans={self.n_fans})"

    def attach(self, spec: PlantSpec) -> None:
        """Pass the heater part of the plant's spec to the inner controller."""
        attach = getattr(self.inner, "attach", None)
        if attach is not None:
            attach(heater_spec(spec))

    def applied(self, u: np.ndarray) -> None:
        """Pass the applied heater powers to the inner controller."""
        hook = getattr(self.inner, "applied", None)
        if hook is not None:
            hook(np.asarray(u, float)[:-self.n_fans])

    def reset(self) -> None:
        """Reset the inner controller."""
        self.inner.reset()

    def __call__(self, t: float, measurement: Any, reference: Reference) -> StepRecord:
        """The inner controller's powers, then zero fan duty."""
        rec = self.inner(t, measurement, reference)
        rec.u = np.concatenate([np.asarray(rec.u, float).ravel(), np.zeros(self.n_fans)])
        return rec


@dataclass(frozen=True)
class FanPolicy:
    """Hysteresis of the PID's fan policy, on TCA length errors (mm).

    Attributes
    ----------
    on_mm
        A fan starts when its TCA is shorter than the reference wants by more than this.
    off_mm
        It stops once the TCA is shorter by less than this (``0 <= off_mm < on_mm``).
    duty
        Duty of a running fan (0..1].
    """

    on_mm: float = 0.5
    off_mm: float = 0.1
    duty: float = 1.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.on_mm) and math.isfinite(self.off_mm)
                and 0 <= self.off_mm < self.on_mm):
            raise ValueError(f"FanPolicy: need 0 <= off_mm < on_mm, got off {self.off_mm}, "
                             f"on {self.on_mm}")
        if not 0 < self.duty <= 1:
            raise ValueError(f"FanPolicy: duty must be in (0, 1], got {self.duty}")


class FanPid:
    """The per-TCA PID with the fan policy of :class:`FanPolicy` (module docstring).

    Parameters
    ----------
    pid
        A :class:`~tcawrist.control.pid.PidController` (its ``extra["error_mm"]`` drives
        the fans).
    n_fans
        3 (one fan per TCA) or 1 (one shared fan).
    policy
        Thresholds and duty.
    """

    def __init__(self, pid: Any, n_fans: int, policy: FanPolicy | None = None) -> None:
        if n_fans not in (1, 3):
            raise ValueError(f"FanPid: n_fans must be 1 or 3, got {n_fans}")
        self.pid = pid
        self.model = pid.model
        self.dt = pid.dt
        self.n_fans = int(n_fans)
        self.policy = policy or FanPolicy()
        self.max_duty = np.full(self.n_fans, self.policy.duty)
        self.reset()

    def __repr__(self) -> str:
        return f"FanPid({type(self.pid).__name__}, n_fans={self.n_fans}, {self.policy})"

    def attach(self, spec: PlantSpec) -> None:
        """Heater limits to the PID; run the fans at most at the plant's largest duty."""
        self.pid.attach(heater_spec(spec))
        self.max_duty = np.minimum(self.policy.duty, spec.max_power_W[spec.n_heaters:])

    def reset(self) -> None:
        """Reset the PID; fans off."""
        self.pid.reset()
        self.on = np.zeros(self.n_fans, dtype=bool)

    def __call__(self, t: float, measurement: Any, reference: Reference) -> StepRecord:
        """Heater powers of the PID, fan duties of the policy."""
        t0 = time.perf_counter()
        rec = self.pid(t, measurement, reference)
        e = np.asarray(rec.extra["error_mm"], float)  # > 0: too long (heat), < 0: cool
        cool = -e if self.n_fans == 3 else np.array([float(np.max(-e))])
        p = self.policy
        self.on = np.where(self.on, cool > p.off_mm, cool > p.on_mm)
        duty = np.where(self.on, self.max_duty, 0.0)
        rec.u = np.concatenate([np.asarray(rec.u, float), duty])
        rec.extra["fan_on"] = self.on.copy()
        rec.solve_time_s = time.perf_counter() - t0
        return rec
