"""End-plate pose from the IMU quaternion, and the calibration (rest pose, mounting)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tcawrist.hardware.orientation import (
    Calibration,
    CalibrationError,
    average_quaternion,
    plate_quaternion,
    pose_from_plate_quaternion,
    quat_conj,
    quat_from_axis_angle,
    quat_mul,
)
from tcawrist.model.kinematics import tilt_from_pose


def _rot(axis: str, a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    if axis == "z":
        return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _quat_from_matrix(R: np.ndarray) -> np.ndarray:
    w = math.sqrt(max(0.0, 1 + R[0, 0] + R[1, 1] + R[2, 2])) / 2
    return np.array([w, (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w),
                     (R[1, 0] - R[0, 1]) / (4 * w)])


POSES = [(math.radians(t), math.radians(p)) for t in (0.5, 3.0, 12.0, 50.0)
         for p in (0.0, 37.0, 90.0, 181.0, 300.0)]


@pytest.mark.parametrize(("theta", "phi"), POSES)
def test_round_trip_through_rotation_matrix(theta: float, phi: float) -> None:
    R = _rot("z", phi) @ _rot("y", theta) @ _rot("z", -phi)
    q = _quat_from_matrix(R)
    np.testing.assert_allclose(q, plate_quaternion(theta, phi), atol=1e-12)
    th, ph = pose_from_plate_quaternion(q)
    assert th == pytest.approx(theta, abs=1e-12)
    assert ph == pytest.approx(phi, abs=1e-9)


def test_plate_quaternion_matches_model_tilt_coordinates() -> None:
    # kinematics.py: the quaternion is (cos(theta/2), -ty, tx, 0)
    theta, phi = math.radians(20.0), math.radians(130.0)
    tx, ty = tilt_from_pose(theta, phi)
    np.testing.assert_allclose(plate_quaternion(theta, phi), [math.cos(theta / 2), -ty, tx, 0],
                               atol=1e-15)


def test_straight_pose_and_sign_of_quaternion() -> None:
    assert pose_from_plate_quaternion((1, 0, 0, 0)) == (0.0, 0.0)
    q = plate_quaternion(0.3, 2.0)
    np.testing.assert_allclose(pose_from_plate_quaternion(-q), (0.3, 2.0), atol=1e-12)


def test_twist_about_normal_does_not_change_pose() -> None:
    q = quat_mul(plate_quaternion(0.2, 1.0), quat_from_axis_angle((0, 0, 1), 0.05))
    th, ph = pose_from_plate_quaternion(q)
    assert th == pytest.approx(0.2, abs=1e-12)
    # a twist of the plate frame keeps the normal: theta and phi unchanged
    assert ph == pytest.approx(1.0, abs=1e-12)


def _imu_reading(theta: float, phi: float, q_base: np.ndarray, mount: np.ndarray) -> np.ndarray:
    return quat_mul(quat_mul(q_base, plate_quaternion(theta, phi)), mount)


@pytest.mark.parametrize("mount_yaw_deg", [0.0, 30.0, -120.0, 180.0])
def test_calibration_with_base_heading_and_mounting_offset(mount_yaw_deg: float) -> None:
    q_base = quat_mul(quat_from_axis_angle((0, 0, 1), math.radians(75.0)),
                      quat_from_axis_angle((1, 0, 0), math.radians(4.0)))
    mount = quat_from_axis_angle((0, 0, 1), math.radians(mount_yaw_deg))
    rest = _imu_reading(0.0, 0.0, q_base, mount)
    cal = Calibration.with_mount_yaw(rest, mount_yaw_deg)
    assert cal.mount_yaw_deg == pytest.approx(((mount_yaw_deg + 180) % 360) - 180, abs=1e-9) \
        or abs(abs(cal.mount_yaw_deg) - 180) < 1e-9
    for theta, phi in POSES:
        th, ph = cal.pose(_imu_reading(theta, phi, q_base, mount))
        assert th == pytest.approx(theta, abs=1e-9)
        assert math.remainder(ph - phi, 2 * math.pi) == pytest.approx(0.0, abs=1e-7)
    # ignoring the mounting offset rotates phi by -mount_yaw (and keeps theta)
    wrong = Calibration(tuple(rest))
    th, ph = wrong.pose(_imu_reading(math.radians(10), math.radians(90), q_base, mount))
    assert th == pytest.approx(math.radians(10), abs=1e-9)
    assert math.remainder(ph - math.radians(90 - mount_yaw_deg), 2 * math.pi) == \
        pytest.approx(0.0, abs=1e-7)


def test_general_tilted_mount() -> None:
    mount = quat_mul(quat_from_axis_angle((0, 0, 1), 0.7), quat_from_axis_angle((1, 1, 0), 0.1))
    q_base = quat_from_axis_angle((0, 0, 1), -2.0)
    rest = _imu_reading(0, 0, q_base, mount)
    cal = Calibration(tuple(rest), tuple(mount))
    th, ph = cal.pose(_imu_reading(0.15, 4.0, q_base, mount))
    assert (th, ph) == pytest.approx((0.15, 4.0), abs=1e-9)


def test_average_quaternion_with_sign_flips_and_spread() -> None:
    rng = np.random.default_rng(0)
    base = quat_from_axis_angle((0.2, 0.3, 1.0), 1.1)
    qs = []
    for i in range(200):
        d = quat_from_axis_angle(rng.normal(size=3), math.radians(0.2) * rng.random())
        q = quat_mul(base, d)
        qs.append(-q if i % 2 else q)
    mean, spread = average_quaternion(qs)
    err = 2 * math.acos(min(1.0, abs(float(np.dot(mean, base)))))
    assert err < math.radians(0.02)
    assert math.radians(0.1) < spread <= math.radians(0.2) + err


@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_save_load_round_trip(tmp_path, suffix: str) -> None:
    rest = quat_from_axis_angle((1, 2, 3), 0.4)
    cal = Calibration.with_mount_yaw(rest, 25.0, samples=60, rest_spread_deg=0.03,
                                     note='bench "A"')
    path = cal.save(tmp_path / f"calib{suffix}")
    back = Calibration.load(path)
    assert back == cal
    q = quat_mul(rest, plate_quaternion(0.1, 0.2))
    np.testing.assert_allclose(back.pose(q), cal.pose(q), atol=1e-15)


def test_load_errors_name_the_problem(tmp_path) -> None:
    with pytest.raises(CalibrationError, match="no such calibration file"):
        Calibration.load(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("rest_quaternion = [1, 0, 0]\n")
    with pytest.raises(CalibrationError, match="4 finite values"):
        Calibration.load(bad)
    bad.write_text("rest_quaternion = [1, 0, 0, 0]\nrest_pose = 3\n")
    with pytest.raises(CalibrationError, match="unknown key"):
        Calibration.load(bad)
    bad.write_text("rest_quaternion = [0, 0, 0, 0]\n")
    with pytest.raises(CalibrationError, match="zero norm"):
        Calibration.load(bad)
    with pytest.raises(CalibrationError, match=".toml or .json"):
        Calibration().save(tmp_path / "c.yaml")


def test_conjugate_is_inverse() -> None:
    q = quat_from_axis_angle((0.3, -1, 2), 2.2)
    np.testing.assert_allclose(quat_mul(q, quat_conj(q)), [1, 0, 0, 0], atol=1e-15)
