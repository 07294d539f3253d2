"""Where a wrist can go: the static reachable set, computed once, by linear programming.

In tilt coordinates the TCA heat force is linear in the temperature rises and
independent of the pose, ``Q_heat = B dT`` (:func:`heat_force_matrix`), and the full
model's inverse statics give the heat force a pose needs (:func:`required_heat_force`).
A pose is statically reachable if some admissible temperatures
``T_amb <= T_i <= min(T_max, T_amb + P_max / lambda_i)`` produce it: a linear feasibility
problem (HiGHS). :func:`reach_boundary` bisects it in each direction; :func:`reach` is
the audit's summary and :func:`reachable` the check of references that ``tcawrist
track`` and ``tcawrist rig run`` print.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import linprog

from tcawrist.model import kinematics as kin
from tcawrist.model.kinematics import from_top_view, top_view
from tcawrist.model.wrist import WristModel
from tcawrist.params import WristParams

__all__ = ["heat_force_matrix", "required_heat_force", "reach_boundary", "Reach", "reach",
           "ReachEntry", "ReachReport", "reachable", "max_temperature_rise"]

_U = np.stack([np.cos(kin.TCA_ANGLES_RAD), np.sin(kin.TCA_ANGLES_RAD)])  # (2, 3)


def heat_force_matrix(params: WristParams) -> np.ndarray:
    """``B`` with ``Q_heat = B dT`` in tilt coordinates (N·m per K), shape (2, 3)."""
    c = np.asarray(params.effective_tca()["c"])
    return 2 * params.geometry.plate_radius_m * _U * c


def max_temperature_rise(params: WristParams) -> np.ndarray:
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
    B, dmax = heat_force_matrix(p), max_temperature_rise(p)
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


@dataclass(frozen=True)
class ReachEntry:
    """How one reference sits in the reachable set.

    Attributes
    ----------
    name
        Label of the reference.
    inside
        True if every sample lies inside the reachable set.
    margin_rad
        Smallest distance of a sample to the set's boundary in the top view (rad);
        negative when the reference leaves the set (then: the largest excursion outside).
    fraction_outside
        Share of the samples outside.
    first_outside_s
        First time the reference is outside (s), ``None`` if never.
    """

    name: str
    inside: bool
    margin_rad: float
    fraction_outside: float
    first_outside_s: float | None

    def message(self) -> str:
        """A one-line human-readable verdict (degrees)."""
        if self.inside:
            return (f"{self.name}: inside the quasi-static reachable set "
                    f"(margin {math.degrees(self.margin_rad):.2f} deg)")
        return (f"{self.name}: leaves the quasi-static reachable set at t = "
                f"{self.first_outside_s:g} s, by up to {math.degrees(-self.margin_rad):.2f} "
                f"deg ({100 * self.fraction_outside:.0f}% of the time outside); the wrist "
                f"cannot follow it there at T <= T_max")


@dataclass(frozen=True)
class ReachReport:
    """Quasi-static reachable set of a parameter set and the verdict for some references.

    Attributes
    ----------
    params_name
        Parameter set used.
    cap_temperature_C
        Highest steady temperature of each TCA, ``min(T_max, T_amb + P_max / lambda_i)``.
    boundary
        Top-view vertices of the reachable set (rad), counter-clockwise, shape (m, 2).
    max_theta_rad
        Largest bending angle in the set (rad).
    entries
        One :class:`ReachEntry` per reference.
    """

    params_name: str
    cap_temperature_C: tuple[float, float, float]
    boundary: np.ndarray
    max_theta_rad: float
    entries: tuple[ReachEntry, ...]

    @property
    def ok(self) -> bool:
        """True when every reference stays inside."""
        return all(e.inside for e in self.entries)

    def warnings(self) -> list[str]:
        """Messages for the references that leave the set."""
        return [e.message() for e in self.entries if not e.inside]

    def contains(self, x: Any, y: Any) -> np.ndarray:
        """Radial margin (rad) of top-view points to the boundary (> 0 inside)."""
        th, ph = from_top_view(x, y)
        return _radial_margin(self.boundary, th, ph)


def _radial_margin(boundary: np.ndarray, theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Boundary bend minus the bend of each pose in its direction (rad; > 0 inside).

    ``boundary`` holds top-view points around the full circle; between two neighbours
    the boundary is the straight segment joining them.
    """
    bphi = np.mod(np.arctan2(boundary[:, 1], boundary[:, 0]), 2 * math.pi)
    order = np.argsort(bphi)
    b, bphi = boundary[order], bphi[order]
    theta = np.asarray(theta, float)
    phi = np.mod(np.asarray(phi, float), 2 * math.pi)
    j = np.searchsorted(bphi, phi) % len(b)
    i = (j - 1) % len(b)
    p0, p1 = b[i], b[j]
    u = np.stack([np.cos(phi), np.sin(phi)], axis=-1)
    # the ray s u meets the segment p0 + w (p1 - p0) at s = cross(p0, d) / cross(u, d)
    d = p1 - p0
    cross_ud = u[..., 0] * d[..., 1] - u[..., 1] * d[..., 0]
    cross_pd = p0[..., 0] * d[..., 1] - p0[..., 1] * d[..., 0]
    safe = np.where(np.abs(cross_ud) > 1e-15, cross_ud, 1.0)
    s = np.where(np.abs(cross_ud) > 1e-15, cross_pd / safe, np.hypot(p0[..., 0], p0[..., 1]))
    return s - theta


def reachable(params: WristParams, refs: Mapping[str, Any] | Sequence[Any],
              n_phi: int = 48, dt: float = 0.1, tol_deg: float = 0.05) -> ReachReport:
    """Static reachable set of a parameter set, and whether references leave it.

    The set is the one of :func:`reach_boundary` (exact: linear programming over every
    admissible temperature, ``T_amb <= T_i <= min(T_max, T_amb + P_max / lambda_i)``), in
    ``n_phi`` directions over the full circle (the per-TCA spread of a twin breaks the
    120° symmetry); between directions the boundary is the straight segment in the top
    view. A reference sample is inside when its bend is below the boundary's in its
    direction; the margin is the radial distance to the boundary.

    Parameters
    ----------
    params
        The parameter set (with load, TCA count and wind factor already applied).
    refs
        References by name (or a sequence, then named by their class).
    n_phi
        Directions of the boundary.
    dt
        Sampling period of the references (s).
    tol_deg
        Bisection tolerance of the boundary (deg).

    Returns
    -------
    ReachReport
    """
    model = WristModel(params)
    cap = tuple(float(v) for v in params.environment.ambient_C + max_temperature_rise(params))
    phi = np.linspace(0.0, 2 * math.pi, n_phi, endpoint=False)
    radius = reach_boundary(model, phi, tol_deg)
    boundary = top_view(radius, phi)
    items = refs.items() if isinstance(refs, Mapping) else [
        (type(r).__name__.lower(), r) for r in refs]
    entries = []
    for name, ref in items:
        t = np.arange(0.0, ref.duration + 0.5 * dt, dt)
        th, ph = (np.asarray(v, float) for v in ref.at(t))
        sd = _radial_margin(boundary, th, ph)
        out = sd < 0
        entries.append(ReachEntry(
            name=name, inside=not out.any(), margin_rad=float(np.min(sd)),
            fraction_outside=float(out.mean()),
            first_outside_s=float(t[np.argmax(out)]) if out.any() else None))
    return ReachReport(params_name=params.name, cap_temperature_C=cap, boundary=boundary,
                       max_theta_rad=float(np.max(radius)), entries=tuple(entries))
