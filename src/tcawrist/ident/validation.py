"""Held-out validation: free-run prediction of the whole log with start and fitted parameters.

Both parameter sets are simulated from the log's first sample with the project's RK4
integrator (20 substeps per sample, independent of the Radau discretisation used for the
fit) under the logged powers; the errors are scored on the held-out samples only (the
fitted parameters never saw them). The pose error is the tilt angle between the measured
and the predicted plate, ``2 |(tx, ty)_meas - (tx, ty)_pred|`` (regular at ``theta = 0``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tcawrist.ident.data import IdentData
from tcawrist.model import kinematics as kin
from tcawrist.model.wrist import WristModel
from tcawrist.params import WristParams
from tcawrist.sim.integrators import IntervalIntegrator

__all__ = ["Validation", "validate", "simulate_log", "plot_validation"]


@dataclass(frozen=True)
class Validation:
    """Predictions and errors (radians and °C inside; RMSEs in degrees).

    Attributes
    ----------
    t : ndarray (n,)
    n_train : int
        First held-out sample.
    measured, start, fitted : ndarray (n, 2)
        Tilt coordinates: measured, predicted with start and with fitted parameters.
    temps_measured, temps_start, temps_fitted : ndarray (n, 3)
    rmse_start_deg, rmse_fitted_deg : float
        Held-out pose RMSE (tilt angle error).
    rmse_train_start_deg, rmse_train_fitted_deg : float
        The same on the fitted part.
    rmse_temp_start_C, rmse_temp_fitted_C : float or None
        Held-out temperature RMSE where measured.
    """

    t: np.ndarray
    n_train: int
    measured: np.ndarray
    start: np.ndarray
    fitted: np.ndarray
    temps_measured: np.ndarray
    temps_start: np.ndarray
    temps_fitted: np.ndarray
    rmse_start_deg: float
    rmse_fitted_deg: float
    rmse_train_start_deg: float
    rmse_train_fitted_deg: float
    rmse_temp_start_C: float | None
    rmse_temp_fitted_C: float | None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (no time series)."""
        return {"held_out_from_s": float(self.t[self.n_train]) if self.n_train < self.t.size
                else None,
                "held_out_samples": int(self.t.size - self.n_train),
                "rmse_pose_deg": {"start": self.rmse_start_deg, "fitted": self.rmse_fitted_deg},
                "rmse_pose_train_deg": {"start": self.rmse_train_start_deg,
                                        "fitted": self.rmse_train_fitted_deg},
                "rmse_temperature_C": None if self.rmse_temp_start_C is None else
                {"start": self.rmse_temp_start_C, "fitted": self.rmse_temp_fitted_C}}


def simulate_log(params: WristParams, data: IdentData, x0: np.ndarray) -> np.ndarray:
    """States (n, 7, integration coordinates) over the log's powers from ``x0``."""
    model = WristModel(params)
    # 20 substeps per 0.1 s sample, never longer than 5 ms (a decimated log's period)
    integ = IntervalIntegrator(model, data.dt, "rk4",
                               substeps=max(20, math.ceil(data.dt / 0.005 - 1e-9)))
    return np.vstack([x0, integ.run(x0, data.u[:-1])])


def _rmse_deg(a: np.ndarray, b: np.ndarray) -> float:
    if a.shape[0] == 0:
        return math.nan
    err = 2.0 * np.linalg.norm(a - b, axis=1)
    return math.degrees(float(np.sqrt(np.mean(err**2))))


def _rmse_T(meas: np.ndarray, pred: np.ndarray) -> float | None:
    m = np.isfinite(meas)
    if not m.any():
        return None
    return float(np.sqrt(np.mean((pred[m] - meas[m]) ** 2)))


def validate(data: IdentData, start: WristParams, fitted: WristParams, x0_start: np.ndarray,
             x0_fitted: np.ndarray, steps_per_sample: int = 1) -> Validation:
    """Predict the whole log with both parameter sets and score the held-out part.

    ``x0_start`` is the initial guess (measured pose, at rest); ``x0_fitted`` the fitted
    initial state.
    """
    del steps_per_sample  # the validation always uses the fine RK4 reference
    Xs = simulate_log(start, data, x0_start)
    Xf = simulate_log(fitted, data, x0_fitted)
    k = data.n_train
    meas = data.tilt
    return Validation(
        t=data.t, n_train=k, measured=meas, start=Xs[:, :2], fitted=Xf[:, :2],
        temps_measured=data.temps, temps_start=Xs[:, 4:], temps_fitted=Xf[:, 4:],
        rmse_start_deg=_rmse_deg(meas[k:], Xs[k:, :2]),
        rmse_fitted_deg=_rmse_deg(meas[k:], Xf[k:, :2]),
        rmse_train_start_deg=_rmse_deg(meas[:k], Xs[:k, :2]),
        rmse_train_fitted_deg=_rmse_deg(meas[:k], Xf[:k, :2]),
        rmse_temp_start_C=_rmse_T(data.temps[k:], Xs[k:, 4:]),
        rmse_temp_fitted_C=_rmse_T(data.temps[k:], Xf[k:, 4:]))


def _polar_deg(tilt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    th, ph = kin.pose_from_tilt(tilt[:, 0], tilt[:, 1])
    return np.degrees(th), np.degrees(np.mod(ph, 2 * np.pi))


def plot_validation(v: Validation, path: str | Path, title: str = "") -> Path:
    """Write a PNG: theta and phi measured vs predicted (start, fitted), and the pose error.

    The held-out part is shaded.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from tcawrist.viz.plots import break_wraps
    from tcawrist.viz.wrist3d import TCA_COLORS

    has_T = bool(np.isfinite(v.temps_measured).any())
    rows = 4 if has_T else 3
    fig = Figure(figsize=(8.0, 2.4 * rows), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 1, sharex=True)
    t = v.t
    series = {"measured": v.measured, "start": v.start, "fitted": v.fitted}
    styles = {"measured": {"color": "0.3", "lw": 0.8},
              "start": {"color": "tab:orange", "lw": 1.0, "ls": "--"},
              "fitted": {"color": "tab:blue", "lw": 1.2}}
    for label, tilt in series.items():
        th, ph = _polar_deg(tilt)
        axes[0].plot(t, th, label=label, **styles[label])
        axes[1].plot(t, break_wraps(ph), label=label, **styles[label])
    for label, tilt, rmse in (("start", v.start, v.rmse_start_deg),
                              ("fitted", v.fitted, v.rmse_fitted_deg)):
        err = np.degrees(2 * np.linalg.norm(tilt - v.measured, axis=1))
        axes[2].plot(t, err, label=f"{label} (held-out RMSE {rmse:.3g} deg)", **styles[label])
    if has_T:
        for i in range(3):
            axes[3].plot(t, v.temps_measured[:, i], color="0.3", lw=0.8,
                         label="measured" if i == 0 else None)
            axes[3].plot(t, v.temps_fitted[:, i], color=TCA_COLORS[i], lw=1.0,
                         label=f"fitted T{i + 1}")
        axes[3].set_ylabel("T (°C)")
    axes[0].set_ylabel("theta (deg)")
    axes[1].set_ylabel("phi (deg)")
    axes[2].set_ylabel("pose error (deg)")
    axes[-1].set_xlabel("t (s)")
    if v.n_train < t.size:
        for ax in axes:
            ax.axvspan(t[v.n_train], t[-1], color="0.9", zorder=0)
        axes[0].text(t[v.n_train], 1.0, " held out", transform=axes[0].get_xaxis_transform(),
                     va="top", fontsize=8)
    for ax in axes:
        ax.legend(loc="upper left", fontsize=8)
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    path = Path(path)
    fig.savefig(path, dpi=110)
    return path
