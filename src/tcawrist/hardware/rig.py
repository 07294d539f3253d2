"""The physical rig as a plant, in real time, and the closed-loop run over it.

:class:`RigPlant` implements the plant interface of :class:`tcawrist.sim.plant.Plant`
(``dt``, ``reset() -> (theta, phi)``, ``step(u) -> (theta, phi)``) over a
:class:`~tcawrist.hardware.link.RigLink`: ``step`` sends the powers at once, sleeps until
the next period boundary and returns the calibrated pose of the latest IMU sample. It
keeps timing statistics (period jitter, wake-up lateness, deadline misses) and raises
:class:`StaleImuError` when the pose it would return is older than ``stale_s``.

:func:`run_rig` is the rig's closed loop (measure -> reference -> controller -> thermal
guard -> link), with one crash-safe log line per period
(:class:`~tcawrist.hardware.runlog.RunLog`). It ends the run cleanly on Ctrl-C, on any
exception, on a lost port that does not come back and on a stale IMU: zero power is
commanded, then STOP (the caller's ``with link:`` does that), and the firmware's 500 ms
command watchdog is the last line of defence.

Time scaling: against the emulator running ``speed`` times faster than real time, pass
``time_scale=speed``: the wall-clock period is ``dt / time_scale``, and device-side ages
are in emulated time.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tcawrist.hardware import protocol as proto
from tcawrist.hardware.link import LinkLostError, N100Reader, RigError, RigLink
from tcawrist.hardware.orientation import Calibration

__all__ = [
    "StaleImuError",
    "TimingStats",
    "timing_stats",
    "RigPlant",
    "RigRunResult",
    "run_rig",
    "STOP_COMPLETED",
]

STOP_COMPLETED = "completed"
#: With ``time_scale > 1`` (an emulator faster than real time), host-side telemetry ages
#: below this wall time are never "stale": OS scheduling noise of a loaded machine would
#: otherwise look like a stalled device (s). Not used in real time.
MIN_STALE_WALL_S = 0.2


class StaleImuError(RigError):
    """The IMU pose is too old to control on."""


@dataclass(frozen=True)
class TimingStats:
    """Period jitter of a real-time loop (wall seconds).

    Attributes
    ----------
    nominal_s
        Nominal wall period.
    n
        Periods measured.
    p50_s, p99_s, max_s
        Quantiles of ``|actual period - nominal|``.
    late_p50_s, late_p99_s
        Quantiles of the wake-up lateness after the period boundary.
    deadline_misses
        Periods skipped because a step started after its boundary had passed.
    device_clock_ratio
        Device time elapsed / (host time elapsed x time scale) over the run, from the
        telemetry's ``time_ms``: 1 when the device keeps time (an emulator that cannot keep
        up, or a USB link that stalls, shows up as < 1). NaN if unknown.
    """

    nominal_s: float
    n: int
    p50_s: float
    p99_s: float
    max_s: float
    late_p50_s: float
    late_p99_s: float
    deadline_misses: int
    device_clock_ratio: float = math.nan

    def to_dict(self) -> dict[str, float | int]:
        """JSON-ready, in milliseconds."""
        return {"nominal_period_ms": 1e3 * self.nominal_s, "periods": self.n,
                "jitter_p50_ms": 1e3 * self.p50_s, "jitter_p99_ms": 1e3 * self.p99_s,
                "jitter_max_ms": 1e3 * self.max_s, "late_p50_ms": 1e3 * self.late_p50_s,
                "late_p99_ms": 1e3 * self.late_p99_s, "deadline_misses": self.deadline_misses,
                "device_clock_ratio": self.device_clock_ratio}


def timing_stats(periods_s: Any, lates_s: Any, nominal_s: float,
                 deadline_misses: int = 0, device_clock_ratio: float = math.nan) -> TimingStats:
    """Summarise measured periods and wake-up lateness (s) against the nominal period."""
    p = np.abs(np.asarray(periods_s, float) - nominal_s)
    late = np.asarray(lates_s, float)
    if p.size == 0:
        return TimingStats(nominal_s, 0, math.nan, math.nan, math.nan, math.nan, math.nan,
                           deadline_misses, device_clock_ratio)
    return TimingStats(nominal_s, int(p.size), float(np.percentile(p, 50)),
                       float(np.percentile(p, 99)), float(p.max()),
                       float(np.percentile(late, 50)) if late.size else math.nan,
                       float(np.percentile(late, 99)) if late.size else math.nan,
                       deadline_misses, device_clock_ratio)


class RigPlant:
    """The rig as a real-time plant.

    Parameters
    ----------
    link
        An open :class:`~tcawrist.hardware.link.RigLink`.
    calibration
        IMU calibration (rest pose and mounting offset).
    dt
        Control period (s, device time).
    time_scale
        Device seconds per wall second (1 on the real rig; the emulator's ``speed``).
    stale_s
        Largest accepted age of the pose (device s): the firmware's IMU age, and the age
        of the latest telemetry frame on the host (which, with ``time_scale > 1``, is
        never stale below :data:`MIN_STALE_WALL_S` of wall time).
    reconnect_s
        After a lost port, try to reopen it for this long (0: end at once).
    imu
        Optional :class:`~tcawrist.hardware.link.N100Reader` when the N100 is wired to
        the PC; its frames are used instead of the firmware's, and the firmware's
        IMU_STALE flag is ignored.
    spin_s
        Busy-wait this long before each boundary instead of sleeping (wall s), for a
        tighter period.
    model
        Optional model (its parameters build the default thermal guard).

    Attributes
    ----------
    t : float
        Nominal time of the latest sample, ``k dt`` (s).
    commanded_W : ndarray (3,)
        Last powers sent (W, after the duty cap).
    events : list of str
        What happened (deadline misses, reconnects, reboots).
    """

    def __init__(self, link: RigLink, calibration: Calibration, dt: float, *,
                 time_scale: float = 1.0, stale_s: float = 0.1, reconnect_s: float = 3.0,
                 imu: N100Reader | None = None, spin_s: float = 0.001,
                 model: Any = None) -> None:
        if not dt > 0:
            raise ValueError(f"RigPlant: dt must be > 0 s, got {dt}")
        if not (math.isfinite(time_scale) and time_scale > 0):
            raise ValueError(f"RigPlant: time_scale must be > 0, got {time_scale}")
        self.link, self.calibration, self.imu = link, calibration, imu
        self.dt = float(dt)
        self.time_scale = float(time_scale)
        self.period_wall = self.dt / self.time_scale
        self.stale_s, self.reconnect_s, self.spin_s = float(stale_s), float(reconnect_s), spin_s
        self._stale_floor = MIN_STALE_WALL_S if self.time_scale > 1 else 0.0
        if model is not None:
            self.model = model
        self.t = 0.0
        self.k = 0
        self.commanded_W = np.zeros(3)
        self.events: list[str] = []
        self.deadline_misses = 0
        self.periods: list[float] = []
        self.lates: list[float] = []
        self.last_age_s = math.nan
        self.last_faults = 0
        self._t0 = math.nan
        self._prev_wake = math.nan
        self._clock0: tuple[float, float] | None = None
        self._reconnects0 = 0

    # ------------------------------------------------------------------ pose
    def _pose_now(self) -> tuple[float, float]:
        now = time.monotonic()
        if self.imu is not None:
            if self.imu.lost:
                raise StaleImuError(f"IMU port {self.imu.port} lost: {self.imu.lost}")
            ahrs, t_rx = self.imu.latest()
            age = (now - t_rx) * self.time_scale
            tel, _ = self.link.latest()
            self.last_faults = int(tel.faults) if tel is not None else 0
            if ahrs is None or (age > self.stale_s and now - t_rx > self._stale_floor):
                raise StaleImuError(f"IMU on {self.imu.port}: no AHRS frame for "
                                    f"{1e3 * age:.0f} ms (limit {1e3 * self.stale_s:.0f} ms)")
            self.last_age_s = age
            return self.calibration.pose(ahrs.quaternion)
        tel, t_rx = self.link.latest()
        if tel is None:
            raise StaleImuError(f"rig port {self.link.port}: no telemetry received")
        host_age_wall = now - t_rx
        host_age = host_age_wall * self.time_scale
        dev_age = tel.imu_age_ms / 1e3 if tel.imu_age_ms != 0xFFFF else math.inf
        self.last_faults = int(tel.faults)
        age = host_age + dev_age
        if host_age > self.stale_s and host_age_wall > self._stale_floor:
            raise StaleImuError(f"rig port {self.link.port}: no telemetry for "
                                f"{1e3 * host_age:.0f} ms (limit {1e3 * self.stale_s:.0f} ms)")
        if dev_age > self.stale_s or tel.faults & proto.FaultFlag.IMU_STALE:
            what = "never" if math.isinf(dev_age) else f"{1e3 * dev_age:.0f} ms ago"
            raise StaleImuError(f"IMU stale: the firmware's last N100 frame was {what} "
                                f"(limit {1e3 * self.stale_s:.0f} ms); check the N100 wiring "
                                f"(RX1 = D19 via the level shifter) and its baud rate (115200)")
        self.last_age_s = age
        return self.calibration.pose(tel.quaternion)

    def wait_first_sample(self, timeout_s: float = 1.0) -> None:
        """Block until a fresh pose is available (raises :class:`StaleImuError` if not)."""
        end = time.monotonic() + timeout_s
        while True:
            try:
                self._pose_now()
                return
            except StaleImuError:
                if time.monotonic() > end:
                    raise
            time.sleep(0.005)

    # ------------------------------------------------------------------ plant API
    def reset(self, x0: np.ndarray | None = None) -> tuple[float, float]:
        """Command zero power, wait for a fresh pose, start the clock; return the pose."""
        if x0 is not None:
            raise ValueError("RigPlant.reset: the rig's state cannot be set (x0 must be None)")
        self._ensure_link()
        self.commanded_W = self.link.set_powers(np.zeros(3))
        self.wait_first_sample(max(1.0, 20 * self.period_wall))
        self.k, self.t = 0, 0.0
        self.deadline_misses = 0
        self.periods.clear()
        self.lates.clear()
        self._t0 = self._prev_wake = time.monotonic()
        self._clock0 = self._device_clock()
        self._reconnects0 = self.link.stats.reconnects
        return self._pose_now()

    def _ensure_link(self) -> None:
        link = self.link
        if link.lost is not None:
            why = link.lost
            if self.reconnect_s <= 0:
                raise LinkLostError(f"rig port {link.port} lost: {why}")
            self.events.append(f"t={self.t:.2f}s: port lost ({why}); reconnecting for up to "
                               f"{self.reconnect_s:g} s")
            link.reconnect(self.reconnect_s)  # raises LinkLostError if it does not return
            self.events.append(f"t={self.t:.2f}s: reconnected")
            self.wait_first_sample(max(1.0, 20 * self.period_wall))
        elif link.take_reboot_flag():
            self.events.append(f"t={self.t:.2f}s: device rebooted; caps restored")
            link.rehandshake_after_reboot()

    def step(self, u: np.ndarray) -> tuple[float, float]:
        """Send ``u`` (W) now, wait for the next period boundary, return the pose there.

        The same as :meth:`send` followed by :meth:`wait_next`.

        Raises
        ------
        LinkLostError
            The port is gone and did not come back within ``reconnect_s``.
        StaleImuError
            The pose is older than ``stale_s``.
        """
        self.send(u)
        return self.wait_next()

    def send(self, u: np.ndarray) -> np.ndarray:
        """Command ``u`` (W) at once; returns the powers commanded after the duty cap (W)."""
        self._ensure_link()
        try:
            self.commanded_W = self.link.set_powers(u)
        except LinkLostError:
            self._ensure_link()  # reconnect (or raise) and resend once
            self.commanded_W = self.link.set_powers(u)
        return self.commanded_W

    def wait_next(self) -> tuple[float, float]:
        """Sleep until the next period boundary; return the pose there (see :meth:`step`)."""
        boundary = self._t0 + (self.k + 1) * self.period_wall
        now = time.monotonic()
        if now > boundary:  # this step started after its boundary: skip periods
            missed = int((now - boundary) // self.period_wall) + 1
            self.deadline_misses += missed
            self.k += missed
            boundary = self._t0 + (self.k + 1) * self.period_wall
        while True:
            left = boundary - time.monotonic()
            if left <= 0:
                break
            if left > self.spin_s:
                time.sleep(left - self.spin_s)
        wake = time.monotonic()
        self.periods.append(wake - self._prev_wake)
        self.lates.append(wake - boundary)
        self._prev_wake = wake
        self.k += 1
        self.t = self.k * self.dt
        if self.link.lost is not None:
            self._ensure_link()
        return self._pose_now()

    def _device_clock(self) -> tuple[float, float] | None:
        tel, t_rx = self.link.latest()
        return None if tel is None else (t_rx, tel.time_ms / 1e3)

    def timing(self) -> TimingStats:
        """Period jitter, deadline misses and device clock rate so far."""
        ratio = math.nan
        end = self._device_clock()
        if self._clock0 is not None and end is not None and self.link.stats.reconnects == \
                self._reconnects0 and end[0] - self._clock0[0] > 0.5 * self.period_wall:
            ratio = (end[1] - self._clock0[1]) / ((end[0] - self._clock0[0]) * self.time_scale)
        return timing_stats(self.periods, self.lates, self.period_wall, self.deadline_misses,
                            ratio)


# ====================================================================== closed loop
@dataclass
class RigRunResult:
    """Outcome of :func:`run_rig`.

    Attributes
    ----------
    result : ClosedLoopResult
        The run as a closed-loop log (measured pose, guard temperatures), for metrics,
        ``summary()`` and ``top_view_plot()``.
    stop_reason : str
        ``"completed"``, ``"interrupted"`` or the error that ended the run.
    timing : TimingStats
        Period jitter.
    link : dict
        Link counters.
    events : list of str
        Notable events.
    """

    result: Any
    stop_reason: str
    timing: TimingStats
    link: dict[str, Any] = field(default_factory=dict)
    events: list[str] = field(default_factory=list)

    @property
    def completed(self) -> bool:
        """Whether the run lasted its whole duration."""
        return self.stop_reason == STOP_COMPLETED

    def summary(self) -> dict[str, Any]:
        """The closed-loop summary plus stop reason, timing and link health."""
        s = self.result.summary()
        s.update({"stop_reason": self.stop_reason, "timing": self.timing.to_dict(),
                  "link": self.link, "rig_events": list(self.events)})
        return s


def run_rig(controller: Any, plant: RigPlant, reference: Any, duration: float, *,
            log: Any = None, guard: Any = None,
            on_period: Callable[[dict[str, Any]], None] | None = None) -> RigRunResult:
    """Closed loop on the rig; ends cleanly on any failure.

    Parameters
    ----------
    controller
        A :class:`~tcawrist.control.base.Controller` with ``dt == plant.dt``.
    plant
        The :class:`RigPlant` (link open).
    reference
        Trajectory (``at(t) -> (theta, phi)``).
    duration
        Run length (s), rounded to whole periods.
    log
        Optional :class:`~tcawrist.hardware.runlog.RunLog` (one line per period, plus a
        final line with zero power and ``status_code = -1``).
    guard
        :class:`~tcawrist.control.safety.ThermalGuard` (default: from the controller's
        model parameters).
    on_period
        Called with the row of each period (for a live status display).

    Returns
    -------
    RigRunResult
        Also when the run ended early; :class:`KeyboardInterrupt` ends the run with
        ``stop_reason = "interrupted"``. The caller must still shut the link down
        (``with link:``), which commands zero power and STOP.
    """
    from tcawrist.control.base import Reference, Status
    from tcawrist.control.loop import STATUS_CODES, ClosedLoopResult, LoopEvent
    from tcawrist.control.safety import ThermalGuard

    dt = plant.dt
    if not math.isclose(float(controller.dt), dt, rel_tol=1e-9):
        raise ValueError(f"run_rig: controller dt = {controller.dt} s differs from the rig's "
                         f"dt = {dt} s")
    n = int(round(duration / dt))
    if n < 1:
        raise ValueError(f"run_rig: duration {duration} s is shorter than one period ({dt} s)")
    if guard is None:
        model = getattr(controller, "model", None) or getattr(plant, "model", None)
        if model is None:
            raise ValueError("run_rig: pass guard=ThermalGuard(params, dt): the controller has "
                             "no model")
        guard = ThermalGuard(model.params, dt)
    preview_times = getattr(controller, "preview_times", None)
    if preview_times is not None:
        preview_times = np.asarray(preview_times, float).ravel()

    rows: list[dict[str, Any]] = []
    statuses: list[Status] = []
    loop_events: list[LoopEvent] = []
    stop_reason = STOP_COMPLETED
    controller.reset()
    guard.reset()
    r2d = 180 / math.pi
    meas: tuple[float, float] = (math.nan, math.nan)
    try:
        meas = plant.reset()
        for _ in range(n):
            t = plant.t
            if t > duration + 1e-9:
                break
            k = len(rows)
            rth, rph = (float(v) for v in reference.at(np.asarray(t)))
            preview = None
            if preview_times is not None:
                pth, pph = reference.at(t + preview_times)
                preview = np.column_stack([pth, pph])
            c0 = time.perf_counter()
            try:
                rec = controller(t, (float(meas[0]), float(meas[1])),
                                 Reference(rth, rph, preview))
                u_req = np.asarray(rec.u, float).reshape(3)
                status, solve = rec.status, float(rec.solve_time_s)
            except Exception as exc:  # noqa: BLE001 - a failing controller -> zero power
                loop_events.append(LoopEvent(k, t, "controller_exception",
                                             f"{type(exc).__name__}: {exc}"))
                u_req, status, solve = np.zeros(3), Status.FALLBACK_ZERO, 0.0
            call = time.perf_counter() - c0
            temps = guard.temperatures.copy()  # estimate at t_k
            u_guard = guard.apply(u_req)
            # the log row of t_k: pose at t_k, the powers applied from t_k on (after the
            # guard and the duty cap, as the device gets them)
            u_sent = plant.send(u_guard)
            # bookkeeping in the slack of the period, after the powers went out
            row = _row(t, meas, rth, rph, u_sent, u_req, temps, status, STATUS_CODES,
                       solve, call, plant, r2d)
            rows.append(row)
            statuses.append(status)
            if log is not None:
                log.write(row)
            if on_period is not None:
                on_period(row)
            meas = plant.wait_next()
    except KeyboardInterrupt:
        stop_reason = "interrupted"
    except Exception as exc:  # noqa: BLE001 - any failure ends the run cleanly
        stop_reason = f"{type(exc).__name__}: {exc}"
    finally:
        # command zero power at once (the caller's shutdown also sends STOP)
        try:
            if plant.link.is_open:
                plant.link.set_powers(np.zeros(3))
        except RigError:
            pass
        if rows and log is not None and not log.closed:
            # final row: zero power from here on, the last measured pose, status -1
            last_t = rows[-1]["t_s"]
            t_end = plant.t if plant.t > last_t + 1e-9 else last_t + dt
            final = _row(t_end, meas, math.nan, math.nan, np.zeros(3), np.zeros(3),
                         guard.temperatures, None, STATUS_CODES, 0.0, 0.0, plant, r2d)
            ref_end = reference.at(np.asarray(t_end))
            final.update({"status_code": -1, "ref_theta_deg": float(ref_end[0]) * r2d,
                          "ref_phi_deg": float(ref_end[1]) * r2d})
            log.write(final)
        if log is not None and not log.closed:
            log.update_meta(stop_reason=stop_reason, timing=plant.timing().to_dict(),
                            link=_link_stats(plant.link), rig_events=list(plant.events),
                            rows=len(rows))
    if not rows:
        raise RigError(f"run_rig: the run ended before its first period: {stop_reason}")
    res = _closed_loop_result(rows, statuses, loop_events, ClosedLoopResult, controller,
                              reference, dt)
    return RigRunResult(res, stop_reason, plant.timing(), _link_stats(plant.link),
                        list(plant.events) + [f"{t:.3f}: {e}" for t, e in plant.link.events])


def _row(t: float, meas: Any, rth: float, rph: float, u: np.ndarray, u_req: np.ndarray,
         temps: np.ndarray, status: Any, codes: dict[Any, int], solve: float, call: float,
         plant: RigPlant, r2d: float) -> dict[str, Any]:
    st = plant.link.stats
    return {
        "t_s": t, "theta_deg": meas[0] * r2d, "phi_deg": meas[1] * r2d,
        "dtheta_deg_s": math.nan, "dphi_deg_s": math.nan,
        "T1_C": temps[0], "T2_C": temps[1], "T3_C": temps[2],
        "P1_W": u[0], "P2_W": u[1], "P3_W": u[2],
        "ref_theta_deg": rth * r2d, "ref_phi_deg": rph * r2d,
        "P1_req_W": u_req[0], "P2_req_W": u_req[1], "P3_req_W": u_req[2],
        "status_code": codes.get(status, -1), "solve_time_s": solve, "call_time_s": call,
        "period_s": plant.periods[-1] if plant.periods else math.nan,
        "late_s": plant.lates[-1] if plant.lates else math.nan,
        "imu_age_s": plant.last_age_s, "faults": plant.last_faults,
        "frames_lost": st.frames_lost, "frames_rejected": st.frames_rejected,
        "deadline_misses": plant.deadline_misses,
    }


def _link_stats(link: RigLink) -> dict[str, Any]:
    s = link.stats
    return {"telemetry": s.telemetry, "frames_lost": s.frames_lost,
            "frames_rejected": s.frames_rejected, "naks": s.naks, "nak_codes": s.nak_codes,
            "reboots": s.reboots, "reconnects": s.reconnects, "sent": s.sent}


def _closed_loop_result(rows: list[dict[str, Any]], statuses: list[Any], events: list[Any],
                        cls: Any, controller: Any, reference: Any, dt: float) -> Any:
    d2r = math.pi / 180

    def col(name: str) -> np.ndarray:
        return np.array([r[name] for r in rows], float)

    t = col("t_s")
    meas = np.column_stack([col("theta_deg"), col("phi_deg")]) * d2r
    ref = np.column_stack([col("ref_theta_deg"), col("ref_phi_deg")]) * d2r
    temps = np.column_stack([col("T1_C"), col("T2_C"), col("T3_C")])
    x = np.full((len(rows), 7), np.nan)
    x[:, :2] = meas
    x[:, 4:7] = temps
    u = np.column_stack([col("P1_W"), col("P2_W"), col("P3_W")])
    ureq = np.column_stack([col("P1_req_W"), col("P2_req_W"), col("P3_req_W")])
    meta = {"controller": type(controller).__name__, "reference": repr(reference),
            "dt_s": dt, "duration_s": float(t[-1] - t[0] + dt), "plant": "rig"}
    cmodel = getattr(controller, "model", None)
    if cmodel is not None and hasattr(cmodel, "params"):
        meta["model_params"] = cmodel.params.name
    return cls(t, x, meas, ref, u, ureq, temps, list(statuses), col("solve_time_s"),
               col("call_time_s"), list(events), False, meta)
