"""Visualisation: the 3-D wrist (:mod:`.wrist3d`), time-series figures (:mod:`.plots`) and
animations of logged runs (:mod:`.animate`).

matplotlib is imported only inside the drawing functions, so importing this package (or
computing :func:`wrist_geometry`) stays cheap. Figures use an Agg canvas, never pyplot.
"""

from tcawrist.viz.animate import animate_log
from tcawrist.viz.plots import plot_result, plot_top_view, result_figure, top_view_figure
from tcawrist.viz.wrist3d import WristGeometry, draw_wrist, render_pose, wrist_geometry

__all__ = [
    "WristGeometry",
    "wrist_geometry",
    "draw_wrist",
    "render_pose",
    "result_figure",
    "plot_result",
    "plot_top_view",
    "top_view_figure",
    "animate_log",
]
