"""Model validation EXP#1-#4 (Section V-B): open-loop sines, model prediction vs the twin.

The controller's model (nominal parameter set) predicts open loop what the twin (the same set
plus unmodelled effects, see docs/model.md) "measures" under the same sinusoidal powers; the
errors are reported as in Table "table:model validation". phi errors are taken where both
the measured and the predicted bend exceed 0.5°.

Percent of amplitude: the theta errors relative to the largest measured bend; the phi errors
relative to the measured range of phi (unwrapped). Single-TCA runs (EXP#1-#2) have no phi
motion to speak of, so their phi percentages are left out of the average, as the paper's
text implies (its phi percentages are quoted for EXP#3-#4 only).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tcawrist.control.metrics import wrap_angle
from tcawrist.experiments.common import EXP_SINE_PEAK_W, twin_of
from tcawrist.model import WristModel
from tcawrist.params import WristParams
from tcawrist.sim import SimResult, simulate
from tcawrist.sim.inputs import OpenLoopInput

__all__ = ["EXPERIMENTS", "ValidationRow", "run_validation"]

#: name -> (driven TCAs, frequency Hz, duration s)
EXPERIMENTS: dict[str, tuple[tuple[int, ...], float, float]] = {
    "EXP#1": ((1,), 1 / 60, 120.0),
    "EXP#2": ((1,), 1 / 120, 240.0),
    "EXP#3": ((1, 2), 1 / 120, 240.0),
    "EXP#4": ((1, 2, 3), 1 / 120, 240.0),
}


@dataclass(frozen=True)
class ValidationRow:
    """Errors of one experiment (degrees, %)."""

    name: str
    theta_rmse: float
    theta_mae: float
    phi_rmse: float
    phi_mae: float
    theta_amplitude: float
    phi_amplitude: float
    theta_rmse_pct: float
    theta_mae_pct: float
    phi_rmse_pct: float
    phi_mae_pct: float


def _row(name: str, meas: SimResult, pred: SimResult, multi: bool) -> ValidationRow:
    dth = np.degrees(pred.theta - meas.theta)
    # phi is undefined near a straight wrist: compare it where both bend more than 0.5°
    mask = (meas.theta > math.radians(0.5)) & (pred.theta > math.radians(0.5))
    dph = np.degrees(wrap_angle(pred.phi - meas.phi))[mask]
    th_amp = float(np.degrees(meas.theta.max()))
    ph_amp = float(np.degrees(np.ptp(np.unwrap(meas.phi[mask])))) if mask.any() else 0.0
    rm = lambda v: float(np.sqrt(np.mean(v**2)))  # noqa: E731
    ma = lambda v: float(np.mean(np.abs(v)))  # noqa: E731
    pr, pa = rm(dph), ma(dph)
    return ValidationRow(
        name, rm(dth), ma(dth), pr, pa, th_amp, ph_amp,
        100 * rm(dth) / th_amp, 100 * ma(dth) / th_amp,
        100 * pr / ph_amp if multi else math.nan, 100 * pa / ph_amp if multi else math.nan)


def run_validation(model_params: WristParams, plant_params: WristParams | None = None,
                   names: tuple[str, ...] = tuple(EXPERIMENTS), quick: bool = False,
                   sine_peak_W: float = EXP_SINE_PEAK_W,
                   ) -> tuple[list[ValidationRow], dict[str, tuple[SimResult, SimResult]]]:
    """Run EXP#1-#4 with sines of peak ``sine_peak_W`` (W); return the rows and the
    (measured, predicted) runs."""
    plant_params = plant_params or twin_of(model_params)
    model, plant = WristModel(model_params), WristModel(plant_params)
    peak = float(sine_peak_W)
    rows, runs = [], {}
    for name in names:
        tcas, f, dur = EXPERIMENTS[name]
        if quick:
            dur = 1 / f  # one period
        drive = OpenLoopInput("sine", tcas, peak, f)
        meas = simulate(plant, drive, dur, method="rk4")
        pred = simulate(model, drive, dur, method="rk4")
        rows.append(_row(name, meas, pred, multi=len(tcas) > 1))
        runs[name] = (meas, pred)
    return rows, runs
