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
from dataclasses import asdict, dataclass

import numpy as np
from scipy.optimize import linprog

from tcawrist.model import kinematics as kin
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
    "static_power",
]

_U = np.stack([np.cos(kin.TCA_ANGLES_RAD), np.sin(kin.TCA_ANGLES_RAD)])  # (2, 3)


def heat_force_matrix(params: WristParams) -> np.ndarray:
    """``B`` with ``Q_heat = B dT`` in tilt coordinates (N·m per K), shape (2, 3)."""
    c = np.asarray(params.effective_tca()["c"])
    return 2 * params.geometry.plate_radius_m * _U * c


def _max_rise(params: WristParams) -> np.ndarray:
    """Per-TCA admissible temperature rise: min(T_max, steady state at P_max) - T_amb."""
    lam = np.asarray(params.effective_tca()["lam"])
    by_temp = params.supply.max_temperature_C - params.environment.ambient_C
    return np.minimum(by_temp, params.max_power_W / lam)


def required_heat_force(model: WristModel, tilt: np.ndarray, dtilt: np.ndarray | None = None,
                        ddtilt: np.ndarray | None = None) -> np.ndarray:
    """Heat force (tilt coordinates) that makes the model follow a tilt trajectory.

    Parameters
    ----------
    model
        The (derived) model.
    tilt, dtilt, ddtilt
        Tilt coordinates and their first two derivatives, shape (n, 2); velocities and
        accelerations default to zero (static equilibrium).

    Returns
    -------
    ndarray
        ``Q_req``, shape (n, 2).
    """
    tilt = np.atleast_2d(np.asarray(tilt, float))
    n = tilt.shape[0]
    dtilt = np.zeros((n, 2)) if dtilt is None else np.atleast_2d(dtilt)
    ddtilt = np.zeros((n, 2)) if ddtilt is None else np.atleast_2d(ddtilt)
    Ta = model.params.environment.ambient_C
    out = np.empty((n, 2))
    for k in range(n):
        xi = np.array([*tilt[k], *dtilt[k], Ta, Ta, Ta])
        qdd0 = model.dynamics_internal(xi, np.zeros(3))[2:4]
        out[k] = model.mass_matrix_tilt(*tilt[k]) @ (ddtilt[k] - qdd0)
    return out


def _static_feasible(B: np.ndarray, q: np.ndarray, dmax: np.ndarray) -> bool:
    res = linprog(np.zeros(3), A_eq=B, b_eq=q, bounds=list(zip(np.zeros(3), dmax, strict=True)),
                  method="highs")
    return res.status == 0


def reach_boundary(model: WristModel, phi: np.ndarray, tol_deg: float = 0.01) -> np.ndarray:
    """Largest statically reachable bending angle (rad) in each direction ``phi``."""
    p = model.params
    B, dmax = heat_force_matrix(p), _max_rise(p)
    out = []
    for ph in np.atleast_1d(phi):
        u = np.array([math.cos(ph), math.sin(ph)])
        lo, hi = 0.0, math.sin(math.radians(89) / 2)
        while 2 * (math.asin(hi) - math.asin(lo)) > math.radians(tol_deg):
            mid = 0.5 * (lo + hi)
            q = required_heat_force(model, mid * u[None, :])[0]
            lo, hi = (mid, hi) if _static_feasible(B, q, dmax) else (lo, mid)
        out.append(2 * math.asin(lo))
    return np.asarray(out)


@dataclass(frozen=True)
class Reach:
    """Static reach: the largest bend in the best direction and in every direction."""

    max_theta_rad: float  #: best direction (towards a TCA or between two)
    full_circle_theta_rad: float  #: reachable in every direction
    phi_grid_rad: tuple[float, ...]
    boundary_rad: tuple[float, ...]


def reach(model: WristModel, n_phi: int = 25) -> Reach:
    """Static reach over one 120° sector (the mechanism's symmetry covers the rest)."""
    phi = math.pi / 2 + np.linspace(0, 2 * math.pi / 3, n_phi)
    b = reach_boundary(model, phi)
    return Reach(float(b.max()), float(b.min()), tuple(phi), tuple(b))


def static_power(params: WristParams, theta: float, phi: float = math.pi / 2) -> float:
    """Total steady power (W) to hold the pose ``(theta, phi)`` with the least heat."""
    model = WristModel(params)
    tilt = math.sin(theta / 2) * np.array([[math.cos(phi), math.sin(phi)]])
    q = required_heat_force(model, tilt)[0]
    lam = np.asarray(params.effective_tca()["lam"])
    B, dmax = heat_force_matrix(params), _max_rise(params)
    res = linprog(lam, A_eq=B, b_eq=q, bounds=list(zip(np.zeros(3), dmax, strict=True)),
                  method="highs")
    return float(res.fun) if res.status == 0 else math.inf


def _power_rows(lam: np.ndarray, C: np.ndarray, h: float, K: int, nv: int) -> np.ndarray:
    """Rows giving the periodic ZOH power ``P_ik`` from temperature rises ``dT[i*K + k]``.

    Exact for power held over steps of ``h``:
    ``P_ik = lam_i (dT_{i,k+1} - a_i dT_{i,k}) / (1 - a_i)``, ``a_i = exp(-h lam_i / C_i)``.
    """
    a = np.exp(-h * lam / C)
    Pm = np.zeros((3 * K, nv))
    for i in range(3):
        g = lam[i] / (1 - a[i])
        for k in range(K):
            Pm[i * K + k, i * K + (k + 1) % K] += g
            Pm[i * K + k, i * K + k] -= g * a[i]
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
    B, dmax = heat_force_matrix(p), _max_rise(p)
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
        max_rise_K=float(_max_rise(params).min()),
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
    B, dmax, Pmax = heat_force_matrix(p), _max_rise(p), p.max_power_W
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
    nv = 3 * K + 1
    A_ub, b_ub = [], []
    eps = 1e-6
    for k in range(K):
        Kst = np.column_stack([
            (required_heat_force(model, tilt[k] + eps * np.eye(2)[j])[0]
             - required_heat_force(model, tilt[k] - eps * np.eye(2)[j])[0]) / (2 * eps)
            for j in range(2)])
        G = _topview_jacobian(tilt[k]) @ np.linalg.solve(Kst, np.eye(2))
        A = G @ B  # d(top-view deviation)/d(dT_k)
        b = G @ Q[k]
        for n in dirs:
            row = np.zeros(nv)
            row[[i * K + k for i in range(3)]] = n @ A
            row[-1] = -1.0
            A_ub.append(row)
            b_ub.append(n @ b)
    Pm = _power_rows(lam, C, h, K, nv)
    A_ub = np.vstack([np.asarray(A_ub), Pm, -Pm])
    b_ub = np.concatenate([np.asarray(b_ub), np.full(3 * K, Pmax), np.zeros(3 * K)])
    c = np.zeros(nv)
    c[-1] = 1.0
    bounds = [(0.0, dmax[i]) for i in range(3) for _ in range(K)] + [(0.0, None)]
    res = linprog(c, A_ub=A_ub, b_ub=b_ub, bounds=bounds, method="highs")
    return float(res.x[-1]) if res.status == 0 else math.inf


def circle_frequency_limit_within(model: WristModel, theta: float, tolerance: float,
                                  f_max: float = 1.0, rel_tol: float = 0.02,
                                  K: int = 120) -> float:
    """Highest frequency (Hz) at which some admissible input keeps the top-view error of the
    circle below ``tolerance`` (rad) everywhere (see :func:`circle_min_error`)."""
    lo = 1e-4
    if circle_min_error(model, theta, lo, K) > tolerance:
        return 0.0
    hi = f_max
    if circle_min_error(model, theta, hi, K) <= tolerance:
        return hi
    while (hi - lo) > rel_tol * lo:
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if circle_min_error(model, theta, mid, K) <= tolerance else (lo, mid)
    return lo
