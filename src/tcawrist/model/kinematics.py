"""Wrist kinematics: TCA lengths from the pose and the pose from TCA lengths.

Conventions (docs/model.md):

* ``theta`` is the bending angle, ``phi`` the bending direction (rad), as in the paper.
* TCA *i* is attached at radius ``r`` at angle ``alpha_i`` = 90°, 210°, 330° on both plates,
  so that Eqs. (4)-(6) read ``L_i = h - 2 r sin(theta/2) cos(phi - alpha_i)``.
* The *tilt coordinates* ``(tx, ty) = sin(theta/2) (cos phi, sin phi)`` are singularity-free
  at ``theta = 0``; the TCA lengths are affine in them: ``L_i = h - 2 r (tx cos a_i + ty sin a_i)``.
  They are the two non-zero components of the end plate's orientation quaternion
  ``(cos(theta/2), -ty, tx, 0)``.
* At ``theta = 0`` the direction is undefined; :func:`pose_from_tilt` returns ``phi = 0``
  there, and ``phi`` is always returned in ``[0, 2 pi)``.

All functions accept numpy arrays (broadcasting) and, except :func:`pose`, CasADi symbols.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = [
    "STRAIGHT_TILT",
    "top_view",
    "from_top_view",
    "TCA_ANGLES_RAD",
    "tilt_from_pose",
    "pose_from_tilt",
    "lengths",
    "lengths_tilt",
    "pose",
    "length_jacobian",
    "tilt_jacobian",
]

#: Attachment angle of TCA 1, 2, 3 on both plates (rad): 90°, 210°, 330°.
TCA_ANGLES_RAD: tuple[float, float, float] = (math.pi / 2, 7 * math.pi / 6, 11 * math.pi / 6)
_COS = np.cos(np.asarray(TCA_ANGLES_RAD))
_SIN = np.sin(np.asarray(TCA_ANGLES_RAD))


#: Tilt magnitude below which a numeric pose is straight (phi = 0, dphi/dt = 0): round-off
#: of the integration, e.g. 7e-16 at t = 0.1 s from rest, would otherwise give a random
#: phi and a huge dphi/dt.
STRAIGHT_TILT = 1e-12


def _lib(x: Any) -> Any:
    """numpy for numbers and arrays, casadi for symbolic expressions."""
    if type(x).__module__.startswith("casadi"):
        import casadi

        return casadi
    return np


def tilt_from_pose(theta: Any, phi: Any) -> tuple[Any, Any]:
    """Tilt coordinates ``sin(theta/2) (cos phi, sin phi)``."""
    m = _lib(theta) if _lib(theta) is not np else _lib(phi)
    s = m.sin(theta / 2)
    return s * m.cos(phi), s * m.sin(phi)


def pose_from_tilt(tx: Any, ty: Any) -> tuple[Any, Any]:
    """Inverse of :func:`tilt_from_pose`: ``theta`` in [0, pi], ``phi`` in [0, 2 pi).

    ``phi = 0`` where the wrist is straight: its direction is undefined there, and below
    :data:`STRAIGHT_TILT` (theta ~ 1e-10°) the tilt is integration round-off whose
    direction means nothing (numeric inputs only).
    """
    m = _lib(tx) if _lib(tx) is not np else _lib(ty)
    rho = m.sqrt(tx * tx + ty * ty)
    if m is np:
        theta = 2 * np.arcsin(np.clip(rho, 0.0, 1.0))
        phi = np.mod(np.arctan2(ty, tx), 2 * np.pi)
        phi = np.where(rho <= STRAIGHT_TILT, 0.0, phi)
        # mod can return 2 pi for tiny negative angles
        phi = np.where(phi >= 2 * np.pi, 0.0, phi)
        return theta, phi
    return 2 * m.asin(rho), m.fmod(m.atan2(ty, tx) + 2 * math.pi, 2 * math.pi)


def lengths_tilt(h: float, r: float, tx: Any, ty: Any) -> Any:
    """TCA lengths (m) from tilt coordinates; last axis of the result indexes the TCA."""
    if _lib(tx) is np and _lib(ty) is np:
        tx, ty = np.asarray(tx, float), np.asarray(ty, float)
        return h - 2 * r * (tx[..., None] * _COS + ty[..., None] * _SIN)
    import casadi

    return casadi.vertcat(*[h - 2 * r * (tx * c + ty * s) for c, s in zip(_COS, _SIN,
                                                                          strict=True)])


def lengths(h: float, r: float, theta: Any, phi: Any) -> Any:
    """Inverse kinematics, Eqs. (4)-(6): ``L_i = h - 2 r sin(theta/2) cos(phi - alpha_i)``."""
    return lengths_tilt(h, r, *tilt_from_pose(theta, phi))


def pose(h: float, r: float, L: Any) -> tuple[np.ndarray, np.ndarray]:
    """Forward kinematics: ``(theta, phi)`` from TCA lengths (last axis = TCA).

    Exact for lengths that satisfy Eq. (7), ``sum L_i = 3 h``; for lengths that do not,
    it returns the pose whose lengths are closest in the least-squares sense (the
    component of ``L`` along ``(1, 1, 1)`` is ignored). Replaces the printed closed form,
    whose radicand has the wrong sign and whose ``arcsin`` only covers ``|phi| <= 90°``.
    """
    L = np.asarray(L, dtype=float)
    if L.shape[-1] != 3:
        raise ValueError(f"pose: expected 3 TCA lengths on the last axis, got shape {L.shape}")
    d = (h - L) / (2 * r)
    tx = (2.0 / 3.0) * (d @ _COS)
    ty = (2.0 / 3.0) * (d @ _SIN)
    if np.any(tx * tx + ty * ty > 1.0 + 1e-12):
        raise ValueError("pose: lengths are outside the reachable set (sin(theta/2) > 1)")
    return pose_from_tilt(tx, ty)


def length_jacobian(r: float, theta: Any, phi: Any) -> np.ndarray:
    """``J = dL/d(theta, phi)``, shape ``(..., 3, 2)`` (m/rad)."""
    theta, phi = np.asarray(theta, float), np.asarray(phi, float)
    a = np.asarray(TCA_ANGLES_RAD)
    dth = -r * np.cos(theta[..., None] / 2) * np.cos(phi[..., None] - a)
    dph = 2 * r * np.sin(theta[..., None] / 2) * np.sin(phi[..., None] - a)
    return np.stack([dth, dph], axis=-1)


def tilt_jacobian(r: float) -> np.ndarray:
    """``dL/d(tx, ty)``: constant, ``-2 r [cos a_i, sin a_i]``, shape (3, 2) (m)."""
    return -2 * r * np.stack([_COS, _SIN], axis=-1)


def top_view(theta: Any, phi: Any) -> np.ndarray:
    """Top-view point ``theta (cos phi, sin phi)`` (rad) of poses (rad), last axis 2.

    The one definition of the top view: regular at ``theta = 0`` (where ``phi`` is
    undefined) and without a wrap at ``phi = 0``; tracking errors, the NMPC's output and
    the IMU error model are all written in it.
    """
    theta, phi = np.asarray(theta, float), np.asarray(phi, float)
    return np.stack([theta * np.cos(phi), theta * np.sin(phi)], axis=-1)


def from_top_view(x: Any, y: Any) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`top_view`: ``theta >= 0``, ``phi`` in ``[0, 2 pi)`` (0 at the centre)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    theta = np.hypot(x, y)
    phi = np.mod(np.arctan2(y, x), 2 * np.pi)
    phi = np.where((theta == 0) | (phi >= 2 * np.pi), 0.0, phi)
    return theta, phi
