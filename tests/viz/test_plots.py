"""Time-series figures, the top view and the GIF animation of a run."""

from __future__ import annotations

import math

import numpy as np
import pytest
from PIL import Image

from tcawrist.params import load
from tcawrist.sim import SimResult, read_log
from tcawrist.viz.animate import animate_log, frame_indices
from tcawrist.viz.plots import break_wraps, plot_result, result_figure
from tcawrist.viz.plots import plot_top_view as top_view

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
PARAMS = load("paper")


def synthetic_run(n: int = 41, duration: float = 4.0) -> SimResult:
    """A run whose pose changes every sample: theta ramps 0 -> 20°, phi turns once."""
    t = np.linspace(0.0, duration, n)
    x = np.zeros((n, 7))
    x[:, 0] = np.radians(20.0) * t / duration
    x[:, 1] = np.mod(np.radians(30.0) + 2 * math.pi * t / duration, 2 * math.pi)
    x[:, 4:7] = 25.0 + np.column_stack([10 * t, 5 * t, 0 * t])
    u = np.column_stack([np.full(n, 3.0), np.where(t > 2, 1.5, 0.0), np.zeros(n)])
    return SimResult(t, x, u, {"name": "synthetic"})


def test_result_figure_has_four_labelled_axes_with_the_data():
    res = synthetic_run()
    fig = result_figure(res, max_temperature_C=150.0)
    axes = fig.get_axes()
    assert len(axes) == 4
    labels = [ax.get_ylabel() for ax in axes]
    assert labels == ["θ (°)", "φ (°)", "temperature (°C)", "power (W)"]
    assert axes[-1].get_xlabel() == "time (s)"
    np.testing.assert_allclose(axes[0].lines[0].get_ydata(), np.degrees(res.theta))
    # three TCA temperatures and a dashed T_max line at 150 °C
    t_lines = axes[2].lines
    assert len(t_lines) == 4
    assert t_lines[-1].get_linestyle() == "--"
    np.testing.assert_allclose(t_lines[-1].get_ydata(), [150.0, 150.0])
    assert axes[2].get_ylim()[1] > 150.0
    assert fig._suptitle.get_text() == "synthetic"


def test_no_tmax_line_unless_given():
    fig = result_figure(synthetic_run())
    assert len(fig.get_axes()[2].lines) == 3


def test_plot_result_writes_a_valid_png(tmp_path):
    out = plot_result(synthetic_run(), tmp_path / "run.png", title="demo", dpi=50)
    assert out == tmp_path / "run.png"
    assert out.read_bytes()[:8] == PNG_MAGIC
    with Image.open(out) as im:
        assert im.format == "PNG"
        assert im.size == (400, 450)  # 8 x 9 in at 50 dpi
    with pytest.raises(ValueError, match=r"\.png"):
        plot_result(synthetic_run(), tmp_path / "run.txt")


def test_plot_result_accepts_a_log_without_temperatures(tmp_path):
    # a rig log may lack the optional columns; they read back as NaN
    (tmp_path / "rig.csv").write_text("t_s,theta_deg,phi_deg,P1_W,P2_W,P3_W\n"
                                      "0,0,0,1,0,0\n0.1,1,90,1,0,0\n0.2,2,90,1,0,0\n")
    res = read_log(tmp_path / "rig.csv")
    assert np.isnan(res.temperatures).all()
    out = plot_result(res, tmp_path / "rig.png", max_temperature_C=150.0, dpi=40)
    assert out.read_bytes()[:8] == PNG_MAGIC


def test_phi_wraps_are_not_drawn_as_vertical_lines():
    a = break_wraps(np.array([350.0, 355.0, 2.0, 10.0, 100.0, 300.0]))
    assert np.isnan(a[2])
    np.testing.assert_array_equal(a[[0, 1, 3, 4]], [350.0, 355.0, 10.0, 100.0])
    assert np.isnan(a[5])  # a jump of more than 180° between samples is a break too


def test_top_view_coordinates():
    from matplotlib.figure import Figure

    ax = Figure().add_subplot()
    (line,) = top_view(ax, np.radians([10.0, 20.0]), np.radians([0.0, 90.0]), color="k")
    np.testing.assert_allclose(line.get_xdata(), [10.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(line.get_ydata(), [0.0, 20.0], atol=1e-12)
    assert ax.get_xlabel() == "θ cos φ (°)"
    with pytest.raises(ValueError, match="shape"):
        top_view(ax, [0.1, 0.2], [0.0])


@pytest.mark.parametrize(("n", "m", "expected"), [(5, 200, 5), (241, 20, 20), (3, 1, 1)])
def test_frame_indices(n: int, m: int, expected: int):
    idx = frame_indices(n, m)
    assert len(idx) == expected
    assert idx[0] == 0
    if expected > 1:
        assert idx[-1] == n - 1
        assert np.all(np.diff(idx) > 0)


def test_animate_log_writes_the_expected_number_of_frames(tmp_path):
    res = synthetic_run(n=41)
    out = animate_log(PARAMS, res, tmp_path / "run.gif", fps=5, max_frames=6, dpi=40)
    with Image.open(out) as im:
        assert im.format == "GIF"
        assert im.n_frames == 6
        assert im.size == (200, 200)  # 5 in at 40 dpi
        assert im.info["duration"] == pytest.approx(200, abs=10)  # 1 / 5 fps, in ms


def test_animate_log_rejects_bad_arguments(tmp_path):
    res = synthetic_run(n=5)
    with pytest.raises(ValueError, match=r"\.gif"):
        animate_log(PARAMS, res, tmp_path / "run.mp4")
    with pytest.raises(ValueError, match="fps"):
        animate_log(PARAMS, res, tmp_path / "run.gif", fps=0)
    with pytest.raises(ValueError, match="max_frames"):
        animate_log(PARAMS, res, tmp_path / "run.gif", max_frames=0)
