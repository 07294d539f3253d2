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
# # NMPC against PID on a perturbed plant
#
# The controllers plan with the nominal `calibrated` model; the plant is its digital twin
# with TCAs that are not what the model says: one stiffer, one with a weaker thermal force,
# all cooled 30 % faster by airflow. The controllers are not told. Each run is a `Scenario`
# (the same loop, guard and metrics as `tcawrist track`).
#
# `TCAWRIST_EXAMPLES_QUICK=1` shortens the runs (CI).

# %%
import os

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from tcawrist import params
from tcawrist.experiments.scenario import Scenario, twin_of
from tcawrist.viz.plots import plot_top_view

QUICK = os.environ.get("TCAWRIST_EXAMPLES_QUICK") == "1"

# %% [markdown]
# ## The perturbed plant

# %%
model = params.load("calibrated")
plant = twin_of(model)
plant = plant.replace(twin={"stiffness_scale": (1.15, 1.0, 1.0),
                            "thermal_force_scale": (1.0, 0.85, 1.0)},
                      environment={"wind_factor": 1.3})
print("model per TCA :", {k: tuple(round(x, 4) for x in v)
                          for k, v in model.effective_tca().items()})
print("plant per TCA :", {k: tuple(round(x, 4) for x in v)
                          for k, v in plant.effective_tca().items()})

# %% [markdown]
# ## Run every controller on two references
#
# `pid-paper` is the paper's per-TCA PID; `nmpc-paper` its NMPC with an open-loop
# temperature estimate; `nmpc-ekf` our NMPC whose EKF also estimates a conductance scale
# and a pose offset: the one that can notice the airflow.

# %%
controllers = ["pid-paper", "nmpc-paper", "nmpc-ekf"]
references = {"circle": (("radius_deg", 15.0), ("period_s", 60.0)),
              "square": (("side_deg", 20.0), ("period_s", 60.0))}
lead_in = 10.0 if QUICK else 30.0
duration = 20.0 if QUICK else None
results = {}
for traj, opts in references.items():
    for ctrl in controllers:
        sc = Scenario(model=model, plant=plant, controller=ctrl, trajectory=traj,
                      trajectory_options=opts, lead_in_s=lead_in, duration_s=duration)
        results[traj, ctrl] = sc.run()

print(f"{'reference':<8} {'controller':<11} {'top-view RMSE':>14} {'max error':>10} "
      f"{'max T':>7} {'energy':>8}")
for (traj, ctrl), r in results.items():
    row = r.row()
    energy = r.result.summary()["energy_J"]
    print(f"{traj:<8} {ctrl:<11} {row['topview_rmse_deg']:12.2f} ° {row['topview_me_deg']:8.2f} ° "
          f"{row['max_true_temperature_C']:5.0f} °C {energy:6.0f} J")

# %% [markdown]
# ## Top views

# %%
fig = Figure(figsize=(10, 5))
FigureCanvasAgg(fig)
for j, traj in enumerate(references):
    ax = fig.add_subplot(1, 2, j + 1)
    first = results[traj, controllers[0]].result
    keep = first.t >= lead_in
    plot_top_view(ax, first.reference[keep, 0], first.reference[keep, 1], color="k",
                  ls="--", lw=1.2, label="reference")
    for ctrl in controllers:
        r = results[traj, ctrl].result
        plot_top_view(ax, r.pose[keep, 0], r.pose[keep, 1], lw=1.2, label=ctrl)
    ax.set_title(traj)
    ax.legend(fontsize=8)
fig.tight_layout()
fig  # noqa: B018  (a notebook shows the last expression)

# %% [markdown]
# A single perturbed plant says little about robustness: `robustness_study.py` runs the
# same comparison over a distribution of plants with `tcawrist.sweep`.

# %%
best = min(controllers, key=lambda c: np.mean([results[t, c].row()["topview_rmse_deg"]
                                                for t in references]))
print("lowest mean top-view RMSE on this plant:", best)
