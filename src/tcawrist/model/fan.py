"""Cooling fans as control inputs: forced convection on a TCA (docs/fans.md).

A fan blowing over a TCA raises its conductance from the still-air ``lambda_0`` to

    lambda = lambda_0 (1 + g(s)),    g(s) = g_max s^m,    0 <= s <= 1,

where ``s`` is the fan speed as a fraction of full speed. The power law is that of forced
convection over a thin cylinder in cross-flow (Hilpert, Churchill-Bernstein):
``Nu ~ Re^m`` with ``m ~ 0.47-0.5`` at the Reynolds numbers of a 1-2 mm TCA in 1-5 m/s of
air, and the air speed proportional to the fan speed. The fan speed follows the PWM duty
``v`` with a first-order spin-up lag ``tau ds/dt = v - s`` and its electrical power follows
the fan affinity law, ``P_fan = P_fan,max v^3``.

Each fan's cooling reaches the TCAs through a mixing matrix ``W`` (3 x fans):
``g_i = g_max k_i sum_j W_ij G(s_j)`` with a per-TCA factor ``k_i`` (``gain_scale``).
One fan per TCA with a fraction ``c`` of its cooling effect reaching each of the two
other TCAs: ``W = (1 - 2c) I + c (J - I)`` (rows sum to 1, so all fans at full speed give
every TCA ``g_max k_i``); one shared fan: ``W`` is a column of ones. The coupling is
written on the gain, not on the air speed: the little air that reaches a neighbour
adds forced convection to natural convection, and a mixed-convection estimate gives a
neighbour at ~5 % of the air speed about a tenth of the fan's own gain (docs/fans.md),
where ``G`` of the air speed would give ``sqrt(0.05) = 0.22``. The shape law
``G(s) = s^m`` is continued linearly below ``s_0 = 1e-3`` (:data:`LINEAR_BELOW`):
``G(0) = 0`` exactly and a finite slope, which the adaptive integrator's Jacobian needs
(``s^m`` has an infinite slope at 0; a real fan does not turn at 0.1 % duty anyway).

:func:`shape` and :func:`mixing_matrix` are the one place of the law: the numpy methods of
:class:`FanModel` and the CasADi model (:mod:`tcawrist.model.lagrangian`) both use them.
The fan only sets the conductance multiplier ``1 + g`` of :meth:`ThermalStep.step_with`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from tcawrist.model.thermal import ThermalStep
from tcawrist.params import FanParams, FanPlacement

__all__ = ["FanModel", "FanThermalRun", "simulate_thermal", "shape", "mixing_matrix",
           "LINEAR_BELOW"]

#: Number of channels (TCA sides) of the wrist.
N_CHANNELS = 3
#: Below this airflow (fraction of full) the shape law ``sigma^m`` is continued linearly.
LINEAR_BELOW = 1e-3


def shape(sigma: Any, exponent: Any, below: float = LINEAR_BELOW) -> Any:
    """``G(sigma) = sigma^m`` for ``sigma >= sigma_0``, ``sigma_0^(m-1) sigma`` below.

    Works on numpy arrays and on CasADi symbols (``sigma`` already in [0, 1]). Continuous
    at ``sigma_0``, exactly 0 at 0 and 1 at 1, monotone, with a finite slope everywhere.
    """
    try:
        import casadi as ca
        symbolic = isinstance(sigma, ca.SX | ca.MX) or isinstance(exponent, ca.SX | ca.MX)
    except ImportError:  # pragma: no cover - casadi is a dependency
        symbolic = False
    if symbolic:
        return ca.if_else(sigma < below, below ** (exponent - 1) * sigma,
                          ca.fmax(sigma, below) ** exponent)
    sigma = np.asarray(sigma, float)
    return np.where(sigma < below, below ** (exponent - 1.0) * sigma,
                    np.maximum(sigma, below) ** exponent)


def mixing_matrix(placement: FanPlacement, neighbour_fraction: float = 0.0) -> np.ndarray:
    """``W`` (3 x fans): the share of each fan's cooling gain that reaches each TCA.

    One fan per TCA: ``(1 - 2c) I + c (J - I)``; one shared fan: a column of ones.
    """
    if placement is FanPlacement.SHARED:
        return np.ones((N_CHANNELS, 1))
    c = float(neighbour_fraction)
    return (1.0 - 3.0 * c) * np.eye(N_CHANNELS) + c * np.ones((N_CHANNELS, N_CHANNELS))


@dataclass(frozen=True)
class FanModel:
    """Fan gain law, spin-up lag and electrical power (SI units).

    Attributes
    ----------
    max_gain : float
        ``g_max``: relative conductance increase at full speed (``lambda = lambda_0 (1 + g_max)``).
    exponent : float
        ``m`` of ``g(s) = g_max s^m``.
    spin_up_s : float
        Time constant of the fan speed (s); 0 means the speed follows the command at once.
    power_W : float
        Electrical power of one fan at full duty (W).
    placement : FanPlacement
        One fan per channel (commands of shape (3,)) or one shared fan (shape (1,)).
    gain_scale : tuple of float
        Per-TCA factor ``k_i`` on ``g_max`` (the twin's spread; 1 in a nominal model).
    neighbour_fraction : float
        One fan per TCA: fraction ``c`` of each fan's cooling gain reaching each other TCA.
    """

    max_gain: float
    exponent: float
    spin_up_s: float
    power_W: float
    placement: FanPlacement = FanPlacement.PER_TCA
    gain_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    neighbour_fraction: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "gain_scale", tuple(float(x) for x in self.gain_scale))
        object.__setattr__(self, "_mix", mixing_matrix(self.placement,
                                                       self.neighbour_fraction))
        object.__setattr__(self, "_identity", self.placement is FanPlacement.PER_TCA
                           and self.neighbour_fraction == 0.0)

    @classmethod
    def of(cls, fan: FanParams | Any) -> FanModel | None:
        """The fan model of a ``[fan]`` section, or of a parameter set (None if it has no fans)."""
        if not isinstance(fan, FanParams):
            fan = getattr(fan, "fan", None)
            if fan is None:
                return None
        return cls(fan.max_gain, fan.exponent, fan.spin_up_s, fan.power_W, fan.placement,
                   fan.gain_scale, fan.neighbour_fraction)

    @property
    def count(self) -> int:
        """Number of fans (independent commands)."""
        return N_CHANNELS if self.placement is FanPlacement.PER_TCA else 1

    @property
    def mixing(self) -> np.ndarray:
        """``W`` (3 x count): the share of each fan's gain reaching each TCA (a copy)."""
        return self._mix.copy()

    @property
    def channel_gains(self) -> np.ndarray:
        """``g_max k_i`` (3,): each TCA's gain with every fan at full speed."""
        return self.max_gain * np.asarray(self.gain_scale, float)

    def gain(self, s: Any) -> np.ndarray:
        """``g_i = g_max k_i G(s_i)`` (dimensionless) at per-channel speeds ``s`` (..., 3),
        or ``g_max G(s)`` of a scalar, clipped to [0, 1] (:func:`shape`: ``s^m`` above
        ``1e-3``); no coupling (:meth:`fan_gain` has it)."""
        sig = np.clip(np.asarray(s, float), 0.0, 1.0)
        if sig.ndim == 0 or sig.shape[-1] != N_CHANNELS:
            return self.max_gain * shape(sig, self.exponent)
        return self.max_gain * np.asarray(self.gain_scale, float) * shape(sig, self.exponent)

    def fan_gain(self, s: Any) -> np.ndarray:
        """``g_i = g_max k_i sum_j W_ij G(s_j)`` (..., 3) of fan speeds given per fan
        (..., ``count``) or as a scalar: the law with the coupling (:func:`mixing_matrix`)."""
        arr = np.asarray(s, float)
        if arr.ndim == 0:
            arr = np.full(self.count, float(arr))
        if arr.shape[-1] != self.count:
            raise ValueError(f"FanModel: expected {self.count} fan value(s) per step, got "
                             f"shape {arr.shape}")
        G = shape(np.clip(arr, 0.0, 1.0), self.exponent)
        k = self.max_gain * np.asarray(self.gain_scale, float)
        if self._identity:
            return k * G
        return k * (G @ self._mix.T)

    def fan_multiplier(self, s: Any) -> np.ndarray:
        """``1 + g_i`` (..., 3) of fan speeds given per fan (:meth:`fan_gain`); exactly 1.0
        with every fan at rest."""
        return 1.0 + self.fan_gain(s)

    def conductance(self, lam0: Any, s: Any) -> np.ndarray:
        """``lambda = lambda_0 (1 + g)`` (W/K) per channel; ``s`` per fan or a scalar
        (:meth:`fan_gain`, with the coupling)."""
        return np.asarray(lam0, float) * self.fan_multiplier(s)

    def speed_step(self, s: Any, v: Any, h: float) -> tuple[np.ndarray, np.ndarray]:
        """Exact ZOH step of the spin-up lag under the command ``v`` held for ``h`` seconds.

        Returns
        -------
        s_next, s_mean : ndarray
            Speed at the end of the step and its mean over the step (both in [0, 1] for
            ``s, v`` in [0, 1]).
        """
        s = np.asarray(s, float)
        v = np.clip(np.asarray(v, float), 0.0, 1.0)
        if self.spin_up_s <= 0.0:
            return v.copy(), v.copy()
        r = h / self.spin_up_s
        e = math.exp(-r)
        s_next = v + (s - v) * e
        s_mean = v + (s - v) * (-math.expm1(-r)) / r
        return s_next, s_mean

    def electrical_power(self, v: Any) -> np.ndarray:
        """Electrical power (W) of each fan at duty ``v`` (affinity law, ``P_max v^3``)."""
        return self.power_W * np.clip(np.asarray(v, float), 0.0, 1.0) ** 3

    @property
    def max_multiplier(self) -> float:
        """``1 + g_max``: the nominal conductance multiplier at full speed."""
        return 1.0 + self.max_gain


@dataclass(frozen=True)
class FanThermalRun:
    """Open-loop thermal run with fans, sampled at the step instants.

    Attributes
    ----------
    t : ndarray (K+1,)
        Time (s).
    T : ndarray (K+1, 3)
        TCA temperatures (°C).
    speed : ndarray (K+1, count)
        Fan speeds (fraction of full speed).
    conductance : ndarray (K, 3)
        Conductance held over each step (W/K).
    fan_power : ndarray (K, count)
        Electrical fan power over each step (W).
    """

    t: np.ndarray
    T: np.ndarray
    speed: np.ndarray
    conductance: np.ndarray
    fan_power: np.ndarray


def simulate_thermal(step: ThermalStep, fan: FanModel | None, P: Any, v: Any | None,
                     T0: Any, s0: Any = 0.0) -> FanThermalRun:
    """Open-loop temperatures under heater powers and fan commands, both held per step.

    Over each step the fan speed follows its exact first-order response; the conductance
    multiplier is ``1 + g`` of the speed's mean over the step, held over the step in the
    exact ZOH step of Eq. (1) (:meth:`ThermalStep.step_with`). With no fan, or zero
    commands from rest, every step equals :meth:`ThermalStep.step` bit for bit.

    Parameters
    ----------
    step : ThermalStep
        Per-channel thermal constants and the step ``h``.
    fan : FanModel or None
        The fans; None for none (``v`` is then ignored).
    P : array_like (K, 3)
        Heater powers (W).
    v : array_like (K, count) or (K,) or None
        Fan duties in [0, 1]; a 1-D array gives one shared value per step.
    T0 : array_like (3,)
        Initial temperatures (°C).
    s0 : array_like (count,) or float
        Initial fan speeds.
    """
    P = np.atleast_2d(np.asarray(P, float))
    K = P.shape[0]
    n_fan = fan.count if fan is not None else 0
    if fan is not None and v is not None:
        V = np.asarray(v, float)
        V = V.reshape(K, -1) if V.ndim == 1 else V
        if V.shape[1] == 1 and n_fan > 1:
            V = np.repeat(V, n_fan, axis=1)
        if V.shape != (K, n_fan):
            raise ValueError(f"simulate_thermal: fan commands of shape {V.shape}, expected "
                             f"({K}, {n_fan})")
    else:
        V = np.zeros((K, n_fan))
    T = np.empty((K + 1, N_CHANNELS))
    S = np.empty((K + 1, n_fan))
    lam = np.empty((K, N_CHANNELS))
    T[0] = np.asarray(T0, float)
    S[0] = np.broadcast_to(np.asarray(s0, float), (n_fan,))
    for k in range(K):
        if fan is None:
            T[k + 1] = step.step(T[k], P[k])
            lam[k] = step.lam
            continue
        S[k + 1], s_mean = fan.speed_step(S[k], V[k], step.h)
        m = fan.fan_multiplier(s_mean)
        T[k + 1] = step.step_with(T[k], P[k], m)
        lam[k] = m * step.lam
    fp = fan.electrical_power(V) if fan is not None else V
    return FanThermalRun(step.h * np.arange(K + 1), T, S, lam, fp)
