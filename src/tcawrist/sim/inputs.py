"""Open-loop input signals of the paper's experiments (Section V-B) and the CLI."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["OpenLoopInput"]


@dataclass(frozen=True)
class OpenLoopInput:
    """Power input ``t -> [P1, P2, P3]`` (W) driving some of the TCAs.

    ``sine``: ``P = A/2 (1 - cos(2 pi f t - psi_j))``, from 0 to the peak ``A``, with the
    driven TCAs' phases ``psi_j`` spread evenly (180° for two, 120° for three, as in
    EXP#3-#4 of the paper). ``step``: ``A`` from ``t = 0``. ``constant`` is the same as step.
    """

    shape: str = "sine"
    tcas: tuple[int, ...] = (1,)
    amplitude_W: float = 3.0
    freq_Hz: float = 1 / 60

    def __post_init__(self) -> None:
        if self.shape not in ("sine", "step", "constant"):
            raise ValueError(f"shape: expected sine, step or constant, got {self.shape!r}")
        if not self.tcas or any(i not in (1, 2, 3) for i in self.tcas):
            raise ValueError(f"tcas: expected TCA numbers among 1, 2, 3, got {self.tcas}")
        if self.amplitude_W < 0:
            raise ValueError("amplitude_W must be >= 0")

    def __call__(self, t: float) -> np.ndarray:
        u = np.zeros(3)
        n = len(self.tcas)
        for j, i in enumerate(self.tcas):
            if self.shape == "sine":
                psi = 2 * math.pi * j / n
                u[i - 1] = 0.5 * self.amplitude_W * (1 - math.cos(2 * math.pi * self.freq_Hz * t
                                                                   - psi))
            else:
                u[i - 1] = self.amplitude_W
        return u

    def label(self) -> str:
        """Short human-readable description."""
        which = "+".join(f"TCA{i}" for i in self.tcas)
        if self.shape == "sine":
            return f"sine {self.amplitude_W:g} W peak at {self.freq_Hz:.4g} Hz on {which}"
        return f"{self.shape} {self.amplitude_W:g} W on {which}"
