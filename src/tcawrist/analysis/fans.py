"""The physical circle-frequency limit when fans may cool at will (docs/fans.md).

A fan only adds cooling: over one step ``h`` it may hold any conductance between the
still-air ``lambda_0`` and ``lambda_f = lambda_0 (1 + g_max)``, and the heater any power
``0 <= P <= P_max``. From the exact step of Eq. (1) (:class:`~tcawrist.model.thermal.ThermalStep`)

    dT+ = a(lambda) dT + (1 - a(lambda)) P / lambda,    a(lambda) = exp(-h lambda / C_th),

and for ``dT >= 0`` the comparison principle (``d(dT)/dt = (P - lambda dT) / C_th`` falls as
``lambda`` rises), the set of rises reachable in one step is the interval

    a_f dT_k  <=  dT_{k+1}  <=  a_0 dT_k + b_0 P_max,   a_f = a(lambda_f), a_0 = a(lambda_0),

reached by the fan at full speed with the heater off (lower end) and the fan off with the
heater at full power (upper end); every point between is reached by some ``(lambda, P)``
because the reachable end point depends continuously on both. The same interval holds for
any fan and heater signal varying inside the step. The admissible set is therefore
*linear*: the audit's LP (:func:`~tcawrist.analysis.audit.circle_min_error`) with its lower
power row ``P_k >= 0``, i.e. ``dT_{k+1} - a_0 dT_k >= 0``, replaced by
``dT_{k+1} - a_f dT_k >= 0``. Its optimum bounds every controller with fans of gain at most
``g_max``; with ``g_max = 0`` it is the passive audit exactly.

The bound is optimistic in two ways, both of which keep it a bound: each channel's fan is
chosen independently (for one shared fan this is a relaxation), and the fan speed may jump
(the spin-up lag only removes options).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy.optimize import linprog

from tcawrist.analysis.audit import _power_rows, circle_error_rows, highest_frequency
from tcawrist.analysis.reach import max_temperature_rise
from tcawrist.model.fan import FanModel
from tcawrist.model.wrist import WristModel
from tcawrist.params import MAX_FAN_GAIN, WristParams

__all__ = [
    "FanBoundReport",
    "circle_min_error_fans",
    "circle_frequency_limit_within_fans",
    "required_fan_gain",
    "fan_bound",
    "check_fan_gain",
    "MAX_FAN_GAIN",
]


def circle_min_error_fans(model: WristModel, theta: float, freq_Hz: float,
                          max_gain: Any, K: int = 120, n_dir: int = 16,
                          return_solution: bool = False,
                          rows: tuple[np.ndarray, np.ndarray] | None = None
                          ) -> float | tuple[float, np.ndarray | None]:
    """Least achievable maximum top-view error (rad) on the circle with fans of gain ``g_max``.

    The LP of :func:`~tcawrist.analysis.audit.circle_min_error` with each step's decay
    allowed down to the fan-on decay ``a_f = exp(-h lambda_0 (1 + g_max) / C_th)`` (module
    docstring). ``max_gain`` is a scalar or one value per channel; ``math.inf`` lets the
    fans cool instantly (``a_f = 0``: only the heating is limited). With ``max_gain = 0`` the
    value is the passive audit's. With ``return_solution``, also return the optimal
    temperature rises ``dT`` (K, 3) at the step instants (None when infeasible). ``rows``:
    the error rows of :func:`~tcawrist.analysis.audit.circle_error_rows` for these
    ``theta``, ``freq_Hz``, ``K``, ``n_dir`` when the caller already has them.
    """
    p = model.params
    e = p.effective_tca()
    lam, C = np.asarray(e["lam"], float), np.asarray(e["C_th"], float)
    g = np.broadcast_to(np.asarray(max_gain, float), lam.shape)
    if np.any(g < 0) or np.any(np.isnan(g)):
        raise ValueError(f"circle_min_error_fans: max_gain must be >= 0, got {max_gain!r}")
    dmax, Pmax = max_temperature_rise(p), p.max_power_W
    h = 1.0 / freq_Hz / K
    nv = 3 * K + 1
    A_err, b_err = (circle_error_rows(model, theta, freq_Hz, K, n_dir, nv) if rows is None
                    else rows)
    Pm = _power_rows(lam, C, h, K, nv)  # P_k from the still-air step: <= P_max
    if np.all(g == 0):
        low = -Pm  # P_k >= 0: the passive audit's rows
    else:
        # dT_{k+1} - a_f dT_k >= 0 per channel (a_f = 0 for an infinite gain)
        a_f = np.where(np.isinf(g), 0.0, np.exp(-h * lam * (1.0 + np.where(
            np.isinf(g), 0.0, g)) / C))
        low = np.zeros((3 * K, nv))
        for i in range(3):
            for k in range(K):
                low[i * K + k, i * K + (k + 1) % K] -= 1.0
                low[i * K + k, i * K + k] += a_f[i]
    A_ub = np.vstack([A_err, Pm, low])
    b_ub = np.concatenate([b_err, np.full(3 * K, Pmax), np.zeros(3 * K)])
    c = np.zeros(nv)
    c[-1] = 1.0
    bounds = [(0.0, dmax[i]) for i in range(3) for _ in range(K)] + [(0.0, None)]
    res = linprog(c, A_ub=A_ub, b_ub=b_ub, bounds=bounds, method="highs")
    err = float(res.x[-1]) if res.status == 0 else math.inf
    if return_solution:
        return err, (res.x[:-1].reshape(3, K).T if res.status == 0 else None)
    return err


def circle_frequency_limit_within_fans(model: WristModel, theta: float, tolerance: float,
                                       max_gain: Any, f_max: float = 1.0,
                                       rel_tol: float = 0.02, K: int = 120) -> float:
    """Highest frequency (Hz) at which some admissible heater and fan input keeps the
    top-view error of the circle below ``tolerance`` (rad); the search of
    :func:`~tcawrist.analysis.audit.circle_frequency_limit_within` on
    :func:`circle_min_error_fans`."""
    return highest_frequency(
        lambda f: circle_min_error_fans(model, theta, f, max_gain, K) <= tolerance,
        f_max, rel_tol)


def required_fan_gain(model: WristModel, theta: float, tolerance: float, freq_Hz: float,
                      g_max_search: float = 50.0, rel_tol: float = 0.01,
                      K: int = 120) -> float:
    """Smallest fan gain ``g_max`` (same on every channel) with which some admissible input
    keeps the circle at ``freq_Hz`` within ``tolerance`` (rad).

    Returns 0 when passive cooling suffices and ``math.inf`` when even instant cooling
    (``g_max = inf``: the heating limit) does not; ``g_max_search`` when it lies beyond it.
    """
    rows = circle_error_rows(model, theta, freq_Hz, K, 16, 3 * K + 1)  # gain-independent

    def ok(g: float) -> bool:
        return circle_min_error_fans(model, theta, freq_Hz, g, K, rows=rows) <= tolerance

    if ok(0.0):
        return 0.0
    if not ok(math.inf):
        return math.inf
    if not ok(g_max_search):
        return g_max_search
    lo, hi = 0.0, g_max_search
    while hi - lo > rel_tol * max(hi, 1e-3):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if not ok(mid) else (lo, mid)
    return hi




def check_fan_gain(max_gain: Any, option: str = "max_gain") -> float:
    """``max_gain`` as a float in ``[0, MAX_FAN_GAIN]``.

    Raises
    ------
    ValueError
        Not a finite number in that range (the message names ``option``).
    """
    try:
        g = float(max_gain)
    except (TypeError, ValueError):
        raise ValueError(f"{option}: expected a number, got {max_gain!r}") from None
    if not (math.isfinite(g) and 0.0 <= g <= MAX_FAN_GAIN):
        raise ValueError(f"{option}: the fan gain g_max must be a finite number in "
                         f"[0, {MAX_FAN_GAIN:g}] (lambda = lambda_0 (1 + g_max) at full speed; "
                         f"docs/fans.md), got {max_gain!r}")
    return g


@dataclass(frozen=True)
class FanBoundReport:
    """Passive vs fan-limited circle frequency within the tolerance (SI units, Hz).

    ``limit_instant_cooling_Hz`` is the ceiling of any fan (instant cooling): beyond it the
    heaters' ``P_max`` and ``T_max``, not the cooling, limit the circle. ``target_Hz`` and
    ``gain_for_target`` are NaN when the gain search was not asked for.
    """

    params: str
    circle_theta_deg: float
    tolerance_deg: float
    max_gain: float
    passive_limit_Hz: float
    fan_limit_Hz: float
    limit_instant_cooling_Hz: float
    target_Hz: float
    gain_for_target: float

    @property
    def ratio(self) -> float:
        """``fan_limit_Hz / passive_limit_Hz`` (NaN when the circle is beyond the reach)."""
        return self.fan_limit_Hz / self.passive_limit_Hz if self.passive_limit_Hz > 0 \
            else math.nan

    def as_dict(self) -> dict:
        """Plain dict (JSON-ready; an unreachable gain is ``inf``)."""
        return asdict(self)


def fan_bound(params: WristParams, max_gain: float | None = None,
              circle_theta_deg: float = 15.0, tolerance_frac: float = 0.2,
              target_Hz: float | None = 0.12, K: int = 120, rel_tol: float = 0.02,
              passive_limit_Hz: float | None = None) -> FanBoundReport:
    """Audit the circle with fans: passive limit, fan limit, instant-cooling ceiling, and the
    gain that reaches ``target_Hz``.

    ``max_gain`` defaults to the parameter set's ``[fan] max_gain``, else 0.7 (docs/fans.md).
    ``target_Hz = None`` skips the gain search (NaN in the report). ``passive_limit_Hz``: the
    passive limit when the caller already has it for the same circle, tolerance, ``K`` and
    ``rel_tol`` (the audit's ``circle_frequency_limit_within_Hz``); it is not recomputed.
    """
    if max_gain is None:
        fan = FanModel.of(params)
        max_gain = fan.max_gain if fan is not None else 0.7
    model = WristModel(params)
    th = math.radians(circle_theta_deg)
    tol = math.radians(tolerance_frac * circle_theta_deg)
    passive = (circle_frequency_limit_within_fans(model, th, tol, 0.0, rel_tol=rel_tol, K=K)
               if passive_limit_Hz is None else float(passive_limit_Hz))
    return FanBoundReport(
        params=params.name, circle_theta_deg=circle_theta_deg,
        tolerance_deg=tolerance_frac * circle_theta_deg, max_gain=float(max_gain),
        passive_limit_Hz=passive,
        fan_limit_Hz=circle_frequency_limit_within_fans(model, th, tol, max_gain,
                                                        rel_tol=rel_tol, K=K),
        limit_instant_cooling_Hz=circle_frequency_limit_within_fans(
            model, th, tol, math.inf, rel_tol=rel_tol, K=K),
        target_Hz=math.nan if target_Hz is None else float(target_Hz),
        gain_for_target=(math.nan if target_Hz is None
                         else required_fan_gain(model, th, tol, target_Hz, K=K)),
    )
