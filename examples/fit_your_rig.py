# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Fit your rig from a log
#
# `tcawrist.ident.identify` fits TCA constants to an open-loop log by simulation-error
# minimisation and says how well each one is determined (docs/identification.md). A rig
# log has the IMU's pose and the applied powers, but no temperatures: the fit uses the
# pose only.
#
# Here the "rig" is a simulated wrist whose TCAs differ from the `calibrated` set (thermal
# force coefficient +15 %, thermal mass -10 %), seen through a noisy IMU, so that the
# answer is known. With your own rig, skip to "Read the log" and point it at the file of
# `tcawrist rig run --log RUN.csv` driven by an open-loop sine (`tcawrist rig run --help`).
# `TCAWRIST_EXAMPLES_QUICK=1` shortens the log (CI).

# %%
import os
import tempfile
from pathlib import Path

import numpy as np

from tcawrist import params
from tcawrist.ident import FitOptions, identify
from tcawrist.model import WristModel
from tcawrist.sim.inputs import OpenLoopInput
from tcawrist.sim.plant import SimulatedPlant
from tcawrist.sim.result import read_log, write_columns
from tcawrist.sim.sensors import ImuModel

QUICK = os.environ.get("TCAWRIST_EXAMPLES_QUICK") == "1"
OUT = Path(tempfile.mkdtemp(prefix="tcawrist-fit-"))

# %% [markdown]
# ## Record an open-loop log on the "rig"
#
# A slow three-phase sine on all TCAs excites every direction. The log is written the way a
# rig run writes it: time, measured pose, applied powers, no true state.

# %%
nominal = params.load("calibrated")
t = nominal.tca
rig = nominal.replace(tca={"thermal_force_N_per_K": 1.15 * t.thermal_force_N_per_K,
                           "thermal_mass_J_per_K": 0.90 * t.thermal_mass_J_per_K})
plant = SimulatedPlant(WristModel(rig), dt=0.1, method="rk4", imu=ImuModel(noise_deg=0.05),
                       seed=7)
excitation = OpenLoopInput("sine", tcas=(1, 2, 3), amplitude_W=3.0, freq_Hz=1 / 40)
n = 900 if QUICK else 2400
rows = {"t_s": [], "meas_theta_deg": [], "meas_phi_deg": [], "P1_W": [], "P2_W": [],
        "P3_W": []}
meas = plant.reset()
for k in range(n + 1):
    applied = plant.apply(excitation(k * plant.dt))
    rows["t_s"].append(k * plant.dt)
    rows["meas_theta_deg"].append(np.degrees(meas[0]))
    rows["meas_phi_deg"].append(np.degrees(meas[1]))
    for i in range(3):
        rows[f"P{i + 1}_W"].append(applied[i])
    meas = plant.advance()
log_path = write_columns({k: np.asarray(v) for k, v in rows.items()}, OUT / "rig_run.csv")
print(f"wrote {log_path}: {n + 1} rows, {n * plant.dt:g} s")

# %% [markdown]
# ## Read the log and fit
#
# `read_log` takes the measured pose when the log has no true state, and marks the
# temperatures as not measured. By default the fit is `c, C_th` for a pose-only log; the
# other constants stay at the start set's values.

# %%
log = read_log(log_path)
print("pose from:", log.meta["pose_source"])
fit = identify(log, start=nominal, options=FitOptions(bootstrap=0 if QUICK else 200))
for e in fit.estimates:
    print(f"{e.name:>5}: start {e.start[0]:.4g} -> fitted {e.value[0]:.4g} {e.unit} "
          f"(95 % CI {e.ci_low[0]:.4g} .. {e.ci_high[0]:.4g})")
print(f"truth:  c = {rig.tca.thermal_force_N_per_K:.4g}, "
      f"C_th = {rig.tca.thermal_mass_J_per_K:.4g}")
v = fit.validation
print(f"held-out pose RMSE: start {v.rmse_start_deg:.3f}° -> fitted {v.rmse_fitted_deg:.3f}°")
for w in fit.warnings:
    print("warning:", w)

# %% [markdown]
# ## Use the fitted set
#
# `fit.params` is an ordinary parameter set: save it as TOML for `tcawrist track --model
# fitted.toml`, or hand it to a controller directly.

# %%
fitted_toml = OUT / "fitted.toml"
fitted_toml.write_text(params.to_toml(fit.params))
print(params.load(fitted_toml).tca)
