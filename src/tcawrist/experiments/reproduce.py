"""`tcawrist reproduce`: every experiment of the paper on the digital twin.

:func:`plan` lists the tasks (:mod:`tcawrist.experiments.tasks`, one frozen class per
experiment); a task runner runs them and :class:`ReproductionResults` collects the typed
results, from which :mod:`tcawrist.experiments.report` formats the tables and
:meth:`ReproductionResults.to_json` the contents of ``results.json``. Results are
deterministic: every plant is seeded, the integrators are fixed-step and the NMPC's time
budget in simulation is its iteration cap, not the wall clock.

The default runner, :func:`run_serial`, runs the tasks one after the other in this
process. The command line runs them through the sweep executor
(:class:`tcawrist.sweep.execute.LocalPool`, ``--jobs`` workers), with
:func:`task_runner` as the worker's entry point; the executor sits a layer above this
package, so it is handed in rather than imported here.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from tcawrist.experiments.fans import FAN_TASK_TYPES, FanSection, plan_fans
from tcawrist.experiments.scenario import ControllerKind
from tcawrist.experiments.tasks import (
    AuditResult,
    AuditTask,
    BandwidthKey,
    BandwidthResult,
    BandwidthTask,
    ImpliesResult,
    ImpliesTask,
    Task,
    TaskResult,
    TrackKey,
    TrackResult,
    TrackTask,
    ValidationResult,
    ValidationTask,
    WorkspaceResult,
    WorkspaceTask,
)
from tcawrist.experiments.tracking import SizeFamily

__all__ = ["MAIN_PRESET", "MINI_PRESET", "AUDIT_PRESETS", "TRAJECTORIES", "MINI_PERIODS_S",
           "plan", "run_task", "task_runner", "run_serial", "RunInfo", "ReproductionResults",
           "reproduce", "TaskRunner", "OnDone", "RESULTS_FORMAT"]

#: preset used where the paper's behaviour is the point (the printed one cannot, see audit)
MAIN_PRESET = "calibrated"
#: the mini wrist's preset (scaled from MAIN_PRESET)
MINI_PRESET = "mini"
#: presets whose audit and plausibility the report shows, in column order
AUDIT_PRESETS = ("paper", MAIN_PRESET, "plausible", MINI_PRESET)
#: the paper's row order of the tracking tables
TRAJECTORIES = ("circle", "star", "square")
#: the mini wrist's periods (s): the star is slower than the full wrist's 90 s
MINI_PERIODS_S = {"circle": 60.0, "square": 60.0, "star": 120.0}
#: version of the layout of results.json (docs/reproduction.md, "results.json")
RESULTS_FORMAT = 2

NMPC, PID, NMPC_EKF = (ControllerKind.NMPC_PAPER, ControllerKind.PID_PAPER,
                       ControllerKind.NMPC_EKF)

#: ``on_done(task, result, done, total)``: called once per finished task
OnDone = Callable[[Task, TaskResult, int, int], None]
#: ``runner(tasks, out, on_done) -> results`` in the order of ``tasks``
TaskRunner = Callable[[Sequence[Task], Path | None, OnDone | None], list[TaskResult]]


def plan(quick: bool = False) -> tuple[Task, ...]:
    """All tasks of a reproduction run, longest first (so that workers finish together).

    ``quick``: the 50 g load left out, half a cycle per tracking run, one EXP period and a
    coarser bandwidth bracket (25 % instead of 5 %); every table is still filled. The
    section "Beyond the paper: active cooling" (:func:`tcawrist.experiments.fans.plan_fans`)
    follows the bandwidth searches; with ``quick`` it is small (the NMPC's bandwidth, the
    circle at two speeds).
    """
    from tcawrist.experiments.common import fitted_sine_peak

    loads = (0.0, 150.0) if quick else (0.0, 50.0, 150.0)
    cycles = 0.5 if quick else 1.0
    tasks: list[Task] = []
    # the mini's search always uses the coarse bracket (the paper prints one digit)
    for preset, rel in ((MAIN_PRESET, 0.25 if quick else 0.05), (MINI_PRESET, 0.25)):
        for ctrl in (NMPC, PID):
            tasks.append(BandwidthTask(BandwidthKey(preset, ctrl), rel_tol=rel))
    tasks += plan_fans(MAIN_PRESET, quick)
    tasks += [AuditTask(p) for p in AUDIT_PRESETS]
    tasks.append(WorkspaceTask(MAIN_PRESET))
    tasks.append(ValidationTask(MAIN_PRESET, fitted_sine_peak("calibrated_fit.json"), quick))
    tasks += [ImpliesTask(p) for p in AUDIT_PRESETS]
    for air in (False, True):
        for load in loads:
            for traj in ("circle", "square", "star"):
                for ctrl in (NMPC, PID):
                    tasks.append(TrackTask(TrackKey(MAIN_PRESET, ctrl, traj, load, air),
                                           SizeFamily.CALIBRATED, cycles=cycles))
                if air:  # beyond the paper: the NMPC with the EKF temperature estimate
                    tasks.append(TrackTask(TrackKey(MAIN_PRESET, NMPC_EKF, traj, load, air),
                                           SizeFamily.CALIBRATED, cycles=cycles))
    for ctrl in (NMPC, PID):
        for traj, period in MINI_PERIODS_S.items():
            tasks.append(TrackTask(TrackKey(MINI_PRESET, ctrl, traj), SizeFamily.CALIBRATED,
                                   period_s=period, cycles=cycles))
    return tuple(tasks)


def run_task(task: Task, out: Path | None = None) -> TaskResult:
    """Run one task (its logs go under ``out/logs``)."""
    return task.run(out)


def task_runner(payload: tuple[Task, str | None]) -> dict[str, TaskResult]:
    """Entry point of a sweep worker: ``payload = (task, out folder or None)``.

    Returns ``{"result": <typed result>}`` (the executor's rows are mappings).
    """
    task, out = payload
    return {"result": run_task(task, None if out is None else Path(out))}


def run_serial(tasks: Sequence[Task], out: Path | None = None,
               on_done: OnDone | None = None) -> list[TaskResult]:
    """Run the tasks one after the other in this process."""
    results = []
    for i, t in enumerate(tasks):
        results.append(run_task(t, out))
        if on_done is not None:
            on_done(t, results[-1], i + 1, len(tasks))
    return results


# ----------------------------------------------------------------------- results
@dataclass(frozen=True)
class RunInfo:
    """Facts of one run: mode, workers, wall time (s) and each task's wall time (s)."""

    quick: bool
    jobs: int
    wall_s: float
    seed: int = 0
    task_wall_s: Mapping[str, float] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class ReproductionResults:
    """Every typed result of a reproduction run.

    Attributes
    ----------
    audits, implies
        By preset (:data:`AUDIT_PRESETS`).
    validation, workspace
        EXP#1-#4 and the workspace runs (main preset).
    bandwidth
        By :class:`~tcawrist.experiments.tasks.BandwidthKey`.
    tracking
        By :class:`~tcawrist.experiments.tasks.TrackKey` (main preset and mini).
    run
        Run facts.
    main_preset, mini_preset
        Which preset the behaviour tables and the mini table use.
    fans
        The section "Beyond the paper: active cooling" (None when it was not run); its
        numbers go to ``fans.json``, not ``results.json``.
    """

    audits: Mapping[str, AuditResult]
    implies: Mapping[str, ImpliesResult]
    validation: ValidationResult | None
    workspace: WorkspaceResult | None
    bandwidth: Mapping[BandwidthKey, BandwidthResult]
    tracking: Mapping[TrackKey, TrackResult]
    run: RunInfo
    main_preset: str = MAIN_PRESET
    mini_preset: str = MINI_PRESET
    fans: FanSection | None = None

    @classmethod
    def collect(cls, tasks: Sequence[Task], results: Iterable[TaskResult], run: RunInfo,
                main_preset: str = MAIN_PRESET, mini_preset: str = MINI_PRESET
                ) -> ReproductionResults:
        """Sort the results of ``tasks`` (same order) by kind and key."""
        audits: dict[str, AuditResult] = {}
        implies: dict[str, ImpliesResult] = {}
        bandwidth: dict[BandwidthKey, BandwidthResult] = {}
        tracking: dict[TrackKey, TrackResult] = {}
        validation = workspace = None
        walls = {}
        fan_results = []
        for t, r in zip(tasks, results, strict=True):
            walls[t.name] = float(r.wall_s)
            if isinstance(t, FAN_TASK_TYPES):
                fan_results.append(r)
            elif isinstance(r, AuditResult):
                audits[r.preset] = r
            elif isinstance(r, ImpliesResult):
                implies[r.preset] = r
            elif isinstance(r, ValidationResult):
                validation = r
            elif isinstance(r, WorkspaceResult):
                workspace = r
            elif isinstance(r, BandwidthResult):
                bandwidth[r.key] = r
            elif isinstance(r, TrackResult):
                tracking[r.key] = r
            else:
                raise TypeError(f"{t.name}: unexpected result {type(r).__name__}")
        run = RunInfo(run.quick, run.jobs, run.wall_s, run.seed, walls)
        fans = (FanSection.collect(main_preset, fan_results, run.quick) if fan_results
                else None)
        return cls(audits, implies, validation, workspace, bandwidth, tracking, run,
                   main_preset, mini_preset, fans)

    def track(self, preset: str, controller: ControllerKind, trajectory: str,
              load_g: float = 0.0, airflow: bool = False) -> TrackResult | None:
        """The tracking run of that key, or None if it was not run."""
        return self.tracking.get(TrackKey(preset, controller, trajectory, load_g, airflow))

    def loads_g(self, preset: str) -> tuple[float, ...]:
        """Payloads run on ``preset`` (g), ascending."""
        return tuple(sorted({k.load_g for k in self.tracking if k.preset == preset}))

    def to_json(self) -> dict[str, Any]:
        """The contents of ``results.json`` (docs/reproduction.md documents the layout).

        Every number has a provenance tag in ``"provenance"``
        (:func:`tcawrist.experiments.provenance.tag_results`).
        """
        from tcawrist.experiments.provenance import tag_results
        from tcawrist.experiments.report import improvement_rows, mini_improvements

        out: dict[str, Any] = {"format": RESULTS_FORMAT, "wall_time_s": self.run.wall_s,
                               "quick": self.run.quick, "jobs": self.run.jobs,
                               "seed": self.run.seed,
                               "presets": {"main": self.main_preset, "mini": self.mini_preset}}
        for preset, a in self.audits.items():
            out[f"audit_{preset}"] = a.report.as_dict()
        out["plausibility"] = {p: {**r.report.as_dict(), "reach_phi90_deg": r.reach_phi90_deg,
                                   "circle20_limit_Hz": r.circle20_limit_Hz,
                                   "plate_radius_m": r.plate_radius_m}
                               for p, r in self.implies.items()}
        if self.validation is not None:
            out["validation"] = {"rows": [asdict(r) for r in self.validation.rows],
                                 "pct": asdict(self.validation.percent),
                                 "sine_peak_W": self.validation.sine_peak_W}
        if self.workspace is not None:
            ws = {k: {**d.metrics, "T_max": d.max_temperature_C, **d.counts()}
                  for k, d in self.workspace.runs.items()}
            ws["stop"] = asdict(self.workspace.stop)
            out["workspace"] = ws
        for key, b in sorted(self.bandwidth.items()):
            out[f"bandwidth_{key.slug}"] = b.frequency_Hz
        out["bandwidth_runs"] = {
            key.slug: {"trials": [[t.frequency_Hz, t.max_error_deg, t.ok, t.fallbacks,
                                   t.guard_clips] for t in b.trials],
                       "fallbacks": b.fallbacks, "guard_clips": b.guard_clips}
            for key, b in sorted(self.bandwidth.items())}
        for row in improvement_rows(self):
            out[row.json_key] = list(row.values)
        tracking: dict[str, dict[str, Any]] = {}
        for key, r in self.tracking.items():
            d = r.data
            tracking.setdefault(key.preset, {})[key.slug] = {
                "key": key.as_dict(), "metrics": dict(d.metrics), "T_max": d.max_temperature_C,
                "u_max": d.max_power_W, **d.counts()}
        out["tracking"] = tracking
        mini = mini_improvements(self)
        mbw = self.bandwidth.get(BandwidthKey(self.mini_preset, NMPC))
        ma = self.audits.get(self.mini_preset)
        out["mini"] = {"improvement_theta_rmse": mini[0], "improvement_phi_rmse": mini[1],
                       "bandwidth_Hz": None if mbw is None else mbw.frequency_Hz,
                       "reach_deg": None if ma is None else ma.report.reach_full_circle_deg}
        out["provenance"] = tag_results(out)
        out["task_wall_s"] = dict(self.run.task_wall_s)
        return out


def reproduce(out: Path | None, quick: bool = False, jobs: int = 1,
              run_tasks: TaskRunner = run_serial, on_done: OnDone | None = None
              ) -> ReproductionResults:
    """Run every task of :func:`plan` and collect the typed results.

    Parameters
    ----------
    out
        Output folder (logs go to ``out/logs``); None: no logs.
    quick
        The shorter plan.
    jobs
        Worker count, recorded in the results (the runner decides how many run).
    run_tasks
        Task runner (default :func:`run_serial`; the CLI passes one on the sweep executor).
    on_done
        Called once per finished task.
    """
    if out is not None:
        (out / "logs").mkdir(parents=True, exist_ok=True)
    tasks = plan(quick)
    t0 = time.perf_counter()
    results = run_tasks(tasks, out, on_done)
    return ReproductionResults.collect(tasks, results,
                                       RunInfo(quick, jobs, time.perf_counter() - t0))
