"""3-D drawing of the arm: a hanging arm is drawn hanging from its mount, an upright one
standing on it; the world frame is a rotation of the base frame (lengths and the top view's
x kept)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tcawrist.arm_params import load_arm
from tcawrist.model.arm import ArmModel
from tcawrist.viz.arm3d import arm_points, arm_pose_figure, world_rotation


@pytest.fixture(scope="module")
def hanging() -> ArmModel:
    return ArmModel(load_arm("arm3"))


def _spine(fig: object) -> np.ndarray:
    ax = fig.axes[0]  # type: ignore[attr-defined]
    line = next(ln for ln in ax.lines if ln.get_label() == "centre line")
    return np.array(line.get_data_3d()).T


def test_a_hanging_arm_is_drawn_hanging_and_an_upright_one_standing(
        hanging: ArmModel) -> None:
    upright = ArmModel(load_arm("arm3_upright"))
    poses = np.radians([[10.0, 30.0]] * 3)
    z_hang = _spine(arm_pose_figure(hanging, poses))[:, 2]
    z_up = _spine(arm_pose_figure(upright, poses))[:, 2]
    length_mm = hanging.params.straight_length_m * 1e3
    assert z_hang[0] == 0.0 and z_up[0] == 0.0  # the mount
    assert np.all(np.diff(z_hang) < 0) and z_hang[-1] < -0.8 * length_mm  # down from it
    assert np.all(np.diff(z_up) > 0) and z_up[-1] > 0.8 * length_mm  # up from it
    assert "hanging" in arm_pose_figure(hanging, poses).axes[0].get_title()


def test_the_world_frame_is_a_rotation_of_the_base_frame(hanging: ArmModel) -> None:
    poses = np.radians([[12.0, 20.0], [8.0, 150.0], [15.0, 260.0]])
    W = world_rotation(hanging.params)
    assert np.allclose(W @ W.T, np.eye(3)) and np.linalg.det(W) == pytest.approx(1.0)
    assert np.array_equal(world_rotation(load_arm("arm3_upright")), np.eye(3))
    g, b = arm_points(hanging, poses), arm_points(hanging, poses, world=False)
    assert np.allclose(g["centres"], b["centres"] @ W.T, atol=1e-15)
    assert np.allclose(g["anchors_end"], b["anchors_end"] @ W.T, atol=1e-15)
    # the base frame is the model's
    tip = hanging.tip_position(np.concatenate([
        [math.sin(t / 2) * math.cos(p), math.sin(t / 2) * math.sin(p)] for t, p in poses]))
    assert np.allclose(b["centres"][-1], tip, atol=1e-12)
    # x kept, y and z mirrored: the world is the base turned half a turn about x
    assert g["centres"][-1] == pytest.approx(tip * [1, -1, -1], abs=1e-12)
    # every anchor stays on its plate's circle
    for i in range(3):
        r = np.linalg.norm(g["anchors_end"][i] - g["centres"][i + 1], axis=1)
        assert r == pytest.approx([g["radius"][i]] * 3, rel=1e-12)
