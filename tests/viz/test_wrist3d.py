"""Geometry of the 3-D wrist drawing against the model's kinematics, and the rendering."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tcawrist.model import WristModel
from tcawrist.model.kinematics import TCA_ANGLES_RAD
from tcawrist.params import load
from tcawrist.viz.wrist3d import draw_wrist, new_figure_3d, render_pose, wrist_geometry

PARAMS = load("paper")
H = PARAMS.geometry.plate_distance_m
R = PARAMS.geometry.plate_radius_m
L2 = PARAMS.geometry.long_link_length_m
DELTA0 = PARAMS.link_rest_angle_rad

RNG = np.random.default_rng(1234)
POSES = [(0.0, 0.0), (math.radians(30), math.radians(90)), (math.radians(89), 4.0)] + [
    (float(t), float(p)) for t, p in zip(RNG.uniform(0, math.pi / 2, 12),
                                         RNG.uniform(-math.pi, 3 * math.pi, 12), strict=True)
]


@pytest.fixture(scope="module")
def model() -> WristModel:
    return WristModel(PARAMS)


@pytest.mark.parametrize(("theta", "phi"), POSES)
def test_tca_segments_have_the_model_lengths(model: WristModel, theta: float, phi: float):
    g = wrist_geometry(PARAMS, theta, phi)
    np.testing.assert_allclose(g.tca_lengths, np.asarray(model.lengths(theta, phi)).ravel(),
                               rtol=0, atol=1e-12)


@pytest.mark.parametrize(("theta", "phi"), POSES)
def test_end_plate_pose(theta: float, phi: float):
    g = wrist_geometry(PARAMS, theta, phi)
    assert np.linalg.norm(g.end_center) == pytest.approx(H, abs=1e-12)
    # the normal makes the angle theta with z, and leans toward phi
    n = g.end_normal
    assert math.acos(np.clip(n[2], -1, 1)) == pytest.approx(theta, abs=1e-9)
    if theta > 1e-3:
        assert math.atan2(n[1], n[0]) % (2 * math.pi) == pytest.approx(phi % (2 * math.pi),
                                                                     abs=1e-9)
    # R is a rotation, the end rim is a circle of radius r around p_e in the plate plane
    np.testing.assert_allclose(g.rotation.T @ g.rotation, np.eye(3), atol=1e-12)
    assert np.linalg.det(g.rotation) == pytest.approx(1.0, abs=1e-12)
    d = g.end_circle - g.end_center
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), R, atol=1e-12)
    np.testing.assert_allclose(d @ n, 0.0, atol=1e-12)
    np.testing.assert_allclose(g.base_circle[:, 2], 0.0, atol=0)


@pytest.mark.parametrize(("theta", "phi"), POSES)
def test_long_links_have_length_l2_and_start_at_the_legs(theta: float, phi: float):
    g = wrist_geometry(PARAMS, theta, phi)
    seg = g.long_links
    np.testing.assert_allclose(np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1), L2, atol=1e-12)
    a = np.asarray(TCA_ANGLES_RAD)
    np.testing.assert_allclose(seg[:, 0], R * np.column_stack([np.cos(a), np.sin(a),
                                                               np.zeros(3)]), atol=1e-15)


def test_straight_wrist_links_cross_to_the_opposite_side():
    g = wrist_geometry(PARAMS, 0.0, 0.0)
    for j, beta in enumerate(TCA_ANGLES_RAD):
        gam = beta - math.pi / 2
        c, s = math.cos(gam), math.sin(gam)
        top = g.legs[j, 1]
        x_leg, y_leg = c * top[0] + s * top[1], -s * top[0] + c * top[1]  # into the leg frame
        assert top[2] == pytest.approx(L2 * math.cos(DELTA0), abs=1e-12)
        assert x_leg == pytest.approx(0.0, abs=1e-12)
        assert y_leg == pytest.approx(-R, abs=1e-12)  # l2 sin(delta0) = 2 r
        assert y_leg < 0
    # all three tops close on the end plate up to h - l2 cos(delta0)
    gap = np.linalg.norm(g.legs[:, 2] - g.legs[:, 1], axis=1)
    np.testing.assert_allclose(gap, H - L2 * math.cos(DELTA0), atol=1e-12)


def test_tca_lengths_follow_the_bend_direction():
    # bending toward TCA 1 (phi = 90°) shortens TCA 1 by 2 r sin(theta/2) and lengthens the others
    theta = math.radians(40)
    g = wrist_geometry(PARAMS, theta, math.pi / 2)
    s = math.sin(theta / 2)
    np.testing.assert_allclose(g.tca_lengths, [H - 2 * R * s, H + R * s, H + R * s], atol=1e-12)


@pytest.mark.parametrize(("theta", "message"), [(-0.1, "outside"), (math.pi, "outside"),
                                                (math.nan, "finite")])
def test_rejects_bad_angles(theta: float, message: str):
    with pytest.raises(ValueError, match=message):
        wrist_geometry(PARAMS, theta, 0.0)


def test_artists_update_moves_the_drawing():
    fig, ax = new_figure_3d()
    a = draw_wrist(ax, wrist_geometry(PARAMS, 0.0, 0.0))
    g = wrist_geometry(PARAMS, math.radians(45), math.radians(210))
    a.update(g)
    x, y, z = a.tcas[1].get_data_3d()
    np.testing.assert_allclose(np.column_stack([x, y, z]),
                               1e3 * np.stack([g.base_attach[1], g.end_attach[1]]), atol=1e-9)
    assert len(a.tcas) == len(a.long_links) == 3
    assert [t.get_text() for t in a.tca_labels] == ["1", "2", "3"]


def test_render_pose_writes_a_png(tmp_path):
    out = render_pose(PARAMS, math.radians(30), math.radians(90), tmp_path / "w.png", dpi=50)
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    from PIL import Image

    with Image.open(out) as im:
        assert im.size == (300, 300)  # 6 in x 50 dpi
    with pytest.raises(ValueError, match=r"\.png"):
        render_pose(PARAMS, 0.0, 0.0, tmp_path / "w.jpg")
