"""3-D drawing of the multi-segment arm at a pose, and a GIF of a logged run.

Each module is drawn as the wrist is drawn schematically (:mod:`tcawrist.viz.wrist3d`): its
end plate as a disc in the plate's frame, the chord from base to end plate centre, and its
three TCAs as straight lines between their anchors at radius ``r`` (90°, 210°, 330°) on the
base and end plates (thicker for more TCAs per side). Frames come from the one model
(:meth:`ArmModel.plate_frames <tcawrist.model.arm.ArmModel.plate_frames>`). Figures use
``Figure`` + ``FigureCanvasAgg`` only.

**The world frame.** The model works in the arm's base frame, z along the straight arm.
The drawing is in a world frame with z up (:func:`world_rotation`): the base frame itself
for an upright arm; for a hanging arm the base frame turned half a turn about its x axis,
so that the arm hangs from its mount (world z = -base z, world y = -base y, x unchanged).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from tcawrist.model import kinematics as kin
from tcawrist.model.kinematics import TCA_ANGLES_RAD
from tcawrist.viz.animate import frame_indices
from tcawrist.viz.wrist3d import fit_view, new_figure_3d

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["world_rotation", "arm_points", "draw_arm", "arm_pose_figure", "render_arm_pose",
           "animate_arm"]

_TCA_COLORS = ("tab:red", "tab:green", "tab:blue")


def _tilts(poses: np.ndarray) -> np.ndarray:
    p = np.asarray(poses, float).reshape(-1, 2)
    tx, ty = kin.tilt_from_pose(p[:, 0], p[:, 1])
    return np.stack([tx, ty], axis=-1).ravel()


def world_rotation(params: Any) -> np.ndarray:
    """Rotation (3 x 3) from an arm's base frame to the drawing's world frame (z up).

    The identity for an upright arm; for a hanging arm (its base z points down, along
    gravity) a half turn about x, ``diag(1, -1, -1)``.
    """
    from tcawrist.arm_params import Mounting

    if Mounting(params.mounting) is Mounting.HANGING:
        return np.diag([1.0, -1.0, -1.0])
    return np.eye(3)


def arm_points(model: Any, poses: np.ndarray, world: bool = True) -> dict[str, np.ndarray]:
    """Geometry (m) of the arm at module poses ``(N, 2)`` (``theta, phi`` rad, relative).

    Returns ``centres`` (N+1, 3: the mount, then every end plate), ``frames`` (N+1, 3, 3),
    ``anchors_base`` / ``anchors_end`` (N, 3, 3: module, TCA, xyz) and ``radius`` (N,), in
    the world frame with z up (:func:`world_rotation`), or with ``world=False`` in the
    arm's base frame.
    """
    R, P = model.plate_frames(_tilts(poses))
    n = model.n
    W = world_rotation(model.params) if world else np.eye(3)
    frames = W @ np.concatenate([np.eye(3)[None], R], axis=0)
    centres = np.concatenate([np.zeros((1, 3)), P], axis=0) @ W.T
    radius = np.array([m.wrist.geometry.plate_radius_m for m in model.params.modules])
    ring = np.stack([np.cos(TCA_ANGLES_RAD), np.sin(TCA_ANGLES_RAD), np.zeros(3)], axis=-1)
    base = np.empty((n, 3, 3))
    end = np.empty((n, 3, 3))
    for i in range(n):
        base[i] = centres[i] + (radius[i] * ring) @ frames[i].T
        end[i] = centres[i + 1] + (radius[i] * ring) @ frames[i + 1].T
    return {"centres": centres, "frames": frames, "anchors_base": base, "anchors_end": end,
            "radius": radius}


def _disc(centre: np.ndarray, frame: np.ndarray, r: float, k: int = 40) -> np.ndarray:
    a = np.linspace(0, 2 * np.pi, k)
    return centre + (r * np.stack([np.cos(a), np.sin(a), np.zeros(k)], -1)) @ frame.T


class _ArmArtists:
    def __init__(self, ax: Any, model: Any, g: dict[str, np.ndarray]) -> None:
        from mpl_toolkits.mplot3d.art3d import Poly3DCollection

        self.model, self.ax = model, ax
        n = model.n
        mm = 1e3
        counts = [m.count_per_side for m in model.params.modules]
        self.plates = Poly3DCollection([_disc(g["centres"][i], g["frames"][i],
                                              g["radius"][max(i - 1, 0)]) * mm
                                        for i in range(n + 1)],
                                       facecolor="0.8", edgecolor="0.35", alpha=0.45)
        ax.add_collection3d(self.plates)
        c = g["centres"] * mm
        (self.spine,) = ax.plot(c[:, 0], c[:, 1], c[:, 2], "k-", lw=1.5, label="centre line")
        (self.tip,) = ax.plot(c[-1:, 0], c[-1:, 1], c[-1:, 2], "ko", ms=5, label="tip")
        self.tcas = []
        for i in range(n):
            for j in range(3):
                a, b = g["anchors_base"][i, j] * mm, g["anchors_end"][i, j] * mm
                (ln,) = ax.plot([a[0], b[0]], [a[1], b[1]], [a[2], b[2]], "-",
                                color=_TCA_COLORS[j], lw=1.0 + 0.8 * counts[i],
                                label=f"TCA {j + 1}" if i == 0 else None)
                self.tcas.append(ln)

    def update(self, g: dict[str, np.ndarray]) -> None:
        n, mm = self.model.n, 1e3
        self.plates.set_verts([_disc(g["centres"][i], g["frames"][i],
                                     g["radius"][max(i - 1, 0)]) * mm for i in range(n + 1)])
        c = g["centres"] * mm
        self.spine.set_data_3d(c[:, 0], c[:, 1], c[:, 2])
        self.tip.set_data_3d(c[-1:, 0], c[-1:, 1], c[-1:, 2])
        for i in range(n):
            for j in range(3):
                a, b = g["anchors_base"][i, j] * mm, g["anchors_end"][i, j] * mm
                self.tcas[3 * i + j].set_data_3d([a[0], b[0]], [a[1], b[1]], [a[2], b[2]])


def _all_points(g: dict[str, np.ndarray]) -> np.ndarray:
    return np.vstack([g["centres"], g["anchors_base"].reshape(-1, 3),
                      g["anchors_end"].reshape(-1, 3)])


def draw_arm(ax: Any, model: Any, poses: np.ndarray) -> _ArmArtists:
    """Draw the arm at module poses ``(N, 2)`` (rad) on a 3-D axes; returns its artists."""
    return _ArmArtists(ax, model, arm_points(model, poses))


def _title(model: Any, poses: np.ndarray) -> str:
    p = np.degrees(np.asarray(poses, float).reshape(-1, 2))
    return "  ".join(f"{i + 1}: θ {a:.1f}°, φ {b % 360:.0f}°" for i, (a, b) in enumerate(p))


def _mounting(model: Any) -> str:
    from tcawrist.arm_params import Mounting

    if Mounting(model.params.mounting) is Mounting.HANGING:
        return "hanging from its mount; world y = -base y"
    return "upright"


def arm_pose_figure(model: Any, poses: np.ndarray, *, elev: float = 20.0,
                    azim: float = -30.0) -> Figure:
    """A figure of the arm at module poses ``(N, 2)`` (rad)."""
    g = arm_points(model, poses)
    fig, ax = new_figure_3d(6.0)
    _ArmArtists(ax, model, g)
    fit_view(ax, _all_points(g))
    ax.view_init(elev=elev, azim=azim)
    ax.set_title(f"{model.params.name} ({_mounting(model)})\n{_title(model, poses)}",
                 fontsize=8)
    ax.legend(loc="upper left", fontsize=7)
    return fig


def render_arm_pose(model: Any, poses: np.ndarray, path: str | Path, *, dpi: int = 120,
                    elev: float = 20.0, azim: float = -30.0) -> Path:
    """Draw the arm at module poses and save the image (``.png``, ``.pdf``, ``.svg``)."""
    from tcawrist.viz.plots import image_path

    path = image_path(path)
    arm_pose_figure(model, poses, elev=elev, azim=azim).savefig(path, dpi=dpi)
    return path


def animate_arm(model: Any, t: np.ndarray, poses: np.ndarray, path: str | Path,
                fps: float = 10, max_frames: int = 150, *, dpi: int = 80,
                elev: float = 20.0, azim: float = -30.0,
                on_progress: Callable[[float, float], None] | None = None) -> Path:
    """GIF of a run: module poses ``(n, N, 2)`` (rad) at times ``t`` (s).

    Subsampled evenly to ``max_frames`` (:func:`~tcawrist.viz.animate.frame_indices`); the
    view is fixed and holds every frame; the tip's path so far is traced.
    """
    from matplotlib.animation import FuncAnimation, PillowWriter

    path = Path(path)
    if path.suffix.lower() != ".gif":
        raise ValueError(f"{path}: the animation must end in .gif")
    if not fps > 0:
        raise ValueError(f"animate_arm: fps = {fps} must be > 0")
    idx = frame_indices(len(t), max_frames)
    geoms = [arm_points(model, poses[k]) for k in idx]
    fig, ax = new_figure_3d(5.0)
    art = _ArmArtists(ax, model, geoms[0])
    fit_view(ax, np.vstack([_all_points(g) for g in geoms]))
    ax.view_init(elev=elev, azim=azim)
    ax.legend(loc="upper right", fontsize=7)
    tips = np.array([g["centres"][-1] for g in geoms]) * 1e3
    (trace,) = ax.plot(tips[:1, 0], tips[:1, 1], tips[:1, 2], "k:", lw=1)
    clock = ax.text2D(0.02, 0.97, "", transform=ax.transAxes, fontsize=10, va="top",
                      family="monospace")

    def frame(i: int) -> list:
        art.update(geoms[i])
        trace.set_data_3d(tips[:i + 1, 0], tips[:i + 1, 1], tips[:i + 1, 2])
        clock.set_text(f"t = {t[idx[i]]:7.1f} s")
        if on_progress is not None:
            on_progress(i + 1, len(idx))
        return []

    anim = FuncAnimation(fig, frame, frames=len(idx), blit=False)
    anim.save(str(path), writer=PillowWriter(fps=fps), dpi=dpi)
    return path
