"""`ThermalGuard`: keeps every TCA below ``T_max`` whatever a controller asks for.

The TCA temperature is not measured (the paper computes it "within the controller using
the thermodynamic model Eq. (1)"), so the guard runs that model on the host, open loop,
driven by the powers actually sent. Over one period of length ``dt`` with the power ``P``
held, Eq. (1) has the exact solution

    T+ = T_amb + (T - T_amb) a + P / lambda (1 - a),    a = exp(-dt / tau),  tau = C_th / lambda

so ``T+ <= T_max - margin`` holds for

    P <= lambda ((T_max - margin - T_amb) - (T - T_amb) a) / (1 - a).

Each channel's request is capped by that bound and clipped to ``[0, P_max]``; NaN or
infinite requests become 0 W. The temperature bound holds for the guard's model; a plant
whose TCAs heat faster than the model (smaller ``C_th`` or ``lambda``) may run hotter,
which is what ``margin_K`` is for.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from tcawrist.params import WristParams

__all__ = ["ThermalGuard"]


class ThermalGuard:
    """Per-channel power limiter with a host-side thermal model (Eq. 1).

    Parameters
    ----------
    params
        Parameter set of the *controller's* model (lumped per-side values,
        :meth:`~tcawrist.params.WristParams.effective_tca`: TCA count and wind factor).
    dt
        Control period (s).
    margin_K
        Keep the predicted temperature at least this far below ``T_max`` (K).

    Attributes
    ----------
    temperatures : ndarray (3,)
        Current temperature estimate (°C).
    clipped : ndarray (3,) of bool
        Which channels the last :meth:`apply` reduced (or raised from below 0 / NaN).
    """

    def __init__(self, params: WristParams, dt: float = 0.1, margin_K: float = 0.0) -> None:
        if not dt > 0:
            raise ValueError(f"ThermalGuard: dt must be > 0 s, got {dt}")
        if not 0 <= margin_K < params.supply.max_temperature_C - params.environment.ambient_C:
            raise ValueError(f"ThermalGuard: margin_K must be in [0, T_max - T_amb), got "
                             f"{margin_K}")
        eff = params.effective_tca()
        self.dt = float(dt)
        self.lam = np.asarray(eff["lam"], float)
        self.c_th = np.asarray(eff["C_th"], float)
        self.t_amb = params.environment.ambient_C
        self.t_max = params.supply.max_temperature_C
        self.margin_K = float(margin_K)
        self.p_max = params.max_power_W
        self.decay = np.exp(-self.dt * self.lam / self.c_th)
        self.temperatures = np.full(3, self.t_amb)
        self.clipped = np.zeros(3, dtype=bool)

    def reset(self, temperatures: Any = None) -> None:
        """Set the estimate (default: ambient) and clear the clip flags."""
        if temperatures is None:
            self.temperatures = np.full(3, self.t_amb)
        else:
            T = np.asarray(temperatures, float).reshape(3)
            if not np.all(np.isfinite(T)):
                raise ValueError(f"ThermalGuard.reset: temperatures must be finite, got {T}")
            self.temperatures = T.copy()
        self.clipped = np.zeros(3, dtype=bool)

    def limit(self) -> np.ndarray:
        """Largest power per channel (W) for the coming period, in ``[0, P_max]``."""
        a = self.decay
        room = (self.t_max - self.margin_K - self.t_amb) - (self.temperatures - self.t_amb) * a
        cap = self.lam * room / (1.0 - a)
        return np.clip(cap, 0.0, self.p_max)

    def predict(self, u: Any) -> np.ndarray:
        """Temperatures (°C) one period after holding ``u`` (W), without updating."""
        u = np.asarray(u, float).reshape(3)
        a = self.decay
        return self.t_amb + (self.temperatures - self.t_amb) * a + u / self.lam * (1.0 - a)

    def apply(self, u: Any) -> np.ndarray:
        """Make a request safe, then advance the estimate with the power sent.

        Parameters
        ----------
        u
            Requested powers (W), 3 values; NaN/inf are replaced by 0.

        Returns
        -------
        ndarray
            The powers to send (W): finite, in ``[0, min(P_max, thermal bound)]``.
        """
        req = np.asarray(u, float).reshape(3)
        safe = np.where(np.isfinite(req), req, 0.0)
        safe = np.minimum(np.clip(safe, 0.0, self.p_max), self.limit())
        self.clipped = ~np.isfinite(req) | (np.abs(safe - np.where(np.isfinite(req), req, 0.0))
                                             > 1e-12)
        self.temperatures = self.predict(safe)
        return safe

    def __repr__(self) -> str:
        return (f"ThermalGuard(T_max={self.t_max:g} C, margin={self.margin_K:g} K, "
                f"P_max={self.p_max:g} W, tau={math.fsum(self.c_th / self.lam) / 3:.1f} s)")
