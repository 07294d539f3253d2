"""Tune the fair PID baseline on the nominal twin and write presets/pid_tuned.json.

    python scripts/tune_pid.py [--maxiter 80]

Procedure (docs/robust_control.md): the per-TCA PID of :mod:`tcawrist.control.pid` with a
derivative filter and conditional-integration anti-windup; its four numbers
``(Kp, Ki, Kd, T_f)`` minimise the mean top-view RMSE (deg) of the reproduction's circle,
square and star (`calibrated` sizes and periods, 30 s lead-in excluded) on the twin of
`calibrated` with 0.2° IMU noise (seed 0) — the nominal plant only, never a perturbed
one. Nelder-Mead in log-coordinates from ``(2, 0.2, 2, 0.5)`` with fixed tolerances,
deterministic: the same command gives the same gains.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

from tcawrist import params
from tcawrist.control.pid import PidController, PidGains
from tcawrist.experiments.scenario import Scenario
from tcawrist.experiments.tracking import track_options
from tcawrist.sim.sensors import ImuModel

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "src" / "tcawrist" / "presets" / "pid_tuned.json"
START = (2.0, 0.2, 2.0, 0.5)
NAMES = ("kp_W_per_mm", "ki_W_per_mm_s", "kd_W_s_per_mm", "derivative_filter_s")


def gains_of(z: np.ndarray) -> PidGains:
    """Gains from the log-coordinates of the search."""
    return PidGains(**{n: float(math.exp(v)) for n, v in zip(NAMES, z, strict=True)})


def objective(gains: PidGains) -> float:
    """Mean top-view RMSE (deg) over circle, square and star on the nominal twin."""
    from tcawrist.control.loop import run_closed_loop

    model = params.load("calibrated")
    errs = []
    for traj in ("circle", "square", "star"):
        sc = Scenario(model=model, controller="pid-paper", trajectory=traj,
                      trajectory_options=track_options("calibrated", traj),
                      imu=ImuModel(noise_deg=0.2), seed=0, lead_in_s=30.0)
        _, plant, ref, x0 = sc.build()
        from tcawrist.model import WristModel

        ctrl = PidController(WristModel(sc.model_params()), gains, dt=sc.dt_s)
        res = run_closed_loop(ctrl, plant, ref, sc.run_duration_s, x0=x0)
        errs.append(math.degrees(res.metrics_from(sc.lead_in_s).topview_rmse))
    return float(np.mean(errs))


def tune(maxiter: int = 80) -> tuple[PidGains, float, int]:
    """Run the documented search; returns the gains, their objective and evaluations."""
    res = minimize(lambda z: objective(gains_of(z)), np.log(START), method="Nelder-Mead",
                   options={"maxiter": maxiter, "xatol": 1e-3, "fatol": 1e-4,
                            "initial_simplex": None})
    return gains_of(res.x), float(res.fun), int(res.nfev)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--maxiter", type=int, default=80)
    a = ap.parse_args()
    t0 = time.time()
    g, f, nfev = tune(a.maxiter)
    rec = {"procedure": "scripts/tune_pid.py (docs/robust_control.md)",
           "maxiter": a.maxiter, "evaluations": nfev,
           "objective_topview_rmse_deg": f,
           "paper_gains_objective_topview_rmse_deg": objective(PidGains()),
           "gains": {n: getattr(g, n) for n in NAMES}}
    OUT.write_text(json.dumps(rec, indent=2) + "\n")
    print(json.dumps(rec, indent=2), f"\n{time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
