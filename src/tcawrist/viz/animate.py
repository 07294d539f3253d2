"""Animation of a logged run: the 3-D wrist of :mod:`tcawrist.viz.wrist3d` over time, as a GIF."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from tcawrist.params import WristParams
from tcawrist.viz.wrist3d import (
    draw_wrist,
    fit_view,
    new_figure_3d,
    pose_title,
    wrist_geometry,
)

if TYPE_CHECKING:
    from tcawrist.sim.result import SimResult

__all__ = ["frame_indices", "animate_log"]


def frame_indices(n: int, max_frames: int) -> np.ndarray:
    """Indices of the samples drawn: all ``n`` if ``n <= max_frames``, else ``max_frames``
    samples spread evenly from the first to the last (both included).
    """
    if n < 1:
        raise ValueError("frame_indices: the run has no samples")
    if max_frames < 1:
        raise ValueError(f"frame_indices: max_frames = {max_frames} must be >= 1")
    if n <= max_frames:
        return np.arange(n)
    if max_frames == 1:
        return np.array([0])
    return np.unique(np.round(np.linspace(0, n - 1, max_frames)).astype(int))


def animate_log(params: WristParams, result: SimResult, path: str | Path, fps: float = 10,
                max_frames: int = 200, *, dpi: int = 80, elev: float = 20.0,
                azim: float = -30.0,
                on_progress: Callable[[float, float], None] | None = None) -> Path:
    """Animate a run's poses to a GIF (matplotlib's ``PillowWriter``).

    The run is subsampled evenly to at most ``max_frames`` frames (see
    :func:`frame_indices`); each frame shows the wrist at ``(theta, phi)`` of that sample,
    the time ``t`` and the pose in degrees. The view is fixed and holds every frame.

    Parameters
    ----------
    params
        Wrist parameters (geometry).
    result
        The run, e.g. from :func:`tcawrist.sim.read_log`.
    path
        Output file, ending in ``.gif``.
    fps
        Frames per second of the GIF (> 0).
    max_frames
        Largest number of frames (>= 1).
    dpi, elev, azim
        Resolution, camera elevation and azimuth (degrees).
    on_progress
        Called as ``on_progress(frames_done, frames_total)`` after each rendered frame
        (rendering takes about 0.2-0.3 s a frame: a 200-frame GIF about a minute).

    Returns
    -------
    Path
        The written file.
    """
    from matplotlib.animation import FuncAnimation, PillowWriter

    path = Path(path)
    if path.suffix.lower() != ".gif":
        raise ValueError(f"{path}: the animation must end in .gif")
    if not fps > 0:
        raise ValueError(f"animate_log: fps = {fps} must be > 0")
    idx = frame_indices(len(result.t), max_frames)
    geoms = [wrist_geometry(params, result.theta[k], result.phi[k]) for k in idx]
    fig, ax = new_figure_3d(5.0)
    artists = draw_wrist(ax, geoms[0])
    fit_view(ax, np.vstack([g.points() for g in geoms]))
    ax.view_init(elev=elev, azim=azim)
    ax.legend(loc="upper right", fontsize=7)
    clock = ax.text2D(0.02, 0.97, "", transform=ax.transAxes, fontsize=10, va="top",
                      family="monospace")

    def frame(i: int) -> list:
        artists.update(geoms[i])
        k = idx[i]
        clock.set_text(f"t = {result.t[k]:7.2f} s")
        ax.set_title(pose_title(result.theta[k], result.phi[k]))
        return []

    anim = FuncAnimation(fig, frame, frames=len(idx), blit=False, repeat=False)
    n = len(idx)
    cb = None if on_progress is None else (lambda i, total: on_progress(float(i + 1),
                                                                          float(total or n)))
    anim.save(path, writer=PillowWriter(fps=fps), dpi=dpi, progress_callback=cb)
    return path
