"""The thermal law of a TCA, Eq. (1) of the paper, and its exact zero-order-hold step.

Eq. (1): ``C_th dT/dt = P - lambda (T - T_amb)``. Over one step of length ``h`` with the
power ``P`` held, its exact solution is

    T+ - T_amb = a (T - T_amb) + b P,    a = exp(-h lambda / C_th),  b = (1 - a) / lambda

so ``T+ <= T_lim`` holds for every ``P <= lambda ((T_lim - T_amb) - a (T - T_amb)) / (1 - a)``
(:meth:`ThermalStep.power_bound`), and the power that holds a profile ``T_k`` is
``P_k = lambda (dT_{k+1} - a dT_k) / (1 - a)`` (:meth:`ThermalStep.power_for`).

This module is the one place the step is written: the thermal guard, both temperature
estimators, the NMPC's prediction model and the audit's linear programmes all use it.
The plant itself integrates Eq. (1) inside the full model (``model.lagrangian``), where
the twin's temperature-dependent convection also lives.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

__all__ = ["ThermalStep", "thermal_constants"]


def thermal_constants(params: Any) -> tuple[np.ndarray, np.ndarray, float]:
    """Lumped per-channel ``(lambda (W/K), C_th (J/K), T_amb (°C))`` of a parameter set.

    The TCA count per side, the twin's per-TCA scales and the wind factor are applied
    (:meth:`~tcawrist.params.WristParams.effective_tca`).
    """
    e = params.effective_tca()
    return (np.asarray(e["lam"], float), np.asarray(e["C_th"], float),
            float(params.environment.ambient_C))


@dataclass(frozen=True)
class ThermalStep:
    """Exact ZOH discretisation of Eq. (1) for one step ``h``, per channel.

    Attributes
    ----------
    lam, c_th : ndarray (n,)
        Conductance (W/K) and thermal mass (J/K) of each channel.
    ambient : float
        Ambient temperature (°C).
    h : float
        Step (s).
    """

    lam: np.ndarray
    c_th: np.ndarray
    ambient: float
    h: float

    @classmethod
    def of(cls, params: Any, h: float, conductance_scale: float = 1.0) -> ThermalStep:
        """The step of a parameter set (lumped per side), optionally with ``lambda`` scaled."""
        if not h > 0:
            raise ValueError(f"ThermalStep: h must be > 0 s, got {h}")
        lam, cth, amb = thermal_constants(params)
        return cls(lam * float(conductance_scale), cth, amb, float(h))

    def __post_init__(self) -> None:
        object.__setattr__(self, "_a1", np.exp(-self.h * self.lam / self.c_th))

    def decay(self, scale: float = 1.0) -> np.ndarray:
        """Decay per step ``a = exp(-h s lambda / C_th)`` (``s``: conductance scale)."""
        return self._a1 if scale == 1.0 else np.exp(-self.h * scale * self.lam / self.c_th)

    @property
    def a(self) -> np.ndarray:
        """Nominal decay per step ``exp(-h lambda / C_th)``."""
        return self._a1

    @property
    def b(self) -> np.ndarray:
        """Nominal gain per step ``(1 - a) / lambda`` (K/W)."""
        return (1.0 - self._a1) / self.lam

    @property
    def time_constant_s(self) -> np.ndarray:
        """``C_th / lambda`` per channel (s)."""
        return self.c_th / self.lam

    def step(self, T: Any, P: Any, scale: float = 1.0) -> np.ndarray:
        """Temperatures (°C) one step later under powers ``P`` (W) held for ``h``.

        ``scale`` multiplies every conductance (airflow, a model error).
        """
        a = self.decay(scale)
        return self.ambient + a * (np.asarray(T, float) - self.ambient) + (1.0 - a) / (
            scale * self.lam) * np.asarray(P, float)

    def decay_with(self, multiplier: Any) -> np.ndarray:
        """Decay per step ``exp(-h m_i lambda_i / C_th,i)`` with per-channel conductance
        multipliers ``m_i`` (a fan: ``m = 1 + g(v)``, :mod:`tcawrist.model.fan`)."""
        m = np.broadcast_to(np.asarray(multiplier, float), self.lam.shape)
        return np.exp(-self.h * m * self.lam / self.c_th)

    def step_with(self, T: Any, P: Any, multiplier: Any) -> np.ndarray:
        """:meth:`step` with a conductance multiplier per channel, held over the step.

        The exact ZOH step of Eq. (1) with ``lambda_i -> m_i lambda_i``::

            T+ - T_amb = a_i (T - T_amb) + (1 - a_i) P / (m_i lambda_i),
            a_i = exp(-h m_i lambda_i / C_th,i)

        With every ``m_i = 1`` (fans off) it equals :meth:`step` bit for bit.

        Parameters
        ----------
        T : array_like (n,)
            Temperatures now (°C).
        P : array_like (n,)
            Powers held over the step (W).
        multiplier : array_like (n,) or float
            ``m_i >= 1`` for added cooling; any ``m_i > 0`` is accepted.
        """
        m = np.broadcast_to(np.asarray(multiplier, float), self.lam.shape)
        a = self.decay_with(m)
        return self.ambient + a * (np.asarray(T, float) - self.ambient) + (1.0 - a) / (
            m * self.lam) * np.asarray(P, float)

    def step_sym(self, T: ca.SX, P: ca.SX) -> ca.SX:
        """:meth:`step` on CasADi symbols (nominal constants folded in)."""
        return self.ambient + ca.DM(self.a) * (T - self.ambient) + ca.DM(self.b) * P

    def step_scaled(self, T: Any, P: Any, s_lam: float, s_cth: float
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One step with ``lambda -> s_lam lambda`` and ``C_th -> s_cth C_th``, and its
        derivatives with respect to both scales.

        Returns
        -------
        T_next, dT_ds_lam, dT_ds_cth : ndarray (n,)
            Temperatures (°C) and their sensitivities (K per unit of scale).
        """
        return self.step_scaled_with(T, P, s_lam, s_cth, 1.0)

    def step_scaled_with(self, T: Any, P: Any, s_lam: float, s_cth: float, multiplier: Any
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`step_scaled` with a per-channel conductance multiplier ``m_i`` (a fan)
        held over the step: ``lambda -> s_lam m_i lambda``, ``C_th -> s_cth C_th``.

        Returns
        -------
        T_next, dT_ds_lam, dT_ds_cth : ndarray (n,)
            Temperatures (°C) and their sensitivities to the two scales.
        """
        m = np.broadcast_to(np.asarray(multiplier, float), self.lam.shape)
        lam, cth = s_lam * m * self.lam, s_cth * self.c_th
        a = np.exp(-self.h * lam / cth)
        dT = np.asarray(T, float) - self.ambient
        ss = np.asarray(P, float) / lam  # steady rise under P
        nxt = self.ambient + a * (dT - ss) + ss
        da_dl = -(self.h * m * self.lam / cth) * a
        da_dc = (self.h * lam / (cth * s_cth)) * a
        d_lam = da_dl * (dT - ss) - (1.0 - a) * ss / s_lam
        d_cth = da_dc * (dT - ss)
        return nxt, d_lam, d_cth

    def power_bound(self, T: Any, T_limit: float) -> np.ndarray:
        """Largest power per channel (W, may be < 0) with ``T+ <= T_limit`` after one step."""
        a = self.a
        room = (T_limit - self.ambient) - (np.asarray(T, float) - self.ambient) * a
        return self.lam * room / (1.0 - a)

    def power_for(self, dT_now: np.ndarray, dT_next: np.ndarray) -> np.ndarray:
        """Power (W) taking the rise above ambient from ``dT_now`` to ``dT_next`` in one step.

        Works on arrays whose last axis is the channel.
        """
        a = self.a
        return self.lam * (np.asarray(dT_next, float) - a * np.asarray(dT_now, float)) / (1 - a)

    def cool(self, T: Any, elapsed_s: float) -> np.ndarray:
        """Temperatures (°C) after ``elapsed_s`` seconds at zero power."""
        k = np.exp(-max(float(elapsed_s), 0.0) * self.lam / self.c_th)
        return self.ambient + (np.asarray(T, float) - self.ambient) * k
