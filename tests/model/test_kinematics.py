"""Inverse/forward kinematics, Eq. (7), the Jacobian, and Eq. (3)'s exact TCA lengths."""

from __future__ import annotations

import numpy as np
import pytest

from tcawrist.model import kinematics as kin

H, R = 0.150, 0.050
TH = np.radians(np.linspace(0.0, 60.0, 61))
PH = np.radians(np.arange(0.0, 360.0, 2.5))
GT, GP = np.meshgrid(TH, PH, indexing="ij")


def test_round_trip_over_workspace_including_theta_zero() -> None:
    L = kin.lengths(H, R, GT, GP)
    th, ph = kin.pose(H, R, L)
    assert np.max(np.abs(th - GT)) < 1e-9
    mask = GT > 0
    dphi = np.angle(np.exp(1j * (ph - GP)))[mask]
    assert np.max(np.abs(dphi)) < 1e-9
    # theta = 0: direction defined as 0
    assert np.all(ph[~mask] == 0.0)
    assert np.all((ph >= 0) & (ph < 2 * np.pi))


def test_sum_of_lengths_is_3h() -> None:
    L = kin.lengths(H, R, GT, GP)
    assert np.max(np.abs(L.sum(axis=-1) - 3 * H)) < 1e-15


def test_lengths_are_exact_distances_of_oTe() -> None:
    """|oTe P_e - P_o| from the 4x4 transform of Eq. (3) equals Eqs. (4)-(6) exactly."""

    def rz(a: float) -> np.ndarray:
        c, s = np.cos(a), np.sin(a)
        return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])

    def ry(a: float) -> np.ndarray:
        c, s = np.cos(a), np.sin(a)
        return np.array([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1]])

    tz = np.eye(4)
    tz[2, 3] = H
    rng = np.random.default_rng(3)
    for th, ph in rng.uniform([0, 0], [np.radians(60), 2 * np.pi], size=(50, 2)):
        T = rz(ph) @ ry(th / 2) @ tz @ ry(th / 2) @ rz(-ph)
        pts = [np.array([R * np.cos(a), R * np.sin(a), 0, 1]) for a in kin.TCA_ANGLES_RAD]
        dist = [np.linalg.norm((T @ p - p)[:3]) for p in pts]
        assert np.allclose(dist, kin.lengths(H, R, th, ph), atol=1e-14)


def test_heating_tca1_direction_shortens_l1() -> None:
    L = kin.lengths(H, R, np.radians(30), np.radians(90))
    assert L[0] < H < L[1] and L[1] == pytest.approx(L[2])


def test_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(0)
    for th, ph in rng.uniform([0.05, 0], [1.0, 2 * np.pi], size=(20, 2)):
        J = kin.length_jacobian(R, th, ph)
        e = 1e-7
        fd = np.stack(
            [
                (kin.lengths(H, R, th + e, ph) - kin.lengths(H, R, th - e, ph)) / (2 * e),
                (kin.lengths(H, R, th, ph + e) - kin.lengths(H, R, th, ph - e)) / (2 * e),
            ],
            axis=-1,
        )
        assert np.allclose(J, fd, atol=1e-8)


def test_printed_forward_formula_fails_where_documented() -> None:
    """The printed arcsin form only returns |phi| <= 90°; ours covers [0, 360)."""
    th, ph = np.radians(30), np.radians(200)
    L1, L2, L3 = kin.lengths(H, R, th, ph)
    rad = L1**2 + L2**2 + L3**2 - L1 * L2 - L1 * L3 - L2 * L3  # sign-corrected radicand
    assert rad > 0
    phi_printed = np.arcsin((-2 * L1 + L2 + L3) / (2 * np.sqrt(rad)))
    assert abs(np.degrees(phi_printed)) <= 90
    assert np.degrees(kin.pose(H, R, np.array([L1, L2, L3]))[1]) == pytest.approx(200)
    assert 2 * np.arcsin(np.sqrt(rad) / (3 * R)) == pytest.approx(th)


def test_pose_rejects_bad_shape_and_unreachable() -> None:
    with pytest.raises(ValueError, match="3 TCA lengths"):
        kin.pose(H, R, np.ones(2))
    with pytest.raises(ValueError, match="outside the reachable set"):
        kin.pose(H, R, np.array([H - 0.2, H + 0.1, H + 0.1]))
