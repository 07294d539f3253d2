"""3-D drawing of the wrist: pure geometry first, then matplotlib drawing.

:func:`wrist_geometry` computes every point of a pose in the base frame (metres, numpy
only); :func:`draw_wrist` draws it on a 3-D axes (in millimetres) and returns artists that
:meth:`WristArtists.update` moves to a new pose (used by :mod:`tcawrist.viz.animate`);
:func:`render_pose` writes one pose to an image file.

Geometry (``docs/model.md``, :mod:`tcawrist.model.kinematics`, :mod:`tcawrist.model.lagrangian`):

* base frame at ``p_o = 0``; end-plate centre ``p_e = h (sin(theta/2) cos phi,
  sin(theta/2) sin phi, cos(theta/2))``; end-plate orientation
  ``R = R_z(phi) R_y(theta) R_z(-phi)``;
* TCA *i* runs from ``r (cos a_i, sin a_i, 0)`` on the base to ``p_e + R r (cos a_i, sin a_i, 0)``
  on the end plate, ``a_i`` = 90°, 210°, 330°; its length is
  ``L_i = h - 2 r sin(theta/2) cos(phi - a_i)``;
* leg *j* sits at angle ``a_j``; in the leg frame (the base frame turned by ``a_j - 90°``
  about z, so that its y axis points to the leg) the long link starts at ``(0, r, 0)`` and
  points along ``R_y(d1) R_x(d2 + delta0) e_z`` with length ``l2``, where
  ``d1 = atan2(ax, w)``, ``d2 = asin(-ay)``, ``(ax, ay)`` the tilt coordinates in the leg
  frame and ``w = cos(theta/2)``; the short links have negligible length, so the long
  link's top joins the end plate at the rim point opposite the leg, ``p_e + R r (0, -1, 0)``
  (leg frame). That last step is drawn as a thin dotted segment. It is short but not zero:
  the joint angles are the model's decomposition of the plate rotation onto the leg's joint
  axes, not a closed-chain solution, so the gap is ``h - l2 cos(delta0)`` at ``theta = 0``
  (0.3 mm with the paper's numbers) and grows with the bend (about 3 mm at 30°, 30 mm at
  90°). The drawing shows the model as it is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from tcawrist.model.kinematics import TCA_ANGLES_RAD
from tcawrist.params import WristParams

if TYPE_CHECKING:
    from matplotlib.figure import Figure
    from mpl_toolkits.mplot3d import Axes3D

__all__ = [
    "TCA_COLORS",
    "WristGeometry",
    "WristArtists",
    "wrist_geometry",
    "draw_wrist",
    "fit_view",
    "new_figure_3d",
    "pose_title",
    "pose_figure",
    "render_pose",
]

#: Colour of TCA 1, 2, 3 in every drawing.
TCA_COLORS: tuple[str, str, str] = ("tab:red", "tab:green", "tab:blue")
_LINK_COLOR = "0.45"
_M_TO_MM = 1e3


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


@dataclass(frozen=True)
class WristGeometry:
    """Every point of one wrist pose, in the base frame (m).

    Attributes
    ----------
    theta, phi : float
        The pose (rad).
    end_center : ndarray (3,)
        End-plate centre ``p_e``.
    rotation : ndarray (3, 3)
        End-plate orientation ``R = R_z(phi) R_y(theta) R_z(-phi)``; column 2 is its normal.
    base_circle, end_circle : ndarray (n, 3)
        Rim points of the base plate and of the end plate (radius ``r``), closed
        (first point repeated last).
    base_attach, end_attach : ndarray (3, 3)
        TCA attachment points on the base and on the end plate (row = TCA 1..3).
    legs : ndarray (3, 3, 3)
        Polyline of each leg (row = leg 1..3): base joint, top of the long link, end-plate
        joint opposite the leg.
    """

    theta: float
    phi: float
    end_center: np.ndarray
    rotation: np.ndarray
    base_circle: np.ndarray
    end_circle: np.ndarray
    base_attach: np.ndarray
    end_attach: np.ndarray
    legs: np.ndarray

    @property
    def tca_lengths(self) -> np.ndarray:
        """Straight-line length of each TCA (m), shape (3,)."""
        return np.linalg.norm(self.end_attach - self.base_attach, axis=1)

    @property
    def end_normal(self) -> np.ndarray:
        """Unit normal of the end plate (``R e_z``)."""
        return self.rotation[:, 2]

    @property
    def long_links(self) -> np.ndarray:
        """Long-link segments ``(leg, [base joint, top], xyz)`` (m), shape (3, 2, 3)."""
        return self.legs[:, :2, :]

    def points(self) -> np.ndarray:
        """All drawn points stacked, shape (m, 3): for fitting the axes limits."""
        return np.vstack([self.base_circle, self.end_circle, self.legs.reshape(-1, 3),
                          self.end_center[None, :]])


def wrist_geometry(params: WristParams, theta: float, phi: float,
                   n_circle: int = 64) -> WristGeometry:
    """The geometry of the pose ``(theta, phi)``.

    Parameters
    ----------
    params
        Wrist parameters (uses ``geometry.plate_distance_m`` h, ``plate_radius_m`` r,
        ``long_link_length_m`` l2 and ``link_rest_angle_rad`` delta0).
    theta
        Bending angle (rad), in [0, pi).
    phi
        Bending direction (rad), any finite value.
    n_circle
        Number of distinct rim points per plate (>= 8).

    Returns
    -------
    WristGeometry
        Points in the base frame (m).

    Raises
    ------
    ValueError
        For a non-finite or out-of-range angle, or ``n_circle < 8``.
    """
    theta, phi = float(theta), float(phi)
    if not (math.isfinite(theta) and math.isfinite(phi)):
        raise ValueError(f"wrist_geometry: theta and phi must be finite, got {theta}, {phi}")
    if not 0.0 <= theta < math.pi:
        raise ValueError(f"wrist_geometry: theta = {theta:g} rad is outside [0, pi)")
    if n_circle < 8:
        raise ValueError(f"wrist_geometry: n_circle = {n_circle} must be >= 8")
    g = params.geometry
    h, r, l2 = g.plate_distance_m, g.plate_radius_m, g.long_link_length_m
    delta0 = params.link_rest_angle_rad

    s, w = math.sin(theta / 2), math.cos(theta / 2)
    tx, ty = s * math.cos(phi), s * math.sin(phi)
    p_e = h * np.array([tx, ty, w])
    R = _rot_z(phi) @ _rot_y(theta) @ _rot_z(-phi)

    ang = np.linspace(0.0, 2 * math.pi, n_circle + 1)
    ring = r * np.column_stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)])
    a = np.asarray(TCA_ANGLES_RAD)
    attach = r * np.column_stack([np.cos(a), np.sin(a), np.zeros(3)])

    legs = np.empty((3, 3, 3))
    for j, beta in enumerate(TCA_ANGLES_RAD):
        gam = beta - math.pi / 2
        Rg = _rot_z(gam)  # leg frame -> base frame
        ax = tx * math.cos(gam) + ty * math.sin(gam)
        ay = -tx * math.sin(gam) + ty * math.cos(gam)
        d1 = math.atan2(ax, w)
        d2 = math.asin(-ay)
        axis = _rot_y(d1) @ _rot_x(d2 + delta0) @ np.array([0.0, 0.0, 1.0])
        base = np.array([0.0, r, 0.0])
        legs[j, 0] = Rg @ base
        legs[j, 1] = Rg @ (base + l2 * axis)
        legs[j, 2] = p_e + R @ (Rg @ np.array([0.0, -r, 0.0]))

    return WristGeometry(
        theta=theta, phi=phi, end_center=p_e, rotation=R,
        base_circle=ring, end_circle=p_e + ring @ R.T,
        base_attach=attach, end_attach=p_e + attach @ R.T, legs=legs,
    )


# --------------------------------------------------------------------------- drawing
@dataclass
class WristArtists:
    """The matplotlib artists of one drawn wrist; :meth:`update` moves them to a new pose.

    Attributes
    ----------
    plates : list
        Base and end-plate discs (``Poly3DCollection``).
    rims : list
        Base and end-plate rim lines.
    tcas, tca_labels : list
        TCA lines and their labels "1", "2", "3".
    long_links, short_links : list
        Long-link lines and the dotted segments from their tops to the end plate.
    centerline : Line3D
        The line ``p_o p_e``.
    """

    plates: list[Any]
    rims: list[Any]
    tcas: list[Any]
    tca_labels: list[Any]
    long_links: list[Any]
    short_links: list[Any]
    centerline: Any

    def update(self, geometry: WristGeometry) -> None:
        """Move every artist to ``geometry`` (for animations)."""
        mm = _mm(geometry)
        for plate, rim, ring in zip(self.plates, self.rims, (mm["base"], mm["end"]),
                                    strict=True):
            plate.set_verts([ring])
            rim.set_data_3d(*ring.T)
        for i in range(3):
            self.tcas[i].set_data_3d(*mm["tca"][i].T)
            self.tca_labels[i].set_position_3d(mm["label"][i])
            self.long_links[i].set_data_3d(*mm["legs"][i, :2].T)
            self.short_links[i].set_data_3d(*mm["legs"][i, 1:].T)
        self.centerline.set_data_3d(*mm["center"].T)


def _mm(geometry: WristGeometry) -> dict[str, np.ndarray]:
    """Drawn coordinates in millimetres."""
    k = _M_TO_MM
    tca = k * np.stack([geometry.base_attach, geometry.end_attach], axis=1)  # (3, 2, 3)
    mid = tca.mean(axis=1)
    radial = mid.copy()
    radial[:, 2] = 0.0
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    r_mm = k * float(np.linalg.norm(geometry.base_attach[0]))
    return {
        "base": k * geometry.base_circle,
        "end": k * geometry.end_circle,
        "tca": tca,
        "label": mid + 0.3 * r_mm * radial,
        "legs": k * geometry.legs,
        "center": k * np.stack([np.zeros(3), geometry.end_center]),
    }


def draw_wrist(ax: Axes3D, geometry: WristGeometry, *, tca_colors: tuple[str, str, str]
               = TCA_COLORS, labels: bool = True, plate_alpha: float = 0.3) -> WristArtists:
    """Draw a wrist pose on a 3-D axes, in millimetres.

    Plates are translucent discs, TCAs thick coloured lines labelled 1-3, the legs' long
    links grey lines (with a dotted segment from each top to the end plate), and the
    centre line ``p_o p_e`` dash-dotted. Axis limits are not touched (see :func:`fit_view`).

    Parameters
    ----------
    ax
        A matplotlib 3-D axes (``projection="3d"``).
    geometry
        From :func:`wrist_geometry`.
    tca_colors
        Colours of TCA 1, 2, 3.
    labels
        Write "1", "2", "3" next to the TCAs.
    plate_alpha
        Opacity of the plate discs, in [0, 1].

    Returns
    -------
    WristArtists
        The artists, to update for an animation.
    """
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    if not 0.0 <= plate_alpha <= 1.0:
        raise ValueError(f"draw_wrist: plate_alpha = {plate_alpha} is outside [0, 1]")
    if len(tca_colors) != 3:
        raise ValueError(f"draw_wrist: need 3 TCA colours, got {len(tca_colors)}")
    mm = _mm(geometry)
    plates, rims = [], []
    for ring, face in zip((mm["base"], mm["end"]), ("0.55", "lightsteelblue"), strict=True):
        disc = Poly3DCollection([ring], facecolor=face, edgecolor="none", alpha=plate_alpha,
                                zorder=1)
        ax.add_collection3d(disc)
        plates.append(disc)
        (rim,) = ax.plot(*ring.T, color="0.2", lw=1.2, zorder=2)
        rims.append(rim)
    tcas, tca_labels = [], []
    for i in range(3):
        (line,) = ax.plot(*mm["tca"][i].T, color=tca_colors[i], lw=4, marker="o", ms=4,
                          solid_capstyle="round", label=f"TCA {i + 1}", zorder=4)
        tcas.append(line)
        text = ax.text(*mm["label"][i], str(i + 1), color=tca_colors[i], fontsize=12,
                       fontweight="bold", ha="center", va="center", zorder=5,
                       bbox={"fc": "white", "ec": "none", "alpha": 0.7, "pad": 1.0})
        text.set_visible(labels)
        tca_labels.append(text)
    long_links, short_links = [], []
    for j in range(3):
        (link,) = ax.plot(*mm["legs"][j, :2].T, color=_LINK_COLOR, lw=2.2, marker="o", ms=3,
                          label="long links" if j == 0 else None, zorder=3)
        long_links.append(link)
        (short,) = ax.plot(*mm["legs"][j, 1:].T, color=_LINK_COLOR, lw=1.0, ls=":", zorder=3)
        short_links.append(short)
    (center,) = ax.plot(*mm["center"].T, color="0.3", lw=0.8, ls="-.", zorder=2)
    return WristArtists(plates=plates, rims=rims, tcas=tcas, tca_labels=tca_labels,
                        long_links=long_links, short_links=short_links, centerline=center)


def fit_view(ax: Axes3D, points_m: np.ndarray, margin: float = 0.1) -> None:
    """Equal-aspect axis limits (mm) that hold ``points_m`` (m, shape (n, 3)), with labels.

    The view is a cube: every axis spans the largest extent of the points plus ``margin``
    of it on each side, so that the drawing is not distorted.
    """
    from matplotlib.ticker import MaxNLocator

    pts = _M_TO_MM * np.asarray(points_m, dtype=float).reshape(-1, 3)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    half = 0.5 * float(np.max(hi - lo)) * (1 + 2 * margin)
    mid = 0.5 * (lo + hi)
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] - half, mid[2] + half)
    ax.set_box_aspect((1.0, 1.0, 1.0), zoom=0.9)
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.set_major_locator(MaxNLocator(nbins=5))
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")


def pose_title(theta: float, phi: float) -> str:
    """Title text of a pose given in radians, written in degrees."""
    return f"θ = {math.degrees(theta):.1f}°, φ = {math.degrees(phi) % 360:.1f}°"


def new_figure_3d(size_in: float = 6.0) -> tuple[Figure, Axes3D]:
    """A figure with an Agg canvas (no screen, no pyplot state) and one 3-D axes."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(size_in, size_in), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(projection="3d", computed_zorder=False)  # lines over plates
    return fig, ax


def pose_figure(params: WristParams, theta: float, phi: float, *, elev: float = 20.0,
                azim: float = -30.0) -> Figure:
    """A figure of the pose ``(theta, phi)`` (rad), titled in degrees.

    Parameters
    ----------
    params
        Wrist parameters.
    theta, phi
        Pose (rad).
    elev, azim
        Camera elevation and azimuth (degrees, matplotlib's ``view_init``).
    """
    geometry = wrist_geometry(params, theta, phi)
    fig, ax = new_figure_3d()
    draw_wrist(ax, geometry)
    fit_view(ax, geometry.points())
    ax.view_init(elev=elev, azim=azim)
    ax.set_title(pose_title(theta, phi))
    ax.legend(loc="upper left", fontsize=8)
    return fig


def render_pose(params: WristParams, theta: float, phi: float, path: str | Path, *,
                dpi: int = 120, elev: float = 20.0, azim: float = -30.0) -> Path:
    """Draw the pose ``(theta, phi)`` (rad) and save it (``.png``, ``.pdf`` or ``.svg``).

    Returns
    -------
    Path
        The written file.
    """
    from tcawrist.viz.plots import image_path

    path = image_path(path)
    fig = pose_figure(params, theta, phi, elev=elev, azim=azim)
    fig.savefig(path, dpi=dpi)
    return path
