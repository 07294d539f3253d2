"""References of the multi-segment arm: the tip's path in the top view, solved to module poses.

Section VI of the paper tracks a square and a circle with the arm's tip, seen from above
(Fig. "demo2"(b, c)), with periods of 200 s and 180 s. It gives no sizes; the defaults here
are a square of side 80 mm (corners 56.6 mm from the axis) and a circle of radius 50 mm,
about 10-12° per module, well inside the reach of ``arm3`` (docs/arm.md).

**Task space.** A :class:`TipCircle` or :class:`TipSquare` gives the tip's top-view point
``(x, y)`` (m, the arm's base frame) over time; :class:`TaskReference` solves it to module
poses with an inverse kinematics and offers the loop's multi-module contract:
``at(t) -> (theta, phi)``, each of shape ``(len(t), N)`` (``(N,)`` for a scalar ``t``).

**The inverse kinematics (equal bends).** The arm has 2N joint coordinates and the top view
two: the IK must choose. :class:`EqualBendIk` bends every module by the same ``theta`` in the
same direction ``phi`` (each relative to its own base). The arm is then a planar chain in
the vertical plane at ``phi``: module ``j``'s chord of length ``h_j`` leaves at
``(j - 1/2) theta`` from the base axis, so the tip's distance from the axis is

    rho(theta) = sum_j h_j sin((j - 1/2) theta),

monotone up to ``N theta`` of about 180°. ``phi`` is the direction of the point and
``theta`` solves ``rho(theta) = |(x, y)|`` (Newton, vectorised over time). Equal bends spread
the bend, and with it the heat, over the modules (in ``arm3`` the 3/2/1 TCA counts balance
the holding heat at equal bends, docs/arm.md) and keep every module far from its reach
limit; they are also what a per-module controller can follow, since each module's reference
does not depend on the others' states. The NMPC tracks the tip itself and uses these poses
only as a weak regulariser of the redundant directions.

**Equal bends are not least heating, and why not.** :func:`least_heating_pose` solves the
alternatives on the coupled statics (:meth:`~tcawrist.model.arm.ArmModel.
holding_temperatures`) for comparison (docs/arm.md, 24 points of each path). The least
total holding *power* puts the bend at the mount (a bend there swings the whole arm, so it
moves the tip most per degree): on ``arm3``'s square 9.5 % less power than equal bends
(2.57 against 2.84 W), but module 1 bent 17° on average against 1-2° in the others and the
hottest TCA at 98 °C against 66 °C. The least *hottest* TCA (min-max temperature) is
within 0.6 K of equal bends (65.9 against 66.4 °C on the square) with bends within 1° of
equal. Equal bends are kept: next to the coolest choice, in closed form, and a reference
each module can follow alone.

**Reach.** :func:`reach_check` samples a reference and checks, at every sample, that the
module poses exist (``theta`` within the IK's range) and that their least holding
temperatures (the coupled statics under gravity and payload) stay below ``T_max`` with a
margin: a path outside that set cannot be held, whatever the controller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from tcawrist.arm_params import ArmParams
from tcawrist.model.kinematics import from_top_view

__all__ = [
    "TipPath",
    "TipCircle",
    "TipSquare",
    "EqualBendIk",
    "TaskReference",
    "JointReference",
    "ReachReport",
    "reach_check",
    "HoldingPose",
    "holding_pose",
    "least_heating_pose",
    "ARM_TRAJECTORIES",
    "make_arm_reference",
    "arm_reference_cases",
]

TWO_PI = 2 * math.pi


class TipPath(Protocol):
    """A tip path in the top view."""

    @property
    def duration(self) -> float:
        """Length (s)."""
        ...

    def xy(self, t: Any) -> np.ndarray:
        """Tip top-view point (m), shape ``(..., 2)``."""
        ...


def _check_positive(obj: Any, *names: str) -> None:
    for n in names:
        v = getattr(obj, n)
        if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            raise ValueError(f"{type(obj).__name__}.{n}: must be a finite number > 0, got {v!r}")


@dataclass(frozen=True)
class TipCircle:
    """Circle of the tip about the arm's axis in the top view, counter-clockwise.

    Attributes
    ----------
    radius_m
        Radius (m); default 50 mm.
    period_s
        One lap (s); the paper's 180 s.
    phase_rad
        Direction at ``t = 0``.
    cycles
        Laps in :attr:`duration`.
    """

    radius_m: float = 0.05
    period_s: float = 180.0
    phase_rad: float = 0.0
    cycles: float = 1.0

    def __post_init__(self) -> None:
        _check_positive(self, "radius_m", "period_s", "cycles")

    @property
    def duration(self) -> float:
        """``cycles * period_s`` (s)."""
        return self.cycles * self.period_s

    def xy(self, t: Any) -> np.ndarray:
        """Tip point (m), shape ``(..., 2)``."""
        a = TWO_PI * np.asarray(t, float) / self.period_s + self.phase_rad
        return self.radius_m * np.stack([np.cos(a), np.sin(a)], axis=-1)


@dataclass(frozen=True)
class TipSquare:
    """Axis-aligned square of the tip (rotated by ``rotation_rad``), centred on the axis.

    Traversed counter-clockwise at constant speed from the middle of the edge at ``+x``,
    as the wrist's :class:`~tcawrist.control.references.Square`.

    Attributes
    ----------
    side_m
        Edge (m); default 80 mm.
    period_s
        One lap (s); the paper's 200 s.
    rotation_rad
        Rotation about the axis.
    cycles
        Laps in :attr:`duration`.
    """

    side_m: float = 0.08
    period_s: float = 200.0
    rotation_rad: float = 0.0
    cycles: float = 1.0

    def __post_init__(self) -> None:
        _check_positive(self, "side_m", "period_s", "cycles")

    @property
    def duration(self) -> float:
        """``cycles * period_s`` (s)."""
        return self.cycles * self.period_s

    def vertices(self) -> np.ndarray:
        """Start point and the four corners (m), shape (5, 2)."""
        a = self.side_m / 2
        pts = np.array([[a, 0.0], [a, a], [-a, a], [-a, -a], [a, -a]])
        c, s = math.cos(self.rotation_rad), math.sin(self.rotation_rad)
        return pts @ np.array([[c, s], [-s, c]])

    def xy(self, t: Any) -> np.ndarray:
        """Tip point (m), shape ``(..., 2)``."""
        v = self.vertices()
        closed = np.vstack([v, v[:1]])
        seg = np.diff(closed, axis=0)
        lens = np.hypot(seg[:, 0], seg[:, 1])
        cum = np.concatenate([[0.0], np.cumsum(lens)])
        s = np.mod(np.asarray(t, float) / self.period_s, 1.0) * cum[-1]
        k = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(lens) - 1)
        frac = (s - cum[k]) / lens[k]
        return closed[k] + frac[..., None] * seg[k]


@dataclass(frozen=True)
class EqualBendIk:
    """Inverse kinematics with every module bent alike (see the module docstring).

    Attributes
    ----------
    heights_m
        Plate distance ``h_j`` of each module (m), base to tip.
    max_theta_rad
        Largest bend per module the IK returns (default 40°, the modules' unloaded reach).
    """

    heights_m: tuple[float, ...]
    max_theta_rad: float = math.radians(40.0)

    @classmethod
    def of(cls, arm: ArmParams, max_theta_deg: float = 40.0) -> EqualBendIk:
        """The IK of an arm's geometry."""
        return cls(tuple(m.wrist.geometry.plate_distance_m for m in arm.modules),
                   math.radians(max_theta_deg))

    @property
    def n(self) -> int:
        """Modules."""
        return len(self.heights_m)

    def radial(self, theta: Any) -> tuple[np.ndarray, np.ndarray]:
        """Tip distance from the axis ``rho(theta)`` (m) and ``d rho / d theta``."""
        th = np.asarray(theta, float)
        rho, drho = np.zeros_like(th), np.zeros_like(th)
        for j, h in enumerate(self.heights_m):
            c = j + 0.5
            rho = rho + h * np.sin(c * th)
            drho = drho + h * c * np.cos(c * th)
        return rho, drho

    @property
    def max_radius_m(self) -> float:
        """Largest tip distance the IK reaches (m)."""
        return float(self.radial(self.max_theta_rad)[0])

    def solve(self, xy: Any) -> tuple[np.ndarray, np.ndarray]:
        """Module poses of tip points (m, ``(..., 2)``): ``theta``, ``phi`` of shape (..., N).

        Raises
        ------
        ValueError
            A point beyond :attr:`max_radius_m`.
        """
        xy = np.asarray(xy, float)
        r = np.hypot(xy[..., 0], xy[..., 1])
        if np.any(r > self.max_radius_m * (1 + 1e-12)):
            raise ValueError(f"tip point {float(r.max()) * 1e3:.1f} mm from the axis is beyond "
                             f"the equal-bend reach of {self.max_radius_m * 1e3:.1f} mm "
                             f"({math.degrees(self.max_theta_rad):g}° per module)")
        h_sum = sum(h * (j + 0.5) for j, h in enumerate(self.heights_m))
        th = r / h_sum
        for _ in range(30):
            rho, drho = self.radial(th)
            step = (rho - r) / drho
            th = np.clip(th - step, 0.0, self.max_theta_rad)
            if float(np.max(np.abs(step), initial=0.0)) < 1e-14:
                break
        _, phi = from_top_view(xy[..., 0], xy[..., 1])
        shape = (*r.shape, self.n)
        return (np.broadcast_to(th[..., None], shape).copy(),
                np.broadcast_to(np.asarray(phi)[..., None], shape).copy())


@dataclass(frozen=True)
class TaskReference:
    """A tip path solved to module poses, with an optional lead-in at the start point.

    Attributes
    ----------
    path
        The tip path (:class:`TipCircle`, :class:`TipSquare`).
    ik
        The inverse kinematics.
    lead_in_s
        Hold the path's start point this long before it starts (s).
    name
        Short name (for logs and figures).
    """

    path: TipCircle | TipSquare
    ik: EqualBendIk
    lead_in_s: float = 0.0
    name: str = ""

    @property
    def duration(self) -> float:
        """Lead-in plus the path (s)."""
        return self.lead_in_s + self.path.duration

    @property
    def n_modules(self) -> int:
        """Modules."""
        return self.ik.n

    def tip_xy(self, t: Any) -> np.ndarray:
        """Reference tip top-view point (m), ``(..., 2)``."""
        return self.path.xy(np.maximum(np.asarray(t, float) - self.lead_in_s, 0.0))

    def at(self, t: Any) -> tuple[np.ndarray, np.ndarray]:
        """Module poses ``(theta, phi)`` (rad), each ``(len(t), N)`` or ``(N,)``."""
        return self.ik.solve(self.tip_xy(t))


@dataclass(frozen=True)
class JointReference:
    """Constant module poses (joint space), e.g. a step of every module.

    Attributes
    ----------
    theta_rad, phi_rad
        Poses (rad), one per module.
    duration_s
        Length (s).
    """

    theta_rad: tuple[float, ...]
    phi_rad: tuple[float, ...]
    duration_s: float = 60.0

    @property
    def duration(self) -> float:
        """Length (s)."""
        return self.duration_s

    @property
    def n_modules(self) -> int:
        """Modules."""
        return len(self.theta_rad)

    def at(self, t: Any) -> tuple[np.ndarray, np.ndarray]:
        """Module poses (rad), each ``(len(t), N)`` or ``(N,)``."""
        shape = (*np.shape(t), self.n_modules)
        return (np.broadcast_to(np.asarray(self.theta_rad, float), shape).copy(),
                np.broadcast_to(np.asarray(self.phi_rad, float), shape).copy())


@dataclass(frozen=True)
class ReachReport:
    """Whether a reference can be held statically.

    Attributes
    ----------
    ok
        Every sample inside the reach.
    worst_temperature_C
        Highest least-holding temperature over the samples (°C).
    limit_C
        ``T_max - margin`` (°C).
    worst_t_s
        Time of the worst sample (s).
    max_theta_deg
        Largest module bend of the reference (°).
    messages
        What is out of reach, empty when ``ok``.
    """

    ok: bool
    worst_temperature_C: float
    limit_C: float
    worst_t_s: float
    max_theta_deg: float
    messages: tuple[str, ...] = field(default=())

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {"ok": self.ok, "worst_temperature_C": self.worst_temperature_C,
                "limit_C": self.limit_C, "worst_t_s": self.worst_t_s,
                "max_theta_deg": self.max_theta_deg, "messages": list(self.messages)}


def reach_check(model: Any, reference: Any, samples: int = 120,
                margin_K: float = 10.0) -> ReachReport:
    """Check that the least holding temperatures of a reference stay below ``T_max``.

    Parameters
    ----------
    model
        The arm model (:class:`~tcawrist.model.arm.ArmModel`) whose statics hold the poses.
    reference
        A multi-module reference (``at``, ``duration``).
    samples
        Samples over the duration.
    margin_K
        Keep this far below ``T_max`` (K): the room a controller needs to move.
    """
    from tcawrist.model import kinematics as kin

    t = np.linspace(0.0, reference.duration, samples, endpoint=False)
    th, ph = reference.at(t)
    tx, ty = kin.tilt_from_pose(th, ph)
    Q = np.stack([tx, ty], axis=-1).reshape(len(t), -1)
    t_max = min(m.wrist.supply.max_temperature_C for m in model.params.modules)
    limit = t_max - margin_K
    worst = np.array([float(np.max(model.holding_temperatures(q))) for q in Q])
    k = int(np.argmax(worst))
    msgs: list[str] = []
    if worst[k] > limit:
        msgs.append(f"holding the pose at t = {t[k]:.1f} s needs {worst[k]:.1f} °C, above "
                    f"T_max - {margin_K:g} K = {limit:.1f} °C: out of reach")
    return ReachReport(not msgs, float(worst[k]), limit, float(t[k]),
                       float(np.degrees(np.max(th))), tuple(msgs))


@dataclass(frozen=True)
class HoldingPose:
    """A static pose of the arm and the least heating that holds it.

    Attributes
    ----------
    q
        Tilt coordinates ``[tx_1, ty_1, ...]``.
    theta_deg, phi_deg
        Module poses (°), base to tip.
    power_W
        Steady holding power of all channels (W): ``sum n lambda (T - T_amb)``.
    hottest_C
        Hottest TCA's holding temperature (°C).
    tip_error_m
        Distance of the tip's top view from the asked point (m).
    converged
        The optimiser reported success (:func:`least_heating_pose`; True for a given pose).
    """

    q: np.ndarray
    theta_deg: tuple[float, ...]
    phi_deg: tuple[float, ...]
    power_W: float
    hottest_C: float
    tip_error_m: float = 0.0
    converged: bool = True


def holding_pose(model: Any, q: Any, xy: Any = None, converged: bool = True) -> HoldingPose:
    """The :class:`HoldingPose` of tilt coordinates ``q`` (``xy``: the tip point asked)."""
    from tcawrist.control.arm_safety import arm_thermal_step
    from tcawrist.model import kinematics as kin

    q = np.asarray(q, float).ravel()
    T = model.holding_temperatures(q)
    lam = arm_thermal_step(model.params, 0.1).lam
    th, ph = kin.pose_from_tilt(q[0::2], q[1::2])
    err = 0.0 if xy is None else float(np.hypot(*(model.tip_position(q)[:2] - xy)))
    return HoldingPose(q, tuple(np.degrees(th).tolist()), tuple(np.degrees(ph).tolist()),
                       float(lam @ (T - model.ambient_C)), float(np.max(T)), err, converged)


def least_heating_pose(model: Any, xy: Any, objective: str = "power",
                       q0: Any = None) -> HoldingPose:
    """The module poses that put the tip on a top-view point with the least heating.

    For comparison with :class:`EqualBendIk` (see the module docstring); no controller
    uses it. SLSQP on the coupled statics, from the equal-bend pose.

    Parameters
    ----------
    model
        :class:`~tcawrist.model.arm.ArmModel`.
    xy
        Tip point in the top view (m).
    objective
        ``"power"``: least total steady holding power; ``"hottest"``: least temperature
        of the hottest TCA (min-max, as an epigraph).
    q0
        Start (tilt coordinates); default the equal-bend pose.
    """
    from scipy.optimize import minimize

    from tcawrist.control.arm_safety import arm_thermal_step
    from tcawrist.model import kinematics as kin

    xy = np.asarray(xy, float).reshape(2)
    if q0 is None:
        th, ph = EqualBendIk.of(model.params).solve(xy)
        tx, ty = kin.tilt_from_pose(th, ph)
        q0 = np.stack([tx, ty], axis=-1).ravel()
    q0 = np.asarray(q0, float).ravel()
    lam = arm_thermal_step(model.params, 0.1).lam
    amb = model.ambient_C

    def tip(q: np.ndarray) -> np.ndarray:
        return (model.tip_position(q)[:2] - xy) * 1e3  # mm: a well-scaled constraint

    if objective == "power":
        r = minimize(lambda q: float(lam @ (model.holding_temperatures(q) - amb)), q0,
                     constraints=[{"type": "eq", "fun": tip}], method="SLSQP",
                     options={"ftol": 1e-9, "maxiter": 200})
        q = r.x
    elif objective == "hottest":
        x0 = np.append(q0, float(np.max(model.holding_temperatures(q0))))
        r = minimize(lambda x: x[-1], x0, method="SLSQP",
                     constraints=[{"type": "eq", "fun": lambda x: tip(x[:-1])},
                                  {"type": "ineq", "fun": lambda x: x[-1]
                                   - model.holding_temperatures(x[:-1])}],
                     options={"ftol": 1e-9, "maxiter": 200})
        q = r.x[:-1]
    else:
        raise ValueError(f"least_heating_pose: objective must be 'power' or 'hottest', got "
                         f"{objective!r}")
    return holding_pose(model, q, xy, bool(r.success))


#: Named arm references: the paper's two (Sec. VI) and faster / larger ones.
ARM_TRAJECTORIES: dict[str, tuple[type, dict[str, float]]] = {
    "square": (TipSquare, {"side_m": 0.08, "period_s": 200.0}),
    "circle": (TipCircle, {"radius_m": 0.05, "period_s": 180.0}),
    "square-fast": (TipSquare, {"side_m": 0.08, "period_s": 60.0}),
    "circle-fast": (TipCircle, {"radius_m": 0.05, "period_s": 60.0}),
    "circle-large": (TipCircle, {"radius_m": 0.08, "period_s": 180.0}),
}


def make_arm_reference(name: str, arm: ArmParams, *, lead_in_s: float = 0.0,
                       cycles: float = 1.0, **options: float) -> TaskReference:
    """A named tip reference (:data:`ARM_TRAJECTORIES`) solved by :class:`EqualBendIk`.

    ``options`` override the path's fields (SI: ``radius_m``, ``side_m``, ``period_s``, or
    ``radius_mm`` / ``side_mm`` in millimetres); unknown keywords are rejected.
    """
    if name not in ARM_TRAJECTORIES:
        raise ValueError(f"unknown arm trajectory {name!r}; expected one of "
                         f"{', '.join(ARM_TRAJECTORIES)}")
    cls, base = ARM_TRAJECTORIES[name]
    opts: dict[str, float] = {**base, "cycles": float(cycles)}
    fields = set(cls.__dataclass_fields__)
    given: dict[str, tuple[str, float]] = {}  # field -> the key and value as given
    for key, value in options.items():
        k, v = key, float(value)
        if key.endswith("_mm"):
            k, v = key[:-3] + "_m", v * 1e-3
        if k not in fields:
            raise ValueError(f"{name}: unknown option {key!r}; expected one of "
                             f"{', '.join(sorted(fields))} (or *_mm)")
        opts[k] = v
        given[k] = (key, float(value))
    if not (math.isfinite(lead_in_s) and lead_in_s >= 0):
        raise ValueError(f"lead_in_s must be a finite time >= 0 s, got {lead_in_s}")
    try:
        path = cls(**opts)
    except ValueError as exc:  # name the option as given (mm stays mm), not the field
        field_name = next((f for f in given if f"{cls.__name__}.{f}" in str(exc)), None)
        if field_name is None:
            raise
        key, value = given[field_name]
        raise ValueError(f"{name}: option {key}={value:g} is out of range "
                         f"({str(exc).split(': ', 1)[-1].split(', got')[0]})") from None
    return TaskReference(path, EqualBendIk.of(arm), float(lead_in_s), name)


def arm_reference_cases() -> tuple[str, ...]:
    """Names of :data:`ARM_TRAJECTORIES`."""
    return tuple(ARM_TRAJECTORIES)
