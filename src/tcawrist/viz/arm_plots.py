"""Figures of arm runs: the tip's path in the top view (the paper's Fig. "demo2"(b, c)).

The top view is the arm's base-frame x and y (the frame of the IMUs, the references and
the metrics), drawn with z toward the reader: for a hanging arm that is the view from
below, along the arm toward its mount (from above the path appears mirrored in y; the 3-D
drawing, :mod:`tcawrist.viz.arm3d`, uses a world frame with z up).

``Figure`` + ``FigureCanvasAgg`` only (no pyplot state).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["tip_top_view_figure", "plot_tip_top_view"]


def tip_top_view_figure(t: np.ndarray, tips: Mapping[str, np.ndarray], ref_tip: np.ndarray,
                        *, title: str = "", t_start: float = 0.0) -> Figure:
    """Top view of the tip (left) and its error over time (right).

    Parameters
    ----------
    t
        Time (s), n samples.
    tips
        Achieved tip top views (m, ``(n, 2)``) by label (one per controller).
    ref_tip
        Reference tip top view (m, ``(n, 2)``).
    title
        Figure title.
    t_start
        Samples before this time (the lead-in) are drawn lighter and left out of the error.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10.0, 4.6), layout="constrained")
    FigureCanvasAgg(fig)
    ax, ax2 = fig.subplots(1, 2, width_ratios=(1.0, 1.3))
    keep = t >= t_start - 1e-9
    r = np.asarray(ref_tip, float) * 1e3
    ax.plot(r[keep, 0], r[keep, 1], "k--", lw=1.5, label="reference")
    for label, tip in tips.items():
        p = np.asarray(tip, float) * 1e3
        (ln,) = ax.plot(p[keep, 0], p[keep, 1], lw=1.2, label=label)
        if not keep.all():
            ax.plot(p[~keep, 0], p[~keep, 1], lw=0.8, alpha=0.3, color=ln.get_color())
        err = np.hypot(*(p - r).T)
        rmse = float(np.sqrt(np.mean(err[keep] ** 2)))
        ax2.plot(t[keep], err[keep], lw=1.0, color=ln.get_color(),
                 label=f"{label}: RMSE {rmse:.2f} mm, ME {float(err[keep].max()):.2f} mm")
    ax.plot([0], [0], "k+", ms=8)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("tip x (mm)")
    ax.set_ylabel("tip y (mm)")
    ax.set_title("tip, top view")
    ax.legend(fontsize=8, loc="best")
    ax.grid(alpha=0.3)
    ax2.set_xlabel("t (s)")
    ax2.set_ylabel("tip error, top view (mm)")
    ax2.set_ylim(bottom=0)
    ax2.legend(fontsize=8, loc="upper right")
    ax2.grid(alpha=0.3)
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


def plot_tip_top_view(path: str | Path, t: np.ndarray, tips: Mapping[str, np.ndarray],
                      ref_tip: np.ndarray, *, title: str = "", t_start: float = 0.0,
                      dpi: int = 120) -> Path:
    """:func:`tip_top_view_figure` saved to ``path`` (``.png``, ``.pdf`` or ``.svg``)."""
    from tcawrist.viz.plots import image_path

    path = image_path(path)
    tip_top_view_figure(t, tips, ref_tip, title=title, t_start=t_start).savefig(path, dpi=dpi)
    return path
