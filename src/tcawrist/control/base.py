"""The controller interface shared by PID, NMPC, open loop (and later the arm).

A controller is reset once, then called once per control period with the time, the IMU
measurement and the reference, and returns the three TCA powers (W). What it did in that
call (solve time, iterations, status, prediction, fallback events) is returned alongside
in a :class:`StepRecord`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = ["Controller", "StepRecord", "Status", "Reference"]


class Status(StrEnum):
    """Outcome of one controller call."""

    OK = "ok"
    FALLBACK_SHIFTED = "fallback_shifted"  #: solver failed/timed out: shifted previous plan
    FALLBACK_ZERO = "fallback_zero"  #: solver failed, no plan left: zero power
    OPEN_LOOP = "open_loop"


@dataclass(frozen=True)
class Reference:
    """Reference at one instant and over a preview horizon.

    Attributes
    ----------
    theta, phi : float
        Reference pose now (rad).
    preview : ndarray | None
        Optional (p, 2) array of future ``(theta, phi)`` at the controller's prediction
        instants (used by NMPC).
    """

    theta: float
    phi: float
    preview: np.ndarray | None = None


@dataclass
class StepRecord:
    """What a controller did in one call."""

    u: np.ndarray
    status: Status = Status.OK
    solve_time_s: float = 0.0
    iterations: int = 0
    prediction: np.ndarray | None = None  #: predicted (theta, phi) trajectory, if any
    extra: dict[str, Any] = field(default_factory=dict)


@runtime_checkable
class Controller(Protocol):
    """One control law. ``dt`` is its control period (s)."""

    dt: float

    def reset(self) -> None:
        """Forget all internal state (integrators, warm starts, estimates)."""
        ...

    def __call__(self, t: float, measurement: tuple[float, float],
                 reference: Reference) -> StepRecord:
        """Compute the powers (W) for the period starting at ``t``.

        Parameters
        ----------
        t
            Time (s).
        measurement
            IMU reading ``(theta, phi)`` (rad).
        reference
            Desired pose now and (optionally) ahead.
        """
        ...
