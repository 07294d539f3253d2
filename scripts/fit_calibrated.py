"""Fit the `calibrated` preset to the behaviour the paper reports (regenerates the preset).

The printed parameters (preset `paper`) cannot produce the paper's own claims: the audit
finds a static reach of 9.7° at T <= 150 °C and no feasible 15° circle at any frequency.
This script keeps the geometry, masses, k, b, R, lambda and the supply of Table "para" and
fits the thermal-force coefficient c and the thermal mass C_th (plus the unknown peak power A
of the EXP#1-#4 sine inputs, shared by all four) to the targets below. lambda stays at the
printed value: with it free, the EXP amplitudes only fix A/lambda and the fit drifts to a
non-physical conductance (1 mW/K) driven by milliwatt inputs.

* full-circle static reach 52° at T <= T_max, P <= P_max (the paper tracks 50° over
  phi = 90°..210°, which crosses the directions of least reach, 120° and 180°);
* the physical frequency limit of the 15° circle: 0.05 Hz (the paper's closed loop reaches
  0.04 Hz; we leave it 80 % of the physical limit);
* the largest bending angle of EXP#1-#4 implied by the paper's MAE and %-of-amplitude
  figures: 0.34°/2.3 % = 14.8°, 0.66°/4.1 % = 16.1°, 0.42°/3.16 % = 13.3°, 0.61°/6.6 % = 9.2°
  (two periods from rest; sine peaks A, phases as in the paper).

Run: ``python scripts/fit_calibrated.py`` (a few minutes). Writes
``src/tcawrist/presets/calibrated.toml`` and ``src/tcawrist/presets/calibrated_fit.json``.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from tcawrist import params
from tcawrist.analysis.audit import circle_frequency_limit, reach
from tcawrist.model import WristModel
from tcawrist.sim import simulate
from tcawrist.sim.inputs import OpenLoopInput

ROOT = Path(__file__).resolve().parents[1]
TARGETS = {
    "reach_full_circle_deg": 52.0,
    "circle15_limit_Hz": 0.05,
    "exp1_theta_max_deg": 0.34 / 0.023,
    "exp2_theta_max_deg": 0.66 / 0.041,
    "exp3_theta_max_deg": 0.42 / 0.0316,
    "exp4_theta_max_deg": 0.61 / 0.066,
}
#: relative weight of each target's relative residual
WEIGHTS = {"reach_full_circle_deg": 3.0, "circle15_limit_Hz": 3.0}
EXPS = {
    "exp1_theta_max_deg": ((1,), 1 / 60, 120.0),
    "exp2_theta_max_deg": ((1,), 1 / 120, 240.0),
    "exp3_theta_max_deg": ((1, 2), 1 / 120, 240.0),
    "exp4_theta_max_deg": ((1, 2, 3), 1 / 120, 240.0),
}


def make(z: np.ndarray) -> tuple[params.WristParams, float]:
    c, cth, amp = np.exp(z)
    base = params.load("paper")
    p = base.replace(tca={"thermal_force_N_per_K": c, "thermal_mass_J_per_K": cth})
    import dataclasses

    p = dataclasses.replace(p, name="calibrated")
    return p, amp


def predict(z: np.ndarray) -> dict[str, float]:
    p, amp = make(z)
    m = WristModel(p)
    out = {"reach_full_circle_deg": math.degrees(reach(m, n_phi=9).full_circle_theta_rad),
           "circle15_limit_Hz": circle_frequency_limit(m, math.radians(15.0), rel_tol=0.005)}
    for key, (tcas, f, dur) in EXPS.items():
        res = simulate(m, OpenLoopInput("sine", tcas, min(amp, p.max_power_W), f), dur,
                       method="rk4")
        out[key] = math.degrees(res.theta.max())
    return out


def residuals(z: np.ndarray) -> np.ndarray:
    pred = predict(z)
    return np.array([WEIGHTS.get(k, 1.0) * (pred[k] - v) / v for k, v in TARGETS.items()])


def main() -> None:
    t0 = time.time()
    p0 = params.load("paper")
    z0 = np.log([p0.tca.thermal_force_N_per_K * 5, p0.tca.thermal_mass_J_per_K * 0.4, 1.0])
    fit = least_squares(residuals, z0, diff_step=0.02, x_scale=1.0, max_nfev=60, verbose=1)
    p, amp = make(fit.x)
    pred = predict(fit.x)
    p = p.replace(description="Fitted to the paper's reported behaviour (range, bandwidth, "
                  "EXP#1-#4 amplitudes); geometry, masses, k, b, R from Table para. "
                  "See docs/reproduction.md and scripts/fit_calibrated.py.")
    (ROOT / "src/tcawrist/presets/calibrated.toml").write_text(params.to_toml(p))
    report = {
        "fitted": {"thermal_force_mN_per_K": p.tca.thermal_force_N_per_K * 1e3,
                   "conductance_W_per_K": p.tca.conductance_W_per_K,
                   "thermal_mass_J_per_K": p.tca.thermal_mass_J_per_K,
                   "exp_sine_peak_W": min(amp, p.max_power_W),
                   "thermal_time_constant_s": p.thermal_time_constant_s},
        "targets": TARGETS,
        "predicted": pred,
        "relative_residual_pct": {k: 100 * (pred[k] - v) / v for k, v in TARGETS.items()},
        "cost": float(fit.cost),
        "evaluations": int(fit.nfev),
        "wall_time_s": time.time() - t0,
    }
    (ROOT / "src/tcawrist/presets/calibrated_fit.json").write_text(
        json.dumps(report, indent=2) + "\n")
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
