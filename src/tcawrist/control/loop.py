"""The closed loop — one for simulation, the emulator and the rig.

Per period ``k``::

    measurement y_k --> controller(t_k, y_k, r_k) --> u_req --> guard.filter --> plant.apply
          ^                     ^                                                  |
          |                     +---------- controller.applied(u_applied) <--------+
          |                                 guard.advance(u_applied)   <-----------+
          +-------------------------------- plant.advance() <----------------------+

:func:`run_closed_loop` drives any :class:`~tcawrist.control.base.Controller` against any
plant of :mod:`tcawrist.interfaces` (simulated or hardware). The powers the plant reports
as *applied* (after its own duty caps) are what the guard's thermal estimate and the
controller's estimator advance with. Before the run the controller learns the plant's
limits through ``controller.attach(spec)`` (when it has that method).

Failures:

* a controller that raises, returns the wrong shape or non-finite values does not stop
  the run: that period gets zero power on the bad channels, ``Status.FALLBACK_ZERO`` and
  a :class:`LoopEvent`;
* a plant that raises (a lost link, a stale IMU, a failed integration) or a Ctrl-C ends
  the run: ``plant.stop()`` commands zero power at once where the plant has it, and the
  result holds every period up to there with the reason in ``stop_reason``.

Logging, a live status line and progress are observers (:class:`LoopObserver`): each
gets one row per period (the log's columns, file units) right after the powers went out.

The log has one row per control instant ``t_k = k dt``: the state and the measurement at
``t_k``, the reference at ``t_k`` and the powers applied from ``t_k`` on; the final row is
the measurement at the end, with zero power from there on and ``status_code = -1``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from tcawrist.control.base import Controller, Reference, Status, StepRecord
from tcawrist.control.metrics import TrackingMetrics, tracking_metrics
from tcawrist.control.safety import ThermalGuard, ThermalMemory
from tcawrist.interfaces import Plant
from tcawrist.sim.result import log_columns, write_columns

__all__ = ["LoopEvent", "EventKind", "ClosedLoopResult", "LoopObserver", "LoopError",
           "run_closed_loop", "STATUS_CODES", "STOP_COMPLETED", "STOP_INTERRUPTED"]

#: Integer code of each status in the log's ``status_code`` column (-1: the final row).
STATUS_CODES: dict[Status, int] = {s: i for i, s in enumerate(Status)}
STOP_COMPLETED = "completed"
STOP_INTERRUPTED = "interrupted"
_RAD2DEG = 180 / math.pi


class LoopError(RuntimeError):
    """The run could not start or ended before its first period."""


class EventKind(StrEnum):
    """What went wrong in a period (the loop went on)."""

    CONTROLLER_EXCEPTION = "controller_exception"
    INVALID_OUTPUT = "invalid_output"  #: not one power per channel: zero power
    NONFINITE_OUTPUT = "nonfinite_output"  #: NaN/inf powers: 0 W on those channels


@dataclass(frozen=True)
class LoopEvent:
    """Something that went wrong in one period (the loop went on).

    Attributes
    ----------
    step
        Period index ``k``.
    t
        Time (s).
    kind
        What happened (:class:`EventKind`).
    message
        Details.
    """

    step: int
    t: float
    kind: EventKind
    message: str


class LoopObserver(Protocol):
    """Sees every period of a run (a log, a status line, a progress bar)."""

    def on_period(self, row: dict[str, float]) -> None:
        """One row of the log (file units) right after the period's powers went out.

        An observer may also have ``on_end(result)``, called with the finished
        :class:`ClosedLoopResult`.
        """
        ...


@dataclass
class ClosedLoopResult:
    """Log of one closed-loop run (SI units; one row per period plus the final one).

    Attributes
    ----------
    t : ndarray (n+1,)
        Time (s).
    x : ndarray (n+1, 7 n_modules)
        True polar state from ``plant.state`` (rad, rad/s, °C); NaN for a plant without
        one (the rig). For several modules: ``[theta_1, phi_1, ..., dtheta_1, dphi_1, ...,
        T_1 ...]`` (:mod:`tcawrist.sim.arm_plant`), the wrist's layout for one.
    measurement : ndarray (n+1, 2 n_modules)
        Measured poses (rad).
    reference : ndarray (n+1, 2 n_modules)
        Reference ``(theta, phi)`` (rad), ``[theta_1, phi_1, ..., theta_n, phi_n]``.
    u : ndarray (n+1, n_channels)
        Powers applied (W), after the guard and the plant's own limits; with fans, the
        last ``n_fans`` columns are the fan duties applied (0..1).
    u_requested : ndarray (n+1, n_channels)
        Powers (and fan duties) the controller asked for (zero after an exception).
    temperature_estimate : ndarray (n+1, n_heaters)
        The guard's host-side temperature estimate (°C).
    status : list of Status
        Controller status per row.
    solve_time_s, call_time_s : ndarray (n+1,)
        Solve time reported by the controller and wall time of the call (s).
    events : list of LoopEvent
        Controller failures.
    has_true_state : bool
        Whether ``x`` is the plant's true state.
    meta : dict
        Description of the run.
    stop_reason : str
        ``"completed"``, ``"interrupted"`` or the plant error that ended the run.
    guard_clips : int
        Channel-periods the thermal guard reduced.
    plant_columns : dict of ndarray
        Per-period extra columns of the plant (rig timing and link health).
    diagnostics : dict
        End-of-run statistics of the plant (timing, link counters).
    n_fans : int
        Fan channels, the last ``n_fans`` columns of ``u`` (``PlantSpec.n_fans``).
    """

    t: np.ndarray
    x: np.ndarray
    measurement: np.ndarray
    reference: np.ndarray
    u: np.ndarray
    u_requested: np.ndarray
    temperature_estimate: np.ndarray
    status: list[Status]
    solve_time_s: np.ndarray
    call_time_s: np.ndarray
    events: list[LoopEvent] = field(default_factory=list)
    has_true_state: bool = True
    meta: dict[str, Any] = field(default_factory=dict)
    stop_reason: str = STOP_COMPLETED
    guard_clips: int = 0
    plant_columns: dict[str, np.ndarray] = field(default_factory=dict)
    diagnostics: dict[str, Any] = field(default_factory=dict)
    n_fans: int = 0

    # ------------------------------------------------------------------ views
    @property
    def powers(self) -> np.ndarray:
        """Heater powers applied (W), (n+1, n_heaters)."""
        return self.u[:, :self.u.shape[1] - self.n_fans]

    @property
    def fan_duty(self) -> np.ndarray:
        """Fan duties applied (0..1), (n+1, n_fans); empty without fans."""
        return self.u[:, self.u.shape[1] - self.n_fans:]
    @property
    def completed(self) -> bool:
        """Whether the run lasted its whole duration."""
        return self.stop_reason == STOP_COMPLETED

    @property
    def pose(self) -> np.ndarray:
        """Achieved ``(theta, phi)`` (rad) of module 1: true pose if known, else the
        measurement (:mod:`tcawrist.control.arm_metrics` for an arm)."""
        return self.x[:, :2] if self.has_true_state else self.measurement[:, :2]

    @property
    def metrics(self) -> TrackingMetrics:
        """Tracking errors of :attr:`pose` against :attr:`reference` over the whole run."""
        return self.metrics_from(0.0)

    def metrics_from(self, t_start: float) -> TrackingMetrics:
        """Tracking errors over the rows with ``t >= t_start`` (s), e.g. after a transient."""
        keep = self.t >= t_start - 1e-9
        if not keep.any():
            raise ValueError(f"metrics_from: no samples at t >= {t_start} s "
                             f"(run ends at {self.t[-1]:g} s)")
        p, r = self.pose[keep], self.reference[keep]
        return tracking_metrics(p[:, 0], p[:, 1], r[:, 0], r[:, 1])

    def status_counts(self) -> dict[str, int]:
        """How many periods ended in each controller status."""
        periods = self.status[:-1] if len(self.status) > 1 else self.status
        return {s.value: sum(1 for x in periods if x is s) for s in Status}

    @property
    def fallbacks(self) -> int:
        """Periods in which the controller fell back (shifted plan or zero power)."""
        c = self.status_counts()
        return c[Status.FALLBACK_SHIFTED.value] + c[Status.FALLBACK_ZERO.value]

    def columns(self) -> dict[str, np.ndarray]:
        """All log columns in file units (degrees, W, °C, s); see :func:`log_columns`."""
        n_mod = self.measurement.shape[1] // 2
        n_all = self.u.shape[1]
        n_ch = n_all - self.n_fans  # heaters
        names = _log_names(n_mod, n_all, self.has_true_state, tuple(self.plant_columns),
                           self.n_fans)
        cols: dict[str, np.ndarray] = {"t_s": self.t}
        if self.has_true_state:
            if n_mod == 1:
                cols["theta_deg"] = self.x[:, 0] * _RAD2DEG
                cols["phi_deg"] = self.x[:, 1] * _RAD2DEG
                cols["dtheta_deg_s"] = self.x[:, 2] * _RAD2DEG
                cols["dphi_deg_s"] = self.x[:, 3] * _RAD2DEG
            for m in range(n_mod if n_mod > 1 else 0):
                cols[f"theta{m + 1}_deg"] = self.x[:, 2 * m] * _RAD2DEG
                cols[f"phi{m + 1}_deg"] = self.x[:, 2 * m + 1] * _RAD2DEG
                cols[f"dtheta{m + 1}_deg_s"] = self.x[:, 2 * n_mod + 2 * m] * _RAD2DEG
                cols[f"dphi{m + 1}_deg_s"] = self.x[:, 2 * n_mod + 2 * m + 1] * _RAD2DEG
            for i in range(n_ch):
                cols[f"T{i + 1}_C"] = self.x[:, 4 * n_mod + i]
        for m in range(n_mod):
            sfx = "" if n_mod == 1 else str(m + 1)
            cols[f"meas_theta{sfx}_deg"] = self.measurement[:, 2 * m] * _RAD2DEG
            cols[f"meas_phi{sfx}_deg"] = self.measurement[:, 2 * m + 1] * _RAD2DEG
        for m in range(n_mod):
            sfx = "" if n_mod == 1 else str(m + 1)
            cols[f"ref_theta{sfx}_deg"] = self.reference[:, 2 * m] * _RAD2DEG
            cols[f"ref_phi{sfx}_deg"] = self.reference[:, 2 * m + 1] * _RAD2DEG
        for i in range(n_ch):
            cols[f"P{i + 1}_W"] = self.u[:, i]
        for i in range(n_ch):
            cols[f"P{i + 1}_req_W"] = self.u_requested[:, i]
        for j in range(self.n_fans):
            cols[f"fan{j + 1}_duty"] = self.u[:, n_ch + j]
            cols[f"fan{j + 1}_req_duty"] = self.u_requested[:, n_ch + j]
        for i in range(n_ch):
            cols[f"T{i + 1}_est_C"] = self.temperature_estimate[:, i]
        code = np.array([STATUS_CODES[s] for s in self.status], float)
        if len(code):
            code[-1] = -1.0
        cols["status_code"] = code
        cols["solve_time_s"] = self.solve_time_s
        cols["call_time_s"] = self.call_time_s
        cols.update(self.plant_columns)
        return {k: np.asarray(cols[k], float) for k in names}

    # ------------------------------------------------------------------ export
    def to_csv(self, path: str | Path) -> Path:
        """Write the log as CSV (readable by :func:`tcawrist.sim.read_log`)."""
        return write_columns(self.columns(), path, fmt="csv")

    def to_parquet(self, path: str | Path) -> Path:
        """Write the log as Parquet, with ``meta`` as key-value metadata."""
        return write_columns(self.columns(), path, self.meta, fmt="parquet")

    def save(self, path: str | Path) -> Path:
        """Write CSV or Parquet by the file's suffix."""
        return write_columns(self.columns(), path, self.meta)

    def summary(self) -> dict[str, Any]:
        """Metrics (degrees), limits reached, counts and events, JSON-ready."""
        t0 = float(self.meta.get("metrics_from_s", 0.0))
        m = self.metrics_from(t0 if self.t[-1] >= t0 else 0.0).to_dict(degrees=True)
        periods = max(len(self.t) - 1, 1)
        n_mod = self.measurement.shape[1] // 2
        P = self.powers
        temps = self.x[:, 4 * n_mod:4 * n_mod + P.shape[1]]
        fans = {}
        if self.n_fans:
            fans = {"mean_fan_duty": float(np.mean(self.fan_duty[:-1]))
                    if len(self.t) > 1 else 0.0,
                    "max_fan_duty": float(np.max(self.fan_duty))}
        return {
            "metrics": m,
            "metrics_from_s": t0,
            "metrics_source": "true state" if self.has_true_state else "measurement",
            "stop_reason": self.stop_reason,
            "max_power_W": float(np.max(P)),
            "min_power_W": float(np.min(P)),
            "max_temperature_C": (float(np.max(temps)) if self.has_true_state else None),
            "max_temperature_estimate_C": float(np.max(self.temperature_estimate)),
            "energy_J": float(np.sum(P[:-1]) * (self.t[1] - self.t[0]))
            if len(self.t) > 1 else 0.0,
            **fans,
            "status_counts": self.status_counts(),
            "fallbacks": self.fallbacks,
            "guard_clips": self.guard_clips,
            "mean_solve_time_s": float(np.mean(self.solve_time_s[:periods])),
            "max_call_time_s": float(np.max(self.call_time_s)),
            "events": [{"step": e.step, "t": e.t, "kind": e.kind.value, "message": e.message}
                       for e in self.events],
            "diagnostics": self.diagnostics,
            "meta": {k: (v if isinstance(v, int | float | str | bool) or v is None
                         else str(v)) for k, v in self.meta.items()},
        }


def _log_names(n_mod: int, n_ch: int, true_state: bool, extra: tuple[str, ...],
               n_fans: int = 0) -> tuple[str, ...]:
    """:func:`log_columns`, with per-module true-state and reference columns for n > 1."""
    names = log_columns(n_mod, n_ch, true_state, extra, n_fans)
    if n_mod == 1:
        return names
    per = {"theta_deg": [f"{q}{m + 1}_deg" for m in range(n_mod) for q in ("theta", "phi")],
           "dtheta_deg_s": [f"d{q}{m + 1}_deg_s" for m in range(n_mod)
                            for q in ("theta", "phi")],
           "ref_theta_deg": [f"ref_{q}{m + 1}_deg" for m in range(n_mod)
                             for q in ("theta", "phi")],
           "phi_deg": [], "dphi_deg_s": [], "ref_phi_deg": []}
    return tuple(c for name in names for c in per.get(name, [name]))


def _module_refs(v: Any, shape: tuple[int, ...]) -> np.ndarray:
    """Reference angles as ``shape``: (rows,) for one module, (rows, n) for several (a
    one-module reference, shape (rows,), drives every module alike)."""
    a = np.asarray(v, float)
    if len(shape) == 1 or a.ndim == len(shape) or a.size == math.prod(shape):
        return a.reshape(shape)  # (n,) of one time (a row past the planned ones) included
    return np.broadcast_to(a.reshape(-1, 1), shape)


def _describe(owner: Any) -> str | None:
    model = getattr(owner, "model", None)
    params = getattr(model, "params", None)
    return None if params is None else params.name


def _default_guard(controller: Controller, plant: Any, dt: float) -> ThermalGuard:
    fans = int(getattr(plant.spec, "n_fans", 0))
    for owner in (controller, plant):
        model = getattr(owner, "model", None)
        if model is not None and hasattr(model, "params"):
            if fans and getattr(model.params, "fan", None) is not None:
                from tcawrist.control.fan_guard import FanGuard

                return FanGuard(model.params, dt)
            return ThermalGuard(model.params, dt)
    raise LoopError("run_closed_loop: neither the controller nor the plant has a model with "
                    "parameters; pass guard=ThermalGuard(params, dt)")


def _controller_u(rec: Any, n_ch: int) -> np.ndarray:
    arr = np.asarray(rec.u, dtype=float)
    if arr.shape != (n_ch,):
        raise ValueError(f"controller returned u of shape {arr.shape}, expected ({n_ch},)")
    return arr


class _InvalidOutputError(Exception):
    pass


#: Periods of preview sampled per call of ``reference.at`` (bounded memory on long runs).
_PREVIEW_BLOCK = 256


def run_closed_loop(controller: Controller, plant: Plant, reference: Any, duration: float,
                    *, guard: ThermalGuard | None = None, x0: np.ndarray | None = None,
                    initial_temperatures: Any = None, memory: ThermalMemory | None = None,
                    observers: Sequence[LoopObserver] = (),
                    on_progress: Callable[[float, float], None] | None = None,
                    meta: dict[str, Any] | None = None) -> ClosedLoopResult:
    """Run a controller against a plant along a reference.

    Parameters
    ----------
    controller
        Any :class:`~tcawrist.control.base.Controller`; if it has ``preview_times``
        (future offsets in s), the :class:`~tcawrist.control.base.Reference` it gets
        carries the reference at ``t + preview_times`` as ``preview``. Optional methods:
        ``attach(spec)`` (learn the plant's :class:`~tcawrist.interfaces.PlantSpec`
        before the run) and ``applied(u)`` (the powers the plant applied in the period
        it was called for).
    plant
        A plant of :mod:`tcawrist.interfaces`.
    reference
        The trajectory (``at(t) -> (theta, phi)``): for ``n`` modules each of shape
        ``(len(t), n)`` (``(n,)`` for a scalar ``t``), and the controller's
        :class:`~tcawrist.control.base.Reference` then holds ``theta``, ``phi`` of shape
        ``(n,)`` and a ``preview`` of shape ``(p, n, 2)``.
    duration
        Run length (s), rounded to whole periods of ``plant.spec.dt``.
    guard
        Thermal guard; default: one built from the controller's model's parameters
        (else the plant's), with the plant's ``dt``. Its power limit is lowered to the
        plant's ``max_power_W``.
    x0
        Initial true state of a simulated plant (default: at rest, straight, ambient).
    initial_temperatures
        Where the guard's estimate starts (°C); default: ``x0``'s temperatures, else what
        ``memory`` remembers, else ambient.
    memory
        The rig's :class:`~tcawrist.control.safety.ThermalMemory`: the guard starts from
        it and it is updated every second of run time and at the end.
    observers
        Each gets every row (:class:`LoopObserver`).
    on_progress
        Called with ``(t, duration)`` about every 1 % of the run.
    meta
        Extra entries for the result's ``meta``.

    Returns
    -------
    ClosedLoopResult

    Raises
    ------
    ValueError
        Bad arguments (a dt mismatch, a duration shorter than one period).
    LoopError
        The plant failed before the first period.
    """
    spec = plant.spec
    dt = float(spec.dt)
    if not math.isclose(float(controller.dt), dt, rel_tol=1e-9):
        raise ValueError(f"run_closed_loop: controller dt = {controller.dt} s differs from "
                        f"plant dt = {dt} s")
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"run_closed_loop: duration must be a finite time > 0 s, got "
                        f"{duration}")
    n = int(round(duration / dt))
    if n < 1:
        raise ValueError(f"run_closed_loop: duration {duration} s is shorter than one period "
                        f"({dt} s)")
    n_ch, n_mod = spec.n_channels, spec.n_modules
    n_fans = int(getattr(spec, "n_fans", 0))
    n_heat = n_ch - n_fans
    guard = guard if guard is not None else _default_guard(controller, plant, dt)
    guard_channels = int(getattr(guard, "n_channels", guard.n))
    if guard_channels != n_ch:
        raise LoopError(f"run_closed_loop: the guard has {guard_channels} channels, the "
                        f"plant {n_ch}" + (f" ({n_fans} of them fans: use a FanGuard)"
                                           if n_fans else ""))
    guard.set_power_limits(spec.max_power_W)
    attach = getattr(controller, "attach", None)
    if attach is not None:
        attach(spec)
    applied_hook = getattr(controller, "applied", None)
    # a controller that learns the plant's thermal time constant relaxes the guard
    # (ThermalGuard.set_time_scale); the hint is taken only from a call that returned
    time_hint = getattr(controller, "guard_time_scale", None)
    learns = getattr(guard, "set_time_scale", None) if time_hint is not None else None
    preview_times = getattr(controller, "preview_times", None)
    if preview_times is not None:
        preview_times = np.asarray(preview_times, float).ravel()
    has_state = hasattr(plant, "state")
    telemetry = getattr(plant, "telemetry", None)
    stop = getattr(plant, "stop", None)

    if initial_temperatures is None and x0 is not None:
        initial_temperatures = np.asarray(x0, float)[4:4 + n_heat]
    if initial_temperatures is None and memory is not None:
        initial_temperatures = memory.recall(guard)
    guard.reset(initial_temperatures)
    controller.reset()
    seed_t = getattr(controller, "seed_temperatures", None)
    if seed_t is not None and initial_temperatures is not None:
        seed_t(guard.temperatures.copy())

    rows = n + 1
    T_all = dt * np.arange(rows)
    ref_shape = (rows,) if n_mod == 1 else (rows, n_mod)
    ref_th, ref_ph = (_module_refs(v, ref_shape) for v in reference.at(T_all))
    X = np.full((rows, 7 * n_mod), np.nan)
    M = np.full((rows, 2 * n_mod), np.nan)
    U, Ureq, Test = np.zeros((rows, n_ch)), np.zeros((rows, n_ch)), np.zeros((rows, n_heat))
    solve, call = np.zeros(rows), np.zeros(rows)
    status: list[Status] = []
    events: list[LoopEvent] = []
    extra_cols: dict[str, np.ndarray] = {}
    times = np.zeros(rows)
    stop_reason = STOP_COMPLETED
    next_progress, next_save = 0.0, 1.0
    k = 0  # rows written
    zero = np.zeros(n_ch)

    R = np.zeros((rows, 2 * n_mod))

    def record(kk: int, idx: int, meas: np.ndarray) -> None:
        times[kk] = idx * dt
        if n_mod > 1:
            if idx < rows:
                R[kk, 0::2], R[kk, 1::2] = ref_th[idx], ref_ph[idx]
            else:
                rt, rp = reference.at(np.asarray(idx * dt))
                R[kk, 0::2], R[kk, 1::2] = (_module_refs(v, (1, n_mod))[0] for v in (rt, rp))
        elif idx < rows:
            R[kk] = ref_th[idx], ref_ph[idx]
        else:
            rt, rp = reference.at(np.asarray(idx * dt))
            R[kk] = float(rt), float(rp)
        M[kk] = meas
        if has_state:
            X[kk] = plant.state
        Test[kk] = guard.temperatures
        if telemetry is not None:
            for name, v in telemetry().items():
                col = extra_cols.get(name)
                if col is None:
                    col = extra_cols[name] = np.full(rows, np.nan)
                col[kk] = v

    try:
        meas = np.asarray(plant.reset(x0) if x0 is not None else plant.reset(), float)
    except KeyboardInterrupt:
        if stop is not None:
            stop()
        raise LoopError("run_closed_loop: interrupted before the first period") from None
    except Exception as exc:
        if stop is not None:
            stop()
        raise LoopError(f"the plant failed to start: {type(exc).__name__}: {exc}") from exc
    # the preview of _PREVIEW_BLOCK periods at a time, in one call of `reference.at`
    n_prev = 0 if preview_times is None else preview_times.size
    block_start, block_end, block = 0, 0, np.zeros((0, n_prev, 2))
    try:
        while k < n:
            idx = int(round(plant.t / dt))
            if idx >= n:  # the rig skipped past the end (deadline misses)
                break
            t = idx * dt
            record(k, idx, meas)
            preview = None
            if preview_times is not None:
                if not block_start <= idx < block_end:
                    block_start, block_end = idx, min(idx + _PREVIEW_BLOCK, n)
                    ids = np.arange(block_start, block_end)
                    pth, pph = reference.at(((ids * dt)[:, None] + preview_times).ravel())
                    if n_mod == 1:
                        block = np.stack([np.asarray(pth, float), np.asarray(pph, float)],
                                         axis=-1).reshape(ids.size, n_prev, 2)
                    else:
                        ps = (ids.size * n_prev, n_mod)
                        block = np.stack([_module_refs(pth, ps), _module_refs(pph, ps)],
                                         axis=-1).reshape(ids.size, n_prev, n_mod, 2)
                preview = block[idx - block_start].copy()
            if n_mod == 1:
                ref = Reference(float(ref_th[idx]), float(ref_ph[idx]), preview)
            else:
                ref = Reference(ref_th[idx].copy(), ref_ph[idx].copy(), preview)
            c0 = time.perf_counter()
            hint = None
            try:
                rec: StepRecord = controller(t, meas, ref)
                if time_hint is not None:
                    hint = time_hint()
                try:
                    u = _controller_u(rec, n_ch)
                except ValueError as exc:
                    raise _InvalidOutputError(str(exc)) from None
                stat, st = rec.status, float(rec.solve_time_s)
                if not all(map(math.isfinite, u.tolist())):
                    events.append(LoopEvent(k, t, EventKind.NONFINITE_OUTPUT,
                                            f"controller returned u = {u.tolist()}; the guard "
                                            f"sends 0 W on the non-finite channels"))
            except _InvalidOutputError as exc:
                events.append(LoopEvent(k, t, EventKind.INVALID_OUTPUT, str(exc)))
                u, stat, st = zero, Status.FALLBACK_ZERO, 0.0
            except Exception as exc:  # noqa: BLE001 - any controller failure -> zero power
                events.append(LoopEvent(k, t, EventKind.CONTROLLER_EXCEPTION,
                                        f"{type(exc).__name__}: {exc}"))
                u, stat, st = zero, Status.FALLBACK_ZERO, 0.0
            call[k] = time.perf_counter() - c0
            solve[k] = st
            status.append(stat)
            Ureq[k] = u
            if learns is not None:
                learns(hint)  # a failed controller (hint None): the guard's own model
            applied = np.asarray(plant.apply(guard.filter(u)), float)
            U[k] = applied
            guard.advance(applied)
            if applied_hook is not None:
                applied_hook(applied)
            k += 1  # period k - 1 is complete: a failing observer cannot lose it
            if observers:
                row = _row(k - 1, X, M, ref_th[idx], ref_ph[idx], U, Ureq, Test, stat, st,
                           call[k - 1], extra_cols, t, has_state, n_mod, n_fans)
                for ob in observers:
                    ob.on_period(row)
            if on_progress is not None and t >= next_progress:
                on_progress(t, n * dt)
                next_progress = t + 0.01 * n * dt
            if memory is not None and t >= next_save:
                memory.save(guard.temperatures)
                next_save = t + 1.0
            meas = np.asarray(plant.advance(), float)
    except KeyboardInterrupt:
        stop_reason = STOP_INTERRUPTED
    except Exception as exc:  # noqa: BLE001 - a failing plant ends the run cleanly
        stop_reason = f"{type(exc).__name__}: {exc}"
    finally:
        if stop is not None:
            stop()
        if memory is not None:
            memory.save(guard.temperatures)
    if k == 0:
        raise LoopError(f"the run ended before its first period: {stop_reason}")
    # final row: the last measurement, with zero power from there on
    idx_end = max(int(round(plant.t / dt)), int(round(times[k - 1] / dt)) + 1)
    record(k, idx_end, meas)
    status.append(status[-1])
    end = k + 1
    info = {"controller": type(controller).__name__, "reference": repr(reference),
            "dt_s": dt, "duration_s": n * dt, "plant_params": _describe(plant),
            "model_params": _describe(controller)}
    info.update(meta or {})
    diagnostics = getattr(plant, "diagnostics", None)
    res = ClosedLoopResult(
        times[:end].copy(), X[:end], M[:end], R[:end], U[:end], Ureq[:end], Test[:end],
        status, solve[:end], call[:end], events, has_state,
        {k_: v for k_, v in info.items() if v is not None}, stop_reason, guard.clip_count,
        {name: col[:end] for name, col in extra_cols.items()},
        diagnostics() if diagnostics is not None else {}, n_fans)
    for ob in observers:
        on_end = getattr(ob, "on_end", None)
        if on_end is not None:
            on_end(res)
    return res


def _row(k: int, X: np.ndarray, M: np.ndarray, rth: Any, rph: Any, U: np.ndarray,
         Ureq: np.ndarray, Test: np.ndarray, stat: Status, solve: float, call: float,
         extra: dict[str, np.ndarray], t: float, has_state: bool, n_mod: int,
         n_fans: int = 0) -> dict[str, float]:
    """One log row (file units) of period ``k`` (``rth``, ``rph``: (n,) for n > 1)."""
    n_heat = U.shape[1] - n_fans
    row: dict[str, float] = {"t_s": t}
    if has_state:
        x = X[k]
        if n_mod == 1:
            row.update({"theta_deg": x[0] * _RAD2DEG, "phi_deg": x[1] * _RAD2DEG,
                        "dtheta_deg_s": x[2] * _RAD2DEG, "dphi_deg_s": x[3] * _RAD2DEG})
        for m in range(n_mod if n_mod > 1 else 0):
            row[f"theta{m + 1}_deg"] = x[2 * m] * _RAD2DEG
            row[f"phi{m + 1}_deg"] = x[2 * m + 1] * _RAD2DEG
            row[f"dtheta{m + 1}_deg_s"] = x[2 * n_mod + 2 * m] * _RAD2DEG
            row[f"dphi{m + 1}_deg_s"] = x[2 * n_mod + 2 * m + 1] * _RAD2DEG
        for i in range(n_heat):
            row[f"T{i + 1}_C"] = x[4 * n_mod + i]
    for m in range(n_mod):
        sfx = "" if n_mod == 1 else str(m + 1)
        row[f"meas_theta{sfx}_deg"] = M[k, 2 * m] * _RAD2DEG
        row[f"meas_phi{sfx}_deg"] = M[k, 2 * m + 1] * _RAD2DEG
    if n_mod == 1:
        row["ref_theta_deg"] = rth * _RAD2DEG
        row["ref_phi_deg"] = rph * _RAD2DEG
    else:
        for m in range(n_mod):
            row[f"ref_theta{m + 1}_deg"] = float(rth[m]) * _RAD2DEG
            row[f"ref_phi{m + 1}_deg"] = float(rph[m]) * _RAD2DEG
    for i in range(n_heat):
        row[f"P{i + 1}_W"] = U[k, i]
    for i in range(n_heat):
        row[f"P{i + 1}_req_W"] = Ureq[k, i]
    for j in range(n_fans):
        row[f"fan{j + 1}_duty"] = U[k, n_heat + j]
    for j in range(n_fans):
        row[f"fan{j + 1}_req_duty"] = Ureq[k, n_heat + j]
    for i in range(n_heat):
        row[f"T{i + 1}_est_C"] = Test[k, i]
    row["status_code"] = STATUS_CODES[stat]
    row["solve_time_s"] = solve
    row["call_time_s"] = call
    for name, col in extra.items():
        row[name] = col[k]
    return row
