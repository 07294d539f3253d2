"""`FanGuard`: the thermal guard of a wrist with fans (docs/fans.md, "The guard with fans").

The plant has ``3 + n_fans`` channels: the heater powers (W), then the fan duties (0..1).
The guard keeps what :class:`~tcawrist.control.safety.ThermalGuard` does for the heaters and
adds the fans:

* **fan channels** are clipped to ``[0, max duty]``; a NaN or infinite fan command becomes
  the full duty (cooling is the safe side);
* **heaters** are capped with the exact bound of the thermal step
  (:meth:`~tcawrist.model.thermal.ThermalStep.power_bound`) on the guard's temperature
  estimate, with **no** fan cooling credited in the coming period (its duty is not yet
  known to have been applied: a fan may stall);
* the **estimate** advances with the heater powers and fan duties the plant reports as
  *applied*, crediting fan cooling conservatively: the multiplier ``1 + credit g_i`` of
  the model's fan law at a lower bound of the fan speed, ``credit`` (default 0.8) of the
  model's gain.

The lower bound of the speed rises toward the applied duty ``spin_up_factor`` (default 2)
times slower than the model's spin-up lag and drops to a lower duty at once (no credit for
a fan spinning down: a stalled rotor stops at once). The assumptions under which the
estimate stays an upper bound of the true temperature (documented and tested):

* every fan cools its own TCA with at least ``credit`` of the model's gain
  ``g_max s^m``: ``credit = 0.8`` covers the twin's fan-to-fan spread (down to 0.92)
  with 5 % of each fan's gain going to each neighbour (own share 0.9):
  ``0.92 x 0.9 = 0.83``; :meth:`FanGuard.for_model_error` multiplies it by ``1 - e``
  (``e = 0.3``: 0.56, safe for fans 30 % weaker than the model as well);
* a fan that does not turn is reported by the plant as applied duty 0 (a rig reads its
  tachometer; :class:`~tcawrist.sim.plant.SimulatedPlant` with ``stalled_fans``). A fan
  that may stop unseen (no tachometer) must be given ``credit = 0``: this guard is then
  the passive guard, whatever the fans do.

:meth:`ThermalGuard.set_time_scale` works unchanged: it replaces the still-air step that
the fan multiplier scales.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from tcawrist.control.safety import ThermalGuard
from tcawrist.model.fan import FanModel
from tcawrist.model.thermal import ThermalStep
from tcawrist.params import WristParams

__all__ = ["FanGuard", "DEFAULT_FAN_CREDIT", "DEFAULT_SPIN_UP_FACTOR"]

#: Fraction of the model's fan gain the guard credits (module docstring).
DEFAULT_FAN_CREDIT = 0.8
#: The guard's lower bound of the fan speed rises this many times slower than the model's.
DEFAULT_SPIN_UP_FACTOR = 2.0


class FanGuard(ThermalGuard):
    """Per-channel limiter of heater powers and fan duties (see the module docstring).

    Parameters
    ----------
    params
        Parameter set of the controller's model, with a ``[fan]`` section.
    dt, margin_K, conductance_scale, thermal_mass_scale
        As :class:`~tcawrist.control.safety.ThermalGuard` (heaters).
    credit
        Fraction of the model's fan gain credited to the estimate, in [0, 1] (default 0.8:
        the twin's spread and coupling; 0 for fans that may stop unseen).
    spin_up_factor
        The guard's spin-up lag is this many times the model's (>= 1).
    max_duty
        Largest fan duty (a fan channel's limit; lowered by :meth:`set_power_limits`).

    Attributes
    ----------
    n_channels : int
        Input channels: ``n_heaters`` heaters, then ``n_fans`` fans.
    n, n_heaters, n_fans : int
        Thermal channels (``n = n_heaters``, as in :class:`ThermalGuard`, so that
        :class:`~tcawrist.control.safety.ThermalMemory` keeps working), fans.
    temperatures : ndarray (n_heaters,)
        Temperature estimate (°C).
    fan_speed_bound : ndarray (n_fans,)
        Lower bound of the fan speeds (fraction of full).
    """

    def __init__(self, params: WristParams, dt: float = 0.1, margin_K: float = 0.0,
                 conductance_scale: float = 1.0, thermal_mass_scale: float = 1.0, *,
                 credit: float = DEFAULT_FAN_CREDIT,
                 spin_up_factor: float = DEFAULT_SPIN_UP_FACTOR,
                 max_duty: float = 1.0, nominal: ThermalStep | None = None) -> None:
        fan = FanModel.of(params)
        if fan is None:
            raise ValueError(f"FanGuard: parameter set {params.name!r} has no [fan] section; "
                             f"use ThermalGuard")
        if not (math.isfinite(credit) and 0 <= credit <= 1):
            raise ValueError(f"FanGuard: credit must be in [0, 1], got {credit}")
        if not (math.isfinite(spin_up_factor) and spin_up_factor >= 1):
            raise ValueError(f"FanGuard: spin_up_factor must be >= 1, got {spin_up_factor}")
        if not 0 < max_duty <= 1:
            raise ValueError(f"FanGuard: max_duty must be in (0, 1], got {max_duty}")
        super().__init__(params, dt, margin_K, conductance_scale, thermal_mass_scale,
                         nominal=nominal)
        self.fan = fan
        self.credit = float(credit)
        self.spin_up_factor = float(spin_up_factor)
        self.n_heaters = self.n
        self.n_fans = fan.count
        self.n_channels = self.n_heaters + self.n_fans
        self.p_max = np.concatenate([np.full(self.n_heaters, params.max_power_W),
                                     np.full(self.n_fans, float(max_duty))])
        tau = fan.spin_up_s * self.spin_up_factor
        r = self.dt / tau if tau > 0 else math.inf
        #: per-period decay of the speed bound's rise and its mean-over-the-period weight
        self._rise = math.exp(-r) if tau > 0 else 0.0
        self._mean_w = (-math.expm1(-r)) / r if tau > 0 else 0.0
        self.fan_speed_bound = np.zeros(self.n_fans)
        self.clipped = np.zeros(self.n_channels, dtype=bool)

    @classmethod
    def for_model_error(cls, params: WristParams, dt: float, error: float,
                        margin_K: float = 0.0, *, credit: float = DEFAULT_FAN_CREDIT,
                        **kwargs: Any) -> FanGuard:
        """A guard safe for TCAs whose conductance, thermal mass and fan gain may each be
        lower than the model's by the fraction ``error``: the heaters as
        :meth:`ThermalGuard.for_model_error` (``lambda`` and ``C_th`` at ``1 - error``),
        the fans credited at ``credit (1 - error)``."""
        if not 0 <= error < 1:
            raise ValueError(f"FanGuard: the model error must be in [0, 1), got {error}")
        return cls(params, dt, margin_K, 1.0 - error, 1.0 - error,
                   credit=credit * (1.0 - error), **kwargs)

    # ------------------------------------------------------------------ state
    def reset(self, temperatures: Any = None) -> None:
        """:meth:`ThermalGuard.reset` (heaters), fans at rest (speed bound 0)."""
        super().reset(temperatures)
        self.fan_speed_bound = np.zeros(self.n_fans)
        self.clipped = np.zeros(self.n_channels, dtype=bool)

    def set_power_limits(self, upper_W: Any) -> None:
        """Lower the per-channel limits to what the plant can apply (W; fan duties)."""
        up = np.asarray(upper_W, float).reshape(self.n_channels)
        self.p_max = np.minimum(self.p_max, up)

    def _speed_bound_step(self, duty: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Speed bound at the end of a period under ``duty`` and its mean over the period."""
        s = self.fan_speed_bound
        up = duty > s
        rise_end = duty + (s - duty) * self._rise
        rise_mean = duty + (s - duty) * self._mean_w
        return np.where(up, rise_end, duty), np.where(up, rise_mean, duty)

    def credited_multiplier(self, duty: Any) -> np.ndarray:
        """Conductance multiplier (n_heaters,) the estimate credits for a period in which
        ``duty`` was applied (``1`` with ``credit = 0``), without updating anything."""
        d = np.clip(np.nan_to_num(np.asarray(duty, float).reshape(self.n_fans), nan=0.0),
                    0.0, 1.0)
        _, mean = self._speed_bound_step(d)
        return self._credited(mean)

    def _credited(self, mean_speed: np.ndarray) -> np.ndarray:
        """The credited conductance multiplier at a mean fan speed (the one place the
        credit enters)."""
        return 1.0 + self.credit * self.fan.fan_gain(mean_speed)

    # ------------------------------------------------------------------ the guard
    def limit(self) -> np.ndarray:
        """Largest heater power per channel (W) for the coming period, in ``[0, P_max]``
        (no fan cooling credited within it)."""
        cap = self.thermal.power_bound(self.temperatures, self.t_max - self.margin_K)
        return np.minimum(np.maximum(cap, 0.0), self.p_max[:self.n_heaters])

    def predict(self, u: Any) -> np.ndarray:
        """Temperatures (°C) one period after applying ``u`` (heaters and fans), without
        updating the estimate."""
        u = np.asarray(u, float).reshape(self.n_channels)
        m = self.credited_multiplier(u[self.n_heaters:])
        return self.thermal.step_with(self.temperatures, u[:self.n_heaters], m)

    def filter(self, u: Any) -> np.ndarray:
        """A safe version of the request: heaters as :class:`ThermalGuard` does (finite, in
        ``[0, min(P_max, bound)]``), fans in ``[0, max duty]`` with a non-finite command at
        the full duty. Does not advance the estimate."""
        req = np.asarray(u, float).reshape(self.n_channels)
        nh = self.n_heaters
        heat, fans = req[:nh], req[nh:]
        finite = np.isfinite(req)
        want_h = np.where(finite[:nh], heat, 0.0)
        safe_h = np.minimum(np.minimum(np.maximum(want_h, 0.0), self.p_max[:nh]),
                            self.limit())
        fmax = self.p_max[nh:]
        want_f = np.where(finite[nh:], fans, fmax)
        safe_f = np.minimum(np.maximum(want_f, 0.0), fmax)
        safe = np.concatenate([safe_h, safe_f])
        want = np.concatenate([want_h, want_f])
        self.clipped = ~finite | (np.abs(safe - want) > 1e-12)
        self.clip_count += int(np.count_nonzero(self.clipped))
        return safe

    def advance(self, u_applied: Any) -> np.ndarray:
        """Advance the estimate by one period under what the plant applied (heater powers
        in W, fan duties): fan cooling credited at the speed bound, which then moves on."""
        u = np.asarray(u_applied, float).reshape(self.n_channels)
        duty = np.clip(np.nan_to_num(u[self.n_heaters:], nan=0.0), 0.0, 1.0)
        s_end, s_mean = self._speed_bound_step(duty)
        m = self._credited(s_mean)
        self.temperatures = self.thermal.step_with(self.temperatures, u[:self.n_heaters], m)
        self.fan_speed_bound = s_end
        return self.temperatures

    def __repr__(self) -> str:
        tau = float(np.mean(self.thermal.time_constant_s))
        return (f"FanGuard(T_max={self.t_max:g} C, margin={self.margin_K:g} K, "
                f"P_max={float(np.max(self.p_max[:self.n_heaters])):g} W, tau={tau:.1f} s, "
                f"fans={self.n_fans}, credit={self.credit:g})")
