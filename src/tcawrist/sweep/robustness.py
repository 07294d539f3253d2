"""Robustness of the controllers on plants they do not know: a sweep and its tables.

The study (docs/robust_control.md): every controller — the paper's PID, the tuned PID,
the paper's NMPC and the adaptive NMPC — runs the reproduction's circle, square and star
(`calibrated` sizes and periods, 30 s lead-in excluded) with 0.2° IMU noise, in still air
and in airflow (λ x 1.5), on

* the **nominal** twin of `calibrated` (the plant the controllers were designed on), and
* ``samples`` **perturbed** plants per trajectory and airflow: the twin with k, c, λ and
  C_th each scaled by an independent factor uniform in [0.7, 1.3] (seeded draws; the same
  plants for every controller).

Every case uses the thermal guard for a 30 % model error
(:meth:`~tcawrist.control.safety.ThermalGuard.for_model_error`), so that the *true*
temperature stays below T_max on every plant of the family. The study runs through
:mod:`tcawrist.sweep` (resumable, one row per case).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["CONTROLLERS", "TRAJECTORY_OPTIONS", "study_spec", "run_study_set",
           "RobustnessSummary", "summarize", "format_tables"]

#: The controllers compared, in report order.
CONTROLLERS = ("pid-paper", "pid-tuned", "nmpc-paper", "nmpc-adaptive")
#: Reference options of the reproduction's shapes on `calibrated` (docs/reproduction.md).
TRAJECTORY_OPTIONS: dict[str, dict[str, float]] = {
    "circle": {"radius_deg": 20.0, "period_s": 60.0},
    "square": {"side_deg": 30.0, "period_s": 60.0},
    "star": {"outer_deg": 25.0, "inner_deg": 10.0, "period_s": 90.0},
}
METRICS = ("theta_rmse_deg", "phi_rmse_deg", "theta_me_deg", "phi_me_deg")
ERROR = 0.3  #: relative spread of k, c, lambda, C_th and the guard's model error


def study_spec(trajectory: str, samples: int, perturbed: bool, seed: int = 12,
               controllers: Sequence[str] = CONTROLLERS) -> str:
    """The sweep spec (TOML text) of one trajectory, nominal or perturbed."""
    opts = ", ".join(f"{k} = {v:g}" for k, v in TRAJECTORY_OPTIONS[trajectory].items())
    ctrl = ", ".join(f'"{c}"' for c in controllers)
    kind = "perturbed" if perturbed else "nominal"
    text = f'''[study]
name = "robustness-{trajectory}-{kind}"
description = "controllers on {kind} twins of calibrated ({trajectory})"
seed = {seed}
samples = {samples if perturbed else 1}

[base]
model = "calibrated"
plant = "calibrated"
twin = true
trajectory = "{trajectory}"
trajectory_options = {{ {opts} }}
imu_noise_deg = 0.2
lead_in_s = 30
guard_model_error = {ERROR}

[grid]
controller = [{ctrl}]
wind_factor = [1.0, 1.5]
'''
    if perturbed:
        for name in ("k", "c", "lambda", "C_th"):
            text += (f'\n[errors.{name}]\ndist = "uniform"\nlow = {-ERROR}\n'
                     f"high = {ERROR}\n")
    return text


def run_study_set(out: Path, samples: int = 34, jobs: int = 2, seed: int = 12,
                  controllers: Sequence[str] = CONTROLLERS,
                  on_progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Run (or resume) the nominal and perturbed studies of the three trajectories.

    Results go to ``out/<name>.parquet``; returns ``{name: pyarrow.Table}``.
    """
    from tcawrist.sweep.cases import expand
    from tcawrist.sweep.execute import LocalPool, run_study
    from tcawrist.sweep.spec import load_spec
    from tcawrist.sweep.store import ResultStore, read_results

    out.mkdir(parents=True, exist_ok=True)
    studies = []
    for traj in TRAJECTORY_OPTIONS:
        for perturbed in (False, True):
            text = study_spec(traj, samples, perturbed, seed, controllers)
            name = f"robustness-{traj}-{'perturbed' if perturbed else 'nominal'}"
            spec_path = out / f"{name}.toml"
            if not spec_path.exists() or spec_path.read_text() != text:
                spec_path.write_text(text)
            spec = load_spec(spec_path)
            studies.append((spec.name, expand(spec)))
    total = sum(len(st.cases) for _, st in studies)
    done = 0
    tables = {}
    with LocalPool(jobs) as pool:
        for name, st in studies:
            path = out / f"{name}.parquet"
            ids = [c.id for c in st.cases]
            with ResultStore(path, st.metadata(out / f"{name}.toml")) as store:
                base = done

                def prog(d: int, n: int, base: int = base) -> None:
                    if on_progress is not None:
                        on_progress(base + d, total)

                run_study(st.cases, store, pool, progress=prog)
                store.compact(ids)
            done += len(ids)
            tables[name] = read_results(path)
    return tables


@dataclass(frozen=True)
class RobustnessSummary:
    """Distributions of the tracking errors per controller, nominal and perturbed.

    Attributes
    ----------
    stats
        ``{(controller, "nominal"|"perturbed", metric): (median, p90, worst)}`` (deg).
    wins
        ``{(controller, pid): fraction}`` of perturbed cases in which ``controller`` has a
        lower θ RMSE *and* a lower φ RMSE than ``pid`` on the same plant and condition.
    max_true_temperature_C
        Highest true TCA temperature over every case.
    t_max_violations
        Periods above T_max summed over every case.
    cases
        Closed-loop runs per controller (perturbed).
    worst
        Per controller, the perturbed case with the largest top-view RMSE:
        ``(case_id, study name, topview_rmse_deg)``.
    failed
        Cases that ended in an error.
    """

    stats: dict[tuple[str, str, str], tuple[float, float, float]]
    wins: dict[tuple[str, str], float]
    max_true_temperature_C: float
    t_max_violations: int
    cases: int
    worst: dict[str, tuple[str, str, float]]
    failed: int


def summarize(tables: dict[str, Any]) -> RobustnessSummary:
    """The summary of :func:`run_study_set`'s tables."""
    rows: list[dict[str, Any]] = []
    for name, t in tables.items():
        for r in t.to_pylist():
            r["_study"] = name
            r["_kind"] = "perturbed" if name.endswith("perturbed") else "nominal"
            rows.append(r)
    ok = [r for r in rows if not r.get("error")]
    ctrls = [c for c in CONTROLLERS if any(r["controller"] == c for r in ok)]
    stats = {}
    for c in ctrls:
        for kind in ("nominal", "perturbed"):
            sel = [r for r in ok if r["controller"] == c and r["_kind"] == kind]
            for m in METRICS:
                v = np.array([r[m] for r in sel], float)
                v = v[np.isfinite(v)]
                stats[(c, kind, m)] = ((float(np.median(v)), float(np.percentile(v, 90)),
                                        float(np.max(v))) if v.size else (math.nan,) * 3)

    pert = [r for r in ok if r["_kind"] == "perturbed"]
    by_case: dict[tuple, dict[str, dict[str, Any]]] = {}
    for r in pert:
        # one plant and condition: the same study, random sample and airflow
        by_case.setdefault((r["_study"], r.get("sample", 0), r.get("wind_factor")),
                           {})[r["controller"]] = r
    wins = {}
    for c in ctrls:
        for pid in ("pid-paper", "pid-tuned"):
            if pid not in ctrls or c == pid:
                continue
            pairs = [g for g in by_case.values() if c in g and pid in g]
            won = [g for g in pairs if g[c]["theta_rmse_deg"] < g[pid]["theta_rmse_deg"]
                   and g[c]["phi_rmse_deg"] < g[pid]["phi_rmse_deg"]]
            wins[(c, pid)] = len(won) / len(pairs) if pairs else math.nan
    worst = {}
    for c in ctrls:
        sel = [r for r in pert if r["controller"] == c]
        if sel:
            w = max(sel, key=lambda r: r["topview_rmse_deg"])
            worst[c] = (str(w["case_id"]), w["_study"], float(w["topview_rmse_deg"]))
    temps = [float(r["max_true_temperature_C"]) for r in ok]
    return RobustnessSummary(
        stats=stats, wins=wins, max_true_temperature_C=max(temps) if temps else math.nan,
        t_max_violations=int(sum(int(r["t_max_violations"]) for r in ok)),
        cases=len([r for r in pert if r["controller"] == (ctrls[0] if ctrls else "")]),
        worst=worst, failed=len(rows) - len(ok))


def format_tables(s: RobustnessSummary, spec_dir: str = "DIR") -> str:
    """Markdown: median / p90 / worst per controller, nominal vs perturbed; wins; worst
    cases with the command that re-runs each (``spec_dir``: where the specs were written)."""
    out = ["| controller | plants | " + " | ".join(
        f"{m.replace('_deg', '').replace('_', ' ')} (median / p90 / worst, °)"
        for m in METRICS) + " |", "|---|---|" + "---|" * len(METRICS)]
    for c in CONTROLLERS:
        for kind in ("nominal", "perturbed"):
            if (c, kind, METRICS[0]) not in s.stats:
                continue
            cells = [" / ".join(f"{v:.2f}" for v in s.stats[(c, kind, m)]) for m in METRICS]
            out.append(f"| {c} | {kind} | " + " | ".join(cells) + " |")
    out.append("")
    out.append("| controller | beats pid-paper (θ and φ RMSE) | beats pid-tuned |")
    out.append("|---|---|---|")
    for c in CONTROLLERS:
        a, b = s.wins.get((c, "pid-paper")), s.wins.get((c, "pid-tuned"))
        if a is None and b is None:
            continue
        fa = "–" if a is None else f"{100 * a:.0f} %"
        fb = "–" if b is None else f"{100 * b:.0f} %"
        out.append(f"| {c} | {fa} | {fb} |")
    out.append("")
    out.append(f"Highest true TCA temperature over all cases: {s.max_true_temperature_C:.1f} °C "
               f"({s.t_max_violations} periods above T_max); {s.failed} failed case(s).")
    out.append("")
    out.append("| controller | worst perturbed case (top-view RMSE) | re-run it |")
    out.append("|---|---|---|")
    for c, (cid, study, v) in s.worst.items():
        traj = study.split("-")[1]
        out.append(f"| {c} | {v:.2f}° ({traj}) | `tcawrist sweep {spec_dir}/{study}.toml "
                   f"--case {cid}` |")
    return "\n".join(out)
