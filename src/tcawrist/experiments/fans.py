"""Beyond the paper: active cooling (docs/fans.md) in closed loop, for the reproduction.

The section "Beyond the paper: active cooling" of ``tcawrist reproduce``: on the main
preset with a ``[fan]`` section (:data:`FAN_GAIN`), the NMPC and the PID with and without
fans, against the audit's bounds:

* **bounds** (:class:`FanBoundTask`): the 15° circle's frequency limit within 3°, passive
  and with fans (:func:`tcawrist.analysis.fans.fan_bound`), and the least achievable
  largest error of the tracking circle at each speed (the same LPs);
* **bandwidth** (:class:`FanBandwidthTask`): the closed-loop search of the reproduction
  (:func:`tcawrist.experiments.tracking.bandwidth_search`) for each controller and cooling;
* **tracking** (:class:`FanTrackTask`): circle, star and square of the matrix's sizes at the
  paper's periods and 2x and 3x faster, with heater and fan energy per cycle.

Tasks are frozen, picklable values with ``run()`` like those of
:mod:`tcawrist.experiments.tasks`; :class:`FanSection` collects their typed results,
:func:`format_fan_section` is the pure formatter of the report's Markdown and
:meth:`FanSection.to_json` the contents of ``fans.json`` with a provenance tag per number
(:data:`FAN_QUANTITIES`). Every closed-loop number is *predicted*: nothing was fitted or
tuned to it (the paper has no fans); the passive bound of the main preset carries the
audit's tag (*fitted*: it follows from the preset's fitted constants).
"""

from __future__ import annotations

import fnmatch
import math
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tcawrist.experiments.provenance import Provenance, Tag, flatten
from tcawrist.experiments.scenario import ControllerKind, Scenario
from tcawrist.experiments.tasks import ClosedLoopData
from tcawrist.experiments.tracking import (
    LEAD_IN_S,
    PERIODS_S,
    TRACK_SIZES,
    SizeFamily,
    bandwidth_search,
)
from tcawrist.params import FanParams, WristParams

__all__ = ["FanVariantError", "fan_variant", "is_fan_kind", "with_fans", "without_fans",
           "FAN_GAIN", "REFERENCE_GAINS", "SPEEDUPS", "FAN_CONTROLLERS", "FanBoundTask",
           "FanBoundResult",
           "FanBandwidthTask", "FanBandwidthResult", "FanTrackKey", "FanTrackTask",
           "FanTrackResult", "FanSection", "FAN_TASK_TYPES", "plan_fans", "fan_energy",
           "format_fan_section", "FAN_QUANTITIES", "fan_provenance", "FANS_FORMAT"]


class FanVariantError(ValueError):
    """A controller kind has no variant that drives fans."""


def is_fan_kind(kind: ControllerKind) -> bool:
    """Whether ``kind`` drives fans (:attr:`ControllerKind.drives_fans`)."""
    return kind.drives_fans


def fan_variant(kind: ControllerKind) -> ControllerKind:
    """The controller kind that drives fans as well as heaters, for ``kind``.

    ``pid-tuned`` -> ``pid-tuned-fans``; an NMPC of any estimator -> ``nmpc-fans`` where
    there is no ``<kind>-fans``; a fan kind is its own variant.

    Raises
    ------
    FanVariantError
        When no registered :class:`ControllerKind` drives fans for ``kind``.
    """
    if is_fan_kind(kind):
        return kind
    for name in (f"{kind.value}-fans", f"{kind.family}-fans"):
        try:
            return ControllerKind(name)
        except ValueError:
            continue
    fan_kinds = [k.value for k in ControllerKind if is_fan_kind(k)]
    raise FanVariantError(f"controller '{kind.value}' has no fan variant; the controllers "
                          f"that drive fans are {', '.join(fan_kinds)}")


def with_fans(p: WristParams, max_gain: float | None = None) -> WristParams:
    """``p`` with a ``[fan]`` section: its own with ``max_gain`` replaced, or the documented
    defaults (docs/fans.md) with ``max_gain`` where it has none (``max_gain = None``: the
    section as it is, or the defaults)."""
    if p.fan is None:
        fan = FanParams() if max_gain is None else FanParams(max_gain=float(max_gain))
        return p.replace(fan=fan)
    return p if max_gain is None else p.replace(fan={"max_gain": float(max_gain)})


def without_fans(p: WristParams) -> WristParams:
    """``p`` with no fans (passive cooling): the ``[fan]`` section removed."""
    return p if p.fan is None else p.replace(fan=None)


# ----------------------------------------------------------------------- the section's setup
#: The fan gain of the section (``[fan] max_gain``): a fan aimed at a bare 1.5 mm coil, 3 m/s
#: of air over the 60 % of its surface in the cross-flow (the forced-convection estimate of
#: docs/fans.md: g = 1.46).
FAN_GAIN: float | None = 1.5
#: Further gains whose fan-limited bound the section shows beside its own: the published
#: rigs' 42 % cut of the cooling time (g = 0.7, the [fan] default; docs/fans.md).
REFERENCE_GAINS: tuple[float, ...] = (0.7,)
#: Speed-ups over the paper's periods (:data:`tcawrist.experiments.tracking.PERIODS_S`).
SPEEDUPS = (1, 2, 3)
#: ``label -> passive kind``: the best NMPC and the tuned PID (the fan variants of each run
#: with fans, :func:`fan_variant`).
FAN_CONTROLLERS: dict[str, ControllerKind] = {"nmpc": ControllerKind.NMPC_ADAPTIVE,
                                              "pid": ControllerKind.PID_TUNED}
#: The circle of the bandwidth search and its tolerance (deg), as in the reproduction.
BANDWIDTH_THETA_DEG, BANDWIDTH_TOLERANCE_FRAC = 15.0, 0.2
#: Version of the layout of fans.json.
FANS_FORMAT = 1


def _sets(preset: str, gain: float | None) -> tuple[WristParams, WristParams]:
    """``(passive set, set with fans)`` of a preset (the fans: :func:`with_fans`)."""
    from tcawrist import params as tp

    p = tp.load(preset)
    return without_fans(p), with_fans(p, gain)


def _kind(label: str, fans: bool) -> ControllerKind:
    kind = FAN_CONTROLLERS[label]
    return fan_variant(kind) if fans else kind


def _cooling(fans: bool) -> str:
    return "fans" if fans else "passive"


# ----------------------------------------------------------------------- bounds
@dataclass(frozen=True)
class FanBoundResult:
    """The audit's bounds with and without fans (Hz; errors in degrees).

    Attributes
    ----------
    preset, max_gain
        Parameter set and fan gain.
    report
        :class:`~tcawrist.analysis.fans.FanBoundReport` of the 15° circle within 3°.
    circle_min_error_deg
        ``{(speed-up, fans): least achievable largest top-view error}`` of the tracking
        circle (radius of the matrix's sizes) at ``speed-up / period``.
    reference_limits_Hz
        ``{gain: fan-limited limit of the 15° circle within 3°}`` of
        :data:`REFERENCE_GAINS`.
    """

    preset: str
    max_gain: float
    report: Any
    circle_min_error_deg: Mapping[tuple[int, bool], float]
    reference_limits_Hz: Mapping[float, float] = field(default_factory=dict)
    wall_s: float = field(default=0.0, compare=False)


@dataclass(frozen=True)
class FanBoundTask:
    """The LPs of the section (no closed loop); ``target_Hz``: the frequency whose needed
    fan gain is searched (None: not searched)."""

    preset: str
    max_gain: float | None = FAN_GAIN
    speedups: tuple[int, ...] = SPEEDUPS
    target_Hz: float | None = 0.12

    @property
    def name(self) -> str:
        """Task name."""
        return f"fans-bound-{self.preset}"

    def run(self, out: Path | None = None) -> FanBoundResult:
        """Run the linear programmes (no log)."""
        from tcawrist.analysis.audit import circle_min_error
        from tcawrist.analysis.fans import (
            circle_frequency_limit_within_fans,
            circle_min_error_fans,
            fan_bound,
        )
        from tcawrist.model import WristModel

        t0 = time.perf_counter()
        _, pf = _sets(self.preset, self.max_gain)
        g = pf.fan.max_gain
        rep = fan_bound(pf, g, circle_theta_deg=BANDWIDTH_THETA_DEG,
                        tolerance_frac=BANDWIDTH_TOLERANCE_FRAC, target_Hz=self.target_Hz)
        model = WristModel(without_fans(pf))
        th = math.radians(TRACK_SIZES[SizeFamily.CALIBRATED]["circle"]["radius_deg"])
        errs = {}
        for sp in self.speedups:
            f = sp / PERIODS_S["circle"]
            errs[(sp, False)] = math.degrees(circle_min_error(model, th, f))
            errs[(sp, True)] = math.degrees(circle_min_error_fans(model, th, f, g))
        th15 = math.radians(BANDWIDTH_THETA_DEG)
        refs = {float(r): circle_frequency_limit_within_fans(
            model, th15, BANDWIDTH_TOLERANCE_FRAC * th15, r) for r in REFERENCE_GAINS
            if r != g}
        return FanBoundResult(self.preset, g, rep, errs, refs, time.perf_counter() - t0)


# ----------------------------------------------------------------------- bandwidth
@dataclass(frozen=True)
class FanBandwidthResult:
    """The closed-loop bandwidth of the 15° circle within 3° (Hz) of one controller and
    cooling, with its trials ``(f, max error °, ok, fallbacks, guard clips)`` and the
    hottest true temperature over every trial (°C)."""

    label: str
    fans: bool
    controller: ControllerKind
    frequency_Hz: float
    trials: tuple[tuple[float, float, bool, int, int], ...]
    max_true_temperature_C: float
    wall_s: float = field(default=0.0, compare=False)


@dataclass(frozen=True)
class FanBandwidthTask:
    """:func:`~tcawrist.experiments.tracking.bandwidth_search` of one controller label
    (:data:`FAN_CONTROLLERS`) with or without fans; ``rel_tol`` the bracket."""

    preset: str
    label: str
    fans: bool
    max_gain: float | None = FAN_GAIN
    rel_tol: float = 0.05

    @property
    def name(self) -> str:
        """Task name."""
        return f"fans-bandwidth-{self.preset}-{self.label}-{_cooling(self.fans)}"

    def run(self, out: Path | None = None) -> FanBandwidthResult:
        """Run the search (no log)."""
        t0 = time.perf_counter()
        p0, pf = _sets(self.preset, self.max_gain)
        kind = _kind(self.label, self.fans)
        hottest = [-math.inf]

        def on_trial(trial: tuple, res: Any) -> None:
            hottest[0] = max(hottest[0], float(np.max(res.x[:, 4:7])))

        f, trials = bandwidth_search(pf if self.fans else p0, kind,
                                     theta_deg=BANDWIDTH_THETA_DEG,
                                     tolerance_frac=BANDWIDTH_TOLERANCE_FRAC,
                                     rel_tol=self.rel_tol, on_trial=on_trial)
        return FanBandwidthResult(self.label, self.fans, kind, f, tuple(trials), hottest[0],
                                  time.perf_counter() - t0)


# ----------------------------------------------------------------------- tracking
@dataclass(frozen=True, order=True)
class FanTrackKey:
    """One tracking run of the section: controller label, cooling, trajectory, speed-up."""

    label: str
    fans: bool
    trajectory: str
    speedup: int

    @property
    def slug(self) -> str:
        """``<label>/<cooling>/<trajectory>/x<speed-up>`` (fans.json, derived)."""
        return f"{self.label}/{_cooling(self.fans)}/{self.trajectory}/x{self.speedup}"

    @property
    def period_s(self) -> float:
        """The trajectory's period (s)."""
        return PERIODS_S[self.trajectory] / self.speedup


def fan_energy(res: Any, fan: FanParams | None, t_from: float, cycles: float
               ) -> tuple[float, float]:
    """Heater and fan electrical energy per cycle (J) over ``t >= t_from`` of a closed loop.

    Each row's applied input is held over its period; the fans draw
    ``P_fan = P_fan,max v^3`` (the affinity law, :class:`~tcawrist.model.fan.FanModel`).
    """
    from tcawrist.model.fan import FanModel

    t = np.asarray(res.t, float)
    dt = float(t[1] - t[0])
    k = (t[:-1] >= t_from - 1e-9)
    u = np.asarray(res.u, float)[:-1][k]
    nf = int(getattr(res, "n_fans", 0))
    heat = float(np.sum(u[:, :u.shape[1] - nf]) * dt)
    fan_j = 0.0
    if nf and fan is not None:
        fan_j = float(np.sum(FanModel.of(fan).electrical_power(u[:, u.shape[1] - nf:])) * dt)
    return heat / cycles, fan_j / cycles


@dataclass(frozen=True, eq=False)
class FanTrackResult:
    """One tracking run: metrics over the last cycle (degrees), hottest true temperature of
    the run (°C), heater and fan energy per cycle over the last cycle (J), the loop's
    counters and the decimated series (:class:`ClosedLoopData`, for the figures)."""

    key: FanTrackKey
    controller: ControllerKind
    metrics: Mapping[str, float]
    max_true_temperature_C: float
    heater_J_per_cycle: float
    fan_J_per_cycle: float
    mean_fan_duty: float
    fallbacks: int
    guard_clips: int
    data: ClosedLoopData
    wall_s: float = 0.0


@dataclass(frozen=True)
class FanTrackTask:
    """One tracking run; ``cycles`` of the trajectory, the metrics over the last."""

    preset: str
    key: FanTrackKey
    max_gain: float | None = FAN_GAIN
    cycles: int = 2

    @property
    def name(self) -> str:
        """Task name (also its log's, under ``logs/fans``)."""
        k = self.key
        return f"fans-track-{self.preset}-{k.label}-{_cooling(k.fans)}-{k.trajectory}-x{k.speedup}"

    def run(self, out: Path | None = None) -> FanTrackResult:
        """Run the closed loop; logs ``logs/fans/<name>.csv``."""
        t0 = time.perf_counter()
        k = self.key
        p0, pf = _sets(self.preset, self.max_gain)
        p = pf if k.fans else p0
        kind = _kind(k.label, k.fans)
        opts = tuple(TRACK_SIZES[SizeFamily.CALIBRATED][k.trajectory].items()) + (
            ("period_s", k.period_s),)
        sc = Scenario(model=p, controller=kind, trajectory=k.trajectory,
                      trajectory_options=opts, lead_in_s=LEAD_IN_S, cycles=float(self.cycles))
        res = sc.run().result
        t_last = LEAD_IN_S + (self.cycles - 1) * k.period_s
        m = res.metrics_from(t_last).to_dict(degrees=True)
        heat, fan_j = fan_energy(res, p.fan, t_last, 1.0)
        nf = int(getattr(res, "n_fans", 0))
        duty = float(np.mean(np.asarray(res.u)[:-1, res.u.shape[1] - nf:])) if nf else 0.0
        if out is not None:
            (out / "logs" / "fans").mkdir(parents=True, exist_ok=True)
            res.save(out / "logs" / "fans" / f"{self.name}.csv")
        return FanTrackResult(k, kind, m, float(np.max(res.x[:, 4:7])), heat, fan_j, duty,
                              int(res.fallbacks), int(res.guard_clips), ClosedLoopData.of(res),
                              time.perf_counter() - t0)


FAN_TASK_TYPES = (FanBoundTask, FanBandwidthTask, FanTrackTask)
FanTask = FanBoundTask | FanBandwidthTask | FanTrackTask
FanResult = FanBoundResult | FanBandwidthResult | FanTrackResult


def plan_fans(preset: str, quick: bool = False, max_gain: float | None = FAN_GAIN
              ) -> tuple[FanTask, ...]:
    """The section's tasks, longest first.

    ``quick``: the NMPC's bandwidth only (25 % bracket), the circle only at the paper's
    period and 3x faster, no search of the gain for 0.12 Hz. Every tracking run has two
    cycles, the metrics over the second (the LP bound is that of the periodic regime; a
    first cycle after the hold starts from the hold's temperatures and can beat it).
    """
    labels = ("nmpc",) if quick else tuple(FAN_CONTROLLERS)
    tasks: list[FanTask] = [FanBandwidthTask(preset, lab, fans, max_gain,
                                             0.25 if quick else 0.05)
                            for lab in labels for fans in (False, True)]
    trajs = ("circle",) if quick else ("circle", "star", "square")
    speeds = (1, 3) if quick else SPEEDUPS
    for traj in trajs:
        for sp in speeds:
            for lab in FAN_CONTROLLERS:
                for fans in (False, True):
                    tasks.append(FanTrackTask(preset, FanTrackKey(lab, fans, traj, sp),
                                              max_gain, 2))
    tasks.insert(0, FanBoundTask(preset, max_gain, speeds, None if quick else 0.12))
    return tuple(tasks)


# ----------------------------------------------------------------------- results
@dataclass(frozen=True, eq=False)
class FanSection:
    """Every typed result of the section (see the module docstring)."""

    preset: str
    fan: FanParams
    bound: FanBoundResult | None
    bandwidth: Mapping[tuple[str, bool], FanBandwidthResult]
    tracking: Mapping[FanTrackKey, FanTrackResult]
    quick: bool
    cycles: int

    @classmethod
    def collect(cls, preset: str, results: Iterable[Any], quick: bool,
                max_gain: float | None = FAN_GAIN) -> FanSection | None:
        """The section of the fan results among ``results`` (None if there are none)."""
        bound, bw, tr = None, {}, {}
        for r in results:
            if isinstance(r, FanBoundResult):
                bound = r
            elif isinstance(r, FanBandwidthResult):
                bw[(r.label, r.fans)] = r
            elif isinstance(r, FanTrackResult):
                tr[r.key] = r
        if bound is None and not bw and not tr:
            return None
        _, pf = _sets(preset, max_gain)
        return cls(preset, pf.fan, bound, bw, dict(sorted(tr.items())), quick, 2)

    def track(self, label: str, fans: bool, trajectory: str, speedup: int
              ) -> FanTrackResult | None:
        """One tracking run, or None if it was not run."""
        return self.tracking.get(FanTrackKey(label, fans, trajectory, speedup))

    def to_json(self) -> dict[str, Any]:
        """The contents of ``fans.json`` (docs/reproduction.md), with ``provenance``."""
        out: dict[str, Any] = {"format": FANS_FORMAT, "preset": self.preset,
                               "quick": self.quick, "cycles": self.cycles,
                               "fan": {k: (v.value if hasattr(v, "value") else v)
                                       for k, v in asdict(self.fan).items()}}
        if self.bound is not None:
            b = self.bound.report
            out["bound"] = {
                "circle_theta_deg": b.circle_theta_deg, "tolerance_deg": b.tolerance_deg,
                "passive_limit_Hz": b.passive_limit_Hz, "fan_limit_Hz": b.fan_limit_Hz,
                "limit_instant_cooling_Hz": b.limit_instant_cooling_Hz,
                "target_Hz": b.target_Hz, "gain_for_target": b.gain_for_target,
                "circle_min_error_deg": {f"x{sp}/{_cooling(fans)}": v for (sp, fans), v
                                         in sorted(self.bound.circle_min_error_deg.items())},
                "reference_limits_Hz": {f"{g:g}": v for g, v
                                        in sorted(self.bound.reference_limits_Hz.items())}}
        out["bandwidth"] = {
            f"{lab}/{_cooling(fans)}": {
                "controller": r.controller.value, "frequency_Hz": r.frequency_Hz,
                "max_true_temperature_C": r.max_true_temperature_C,
                "trials": [list(t) for t in r.trials]}
            for (lab, fans), r in sorted(self.bandwidth.items())}
        out["tracking"] = {
            k.slug: {"controller": r.controller.value, "period_s": k.period_s,
                     "metrics": dict(r.metrics),
                     "max_true_temperature_C": r.max_true_temperature_C,
                     "heater_J_per_cycle": r.heater_J_per_cycle,
                     "fan_J_per_cycle": r.fan_J_per_cycle, "mean_fan_duty": r.mean_fan_duty,
                     "fallbacks": r.fallbacks, "guard_clips": r.guard_clips}
            for k, r in self.tracking.items()}
        out["provenance"] = {p: t.provenance.value for p in flatten(out)
                             if (t := fan_provenance(p)) is not None}
        return out


# ----------------------------------------------------------------------- provenance
#: fans.json paths that are settings or labels, not results
FAN_SETTINGS: tuple[str, ...] = (
    "format", "preset", "quick", "cycles", "fan/*", "bound/circle_theta_deg",
    "bound/tolerance_deg", "bound/target_Hz", "bandwidth/*/controller", "bandwidth/*/trials",
    "tracking/*/controller", "tracking/*/period_s", "tracking/*/fallbacks",
    "tracking/*/guard_clips", "tracking/*/metrics/n_*", "provenance", "provenance/*")
#: provenance of each number of fans.json (fnmatch patterns, first match wins)
FAN_QUANTITIES: tuple[tuple[str, Tag], ...] = (
    ("bound/passive_limit_Hz", Tag(Provenance.FITTED, "the audit's passive limit of the "
                                   "main preset: follows from its fitted c/k and C_th")),
    ("bound/circle_min_error_deg/*/passive", Tag(Provenance.FITTED, "passive LP on the main "
                                                 "preset's fitted constants")),
    ("bound/*", Tag(Provenance.PREDICTED, "the fan-limited LP with the section's fan gain "
                                          "(docs/fans.md); the paper has no fans")),
    ("bandwidth/*", Tag(Provenance.PREDICTED, "closed-loop outcome on the twin; nothing "
                                              "fitted or tuned to it")),
    ("tracking/*", Tag(Provenance.PREDICTED, "closed-loop outcome on the twin; nothing "
                                             "fitted or tuned to it")),
)


def fan_provenance(path: str) -> Tag | None:
    """The tag of a ``fans.json`` path (None for a setting).

    Raises
    ------
    KeyError
        A path with no recorded provenance.
    """
    if any(fnmatch.fnmatchcase(path, pat) for pat in FAN_SETTINGS):
        return None
    for pat, tag in FAN_QUANTITIES:
        if fnmatch.fnmatchcase(path, pat):
            return tag
    raise KeyError(f"{path}: no provenance recorded (add it to tcawrist.experiments.fans."
                   "FAN_QUANTITIES or FAN_SETTINGS)")


# ----------------------------------------------------------------------- the formatter
_MARK = {Provenance.PREDICTED: "ᵖ", Provenance.FITTED: "ᶠ", Provenance.TUNED: "ᵗ"}


def _n(v: float | None, path: str, nd: int = 3, unit: str = "") -> str:
    if v is None or not math.isfinite(v):
        return "–"
    tag = fan_provenance(path)
    return f"{v:.{nd}f}{unit}" + ("" if tag is None else f" {_MARK[tag.provenance]}")


def _table(head: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out)


def format_fan_section(sec: FanSection, figures: Sequence[str] = ()) -> str:
    """The section "Beyond the paper: active cooling" as Markdown (no I/O)."""
    g = sec.fan.max_gain
    md = ["## Beyond the paper: active cooling (predicted ᵖ)\n",
          f"Fans as control inputs (docs/fans.md) on `{sec.preset}` with a `[fan]` section: "
          f"{sec.fan.placement.value}, g_max = {g:g} (λ = λ₀ (1 + g_max s^m), m = "
          f"{sec.fan.exponent:g}), spin-up {sec.fan.spin_up_s:g} s, {sec.fan.power_W:g} W per "
          f"fan at full duty (P = P_max v³). The plant is the twin of that set, whose fans "
          f"have their own spread and airflow coupling. "
          + ", ".join(f"`{lab}` = {k.value} (with fans {_kind(lab, True).value})"
                      for lab, k in FAN_CONTROLLERS.items())
          + f". Each tracking run has {sec.cycles} cycles after the {LEAD_IN_S:g} s lead-in, "
          f"metrics and energy over the last; the numbers are in `fans.json` with their "
          f"provenance.\n"]
    b = sec.bound
    if b is not None:
        r = b.report
        md += ["### Bounds no controller can beat (the audit's LP)\n", _table(
            ("15° circle within 3°", "frequency limit (Hz)"),
            [("passive cooling", _n(r.passive_limit_Hz, "bound/passive_limit_Hz", 4)),
             (f"fans, g_max = {g:g} (this section)", _n(r.fan_limit_Hz, "bound/fan_limit_Hz",
                                                         4)),
             *((f"fans, g_max = {rg:g}", _n(v, f"bound/reference_limits_Hz/{rg:g}", 4))
               for rg, v in sorted(b.reference_limits_Hz.items())),
             ("instant cooling (any fan)", _n(r.limit_instant_cooling_Hz,
                                              "bound/limit_instant_cooling_Hz", 4))]
            + ([(f"g_max needed for {r.target_Hz:g} Hz", _n(r.gain_for_target,
                                                            "bound/gain_for_target", 3))]
               if math.isfinite(r.target_Hz) else [])), ""]
    if sec.bandwidth:
        rows = []
        for lab in FAN_CONTROLLERS:
            cells = []
            for fans in (False, True):
                res = sec.bandwidth.get((lab, fans))
                cells.append("–" if res is None else _n(
                    res.frequency_Hz, f"bandwidth/{lab}/{_cooling(fans)}/frequency_Hz", 4))
            p, f_ = sec.bandwidth.get((lab, False)), sec.bandwidth.get((lab, True))
            if p is None and f_ is None:
                continue
            gain = (f"{f_.frequency_Hz / p.frequency_Hz:.2f}x" if p and f_ and p.frequency_Hz > 0
                    else "–")
            share = (f"{100 * f_.frequency_Hz / b.report.fan_limit_Hz:.0f} %"
                     if f_ and b and b.report.fan_limit_Hz > 0 else "–")
            hot = max((x.max_true_temperature_C for x in (p, f_) if x is not None),
                      default=math.nan)
            rows.append((lab.upper(), *cells, gain, share,
                         _n(hot, f"bandwidth/{lab}/passive/max_true_temperature_C", 1)))
        md += ["### Bandwidth (15° circle, top-view error ≤ 3° over the 2nd cycle)\n",
               _table(("controller", "passive (Hz)", "with fans (Hz)", "fans / passive",
                       "with fans / fan-limited bound", "hottest true T (°C)"), rows), ""]
    if sec.tracking:
        rows = []
        for traj in ("circle", "star", "square"):
            for sp in SPEEDUPS:
                for lab in FAN_CONTROLLERS:
                    for fans in (False, True):
                        r = sec.track(lab, fans, traj, sp)
                        if r is None:
                            continue
                        base = f"tracking/{r.key.slug}"
                        lp = ("–" if b is None or traj != "circle"
                              or (sp, fans) not in b.circle_min_error_deg else
                              _n(b.circle_min_error_deg[(sp, fans)],
                                 f"bound/circle_min_error_deg/x{sp}/{_cooling(fans)}", 2))
                        rows.append((traj, f"{r.key.period_s:g} s (x{sp})", lab.upper(),
                                     _cooling(fans),
                                     _n(r.metrics["topview_rmse_deg"],
                                        f"{base}/metrics/topview_rmse_deg", 2),
                                     _n(r.metrics["topview_me_deg"],
                                        f"{base}/metrics/topview_me_deg", 2), lp,
                                     _n(r.heater_J_per_cycle, f"{base}/heater_J_per_cycle", 0),
                                     _n(r.fan_J_per_cycle, f"{base}/fan_J_per_cycle", 1),
                                     _n(r.max_true_temperature_C,
                                        f"{base}/max_true_temperature_C", 1)))
        md += ["### Tracking at the paper's periods and faster\n",
               _table(("trajectory", "period", "controller", "cooling", "top-view RMSE (°)",
                       "largest error (°)", "LP bound of the largest error (°)",
                       "heater J / cycle", "fan J / cycle", "hottest true T (°C)"), rows),
               "\nThe LP bound is the least largest error any admissible input achieves on "
               "the periodic circle (`analysis/audit.py`, `analysis/fans.py`); the star and "
               "the square have corners, which no finite heat force follows exactly, so "
               "they have no such bound. Energy: electrical energy of the heaters and of the "
               "fans over one cycle.\n"]
    md += [f"![{f}](figures/{f}.png)\n" for f in figures]
    return "\n".join(md) + "\n"
