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
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from tcawrist.model.kinematics import from_top_view, top_view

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
