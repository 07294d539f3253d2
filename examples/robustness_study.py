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
# # A small robustness study with `tcawrist.sweep`
#
# PID against NMPC+EKF over a distribution of perturbed plants: per-TCA spread of the
# stiffness and thermal force, conductance and thermal mass errors, airflow and IMU noise.
# The study is a sweep spec (docs/sweep.md) — the same file `tcawrist sweep` runs:
#
# ```
# tcawrist sweep SPEC.toml --out runs/r.parquet && tcawrist sweep report runs/r.parquet
# ```
#
# Here it runs through the Python API on two local worker processes. They are spawned, so
# they import the main module again: run this file as a notebook (or with `jupytext
# --execute`), not as `python robustness_study.py`.
# `TCAWRIST_EXAMPLES_QUICK=1` makes it 2 controllers x 2 plants of 10 s (CI); the full
# setting is 2 x 8 plants of a 60 s circle (about a minute on 2 cores).

# %%
import os
import tempfile
from pathlib import Path

import numpy as np

from tcawrist.sweep.cases import expand, inputs_table
from tcawrist.sweep.execute import LocalPool, run_study
from tcawrist.sweep.report import make_report
from tcawrist.sweep.spec import parse_spec
from tcawrist.sweep.store import ResultStore, read_results

QUICK = os.environ.get("TCAWRIST_EXAMPLES_QUICK") == "1"
OUT = Path(tempfile.mkdtemp(prefix="tcawrist-study-"))

# %% [markdown]
# ## The spec

# %%
SPEC = f"""
[study]
name = "notebook-robustness"
seed = 2024
samples = {2 if QUICK else 8}

[base]
model = "calibrated"
plant = "calibrated"
twin = true
trajectory = "circle"
trajectory_options = {{ radius_deg = 15, period_s = 60 }}
lead_in_s = {5 if QUICK else 30}
{"duration_s = 10" if QUICK else ""}

[grid]
controller = ["pid-paper", "nmpc-ekf"]

[random.wind_factor]
dist = "uniform"
low = 1.0
high = 1.5

[random.imu_noise_deg]
dist = "uniform"
low = 0.0
high = 0.3

[errors.k]
dist = "normal"
std = 0.10
per_tca = true

[errors.c]
dist = "normal"
std = 0.10
per_tca = true

[errors.lambda]
dist = "lognormal"
median = 1.0
sigma = 0.15
per_tca = true

[errors.C_th]
dist = "uniform"
low = -0.2
high = 0.2
"""
spec = parse_spec(SPEC, root=OUT)
study = expand(spec)
print(f"{len(study.cases)} cases ({spec.n_grid} grid points x {spec.samples} random plants)")
for row in inputs_table(study.cases)[:4]:
    print(row["case_id"], row["controller"], f"wind {row['wind_factor']:.2f}",
          f"k errors {row['rel.k.1']:+.3f} {row['rel.k.2']:+.3f} {row['rel.k.3']:+.3f}")

# %% [markdown]
# ## Run it
#
# The store writes every finished case atomically: running this cell again resumes
# (nothing is recomputed).

# %%
results = OUT / "results.parquet"
with ResultStore(results, study.metadata()) as store, LocalPool(2) as pool:
    run = run_study(study.cases, store, pool)
    store.compact([c.id for c in study.cases])
table = read_results(results).to_pylist()
print(f"{len(table)} rows, {sum(r['error'] is not None for r in table)} failed")

# %% [markdown]
# ## Results: per controller

# %%
for ctrl in ("pid-paper", "nmpc-ekf"):
    rows = [r for r in table if r["controller"] == ctrl and r["error"] is None]
    rmse = np.array([r["topview_rmse_deg"] for r in rows])
    hot = np.array([r["max_true_temperature_C"] for r in rows])
    print(f"{ctrl:<10} top-view RMSE median {np.median(rmse):.2f}°, worst {rmse.max():.2f}°; "
          f"hottest TCA {hot.max():.0f} °C")

# %% [markdown]
# ## The report
#
# `make_report` writes the same files as `tcawrist sweep report`: a summary table, box plots
# per metric, the key metric against every swept input and the worst cases with the command
# that re-runs each one alone.

# %%
files = make_report(results, OUT / "report")
print("\n".join(str(f) for f in files))
print((OUT / "report" / "report.md").read_text()[:1500])
