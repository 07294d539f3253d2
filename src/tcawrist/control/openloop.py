"""`OpenLoopController`: powers from a function of time, behind the controller protocol.

It ignores the measurement and the reference; useful to replay the open-loop experiments
through :func:`tcawrist.control.loop.run_closed_loop` (and its :class:`ThermalGuard`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from tcawrist.control.base import Reference, Status, StepRecord

__all__ = ["OpenLoopController"]


class OpenLoopController:
    """Open-loop powers ``u = powers(t)`` (W).

    Parameters
    ----------
    powers
        Callable ``t -> [P1, P2, P3]`` (W), ``t`` in s.
    dt
        Control period (s).
    """

    def __init__(self, powers: Callable[[float], Any], dt: float = 0.1) -> None:
        if not callable(powers):
            raise TypeError(f"OpenLoopController: powers must be callable t -> u, got {powers!r}")
        if not dt > 0:
            raise ValueError(f"OpenLoopController: dt must be > 0 s, got {dt}")
        self.powers = powers
        self.dt = float(dt)

    def reset(self) -> None:
        """Nothing to forget."""

    def __call__(self, t: float, measurement: tuple[float, float],
                 reference: Reference) -> StepRecord:
        """The scheduled powers at ``t`` (W)."""
        u = np.asarray(self.powers(t), dtype=float).reshape(3)
        return StepRecord(u=u, status=Status.OPEN_LOOP)
