"""Model validation EXP#1-#4 (Section V-B): open-loop sines, model prediction vs the twin.

The controller's model (nominal parameter set) predicts open loop what the twin (the same set
plus unmodelled effects, see docs/model.md) "measures" under the same sinusoidal powers; the
errors are reported as in Table "table:model validation". phi errors are taken where both
the measured and the predicted bend exceed 0.5°.

**Percent of amplitude** (the paper's "% Error" row, :func:`percent_row`): each error of a
row relative to the "maximum amplitude" of its quantity over one period of the input — the
largest measured theta, and the largest measured phi taken in [0°, 360°) where theta > 0.5°
— averaged over all four experiments. This is the paper's definition: its text gives the
errors "with respect to the corresponding amplitudes of movement ... averaged over all
experiments", and its phi MAEs of 6.4° ≈ 3.2 % (EXP#3) and 11.6° ≈ 3.2 % (EXP#4) imply
amplitudes of about 200° and 360°, the largest phi of one period (TCA 2 sits at 210°; in
EXP#4 phi turns through the full circle). ``theta_amplitude`` is the largest theta of the
whole run, the fit target of `calibrated` (scripts/fit_calibrated.py).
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

__all__ = ["EXPERIMENTS", "ValidationRow", "ValidationPercent", "percent_row",
           "run_validation"]

#: name -> (driven TCAs, frequency Hz, duration s)
EXPERIMENTS: dict[str, tuple[tuple[int, ...], float, float]] = {
    "EXP#1": ((1,), 1 / 60, 120.0),
    "EXP#2": ((1,), 1 / 120, 240.0),
    "EXP#3": ((1, 2), 1 / 120, 240.0),
    "EXP#4": ((1, 2, 3), 1 / 120, 240.0),
}


@dataclass(frozen=True)
class ValidationRow:
    """Errors of one experiment (degrees, %).

    Attributes
    ----------
    name
        ``EXP#1`` ... ``EXP#4``.
    theta_rmse, theta_mae, phi_rmse, phi_mae
        Prediction errors over the whole run (°; phi where both bends exceed 0.5°).
    theta_amplitude
        Largest measured theta of the whole run (°; `calibrated`'s fit target).
    theta_amplitude_period, phi_amplitude
        The "maximum amplitudes" of one period (°): largest theta, largest phi in
        [0°, 360°) where theta > 0.5° (the module docstring).
    theta_rmse_pct, theta_mae_pct, phi_rmse_pct, phi_mae_pct
        Each error relative to its amplitude of one period (%).
    """

    name: str
    theta_rmse: float
    theta_mae: float
    phi_rmse: float
    phi_mae: float
    theta_amplitude: float
    theta_amplitude_period: float
    phi_amplitude: float
    theta_rmse_pct: float
    theta_mae_pct: float
    phi_rmse_pct: float
    phi_mae_pct: float


@dataclass(frozen=True)
class ValidationPercent:
    """The "% Error" row: each error relative to its amplitude, averaged over EXP#1-#4 (%)."""

    theta_rmse: float
    theta_mae: float
    phi_rmse: float
    phi_mae: float


def percent_row(rows: list[ValidationRow] | tuple[ValidationRow, ...]) -> ValidationPercent:
    """The paper's "% Error" row: the mean of every row's percentages (all four)."""
    return ValidationPercent(*(float(np.mean([getattr(r, f"{k}_pct") for r in rows]))
                               for k in ("theta_rmse", "theta_mae", "phi_rmse", "phi_mae")))


def _row(name: str, meas: SimResult, pred: SimResult, period_s: float) -> ValidationRow:
    dth = np.degrees(pred.theta - meas.theta)
    # phi is undefined near a straight wrist: compare it where both bend more than 0.5°
    bent = meas.theta > math.radians(0.5)
    mask = bent & (pred.theta > math.radians(0.5))
    dph = np.degrees(wrap_angle(pred.phi - meas.phi))[mask]
    th_amp = float(np.degrees(meas.theta.max()))
    first = np.asarray(meas.t) <= period_s + 1e-9
    th_amp1 = float(np.degrees(meas.theta[first].max()))
    keep = first & bent
    ph_amp1 = (float(np.degrees(np.mod(meas.phi[keep], 2 * math.pi)).max()) if keep.any()
               else math.nan)
    rm = lambda v: float(np.sqrt(np.mean(v**2)))  # noqa: E731
    ma = lambda v: float(np.mean(np.abs(v)))  # noqa: E731
    tr, ta, pr, pa = rm(dth), ma(dth), rm(dph), ma(dph)
    return ValidationRow(
        name, tr, ta, pr, pa, th_amp, th_amp1, ph_amp1,
        100 * tr / th_amp1, 100 * ta / th_amp1, 100 * pr / ph_amp1, 100 * pa / ph_amp1)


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
        rows.append(_row(name, meas, pred, period_s=1 / f))
        runs[name] = (meas, pred)
    return rows, runs
