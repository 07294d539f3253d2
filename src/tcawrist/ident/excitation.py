"""A designed open-loop excitation for identification, chosen from ``tau`` and ``T_max``.

Each TCA gets a raised sine at its own period, ``P_i(t) = A_i (1 - cos(2 pi t / T_i)) / 2``,
starting at zero power from rest:

* **periods** ``T_i = (2.5, 3.4, 4.6) tau`` (``tau = C_th / lambda`` of the start model):
  around the thermal corner, where the pose shows both the static gain ``c/(k lambda)``
  and the time constant; distinct and not harmonically related, so the three TCAs'
  effects are separable and ``phi`` sweeps all directions;
* **amplitudes** from the steady periodic temperature of Eq. (1) under a raised sine,
  ``dT_peak = A / (2 lambda) (1 + 1 / sqrt(1 + (omega tau)^2))``, which bounds the response
  from rest as well (a linear first-order system started below its periodic solution stays
  below it). ``A_i`` is the largest amplitude whose peak stays ``margin_K`` below ``T_max``
  for a TCA whose conductance is ``model_error`` lower than the model's, capped at the
  channel's power limit. The guard's estimate (the nominal model) then stays below
  ``T_max - margin_K`` by construction; on a rig the amplitudes are lowered further until
  the firmware's worst-case thermal bound (which heats with the lowest thermal mass and
  cools with the highest, so it ratchets up under a sine) peaks below its cut;
* **duration** at least 16 ``tau`` (600 s for the paper's 35 s), so that the fitted 70 %
  covers more than the 3 ``tau`` the thermal parameters need and about two periods of the
  slowest sine.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from tcawrist.params import WristParams

__all__ = ["Excitation", "design_excitation", "device_bound_peak_K", "device_cut_K",
           "PERIOD_FACTORS"]

#: Periods of the three raised sines in thermal time constants.
PERIOD_FACTORS: tuple[float, float, float] = (2.5, 3.4, 4.6)
#: Shortest default duration in thermal time constants, and in seconds.
MIN_DURATION_TAU = 16.0
MIN_DURATION_S = 600.0


@dataclass(frozen=True)
class Excitation:
    """Raised sines per TCA (SI).

    Attributes
    ----------
    periods_s : tuple of float
        Period of each TCA's sine (s).
    amplitudes_W : tuple of float
        Peak power of each (W); the power runs from 0 to this.
    duration_s : float
        Length of the experiment (s).
    time_constant_s : float
        ``tau`` of the model it was designed for (s).
    peak_temperature_C : tuple of float
        Highest temperature of each TCA the model predicts (°C, the guard's estimate).
    limit_C : float
        ``T_max - margin_K`` (°C).
    """

    periods_s: tuple[float, float, float]
    amplitudes_W: tuple[float, float, float]
    duration_s: float
    time_constant_s: float
    peak_temperature_C: tuple[float, float, float]
    limit_C: float

    def powers(self, t: float) -> np.ndarray:
        """Powers at ``t`` (W); zero after the end."""
        if t >= self.duration_s:
            return np.zeros(3)
        A = np.asarray(self.amplitudes_W)
        T = np.asarray(self.periods_s)
        return 0.5 * A * (1.0 - np.cos(2.0 * math.pi * t / T))

    def __call__(self, t: float) -> np.ndarray:
        """Same as :meth:`powers` (an input function of :func:`tcawrist.sim.simulate`)."""
        return self.powers(t)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {"kind": "raised sine per TCA", "periods_s": list(self.periods_s),
                "amplitudes_W": list(self.amplitudes_W), "duration_s": self.duration_s,
                "time_constant_s": self.time_constant_s,
                "peak_temperature_C": list(self.peak_temperature_C), "limit_C": self.limit_C}


def device_bound_peak_K(powers_W: np.ndarray, full_power_W: float,
                        device: Mapping[str, float], dt: float) -> np.ndarray:
    """Peak rise (K above its ambient) of the firmware's worst-case thermal bound.

    The bound of ``docs/hardware.md`` ("Device thermal limit") as the host tracks it
    (:class:`~tcawrist.hardware.therm.HostBoundLimiter`): ``powers_W`` is ``(n, channels)``
    at period ``dt``, ``duty = P / full_power_W``.
    """
    from tcawrist.hardware.therm import HostBoundLimiter

    bound = HostBoundLimiter(powers_W.shape[1], full_power_W, dt, dict(device))
    peak = np.zeros(powers_W.shape[1])
    for row in powers_W:
        bound.advance(row)
        peak = np.maximum(peak, bound.rise)
    return peak


def device_cut_K(device: Mapping[str, float]) -> float:
    """Rise of the device bound at which the firmware cuts a channel (K)."""
    from tcawrist.hardware.therm import ThermalBound

    return ThermalBound(1, dict(device)).cut_K


def design_excitation(params: WristParams, duration_s: float | None = None,
                      margin_K: float = 20.0, model_error: float = 0.3,
                      max_power_W: float | None = None,
                      device: Mapping[str, float] | None = None,
                      full_power_W: float | None = None,
                      device_margin_K: float = 5.0) -> Excitation:
    """Design the identification experiment for a parameter set (see the module docstring).

    Parameters
    ----------
    params
        The start model (its ``tau``, ``lambda``, ``T_amb``, ``T_max``, ``P_max``).
    duration_s
        Experiment length (s); default ``max(600 s, 16 tau)``.
    margin_K
        Distance kept below ``T_max`` (K).
    model_error
        Fraction by which the real conductance may be lower than the model's (0.3: the
        amplitudes stay safe for a TCA that cools 30 % worse).
    max_power_W
        Power limit of a channel (W; default ``P_max`` of the parameters).
    device
        The firmware's worst-case thermal constants (``tcawrist.hardware.emulator.THERM``,
        the defaults of ``firmware/src/config.h``): the amplitudes are lowered until that
        bound, started at its ambient, peaks ``device_margin_K`` below its cut, so the
        device's own limit never cuts the experiment.
    full_power_W
        Power at 100 % duty (W; default ``P_max`` of the parameters), for the device bound.
    device_margin_K
        Distance kept below the device's cut (K).

    Raises
    ------
    ValueError
        A margin that leaves no room above ambient, a bad model error or duration.
    """
    tau = params.thermal_time_constant_s
    T_amb = params.environment.ambient_C
    limit = params.supply.max_temperature_C - margin_K
    if not limit > T_amb + 5.0:
        raise ValueError(f"--margin-K: T_max - margin = {limit:g} °C leaves less than 5 K above "
                         f"ambient ({T_amb:g} °C); lower the margin")
    if not 0 <= model_error < 1:
        raise ValueError(f"--model-error: must be in [0, 1), got {model_error}")
    dur = max(MIN_DURATION_S, MIN_DURATION_TAU * tau) if duration_s is None else duration_s
    if not (math.isfinite(dur) and dur > 0):
        raise ValueError(f"--duration: must be a finite time > 0 s, got {dur}")
    p_cap = params.max_power_W if max_power_W is None else float(max_power_W)
    if not p_cap > 0:
        raise ValueError(f"--max-power: must be > 0 W, got {max_power_W}")
    lam = np.asarray(params.effective_tca()["lam"])
    periods = tuple(f * tau for f in PERIOD_FACTORS)
    amps, peaks = [], []
    for i, T in enumerate(periods):
        shape = 1.0 + 1.0 / math.sqrt(1.0 + (2.0 * math.pi * tau / T) ** 2)
        a = min(p_cap, 2.0 * lam[i] * (1.0 - model_error) * (limit - T_amb) / shape)
        amps.append(float(a))
        peaks.append(float(T_amb + a / (2.0 * lam[i]) * shape))
    if device is not None:
        full = params.max_power_W if full_power_W is None else float(full_power_W)
        dt = 0.1
        t = dt * np.arange(int(math.ceil(dur / dt)))
        shapes = 0.5 * (1.0 - np.cos(2.0 * math.pi * t[:, None] / np.asarray(periods)))
        cut = device_cut_K(device) - device_margin_K
        for i in range(3):
            lo, hi = 0.0, amps[i]
            if device_bound_peak_K(shapes[:, i:i + 1] * hi, full, device, dt)[0] > cut:
                for _ in range(30):  # bisection on the amplitude
                    mid = 0.5 * (lo + hi)
                    if device_bound_peak_K(shapes[:, i:i + 1] * mid, full, device, dt)[0] > cut:
                        hi = mid
                    else:
                        lo = mid
                scale = lo / amps[i]
                amps[i] = lo
                peaks[i] = T_amb + (peaks[i] - T_amb) * scale
    return Excitation(periods_s=periods, amplitudes_W=tuple(amps),  # type: ignore[arg-type]
                      duration_s=float(dur), time_constant_s=float(tau),
                      peak_temperature_C=tuple(peaks), limit_C=float(limit))  # type: ignore[arg-type]
