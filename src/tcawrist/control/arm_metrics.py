"""Tracking metrics of the arm: the tip in millimetres and every module's pose.

:attr:`ClosedLoopResult.metrics <tcawrist.control.loop.ClosedLoopResult.metrics>` is the
wrist's (module 1 only). For an arm, :func:`arm_metrics` gives

* the tip's top-view error ``|(x, y) - (x_ref, y_ref)|`` (the paper's Fig. "demo2"(b, c)):
  RMSE and ME (maximum) in mm; and the 3-D tip error;
* each module's ``theta`` / ``phi`` / top-view errors (:func:`~tcawrist.control.metrics.
  tracking_metrics`, with the wrist's conventions: ``phi`` wrapped, ignored below 0.5°).

The achieved tip is the forward kinematics (:meth:`~tcawrist.model.arm.ArmModel.
tip_position`) of the true module poses where the run has them, else of the measured
ones; the reference tip is the forward kinematics of the reference poses (for a task
reference solved exactly by its IK: the tip path itself).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from tcawrist.control.metrics import TrackingMetrics, tracking_metrics
from tcawrist.model import kinematics as kin

__all__ = ["ArmMetrics", "arm_metrics", "tip_positions"]


@dataclass(frozen=True)
class ArmMetrics:
    """Tracking errors of an arm run.

    Attributes
    ----------
    tip_rmse_mm, tip_me_mm, tip_mae_mm
        Top-view tip error (mm): RMSE, maximum, mean absolute.
    tip3d_rmse_mm, tip3d_me_mm
        Tip error in 3-D (mm).
    modules
        Per-module :class:`~tcawrist.control.metrics.TrackingMetrics` (rad), base to tip.
    n_samples
        Samples used.
    source
        ``"true state"`` or ``"measurement"``.
    """

    tip_rmse_mm: float
    tip_me_mm: float
    tip_mae_mm: float
    tip3d_rmse_mm: float
    tip3d_me_mm: float
    modules: tuple[TrackingMetrics, ...]
    n_samples: int
    source: str

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: tip in mm, module metrics in degrees (``theta_rmse_deg``, ...)."""
        return {"tip_rmse_mm": self.tip_rmse_mm, "tip_me_mm": self.tip_me_mm,
                "tip_mae_mm": self.tip_mae_mm, "tip3d_rmse_mm": self.tip3d_rmse_mm,
                "tip3d_me_mm": self.tip3d_me_mm, "n_samples": self.n_samples,
                "source": self.source,
                "modules": [m.to_dict(degrees=True) for m in self.modules]}


def _tilts(poses: np.ndarray) -> np.ndarray:
    """Flat ``[theta_1, phi_1, ...]`` rows -> stacked tilt rows ``[tx_1, ty_1, ...]``."""
    tx, ty = kin.tilt_from_pose(poses[:, 0::2], poses[:, 1::2])
    return np.stack([tx, ty], axis=-1).reshape(poses.shape[0], -1)


def tip_positions(model: Any, poses: np.ndarray) -> np.ndarray:
    """Tip positions (m, ``(n, 3)``) of rows of flat module poses ``[theta_1, phi_1, ...]``."""
    Q = _tilts(np.atleast_2d(np.asarray(poses, float)))
    return np.array([model.tip_position(q) for q in Q])


def arm_metrics(result: Any, model: Any, t_start: float = 0.0) -> ArmMetrics:
    """Arm metrics of a closed-loop result over the rows with ``t >= t_start`` (s).

    Parameters
    ----------
    result
        A :class:`~tcawrist.control.loop.ClosedLoopResult` of an arm (``n_modules = N``).
    model
        An :class:`~tcawrist.model.arm.ArmModel` of the arm's geometry.
    t_start
        Leave out the rows before this time (a lead-in).
    """
    n = model.n
    keep = result.t >= t_start - 1e-9
    if not keep.any():
        raise ValueError(f"arm_metrics: no samples at t >= {t_start} s")
    if result.has_true_state:
        poses, source = result.x[keep, :2 * n], "true state"
    else:
        poses, source = result.measurement[keep, :2 * n], "measurement"
    ref = result.reference[keep, :2 * n]
    if ref.shape[1] != 2 * n:
        raise ValueError(f"arm_metrics: the result has {ref.shape[1] // 2} module references, "
                         f"the model {n} modules")
    tip, tip_ref = tip_positions(model, poses), tip_positions(model, ref)
    e2 = np.hypot(*(tip[:, :2] - tip_ref[:, :2]).T) * 1e3
    e3 = np.linalg.norm(tip - tip_ref, axis=1) * 1e3
    mods = tuple(tracking_metrics(poses[:, 2 * i], poses[:, 2 * i + 1], ref[:, 2 * i],
                                  ref[:, 2 * i + 1]) for i in range(n))
    return ArmMetrics(float(np.sqrt(np.mean(e2 ** 2))), float(np.max(e2)),
                      float(np.mean(e2)), float(np.sqrt(np.mean(e3 ** 2))),
                      float(np.max(e3)), mods, int(keep.sum()), source)
