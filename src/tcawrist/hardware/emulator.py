"""Rig emulator: the firmware's host protocol on a pseudo-terminal, a digital twin behind it.

``tcawrist rig emulate`` opens a pseudo-terminal with :func:`os.openpty`, prints the
slave's path (``/dev/pts/N``) on stdout and then behaves like the Mega running the
tcawrist firmware (``docs/protocol.md``): HELLO_REPLY at boot and on HELLO, 12 channels,
the hard duty cap, the 500 ms command watchdog, STOP / CLEAR_FAULTS / SET_CAPS with ACK,
NAK plus zero output on every rejected frame, and TELEMETRY every 10 ms carrying the N100
quaternion of the simulated end plate. Behind it runs the twin
``SimulatedPlant(WristModel(load("twin")), dt=0.01, method="rk4")``, stepped every 10 ms
of emulated time with the applied duty converted back to watts (``P = duty / 65535 *
V^2 / R`` per channel).

Emulated time runs ``speed`` times faster than the wall clock (``speed = 1``: real time).
All times in :class:`EmulatorConfig` are *emulated* seconds. Opening the port is detected
(the pty's hang-up state clears) and emulates the Mega's DTR auto-reset: the firmware
state reboots and the boot HELLO_REPLY follows after ``boot_delay_s``; the twin's physical
state carries on.

Fault injection (for tests): drop a fraction of frames in each direction, flip bits in a
fraction of bytes in each direction, delay every device frame, stop the IMU, answer
nothing, announce another protocol version, die after some time, or "unplug" the device
and reappear on a new pty (with ``link_path``, a stable symlink like
``/dev/serial/by-id/...``, pointing at the current one).

A JSON-lines trace (``trace_path``) records every host frame received and the duties
applied after it, for tests to check what the device was last told.

An arm (``arm``, an :class:`~tcawrist.arm_params.ArmParams`): the twin is
:class:`~tcawrist.sim.arm_plant.ArmPlant` (3N channels, module-major, N IMUs) settled at
its rest pose, and the N100 of module ``i`` reads the orientation of that module's end
plate in the base frame (the product of the module rotations up to ``i``, from the
plant's per-module IMU readings); IMU 1 is in TELEMETRY, the others in IMU_TELEMETRY once
the host asked for them (CONFIGURE ``n_imus``).

Fans (``docs/hardware.md``, fans): ``fan_channels`` are the channels with a 4-pin fan
wired through the open-drain buffer, in the order of the TCAs they cool (three: one per
TCA; one: shared). A fan's command is its SET_FANS duty while the host configured its
channel as a fan, else ``1 - duty`` of the channel's heater output (an idle pin is low: the
fan runs at full speed, as on the rig). The fan speed follows the command with the spin-up
lag of :class:`~tcawrist.model.fan.FanModel` (the twin's ``[fan]`` section, or its defaults),
raises the TCA's conductance to ``lambda (1 + g_max s^m)`` and reads on the tachometer as
``s * fan_max_rpm`` over the firmware's 500 ms window. ``fan_stall_after_s`` stalls one fan
(speed and tach zero whatever its command).

The device-side thermal limit of the firmware (``firmware/src/therm.[ch]``,
``docs/hardware.md`` §5) is modelled by :class:`ThermalBound` with the same compiled-in
worst cases (:data:`THERM`, the defaults of ``firmware/src/config.h``): per channel an
upper bound of the TCA temperature from the applied duty, advanced every 10 ms; a channel
whose bound reaches ``T_max - margin`` is held at zero with THERMAL_LIMIT latched, and
released ``hyst`` below. The bound survives DTR and watchdog resets (not a power-on) and
does not cool while the MCU is in reset.
"""

from __future__ import annotations

import dataclasses
import errno
import json
import math
import os
import select
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from tcawrist.hardware import protocol as proto
from tcawrist.hardware.orientation import (
    plate_quaternion,
    quat_from_axis_angle,
    quat_mul,
    quat_to_euler,
)
from tcawrist.hardware.therm import (
    PWM_TOP,
    THERM,
    TWIN_THERM,
    ThermalBound,
    check_therm,
    therm_args,
)

__all__ = ["EmulatorConfig", "FirmwareState", "Emulator", "EmulatorProcess", "ThermalBound",
           "THERM", "TWIN_THERM", "PWM_TOP", "therm_args", "serve"]

FIRMWARE_VERSION = (0, 3, 1)
N_CHANNELS = 12
HARD_DUTY_CAP = 52428
#: Channels the firmware lets the host make fans (``config.h`` ``FAN_ALLOWED_MASK``).
FAN_ALLOWED_MASK = 0x0638
#: The firmware's tachometer window (``TACH_WINDOW_MS``), in 10 ms ticks.
TACH_WINDOW_TICKS = 50
#: N100 ports of the Mega (Serial1..Serial3): the most IMUs CONFIGURE may ask for.
IMU_MAX = 3
#: RK4 substeps per 10 ms tick of an arm twin (2.5 ms, as ArmPlant's default at 0.1 s).
ARM_RK4_SUBSTEPS = 4
IMU_STALE_MS = 100
TICK_S = 0.01
#: Ticks processed in one go before emulated time is made to slip (CPU overload).
MAX_CATCH_UP_TICKS = 25
#: RK4 substeps per 10 ms tick of the twin.
RK4_SUBSTEPS = 5
_LATCHED = 0xFFFF & ~int(proto.FaultFlag.IMU_STALE)

@dataclass(frozen=True)
class EmulatorConfig:
    """What the emulator serves and which faults it injects (emulated seconds).

    Attributes
    ----------
    speed
        Emulated seconds per wall second (1 = real time).
    params
        Parameter set of the twin (preset or TOML path).
    channels
        Channel driving TCA 1, 2, 3.
    protocol_version
        Version byte sent in every frame and in HELLO_REPLY (wrong-version tests).
    firmware_version, n_channels, hard_cap, cmd_timeout_ms, telemetry_period_ms
        What the emulated firmware reports and enforces.
    boot_delay_s
        Time from the port being opened (DTR reset) to the boot HELLO_REPLY.
    dtr_reset
        Emulate the auto-reset on opening the port (False: board keeps running, the host
        must send HELLO).
    silent
        Never send anything (no-handshake tests).
    drop_fraction
        Probability that a frame is lost, independently in each direction.
    corrupt_fraction
        Probability that a byte has one bit flipped, in each direction.
    delay_s
        Extra latency of every device frame.
    imu_stall_after_s
        The IMU stops producing frames at this emulated time (None: never).
    die_after_s
        Close the pty and exit at this emulated time (None: never).
    replug_after_s, replug_downtime_s
        Disappear at this time and reappear on a new pty after the downtime.
    reboot_after_s
        The MCU resets at this time as after a hardware-watchdog reset (the port stays;
        outputs zero, HELLO_REPLY with WDRF after ``boot_delay_s``).
    link_path
        Symlink kept pointing at the current pty (None: none).
    mount_yaw_deg
        IMU turned by this angle about the plate normal.
    base_heading_deg, base_tilt_deg
        Orientation of the base in the IMU's world (heading, and a tilt about world x).
    imu_noise_deg
        White noise of the twin's IMU model on each top-view component.
    settle_s
        Let the twin settle at zero power for this long before serving (0: start exactly
        at the straight rest state, as :class:`~tcawrist.sim.SimulatedPlant` does; the
        twin's zero-power equilibrium is about 0.7° off straight).
    imu_pty
        Serve the N100 on a second pty (FDILink AHRS frames at 100 Hz, 115200 baud
        nominal), as when the IMU is wired to the PC; the firmware then has no IMU
        (telemetry ``imu_age_ms = 65535``, IMU_STALE set).
    seed
        Seed of the fault injection and IMU noise.
    trace_path
        JSON-lines trace file (None: none).
    therm
        Worst cases of the device thermal bound that differ from the firmware's defaults
        (:data:`THERM` keys), as a firmware built with ``-DTHERM_...`` for a measured rig.
    fan_channels
        Channels with a fan wired, in the order of the TCAs they cool: three (one per TCA)
        or one (shared); empty: no fans.
    fan_max_rpm
        Tachometer reading of a fan at full speed (rpm).
    fan_stall_after_s, fan_stall_index
        From this emulated time on, fan ``fan_stall_index`` (0-based, in ``fan_channels``
        order) is stalled: no airflow, tach 0 (None: never).
    arm
        An arm of N modules (:class:`~tcawrist.arm_params.ArmParams`, e.g. its digital
        twin) instead of the wrist of ``params``: ``channels`` are then its 3N channels
        (default ``0 .. 3N - 1``, module 1 on 0-2) and it has N IMUs (at most 3).
    """

    speed: float = 1.0
    params: str = "twin"
    channels: tuple[int, int, int] = (0, 1, 2)
    protocol_version: int = proto.PROTOCOL_VERSION
    firmware_version: tuple[int, int, int] = FIRMWARE_VERSION
    n_channels: int = N_CHANNELS
    hard_cap: int = HARD_DUTY_CAP
    cmd_timeout_ms: int = proto.CMD_TIMEOUT_MS_DEFAULT
    telemetry_period_ms: int = 10
    boot_delay_s: float = 0.3
    dtr_reset: bool = True
    silent: bool = False
    drop_fraction: float = 0.0
    corrupt_fraction: float = 0.0
    delay_s: float = 0.0
    imu_stall_after_s: float | None = None
    die_after_s: float | None = None
    replug_after_s: float | None = None
    replug_downtime_s: float = 1.0
    reboot_after_s: float | None = None
    link_path: str | None = None
    mount_yaw_deg: float = 0.0
    base_heading_deg: float = 0.0
    base_tilt_deg: float = 0.0
    imu_noise_deg: float = 0.0
    settle_s: float = 0.0
    imu_pty: bool = False
    seed: int = 0
    trace_path: str | None = None
    therm: tuple[tuple[str, float], ...] = ()
    fan_channels: tuple[int, ...] = ()
    fan_max_rpm: float = 3000.0
    fan_stall_after_s: float | None = None
    fan_stall_index: int = 0
    arm: Any = None

    def __post_init__(self) -> None:
        n_mod = 1 if self.arm is None else int(self.arm.n_modules)
        if self.arm is not None:
            if not 1 <= n_mod <= IMU_MAX:
                raise ValueError(f"EmulatorConfig.arm: the Mega reads at most {IMU_MAX} IMUs "
                                 f"(Serial1-3), the arm has {n_mod} modules")
            if tuple(self.channels) == (0, 1, 2):
                object.__setattr__(self, "channels", tuple(range(3 * n_mod)))
            if self.imu_pty or self.fan_channels:
                raise ValueError("EmulatorConfig.arm: no imu_pty and no fans with an arm")
        object.__setattr__(self, "channels", tuple(int(c) for c in self.channels))
        object.__setattr__(self, "fan_channels", tuple(int(c) for c in self.fan_channels))
        fc = self.fan_channels
        if fc:
            if len(fc) not in (1, 3) or len(set(fc)) != len(fc):
                raise ValueError(f"EmulatorConfig.fan_channels: one (shared) or three (one per "
                                 f"TCA) distinct channels, got {fc}")
            bad = [c for c in fc if not 0 <= c < self.n_channels or c in self.channels]
            if bad:
                raise ValueError(f"EmulatorConfig.fan_channels: {bad} is a TCA channel or "
                                 f"outside 0..{self.n_channels - 1}")
        if not (math.isfinite(self.fan_max_rpm) and 0 < self.fan_max_rpm <= 60000):
            raise ValueError(f"EmulatorConfig.fan_max_rpm must be in (0, 60000], got "
                             f"{self.fan_max_rpm}")
        if self.fan_stall_after_s is not None and not fc:
            raise ValueError("EmulatorConfig.fan_stall_after_s: no fan_channels to stall")
        if fc and not 0 <= self.fan_stall_index < len(fc):
            raise ValueError(f"EmulatorConfig.fan_stall_index must be in 0..{len(fc) - 1}, "
                             f"got {self.fan_stall_index}")
        object.__setattr__(self, "therm", tuple(check_therm(
            {str(k): v for k, v in self.therm}, "EmulatorConfig.therm").items()))
        if not (math.isfinite(self.speed) and 0 < self.speed <= 100):
            raise ValueError(f"EmulatorConfig.speed must be in (0, 100], got {self.speed}")
        for name in ("drop_fraction", "corrupt_fraction"):
            v = getattr(self, name)
            if not 0 <= v < 1:
                raise ValueError(f"EmulatorConfig.{name} must be in [0, 1), got {v}")
        for name in ("delay_s", "boot_delay_s", "replug_downtime_s", "settle_s"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"EmulatorConfig.{name} must be >= 0 s")
        if (len(self.channels) != 3 * n_mod or len(set(self.channels)) != 3 * n_mod
                or not all(0 <= c < self.n_channels for c in self.channels)):
            raise ValueError(f"EmulatorConfig.channels must be {3 * n_mod} distinct channels "
                             f"in 0..{self.n_channels - 1}, got {self.channels}")
        if not 1 <= self.telemetry_period_ms <= 1000:
            raise ValueError("EmulatorConfig.telemetry_period_ms must be in 1..1000")


@dataclass
class FirmwareState:
    """The emulated firmware's RAM (reset at every boot)."""

    n_channels: int = N_CHANNELS
    hard_cap: int = HARD_DUTY_CAP
    duties: list[int] = field(default_factory=list)
    caps: list[int] = field(default_factory=list)
    faults: int = 0
    armed: bool = False
    last_cmd_ms: int = 0
    tx_seq: int = 0
    last_rx_seq: int = 0
    rx_rejected: int = 0
    reset_cause: int = int(proto.ResetCause.POWER_ON)
    fan_mask: int = 0
    n_imus: int = 1

    def __post_init__(self) -> None:
        self.duties = [0] * self.n_channels
        self.caps = [self.hard_cap] * self.n_channels
        self.peak = [0] * self.n_channels  # highest duty of the current thermal step
        self.fan_duties = [proto.DUTY_FULL_SCALE] * self.n_channels

    def is_fan(self, ch: int) -> bool:
        """Whether channel ``ch`` is configured as a fan."""
        return bool(self.fan_mask >> ch & 1)

    def fan_channels(self) -> list[int]:
        """The configured fan channels, ascending."""
        return [c for c in range(self.n_channels) if self.is_fan(c)]

    def heater_cap(self, ch: int) -> int:
        """The cap of heater channel ``ch``: 0 for a fan and for its timer's other channels."""
        groups = {c // 3 for c in self.fan_channels()}
        return 0 if ch // 3 in groups else self.caps[ch]

    def zero(self) -> None:
        """Heaters off, fans at full speed, watchdog disarmed."""
        self.duties = [0] * self.n_channels
        self.fan_duties = [proto.DUTY_FULL_SCALE] * self.n_channels
        self.armed = False


class _WristTwin:
    """The digital twin of one wrist behind the emulated firmware, with fan cooling.

    The same stepper and IMU model as :class:`~tcawrist.sim.SimulatedPlant` (bit for bit
    without fans) on the heater-only model of ``params``; the fans of the emulated rig
    raise channel ``i``'s conductance from ``lambda_i (1 + kappa dT)`` to ``(1 + g_i)`` times
    that (:class:`~tcawrist.model.fan.FanModel`), entered as the extra loss ``g_i lambda_i
    (1 + kappa dT) dT`` held over the 10 ms tick at its starting temperature (the tick is
    1/1800 of the calibrated twin's time constant).
    """

    def __init__(self, params: Any, imu_noise_deg: float, seed: int) -> None:
        from tcawrist.model import WristModel
        from tcawrist.model.thermal import thermal_constants
        from tcawrist.sim.integrators import IntervalIntegrator
        from tcawrist.sim.sensors import ImuModel, ImuSensor

        # the fans are the emulator's (their commands come over the protocol)
        self.model = WristModel(dataclasses.replace(params, fan=None))
        self.p_max = float(params.max_power_W)
        # 5 RK4 substeps of 2 ms: within 3e-5 deg of 20 substeps on a 30 s heating
        # sequence, at 70 % of the CPU time (the emulator must keep up at --speed > 1)
        self._stepper = IntervalIntegrator(self.model, TICK_S, "rk4", RK4_SUBSTEPS).stepper()
        self._sensor = ImuSensor(ImuModel(noise_deg=imu_noise_deg), seed)
        self._seed = seed
        lam, _, amb = thermal_constants(params)
        self._lam, self._amb = lam, amb
        self._kappa = float(params.twin.convection_per_K)

    def reset(self) -> np.ndarray:
        """Straight at rest, ambient; the first IMU reading."""
        self._stepper.reset(self.model.to_internal(self.model.rest_state()))
        self._sensor.reset(self._seed)
        return self._measure()

    def _measure(self) -> np.ndarray:
        x = self._stepper.x
        return np.array(self._sensor.measure(float(x[0]), float(x[1])))

    @property
    def temperatures(self) -> np.ndarray:
        """True TCA temperatures (°C)."""
        return self._stepper.x[4:7].copy()

    def step(self, powers_W: np.ndarray, multiplier: np.ndarray | None = None) -> np.ndarray:
        """One tick under the heater powers (W) and conductance multipliers; the pose."""
        u = np.minimum(np.maximum(np.asarray(powers_W, float), 0.0), self.p_max)
        if multiplier is not None:
            dT = self._stepper.x[4:7] - self._amb
            u = u - self._lam * (1.0 + self._kappa * dT) * (multiplier - 1.0) * dT
        self._stepper.advance(u)
        return self._measure()


class _ArmTwin:
    """The arm behind the emulated firmware: :class:`~tcawrist.sim.arm_plant.ArmPlant`
    stepped every 10 ms, settled at its zero-power rest pose."""

    def __init__(self, arm: Any, imu_noise_deg: float, seed: int) -> None:
        from tcawrist.model.arm import ArmModel
        from tcawrist.sim.arm_plant import ArmPlant
        from tcawrist.sim.sensors import ImuModel

        self.plant = ArmPlant(ArmModel(arm), dt=TICK_S, method="rk4",
                              substeps=ARM_RK4_SUBSTEPS, imu=ImuModel(noise_deg=imu_noise_deg),
                              seed=seed)
        self.n = self.plant.n
        self.p_max = self.plant.spec.max_power_W.copy()

    def reset(self) -> np.ndarray:
        """At rest at the static equilibrium (zero power, ambient); the IMU readings."""
        return self.plant.reset(self.plant.settled_state()).reshape(self.n, 2)

    @property
    def temperatures(self) -> np.ndarray:
        """True TCA temperatures (°C), 3N."""
        return self.plant.state[4 * self.n:].copy()

    def step(self, powers_W: np.ndarray, multiplier: np.ndarray | None = None) -> np.ndarray:
        """One tick under the heater powers (W, 3N); the module poses (N, 2) the IMUs read."""
        return self.plant.step(np.asarray(powers_W, float)).reshape(self.n, 2)


class Emulator:
    """The emulated device. Call :meth:`open` then :meth:`serve` (blocks until it dies).

    Parameters
    ----------
    config
        :class:`EmulatorConfig`.
    out
        Where the pty path is printed (stdout by default).
    """

    def __init__(self, config: EmulatorConfig, out: TextIO | None = None) -> None:
        from tcawrist.model.fan import FanModel
        from tcawrist.params import FanParams, FanPlacement, load

        self.cfg = config
        self.out = out or sys.stdout
        self.params = load(config.params)
        #: modules (IMUs) of the twin
        self.n_modules = 1 if config.arm is None else int(config.arm.n_modules)
        self.plant: Any = (_WristTwin(self.params, config.imu_noise_deg, config.seed)
                           if config.arm is None
                           else _ArmTwin(config.arm, config.imu_noise_deg, config.seed))
        self.p_max = self.plant.p_max
        self.pose = self.plant.reset()
        #: the fans wired to the emulated rig (None: none)
        self.fan: FanModel | None = None
        if config.fan_channels:
            placement = (FanPlacement.PER_TCA if len(config.fan_channels) == 3
                         else FanPlacement.SHARED)
            fp = self.params.fan
            if fp is None:
                fp = FanParams(placement=placement)
            elif fp.count != len(config.fan_channels):
                raise ValueError(f"fan_channels: {len(config.fan_channels)} fan(s), but the "
                                 f"[fan] section of {config.params} has {fp.count} "
                                 f"({fp.placement.value})")
            self.fan = FanModel.of(fp)
        self.fan_speed = np.zeros(len(config.fan_channels))
        self._speed_sum = np.zeros(len(config.fan_channels))
        self._speed_ticks = 0
        self.fan_rpm = [0] * len(config.fan_channels)
        for _ in range(int(round(config.settle_s / TICK_S))):
            self.pose = self.plant.step(np.zeros(3 * self.n_modules), self._fan_multiplier(0.0))
        self.rng = np.random.default_rng(config.seed)
        self.q_base = quat_mul(
            quat_from_axis_angle((0, 0, 1), math.radians(config.base_heading_deg)),
            quat_from_axis_angle((1, 0, 0), math.radians(config.base_tilt_deg)))
        self.q_mount = quat_from_axis_angle((0, 0, 1), math.radians(config.mount_yaw_deg))
        #: the device thermal bound (kept across resets except a power-on, like .noinit)
        self.therm = self._new_bound()
        self.fw = self._new_firmware(int(proto.ResetCause.POWER_ON))
        self.decoder = proto.Decoder()
        self.master: int | None = None
        self.slave_path: str | None = None
        self.connected = False
        self.booting_until: float | None = None  # emulated time of the boot HELLO_REPLY
        self.boot_ms0 = 0.0  # emulated time (s) of the last boot: millis() origin
        self.outq: deque[tuple[float, bytes]] = deque()
        self.imu_last_t = 0.0
        self.imu_q = (1.0, 0.0, 0.0, 0.0)
        self.imu_euler = (0.0, 0.0, 0.0)
        #: quaternion of every module's IMU (module 1's is imu_q)
        self.imu_qs: list[tuple[float, ...]] = [self.imu_q] * self.n_modules
        self.stats = {"ticks": 0, "rx_frames": 0, "rx_rejected": 0, "tx_frames": 0,
                      "tx_dropped": 0, "rx_dropped": 0, "overruns": 0, "boots": 0}
        self._trace: TextIO | None = None
        self._rxbuf = bytearray()
        self._t_emu = 0.0
        self.imu_master: int | None = None
        self.imu_path: str | None = None

    # ------------------------------------------------------------------ fans
    def _fan_commands(self) -> np.ndarray:
        """Command of each wired fan (0..1): its SET_FANS duty where the host configured
        its channel as a fan, else ``1 - duty`` of the heater output driving its buffer (an
        idle pin is low: full speed; in reset every pin floats: full speed)."""
        fw = getattr(self, "fw", None)
        v = np.ones(len(self.cfg.fan_channels))
        if fw is None or self.booting_until is not None:
            return v
        for k, ch in enumerate(self.cfg.fan_channels):
            if fw.is_fan(ch):
                v[k] = fw.fan_duties[ch] / proto.DUTY_FULL_SCALE
            else:
                v[k] = 1.0 - fw.duties[ch] / proto.DUTY_FULL_SCALE
        return v

    def _fan_stalled(self, t_emu: float) -> bool:
        c = self.cfg
        return c.fan_stall_after_s is not None and t_emu >= c.fan_stall_after_s

    def _fan_multiplier(self, t_emu: float) -> np.ndarray | None:
        """Advance the fan speeds over one tick; the TCAs' conductance multipliers."""
        if self.fan is None:
            return None
        s_next, s_mean = self.fan.speed_step(self.fan_speed, self._fan_commands(), TICK_S)
        if self._fan_stalled(t_emu):
            s_next[self.cfg.fan_stall_index] = s_mean[self.cfg.fan_stall_index] = 0.0
        self.fan_speed = s_next
        self._speed_sum += s_mean
        self._speed_ticks += 1
        if self._speed_ticks >= TACH_WINDOW_TICKS:
            mean = self._speed_sum / self._speed_ticks
            self.fan_rpm = [int(round(min(float(m), 1.0) * self.cfg.fan_max_rpm)) for m in mean]
            self._speed_sum[:] = 0.0
            self._speed_ticks = 0
        return self.fan.fan_multiplier(s_mean)  # the one law, the coupling included

    def _fan_telemetry(self, now_ms: int) -> proto.FanTelemetry:
        fw = self.fw
        chans = fw.fan_channels()
        wired = {ch: k for k, ch in enumerate(self.cfg.fan_channels)}
        return proto.FanTelemetry(
            time_ms=now_ms, fan_mask=fw.fan_mask, duties=tuple(fw.fan_duties[c] for c in chans),
            rpm=tuple(min(self.fan_rpm[wired[c]], 0xFFFF) if c in wired else 0 for c in chans))

    # ------------------------------------------------------------------ plumbing
    def _new_bound(self) -> ThermalBound:
        return ThermalBound(self.cfg.n_channels, dict(self.cfg.therm))

    def _new_firmware(self, reset_cause: int) -> FirmwareState:
        fw = FirmwareState(self.cfg.n_channels, self.cfg.hard_cap)
        fw.reset_cause = reset_cause
        if reset_cause & proto.ResetCause.WATCHDOG:
            fw.faults |= int(proto.FaultFlag.HW_WATCHDOG_RESET)
        if reset_cause & proto.ResetCause.BROWN_OUT:
            fw.faults |= int(proto.FaultFlag.BROWNOUT_RESET)
        if reset_cause & proto.ResetCause.POWER_ON:
            self.therm = self._new_bound()  # no valid saved bound
        elif self.therm.held:
            fw.faults |= int(proto.FaultFlag.THERMAL_LIMIT)  # a cut channel stays cut
        return fw

    def open(self) -> str:
        """Create the pty (and the symlink); print and return the slave path."""
        master, slave = os.openpty()
        self.slave_path = os.ttyname(slave)
        os.close(slave)  # the host's open/close is then visible as the hang-up state
        os.set_blocking(master, False)
        self.master = master
        self._poll = select.poll()
        self._poll.register(master, select.POLLIN)
        if self.cfg.link_path:
            link = Path(self.cfg.link_path)
            tmp = link.with_name(link.name + ".tmp")
            if tmp.is_symlink() or tmp.exists():
                tmp.unlink()
            tmp.symlink_to(self.slave_path)
            tmp.replace(link)
        if self.cfg.trace_path and self._trace is None:
            self._trace = open(self.cfg.trace_path, "a", buffering=1)  # noqa: SIM115
        print(self.slave_path, file=self.out, flush=True)
        if self.cfg.imu_pty and self.imu_master is None:
            im, isl = os.openpty()
            self.imu_path = os.ttyname(isl)
            os.close(isl)
            os.set_blocking(im, False)
            self.imu_master = im
            self._imu_poll = select.poll()
            self._imu_poll.register(im, select.POLLOUT)
            print(self.imu_path, file=self.out, flush=True)
        return self.slave_path

    def _write_imu(self, t_emu: float) -> None:
        from tcawrist.hardware.n100 import N100Ahrs, encode_n100

        if self.imu_master is None:
            return
        res = self._imu_poll.poll(0)
        if res and res[0][1] & select.POLLHUP:
            return  # nobody has the IMU port open
        r, p, h = self.imu_euler
        frame = encode_n100(N100Ahrs(roll=r, pitch=p, heading=h, quaternion=self.imu_q,
                                     timestamp_us=int(t_emu * 1e6),
                                     seq=self.stats["ticks"] & 0xFF))
        try:
            os.write(self.imu_master, self._corrupt(frame))
        except (BlockingIOError, OSError):
            pass

    def _close_pty(self) -> None:
        if self.master is not None:
            os.close(self.master)
            self.master = None
        self.connected = False

    def _trace_event(self, **items: Any) -> None:
        if self._trace is not None:
            items.setdefault("t", round(self._t_emu, 4))
            self._trace.write(json.dumps(items) + "\n")

    def millis(self, t_emu: float) -> int:
        """Device millisecond counter at emulated time ``t_emu``."""
        return max(0, round((t_emu - self.boot_ms0) * 1000.0)) & 0xFFFFFFFF

    def _send(self, msg: Any, t_emu: float) -> None:
        """Encode with the device's seq and queue for delivery after the delay."""
        if self.cfg.silent or self.booting_until is not None:
            return
        m = msg if msg.seq == self.fw.tx_seq else dataclasses.replace(msg, seq=self.fw.tx_seq)
        self.fw.tx_seq = (self.fw.tx_seq + 1) & 0xFF
        frame = proto.encode(m, version=self.cfg.protocol_version)
        self.outq.append((t_emu + self.cfg.delay_s, frame))

    def _flush_out(self, t_emu: float) -> None:
        while self.outq and self.outq[0][0] <= t_emu:
            _, frame = self.outq.popleft()
            if not self.connected or self.master is None:
                continue
            if self.cfg.drop_fraction and self.rng.random() < self.cfg.drop_fraction:
                self.stats["tx_dropped"] += 1
                continue
            frame = self._corrupt(frame)
            try:
                os.write(self.master, frame)
                self.stats["tx_frames"] += 1
            except BlockingIOError:
                self.stats["tx_dropped"] += 1  # like the firmware: drop when TX is full
            except OSError as exc:
                if exc.errno != errno.EIO:
                    raise
                self.connected = False

    def _corrupt(self, data: bytes) -> bytes:
        f = self.cfg.corrupt_fraction
        if not f:
            return data
        hit = self.rng.random(len(data)) < f
        if not hit.any():
            return data
        b = bytearray(data)
        for i in np.flatnonzero(hit):
            b[i] ^= 1 << int(self.rng.integers(8))
        return bytes(b)

    # ------------------------------------------------------------------ firmware
    def boot(self, t_emu: float, reset_cause: int) -> None:
        """(Re)start the firmware: outputs zero, RAM reset, HELLO_REPLY after the delay."""
        self.fw = self._new_firmware(reset_cause)
        self.decoder = proto.Decoder()
        self._rxbuf.clear()
        self.outq.clear()
        self.booting_until = t_emu + self.cfg.boot_delay_s
        self.stats["boots"] += 1
        self._trace_event(event="boot", reset_cause=reset_cause)

    def _finish_boot(self, t_emu: float) -> None:
        self.booting_until = None
        self.boot_ms0 = t_emu
        self._send_hello_reply(t_emu)

    def _send_hello_reply(self, t_emu: float) -> None:
        c = self.cfg
        self._send(proto.HelloReply(
            protocol_version=c.protocol_version, firmware_version=c.firmware_version,
            n_channels=c.n_channels, max_duty=c.hard_cap, cmd_timeout_ms=c.cmd_timeout_ms,
            telemetry_period_ms=c.telemetry_period_ms,
            reset_cause=proto.ResetCause(self.fw.reset_cause)), t_emu)

    def _reject(self, frame: bytes, code: int, t_emu: float) -> None:
        fw = self.fw
        fw.rx_rejected = min(fw.rx_rejected + 1, 0xFFFF)
        self.stats["rx_rejected"] += 1
        seq = typ = 0
        try:
            body = proto.cobs_decode(frame)
            if len(body) >= 3:
                typ, seq = body[1], body[2]
        except proto.ProtocolError:
            pass
        fw.zero()
        fw.faults |= int(proto.FaultFlag.PROTOCOL_ERROR)
        self._send(proto.Nak(nak_seq=seq, nak_type=typ, code=int(code)), t_emu)
        self._trace_event(rx="REJECTED", code=int(code), duties=list(fw.duties))

    def handle(self, msg: Any, t_emu: float) -> None:
        """Apply one valid host message (the firmware's ``handle``)."""
        fw = self.fw
        fw.last_rx_seq = msg.seq
        now_ms = self.millis(t_emu)
        if isinstance(msg, proto.Hello):
            fw.zero()
            self._send_hello_reply(t_emu)
        elif isinstance(msg, proto.SetPowers):
            if len(msg.duties) > fw.n_channels:
                self._nak_count(msg, t_emu)
            else:
                for i in range(fw.n_channels):
                    want = msg.duties[i] if i < len(msg.duties) else 0
                    if fw.is_fan(i):  # SET_FANS drives a fan channel
                        if want:
                            fw.faults |= int(proto.FaultFlag.DUTY_CAPPED)
                        continue
                    if want > fw.heater_cap(i):
                        want = fw.heater_cap(i)
                        fw.faults |= int(proto.FaultFlag.DUTY_CAPPED)
                    if self.therm.held & (1 << i) and want:
                        want = 0  # thermally cut: zero until the bound has cooled
                        fw.faults |= int(proto.FaultFlag.THERMAL_LIMIT)
                    fw.duties[i] = want
                    fw.peak[i] = max(fw.peak[i], want)
                fw.armed = True
                fw.last_cmd_ms = now_ms
        elif isinstance(msg, proto.Configure):
            if msg.fan_mask & ~FAN_ALLOWED_MASK or not 1 <= msg.n_imus <= IMU_MAX:
                self._nak(msg, proto.NakCode.BAD_VALUE, t_emu)
            else:
                fw.zero()
                fw.fan_mask = msg.fan_mask
                fw.n_imus = msg.n_imus
                self._send(proto.Ack(acked_seq=msg.seq, acked_type=int(msg.TYPE)), t_emu)
        elif isinstance(msg, proto.SetFans):
            chans = fw.fan_channels()
            if len(msg.duties) != len(chans):
                self._nak(msg, proto.NakCode.BAD_CHANNEL_COUNT, t_emu)
            else:
                for ch, d in zip(chans, msg.duties, strict=True):
                    fw.fan_duties[ch] = d
                fw.armed = True
                fw.last_cmd_ms = now_ms
        elif isinstance(msg, proto.Heartbeat):
            if fw.armed:
                fw.last_cmd_ms = now_ms
        elif isinstance(msg, proto.Stop):
            fw.zero()
            self._send(proto.Ack(acked_seq=msg.seq, acked_type=int(msg.TYPE)), t_emu)
        elif isinstance(msg, proto.ClearFaults):
            fw.faults &= ~_LATCHED
            self._send(proto.Ack(acked_seq=msg.seq, acked_type=int(msg.TYPE)), t_emu)
        elif isinstance(msg, proto.SetCaps):
            if len(msg.duties) > fw.n_channels:
                self._nak_count(msg, t_emu)
            else:
                for i, c in enumerate(msg.duties):
                    fw.caps[i] = min(c, fw.hard_cap)
                    fw.duties[i] = min(fw.duties[i], fw.heater_cap(i))
                self._send(proto.Ack(acked_seq=msg.seq, acked_type=int(msg.TYPE)), t_emu)
        else:  # device -> host type received
            fw.zero()
            fw.faults |= int(proto.FaultFlag.PROTOCOL_ERROR)
            self._send(proto.Nak(nak_seq=msg.seq, nak_type=int(msg.TYPE),
                                 code=int(proto.NakCode.UNKNOWN_TYPE)), t_emu)
        ev: dict[str, Any] = {"rx": msg.TYPE.name, "seq": msg.seq,
                              "req": list(getattr(msg, "duties", ())) or None,
                              "duties": list(fw.duties)}
        if fw.fan_mask:
            ev["fans"] = [fw.fan_duties[c] for c in fw.fan_channels()]
        self._trace_event(**ev)

    def _nak(self, msg: Any, code: proto.NakCode, t_emu: float) -> None:
        self.fw.zero()
        self.fw.faults |= int(proto.FaultFlag.PROTOCOL_ERROR)
        self._send(proto.Nak(nak_seq=msg.seq, nak_type=int(msg.TYPE), code=int(code)), t_emu)

    def _nak_count(self, msg: Any, t_emu: float) -> None:
        self._nak(msg, proto.NakCode.BAD_CHANNEL_COUNT, t_emu)

    def _receive(self, data: bytes, t_emu: float) -> None:
        if self.booting_until is not None:
            return  # the bootloader swallows what it gets
        data = self._corrupt(data)
        self._rxbuf += data
        while True:
            z = self._rxbuf.find(b"\x00")
            if z < 0:
                if len(self._rxbuf) > 4 * proto.MAX_FRAME:  # garbage without delimiter
                    del self._rxbuf[: -proto.MAX_FRAME]
                return
            frame = bytes(self._rxbuf[: z + 1])
            del self._rxbuf[: z + 1]
            if len(frame) == 1:
                continue
            if self.cfg.drop_fraction and self.rng.random() < self.cfg.drop_fraction:
                self.stats["rx_dropped"] += 1
                continue
            before = self.decoder.frames_rejected
            before_reasons = dict(self.decoder.reasons)
            msgs = self.decoder.feed(frame)
            if self.decoder.frames_rejected != before:
                code = next((c for c, n in self.decoder.reasons.items()
                             if n != before_reasons.get(c, 0)), proto.NakCode.BAD_FRAMING)
                self._reject(frame[:-1], int(code), t_emu)
            for m in msgs:
                self.stats["rx_frames"] += 1
                self.handle(m, t_emu)

    def tick(self, t_emu: float, telemetry: bool = True) -> None:
        """One 10 ms period: watchdog, twin step with the applied power, IMU, telemetry."""
        fw, c = self.fw, self.cfg
        now_ms = self.millis(t_emu)
        if fw.armed and (now_ms - fw.last_cmd_ms) >= c.cmd_timeout_ms:
            fw.zero()
            fw.faults |= int(proto.FaultFlag.WATCHDOG_TRIPPED)
            self._trace_event(event="watchdog", duties=list(fw.duties))
        if self.booting_until is None:  # in reset the bound neither heats nor cools
            cut = self.therm.step(fw.peak)
            if cut:
                fw.faults |= int(proto.FaultFlag.THERMAL_LIMIT)
                for i in range(fw.n_channels):
                    if cut & (1 << i):
                        fw.duties[i] = 0
                self._trace_event(event="thermal_cut", channels=[
                    i for i in range(fw.n_channels) if cut & (1 << i)],
                    duties=list(fw.duties))
        fw.peak = list(fw.duties)
        u = np.array([fw.duties[ch] for ch in c.channels], float) / proto.DUTY_FULL_SCALE
        self.pose = self.plant.step(u * self.p_max, self._fan_multiplier(t_emu))
        self.stats["ticks"] += 1
        stalled = c.imu_stall_after_s is not None and t_emu >= c.imu_stall_after_s
        if not stalled:
            qs = []
            plate = np.array([1.0, 0.0, 0.0, 0.0])
            for th, ph in np.reshape(self.pose, (-1, 2)):  # plate i: modules 1..i composed
                plate = quat_mul(plate, plate_quaternion(float(th), float(ph)))
                qs.append(tuple(float(v) for v in
                                quat_mul(quat_mul(self.q_base, plate), self.q_mount)))
            self.imu_qs = qs
            self.imu_q = qs[0]
            self.imu_euler = quat_to_euler(qs[0])
            self.imu_last_t = t_emu
        age_ms = int(round((t_emu - self.imu_last_t) * 1000))
        if c.imu_pty:
            if not stalled:
                self._write_imu(t_emu)
            age_ms = 0xFFFF  # the Mega itself has no IMU
        if age_ms > IMU_STALE_MS or fw.n_imus > self.n_modules:  # (an IMU not wired)
            fw.faults |= int(proto.FaultFlag.IMU_STALE)
        else:
            fw.faults &= ~int(proto.FaultFlag.IMU_STALE)
        if telemetry and self.booting_until is None:
            self._send(proto.Telemetry(
                time_ms=now_ms, faults=proto.FaultFlag(fw.faults), last_rx_seq=fw.last_rx_seq,
                rx_rejected=fw.rx_rejected,
                imu_age_ms=0xFFFF if c.imu_pty else min(age_ms, 0xFFFE),
                imu_timestamp_us=0 if c.imu_pty else int(self.imu_last_t * 1e6),
                quaternion=(1.0, 0.0, 0.0, 0.0) if c.imu_pty else self.imu_q,
                euler=(0.0, 0.0, 0.0) if c.imu_pty else self.imu_euler,
                duties=tuple(fw.duties), seq=fw.tx_seq), t_emu)
            if fw.n_imus > 1:
                self._send(self._imu_telemetry(now_ms, age_ms), t_emu)
            if fw.fan_mask:
                self._send(self._fan_telemetry(now_ms), t_emu)

    def _imu_telemetry(self, now_ms: int, age_ms: int) -> proto.ImuTelemetry:
        """IMUs 2 .. n_imus (Serial2, Serial3); one the twin does not have never reports."""
        idx = tuple(range(1, self.fw.n_imus))
        wired = [i < self.n_modules for i in idx]
        return proto.ImuTelemetry(
            time_ms=now_ms, indices=idx,
            ages_ms=tuple(min(age_ms, 0xFFFE) if w else 0xFFFF for w in wired),
            timestamps_us=tuple(int(self.imu_last_t * 1e6) if w else 0 for w in wired),
            quaternions=tuple(self.imu_qs[i] if w else (1.0, 0.0, 0.0, 0.0)
                              for i, w in zip(idx, wired, strict=True)))

    # ------------------------------------------------------------------ main loop
    def _poll_connection(self, t_emu: float) -> bool:
        """Update :attr:`connected` from the pty's hang-up state; True if bytes wait."""
        res = self._poll.poll(0)
        hup = bool(res and res[0][1] & select.POLLHUP)
        readable = bool(res and res[0][1] & select.POLLIN)
        if hup and self.connected:
            self.connected = False
            self._trace_event(event="host_closed")
        elif not hup and not self.connected:
            self.connected = True
            self._trace_event(event="host_opened")
            if self.cfg.dtr_reset:
                self.boot(t_emu, int(proto.ResetCause.EXTERNAL))
        return readable and not hup

    def serve(self) -> int:
        """Run until ``die_after_s`` (or forever); returns the exit status (0)."""
        if self.master is None:
            self.open()
        c = self.cfg
        wall0 = time.monotonic()
        next_tick = TICK_S
        replug_at = c.replug_after_s
        reboot_at = c.reboot_after_s
        period_ticks = max(1, int(round(c.telemetry_period_ms / 10)))
        try:
            while True:
                t_emu = (time.monotonic() - wall0) * c.speed
                self._t_emu = t_emu
                if c.die_after_s is not None and t_emu >= c.die_after_s:
                    self._trace_event(event="die", duties=list(self.fw.duties))
                    return 0
                if replug_at is not None and t_emu >= replug_at:
                    self._trace_event(event="unplug", duties=list(self.fw.duties))
                    self._close_pty()
                    self.fw.zero()  # USB power lost: the MCU is off
                    while (time.monotonic() - wall0) * c.speed < replug_at + c.replug_downtime_s:
                        time.sleep(0.005)
                    replug_at = None
                    t_emu = (time.monotonic() - wall0) * c.speed
                    self.boot(t_emu, int(proto.ResetCause.POWER_ON))
                    self.booting_until = t_emu + c.boot_delay_s
                    self.open()
                    continue
                if reboot_at is not None and t_emu >= reboot_at:
                    reboot_at = None
                    self.boot(t_emu, int(proto.ResetCause.WATCHDOG))
                readable = self._poll_connection(t_emu)
                if readable:
                    try:
                        data = os.read(self.master, 4096)  # type: ignore[arg-type]
                    except (BlockingIOError, InterruptedError):
                        data = b""
                    except OSError as exc:
                        if exc.errno != errno.EIO:
                            raise
                        data = b""
                    if data:
                        self._receive(data, t_emu)
                due = int((t_emu - next_tick) // TICK_S) + 1 if next_tick <= t_emu else 0
                if due > MAX_CATCH_UP_TICKS:
                    # cannot keep up (CPU): let emulated time slip instead of bursting
                    slip = (due - 1) * TICK_S
                    wall0 += slip / c.speed
                    t_emu -= slip
                    self.stats["overruns"] += 1
                while next_tick <= t_emu:
                    self._t_emu = next_tick
                    if self.booting_until is not None and next_tick >= self.booting_until:
                        self._finish_boot(next_tick)  # on a tick: millis() starts at 0
                    self.tick(next_tick, self.stats["ticks"] % period_ticks == 0)
                    next_tick += TICK_S
                self._t_emu = t_emu
                self._flush_out(t_emu)
                wait_wall = max(0.0, (next_tick - t_emu) / c.speed)
                if self.outq:
                    wait_wall = min(wait_wall, max(0.0, (self.outq[0][0] - t_emu) / c.speed))
                if self.connected:
                    self._poll.poll(min(wait_wall, 0.02) * 1000)
                else:
                    time.sleep(min(wait_wall, 0.002))
        finally:
            self._close_pty()
            if self.imu_master is not None:
                os.close(self.imu_master)
                self.imu_master = None
            if c.link_path and Path(c.link_path).is_symlink():
                Path(c.link_path).unlink()
            self._trace_event(event="exit", duties=list(self.fw.duties), stats=self.stats)
            if self._trace is not None:
                self._trace.close()
            print(f"emulator: exit after {self._t_emu:.2f} s emulated; {self.stats}",
                  file=sys.stderr, flush=True)


def serve(config: EmulatorConfig, out: TextIO | None = None) -> int:
    """Build an :class:`Emulator`, print its pty path and serve until it dies."""
    import signal
    import threading

    if threading.current_thread() is threading.main_thread():
        # SIGTERM -> SystemExit, so that the pty, symlink and trace are closed properly
        signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    emu = Emulator(config, out)
    emu.open()
    return emu.serve()


class EmulatorProcess:
    """``tcawrist rig emulate`` in a subprocess (for tests, benchmarks and scripts).

    Parameters
    ----------
    *args
        Command-line options of ``rig emulate`` (``"--speed", "5"``, ...).
    start_timeout_s
        How long to wait for the pty path(s) on stdout.

    Attributes
    ----------
    path : str
        The device pty.
    imu_path : str or None
        The IMU pty (with ``--imu-pty``).

    Examples
    --------
    >>> with EmulatorProcess("--speed", "5") as emu:  # doctest: +SKIP
    ...     link = RigLink(emu.path)
    """

    def __init__(self, *args: str, start_timeout_s: float = 30.0) -> None:
        import subprocess

        self.args = [str(a) for a in args]
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "tcawrist.cli.rig", "emulate", *self.args],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        self._out = b""
        self.path = self._readline(start_timeout_s)
        self.imu_path = self._readline(start_timeout_s) if "--imu-pty" in self.args else None

    def _readline(self, timeout: float) -> str:
        assert self.proc.stdout is not None
        fd = self.proc.stdout.fileno()
        end = time.monotonic() + timeout
        while b"\n" not in self._out and time.monotonic() < end:
            if select.select([fd], [], [], max(0.0, end - time.monotonic()))[0]:
                chunk = os.read(fd, 4096)
                if not chunk:
                    break
                self._out += chunk
        raw, _, self._out = self._out.partition(b"\n")
        line = raw.decode(errors="replace").strip()
        if not line.startswith("/"):
            self.kill()
            err = self.proc.stderr.read().decode(errors="replace") if self.proc.stderr else ""
            raise RuntimeError(f"emulator did not start (args {self.args}): {line!r} {err}")
        return line

    def alive(self) -> bool:
        """Whether the process still runs."""
        return self.proc.poll() is None

    def kill(self) -> None:
        """Terminate the process (idempotent)."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except Exception:  # noqa: BLE001
                self.proc.kill()
                self.proc.wait(5)

    def __enter__(self) -> EmulatorProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.kill()
        for f in (self.proc.stdout, self.proc.stderr):
            if f is not None:
                f.close()
