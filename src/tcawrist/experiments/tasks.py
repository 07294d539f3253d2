"""The reproduction's tasks: one frozen task class per experiment, each with ``run()``.

A task is a small picklable value (preset names, enums and numbers; no compiled object), so
that it can travel to a worker process, which builds its models from its own cache. Its
``run(out)`` returns a frozen, typed result record and writes the task's logs under
``out/logs`` when ``out`` is given. Results are identified by key values
(:class:`TrackKey`, :class:`BandwidthKey`), never by formatted strings; the strings of
``results.json`` and of the log names are derived from the keys in one place
(:attr:`TrackKey.slug`, :attr:`BandwidthKey.slug`) and never parsed back.

=====================  ==========================================  =======================
task                   what                                        result
=====================  ==========================================  =======================
:class:`AuditTask`     :func:`tcawrist.analysis.audit.audit`       :class:`AuditResult`
:class:`ImpliesTask`   what a preset implies about its TCAs        :class:`ImpliesResult`
:class:`ValidationTask`  EXP#1-#4 open loop, model vs twin         :class:`ValidationResult`
:class:`WorkspaceTask`  steps to 50° and the phi sweep, reach set  :class:`WorkspaceResult`
:class:`BandwidthTask`  closed-loop 15° circle bandwidth search     :class:`BandwidthResult`
:class:`TrackTask`     one tracking run (matrix and mini wrist)    :class:`TrackResult`
=====================  ==========================================  =======================

Every closed-loop result carries the loop's controller fallbacks and guard clips.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tcawrist.experiments.scenario import ControllerKind
from tcawrist.experiments.tracking import CASE_CONTROLLERS, SizeFamily

__all__ = [
    "CONTROLLER_LABELS", "controller_label", "TrackKey", "BandwidthKey", "ClosedLoopData",
    "AuditTask", "AuditResult", "ImpliesTask", "ImpliesResult", "ValidationTask",
    "ValidationResult", "WorkspaceTask", "WorkspaceResult", "WorkspaceStop", "BandwidthTask",
    "BandwidthResult", "TrackTask", "TrackResult", "Task", "TaskResult",
]

#: The reproduction's label of each controller kind (the paper's names: "nmpc" is the
#: paper's NMPC with its open-loop temperature estimate).
CONTROLLER_LABELS: dict[ControllerKind, str] = {v: k for k, v in CASE_CONTROLLERS.items()}


def controller_label(kind: ControllerKind) -> str:
    """The reproduction's label of a controller kind (``nmpc``, ``pid``, ``nmpc-ekf``)."""
    return CONTROLLER_LABELS[kind]


# ----------------------------------------------------------------------- keys
@dataclass(frozen=True, order=True)
class TrackKey:
    """Identity of one tracking run.

    Attributes
    ----------
    preset
        Parameter set of the controller's model (the plant is its twin).
    controller
        Controller kind.
    trajectory
        ``circle``, ``square`` or ``star``.
    load_g
        Payload (g).
    airflow
        Airflow on the plant (the controller is not told).
    """

    preset: str
    controller: ControllerKind
    trajectory: str
    load_g: float = 0.0
    airflow: bool = False

    @property
    def slug(self) -> str:
        """Name of the run inside its preset (``results.json``, logs): derived, never parsed."""
        air = "air" if self.airflow else "still"
        return f"{controller_label(self.controller)}-{self.trajectory}-{self.load_g:g}g-{air}"

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready fields."""
        return {"preset": self.preset, "controller": controller_label(self.controller),
                "controller_kind": self.controller.value, "trajectory": self.trajectory,
                "load_g": self.load_g, "airflow": self.airflow}


@dataclass(frozen=True, order=True)
class BandwidthKey:
    """Identity of one bandwidth search: preset and controller."""

    preset: str
    controller: ControllerKind

    @property
    def slug(self) -> str:
        """``<preset>_<label>`` (``results.json``: ``bandwidth_<slug>``)."""
        return f"{self.preset}_{controller_label(self.controller)}"


# ----------------------------------------------------------------------- closed-loop data
def _decimate(a: Any, n: int = 1200) -> np.ndarray:
    a = np.asarray(a, float)
    return a[::max(1, len(a) // n)].copy()


@dataclass(frozen=True, eq=False)
class ClosedLoopData:
    """What the report needs of one closed-loop run (degrees, °C, W; series in rad).

    Series cover the trajectory only (after the lead-in), decimated to about 1200 samples,
    with ``t`` from the trajectory's start.

    Attributes
    ----------
    t, theta, phi, ref_theta, ref_phi
        Time (s), achieved (true) pose and reference (rad).
    metrics
        Tracking metrics after the lead-in (:meth:`TrackingMetrics.to_dict`, degrees).
    max_temperature_C
        Largest true TCA temperature of the whole run (°C).
    max_power_W
        Largest applied power (W).
    lead_in_s
        Hold before the trajectory (s).
    events, fallbacks, guard_clips, not_ok_steps
        Controller failures, controller fallbacks, channel-periods the thermal guard
        reduced, and periods whose status was neither ``ok`` nor ``open_loop``.
    solve_ms_median
        Median solve time (ms; machine-dependent).
    """

    t: np.ndarray
    theta: np.ndarray
    phi: np.ndarray
    ref_theta: np.ndarray
    ref_phi: np.ndarray
    metrics: Mapping[str, float]
    max_temperature_C: float
    max_power_W: float
    lead_in_s: float
    events: int
    fallbacks: int
    guard_clips: int
    not_ok_steps: int
    solve_ms_median: float

    @classmethod
    def of(cls, res: Any) -> ClosedLoopData:
        """From a :class:`~tcawrist.control.loop.ClosedLoopResult`."""
        t0 = float(res.meta.get("metrics_from_s", 0.0))
        k = res.t >= t0 - 1e-9
        pose, ref = res.pose[k], res.reference[k]
        n_ch = res.u.shape[1]
        return cls(
            t=_decimate(res.t[k] - t0), theta=_decimate(pose[:, 0]), phi=_decimate(pose[:, 1]),
            ref_theta=_decimate(ref[:, 0]), ref_phi=_decimate(ref[:, 1]),
            metrics=res.metrics_from(t0).to_dict(),
            max_temperature_C=float(np.max(res.x[:, 4:4 + n_ch])),
            max_power_W=float(np.max(res.u)), lead_in_s=t0, events=len(res.events),
            fallbacks=int(res.fallbacks), guard_clips=int(res.guard_clips),
            not_ok_steps=int(sum(1 for s in res.status
                                 if s.value not in ("ok", "open_loop"))),
            solve_ms_median=float(np.median(res.solve_time_s) * 1e3))

    def counts(self) -> dict[str, int]:
        """The loop's counters (``results.json``)."""
        return {"events": self.events, "fallbacks": self.fallbacks,
                "guard_clips": self.guard_clips, "not_ok_steps": self.not_ok_steps}


# ----------------------------------------------------------------------- audit
@dataclass(frozen=True)
class AuditResult:
    """The audit of one preset (:class:`~tcawrist.analysis.audit.AuditReport`)."""

    preset: str
    report: Any
    wall_s: float = field(default=0.0, compare=False)


@dataclass(frozen=True)
class AuditTask:
    """:func:`tcawrist.analysis.audit.audit` of a preset."""

    preset: str

    @property
    def name(self) -> str:
        """Task name (progress, timing)."""
        return f"audit-{self.preset}"

    def run(self, out: Path | None = None) -> AuditResult:
        """Run the audit (no log)."""
        from tcawrist import params as tp
        from tcawrist.analysis.audit import audit

        t0 = time.perf_counter()
        rep = audit(tp.load(self.preset))
        return AuditResult(self.preset, rep, time.perf_counter() - t0)


# ----------------------------------------------------------------------- plausibility
@dataclass(frozen=True)
class ImpliesResult:
    """What a preset implies about its TCAs, and two numbers the claims table needs.

    Attributes
    ----------
    preset
        Parameter set.
    report
        :class:`~tcawrist.analysis.plausibility.Plausibility`.
    reach_phi90_deg
        Static reach at ``phi = 90°``, the direction of the paper's workspace steps (°).
    circle20_limit_Hz
        Exact-tracking frequency limit of the 20° circle of the tracking matrix (Hz).
    plate_radius_m
        Radius of the TCA attachment circle (m).
    """

    preset: str
    report: Any
    reach_phi90_deg: float
    circle20_limit_Hz: float
    plate_radius_m: float
    wall_s: float = field(default=0.0, compare=False)


@dataclass(frozen=True)
class ImpliesTask:
    """:func:`tcawrist.analysis.plausibility.plausibility` of a preset, plus its reach at
    ``phi = 90°`` and the 20° circle's exact-tracking limit (audit LPs)."""

    preset: str

    @property
    def name(self) -> str:
        """Task name."""
        return f"implies-{self.preset}"

    def run(self, out: Path | None = None) -> ImpliesResult:
        """Run the linear programmes (no log)."""
        from tcawrist import params as tp
        from tcawrist.analysis.audit import circle_frequency_limit
        from tcawrist.analysis.plausibility import plausibility
        from tcawrist.analysis.reach import reach_boundary
        from tcawrist.model import WristModel

        t0 = time.perf_counter()
        p = tp.load(self.preset)
        model = WristModel(p)
        rep = plausibility(p)
        r90 = float(reach_boundary(model, np.array([math.pi / 2]))[0])
        f20 = circle_frequency_limit(model, math.radians(20.0))
        return ImpliesResult(self.preset, rep, math.degrees(r90), float(f20),
                             p.geometry.plate_radius_m, time.perf_counter() - t0)


# ----------------------------------------------------------------------- validation
@dataclass(frozen=True, eq=False)
class ValidationSeries:
    """One experiment's measured (twin) and predicted (model) series, decimated (rad, W)."""

    t: np.ndarray
    theta_meas: np.ndarray
    theta_pred: np.ndarray
    phi_meas: np.ndarray
    phi_pred: np.ndarray
    t_u: np.ndarray
    u: np.ndarray


@dataclass(frozen=True, eq=False)
class ValidationResult:
    """EXP#1-#4: one :class:`~tcawrist.experiments.validation.ValidationRow` each, the
    "% Error" row (:class:`~tcawrist.experiments.validation.ValidationPercent`) and the
    series of the figure."""

    preset: str
    rows: tuple[Any, ...]
    percent: Any
    series: Mapping[str, ValidationSeries]
    sine_peak_W: float
    wall_s: float = 0.0


@dataclass(frozen=True)
class ValidationTask:
    """EXP#1-#4 on a preset with sines of peak ``sine_peak_W`` (W).

    The peak is an explicit field: the reproduction passes the one fitted with
    `calibrated` (:func:`~tcawrist.experiments.common.fitted_sine_peak`).
    """

    preset: str
    sine_peak_W: float
    quick: bool = False

    @property
    def name(self) -> str:
        """Task name."""
        return f"validation-{self.preset}"

    def run(self, out: Path | None = None) -> ValidationResult:
        """Run the open-loop experiments; logs ``validation-EXPn.csv``."""
        from tcawrist import params as tp
        from tcawrist.experiments.validation import percent_row, run_validation

        t0 = time.perf_counter()
        rows, runs = run_validation(tp.load(self.preset), quick=self.quick,
                                    sine_peak_W=self.sine_peak_W)
        series = {k: ValidationSeries(
            t=_decimate(m.t), theta_meas=_decimate(m.theta), theta_pred=_decimate(p.theta),
            phi_meas=_decimate(m.phi), phi_pred=_decimate(p.phi), t_u=_decimate(m.t, 240),
            u=np.asarray(m.u)[::max(1, len(m.u) // 240)].copy()) for k, (m, p) in runs.items()}
        if out is not None:
            for k, (m, _) in runs.items():
                m.save(out / "logs" / f"validation-{k.replace('#', '')}.csv")
        return ValidationResult(self.preset, tuple(rows), percent_row(rows), series,
                                self.sine_peak_W, time.perf_counter() - t0)


# ----------------------------------------------------------------------- workspace
@dataclass(frozen=True)
class WorkspaceStop:
    """Where the steps to 50° stop, and why (degrees, °C).

    Attributes
    ----------
    theta_reached_deg
        Largest bend the steps run reached (true pose).
    at_s
        Time of it (s from the run's start).
    true_temperature_C
        True temperature of the hottest TCA then (the twin).
    estimate_temperature_C
        The guard's estimate of that TCA then (the nominal open-loop thermal model on the
        applied powers, which is also the paper's NMPC's estimate).
    t_max_C
        The temperature limit.
    reach_deg
        Static reach (LP) of the nominal preset at ``phi = 90°`` at the real ``T_max``.
    reach_twin_at_true_temperature_deg
        The same LP for the twin (the plant) with ``T_max`` set to the true temperature
        reached: the most the heated TCA can hold at that temperature, the others at
        ambient.
    static_theta_twin_deg
        The twin's static bend at the three true temperatures of that instant (the other
        two TCAs are a few kelvin above ambient and pull back).
    """

    theta_reached_deg: float
    at_s: float
    true_temperature_C: float
    estimate_temperature_C: float
    t_max_C: float
    reach_deg: float
    reach_twin_at_true_temperature_deg: float
    static_theta_twin_deg: float


@dataclass(frozen=True, eq=False)
class WorkspaceResult:
    """Figs. "workspace"/"workspace2": the two runs, the reachable set and the steps' stop.

    ``boundary_deg`` is the LP reach boundary of the nominal preset in the top view
    (:func:`tcawrist.analysis.reach.reachable`), shape (m, 2), degrees.
    """

    preset: str
    controller: ControllerKind
    runs: Mapping[str, ClosedLoopData]
    boundary_deg: np.ndarray
    stop: WorkspaceStop
    wall_s: float = 0.0


@dataclass(frozen=True)
class WorkspaceTask:
    """The steps 0-50° at ``phi = 90°`` and the phi sweep at 50°, on a preset."""

    preset: str
    controller: ControllerKind = ControllerKind.NMPC_PAPER

    @property
    def name(self) -> str:
        """Task name."""
        return f"workspace-{self.preset}"

    def run(self, out: Path | None = None) -> WorkspaceResult:
        """Run both closed loops and the reach LPs; logs ``workspace-{steps,sweep}.csv``."""
        from tcawrist import params as tp
        from tcawrist.analysis.reach import reach_boundary, reachable
        from tcawrist.experiments.scenario import twin_of
        from tcawrist.experiments.tracking import workspace_runs
        from tcawrist.model import WristModel
        from tcawrist.model.statics import static_pose

        t0 = time.perf_counter()
        p = tp.load(self.preset)
        runs = workspace_runs(p, controller_label(self.controller))
        if out is not None:
            for k, r in runs.items():
                r.save(out / "logs" / f"workspace-{k}.csv")
        st = runs["steps"]
        n_ch = st.u.shape[1]
        i = int(np.argmax(st.pose[:, 0]))
        hot = int(np.argmax(st.x[i, 4:4 + n_ch]))
        t_true = float(st.x[i, 4 + hot])
        t_max = p.supply.max_temperature_C
        at90 = np.array([math.pi / 2])
        twin = twin_of(p)
        r_true = reach_boundary(
            WristModel(twin.replace(supply={"max_temperature_C": t_true})), at90)[0]
        tilt = static_pose(WristModel(twin), st.x[i, 4:4 + n_ch])
        stop = WorkspaceStop(
            theta_reached_deg=math.degrees(float(st.pose[i, 0])), at_s=float(st.t[i]),
            true_temperature_C=t_true,
            estimate_temperature_C=float(st.temperature_estimate[i, hot]), t_max_C=t_max,
            reach_deg=math.degrees(float(reach_boundary(WristModel(p), at90)[0])),
            reach_twin_at_true_temperature_deg=math.degrees(float(r_true)),
            static_theta_twin_deg=math.degrees(2 * math.asin(min(1.0, float(
                np.hypot(*np.asarray(tilt, float)[:2]))))))
        boundary = np.degrees(reachable(p, {}).boundary)
        return WorkspaceResult(self.preset, self.controller,
                               {k: ClosedLoopData.of(r) for k, r in runs.items()}, boundary,
                               stop, time.perf_counter() - t0)


# ----------------------------------------------------------------------- bandwidth
@dataclass(frozen=True)
class BandwidthTrial:
    """One closed-loop trial of the search: frequency, largest top-view error, verdict and
    the loop's counters."""

    frequency_Hz: float
    max_error_deg: float
    ok: bool
    fallbacks: int
    guard_clips: int


@dataclass(frozen=True)
class BandwidthResult:
    """Highest frequency of the 15° circle tracked within 3° (Hz), with the trials."""

    key: BandwidthKey
    frequency_Hz: float
    trials: tuple[BandwidthTrial, ...]
    wall_s: float = field(default=0.0, compare=False)

    @property
    def fallbacks(self) -> int:
        """Controller fallbacks over every trial."""
        return sum(t.fallbacks for t in self.trials)

    @property
    def guard_clips(self) -> int:
        """Guard clips over every trial."""
        return sum(t.guard_clips for t in self.trials)


@dataclass(frozen=True)
class BandwidthTask:
    """:func:`~tcawrist.experiments.tracking.bandwidth_search` of one preset and controller;
    ``rel_tol`` is the bisection's bracket (relative)."""

    key: BandwidthKey
    rel_tol: float = 0.05

    @property
    def name(self) -> str:
        """Task name."""
        return f"bandwidth-{self.key.slug}"

    def run(self, out: Path | None = None) -> BandwidthResult:
        """Run the search (no log: one per trial would be many)."""
        from tcawrist import params as tp
        from tcawrist.experiments.tracking import bandwidth_search

        t0 = time.perf_counter()
        f, trials = bandwidth_search(tp.load(self.key.preset),
                                     controller_label(self.key.controller),
                                     rel_tol=self.rel_tol)
        return BandwidthResult(self.key, f, tuple(BandwidthTrial(*tr) for tr in trials),
                               time.perf_counter() - t0)


# ----------------------------------------------------------------------- tracking
@dataclass(frozen=True, eq=False)
class TrackResult:
    """One tracking run."""

    key: TrackKey
    data: ClosedLoopData
    wall_s: float = 0.0


@dataclass(frozen=True)
class TrackTask:
    """One tracking run of the matrix (or of the mini wrist).

    Attributes
    ----------
    key
        What runs.
    sizes
        Size family of the references (:class:`~tcawrist.experiments.tracking.SizeFamily`).
    period_s
        Period (s); ``None``: the family's default.
    cycles
        Repetitions of the trajectory.
    """

    key: TrackKey
    sizes: str = SizeFamily.CALIBRATED
    period_s: float | None = None
    cycles: float = 1.0

    @property
    def name(self) -> str:
        """Task name (also the log's): ``track-<preset>-<slug>``."""
        return f"track-{self.key.preset}-{self.key.slug}"

    def run(self, out: Path | None = None) -> TrackResult:
        """Run the closed loop; logs ``track-<preset>-<slug>.csv``."""
        from tcawrist import params as tp
        from tcawrist.experiments.tracking import Case, run_case

        t0 = time.perf_counter()
        k = self.key
        case = Case(controller_label(k.controller), k.trajectory, k.load_g, k.airflow,
                    self.period_s)
        res = run_case(tp.load(k.preset), case, self.sizes, cycles=self.cycles)
        if out is not None:
            res.save(out / "logs" / f"{self.name}.csv")
        return TrackResult(k, ClosedLoopData.of(res), time.perf_counter() - t0)


Task = AuditTask | ImpliesTask | ValidationTask | WorkspaceTask | BandwidthTask | TrackTask
TaskResult = (AuditResult | ImpliesResult | ValidationResult | WorkspaceResult
              | BandwidthResult | TrackResult)
