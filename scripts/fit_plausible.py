"""Fit the `plausible` preset: a stand-in whose TCAs stay within published strokes.

`calibrated` reaches the paper's 52° by giving each TCA a free stroke of 72 % of its rest
length (c/k = 0.58 mm/K at dT = 125 K), beyond the largest published free stroke, 48 %
(src/tcawrist/analysis/plausibility.py lists the sources). This preset keeps everything of
Table "para" that `calibrated` keeps (geometry, masses, k, b, R, lambda, supply) and

* sets c so that the free stroke c dT / (k L0) is the largest published one, 48 %
  (c/k = 0.384 mm/K, c = 91.4 mN/K). Only c/k matters for the reach and the bandwidth (the
  pretension cancels); keeping the printed k keeps the printed pretension, 11.9 N, and a
  stiffer-but-stronger TCA at the same c/k would reach the same poses. The geometry is
  printed and is not changed.
* fits C_th (and the unknown peak power A of the EXP#1-#4 sines) to the same targets as
  `calibrated` except the reach, which the stroke cap fixes: the 0.05 Hz exact-tracking
  limit of the 15° circle and the largest bending angles of EXP#1-#4.

It then evaluates, with the audit's linear programmes, which of the paper's claims the
preset can reproduce: the 50° range (steps at phi = 90°, sweep at 50°), 0.04 Hz at 15°, and
the sizes used by the tracking matrix.

Run: ``python scripts/fit_plausible.py`` (about a minute). Writes
``src/tcawrist/presets/plausible.toml`` and ``src/tcawrist/presets/plausible_fit.json``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from tcawrist import params
from tcawrist.analysis.audit import (
    circle_frequency_limit,
    circle_frequency_limit_within,
    reach,
    reach_boundary,
)
from tcawrist.analysis.plausibility import FREE_STROKE_LIMIT, plausibility, with_free_stroke
from tcawrist.model import WristModel
from tcawrist.sim import simulate
from tcawrist.sim.inputs import OpenLoopInput

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
from fit_calibrated import EXPS, TARGETS  # noqa: E402  (the same targets as `calibrated`)

FIT_TARGETS = {k: v for k, v in TARGETS.items() if k != "reach_full_circle_deg"}
#: relative weight of each target's relative residual
WEIGHTS = {"circle15_limit_Hz": 3.0}
FREE_STROKE = FREE_STROKE_LIMIT


def base() -> params.WristParams:
    """`paper` with c set to the stroke cap."""
    p = with_free_stroke(params.load("paper"), FREE_STROKE)
    return dataclasses.replace(p, name="plausible")


def make(z: np.ndarray) -> tuple[params.WristParams, float]:
    cth, amp = np.exp(z)
    return base().replace(tca={"thermal_mass_J_per_K": cth}), float(amp)


def predict(z: np.ndarray) -> dict[str, float]:
    p, amp = make(z)
    m = WristModel(p)
    out = {"circle15_limit_Hz": circle_frequency_limit(m, math.radians(15.0), rel_tol=0.005)}
    for key, (tcas, f, dur) in EXPS.items():
        res = simulate(m, OpenLoopInput("sine", tcas, min(amp, p.max_power_W), f), dur,
                       method="rk4")
        out[key] = math.degrees(res.theta.max())
    return out


def residuals(z: np.ndarray) -> np.ndarray:
    pred = predict(z)
    return np.array([WEIGHTS.get(k, 1.0) * (pred[k] - v) / v for k, v in FIT_TARGETS.items()])


def claims(p: params.WristParams) -> dict[str, dict[str, float | bool | str]]:
    """The paper's claims against what the preset can physically do (audit LPs)."""
    m = WristModel(p)
    r = reach(m, n_phi=13)
    every, best = math.degrees(r.full_circle_theta_rad), math.degrees(r.max_theta_rad)
    at90 = math.degrees(reach_boundary(m, np.array([math.pi / 2]))[0])
    f15 = circle_frequency_limit(m, math.radians(15.0), rel_tol=0.005)
    f15w = circle_frequency_limit_within(m, math.radians(15.0), math.radians(3.0))
    f20 = circle_frequency_limit(m, math.radians(20.0), rel_tol=0.01)
    return {
        "range_50deg_every_direction": {
            "paper": "50° tracked over phi = 90°..210° (Fig. workspace2)",
            "preset_deg": every, "reproduced": every >= 50.0},
        "workspace_steps_to_50deg_at_phi90": {
            "paper": "precise up to 50° in 10° steps at phi = 90°",
            "preset_deg": at90, "reproduced": at90 >= 50.0},
        "best_direction_reach": {"paper": "none printed", "preset_deg": best,
                                 "reproduced": "n/a"},
        "circle15_exact_limit_0.05Hz": {
            "paper": "0.04 Hz closed loop; 0.05 Hz is the fit target of `calibrated`",
            "preset_Hz": f15, "reproduced": f15 >= 0.05 * 0.99},
        "circle15_within_3deg_at_0.04Hz": {
            "paper": "accurate tracking at 0.04 Hz (Fig. bandwidth)",
            "preset_Hz": f15w, "reproduced": f15w >= 0.04},
        "tracking_circle20_at_60s": {
            "paper": "circle, 60 s period (size not printed; the reproduction uses 20°)",
            "preset_Hz": f20, "reproduced": f20 >= 1 / 60},
        "tracking_square30_star25_static": {
            "paper": "square and star (sizes not printed; the reproduction uses a 30° side, "
                     "corners at 21.2°, and 25° tips)",
            "preset_deg": every, "reproduced": every >= 25.0},
    }


def main() -> None:
    t0 = time.time()
    cal = params.load("calibrated")
    z0 = np.log([cal.tca.thermal_mass_J_per_K * 0.5, 1.5])
    fit = least_squares(residuals, z0, diff_step=0.02, x_scale=1.0, max_nfev=60, verbose=1)
    p, amp = make(fit.x)
    pred = predict(fit.x)
    p = p.replace(description=(
        "Stand-in within published TCA strokes: c set to a 48 % free stroke (c/k = 0.384 "
        "mm/K), C_th fitted to the 0.05 Hz limit of the 15 deg circle and the EXP#1-#4 "
        "amplitudes; geometry, masses, k, b, R, lambda and supply from Table para. "
        "See docs/reproduction.md and scripts/fit_plausible.py."))
    (ROOT / "src/tcawrist/presets/plausible.toml").write_text(params.to_toml(p))
    pl = plausibility(p)
    report = {
        "set": {"free_stroke_frac": FREE_STROKE,
                "thermal_force_mN_per_K": p.tca.thermal_force_N_per_K * 1e3,
                "c_over_k_mm_per_K": pl.c_over_k_m_per_K * 1e3,
                "why": "largest published free stroke (analysis/plausibility.py)"},
        "fitted": {"thermal_mass_J_per_K": p.tca.thermal_mass_J_per_K,
                   "exp_sine_peak_W": min(amp, p.max_power_W),
                   "thermal_time_constant_s": p.thermal_time_constant_s},
        "kept_from_table_para": ["geometry", "masses", "k", "b", "R", "lambda", "supply"],
        "targets": FIT_TARGETS,
        "predicted": pred,
        "relative_residual_pct": {k: 100 * (pred[k] - v) / v for k, v in FIT_TARGETS.items()},
        "claims": claims(p),
        "plausibility": {"free_stroke_mm": pl.free_stroke_m * 1e3,
                         "free_stroke_pct": 100 * pl.free_stroke_frac,
                         "loaded_stroke_pct": 100 * pl.loaded_stroke_frac,
                         "thermal_force_N": pl.thermal_force_N,
                         "within_published": pl.within_published},
        "cost": float(fit.cost),
        "evaluations": int(fit.nfev),
        "wall_time_s": time.time() - t0,
    }
    (ROOT / "src/tcawrist/presets/plausible_fit.json").write_text(
        json.dumps(report, indent=2) + "\n")
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
