"""Parameter audit: what a parameter set can physically do, from the model alone.

Everything here follows from two exact properties of the model (docs/model.md):

* in tilt coordinates the TCA heat force is linear in the temperature rises and independent of
  the pose: ``Q_heat = 2 r sum_i c_i dT_i (cos a_i, sin a_i)``;
* the thermal dynamics of Eq. (1) are linear, so for a piecewise-constant power ``P_k`` held
  over a step ``h`` the temperature rise obeys exactly
  ``dT_{k+1} = e^{-h/tau} dT_k + (1 - e^{-h/tau}) P_k / lambda``.

Given a pose trajectory, inverse dynamics of the full Lagrangian model gives the heat force it
needs at every instant, ``Q_req = M(q) (q'' - f(q, q', T_amb))``. Whether *any* admissible
input (``0 <= P <= P_max``, ``T <= T_max``) produces it is then a linear feasibility problem in
the temperatures: the reachable set and the tracking-frequency limit below are computed by
linear programming (HiGHS), not by trying a controller. The only approximation is that the
pose constraint is imposed at the ``K`` sample instants of the power grid.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
from scipy.optimize import linprog

from tcawrist.analysis.reach import (
    heat_force_matrix,
    max_temperature_rise,
    reach,
    reach_boundary,
    required_heat_force,
)
from tcawrist.model.thermal import ThermalStep
from tcawrist.model.wrist import WristModel
from tcawrist.params import WristParams

__all__ = [
    "AuditReport",
    "audit",
    "heat_force_matrix",
    "required_heat_force",
    "reach",
    "reach_boundary",
    "circle_is_feasible",
    "circle_frequency_limit",
    "circle_frequency_limit_within",
    "circle_min_error",
    "circle_error_rows",
    "highest_frequency",
    "static_power",
]

def static_power(params: WristParams, theta: float, phi: float = math.pi / 2) -> float:
    """Total steady power (W) to hold the pose ``(theta, phi)`` with the least heat."""
    model = WristModel(params)
    tilt = math.sin(theta / 2) * np.array([[math.cos(phi), math.sin(phi)]])
    q = required_heat_force(model, tilt)[0]
    lam = np.asarray(params.effective_tca()["lam"])
    B, dmax = heat_force_matrix(params), max_temperature_rise(params)
    res = linprog(lam, A_eq=B, b_eq=q, bounds=list(zip(np.zeros(3), dmax, strict=True)),
                  method="highs")
    return float(res.fun) if res.status == 0 else math.inf


def _power_rows(lam: np.ndarray, C: np.ndarray, h: float, K: int, nv: int) -> np.ndarray:
    """Rows giving the periodic ZOH power ``P_ik`` from temperature rises ``dT[i*K + k]``.

    Exact for power held over steps of ``h`` (:meth:`ThermalStep.power_for`):
    ``P_ik = lam_i (dT_{i,k+1} - a_i dT_{i,k}) / (1 - a_i)``; each row holds its two
    coefficients, the power of a unit rise now and next.
    """
    step = ThermalStep(np.asarray(lam, float), np.asarray(C, float), 0.0, float(h))
    g_next = step.power_for(np.zeros(3), np.ones(3))  # lam / (1 - a)
    g_now = step.power_for(np.ones(3), np.zeros(3))  # -lam a / (1 - a)
    Pm = np.zeros((3 * K, nv))
    for i in range(3):
        for k in range(K):
            Pm[i * K + k, i * K + (k + 1) % K] += g_next[i]
            Pm[i * K + k, i * K + k] += g_now[i]
    return Pm


def circle_is_feasible(model: WristModel, theta: float, freq_Hz: float, K: int = 120,
                       return_solution: bool = False,
                       ) -> bool | tuple[bool, np.ndarray | None, np.ndarray | None]:
    """Can any admissible input make the model follow ``theta``, ``phi = 2 pi f t`` forever?

    Periodic linear feasibility problem over one period, with the power piecewise constant
    on ``K`` steps (exact thermal discretisation) and the pose imposed at the step instants.
    With ``return_solution``, also return one admissible power sequence ``P`` (K, 3) and the
    temperature rises ``dT`` (K, 3) at the step instants (None when infeasible).
    """
    p = model.params
    e = p.effective_tca()
    lam, C = np.asarray(e["lam"]), np.asarray(e["C_th"])
    B, dmax = heat_force_matrix(p), max_temperature_rise(p)
    Pmax = p.max_power_W
    w = 2 * math.pi * freq_Hz
    h = 1.0 / freq_Hz / K
    t = h * np.arange(K)
    s = math.sin(theta / 2)
    cs, sn = np.cos(w * t), np.sin(w * t)
    tilt = s * np.column_stack([cs, sn])
    dtilt = s * w * np.column_stack([-sn, cs])
    ddtilt = -s * w * w * np.column_stack([cs, sn])
    Q = required_heat_force(model, tilt, dtilt, ddtilt)
    nv = 3 * K  # variables dT[i, k] at index i*K + k
    A_eq = np.zeros((2 * K, nv))
    for k in range(K):
        for i in range(3):
            A_eq[2 * k:2 * k + 2, i * K + k] = B[:, i]
    b_eq = Q.reshape(-1)
    Pm = _power_rows(lam, C, h, K, nv)
    A_ub = np.vstack([Pm, -Pm])
    b_ub = np.concatenate([np.full(3 * K, Pmax), np.zeros(3 * K)])
    bounds = [(0.0, dmax[i]) for i in range(3) for _ in range(K)]
    res = linprog(np.zeros(nv), A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_eq, bounds=bounds,
                  method="highs")
    ok = res.status == 0
    if return_solution:
        if not ok:
            return False, None, None
        P = np.clip((Pm @ res.x).reshape(3, K).T, 0.0, Pmax)  # LP round-off (~1e-12 W)
        return True, P, res.x.reshape(3, K).T
    return ok


def circle_frequency_limit(model: WristModel, theta: float, f_max: float = 1.0,
                           rel_tol: float = 0.01, K: int = 120) -> float:
    """Highest frequency (Hz) of the circle ``theta``, ``phi = 2 pi f t`` that any admissible
    input can make the model follow (0 if the circle is not even statically reachable)."""
    lo = 1e-4
    if not circle_is_feasible(model, theta, lo, K):
        return 0.0
    hi = f_max
    if circle_is_feasible(model, theta, hi, K):
        return hi
    while (hi - lo) > rel_tol * lo:
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if circle_is_feasible(model, theta, mid, K) else (lo, mid)
    return lo


@dataclass(frozen=True)
class AuditReport:
    """What a parameter set can do (SI units; see :func:`audit`)."""

    params: str
    thermal_time_constant_s: float
    max_power_W: float
    max_temperature_C: float
    max_rise_K: float
    reach_max_deg: float
    reach_full_circle_deg: float
    hold_power_at_reach_W: float
    circle_theta_deg: float
    circle_frequency_limit_Hz: float
    circle_tolerance_deg: float
    circle_frequency_limit_within_Hz: float
    claims: dict[str, bool]

    def as_dict(self) -> dict:
        """Plain dict (JSON-ready)."""
        return asdict(self)


def audit(params: WristParams, circle_theta_deg: float = 15.0, claimed_range_deg: float = 50.0,
          claimed_bandwidth_Hz: float = 0.04, tolerance_frac: float = 0.2) -> AuditReport:
    """Audit a parameter set against the paper's claims (50° range, 0.04 Hz at 15°).

    The circle's frequency limit is given exactly (the pose on the circle at every instant)
    and within a tolerance of ``tolerance_frac * theta`` of top-view error, the criterion of
    the closed-loop bandwidth search.
    """
    model = WristModel(params)
    r = reach(model)
    th = math.radians(circle_theta_deg)
    flim = circle_frequency_limit(model, th)
    lam = np.asarray(params.effective_tca()["lam"])
    return AuditReport(
        params=params.name,
        thermal_time_constant_s=float(np.mean(np.asarray(params.effective_tca()["C_th"]) / lam)),
        max_power_W=params.max_power_W,
        max_temperature_C=params.supply.max_temperature_C,
        max_rise_K=float(max_temperature_rise(params).min()),
        reach_max_deg=math.degrees(r.max_theta_rad),
        reach_full_circle_deg=math.degrees(r.full_circle_theta_rad),
        hold_power_at_reach_W=static_power(
            params, 0.999 * r.max_theta_rad,
            r.phi_grid_rad[int(np.argmax(r.boundary_rad))]),
        circle_theta_deg=circle_theta_deg,
        circle_frequency_limit_Hz=flim,
        circle_tolerance_deg=tolerance_frac * circle_theta_deg,
        circle_frequency_limit_within_Hz=circle_frequency_limit_within(
            model, th, math.radians(tolerance_frac * circle_theta_deg)),
        claims={
            f"range {claimed_range_deg:g} deg in every direction":
                math.degrees(r.full_circle_theta_rad) >= claimed_range_deg,
            f"circle {circle_theta_deg:g} deg at {claimed_bandwidth_Hz:g} Hz":
                circle_frequency_limit_within(model, th, math.radians(
                    tolerance_frac * circle_theta_deg)) >= claimed_bandwidth_Hz,
        },
    )


def _topview_jacobian(tilt: np.ndarray) -> np.ndarray:
    """d(theta cos phi, theta sin phi)/d(tx, ty) at a tilt (rad per unit tilt), (2, 2)."""
    rho = float(np.hypot(*tilt))
    if rho < 1e-12:
        return 2.0 * np.eye(2)
    theta = 2 * math.asin(rho)
    g = theta / rho  # p = g(rho) * tilt
    dg = (2 / math.sqrt(1 - rho * rho) - g) / rho  # d g / d rho
    u = tilt / rho
    return g * np.eye(2) + dg * rho * np.outer(u, u)


def circle_error_rows(model: WristModel, theta: float, freq_Hz: float, K: int, n_dir: int,
                nv: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows ``n . (A dT_k - b_k) <= e`` of the top-view error of the circle (``nv``
    variables: the 3 K temperature rises, then the error ``e``).

    The linearisation of :func:`circle_min_error`: the heat force needed for the reference
    by inverse dynamics, and the static stiffness there; ``n`` runs over ``n_dir``
    directions (the inscribed ``n_dir``-gon of the error circle).
    """
    p = model.params
    B = heat_force_matrix(p)
    w = 2 * math.pi * freq_Hz
    h = 1.0 / freq_Hz / K
    t = h * np.arange(K)
    s = math.sin(theta / 2)
    cs, sn = np.cos(w * t), np.sin(w * t)
    tilt = s * np.column_stack([cs, sn])
    Q = required_heat_force(model, tilt, s * w * np.column_stack([-sn, cs]),
                            -s * w * w * np.column_stack([cs, sn]))
    dirs = np.stack([np.cos(2 * math.pi * np.arange(n_dir) / n_dir),
                     np.sin(2 * math.pi * np.arange(n_dir) / n_dir)], axis=1)
    A_ub, b_ub = [], []
    eps = 1e-6
    for k in range(K):
        Kst = np.column_stack([
            (required_heat_force(model, tilt[k] + eps * np.eye(2)[j])[0]
             - required_heat_force(model, tilt[k] - eps * np.eye(2)[j])[0]) / (2 * eps)
            for j in range(2)])
        G = _topview_jacobian(tilt[k]) @ np.linalg.solve(Kst, np.eye(2))
        A = G @ B
        b = G @ Q[k]
        for n in dirs:
            row = np.zeros(nv)
            row[[i * K + k for i in range(3)]] = n @ A
            row[-1] = -1.0
            A_ub.append(row)
            b_ub.append(n @ b)
    return np.asarray(A_ub), np.asarray(b_ub)


def circle_min_error(model: WristModel, theta: float, freq_Hz: float, K: int = 120,
                     n_dir: int = 16) -> float:
    """Least achievable maximum top-view error (rad) on the circle, over all admissible inputs.

    Linear programme: periodic temperature rises with ``0 <= P <= P_max``, ``T <= T_max``,
    minimising the largest deviation of the quasi-statically linearised pose from the circle
    (the heat force needed for the reference, from inverse dynamics, plus the static stiffness
    at the reference times the deviation). The deviation norm is the ``n_dir``-gon inscribed
    in the circle, so the value is a lower bound of the Euclidean maximum error.
    """
    p = model.params
    e = p.effective_tca()
    lam, C = np.asarray(e["lam"]), np.asarray(e["C_th"])
    dmax, Pmax = max_temperature_rise(p), p.max_power_W
    h = 1.0 / freq_Hz / K
    nv = 3 * K + 1
    A_ub, b_ub = circle_error_rows(model, theta, freq_Hz, K, n_dir, nv)
    Pm = _power_rows(lam, C, h, K, nv)
    A_ub = np.vstack([A_ub, Pm, -Pm])
    b_ub = np.concatenate([b_ub, np.full(3 * K, Pmax), np.zeros(3 * K)])
    c = np.zeros(nv)
    c[-1] = 1.0
    bounds = [(0.0, dmax[i]) for i in range(3) for _ in range(K)] + [(0.0, None)]
    res = linprog(c, A_ub=A_ub, b_ub=b_ub, bounds=bounds, method="highs")
    return float(res.x[-1]) if res.status == 0 else math.inf


def highest_frequency(ok: Callable[[float], bool], f_max: float = 1.0,
                      rel_tol: float = 0.02, f_min: float = 1e-4) -> float:
    """Largest frequency (Hz) in ``[f_min, f_max]`` with ``ok(f)``, by log bisection
    (``ok`` monotone: true below the limit); 0 if not even ``f_min`` is ok."""
    lo = f_min
    if not ok(lo):
        return 0.0
    hi = f_max
    if ok(hi):
        return hi
    while (hi - lo) > rel_tol * lo:
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo


def circle_frequency_limit_within(model: WristModel, theta: float, tolerance: float,
                                  f_max: float = 1.0, rel_tol: float = 0.02,
                                  K: int = 120) -> float:
    """Highest frequency (Hz) at which some admissible input keeps the top-view error of the
    circle below ``tolerance`` (rad) everywhere (see :func:`circle_min_error`)."""
    return highest_frequency(lambda f: circle_min_error(model, theta, f, K) <= tolerance,
                             f_max, rel_tol)
