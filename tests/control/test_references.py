"""Reference trajectories: shapes, timing, periodicity, options and reachability."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tcawrist.analysis.reach import reachable
from tcawrist.control.references import (
    TRAJECTORIES,
    BandwidthCircle,
    Circle,
    Square,
    Star,
    Steps,
    Sweep,
    from_top_view,
    make_reference,
)
from tcawrist.model.kinematics import top_view
from tcawrist.model.statics import static_pose

D = math.pi / 180


def xy(ref, t):
    return top_view(*ref.at(t))


def test_circle_radius_constant_and_periodic():
    c = Circle()
    t = np.linspace(0, 120, 1201)
    th, ph = c.at(t)
    assert np.allclose(np.hypot(*top_view(th, ph).T), 3 * D, atol=1e-15)
    assert c.duration == 60.0
    assert np.allclose(xy(c, t), xy(c, t + 60.0), atol=1e-12)
    assert np.isclose(float(c.at(15.0)[1]), math.pi / 2)  # a quarter lap: 90°
    assert np.all((ph >= 0) & (ph < 2 * math.pi))


def test_square_corners_start_and_constant_speed():
    s = Square()
    a = 2.5 * D
    assert np.allclose(xy(s, 0.0), [[a, 0.0]], atol=1e-15)
    corners = np.array([[a, a], [-a, a], [-a, -a], [a, -a]])
    t_corner = (np.arange(4) + 0.5) * 15.0
    assert np.allclose(xy(s, t_corner), corners, atol=1e-14)
    assert np.allclose(s.corners(), corners)
    # 400 samples per lap put every corner on a sample: all chords are equal
    p = xy(s, np.arange(401) * 60.0 / 400)
    step = np.hypot(*np.diff(p, axis=0).T)
    assert np.allclose(step, 4 * 5 * D / 400, rtol=1e-9)
    assert np.allclose(xy(s, 60.0), xy(s, 0.0), atol=1e-15)


def test_star_vertices_and_timing():
    s = Star()
    t = np.arange(10) * 9.0  # vertex j at j * period / 10
    th, ph = s.at(t)
    assert np.allclose(th[0::2], 4 * D) and np.allclose(th[1::2], 1.6 * D)
    assert np.allclose(np.degrees(ph[0::2]), (90 + 72 * np.arange(5)) % 360)
    assert np.allclose(np.degrees(ph[1::2]), (126 + 72 * np.arange(5)) % 360)
    assert s.duration == 90.0
    # constant speed: ten equal edges, 100 samples each
    p = xy(s, np.arange(1001) * 0.09)
    step = np.hypot(*np.diff(p, axis=0).T)
    assert np.ptp(step) < 1e-12
    with pytest.raises(ValueError, match="inner_rad"):
        Star(outer_rad=0.02, inner_rad=0.03)


def test_steps_timing():
    s = Steps()
    assert s.duration == 90.0
    th, ph = s.at(np.array([0.0, 14.99, 15.0, 29.99, 30.0, 74.99, 75.0, 89.9, 200.0]))
    assert np.allclose(np.degrees(th), [0, 0, 10, 10, 20, 40, 50, 50, 50])
    assert np.allclose(np.degrees(ph), [0, 0, 90, 90, 90, 90, 90, 90, 90])  # phi 0 at theta 0


def test_sweep_and_bandwidth():
    s = Sweep()
    th, ph = s.at(np.array([0.0, 15.0, 45.0, 75.0, 90.0]))
    assert np.allclose(np.degrees(th), 50)
    assert np.allclose(np.degrees(ph), [90, 90, 150, 210, 210])
    assert s.duration == 90.0
    b = BandwidthCircle()
    assert b.duration == pytest.approx(75.0)
    assert np.isclose(np.degrees(float(b.at(5.0)[1])), 72.0)  # 2 pi f t at f = 0.04 Hz
    assert np.allclose(np.degrees(b.at(np.array([1.0, 26.0]))[1]), 14.4)


def test_top_view_roundtrip():
    th, ph = np.array([0.0, 0.1, 0.2]), np.array([1.0, 6.0, 3.0])
    t2, p2 = from_top_view(*top_view(th, ph).T)
    assert np.allclose(t2, th) and np.allclose(p2, [0.0, 6.0, 3.0])


def test_make_reference_strict_options():
    assert set(TRAJECTORIES) == {"circle", "square", "star", "steps", "sweep", "bandwidth"}
    c = make_reference("circle", radius_deg=2, period_s=30)
    assert c == Circle(radius_rad=2 * D, period_s=30.0)
    assert make_reference("bandwidth", frequency_hz=0.02).duration == pytest.approx(150.0)
    with pytest.raises(ValueError, match=r"unknown option 'radius'.*radius_deg"):
        make_reference("circle", radius=3)
    with pytest.raises(ValueError, match="given twice"):
        make_reference("circle", radius_deg=3, radius_rad=0.05)
    with pytest.raises(ValueError, match="unknown trajectory 'spiral'"):
        make_reference("spiral")
    with pytest.raises(ValueError, match="must be a finite number > 0"):
        make_reference("square", side_deg=-1)


def test_static_pose_single_tca(model):
    tx, ty = static_pose(model, [120.0, 25.0, 25.0])
    theta, phi = 2 * math.asin(math.hypot(tx, ty)), math.atan2(ty, tx)
    assert math.degrees(theta) == pytest.approx(7.39, abs=0.02)
    assert math.degrees(phi) == pytest.approx(90.0, abs=1e-6)


def test_reachable_paper(paper_params):
    refs = {n: make_reference(n) for n in TRAJECTORIES}
    rep = reachable(paper_params, refs)
    assert rep.cap_temperature_C == (150.0, 150.0, 150.0)
    assert len(rep.boundary) == 48  # LP boundary in 48 directions
    assert math.degrees(rep.max_theta_rad) == pytest.approx(9.74, abs=0.05)
    by = {e.name: e for e in rep.entries}
    for name in ("circle", "square", "star"):
        assert by[name].inside and by[name].margin_rad > math.radians(4)
    assert not by["steps"].inside and by["steps"].first_outside_s == 15.0
    assert not by["sweep"].inside and not by["bandwidth"].inside
    assert math.degrees(-by["bandwidth"].margin_rad) == pytest.approx(15 - 8.43, abs=0.1)
    assert not rep.ok and len(rep.warnings()) == 3
    assert "leaves the quasi-static reachable set" in rep.warnings()[0]
    # inradius of the hexagon: the set contains 8.3 deg in every direction, not 8.6 deg
    ang = np.linspace(0, 2 * np.pi, 73)
    assert np.all(rep.contains(*top_view(np.full(73, 8.3 * D), ang).T) > 0)
    assert np.any(rep.contains(*top_view(np.full(73, 8.6 * D), ang).T) < 0)
