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
# # Quickstart: simulate the TCA wrist and plot it
#
# A parameter set, the one CasADi model built from it, an open-loop simulation and a
# closed-loop run: the four objects everything else in `tcawrist` is made of.
#
# Open as a notebook with `jupytext --to notebook examples/quickstart.py` (or open the
# `.py` file in JupyterLab with jupytext installed); run as a script with
# `python examples/quickstart.py`. `TCAWRIST_EXAMPLES_QUICK=1` shortens every run (CI).

# %%
import os

import numpy as np

from tcawrist import params
from tcawrist.experiments.scenario import Scenario
from tcawrist.model import WristModel
from tcawrist.sim import simulate
from tcawrist.sim.inputs import OpenLoopInput
from tcawrist.viz.plots import result_figure, top_view_figure

QUICK = os.environ.get("TCAWRIST_EXAMPLES_QUICK") == "1"

# %% [markdown]
# ## A parameter set and its model
#
# Parameter sets are frozen dataclasses in SI units, read from TOML presets or files.
# `calibrated` is the set fitted to the paper's open-loop experiments.

# %%
p = params.load("calibrated")
print(p.name, "-", p.description[:80])
print(f"P_max = {p.max_power_W:.2f} W per channel, T_max = {p.supply.max_temperature_C:g} °C, "
      f"thermal time constant = {p.thermal_time_constant_s:.1f} s")
model = WristModel(p)
model  # noqa: B018  (a notebook shows the last expression)

# %% [markdown]
# ## Open loop: heat TCA 1 with a slow sine
#
# `simulate` integrates the model with the input held over each 0.1 s period (CVODES by
# default). The wrist bends towards the heated TCA (TCA 1 sits at φ = 90°) as it warms up.

# %%
u = OpenLoopInput("sine", tcas=(1,), amplitude_W=3.0, freq_Hz=1 / 60)
run = simulate(model, u, duration=30.0 if QUICK else 120.0)
print(f"largest bend {np.degrees(run.theta.max()):.1f}°, "
      f"hottest TCA {run.temperatures.max():.1f} °C")
fig = result_figure(run, title=f"open loop: {u.label()}")
fig  # noqa: B018  (a notebook shows the last expression)

# %% [markdown]
# ## Closed loop: track a circle
#
# A `Scenario` is one typed closed-loop run: the controller's model, the plant (by default
# the digital twin of the model: the same parameter set plus unmodelled effects), the
# controller and the reference. `Scenario.run()` is the same loop `tcawrist track` runs.

# %%
sc = Scenario(model=p, controller="nmpc", trajectory="circle",
              trajectory_options=(("radius_deg", 15.0), ("period_s", 60.0)),
              lead_in_s=10.0 if QUICK else 30.0, duration_s=15.0 if QUICK else None)
res = sc.run()
m = res.metrics
print(f"top-view RMSE {np.degrees(m.topview_rmse):.2f}°, max error "
      f"{np.degrees(m.topview_me):.2f}° (after the lead-in), wall time {res.wall_s:.1f} s")
top_view_figure(res.result, title="nmpc-ekf on the calibrated twin")

# %% [markdown]
# The result is labelled data: `res.result.columns()` has the log columns (degrees, W,
# °C), `res.result.to_parquet(path)` writes them, and `tcawrist show --log PATH --replay`
# replays a saved run through the live view.

# %%
cols = res.result.columns()
print(sorted(cols)[:8], "...", len(cols["t_s"]), "rows")
