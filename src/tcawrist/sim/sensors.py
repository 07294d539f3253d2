"""Sensor models: the IMU on the end plate as seen by a controller.

The IMU measures the end plate's orientation; we model its errors on the *top-view*
components ``(theta cos phi, theta sin phi)`` (rad), which are regular at ``theta = 0``
(errors on ``phi`` itself would blow up there): additive Gaussian noise, a constant bias
and quantization, plus a pure latency of whole control periods. The default is a perfect
sensor (the nominal model).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

__all__ = ["ImuModel", "ImuSensor"]


@dataclass(frozen=True)
class ImuModel:
    """IMU error model (user-facing units: degrees).

    Attributes
    ----------
    noise_deg
        Standard deviation of white noise on each top-view component.
    bias_deg
        Constant bias on ``(theta cos phi, theta sin phi)``.
    quantization_deg
        Resolution of each top-view component (0 = none).
    latency_steps
        Delay of the measurement in control periods.
    """

    noise_deg: float = 0.0
    bias_deg: tuple[float, float] = (0.0, 0.0)
    quantization_deg: float = 0.0
    latency_steps: int = 0

    def __post_init__(self) -> None:
        if self.noise_deg < 0 or self.quantization_deg < 0:
            raise ValueError("ImuModel: noise_deg and quantization_deg must be >= 0")
        if self.latency_steps < 0:
            raise ValueError("ImuModel: latency_steps must be >= 0")

    @property
    def is_perfect(self) -> bool:
        """True if the sensor returns the true pose."""
        return self == ImuModel()


class ImuSensor:
    """A stateful, seeded instance of an :class:`ImuModel`."""

    def __init__(self, model: ImuModel | None = None, seed: int = 0) -> None:
        self.model = model or ImuModel()
        self._rng = np.random.default_rng(seed)
        self._buf: deque[tuple[float, float]] = deque()
        self._checked: ImuModel | None = None  # the model `_perfect` was computed for
        self._perfect = False

    def reset(self, seed: int | None = None) -> None:
        """Clear the latency buffer (and reseed if asked)."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._buf.clear()

    def measure(self, theta: float, phi: float) -> tuple[float, float]:
        """Return the measured ``(theta, phi)`` (rad) for the true pose."""
        m = self.model
        if m is not self._checked:  # `is_perfect` compares dataclasses: once per model
            self._checked, self._perfect = m, m.is_perfect
        if self._perfect:
            return theta, phi
        d = math.radians(1.0)
        px = theta * math.cos(phi) + m.bias_deg[0] * d + m.noise_deg * d * self._rng.normal()
        py = theta * math.sin(phi) + m.bias_deg[1] * d + m.noise_deg * d * self._rng.normal()
        if m.quantization_deg > 0:
            qz = m.quantization_deg * d
            px, py = qz * round(px / qz), qz * round(py / qz)
        self._buf.append((math.hypot(px, py), math.atan2(py, px) % (2 * math.pi)))
        while len(self._buf) > m.latency_steps + 1:
            self._buf.popleft()
        return self._buf[0]
