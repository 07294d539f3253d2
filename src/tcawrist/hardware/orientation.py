"""End-plate pose ``(theta, phi)`` from the N100 quaternion, with a calibration.

Frames and conventions (``docs/hardware.md``, "Calibration"):

* The end plate's orientation relative to the base is ``R = R_z(phi) R_y(theta) R_z(-phi)``
  (the model's convention, :mod:`tcawrist.model.kinematics`): a tilt by ``theta`` about the
  horizontal axis ``(-sin phi, cos phi, 0)``, quaternion
  ``q_p = (cos(theta/2), -sin(theta/2) sin phi, sin(theta/2) cos phi, 0)``. Its normal is
  ``n = R e_z = (sin theta cos phi, sin theta sin phi, cos theta)``.
* The N100 reports ``q_imu`` = orientation of its own body frame in its world frame
  (gravity + heading). With the IMU mounted on the plate with a fixed rotation ``M``
  (IMU axes expressed in plate axes, the *mounting offset*) and the base at an unknown
  ``q_b`` in the IMU world, ``q_imu = q_b q_p M``.
* At rest (``q_p = 1``, zero power) the IMU reads ``q_rest = q_b M``. Hence

      q_p = M (q_rest^-1 q_imu) M^-1,

  which needs only the rest quaternion (recorded by ``tcawrist rig calibrate``) and ``M``
  (in practice a rotation about the plate normal by the mounting yaw ``psi``: the
  direction of the IMU's x axis on the plate, measured like ``phi``; identify it by
  heating TCA 1, which bends the wrist toward ``phi = 90°``).
* ``(theta, phi)`` is read from the plate normal only (``theta = atan2(|n_xy|, n_z)``,
  ``phi = atan2(n_y, n_x)``), so a small twist about the normal (IMU noise, mounting
  error) does not leak into the pose; ``phi = 0`` where ``theta = 0``.

An arm of N modules has one N100 per end plate. Calibrated as above, IMU ``i`` gives
plate ``i``'s orientation ``P_i`` in the base frame (all IMUs recorded at the same rest
pose); module ``i``'s pose is that of ``P_(i-1)^-1 P_i``, its end plate against its base
(the end plate of module ``i - 1``; the mount for module 1): :func:`relative_poses`. A
calibration file of an arm holds one ``[[imu]]`` table per IMU (:func:`save_calibrations`,
:func:`load_calibrations`).

Quaternions are ``(w, x, y, z)`` with the Hamilton product.
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "CalibrationError",
    "Calibration",
    "relative_poses",
    "save_calibrations",
    "load_calibrations",
    "quat_mul",
    "quat_conj",
    "quat_normalize",
    "quat_from_axis_angle",
    "quat_to_euler",
    "plate_quaternion",
    "pose_from_plate_quaternion",
    "average_quaternion",
]

_TWO_PI = 2 * math.pi


class CalibrationError(ValueError):
    """A calibration file or value is invalid; the message names the problem."""


def quat_normalize(q: Sequence[float]) -> np.ndarray:
    """Unit quaternion ``q / |q|``.

    Raises
    ------
    CalibrationError
        If ``q`` does not have 4 finite entries or has (near) zero norm.
    """
    a = np.asarray(q, float).reshape(-1)
    if a.shape != (4,) or not np.all(np.isfinite(a)):
        raise CalibrationError(f"a quaternion needs 4 finite values (w, x, y, z), got {q!r}")
    n = float(np.linalg.norm(a))
    if n < 1e-6:
        raise CalibrationError(f"quaternion {q!r} has zero norm")
    return a / n


def quat_mul(a: Sequence[float], b: Sequence[float]) -> np.ndarray:
    """Hamilton product ``a b`` of two quaternions ``(w, x, y, z)``."""
    w1, x1, y1, z1 = (float(v) for v in a)
    w2, x2, y2, z2 = (float(v) for v in b)
    return np.array([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ])


def quat_conj(q: Sequence[float]) -> np.ndarray:
    """Conjugate (the inverse of a unit quaternion)."""
    w, x, y, z = (float(v) for v in q)
    return np.array([w, -x, -y, -z])


def quat_from_axis_angle(axis: Sequence[float], angle_rad: float) -> np.ndarray:
    """Rotation by ``angle_rad`` about ``axis`` (need not be normalised)."""
    ax = np.asarray(axis, float).reshape(3)
    n = float(np.linalg.norm(ax))
    if n == 0:
        raise CalibrationError("rotation axis has zero length")
    s = math.sin(angle_rad / 2)
    return np.concatenate([[math.cos(angle_rad / 2)], s * ax / n])


def quat_to_euler(q: Sequence[float]) -> tuple[float, float, float]:
    """Roll, pitch, heading (rad) of ``q`` in the z-y-x (yaw-pitch-roll) convention."""
    w, x, y, z = quat_normalize(q)
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    heading = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, heading


def plate_quaternion(theta: float, phi: float) -> np.ndarray:
    """Quaternion of ``R_z(phi) R_y(theta) R_z(-phi)`` (the end plate at pose theta, phi)."""
    s = math.sin(theta / 2)
    return np.array([math.cos(theta / 2), -s * math.sin(phi), s * math.cos(phi), 0.0])


def pose_from_plate_quaternion(q: Sequence[float]) -> tuple[float, float]:
    """``(theta, phi)`` (rad) of a plate quaternion, from its normal ``R e_z``.

    ``theta`` in ``[0, pi]``, ``phi`` in ``[0, 2 pi)`` (0 where ``theta = 0``).
    """
    w, x, y, z = quat_normalize(q)
    nx = 2 * (x * z + w * y)
    ny = 2 * (y * z - w * x)
    nz = 1 - 2 * (x * x + y * y)
    rho = math.hypot(nx, ny)
    theta = math.atan2(rho, nz)
    if rho == 0.0:
        return theta, 0.0
    phi = math.atan2(ny, nx) % _TWO_PI
    return theta, (0.0 if phi >= _TWO_PI else phi)


def average_quaternion(qs: Any) -> tuple[np.ndarray, float]:
    """Mean orientation of samples (Markley et al. 2007: top eigenvector of ``sum q q^T``).

    Parameters
    ----------
    qs
        ``(n, 4)`` quaternions ``(w, x, y, z)``; signs may differ (``q`` and ``-q`` are
        the same rotation).

    Returns
    -------
    mean : ndarray (4,)
        Unit mean quaternion with ``w >= 0``.
    spread_rad : float
        Largest angle between a sample and the mean (rad).
    """
    a = np.asarray(qs, float)
    if a.ndim != 2 or a.shape[1] != 4 or a.shape[0] == 0:
        raise CalibrationError(f"average_quaternion: need (n, 4) samples, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise CalibrationError("average_quaternion: samples contain NaN or infinity")
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    vals, vecs = np.linalg.eigh(a.T @ a)
    mean = vecs[:, int(np.argmax(vals))]
    if mean[0] < 0:
        mean = -mean
    dots = np.clip(np.abs(a @ mean), 0.0, 1.0)
    return mean, float(np.max(2 * np.arccos(dots)))


@dataclass(frozen=True)
class Calibration:
    """IMU calibration: rest-pose quaternion and mounting offset.

    Attributes
    ----------
    rest_quaternion : tuple of 4 float
        N100 quaternion ``(w, x, y, z)`` with the wrist straight at zero power.
    mount_quaternion : tuple of 4 float
        Mounting offset ``M``: IMU axes in plate axes (identity: IMU x axis at
        ``phi = 0``, z along the plate normal).
    samples : int
        Number of samples averaged into ``rest_quaternion`` (0 = not measured).
    rest_spread_deg : float
        Largest deviation of a rest sample from the mean (degrees, user-facing).
    note : str
        Free text (date, rig, who).
    """

    rest_quaternion: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    mount_quaternion: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    samples: int = 0
    rest_spread_deg: float = 0.0
    note: str = ""
    _rest_inv: np.ndarray = field(init=False, repr=False, compare=False)
    _mount: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        rest = quat_normalize(self.rest_quaternion)
        mount = quat_normalize(self.mount_quaternion)
        object.__setattr__(self, "rest_quaternion", tuple(float(v) for v in rest))
        object.__setattr__(self, "mount_quaternion", tuple(float(v) for v in mount))
        object.__setattr__(self, "_rest_inv", quat_conj(rest))
        object.__setattr__(self, "_mount", mount)
        if self.samples < 0 or not math.isfinite(self.rest_spread_deg):
            raise CalibrationError("Calibration: samples must be >= 0 and rest_spread_deg "
                                   "finite")

    # ---------------------------------------------------------------- builders
    @classmethod
    def with_mount_yaw(cls, rest_quaternion: Sequence[float], mount_yaw_deg: float,
                       **kwargs: Any) -> Calibration:
        """Calibration whose IMU is turned by ``mount_yaw_deg`` about the plate normal."""
        m = quat_from_axis_angle((0.0, 0.0, 1.0), math.radians(mount_yaw_deg))
        return cls(tuple(rest_quaternion), tuple(m), **kwargs)  # type: ignore[arg-type]

    @property
    def mount_yaw_deg(self) -> float:
        """Yaw of the mounting offset about the plate normal (degrees)."""
        w, x, y, z = self._mount
        return math.degrees(math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))

    def replace_mount_yaw(self, mount_yaw_deg: float) -> Calibration:
        """The same rest pose with a pure-yaw mounting offset."""
        return Calibration.with_mount_yaw(self.rest_quaternion, mount_yaw_deg,
                                          samples=self.samples,
                                          rest_spread_deg=self.rest_spread_deg, note=self.note)

    # ---------------------------------------------------------------- use
    def plate_quaternion(self, q_imu: Sequence[float]) -> np.ndarray:
        """End-plate quaternion ``M (q_rest^-1 q_imu) M^-1`` from an IMU reading."""
        rel = quat_mul(self._rest_inv, quat_normalize(q_imu))
        return quat_mul(quat_mul(self._mount, rel), quat_conj(self._mount))

    def pose(self, q_imu: Sequence[float]) -> tuple[float, float]:
        """``(theta, phi)`` (rad) of the end plate from an IMU quaternion."""
        return pose_from_plate_quaternion(self.plate_quaternion(q_imu))

    # ---------------------------------------------------------------- files
    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (the file content)."""
        return {
            "rest_quaternion": list(self.rest_quaternion),
            "mount_quaternion": list(self.mount_quaternion),
            "mount_yaw_deg": self.mount_yaw_deg,
            "samples": int(self.samples),
            "rest_spread_deg": float(self.rest_spread_deg),
            "note": self.note,
        }

    def save(self, path: str | Path) -> Path:
        """Write ``.toml`` or ``.json`` (by suffix)."""
        path = Path(path)
        d = self.to_dict()
        if path.suffix == ".json":
            text = json.dumps(d, indent=2) + "\n"
        elif path.suffix == ".toml":
            def fl(v: list[float]) -> str:
                return "[" + ", ".join(repr(float(x)) for x in v) + "]"

            text = (
                "# tcawrist IMU calibration (docs/hardware.md). Quaternions are (w, x, y, z).\n"
                "# rest_quaternion: N100 reading with the wrist straight at zero power.\n"
                "# mount_quaternion: IMU axes in end-plate axes (mounting offset).\n"
                f"rest_quaternion = {fl(d['rest_quaternion'])}\n"
                f"mount_quaternion = {fl(d['mount_quaternion'])}\n"
                f"# informative only (derived from mount_quaternion)\n"
                f"mount_yaw_deg = {d['mount_yaw_deg']!r}\n"
                f"samples = {d['samples']}\n"
                f"rest_spread_deg = {d['rest_spread_deg']!r}\n"
                f"note = {json.dumps(d['note'])}\n"
            )
        else:
            raise CalibrationError(f"{path}: calibration files end in .toml or .json")
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".part")
        tmp.write_text(text)
        tmp.replace(path)
        return path

    @classmethod
    def load(cls, path: str | Path) -> Calibration:
        """Read a file written by :meth:`save`.

        Raises
        ------
        CalibrationError
            Missing file, unknown suffix, syntax error or invalid values.
        """
        path = Path(path)
        d = _read_calibration_file(path)
        if "rest_quaternion" not in d:
            raise CalibrationError(f"{path}: missing key 'rest_quaternion'")
        known = {"rest_quaternion", "mount_quaternion", "mount_yaw_deg", "samples",
                 "rest_spread_deg", "note"}
        unknown = sorted(set(d) - known)
        if unknown:
            raise CalibrationError(f"{path}: unknown key(s) {', '.join(unknown)} "
                                   f"(known: {', '.join(sorted(known))})")
        try:
            return cls(
                rest_quaternion=tuple(d["rest_quaternion"]),
                mount_quaternion=tuple(d.get("mount_quaternion", (1.0, 0.0, 0.0, 0.0))),
                samples=int(d.get("samples", 0)),
                rest_spread_deg=float(d.get("rest_spread_deg", 0.0)),
                note=str(d.get("note", "")),
            )
        except CalibrationError as exc:
            raise CalibrationError(f"{path}: {exc}") from exc
        except (TypeError, ValueError) as exc:
            raise CalibrationError(f"{path}: invalid value: {exc}") from exc


def relative_poses(calibrations: Sequence[Calibration],
                   quaternions: Sequence[Sequence[float]]) -> np.ndarray:
    """Module poses ``[theta_1, phi_1, ..., theta_N, phi_N]`` (rad) of an arm's IMUs.

    Parameters
    ----------
    calibrations
        One :class:`Calibration` per IMU, module 1 (at the mount) first.
    quaternions
        The IMUs' readings, in the same order.
    """
    if len(calibrations) != len(quaternions):
        raise CalibrationError(f"relative_poses: {len(calibrations)} calibrations for "
                               f"{len(quaternions)} IMUs")
    out = np.empty(2 * len(calibrations))
    prev_inv = np.array([1.0, 0.0, 0.0, 0.0])
    for i, (cal, q) in enumerate(zip(calibrations, quaternions, strict=True)):
        plate = cal.plate_quaternion(q)
        out[2 * i:2 * i + 2] = pose_from_plate_quaternion(quat_mul(prev_inv, plate))
        prev_inv = quat_conj(plate)
    return out


def save_calibrations(calibrations: Sequence[Calibration], path: str | Path) -> Path:
    """Write the calibrations of an arm's IMUs (``.toml`` or ``.json``); one IMU is written
    as :meth:`Calibration.save` writes it."""
    path = Path(path)
    cals = list(calibrations)
    if len(cals) == 1:
        return cals[0].save(path)
    if path.suffix == ".json":
        text = json.dumps({"imu": [c.to_dict() for c in cals]}, indent=2) + "\n"
    elif path.suffix == ".toml":
        def fl(v: Sequence[float]) -> str:
            return "[" + ", ".join(repr(float(x)) for x in v) + "]"

        parts = ["# tcawrist IMU calibration of an arm (docs/hardware.md): one [[imu]] per "
                 "module,\n# from the mount to the tip. Quaternions are (w, x, y, z).\n"]
        for c in cals:
            d = c.to_dict()
            parts.append(f"\n[[imu]]\nrest_quaternion = {fl(d['rest_quaternion'])}\n"
                         f"mount_quaternion = {fl(d['mount_quaternion'])}\n"
                         f"mount_yaw_deg = {d['mount_yaw_deg']!r}\nsamples = {d['samples']}\n"
                         f"rest_spread_deg = {d['rest_spread_deg']!r}\n"
                         f"note = {json.dumps(d['note'])}\n")
        text = "".join(parts)
    else:
        raise CalibrationError(f"{path}: calibration files end in .toml or .json")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    tmp.write_text(text)
    tmp.replace(path)
    return path


def _read_calibration_file(path: Path) -> Any:
    """The parsed contents of a calibration file (.toml or .json).

    Raises
    ------
    CalibrationError
        Missing file, unknown suffix or syntax error.
    """
    if not path.exists():
        raise CalibrationError(f"{path}: no such calibration file (create one with "
                               f"'tcawrist rig calibrate --port PORT --out {path}')")
    try:
        if path.suffix == ".json":
            return json.loads(path.read_text())
        if path.suffix == ".toml":
            return tomllib.loads(path.read_text())
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise CalibrationError(f"{path}: cannot parse: {exc}") from exc
    raise CalibrationError(f"{path}: calibration files end in .toml or .json")


def load_calibrations(path: str | Path, n: int) -> list[Calibration]:
    """The calibrations of ``n`` IMUs from a file: ``[[imu]]`` tables, or (``n = 1``) a file
    of :meth:`Calibration.save`.

    Raises
    ------
    CalibrationError
        Missing or unreadable file, another number of IMUs, invalid values.
    """
    path = Path(path)
    d = _read_calibration_file(path)
    if not isinstance(d, dict) or "imu" not in d:
        if n != 1:
            raise CalibrationError(f"{path}: a calibration of one IMU; the arm has {n} "
                                   f"(record it with 'tcawrist rig calibrate --arm ...')")
        return [Calibration.load(path)]
    tables = d["imu"]
    if set(d) != {"imu"} or not isinstance(tables, list) or not all(
            isinstance(t, dict) for t in tables):
        raise CalibrationError(f"{path}: expected only [[imu]] tables")
    if len(tables) != n:
        raise CalibrationError(f"{path}: calibrates {len(tables)} IMU(s), the arm has {n}")
    out = []
    for i, t in enumerate(tables):
        known = {"rest_quaternion", "mount_quaternion", "mount_yaw_deg", "samples",
                 "rest_spread_deg", "note"}
        if "rest_quaternion" not in t or set(t) - known:
            raise CalibrationError(f"{path}: imu[{i + 1}]: needs rest_quaternion, knows "
                                   f"{', '.join(sorted(known))}")
        try:
            out.append(Calibration(
                rest_quaternion=tuple(t["rest_quaternion"]),
                mount_quaternion=tuple(t.get("mount_quaternion", (1.0, 0.0, 0.0, 0.0))),
                samples=int(t.get("samples", 0)),
                rest_spread_deg=float(t.get("rest_spread_deg", 0.0)),
                note=str(t.get("note", ""))))
        except (CalibrationError, TypeError, ValueError) as exc:
            raise CalibrationError(f"{path}: imu[{i + 1}]: {exc}") from exc
    return out
