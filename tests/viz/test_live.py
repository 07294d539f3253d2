"""The live view: frames of a logged run drawn offscreen, checked by their pixels; recording,
replay and use as a loop observer."""

from __future__ import annotations

import math

import numpy as np
import pytest
from matplotlib.colors import to_rgb
from PIL import Image

from tcawrist.sim.result import LogError, log_columns, write_columns
from tcawrist.viz.live import (
    ACHIEVED_COLOR,
    FIGURE_DPI,
    FIGURE_SIZE_IN,
    REFERENCE_COLOR,
    LiveView,
    read_columns,
    replay,
)
from tcawrist.viz.wrist3d import TCA_COLORS

REF_R, POSE_R = 10.0, 5.0  # degrees: reference and achieved circles of the synthetic run


@pytest.fixture(autouse=True)
def no_display(monkeypatch):
    """Every test runs as on a headless CI machine."""
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)


def synthetic_columns(n: int = 601, true_state: bool = True) -> dict[str, np.ndarray]:
    """A 60 s run: reference circle of 10°, achieved circle of 5°, known T and P."""
    t = 0.1 * np.arange(n)
    phi = np.mod(6.0 * t, 360.0)
    cols = {c: np.zeros(n) for c in log_columns(true_state=true_state)}
    cols["t_s"] = t
    if true_state:
        cols["theta_deg"], cols["phi_deg"] = np.full(n, POSE_R), phi
        cols["T1_C"] = 25.0 + 1.5 * t
        cols["T2_C"] = cols["T3_C"] = np.full(n, 25.0)
    cols["meas_theta_deg"], cols["meas_phi_deg"] = np.full(n, POSE_R), phi
    cols["ref_theta_deg"], cols["ref_phi_deg"] = np.full(n, REF_R), phi
    cols["P1_W"], cols["P3_W"] = np.full(n, 2.0), np.full(n, 4.0)
    for i in range(3):
        cols[f"T{i + 1}_est_C"] = (cols[f"T{i + 1}_C"] + 2 if true_state
                                   else np.full(n, 27.0 + 10 * i))
    return cols


def found(img: np.ndarray, ax, x: float, y: float, color: str, radius: int = 2,
          tol: float = 40.0) -> bool:
    """Whether a pixel within ``radius`` of data point (x, y) of ``ax`` has ``color``."""
    h = img.shape[0]
    xd, yd = ax.transData.transform((x, y))
    col, row = int(round(xd)), int(round(h - yd))
    patch = img[max(row - radius, 0):row + radius + 1, max(col - radius, 0):col + radius + 1, :3]
    want = np.asarray(to_rgb(color)) * 255
    return bool((np.linalg.norm(patch.astype(float) - want, axis=-1) < tol).any())


@pytest.fixture(scope="module")
def logged_run(tmp_path_factory):
    path = tmp_path_factory.mktemp("live") / "run.csv"
    write_columns(synthetic_columns(), path)
    return path


def test_frame_of_a_logged_run_shows_reference_and_achieved_curves(logged_run):
    view = LiveView.from_columns(read_columns(logged_run), t_max_C=150.0)
    assert view.window is False and view.n_rows == 601
    img = view.render()
    w, h = (round(s * FIGURE_DPI) for s in FIGURE_SIZE_IN)
    assert img.shape == (h, w, 4) and img.dtype == np.uint8
    top = view.axes["top"]
    angles = np.radians(np.arange(0, 360, 15))
    on_ref = [found(img, top, REF_R * math.cos(a), REF_R * math.sin(a), REFERENCE_COLOR)
              for a in angles]
    on_pose = [found(img, top, POSE_R * math.cos(a), POSE_R * math.sin(a), ACHIEVED_COLOR)
               for a in angles]
    assert sum(on_ref) >= 0.7 * len(angles)  # dashed: most samples hit a dash
    assert all(on_pose)
    # between the curves: neither colour
    mid = 0.5 * (REF_R + POSE_R)
    assert not any(found(img, top, mid * math.cos(a), mid * math.sin(a), c, radius=1)
                   for a in angles for c in (REFERENCE_COLOR, ACHIEVED_COLOR))
    # theta against reference: 10° (reference) and 5° (achieved) lines at t = 30 s
    th = view.axes["theta"]
    assert any(found(img, th, t, REF_R, REFERENCE_COLOR) for t in (29.0, 30.0, 31.0))
    assert found(img, th, 30.0, POSE_R, ACHIEVED_COLOR)
    assert not found(img, th, 30.0, 7.5, ACHIEVED_COLOR)
    # temperatures and powers in the TCA colours
    assert found(img, view.axes["temperature"], 30.0, 25.0 + 1.5 * 30.0, TCA_COLORS[0])
    assert found(img, view.axes["power"], 30.0, 4.0, TCA_COLORS[2])
    assert found(img, view.axes["power"], 30.0, 2.0, TCA_COLORS[0])


def test_a_partial_run_draws_only_what_has_happened(logged_run):
    view = LiveView.from_columns(read_columns(logged_run), upto=150)  # 15 s: a quarter
    img = view.render()
    top = view.axes["top"]
    # drawn: the first quarter of the circle; not yet: the opposite side
    assert found(img, top, POSE_R * math.cos(math.radians(45)),
                 POSE_R * math.sin(math.radians(45)), ACHIEVED_COLOR)
    assert not found(img, top, -POSE_R, 0.0, ACHIEVED_COLOR)
    assert "t =    14.9 s" in view._status.get_text()


def test_a_rig_log_draws_the_measured_pose_and_estimated_temperatures(tmp_path):
    path = write_columns(synthetic_columns(true_state=False), tmp_path / "rig.parquet")
    view = LiveView.from_columns(read_columns(path))
    img = view.render()
    top = view.axes["top"]
    assert found(img, top, 0.0, POSE_R, ACHIEVED_COLOR)
    assert view._top_legend.get_texts()[1].get_text() == "measured"
    # the estimates (dashed): T2_est at 37 °C in green
    assert any(found(img, view.axes["temperature"], t, 37.0, TCA_COLORS[1])
               for t in (29.0, 30.0, 31.0))
    assert "max T_est" in view._status.get_text()


def test_the_view_is_offscreen_without_a_display():
    assert LiveView().window is False


def test_observer_in_a_closed_loop_records_a_replayable_run(tmp_path):
    from tcawrist import params
    from tcawrist.experiments.scenario import Scenario

    rec = tmp_path / "rec.parquet"
    view = LiveView(rec, t_max_C=150.0)
    sc = Scenario(model=params.load("calibrated"), controller="pid", lead_in_s=0.0,
                  duration_s=3.0, trajectory_options=(("radius_deg", 10.0),))
    res = sc.run(observers=[view]).result
    cols = read_columns(rec)
    assert np.array_equal(cols["t_s"], res.t)  # every period plus the final row
    assert np.allclose(cols["P1_W"], res.u[:, 0])
    assert np.allclose(cols["T2_C"], res.x[:, 5]) and np.allclose(cols["T2_est_C"],
                                                                  res.temperature_estimate[:, 1])
    gif = tmp_path / "replay.gif"
    rep = replay(rec, gif=gif, max_frames=4, fps=5)
    assert rep["rows"] == len(res.t) and rep["frames"] == 4
    with Image.open(gif) as im:
        assert im.n_frames == 4


def test_bad_inputs_are_refused(tmp_path):
    with pytest.raises(ValueError, match="csv or .parquet"):
        LiveView(tmp_path / "rec.txt")
    bad = tmp_path / "bad.csv"
    bad.write_text("t_s,theta_deg\n0,1\n")
    with pytest.raises(LogError, match="ref_theta_deg"):
        read_columns(bad)
    with pytest.raises(ValueError, match="needs"):
        LiveView().add({"t_s": 0.0})


def test_the_window_observer_needs_a_display():
    from tcawrist.viz.live import LiveWindow

    with pytest.raises(RuntimeError, match="no display"):
        LiveWindow()
