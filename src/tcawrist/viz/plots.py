"""Time-series figures of a run (:class:`~tcawrist.sim.SimResult`) and a top-view helper.

Computing and plotting are separate: these functions only read a result. Figures are built
on an Agg canvas without pyplot, so nothing here needs a screen or touches global state.
Angles are shown in degrees (labelled); everything passed in is SI (rad, °C, W, s).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from tcawrist.viz.wrist3d import TCA_COLORS

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from tcawrist.sim.result import SimResult

__all__ = ["result_figure", "plot_result", "plot_top_view", "break_wraps",
           "top_view_figure", "plot_top_view_result"]

IMAGE_SUFFIXES = (".png", ".pdf", ".svg")


def image_path(path: str | Path) -> Path:
    """``path`` as a Path, or a ValueError naming it when it is not .png/.pdf/.svg."""
    path = Path(path)
    if path.suffix.lower() not in IMAGE_SUFFIXES:
        raise ValueError(f"{path}: the image must end in {', '.join(IMAGE_SUFFIXES)}")
    return path


def break_wraps(angle_deg: np.ndarray, period: float = 360.0) -> np.ndarray:
    """A copy of a wrapped angle with NaN inserted where it jumps by more than half a period.

    Plotting the result draws no vertical line where ``phi`` wraps from 359° to 0°.

    Parameters
    ----------
    angle_deg
        Angle samples (degrees), shape (n,).
    period
        Wrapping period (degrees).

    Returns
    -------
    ndarray
        Float array of the same length, NaN at the first sample after each wrap.
    """
    a = np.asarray(angle_deg, dtype=float).copy()
    if a.size >= 2:
        jump = np.abs(np.diff(a)) > period / 2
        a[1:][jump] = np.nan
    return a


def result_figure(result: SimResult, title: str | None = None,
                  max_temperature_C: float | None = None) -> Figure:
    """A 4-row figure of a run: theta, phi (degrees), TCA temperatures (°C), powers (W).

    Parameters
    ----------
    result
        The run.
    title
        Figure title; by default ``result.meta["source"]`` or ``result.meta["name"]``
        when present.
    max_temperature_C
        Draw this temperature limit ``T_max`` as a dashed line on the temperature axes.

    Returns
    -------
    Figure
        With four axes sharing the time axis.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if max_temperature_C is not None and not math.isfinite(max_temperature_C):
        raise ValueError(f"result_figure: max_temperature_C = {max_temperature_C} is not finite")
    fig = Figure(figsize=(8.0, 9.0), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(4, 1, sharex=True)
    t = result.t
    ax_th, ax_ph, ax_T, ax_P = axes
    ax_th.plot(t, np.degrees(result.theta), color="k", lw=1.2)
    ax_th.set_ylabel("θ (°)")
    ax_ph.plot(t, break_wraps(np.degrees(result.phi)), color="k", lw=1.2)
    ax_ph.set_ylabel("φ (°)")
    ax_ph.set_ylim(-10, 370)
    ax_ph.set_yticks([0, 90, 180, 270, 360])
    for i in range(3):
        ax_T.plot(t, result.temperatures[:, i], color=TCA_COLORS[i], lw=1.2,
                  label=f"TCA {i + 1}")
        ax_P.step(t, result.u[:, i], where="post", color=TCA_COLORS[i], lw=1.2,
                  label=f"TCA {i + 1}")
    if max_temperature_C is not None:
        ax_T.axhline(max_temperature_C, color="0.3", ls="--", lw=1.0,
                     label=f"T_max = {max_temperature_C:g} °C")
        T_top = max(max_temperature_C, float(np.nanmax(result.temperatures, initial=-np.inf)))
        T_bottom = float(np.nanmin(result.temperatures, initial=max_temperature_C))
        ax_T.set_ylim(T_bottom - 5.0, T_top + 0.2 * (T_top - T_bottom) + 5.0)
    ax_T.set_ylabel("temperature (°C)")
    ax_T.legend(loc="best", fontsize=8, ncols=4)
    ax_P.set_ylabel("power (W)")
    ax_P.legend(loc="best", fontsize=8, ncols=3)
    ax_P.set_xlabel("time (s)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    if t.size:
        ax_P.set_xlim(t[0], t[-1] if t[-1] > t[0] else t[0] + 1.0)
    if title is None:
        title = result.meta.get("name") or result.meta.get("source")
    if title:
        fig.suptitle(str(title))
    return fig


def plot_result(result: SimResult, path: str | Path, title: str | None = None, *,
                max_temperature_C: float | None = None, dpi: int = 110) -> Path:
    """Save :func:`result_figure` of a run as an image (``.png``, ``.pdf`` or ``.svg``).

    Parameters
    ----------
    result
        The run.
    path
        Output file.
    title
        Figure title (see :func:`result_figure`).
    max_temperature_C
        Temperature limit drawn dashed on the temperature axes, if given.
    dpi
        Resolution of raster output.

    Returns
    -------
    Path
        The written file.
    """
    path = image_path(path)
    fig = result_figure(result, title=title, max_temperature_C=max_temperature_C)
    fig.savefig(path, dpi=dpi)
    return path


def plot_top_view(ax: Axes, theta: Any, phi: Any, **kw: Any) -> list[Any]:
    """Plot a pose trajectory seen from above: ``(theta cos phi, theta sin phi)`` in degrees.

    Parameters
    ----------
    ax
        A 2-D matplotlib axes; its aspect is set equal and its axes labelled.
    theta, phi
        Bending angle and direction (rad), scalars or arrays of one shape.
    **kw
        Passed to ``ax.plot`` (matplotlib rejects unknown keywords).

    Returns
    -------
    list of Line2D
        What ``ax.plot`` returned.
    """
    theta = np.degrees(np.asarray(theta, dtype=float))
    phi = np.asarray(phi, dtype=float)
    if theta.shape != phi.shape:
        raise ValueError(f"plot_top_view: theta {theta.shape} and phi {phi.shape} differ in shape")
    lines = ax.plot(np.atleast_1d(theta * np.cos(phi)), np.atleast_1d(theta * np.sin(phi)), **kw)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("θ cos φ (°)")
    ax.set_ylabel("θ sin φ (°)")
    return lines


def top_view_figure(result: Any, title: str | None = None,
                    boundary: np.ndarray | None = None) -> Figure:
    """Reference vs achieved pose of a closed-loop run in the top-view plane (degrees).

    Parameters
    ----------
    result
        A :class:`~tcawrist.control.loop.ClosedLoopResult`.
    title
        Figure title.
    boundary
        Optional top-view polygon (rad), e.g. :attr:`ReachReport.boundary`, drawn dotted.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    r2d = 180 / math.pi
    fig = Figure(figsize=(5.5, 5.5))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    if boundary is not None:
        b = np.vstack([boundary, boundary[:1]]) * r2d
        ax.plot(b[:, 0], b[:, 1], ":", color="0.5", lw=1, label="reachable (static)")
    ref, pose = result.reference, result.pose
    plot_top_view(ax, ref[:, 0], ref[:, 1], ls="--", color="k", lw=1.2, label="reference")
    plot_top_view(ax, pose[:, 0], pose[:, 1], ls="-", color="tab:red", lw=1.2,
                  label="achieved" if result.has_true_state else "measured")
    ax.plot([0], [0], "+", color="0.4")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    if title:
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return fig


def plot_top_view_result(result: Any, path: str | Path, title: str | None = None,
                         boundary: np.ndarray | None = None, dpi: int = 120) -> Path:
    """Save :func:`top_view_figure` as an image (``.png``, ``.pdf`` or ``.svg``)."""
    path = image_path(path)
    top_view_figure(result, title, boundary).savefig(path, dpi=dpi)
    return path
