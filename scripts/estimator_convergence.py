"""Convergence of the adaptive NMPC's estimator from a 30 % parameter error.

    python scripts/estimator_convergence.py

Each plant is `calibrated` with one or two parameters scaled (no twin effects, so the
true scales are known exactly); the adaptive NMPC tracks the 20° circle (60 s) from the
straight wrist with 0.2° IMU noise. Printed: the learned static-gain scale (true value
lambda/c: only c/lambda is observable from the pose) and time-constant scale (true value
C_th/lambda), and the time from which both stay within 5 % and 10 % of the truth.
"""

from __future__ import annotations

import numpy as np

from tcawrist import params
from tcawrist.control.loop import run_closed_loop
from tcawrist.experiments.scenario import Scenario
from tcawrist.sim.sensors import ImuModel

CAL = params.load("calibrated")
CASES = ((0.7, 1.0, 1.0), (1.3, 1.0, 1.0), (0.7, 0.7, 1.0), (1.0, 1.3, 1.0), (1.0, 1.0, 1.3))


class _History:
    def __init__(self, ctrl: object) -> None:
        self.ctrl, self.rows = ctrl, []

    def on_period(self, row: dict) -> None:
        est = self.ctrl.estimator  # type: ignore[attr-defined]
        self.rows.append((row["t_s"], est.conductance_scale, est.thermal_mass_scale))


def main() -> None:
    t = CAL.tca
    for lam, cth, c in CASES:
        plant = CAL.replace(tca={"conductance_W_per_K": t.conductance_W_per_K * lam,
                                 "thermal_mass_J_per_K": t.thermal_mass_J_per_K * cth,
                                 "thermal_force_N_per_K": t.thermal_force_N_per_K * c})
        sc = Scenario(model=CAL, plant=plant, controller="nmpc-adaptive", trajectory="circle",
                      trajectory_options=(("radius_deg", 20.0), ("period_s", 60.0)),
                      imu=ImuModel(noise_deg=0.2), lead_in_s=0.0, cycles=2)
        ctrl, pl, ref, x0 = sc.build()
        hist = _History(ctrl)
        run_closed_loop(ctrl, pl, ref, sc.run_duration_s, x0=x0, observers=[hist])
        h = np.array(hist.rows)
        g_true, tau_true = lam / c, cth / lam
        g, tau = h[:, 1], h[:, 2] / h[:, 1]
        ok = (np.abs(g / g_true - 1) < 0.05) & (np.abs(tau / tau_true - 1) < 0.10)
        idx = next((i for i in range(len(ok)) if ok[i:].all()), None)
        since = f"{h[idx, 0]:.0f} s" if idx is not None else "never"
        print(f"lambda x{lam} C_th x{cth} c x{c}: gain scale {g[-1]:.3f} (true {g_true:.3f}), "
              f"tau scale {tau[-1]:.3f} (true {tau_true:.3f}); within 5 %/10 % from {since}")


if __name__ == "__main__":
    main()
