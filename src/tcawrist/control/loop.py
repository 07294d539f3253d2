"""The closed loop: measure -> reference -> controller -> thermal guard -> plant, per period.

:func:`run_closed_loop` drives any :class:`~tcawrist.control.base.Controller` against any
plant with ``reset``/``step``/``dt`` (simulated or hardware). A controller that raises
does not stop the run: that period gets zero power, ``Status.FALLBACK_ZERO`` and an entry
in :attr:`ClosedLoopResult.events`. Every request passes through a
:class:`~tcawrist.control.safety.ThermalGuard`.

The log has one row per control instant ``t_k = k dt`` (``k = 0..n``): the state and the
measurement at ``t_k``, the reference at ``t_k`` and the powers applied from ``t_k`` on
(the last row repeats the last powers, as in :class:`~tcawrist.sim.SimResult`).
"""

from __future__ import annotations

import math
import time
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tcawrist.control.base import Controller, Reference, Status, StepRecord
from tcawrist.control.metrics import TrackingMetrics, tracking_metrics
from tcawrist.control.references import Trajectory, top_view
from tcawrist.control.safety import ThermalGuard
from tcawrist.sim.result import SimResult, write_columns

__all__ = ["LoopEvent", "ClosedLoopResult", "run_closed_loop", "settled_rest_state",
           "STATUS_CODES"]

#: Integer code of each status in the log's ``status_code`` column.
STATUS_CODES: dict[Status, int] = {s: i for i, s in enumerate(Status)}
_RAD2DEG = 180 / math.pi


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
        ``"controller_exception"``, ``"invalid_output"`` (not 3 powers: zero power) or
        ``"nonfinite_output"`` (NaN/inf powers: the guard sends 0 W on those channels).
    message
        What happened.
    """

    step: int
    t: float
    kind: str
    message: str


@dataclass
class ClosedLoopResult:
    """Log of one closed-loop run (SI units; ``n + 1`` rows).

    Attributes
    ----------
    t : ndarray (n+1,)
        Time (s).
    x : ndarray (n+1, 7)
        True polar state from ``plant.state`` (rad, rad/s, °C); for a plant without one,
        the measured pose, NaN velocities and the guard's temperature estimate.
    measurement : ndarray (n+1, 2)
        Measured ``(theta, phi)`` (rad).
    reference : ndarray (n+1, 2)
        Reference ``(theta, phi)`` (rad).
    u : ndarray (n+1, 3)
        Powers sent (W), after the guard.
    u_requested : ndarray (n+1, 3)
        Powers the controller asked for (W; zero after an exception).
    temperature_estimate : ndarray (n+1, 3)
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

    # ------------------------------------------------------------------ views
    @property
    def pose(self) -> np.ndarray:
        """Achieved ``(theta, phi)`` (rad): true pose if known, else the measurement."""
        return self.x[:, :2] if self.has_true_state else self.measurement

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

    def sim_result(self) -> SimResult:
        """The state/input part as a :class:`~tcawrist.sim.SimResult`."""
        return SimResult(self.t, self.x, self.u, dict(self.meta))

    def columns(self) -> dict[str, np.ndarray]:
        """All log columns in file units (degrees, W, °C, s)."""
        cols = self.sim_result().columns()
        cols["meas_theta_deg"] = self.measurement[:, 0] * _RAD2DEG
        cols["meas_phi_deg"] = self.measurement[:, 1] * _RAD2DEG
        cols["ref_theta_deg"] = self.reference[:, 0] * _RAD2DEG
        cols["ref_phi_deg"] = self.reference[:, 1] * _RAD2DEG
        for i in range(3):
            cols[f"P{i + 1}_req_W"] = self.u_requested[:, i]
        for i in range(3):
            cols[f"T{i + 1}_est_C"] = self.temperature_estimate[:, i]
        cols["status_code"] = np.array([STATUS_CODES[s] for s in self.status], float)
        cols["solve_time_s"] = self.solve_time_s
        cols["call_time_s"] = self.call_time_s
        return cols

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
        """Metrics (degrees), limits reached and events, JSON-ready."""
        m = self.metrics.to_dict(degrees=True)
        counts = {s.value: int(sum(1 for x in self.status[:-1] if x is s)) for s in Status}
        return {
            "metrics": m,
            "metrics_source": "true state" if self.has_true_state else "measurement",
            "max_power_W": float(np.max(self.u)),
            "min_power_W": float(np.min(self.u)),
            "max_temperature_C": float(np.nanmax(self.x[:, 4:7])),
            "max_temperature_estimate_C": float(np.max(self.temperature_estimate)),
            "energy_J": float(np.sum(self.u[:-1]) * (self.t[1] - self.t[0])) if len(self.t) > 1
            else 0.0,
            "status_counts": counts,
            "mean_solve_time_s": float(np.mean(self.solve_time_s[:-1])) if len(self.t) > 1
            else 0.0,
            "max_call_time_s": float(np.max(self.call_time_s)),
            "events": [e.__dict__ for e in self.events],
            "meta": {k: (v if isinstance(v, int | float | str | bool) else str(v))
                     for k, v in self.meta.items()},
        }

    def top_view_plot(self, path: str | Path, title: str | None = None,
                      boundary: np.ndarray | None = None) -> Path:
        """Reference vs achieved pose in the top-view plane (degrees), as a PNG.

        Parameters
        ----------
        path
            Output file.
        title
            Figure title.
        boundary
            Optional top-view polygon (rad), e.g. :attr:`ReachReport.boundary`, drawn
            dotted.
        """
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        path = Path(path)
        rx, ry = top_view(self.reference[:, 0], self.reference[:, 1])
        ax_, ay_ = top_view(self.pose[:, 0], self.pose[:, 1])
        fig, ax = plt.subplots(figsize=(5.5, 5.5))
        if boundary is not None:
            b = np.vstack([boundary, boundary[:1]]) * _RAD2DEG
            ax.plot(b[:, 0], b[:, 1], ":", color="0.5", lw=1, label="reachable (static)")
        ax.plot(rx * _RAD2DEG, ry * _RAD2DEG, "--", color="k", lw=1.2, label="reference")
        ax.plot(ax_ * _RAD2DEG, ay_ * _RAD2DEG, "-", color="tab:red", lw=1.2,
                label="achieved" if self.has_true_state else "measured")
        ax.plot([0], [0], "+", color="0.4")
        ax.set_xlabel(r"$\theta\cos\varphi$ (°)")
        ax.set_ylabel(r"$\theta\sin\varphi$ (°)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
        if title:
            ax.set_title(title, fontsize=10)
        fig.tight_layout()
        fig.savefig(path, dpi=120)
        plt.close(fig)
        return path


def settled_rest_state(model: Any) -> np.ndarray:
    """Polar state at rest at the static equilibrium with every TCA at ambient temperature.

    The nominal wrist is straight there; a twin with per-TCA stiffness spread is not
    (the ``twin`` preset rests at about 0.7°), and a run started straight would begin with
    that swing. A real rig sits at this state before a run.
    """
    from tcawrist.control.references import static_pose

    t_amb = model.params.environment.ambient_C
    tx, ty = static_pose(model, [t_amb] * 3)
    theta = 2 * math.asin(min(1.0, math.hypot(tx, ty)))
    if theta < 1e-9:  # straight: the direction is undefined, use 0 as pose_from_tilt does
        return model.rest_state(0.0, 0.0)
    return model.rest_state(theta, math.atan2(ty, tx) % (2 * math.pi))


def _default_guard(controller: Controller, plant: Any, dt: float) -> ThermalGuard:
    for owner in (controller, plant):
        model = getattr(owner, "model", None)
        if model is not None and hasattr(model, "params"):
            return ThermalGuard(model.params, dt)
    raise ValueError("run_closed_loop: neither the controller nor the plant has a model "
                     "with parameters; pass guard=ThermalGuard(params, dt)")


def _check_u(u: Any) -> np.ndarray:
    arr = np.asarray(u, dtype=float)
    if arr.shape != (3,):
        raise ValueError(f"controller returned u of shape {arr.shape}, expected (3,)")
    return arr


def run_closed_loop(controller: Controller, plant: Any, reference: Trajectory,
                    duration: float, guard: ThermalGuard | None = None,
                    progress: bool = False, x0: np.ndarray | None = None) -> ClosedLoopResult:
    """Run a controller against a plant along a reference.

    Parameters
    ----------
    controller
        Any :class:`~tcawrist.control.base.Controller`; if it has ``preview_times``
        (future offsets in s), the :class:`~tcawrist.control.base.Reference` it gets
        carries the reference at ``t + preview_times`` as ``preview``.
    plant
        ``reset(x0) -> (theta, phi)``, ``step(u) -> (theta, phi)``, ``dt``; ``state``
        (true polar state) is logged when present.
    reference
        The trajectory (``at(t)``).
    duration
        Simulated time (s), rounded to whole periods of ``plant.dt``.
    guard
        Thermal guard; default: one built from the controller's model's parameters
        (else the plant's), with the plant's ``dt``.
    progress
        Show a progress bar.
    x0
        Initial true state of a simulated plant (default: at rest, straight, ambient);
        its temperatures also initialise the guard.

    Returns
    -------
    ClosedLoopResult
    """
    dt = float(plant.dt)
    if not math.isclose(float(controller.dt), dt, rel_tol=1e-9):
        raise ValueError(f"run_closed_loop: controller dt = {controller.dt} s differs from "
                         f"plant dt = {dt} s")
    if not duration > 0:
        raise ValueError(f"run_closed_loop: duration must be > 0 s, got {duration}")
    n = int(round(duration / dt))
    if n < 1:
        raise ValueError(f"run_closed_loop: duration {duration} s is shorter than one period "
                         f"({dt} s)")
    guard = guard if guard is not None else _default_guard(controller, plant, dt)
    preview_times = getattr(controller, "preview_times", None)
    if preview_times is not None:
        preview_times = np.asarray(preview_times, float).ravel()

    controller.reset()
    meas = plant.reset(x0) if x0 is not None else plant.reset()
    guard.reset(None if x0 is None else np.asarray(x0, float)[4:7])
    has_state = hasattr(plant, "state")

    t_all = dt * np.arange(n + 1)
    X = np.full((n + 1, 7), np.nan)
    M, R = np.zeros((n + 1, 2)), np.zeros((n + 1, 2))
    U, Ureq, Test = np.zeros((n + 1, 3)), np.zeros((n + 1, 3)), np.zeros((n + 1, 3))
    solve, call = np.zeros(n + 1), np.zeros(n + 1)
    status: list[Status] = []
    events: list[LoopEvent] = []
    ref_th, ref_ph = reference.at(t_all)

    def record_state(k: int, m: tuple[float, float]) -> None:
        M[k] = m
        if has_state:
            X[k] = plant.state
        else:
            X[k, :2] = m
            X[k, 4:7] = guard.temperatures
        Test[k] = guard.temperatures
        R[k] = ref_th[k], ref_ph[k]

    bar: Any = nullcontext()
    if progress:
        from tcawrist.cli.progress import make_progress

        bar = make_progress()
    with bar as pb:
        task = pb.add_task("closed loop", total=n * dt) if progress else None
        for k in range(n):
            t = float(t_all[k])
            record_state(k, meas)
            preview = None
            if preview_times is not None:
                pth, pph = reference.at(t + preview_times)
                preview = np.column_stack([pth, pph])
            ref = Reference(float(ref_th[k]), float(ref_ph[k]), preview)
            c0 = time.perf_counter()
            try:
                rec: StepRecord = controller(t, (float(meas[0]), float(meas[1])), ref)
                u = _check_u(rec.u)
                stat, st = rec.status, float(rec.solve_time_s)
                if not np.all(np.isfinite(u)):
                    events.append(LoopEvent(k, t, "nonfinite_output",
                                            f"controller returned u = {u.tolist()}; the guard "
                                            f"sends 0 W on the non-finite channels"))
            except Exception as exc:  # noqa: BLE001 - any controller failure -> zero power
                kind = ("invalid_output" if isinstance(exc, ValueError)
                        and "controller returned u" in str(exc) else "controller_exception")
                events.append(LoopEvent(k, t, kind, f"{type(exc).__name__}: {exc}"))
                u, stat, st = np.zeros(3), Status.FALLBACK_ZERO, 0.0
            call[k] = time.perf_counter() - c0
            solve[k] = st
            status.append(stat)
            Ureq[k] = u
            U[k] = guard.apply(u)
            meas = plant.step(U[k])
            if progress and (k % 10 == 9 or k == n - 1):
                pb.update(task, completed=(k + 1) * dt)
    record_state(n, meas)
    U[n], Ureq[n], solve[n], call[n] = U[n - 1], Ureq[n - 1], solve[n - 1], call[n - 1]
    status.append(status[-1])
    meta = {"controller": type(controller).__name__, "reference": repr(reference),
            "dt_s": dt, "duration_s": n * dt}
    model = getattr(plant, "model", None)
    if model is not None and hasattr(model, "params"):
        meta["plant_params"] = model.params.name
    cmodel = getattr(controller, "model", None)
    if cmodel is not None and hasattr(cmodel, "params"):
        meta["model_params"] = cmodel.params.name
    return ClosedLoopResult(t_all, X, M, R, U, Ureq, Test, status, solve, call, events,
                            has_state, meta)
