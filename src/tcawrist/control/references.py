"""Reference trajectories of the paper's experiments (Section V) and their reachability.

Every reference is a frozen dataclass with ``at(t) -> (theta, phi)`` (rad, vectorised
over ``t`` in s) and ``duration`` (s). Shapes are drawn in the *top-view* plane, the
point ``(theta cos phi, theta sin phi)`` (rad) seen from above the wrist, as in the
paper's Fig. "track_second_top". ``phi`` is returned in ``[0, 2 pi)``; where ``theta = 0``
it is 0 (undefined).

Sizes: the paper gives none for the circle, square and star. Its parameter set (preset
``paper``) reaches only a hexagon of about 9.7° circumradius / 8.4° inradius at
``T <= T_max = 150 °C`` (quasi-statically, see :func:`reachable`), and with a 35 s thermal
time constant a 60 s period leaves much less than that (docs/control.md derives ~3° for a
circle). The defaults are a circle of radius 3°, a square of side 5° (corners at 3.5°)
and a five-pointed star with tips at 4° and inner corners at 1.6°. The workspace step
sequence (0 -> 50°), the phi sweep at 50° and the 15° bandwidth circle are reproduced as
printed; they leave the ``paper`` set's reachable set, which :func:`reachable` reports.

Options are passed to :func:`make_reference` by keyword, in the dataclass field's SI unit
(``radius_rad=0.05``) or in degrees by replacing the ``_rad`` suffix with ``_deg``
(``radius_deg=3``); unknown keywords are rejected.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from tcawrist.params import WristParams

__all__ = [
    "Trajectory",
    "Circle",
    "Square",
    "Star",
    "Steps",
    "Sweep",
    "BandwidthCircle",
    "TRAJECTORIES",
    "make_reference",
    "top_view",
    "from_top_view",
    "ReachEntry",
    "ReachReport",
    "reachable",
    "static_pose",
]

TWO_PI = 2 * math.pi
_DEG = math.pi / 180


@runtime_checkable
class Trajectory(Protocol):
    """A reference: pose as a function of time."""

    @property
    def duration(self) -> float:
        """Length of the reference (s)."""
        ...

    def at(self, t: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(theta, phi)`` (rad) at time(s) ``t`` (s)."""
        ...


# ----------------------------------------------------------------------------- helpers
def top_view(theta: Any, phi: Any) -> tuple[np.ndarray, np.ndarray]:
    """Top-view point ``(theta cos phi, theta sin phi)`` (rad) of a pose."""
    theta, phi = np.asarray(theta, float), np.asarray(phi, float)
    return theta * np.cos(phi), theta * np.sin(phi)


def from_top_view(x: Any, y: Any) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`top_view`: ``theta >= 0``, ``phi`` in ``[0, 2 pi)`` (0 at the centre)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    theta = np.hypot(x, y)
    phi = np.mod(np.arctan2(y, x), TWO_PI)
    phi = np.where((theta == 0) | (phi >= TWO_PI), 0.0, phi)
    return theta, phi


def _positive(obj: Any, *names: str) -> None:
    for n in names:
        v = getattr(obj, n)
        if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            raise ValueError(f"{type(obj).__name__}.{n}: must be a finite number > 0, got {v!r}")


def _finite(obj: Any, *names: str) -> None:
    for n in names:
        v = getattr(obj, n)
        if not (isinstance(v, int | float) and math.isfinite(v)):
            raise ValueError(f"{type(obj).__name__}.{n}: must be a finite number, got {v!r}")


def _polyline(vertices: np.ndarray, t: np.ndarray, period: float) -> tuple[np.ndarray, ...]:
    """Point on a closed polyline traversed at constant speed, one lap per ``period``."""
    closed = np.vstack([vertices, vertices[:1]])
    seg = np.diff(closed, axis=0)
    lens = np.hypot(seg[:, 0], seg[:, 1])
    cum = np.concatenate([[0.0], np.cumsum(lens)])
    s = np.mod(t / period, 1.0) * cum[-1]
    k = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(lens) - 1)
    frac = (s - cum[k]) / lens[k]
    p = closed[k] + frac[..., None] * seg[k]
    return from_top_view(p[..., 0], p[..., 1])


# ----------------------------------------------------------------------------- shapes
@dataclass(frozen=True)
class Circle:
    """Circle centred on the straight pose in the top view, counter-clockwise.

    ``theta = radius``, ``phi = 2 pi t / period + phase``.

    Attributes
    ----------
    radius_rad
        Bending angle on the circle (rad); default 3°.
    period_s
        Time for one lap (s); the paper's 60 s.
    phase_rad
        Direction at ``t = 0`` (rad).
    cycles
        Laps in :attr:`duration`.
    """

    radius_rad: float = 3.0 * _DEG
    period_s: float = 60.0
    phase_rad: float = 0.0
    cycles: float = 1.0

    def __post_init__(self) -> None:
        _positive(self, "radius_rad", "period_s", "cycles")
        _finite(self, "phase_rad")

    @property
    def duration(self) -> float:
        """``cycles * period_s`` (s)."""
        return self.cycles * self.period_s

    def at(self, t: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(theta, phi)`` (rad) at ``t`` (s)."""
        t = np.asarray(t, float)
        phi = np.mod(TWO_PI * t / self.period_s + self.phase_rad, TWO_PI)
        return np.full_like(t, self.radius_rad), phi


@dataclass(frozen=True)
class Square:
    """Axis-aligned square (rotated by ``rotation_rad``) centred in the top view.

    Traversed counter-clockwise at constant speed, starting at the middle of the edge at
    ``+x`` (so corner ``k`` = 0..3, at direction ``45° + 90° k + rotation``, is passed at
    ``t = (k + 1/2) period / 4``).

    Attributes
    ----------
    side_rad
        Edge length in the top view (rad); default 5° (corners at 3.54°).
    period_s
        Time for one lap (s); the paper's 60 s.
    rotation_rad
        Rotation of the square about the centre (rad).
    cycles
        Laps in :attr:`duration`.
    """

    side_rad: float = 5.0 * _DEG
    period_s: float = 60.0
    rotation_rad: float = 0.0
    cycles: float = 1.0

    def __post_init__(self) -> None:
        _positive(self, "side_rad", "period_s", "cycles")
        _finite(self, "rotation_rad")

    @property
    def duration(self) -> float:
        """``cycles * period_s`` (s)."""
        return self.cycles * self.period_s

    def vertices(self) -> np.ndarray:
        """Top-view path vertices (rad), shape (5, 2): start point, then the 4 corners."""
        a = self.side_rad / 2
        pts = np.array([[a, 0.0], [a, a], [-a, a], [-a, -a], [a, -a]])
        c, s = math.cos(self.rotation_rad), math.sin(self.rotation_rad)
        return pts @ np.array([[c, s], [-s, c]])

    def corners(self) -> np.ndarray:
        """The four corners (rad), shape (4, 2), in the order they are passed."""
        return self.vertices()[1:]

    def at(self, t: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(theta, phi)`` (rad) at ``t`` (s)."""
        return _polyline(self.vertices(), np.asarray(t, float), self.period_s)


@dataclass(frozen=True)
class Star:
    """Regular five-pointed star centred in the top view, traversed at constant speed.

    Its outline has ten equal edges alternating between tips (radius ``outer_rad``) and
    inner corners (radius ``inner_rad``); it starts at the tip at direction
    ``rotation_rad`` (default 90°) and runs counter-clockwise, so vertex ``j`` = 0..9 is
    passed at ``t = j period / 10``.

    Attributes
    ----------
    outer_rad
        Tip radius (rad); default 4°.
    inner_rad
        Inner corner radius (rad); default 1.6° (a fairly deep star, 0.4 of the tips).
    period_s
        Time for one lap (s); the paper's 90 s.
    rotation_rad
        Direction of the first tip (rad).
    cycles
        Laps in :attr:`duration`.
    """

    outer_rad: float = 4.0 * _DEG
    inner_rad: float = 1.6 * _DEG
    period_s: float = 90.0
    rotation_rad: float = math.pi / 2
    cycles: float = 1.0

    def __post_init__(self) -> None:
        _positive(self, "outer_rad", "inner_rad", "period_s", "cycles")
        _finite(self, "rotation_rad")
        if self.inner_rad >= self.outer_rad:
            raise ValueError(f"Star: inner_rad ({self.inner_rad:g}) must be smaller than "
                             f"outer_rad ({self.outer_rad:g})")

    @property
    def duration(self) -> float:
        """``cycles * period_s`` (s)."""
        return self.cycles * self.period_s

    def vertices(self) -> np.ndarray:
        """The ten outline vertices (rad), shape (10, 2), tips at even indices."""
        j = np.arange(10)
        ang = self.rotation_rad + j * math.pi / 5
        rad = np.where(j % 2 == 0, self.outer_rad, self.inner_rad)
        return np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])

    def at(self, t: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(theta, phi)`` (rad) at ``t`` (s)."""
        return _polyline(self.vertices(), np.asarray(t, float), self.period_s)


@dataclass(frozen=True)
class Steps:
    """The workspace step sequence: ``theta`` from ``start`` to ``stop`` in equal steps.

    Each level is held for ``hold_s``; defaults are the paper's 0° -> 50° in 10° steps
    every 15 s at ``phi = 90°`` (six levels, 90 s). After the last level the reference
    stays there.

    Attributes
    ----------
    start_rad, stop_rad, step_rad
        First level, last level and increment of ``theta`` (rad).
    hold_s
        Time at each level (s).
    phi_rad
        Fixed bending direction (rad).
    """

    start_rad: float = 0.0
    stop_rad: float = 50.0 * _DEG
    step_rad: float = 10.0 * _DEG
    hold_s: float = 15.0
    phi_rad: float = math.pi / 2

    def __post_init__(self) -> None:
        _positive(self, "step_rad", "hold_s")
        _finite(self, "start_rad", "stop_rad", "phi_rad")
        if self.start_rad < 0 or self.stop_rad < self.start_rad:
            raise ValueError("Steps: need 0 <= start_rad <= stop_rad")

    @property
    def levels(self) -> np.ndarray:
        """The ``theta`` levels (rad)."""
        n = int(math.floor((self.stop_rad - self.start_rad) / self.step_rad + 1e-9))
        return self.start_rad + self.step_rad * np.arange(n + 1)

    @property
    def duration(self) -> float:
        """``len(levels) * hold_s`` (s)."""
        return len(self.levels) * self.hold_s

    def at(self, t: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(theta, phi)`` (rad) at ``t`` (s)."""
        t = np.asarray(t, float)
        lv = self.levels
        k = np.clip(np.floor(t / self.hold_s + 1e-9).astype(int), 0, len(lv) - 1)
        theta = lv[k]
        phi = np.where(theta > 0, np.mod(self.phi_rad, TWO_PI), 0.0)
        return theta, phi


@dataclass(frozen=True)
class Sweep:
    """The phi sweep at fixed ``theta``: hold, ramp ``phi`` linearly, hold.

    Defaults: ``theta = 50°``, ``phi`` 90° -> 210° (the paper's Fig. "workspace2"); the
    paper gives no timing, so 15 s at 90°, a 60 s ramp (2°/s) and 15 s at 210° (90 s).

    Attributes
    ----------
    theta_rad
        Fixed bending angle (rad).
    phi_start_rad, phi_stop_rad
        Direction at the start and the end of the ramp (rad); the ramp takes the
        direct way, so it may run backwards or cross 0°.
    hold_s
        Time held at each end (s).
    ramp_s
        Duration of the ramp (s).
    """

    theta_rad: float = 50.0 * _DEG
    phi_start_rad: float = 90.0 * _DEG
    phi_stop_rad: float = 210.0 * _DEG
    hold_s: float = 15.0
    ramp_s: float = 60.0

    def __post_init__(self) -> None:
        _positive(self, "theta_rad", "ramp_s")
        _finite(self, "phi_start_rad", "phi_stop_rad", "hold_s")
        if self.hold_s < 0:
            raise ValueError(f"Sweep.hold_s: must be >= 0, got {self.hold_s!r}")

    @property
    def duration(self) -> float:
        """``2 hold_s + ramp_s`` (s)."""
        return 2 * self.hold_s + self.ramp_s

    def at(self, t: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(theta, phi)`` (rad) at ``t`` (s)."""
        t = np.asarray(t, float)
        frac = np.clip((t - self.hold_s) / self.ramp_s, 0.0, 1.0)
        phi = self.phi_start_rad + frac * (self.phi_stop_rad - self.phi_start_rad)
        return np.full_like(t, self.theta_rad), np.mod(phi, TWO_PI)


@dataclass(frozen=True)
class BandwidthCircle:
    """The bandwidth test: ``theta`` fixed, ``phi = 2 pi f t`` (paper: 15°, up to 0.04 Hz).

    Attributes
    ----------
    theta_rad
        Bending angle (rad).
    frequency_hz
        Laps per second.
    cycles
        Laps in :attr:`duration`.
    """

    theta_rad: float = 15.0 * _DEG
    frequency_hz: float = 0.04
    cycles: float = 3.0

    def __post_init__(self) -> None:
        _positive(self, "theta_rad", "frequency_hz", "cycles")

    @property
    def duration(self) -> float:
        """``cycles / frequency_hz`` (s)."""
        return self.cycles / self.frequency_hz

    def at(self, t: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(theta, phi)`` (rad) at ``t`` (s)."""
        t = np.asarray(t, float)
        return np.full_like(t, self.theta_rad), np.mod(TWO_PI * self.frequency_hz * t, TWO_PI)


# ----------------------------------------------------------------------------- registry
#: Trajectory name -> factory (the dataclass); see :func:`make_reference`.
TRAJECTORIES: dict[str, Callable[..., Trajectory]] = {
    "circle": Circle,
    "square": Square,
    "star": Star,
    "steps": Steps,
    "sweep": Sweep,
    "bandwidth": BandwidthCircle,
}


def _options(cls: type) -> list[str]:
    names = []
    for f in dataclasses.fields(cls):
        names.append(f.name)
        if f.name.endswith("_rad"):
            names.append(f.name[:-4] + "_deg")
    return names


def make_reference(name: str, **options: Any) -> Trajectory:
    """Build a reference trajectory by name, with strictly checked options.

    Parameters
    ----------
    name
        One of :data:`TRAJECTORIES` (``circle``, ``square``, ``star``, ``steps``,
        ``sweep``, ``bandwidth``).
    **options
        Dataclass fields of that trajectory; a field ending in ``_rad`` may be given in
        degrees with the suffix ``_deg`` instead (not both).

    Returns
    -------
    Trajectory

    Raises
    ------
    ValueError
        Unknown name, unknown or duplicated option, or an invalid value; the message
        lists what is accepted.
    """
    if name not in TRAJECTORIES:
        raise ValueError(f"unknown trajectory {name!r} (known: {', '.join(TRAJECTORIES)})")
    factory = TRAJECTORIES[name]
    fields = {f.name for f in dataclasses.fields(factory)}  # type: ignore[arg-type]
    kwargs: dict[str, Any] = {}
    for key, value in options.items():
        if key in fields:
            target, scale = key, 1.0
        elif key.endswith("_deg") and key[:-4] + "_rad" in fields:
            target, scale = key[:-4] + "_rad", _DEG
        else:
            raise ValueError(f"trajectory {name!r}: unknown option {key!r} "
                             f"(known: {', '.join(_options(factory))})")  # type: ignore[arg-type]
        if target in kwargs:
            raise ValueError(f"trajectory {name!r}: option {target!r} given twice "
                             f"(as _rad and _deg)")
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"trajectory {name!r}: option {key!r} must be a number, "
                             f"got {value!r}")
        kwargs[target] = float(value) * scale
    return factory(**kwargs)


# ----------------------------------------------------------------------------- reach
def static_pose(model: Any, temperatures: Any, guess: Sequence[float] = (0.0, 0.0),
                ) -> np.ndarray:
    """Tilt coordinates ``(tx, ty)`` of the static equilibrium at given TCA temperatures.

    Solves ``acceleration = 0`` at zero velocity of the model's dynamics (tilt
    coordinates) by Newton's method with a finite-difference Jacobian.

    Parameters
    ----------
    model
        A :class:`~tcawrist.model.WristModel` (derived variant: tilt coordinates).
    temperatures
        ``(T1, T2, T3)`` (°C).
    guess
        Starting point ``(tx, ty)``.

    Returns
    -------
    ndarray
        ``(tx, ty)`` of the equilibrium.
    """
    T = np.asarray(temperatures, float)
    u = np.zeros(3)

    def acc(q: np.ndarray) -> np.ndarray:
        return model.dynamics_internal(np.r_[q, 0.0, 0.0, T], u)[2:4]

    q = np.asarray(guess, float).copy()
    h = 1e-7
    for _ in range(50):
        f = acc(q)
        J = np.column_stack([(acc(q + h * e) - f) / h for e in np.eye(2)])
        step = np.linalg.solve(J, -f)
        q = q + step
        if np.max(np.abs(step)) < 1e-13:
            break
    else:
        raise RuntimeError(f"static_pose: no equilibrium found at T = {T.tolist()} °C")
    return q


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
        """Signed distance (rad) of top-view points to the boundary (> 0 inside)."""
        return _signed_distance(self.boundary, np.asarray(x, float), np.asarray(y, float))


def _signed_distance(poly: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Signed distance to a convex counter-clockwise polygon (> 0 inside)."""
    a, b = poly, np.roll(poly, -1, axis=0)
    d = b - a
    n = np.column_stack([d[:, 1], -d[:, 0]]) / np.hypot(d[:, 0], d[:, 1])[:, None]  # outward
    pts = np.stack([x, y], axis=-1)[..., None, :]
    s = np.sum((pts - a) * n, axis=-1)  # > 0 outside each edge
    return -np.max(s, axis=-1)


def reachable(params: WristParams, refs: Mapping[str, Trajectory] | Sequence[Trajectory],
              samples_per_edge: int = 9, dt: float = 0.1) -> ReachReport:
    """Quasi-static reachable set of a parameter set, and whether references leave it.

    Each TCA's temperature may lie in ``[T_amb, T_cap,i]`` with
    ``T_cap,i = min(T_max, T_amb + P_max / lambda_i)`` (steady state of Eq. (1) at the
    highest power). The static equilibrium of the model (zero velocity and acceleration,
    :func:`static_pose`) is solved at points along the twelve edges of that temperature
    box; the reachable set is taken as the convex hull of their top-view poses. For a
    map from temperatures to pose that is linear (as here, to well under 1 % for the
    ``paper`` set) this is exact: the image of a box is the hull of its edges' images.

    Parameters
    ----------
    params
        The parameter set (with load, TCA count and wind factor already applied).
    refs
        References by name (or a sequence, then named by their class).
    samples_per_edge
        Temperature points per edge of the box.
    dt
        Sampling period of the references (s).

    Returns
    -------
    ReachReport
    """
    from scipy.spatial import ConvexHull

    from tcawrist.model import WristModel

    model = WristModel(params)
    eff = params.effective_tca()
    t_amb = params.environment.ambient_C
    t_max = params.supply.max_temperature_C
    cap = tuple(min(t_max, t_amb + params.max_power_W / lam) for lam in eff["lam"])
    lo, hi = np.full(3, t_amb), np.asarray(cap)
    corners = np.array([[(i >> k) & 1 for k in range(3)] for i in range(8)], float)
    pts = []
    guess = np.zeros(2)
    s = np.linspace(0.0, 1.0, samples_per_edge)
    for i in range(8):
        for k in range(3):
            if corners[i, k] == 0:
                a = corners[i]
                b = a.copy()
                b[k] = 1.0
                for f in s:
                    T = lo + (hi - lo) * (a + f * (b - a))
                    guess = static_pose(model, T, guess)
                    pts.append(guess)
    tilt = np.asarray(pts)
    theta = 2 * np.arcsin(np.clip(np.hypot(tilt[:, 0], tilt[:, 1]), 0, 1))
    phi = np.arctan2(tilt[:, 1], tilt[:, 0])
    xy = np.column_stack(top_view(theta, phi))
    hull = ConvexHull(xy)
    boundary = xy[hull.vertices]  # counter-clockwise for 2-D hulls
    items = refs.items() if isinstance(refs, Mapping) else [
        (type(r).__name__.lower(), r) for r in refs]
    entries = []
    for name, ref in items:
        t = np.arange(0.0, ref.duration + 0.5 * dt, dt)
        x, y = top_view(*ref.at(t))
        sd = _signed_distance(boundary, x, y)
        out = sd < 0
        margin = float(np.min(sd))
        entries.append(ReachEntry(
            name=name, inside=not out.any(), margin_rad=margin,
            fraction_outside=float(out.mean()),
            first_outside_s=float(t[np.argmax(out)]) if out.any() else None))
    return ReachReport(params_name=params.name, cap_temperature_C=cap, boundary=boundary,
                       max_theta_rad=float(np.max(np.hypot(boundary[:, 0], boundary[:, 1]))),
                       entries=tuple(entries))
