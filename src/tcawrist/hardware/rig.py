"""The physical rig as a real-time plant of the one closed loop.

:class:`RigPlant` implements the plant interface of :mod:`tcawrist.interfaces` over a
:class:`~tcawrist.hardware.link.RigLink`: ``apply`` sends the powers at once and returns
what the device applies after its duty cap; ``advance`` sleeps until the next period
boundary and returns the calibrated pose of the latest IMU sample. It keeps timing
statistics (period jitter, wake-up lateness, deadline misses), reports per-period link
health as log columns (``telemetry``) and raises :class:`StaleImuError` when the pose it
would return is older than ``stale_s``; the loop (:func:`tcawrist.control.loop.run_closed_loop`)
then ends the run and ``stop`` commands zero power at once (the caller's ``with link:``
also sends STOP, and the firmware's 500 ms command watchdog is the last line of defence).

Time scaling: against the emulator running ``speed`` times faster than real time, pass
``time_scale=speed``: the wall-clock period is ``dt / time_scale``, and device-side ages
are in emulated time.

An arm (a link with 3N channels): N modules, module-major channels, and N IMUs (the
firmware's Serial1 in TELEMETRY, Serial2 and Serial3 in IMU_TELEMETRY); the measurement is
``[theta_1, phi_1, ..., theta_N, phi_N]``, each module's end plate against its base
(:func:`~tcawrist.hardware.orientation.relative_poses`), with one calibration per IMU.

Fans (the link's ``fan_channels``, ``docs/hardware.md``): by default they are inputs of the
loop, the contract of :class:`~tcawrist.interfaces.PlantSpec` with ``n_fans``: the input is
the three heater powers (W) then one duty in [0, 1] per fan, and :meth:`RigPlant.apply`
returns the applied powers and duties. With :attr:`FanOptions.hold` the fans run at fixed
duties instead and the loop sees three heater channels. A fan whose tachometer reads below
:attr:`FanOptions.stall_rpm` while its duty is at least :attr:`FanOptions.stall_min_duty`
for :attr:`FanOptions.stall_after_s` is *stalled*: its applied duty is reported as 0 (no
airflow, the safe side for every estimate of the temperature) until it turns again.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from tcawrist.hardware import protocol as proto
from tcawrist.hardware.link import LinkLostError, N100Reader, RigError, RigLink
from tcawrist.hardware.orientation import Calibration, relative_poses
from tcawrist.hardware.therm import HostBoundLimiter
from tcawrist.interfaces import PlantError, PlantSpec

__all__ = [
    "FanOptions",
    "fan_telemetry_columns",
    "StaleImuError",
    "TimingStats",
    "timing_stats",
    "RigPlant",
    "RIG_TELEMETRY_COLUMNS",
]

#: Per-period columns a rig adds to the log (see :meth:`RigPlant.telemetry`).
RIG_TELEMETRY_COLUMNS: tuple[str, ...] = (
    "period_s",           # wall time since the previous sample (nominal: dt / time_scale)
    "late_s",             # wake-up time minus the period boundary (wall)
    "imu_age_s",          # age of the pose used: device IMU age + host telemetry age
    "faults",             # firmware fault bits of the latest telemetry
    "frames_lost",        # device frames lost so far (sequence gaps)
    "frames_rejected",    # host-side rejected frames so far (CRC, framing, ...)
    "deadline_misses",    # periods missed so far
)
#: With ``time_scale > 1`` (an emulator faster than real time), host-side telemetry ages
#: below this wall time are never "stale": OS scheduling noise of a loaded machine would
#: otherwise look like a stalled device (s). Not used in real time.
MIN_STALE_WALL_S = 0.2


class StaleImuError(RigError, PlantError):
    """The IMU pose is too old to control on."""


def fan_telemetry_columns(n_fans: int, held: bool = False) -> tuple[str, ...]:
    """Per-period log columns a rig adds for ``n_fans`` fans: each fan's tachometer
    (``fan1_rpm``, rpm) and a bit mask of the fans counted as stalled (``fans_stalled``); with
    ``held`` fans (not loop inputs, so the loop logs no ``fan1_duty``) also each fan's applied
    duty first (``fan1_duty``, 0..1, 0 while stalled)."""
    if n_fans == 0:
        return ()
    duty = [f"fan{k + 1}_duty" for k in range(n_fans)] if held else []
    return (*duty, *[f"fan{k + 1}_rpm" for k in range(n_fans)], "fans_stalled")


@dataclass(frozen=True)
class FanOptions:
    """How a rig's fans are driven and when one counts as stalled.

    Attributes
    ----------
    hold
        Fixed duty per fan (0..1, fan order) for the whole run; the loop then commands the
        heaters only. None: the fans are loop inputs (``PlantSpec.n_fans``).
    tach
        Whether the fans' tachometers are wired (else no stall can be seen).
    stall_rpm, stall_min_duty, stall_after_s
        A fan reading below ``stall_rpm`` while its applied duty is at least
        ``stall_min_duty`` for ``stall_after_s`` of device time is stalled (its spin-up and
        the firmware's 500 ms tach window take about 1 s).
    """

    hold: tuple[float, ...] | None = None
    tach: bool = True
    stall_rpm: float = 200.0
    stall_min_duty: float = 0.3
    stall_after_s: float = 2.0

    def __post_init__(self) -> None:
        if self.hold is not None:
            object.__setattr__(self, "hold", tuple(float(v) for v in self.hold))
            if not all(math.isfinite(v) and 0 <= v <= 1 for v in self.hold):
                raise ValueError(f"FanOptions.hold: duties in [0, 1], got {self.hold}")
        if not (self.stall_rpm > 0 and 0 < self.stall_min_duty <= 1 and self.stall_after_s > 0):
            raise ValueError("FanOptions: stall_rpm and stall_after_s must be > 0 and "
                             "stall_min_duty in (0, 1]")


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
        IMU calibration (rest pose and mounting offset); for an arm, one per IMU (module 1
        first), or one used for every IMU.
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
    device_bound
        Worst cases of the device's thermal bound (``tcawrist.hardware.therm.THERM`` keys;
        default: the firmware's compiled-in ones): :meth:`apply` caps each channel so that
        the bound the device keeps stays below its cut (:class:`HostBoundLimiter`); the
        capped powers are what the loop sees as applied.
    track_device_bound
        Track that bound (False: the device may cut a channel, which ends the run).
    fans
        How the link's fans are driven (default :class:`FanOptions`: loop inputs, tach
        wired); ignored without fan channels.

    Attributes
    ----------
    t : float
        Nominal time of the latest sample, ``k dt`` (s).
    commanded_W : ndarray (3N,)
        Last powers sent (W, after the duty cap).
    events : list of str
        What happened (deadline misses, reconnects, reboots).
    """

    def __init__(self, link: RigLink, calibration: Calibration | Sequence[Calibration],
                 dt: float, *,
                 time_scale: float = 1.0, stale_s: float = 0.1, reconnect_s: float = 3.0,
                 imu: N100Reader | None = None, spin_s: float = 0.001,
                 model: Any = None, device_bound: dict[str, float] | None = None,
                 track_device_bound: bool = True, fans: FanOptions | None = None) -> None:
        if not dt > 0:
            raise ValueError(f"RigPlant: dt must be > 0 s, got {dt}")
        if not (math.isfinite(time_scale) and time_scale > 0):
            raise ValueError(f"RigPlant: time_scale must be > 0, got {time_scale}")
        self.n_modules = link.config.n_modules
        n_mod = self.n_modules
        cals = [calibration] * n_mod if isinstance(calibration, Calibration) else list(
            calibration)
        if len(cals) != n_mod:
            raise ValueError(f"RigPlant: {len(cals)} IMU calibrations for {n_mod} modules")
        if imu is not None and n_mod > 1:
            raise ValueError("RigPlant: an arm's IMUs are read by the firmware (Serial1-3), "
                             "not on their own port")
        self.link, self.imu = link, imu
        self.calibrations = cals
        self.calibration = cals[0]
        self.dt = float(dt)
        self.time_scale = float(time_scale)
        self.period_wall = self.dt / self.time_scale
        self.stale_s, self.reconnect_s, self.spin_s = float(stale_s), float(reconnect_s), spin_s
        self._stale_floor = MIN_STALE_WALL_S if self.time_scale > 1 else 0.0
        if model is not None:
            self.model = model
        self.n_fans = len(link.config.fan_channels)
        self.fans = fans or FanOptions()
        if self.fans.hold is not None and len(self.fans.hold) != self.n_fans:
            raise ValueError(f"RigPlant: {len(self.fans.hold)} held fan duties for "
                             f"{self.n_fans} fans")
        #: fans commanded by the loop (False: none, or held at FanOptions.hold)
        self.fans_in_loop = self.n_fans > 0 and self.fans.hold is None
        n_in = self.n_fans if self.fans_in_loop else 0
        self.n_heaters = 3 * n_mod
        self.spec = PlantSpec(dt=self.dt, n_modules=n_mod, n_channels=3 * n_mod + n_in,
                              max_power_W=np.concatenate([
                                  np.asarray(link.max_power_W, float), np.ones(n_in)]),
                              realtime=True, n_fans=n_in)
        #: fan duties last sent (fan order); fans counted as stalled; when each was first
        #: seen below the stall speed (device s)
        self.fan_commanded = np.ones(self.n_fans)
        self.fan_stalled = np.zeros(self.n_fans, bool)
        self._slow_since: list[float | None] = [None] * self.n_fans
        self._fan_seen: tuple[Any, float] | None = None
        self.fan_stall_events = 0
        #: the device's thermal bound tracked on the host (None: not tracked)
        self.bound = (HostBoundLimiter(self.n_heaters, np.asarray(link.config.max_power_W,
                                                                  float), self.dt,
                                       device_bound) if track_device_bound else None)
        self.bound_clips = 0
        self.t = 0.0
        self.k = 0
        self.commanded_W = np.zeros(self.n_heaters)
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
    def _pose_now(self) -> np.ndarray:
        if self.n_modules > 1:
            return self._arm_pose_now()
        return np.asarray(self._wrist_pose_now(), float)

    def _arm_pose_now(self) -> np.ndarray:
        """The module poses from IMU 1 (TELEMETRY) and IMUs 2..N (IMU_TELEMETRY)."""
        now = time.monotonic()
        tel, t_rx = self.link.latest()
        imus, t_ri = self.link.latest_imus()
        if tel is None:
            raise StaleImuError(f"rig port {self.link.port}: no telemetry received")
        self.last_faults = int(tel.faults)
        for what, t in (("telemetry", t_rx), ("IMU_TELEMETRY", t_ri)):
            wall = now - t
            if wall * self.time_scale > self.stale_s and wall > self._stale_floor:
                hint = ("" if what == "telemetry" or imus is not None else
                        ": the firmware does not forward the IMUs of modules 2-3 (CONFIGURE "
                        "n_imus needs firmware 0.3.0)")
                raise StaleImuError(f"rig port {self.link.port}: no {what} for "
                                    f"{1e3 * wall * self.time_scale:.0f} ms (limit "
                                    f"{1e3 * self.stale_s:.0f} ms){hint}")
        assert imus is not None
        host_age = (now - min(t_rx, t_ri)) * self.time_scale
        ages = [tel.imu_age_ms]
        quats: list[Any] = [tel.quaternion]
        for m in range(1, self.n_modules):
            k = imus.indices.index(m) if m in imus.indices else None
            ages.append(0xFFFF if k is None else imus.ages_ms[k])
            quats.append(None if k is None else imus.quaternions[k])
        for m, a in enumerate(ages):
            dev = a / 1e3 if a != 0xFFFF else math.inf
            if dev > self.stale_s:
                when = "never" if math.isinf(dev) else f"{1e3 * dev:.0f} ms ago"
                raise StaleImuError(
                    f"IMU of module {m + 1} stale: the firmware's last N100 frame on Serial"
                    f"{m + 1} was {when} (limit {1e3 * self.stale_s:.0f} ms); check its wiring "
                    f"(RX{m + 1} = {('D19', 'D17', 'D15')[m]} via a level shifter) and its baud "
                    f"rate (115200)")
        if tel.faults & proto.FaultFlag.IMU_STALE:
            raise StaleImuError("IMU stale: the firmware flags an IMU of the arm as stale "
                                "(IMU_STALE)")
        self.last_age_s = host_age + max(ages) / 1e3
        return relative_poses(self.calibrations, quats)

    def _wrist_pose_now(self) -> tuple[float, float]:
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
    def reset(self, x0: np.ndarray | None = None) -> np.ndarray:
        """Command zero power, wait for a fresh pose, start the clock; return the pose."""
        if x0 is not None:
            raise ValueError("RigPlant.reset: the rig's state cannot be set (x0 must be None)")
        self._ensure_link()
        self.commanded_W = self.link.set_powers(np.zeros(self.n_heaters))
        if self.n_fans:  # full speed until the loop says otherwise (held: their duties)
            self.fan_commanded = self.link.set_fans(
                self.fans.hold if self.fans.hold is not None else np.ones(self.n_fans))
        self.fan_stalled[:] = False
        self._slow_since = [None] * self.n_fans
        self.wait_first_sample(max(1.0, 20 * self.period_wall))
        self.k, self.t = 0, 0.0
        self.deadline_misses = 0
        self.periods.clear()
        self.lates.clear()
        self._t0 = self._prev_wake = time.monotonic()
        self._clock0 = self._device_clock()
        self._reconnects0 = self.link.stats.reconnects
        return np.asarray(self._pose_now(), float)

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

    def apply(self, u: np.ndarray) -> np.ndarray:
        """Command ``u`` at once: the heater powers (W), then (fans in the loop) one duty
        per fan; returns what is applied: the powers after the duty caps and the device
        bound, and the fan duties sent (0 for a stalled fan).

        Raises
        ------
        LinkLostError
            The port is gone and did not come back within ``reconnect_s``.
        """
        self._ensure_link()
        u = np.asarray(u, float).reshape(-1)
        if u.shape != (self.spec.n_channels,):
            raise ValueError(f"RigPlant.apply: expected {self.spec.n_channels} inputs, got "
                             f"{u.shape[0]}")
        fan_u = u[self.n_heaters:]
        u = u[:self.n_heaters]
        if self.bound is not None:  # stay below the device's own thermal cut
            cap = self.bound.cap()
            over = u > cap + 1e-12
            if over.any():
                self.bound_clips += int(over.sum())
                u = np.minimum(u, cap)
        try:
            self.commanded_W = self.link.set_powers(u)
        except LinkLostError:
            self._ensure_link()  # reconnect (or raise) and resend once
            self.commanded_W = self.link.set_powers(u)
        if self.bound is not None:
            self.bound.advance(self.commanded_W)
        if not self.n_fans:
            return self.commanded_W.copy()
        v = fan_u if self.fans_in_loop else np.asarray(self.fans.hold, float)
        self.fan_commanded = self.link.set_fans(v)
        if not self.fans_in_loop:
            return self.commanded_W.copy()
        return np.concatenate([self.commanded_W, np.where(self.fan_stalled, 0.0,
                                                          self.fan_commanded)])

    def advance(self) -> np.ndarray:
        """Sleep until the next period boundary; return the pose there (rad).

        Raises
        ------
        LinkLostError
            The port is gone and did not come back within ``reconnect_s``.
        StaleImuError
            The pose is older than ``stale_s``.
        """
        return np.asarray(self.wait_next(), float)

    def stop(self) -> None:
        """Command zero power (and the fans to full speed) now, if the port is open (the
        loop's end and any failure)."""
        try:
            if self.link.is_open:
                self.commanded_W = self.link.set_powers(np.zeros(self.n_heaters))
                if self.n_fans:
                    self.fan_commanded = self.link.set_fans(np.ones(self.n_fans))
        except RigError:
            pass

    @property
    def telemetry_columns(self) -> tuple[str, ...]:
        """The columns :meth:`telemetry` returns (for the run log's header)."""
        return RIG_TELEMETRY_COLUMNS + fan_telemetry_columns(
            self.n_fans, held=self.n_fans > 0 and not self.fans_in_loop)

    def _update_fans(self) -> None:
        """Stall detection from the latest FAN_TELEMETRY (device time)."""
        if not self.n_fans:
            return
        ft, t_rx = self.link.latest_fans()
        if ft is None or (self._fan_seen is not None and self._fan_seen[1] == t_rx):
            return
        self._fan_seen = (ft, t_rx)
        if not self.fans.tach or len(ft.duties) != self.n_fans:
            return
        order = sorted(range(self.n_fans), key=lambda k: self.link.config.fan_channels[k])
        t_dev = ft.time_ms / 1e3
        o = self.fans
        for pos, k in enumerate(order):
            duty = ft.duties[pos] / proto.DUTY_FULL_SCALE
            slow = duty >= o.stall_min_duty and ft.rpm[pos] < o.stall_rpm
            if not slow:
                if self.fan_stalled[k]:
                    self.events.append(f"t={self.t:.2f}s: fan {k + 1} turns again "
                                       f"({ft.rpm[pos]} rpm)")
                self.fan_stalled[k] = False
                self._slow_since[k] = None
                continue
            since = self._slow_since[k]
            if since is None or t_dev < since:  # (a device reset restarts its clock)
                self._slow_since[k] = t_dev
            elif not self.fan_stalled[k] and t_dev - since >= o.stall_after_s:
                self.fan_stalled[k] = True
                self.fan_stall_events += 1
                self.events.append(
                    f"t={self.t:.2f}s: fan {k + 1} (channel {self.link.config.fan_channels[k]}) "
                    f"stalled: {ft.rpm[pos]} rpm at duty {duty:.2f} for {t_dev - since:.1f} s; "
                    f"its applied duty is 0 from here on (check the fan and its tach wire)")

    def telemetry(self) -> dict[str, float]:
        """This period's timing and link health (:data:`RIG_TELEMETRY_COLUMNS`) and, with
        fans, their tachometer and stall mask (:func:`fan_telemetry_columns`)."""
        st = self.link.stats
        out = {"period_s": self.periods[-1] if self.periods else math.nan,
               "late_s": self.lates[-1] if self.lates else math.nan,
               "imu_age_s": self.last_age_s, "faults": float(self.last_faults),
               "frames_lost": float(st.frames_lost),
               "frames_rejected": float(st.frames_rejected),
               "deadline_misses": float(self.deadline_misses)}
        if self.n_fans:
            ft, _ = self.link.latest_fans()
            chans = self.link.config.fan_channels
            pos = {c: i for i, c in enumerate(sorted(chans))}
            ok = ft is not None and len(ft.rpm) == len(chans)
            if not self.fans_in_loop:  # held: the loop does not log them
                for k in range(self.n_fans):
                    out[f"fan{k + 1}_duty"] = (0.0 if self.fan_stalled[k]
                                               else float(self.fan_commanded[k]))
            for k, c in enumerate(chans):
                out[f"fan{k + 1}_rpm"] = float(ft.rpm[pos[c]]) if ok else math.nan
            out["fans_stalled"] = float(sum(1 << k for k in range(self.n_fans)
                                            if self.fan_stalled[k]))
        return out

    def diagnostics(self) -> dict[str, Any]:
        """Timing, link counters and events of the run so far (JSON-ready)."""
        s = self.link.stats
        out: dict[str, Any] = {
            "timing": self.timing().to_dict(), "device_bound_clips": self.bound_clips,
            "link": {"telemetry": s.telemetry, "frames_lost": s.frames_lost,
                     "frames_rejected": s.frames_rejected, "naks": s.naks,
                     "nak_codes": s.nak_codes, "reboots": s.reboots,
                     "reconnects": s.reconnects, "sent": s.sent},
            "rig_events": list(self.events) + [f"{t:.3f}: {e}" for t, e in self.link.events]}
        if self.n_fans:
            out["fans"] = {"channels": list(self.link.config.fan_channels),
                           "in_loop": self.fans_in_loop, "hold": self.fans.hold,
                           "stall_events": self.fan_stall_events,
                           "stalled_at_end": [k + 1 for k in range(self.n_fans)
                                              if self.fan_stalled[k]]}
        return out

    def wait_next(self) -> np.ndarray:
        """Sleep until the next period boundary; return the pose there (see :meth:`advance`)."""
        boundary = self._t0 + (self.k + 1) * self.period_wall
        now = time.monotonic()
        if now > boundary:  # this step started after its boundary: skip periods
            missed = int((now - boundary) // self.period_wall) + 1
            self.deadline_misses += missed
            self.k += missed
            boundary = self._t0 + (self.k + 1) * self.period_wall
            if self.bound is not None:  # the last command held for the skipped periods too
                for _ in range(missed):
                    self.bound.advance(self.commanded_W)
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
        self._update_fans()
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


