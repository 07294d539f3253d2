"""The paper's PID baseline (Section V-D), one PID per TCA on its own length error.

The paper feeds "the Euclidean norm of the difference between two TCA length vectors"
(inverse kinematics of the reference and of the IMU pose) to a PID with ``Kp = 48``,
``Ki = 0.05``, ``Kd = 7.2`` at 10 Hz whose output is the three TCA powers. A norm is one
non-negative number and cannot say which TCA to heat, so we read it per TCA
(docs/control.md): TCA ``i`` has the error

    e_i = L_i(measured pose) - L_i(reference pose)      in mm

(positive: the TCA is too long and must contract, i.e. be heated) and the power

    P_i = clip(P_bias + Kp e_i + Ki I_i + Kd d_i, 0, P_max)

with ``I_i`` the integral of ``e_i`` (mm s) and ``d_i`` the derivative (mm/s), of the
*measured* length by default (no derivative kick when the reference jumps) or of the
error. The integral uses conditional integration (it is frozen while the output is
saturated and the error would push it further) and is bounded so that
``|Ki I_i| <= P_max``. The norm of the three errors is reported in ``extra["error_norm_mm"]``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from tcawrist.control.base import Reference, Status, StepRecord
from tcawrist.interfaces import PlantSpec
from tcawrist.model import WristModel

__all__ = ["Derivative", "PidGains", "PidController"]


class Derivative(StrEnum):
    """What the D term differentiates."""

    MEASUREMENT = "measurement"  #: d/dt of the measured TCA length (default)
    ERROR = "error"  #: d/dt of the length error


@dataclass(frozen=True)
class PidGains:
    """Gains of the per-TCA PID, on length errors in mm and powers in W.

    Attributes
    ----------
    kp_W_per_mm
        Proportional gain (paper: 48).
    ki_W_per_mm_s
        Integral gain (paper: 0.05).
    kd_W_s_per_mm
        Derivative gain (paper: 7.2).
    bias_W
        Power added to every channel (W), 0 by default.
    derivative
        Differentiate the measurement (default) or the error.
    derivative_filter_s
        Time constant of a first-order low-pass filter on the D term (s); 0 (the paper's):
        none. With IMU noise an unfiltered D term is mostly noise (0.2° is ~0.18 mm of
        length, ~8.6 W of the paper's P term).
    """

    kp_W_per_mm: float = 48.0
    ki_W_per_mm_s: float = 0.05
    kd_W_s_per_mm: float = 7.2
    bias_W: float = 0.0
    derivative: Derivative = Derivative.MEASUREMENT
    derivative_filter_s: float = 0.0

    @classmethod
    def tuned(cls, record: str = "pid_tuned.json") -> PidGains:
        """The gains tuned on the nominal `calibrated` twin (scripts/tune_pid.py)."""
        import json
        from importlib import resources

        d = json.loads((resources.files("tcawrist") / "presets" / record).read_text())
        return cls(**d["gains"])

    def __post_init__(self) -> None:
        for name in ("kp_W_per_mm", "ki_W_per_mm_s", "kd_W_s_per_mm", "bias_W",
                     "derivative_filter_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"PidGains.{name}: must be finite and >= 0, got {v!r}")
        object.__setattr__(self, "derivative", Derivative(self.derivative))


class PidController:
    """Per-TCA PID on TCA-length errors (the paper's baseline, see the module docstring).

    Parameters
    ----------
    model
        The controller's model: its geometry gives the inverse kinematics, its
        parameter set ``P_max``.
    gains
        :class:`PidGains` (default: the paper's).
    dt
        Control period (s); the paper's 0.1 s (10 Hz).
    """

    def __init__(self, model: WristModel, gains: PidGains | None = None, dt: float = 0.1) -> None:
        if not dt > 0:
            raise ValueError(f"PidController: dt must be > 0 s, got {dt}")
        self.model = model
        self.gains = gains or PidGains()
        self.dt = float(dt)
        self.p_max = model.params.max_power_W
        if self.gains.bias_W > self.p_max:
            raise ValueError(f"PidController: bias_W = {self.gains.bias_W:g} W exceeds P_max = "
                             f"{self.p_max:g} W")
        self.reset()

    def attach(self, spec: PlantSpec) -> None:
        """Saturate at what the plant can apply: ``min(P_max, spec.max_power_W)`` per channel."""
        self.p_max = np.minimum(self.model.params.max_power_W,
                                np.asarray(spec.max_power_W, float).reshape(3))

    def reset(self) -> None:
        """Zero the integrators and forget the previous sample."""
        self.integral_mm_s = np.zeros(3)
        self._prev: np.ndarray | None = None
        self._d = np.zeros(3)

    def lengths_mm(self, theta: float, phi: float) -> np.ndarray:
        """TCA lengths (mm) at a pose (inverse kinematics, Eqs. 4-6)."""
        return 1e3 * np.asarray(self.model.lengths(theta, phi), float).reshape(3)

    def __call__(self, t: float, measurement: tuple[float, float],
                 reference: Reference) -> StepRecord:
        """Powers (W) for the period starting at ``t``."""
        t0 = time.perf_counter()
        g = self.gains
        meas = self.lengths_mm(*measurement)
        ref = self.lengths_mm(reference.theta, reference.phi)
        e = meas - ref
        track = meas if g.derivative is Derivative.MEASUREMENT else e
        d = np.zeros(3) if self._prev is None else (track - self._prev) / self.dt
        self._prev = track
        if g.derivative_filter_s > 0:
            self._d = self._d + self.dt / (g.derivative_filter_s + self.dt) * (d - self._d)
            d = self._d
        base = g.bias_W + g.kp_W_per_mm * e + g.kd_W_s_per_mm * d
        cand = self.integral_mm_s + e * self.dt
        raw = base + g.ki_W_per_mm_s * cand
        # conditional integration: freeze where saturated and the error pushes further out
        wind = ((raw > self.p_max) & (e > 0)) | ((raw < 0) & (e < 0))
        integ = np.where(wind, self.integral_mm_s, cand)
        if g.ki_W_per_mm_s > 0:
            bound = self.p_max / g.ki_W_per_mm_s
            integ = np.clip(integ, -bound, bound)
        self.integral_mm_s = integ
        unclipped = base + g.ki_W_per_mm_s * integ
        u = np.clip(unclipped, 0.0, self.p_max)
        return StepRecord(
            u=u, status=Status.OK, solve_time_s=time.perf_counter() - t0,
            extra={"error_mm": e, "error_norm_mm": float(np.linalg.norm(e)),
                   "integral_mm_s": integ.copy(), "unclipped_W": unclipped})
