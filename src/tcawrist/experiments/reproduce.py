"""`tcawrist reproduce`: every experiment of the paper on the digital twin, in parallel.

Tasks are small picklable descriptions run in a process pool; each returns plain data
(numbers and arrays) that :mod:`tcawrist.experiments.report` turns into tables and figures.
Results are deterministic: every plant is seeded and the integrators are fixed-step.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tcawrist import params as tp

__all__ = ["Task", "plan", "run_task", "reproduce"]

#: preset used where the paper's behaviour is the point (the printed one cannot, see audit)
MAIN_PRESET = "calibrated"


@dataclass(frozen=True)
class Task:
    """One unit of work."""

    kind: str
    key: str
    args: dict[str, Any] = field(default_factory=dict)


def plan(quick: bool = False) -> list[Task]:
    """All tasks of a reproduction run."""
    from tcawrist.experiments.tracking import Case, matrix_cases

    tasks = [Task("audit", f"audit-{p}", {"preset": p}) for p in ("paper", MAIN_PRESET, "mini")]
    tasks.append(Task("validation", "validation", {"preset": MAIN_PRESET, "quick": quick,
                                                   "fit_record": "calibrated_fit.json"}))
    tasks.append(Task("workspace", "workspace", {"preset": MAIN_PRESET}))
    for ctrl in ("nmpc", "pid"):
        tasks.append(Task("bandwidth", f"bandwidth-{ctrl}",
                          {"preset": MAIN_PRESET, "controller": ctrl, "quick": quick}))
    loads = (0.0, 150.0) if quick else (0.0, 50.0, 150.0)
    cycles = 0.5 if quick else 1.0
    for case in matrix_cases(loads_g=loads):
        tasks.append(Task("track", case.key, {"preset": MAIN_PRESET, "case": case,
                                              "cycles": cycles, "family": "calibrated"}))
    # beyond the paper: the NMPC with the EKF temperature estimate, in airflow
    for case in matrix_cases(controllers=("nmpc-ekf",), loads_g=loads):
        if case.airflow:
            tasks.append(Task("track", case.key, {"preset": MAIN_PRESET, "case": case,
                                                  "cycles": cycles, "family": "calibrated"}))
    for ctrl in ("nmpc", "pid"):
        for traj, period in (("circle", 60.0), ("square", 60.0), ("star", 120.0)):
            tasks.append(Task("track", f"mini-{ctrl}-{traj}",
                              {"preset": "mini", "case": Case(ctrl, traj, period_s=period),
                               "cycles": cycles, "family": "calibrated"}))
        tasks.append(Task("bandwidth", f"mini-bandwidth-{ctrl}",
                          {"preset": "mini", "controller": ctrl, "quick": True}))
    return tasks


def _decimate(a: np.ndarray, n: int = 1200) -> list:
    step = max(1, len(a) // n)
    return np.asarray(a)[::step].tolist()


def _closed_loop_data(res: Any) -> dict[str, Any]:
    t0 = res.meta.get("metrics_from_s", 0.0)
    k = res.t >= t0 - 1e-9  # the trajectory itself, after the lead-in
    pose, ref = res.pose[k], res.reference[k]
    return {"t": _decimate(res.t[k] - t0), "theta": _decimate(pose[:, 0]),
            "phi": _decimate(pose[:, 1]),
            "ref_theta": _decimate(ref[:, 0]), "ref_phi": _decimate(ref[:, 1]),
            "T_max": float(np.max(res.x[:, 4:7])), "u_max": float(np.max(res.u)),
            "metrics": res.metrics_from(t0).to_dict(), "lead_in_s": t0,
            "events": len(res.events), "fallbacks": res.fallbacks,
            "guard_clips": res.guard_clips,
            "not_ok_steps": int(sum(1 for s in res.status if s.value not in ("ok", "open_loop"))),
            "solve_ms_median": float(np.median(res.solve_time_s) * 1e3)}


def run_task(task: Task, out: Path | None = None) -> dict[str, Any]:
    """Run one task; returns JSON-ready data (and writes its log under ``out/logs``)."""
    t0 = time.perf_counter()
    a = task.args
    data: dict[str, Any] = {"kind": task.kind, "key": task.key}
    if task.kind == "audit":
        from tcawrist.analysis.audit import audit

        data["audit"] = audit(tp.load(a["preset"])).as_dict()
    elif task.kind == "validation":
        from tcawrist.experiments.common import fitted_sine_peak
        from tcawrist.experiments.validation import run_validation

        rows, runs = run_validation(tp.load(a["preset"]), quick=a["quick"],
                                    sine_peak_W=fitted_sine_peak(a["fit_record"]))
        data["rows"] = [r.__dict__ for r in rows]
        data["runs"] = {k: {"t": _decimate(m.t), "theta_meas": _decimate(m.theta),
                            "theta_pred": _decimate(p.theta), "phi_meas": _decimate(m.phi),
                            "phi_pred": _decimate(p.phi), "t_u": _decimate(m.t, 240),
                            "u": np.asarray(m.u)[::max(1, len(m.u) // 240)].tolist()}
                        for k, (m, p) in runs.items()}
        if out is not None:
            for k, (m, _) in runs.items():
                m.save(out / "logs" / f"validation-{k.replace('#', '')}.csv")
    elif task.kind == "workspace":
        from tcawrist.experiments.tracking import workspace_runs

        runs = workspace_runs(tp.load(a["preset"]))
        data["runs"] = {k: _closed_loop_data(r) for k, r in runs.items()}
        if out is not None:
            for k, r in runs.items():
                r.save(out / "logs" / f"workspace-{k}.csv")
    elif task.kind == "bandwidth":
        from tcawrist.experiments.tracking import bandwidth_search

        f, trials = bandwidth_search(tp.load(a["preset"]), a["controller"],
                                     rel_tol=0.25 if a["quick"] else 0.05)
        data["frequency_Hz"], data["trials"] = f, trials
    elif task.kind == "track":
        from tcawrist.experiments.tracking import run_case

        res = run_case(tp.load(a["preset"]), a["case"], a["family"], cycles=a["cycles"])
        data.update(_closed_loop_data(res))
        data["case"] = a["case"].__dict__
        if out is not None:
            res.save(out / "logs" / f"track-{task.key}.csv")
    else:
        raise ValueError(f"unknown task kind {task.kind!r}")
    data["wall_s"] = time.perf_counter() - t0
    return data


def reproduce(out: Path, quick: bool = False, jobs: int = 1,
              on_done: Callable[[Task, dict], None] | None = None) -> dict[str, dict]:
    """Run every task (in ``jobs`` processes) and return ``{task key: data}``."""
    (out / "logs").mkdir(parents=True, exist_ok=True)
    tasks = plan(quick)
    results: dict[str, dict] = {}
    if jobs <= 1:
        for t in tasks:
            results[t.key] = run_task(t, out)
            if on_done:
                on_done(t, results[t.key])
        return results
    # warm the compiled-model cache once, so that workers do not all compile at the start
    from tcawrist.model import WristModel

    WristModel(tp.load("paper"))
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        futs = {pool.submit(run_task, t, out): t for t in tasks}
        for fut in as_completed(futs):
            t = futs[fut]
            results[t.key] = fut.result()
            if on_done:
                on_done(t, results[t.key])
    return {t.key: results[t.key] for t in tasks}
