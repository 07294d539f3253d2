"""Tracking-error metrics of the paper (Table "track error", Fig. "windbarchart").

For the bending angle ``theta`` and the bending direction ``phi``: root-mean-square error
(RMSE), maximum absolute error (ME) and mean absolute error (MAE). ``phi`` errors are
wrapped to ``(-pi, pi]`` (a tracker following a reference across 0°/360° has no error),
and samples where the *reference* ``theta`` is below ``phi_min_theta_rad`` (default
0.5°) are left out of the ``phi`` metrics: the direction of a straight wrist is
undefined. The top-view error is the distance between the points
``(theta cos phi, theta sin phi)`` of the two poses (regular everywhere).

:func:`improvement` and :func:`improvement_table` compare two controllers as the
paper's "Average Improvement" row does: the improvement of each trajectory, then their
mean.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

__all__ = [
    "PHI_MIN_THETA_RAD",
    "wrap_angle",
    "TrackingMetrics",
    "tracking_metrics",
    "improvement",
    "improvement_table",
    "METRIC_KEYS",
]

#: Reference bending angle below which ``phi`` errors are ignored (rad): 0.5°.
PHI_MIN_THETA_RAD = math.radians(0.5)

#: The four metrics compared in the paper's table, in its column order.
METRIC_KEYS = ("theta_rmse", "theta_me", "phi_rmse", "phi_me")


def wrap_angle(a: Any) -> np.ndarray:
    """Wrap angles (rad) to ``(-pi, pi]``."""
    a = np.asarray(a, float)
    w = np.mod(a + math.pi, 2 * math.pi) - math.pi  # [-pi, pi)
    return np.where(w == -math.pi, math.pi, w)


@dataclass(frozen=True)
class TrackingMetrics:
    """Tracking errors of one run (rad).

    Attributes
    ----------
    theta_rmse, theta_me, theta_mae
        Bending-angle errors (rad).
    phi_rmse, phi_me, phi_mae
        Wrapped bending-direction errors (rad), NaN when no sample qualifies.
    topview_rmse, topview_me
        Distances in the top-view plane (rad).
    n_samples, n_phi_samples
        Samples used for ``theta`` and for ``phi``.
    """

    theta_rmse: float
    theta_me: float
    theta_mae: float
    phi_rmse: float
    phi_me: float
    phi_mae: float
    topview_rmse: float
    topview_me: float
    n_samples: int
    n_phi_samples: int

    def to_dict(self, degrees: bool = True) -> dict[str, float | int]:
        """The metrics as a dict; with ``degrees`` the keys get ``_deg`` and values degrees."""
        out: dict[str, float | int] = {}
        for k, v in asdict(self).items():
            if k.startswith("n_"):
                out[k] = int(v)
            elif degrees:
                out[f"{k}_deg"] = math.degrees(v)
            else:
                out[f"{k}_rad"] = float(v)
        return out


def _stats(e: np.ndarray) -> tuple[float, float, float]:
    if e.size == 0:
        return math.nan, math.nan, math.nan
    a = np.abs(e)
    return float(np.sqrt(np.mean(e * e))), float(np.max(a)), float(np.mean(a))


def tracking_metrics(theta: Any, phi: Any, theta_ref: Any, phi_ref: Any,
                     phi_min_theta_rad: float = PHI_MIN_THETA_RAD) -> TrackingMetrics:
    """Tracking errors of a pose trajectory against a reference.

    Parameters
    ----------
    theta, phi
        Achieved pose (rad), shape (n,).
    theta_ref, phi_ref
        Reference pose (rad), shape (n,).
    phi_min_theta_rad
        ``phi`` samples are used only where ``theta_ref >= phi_min_theta_rad``.

    Returns
    -------
    TrackingMetrics
    """
    th, ph = np.asarray(theta, float).ravel(), np.asarray(phi, float).ravel()
    thr, phr = np.asarray(theta_ref, float).ravel(), np.asarray(phi_ref, float).ravel()
    if not th.shape == ph.shape == thr.shape == phr.shape:
        raise ValueError(f"tracking_metrics: shapes differ: theta {th.shape}, phi {ph.shape}, "
                         f"theta_ref {thr.shape}, phi_ref {phr.shape}")
    if th.size == 0:
        raise ValueError("tracking_metrics: no samples")
    e_th = th - thr
    keep = thr >= phi_min_theta_rad
    e_ph = wrap_angle(ph[keep] - phr[keep])
    d = np.hypot(th * np.cos(ph) - thr * np.cos(phr), th * np.sin(ph) - thr * np.sin(phr))
    t_rmse, t_me, t_mae = _stats(e_th)
    p_rmse, p_me, p_mae = _stats(e_ph)
    return TrackingMetrics(t_rmse, t_me, t_mae, p_rmse, p_me, p_mae,
                           float(np.sqrt(np.mean(d * d))), float(np.max(d)),
                           int(th.size), int(keep.sum()))


def improvement(a: float, b: float) -> float:
    """Relative improvement of ``a`` over ``b`` in %: ``(b - a) / b * 100``.

    As in the paper's Table "track error" with ``a`` = NMPC and ``b`` = PID error: a
    positive value means ``a`` has the smaller error.
    """
    if b == 0:
        raise ValueError("improvement: the baseline error b is 0")
    return (b - a) / b * 100.0


def improvement_table(a: Mapping[str, TrackingMetrics | Mapping[str, float]],
                      b: Mapping[str, TrackingMetrics | Mapping[str, float]],
                      keys: tuple[str, ...] = METRIC_KEYS) -> dict[str, dict[str, float]]:
    """Per-trajectory improvements of ``a`` over ``b`` and their average.

    Parameters
    ----------
    a, b
        Metrics by trajectory name (the same names in both), each a
        :class:`TrackingMetrics` or a mapping with the ``keys``.
    keys
        Which metrics to compare (default: theta RMSE/ME, phi RMSE/ME).

    Returns
    -------
    dict
        ``{trajectory: {key: improvement %}}`` plus a row ``"average"``: the mean of the
        per-trajectory improvements (the paper's "Average Improvement").
    """
    if set(a) != set(b):
        raise ValueError(f"improvement_table: trajectories differ: {sorted(a)} vs {sorted(b)}")
    if not a:
        raise ValueError("improvement_table: no trajectories")

    def get(m: TrackingMetrics | Mapping[str, float], k: str) -> float:
        return float(getattr(m, k) if isinstance(m, TrackingMetrics) else m[k])

    rows = {name: {k: improvement(get(a[name], k), get(b[name], k)) for k in keys}
            for name in a}
    rows["average"] = {k: float(np.mean([rows[n][k] for n in a])) for k in keys}
    return rows
