"""Serial link to the tcawrist firmware: handshake, powers, telemetry, safe shutdown.

:class:`RigLink` opens the Mega's serial port (exclusively), runs the handshake of
``docs/protocol.md`` §8 (wait for the boot HELLO_REPLY that follows the DTR auto-reset,
else send HELLO every 200 ms), checks the firmware's protocol version, channel count, cap
and watchdog, clears latched faults and sets per-channel caps. A reader thread decodes
the device's frames and keeps the latest TELEMETRY with its host receive time; lost
device frames are counted from gaps in the device's sequence numbers.

:meth:`RigLink.set_powers` converts watts to duty per channel: ``duty = P / P_max`` with
``P_max = V^2 / R`` of that channel, clipped to ``[0, cap]`` where ``cap`` is the smaller
of the host's ``duty_cap`` and the firmware's hard cap (80 %).

Used as a context manager, the link always commands zero power and sends STOP on exit
(and the firmware's 500 ms command watchdog zeroes the outputs if even that fails).

Errors are :class:`RigError` subclasses whose messages name the problem and the fix:
:class:`PortNotFoundError`, :class:`PortBusyError`, :class:`PortPermissionError`,
:class:`HandshakeTimeoutError`, :class:`FirmwareMismatchError`, :class:`LinkLostError`,
:class:`DeviceThermalLimitError`.

What the link can tell and reports honestly: a port that sends back the host's own
frames (a loopback) is named as such in the handshake error; :attr:`RigLink.shutdown_acked`
says whether the final STOP was acknowledged (delivered) or not; the device's
THERMAL_LIMIT fault (its own thermal bound cut a channel) makes every later
:meth:`RigLink.set_powers` asking for power raise :class:`DeviceThermalLimitError`
(zero power is always sent); :meth:`RigLink.device_time_ratio` is the device clock's rate
against the host's wall clock, from the telemetry time stamps (1 on a real board,
``--speed`` on the emulator).

Reconnection (:meth:`RigLink.reconnect`): after the port disappears, try to reopen the
same path every 0.2 s for up to ``timeout_s`` and rerun the full handshake (the device
has rebooted: outputs zero, caps default). The caller decides whether to continue.
"""

from __future__ import annotations

import dataclasses
import errno
import math
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any

import numpy as np

from tcawrist.hardware import protocol as proto

__all__ = [
    "RigError",
    "PortNotFoundError",
    "PortBusyError",
    "PortPermissionError",
    "HandshakeTimeoutError",
    "FirmwareMismatchError",
    "LinkLostError",
    "DeviceThermalLimitError",
    "LinkConfig",
    "LinkStats",
    "FAN_CHANNELS_ALLOWED",
    "check_fan_channels",
    "RigLink",
    "open_serial",
    "available_ports",
    "N100Reader",
]

HOST_BAUD = 250_000
#: Message types only the host sends: received back, they are an echo.
_HOST_TYPES = (proto.Hello, proto.Heartbeat, proto.Stop, proto.ClearFaults, proto.SetPowers,
               proto.SetCaps, proto.Configure, proto.SetFans)
#: Channels the Mega firmware has (``firmware/src/config.h``).
N_CHANNELS = 12
#: Channels the firmware lets the host make fans (``config.h`` ``FAN_ALLOWED_MASK``).
FAN_CHANNELS_ALLOWED = (3, 4, 5, 9, 10)
#: N100 ports of the Mega (Serial1..Serial3): the most modules a rig has.
MAX_IMUS = 3


class RigError(RuntimeError):
    """Base class of rig errors; the message says what went wrong and what to do."""


class PortNotFoundError(RigError):
    """The serial port does not exist."""


class PortBusyError(RigError):
    """Another process holds the serial port."""


class PortPermissionError(RigError):
    """The user may not open the serial port."""


class HandshakeTimeoutError(RigError):
    """The device did not answer the handshake in time."""


class FirmwareMismatchError(RigError):
    """The device runs an incompatible firmware or protocol version."""


class DeviceThermalLimitError(RigError):
    """The firmware's device-side thermal limit cut a channel (fault THERMAL_LIMIT)."""


class LinkLostError(RigError):
    """The port vanished or failed during a session."""


def available_ports() -> list[str]:
    """Serial ports pyserial can see (device paths)."""
    try:
        from serial.tools import list_ports

        return sorted(p.device for p in list_ports.comports())
    except Exception:  # noqa: BLE001 - only used to enrich an error message
        return []


def open_serial(port: str, baudrate: int, exclusive: bool = True, timeout: float = 0.02,
                what: str = "rig") -> Any:
    """Open a serial port, turning pyserial's errors into :class:`RigError` subclasses.

    Parameters
    ----------
    port
        Device path (``/dev/ttyACM0``, ``COM3``, a pty).
    baudrate
        Baud rate.
    exclusive
        Lock the port (POSIX ``flock``) so that no second process can open it.
    timeout
        Read timeout (s).
    what
        Name of the device, for messages.
    """
    import serial

    try:
        return serial.Serial(port, baudrate, timeout=timeout, write_timeout=1.0,
                             exclusive=exclusive)
    except serial.SerialException as exc:
        text = str(exc)
        code = getattr(exc, "errno", None)
        if code == errno.ENOENT or "No such file" in text or "FileNotFoundError" in text:
            ports = available_ports()
            seen = f"ports present: {', '.join(ports)}" if ports else "no serial ports found"
            raise PortNotFoundError(
                f"{what} port {port}: no such device ({seen}); check the USB cable and the "
                f"--port value") from None
        if (code in (errno.EAGAIN, errno.EBUSY, errno.EWOULDBLOCK)
                or "exclusively lock" in text or "busy" in text.lower()):
            raise PortBusyError(
                f"{what} port {port} is busy: another process has it open (a serial monitor, "
                f"the Arduino IDE, a second tcawrist?); close it and retry "
                f"(find it with 'fuser {port}')") from None
        if code in (errno.EACCES, errno.EPERM) or "Permission denied" in text:
            raise PortPermissionError(
                f"{what} port {port}: permission denied; add yourself to the port's group "
                f"(Debian/Ubuntu: 'sudo usermod -aG dialout $USER', then log in again)"
            ) from None
        raise RigError(f"{what} port {port}: cannot open: {text}") from None


def check_fan_channels(fans: Sequence[int], heaters: Sequence[int]) -> None:
    """Fan channels are distinct, allowed by the firmware and share no timer with a heater.

    Raises
    ------
    ValueError
        Naming the channel and the rule.
    """
    fans = tuple(fans)
    if len(set(fans)) != len(fans):
        raise ValueError(f"fan channels: must be distinct, got {fans}")
    bad = [c for c in fans if c not in FAN_CHANNELS_ALLOWED]
    if bad:
        raise ValueError(f"fan channels: {bad[0]} cannot drive a fan; the firmware allows "
                         f"channels {', '.join(map(str, FAN_CHANNELS_ALLOWED))} "
                         f"(FAN_ALLOWED_MASK, docs/hardware.md)")
    for c in fans:
        mates = [h for h in heaters if h // 3 == c // 3]
        if mates:
            g = 3 * (c // 3)
            raise ValueError(f"fan channel {c} shares its timer with TCA channel {mates[0]}: a "
                             f"fan runs its timer (channels {g}-{g + 2}) at 25 kHz, so no TCA "
                             f"may be on it")


@dataclass(frozen=True)
class LinkConfig:
    """Host-side link settings.

    Attributes
    ----------
    baudrate
        Host link rate (250000, exact on the 16 MHz Mega).
    channels
        Firmware channel driving TCA (side) 1, 2, 3; for an arm of N modules, 3N channels,
        module-major (module 1's TCAs 1, 2, 3 first).
    resistance_ohm
        Electrical resistance of each channel's load (Ω; with several TCAs in parallel per
        side, their parallel resistance), one per channel.
    supply_voltage_V
        TCA supply voltage (V).
    duty_cap
        Host duty limit as a fraction (the firmware's hard cap of 80 % applies on top).
    boot_wait_s
        How long to wait silently for the boot HELLO_REPLY after opening.
    hello_interval_s, hello_timeout_s
        HELLO resend period and how long to keep trying.
    ack_timeout_s, ack_retries
        Wait for an ACK of STOP/CLEAR_FAULTS/SET_CAPS and resend attempts.
    exclusive
        Lock the port against other processes.
    fan_channels
        Firmware channel driving fan 1, 2, ... (``docs/hardware.md``, fans): three, one per
        TCA, or one shared; empty: no fans (the firmware is then never sent CONFIGURE, and
        a firmware older than 0.3.0 works as before). A fan takes its whole timer: no TCA
        channel may share it.

    The number of modules is ``len(channels) / 3``; their IMUs are the N100s on the Mega's
    Serial1 .. SerialN (an arm's IMUs 2 and 3 need firmware 0.3.0: CONFIGURE ``n_imus``).
    """

    baudrate: int = HOST_BAUD
    channels: tuple[int, int, int] = (0, 1, 2)
    resistance_ohm: tuple[float, float, float] = (20.0, 20.0, 20.0)
    supply_voltage_V: float = 12.0
    duty_cap: float = 0.8
    boot_wait_s: float = 3.0
    hello_interval_s: float = 0.2
    hello_timeout_s: float = 2.0
    ack_timeout_s: float = 0.25
    ack_retries: int = 3
    exclusive: bool = True
    fan_channels: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "channels", tuple(int(c) for c in self.channels))
        object.__setattr__(self, "fan_channels", tuple(int(c) for c in self.fan_channels))
        object.__setattr__(self, "resistance_ohm", tuple(float(r) for r in self.resistance_ohm))
        n = len(self.channels)
        if n not in (3, 6, 9) or len(set(self.channels)) != n:
            raise ValueError(f"LinkConfig.channels: need 3 distinct channels (9 for a "
                             f"3-module arm: three per module, at most {MAX_IMUS} modules), "
                             f"got {self.channels}")
        if not all(0 <= c < N_CHANNELS for c in self.channels):
            raise ValueError(f"LinkConfig.channels: channels are 0..{N_CHANNELS - 1}, got "
                             f"{self.channels}")
        if len(self.resistance_ohm) != n or not all(r > 0 and math.isfinite(r)
                                                    for r in self.resistance_ohm):
            raise ValueError(f"LinkConfig.resistance_ohm: need {n} values > 0, got "
                             f"{self.resistance_ohm}")
        if not (math.isfinite(self.supply_voltage_V) and self.supply_voltage_V > 0):
            raise ValueError(f"LinkConfig.supply_voltage_V must be > 0, got "
                             f"{self.supply_voltage_V}")
        if not 0 < self.duty_cap <= 1:
            raise ValueError(f"LinkConfig.duty_cap must be in (0, 1], got {self.duty_cap}")
        for name in ("boot_wait_s", "hello_interval_s", "hello_timeout_s", "ack_timeout_s"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"LinkConfig.{name} must be >= 0 s")
        check_fan_channels(self.fan_channels, self.channels)

    @property
    def fan_mask(self) -> int:
        """The fan channels as CONFIGURE's bit mask."""
        return sum(1 << c for c in self.fan_channels)

    @property
    def n_modules(self) -> int:
        """Modules (three channels and one IMU each)."""
        return len(self.channels) // 3

    @property
    def needs_configure(self) -> bool:
        """Whether the handshake sends CONFIGURE (fans or more than one IMU)."""
        return bool(self.fan_channels) or self.n_modules > 1

    @classmethod
    def from_params(cls, params: Any, **overrides: Any) -> LinkConfig:
        """Resistance per side and supply voltage from a :class:`~tcawrist.params.WristParams`."""
        r = params.resistance_per_side_ohm
        kw: dict[str, Any] = {"resistance_ohm": (r, r, r),
                              "supply_voltage_V": params.supply.supply_voltage_V}
        kw.update(overrides)
        return cls(**kw)

    @classmethod
    def from_arm(cls, arm: Any, **overrides: Any) -> LinkConfig:
        """Per-channel resistances (each module's per side) and the supply voltage of an
        :class:`~tcawrist.arm_params.ArmParams`; channels ``0 .. 3N - 1`` unless given.

        Raises
        ------
        ValueError
            The modules' supply voltages differ (one supply drives every channel).
        """
        volts = {float(m.wrist.supply.supply_voltage_V) for m in arm.modules}
        if len(volts) != 1:
            raise ValueError(f"the arm's modules have supply voltages {sorted(volts)} V: the "
                             f"rig drives every channel from one supply; give them one value")
        r = tuple(float(m.wrist.resistance_per_side_ohm) for m in arm.modules for _ in range(3))
        kw: dict[str, Any] = {"channels": tuple(range(3 * arm.n_modules)), "resistance_ohm": r,
                              "supply_voltage_V": volts.pop()}
        kw.update(overrides)
        return cls(**kw)

    @property
    def max_power_W(self) -> np.ndarray:
        """Power at 100 % duty per channel, ``V^2 / R`` (W)."""
        return self.supply_voltage_V ** 2 / np.asarray(self.resistance_ohm)


@dataclass
class LinkStats:
    """Link health counters (since :meth:`RigLink.open`).

    Attributes
    ----------
    telemetry
        TELEMETRY frames received.
    frames_lost
        Device frames missing from the sequence numbers.
    frames_rejected
        Frames the host decoder rejected (CRC, framing, version, ...).
    naks
        NAKs received (the device rejected a host frame and zeroed its outputs).
    reboots
        Unexpected HELLO_REPLYs (the MCU restarted during the session).
    reconnects
        Successful :meth:`RigLink.reconnect` calls.
    sent
        Frames written.
    echoed
        Host-to-device frames received back (a loopback or an echoing adapter).
    """

    telemetry: int = 0
    frames_lost: int = 0
    frames_rejected: int = 0
    naks: int = 0
    reboots: int = 0
    reconnects: int = 0
    sent: int = 0
    echoed: int = 0
    nak_codes: dict[str, int] = field(default_factory=dict)


class RigLink:
    """Session with the tcawrist firmware over one serial port.

    Parameters
    ----------
    port
        Serial device path.
    config
        :class:`LinkConfig`.

    Attributes
    ----------
    hello : HelloReply or None
        The device's reply to the last handshake.
    stats : LinkStats
        Counters.
    events : list of (float, str)
        Notable happenings (monotonic time, text): reboots, NAKs, reconnects.
    last_duties : tuple of int
        Duties of the last SET_POWERS written (all 12 channels).
    """

    def __init__(self, port: str, config: LinkConfig | None = None) -> None:
        self.port = port
        self.config = config or LinkConfig()
        self.hello: proto.HelloReply | None = None
        self.stats = LinkStats()
        self.events: list[tuple[float, str]] = []
        self.last_duties: tuple[int, ...] = (0,) * N_CHANNELS
        self.cap_duty = int(round(self.config.duty_cap * proto.DUTY_FULL_SCALE))
        self._ser: Any = None
        self._seq = 0
        self._wlock = threading.Lock()
        self._cond = threading.Condition()
        self._decoder = proto.Decoder()
        self._reader: threading.Thread | None = None
        self._stop_reader = threading.Event()
        self._latest: proto.Telemetry | None = None
        self._latest_t = -math.inf
        self._latest_fans: proto.FanTelemetry | None = None
        self._latest_fans_t = -math.inf
        self._latest_imus: proto.ImuTelemetry | None = None
        self._latest_imus_t = -math.inf
        self._dev_seq: int | None = None
        self._replies: list[tuple[float, Any]] = []
        self._lost: str | None = None
        self._bytes_rx = 0
        self._rebooted = False
        self._thermal_limit: str | None = None
        self._clock: list[tuple[int, float]] = []  # (device ms, host s): first and last
        #: Whether the last :meth:`shutdown` got its STOP acknowledged (None: not yet run).
        self.shutdown_acked: bool | None = None

    # ------------------------------------------------------------------ state
    @property
    def is_open(self) -> bool:
        """Port open and not lost."""
        return self._ser is not None and self._lost is None

    @property
    def lost(self) -> str | None:
        """Why the port was lost (None while healthy)."""
        return self._lost

    @property
    def max_power_W(self) -> np.ndarray:
        """Largest commandable power per channel after the duty cap (W)."""
        return self.config.max_power_W * self.cap_duty / proto.DUTY_FULL_SCALE

    def latest(self) -> tuple[proto.Telemetry | None, float]:
        """Latest TELEMETRY and its host receive time (``time.monotonic()``)."""
        with self._cond:
            return self._latest, self._latest_t

    def latest_imus(self) -> tuple[proto.ImuTelemetry | None, float]:
        """Latest IMU_TELEMETRY (an arm's IMUs 2..N) and its host receive time."""
        with self._cond:
            return self._latest_imus, self._latest_imus_t

    def latest_fans(self) -> tuple[proto.FanTelemetry | None, float]:
        """Latest FAN_TELEMETRY and its host receive time (None before the first one)."""
        with self._cond:
            return self._latest_fans, self._latest_fans_t

    @property
    def thermal_limit(self) -> str | None:
        """Why the device's thermal limit is active (None if THERMAL_LIMIT was not seen)."""
        with self._cond:
            return self._thermal_limit

    def device_time_ratio(self) -> tuple[float, float] | None:
        """Device clock rate against the host's wall clock, from the telemetry time stamps.

        Returns
        -------
        (ratio, span_s) or None
            Device milliseconds per host millisecond between the first and the latest
            telemetry since the handshake, and the host time span that covers; None
            before two telemetry frames.
        """
        with self._cond:
            if len(self._clock) < 2:
                return None
            (m0, t0), (m1, t1) = self._clock[0], self._clock[-1]
        span = t1 - t0
        if span <= 0:
            return None
        return ((m1 - m0) & 0xFFFFFFFF) / 1e3 / span, span

    def take_reboot_flag(self) -> bool:
        """True (once) if the device announced a reboot since the last call."""
        with self._cond:
            flag, self._rebooted = self._rebooted, False
            return flag

    # ------------------------------------------------------------------ open/close
    def open(self) -> proto.HelloReply:
        """Open the port and run the handshake.

        Returns
        -------
        HelloReply

        Raises
        ------
        PortNotFoundError, PortBusyError, PortPermissionError
            The port cannot be opened.
        HandshakeTimeoutError
            No HELLO_REPLY within ``boot_wait_s + hello_timeout_s``.
        FirmwareMismatchError
            Protocol version, channel count or watchdog differ from what this host needs.
        """
        if self._ser is not None:
            raise RigError(f"rig port {self.port}: already open")
        self._ser = open_serial(self.port, self.config.baudrate, self.config.exclusive)
        self._lost = None
        self.hello = None
        self._start_reader()
        try:
            return self._handshake()
        except BaseException:
            self._close_port()
            raise

    def _start_reader(self) -> None:
        try:
            self._ser.reset_input_buffer()  # bytes from before the (DTR) reset
        except Exception:  # noqa: BLE001 - a pty may not support it
            pass
        # A fresh decoder, *without* Decoder.reset()'s skip-to-first-delimiter: the input
        # buffer was just flushed, and the first frame after a DTR reset is normally the
        # boot HELLO_REPLY, which the skip would swallow. A leading partial frame is
        # rejected (and counted) instead.
        self._decoder = proto.Decoder()
        self._dev_seq = None
        self._latest, self._latest_t = None, -math.inf
        self._latest_fans, self._latest_fans_t = None, -math.inf
        self._latest_imus, self._latest_imus_t = None, -math.inf
        self._replies.clear()
        self._bytes_rx = 0
        self._clock = []
        self.stats.echoed = 0
        self._stop_reader.clear()
        self._reader = threading.Thread(target=self._read_loop, name="rig-link-reader",
                                        daemon=True)
        self._reader.start()

    def _close_port(self) -> None:
        self._stop_reader.set()
        if self._reader is not None and self._reader is not threading.current_thread():
            self._reader.join(timeout=1.0)
        self._reader = None
        if self._ser is not None:
            try:
                self._ser.close()
            except Exception:  # noqa: BLE001 - closing a vanished port
                pass
        self._ser = None

    def close(self) -> None:
        """Close without commanding anything (see :meth:`shutdown` for the safe exit)."""
        self._close_port()

    def shutdown(self) -> bool:
        """Command zero power, send STOP (until ACKed) and close. Never raises.

        Returns
        -------
        bool
            True if the device acknowledged the STOP.
        """
        acked = False
        if self.is_open:
            try:
                self.set_duties((0,) * N_CHANNELS)
                acked = self.stop()
            except RigError:
                acked = False
        self._close_port()
        self.shutdown_acked = acked
        return acked

    def __enter__(self) -> RigLink:
        if self._ser is None:
            self.open()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.shutdown()

    # ------------------------------------------------------------------ reader
    def _read_loop(self) -> None:
        import serial

        ser = self._ser
        while not self._stop_reader.is_set():
            try:
                data = ser.read(max(1, ser.in_waiting))
            except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                if not self._stop_reader.is_set():
                    self._mark_lost(f"read failed: {exc}")
                return
            if data:
                self._bytes_rx += len(data)
                self._dispatch(self._decoder.feed(data))

    def _mark_lost(self, why: str) -> None:
        with self._cond:
            if self._lost is None:
                self._lost = why
                self.events.append((time.monotonic(), f"port lost: {why}"))
            self._cond.notify_all()

    def _dispatch(self, msgs: list[Any]) -> None:
        now = time.monotonic()
        with self._cond:
            self.stats.frames_rejected = self._decoder.frames_rejected
            for m in msgs:
                if isinstance(m, _HOST_TYPES):  # our own frame came back: a loopback
                    self.stats.echoed += 1
                    continue
                if self._dev_seq is not None:
                    self.stats.frames_lost += (m.seq - self._dev_seq - 1) & 0xFF
                self._dev_seq = m.seq
                if isinstance(m, proto.Telemetry):
                    self._latest, self._latest_t = m, now
                    self.stats.telemetry += 1
                    if len(self._clock) < 2:
                        self._clock.append((m.time_ms, now))
                    else:
                        self._clock[-1] = (m.time_ms, now)
                    if m.faults & proto.FaultFlag.THERMAL_LIMIT and self._thermal_limit is None:
                        held = [i for i, d in enumerate(m.duties) if d == 0
                                and self.last_duties[i] > 0]
                        self._thermal_limit = (
                            "the device's thermal limit cut "
                            + (f"channel(s) {', '.join(map(str, held))}" if held
                               else "a channel")
                            + " (fault THERMAL_LIMIT): its worst-case bound of a TCA's "
                              "temperature reached T_max - margin, so the host's thermal "
                              "estimate runs colder than the rig (check --model's "
                              "conductance and thermal mass against an identified rig) or "
                              "the guard was bypassed; let the TCAs cool before the next "
                              "run (docs/hardware.md, Device thermal limit)")
                        self.events.append((now, "device thermal limit (THERMAL_LIMIT)"))
                    continue
                if isinstance(m, proto.FanTelemetry):
                    self._latest_fans, self._latest_fans_t = m, now
                    continue
                if isinstance(m, proto.ImuTelemetry):
                    self._latest_imus, self._latest_imus_t = m, now
                    continue
                if isinstance(m, proto.HelloReply) and self.hello is not None:
                    self.stats.reboots += 1
                    self._rebooted = True
                    self.events.append((now, f"device rebooted (reset cause "
                                             f"{proto.ResetCause(m.reset_cause)!r})"))
                if isinstance(m, proto.Nak):
                    self.stats.naks += 1
                    try:
                        name = proto.NakCode(m.code).name
                    except ValueError:
                        name = str(m.code)
                    self.stats.nak_codes[name] = self.stats.nak_codes.get(name, 0) + 1
                self._replies.append((now, m))
                del self._replies[:-64]
            self._cond.notify_all()

    def _wait_reply(self, pred: Any, since: float, timeout: float) -> Any:
        end = time.monotonic() + timeout
        with self._cond:
            while True:
                for t, m in self._replies:
                    if t >= since and pred(m):
                        return m
                if self._lost is not None:
                    raise LinkLostError(f"rig port {self.port} lost: {self._lost}")
                left = end - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)

    # ------------------------------------------------------------------ writing
    def _write(self, msg: Any) -> int:
        """Send a message with the next host sequence number; returns that number."""
        import serial

        if self._ser is None:
            raise LinkLostError(f"rig port {self.port}: not open")
        if self._lost is not None:
            raise LinkLostError(f"rig port {self.port} lost: {self._lost}")
        with self._wlock:
            seq = self._seq
            self._seq = (self._seq + 1) & 0xFF
            frame = proto.encode(dataclasses.replace(msg, seq=seq))
            try:
                self._ser.write(frame)
            except (serial.SerialException, OSError) as exc:
                self._mark_lost(f"write failed: {exc}")
                raise LinkLostError(f"rig port {self.port} lost: write failed: {exc}") from None
            self.stats.sent += 1
        return seq

    def _request(self, msg: Any) -> bool:
        """Send until ACKed (``ack_retries`` attempts); False on NAK or no answer."""
        return isinstance(self._request_reply(msg), proto.Ack)

    def _request_reply(self, msg: Any) -> proto.Ack | proto.Nak | None:
        """Send until ACKed (``ack_retries`` attempts); the ACK, else the last NAK or None."""
        last = None
        for _ in range(max(1, self.config.ack_retries)):
            t0 = time.monotonic()
            seq = self._write(msg)
            rep = self._wait_reply(
                lambda m, s=seq: isinstance(m, proto.Ack | proto.Nak) and (
                    (isinstance(m, proto.Ack) and m.acked_seq == s)
                    or (isinstance(m, proto.Nak) and m.nak_seq == s)),
                t0, self.config.ack_timeout_s)
            if isinstance(rep, proto.Ack):
                return rep
            last = rep if rep is not None else last
        return last

    def set_duties(self, duties: Sequence[int]) -> None:
        """Send SET_POWERS with raw duties for channels ``0 .. len-1`` (others 0)."""
        d = tuple(int(v) for v in duties)
        if len(d) > N_CHANNELS:
            raise ValueError(f"set_duties: {len(d)} channels > {N_CHANNELS}")
        self._write(proto.SetPowers(duties=d))
        self.last_duties = d + (0,) * (N_CHANNELS - len(d))

    def watts_to_duties(self, watts: Any) -> tuple[np.ndarray, np.ndarray]:
        """Duties for the channels' powers and the powers they produce.

        Parameters
        ----------
        watts
            Powers of TCA (side) 1, 2, 3 (W; 3N for an arm, module-major); NaN and negative
            values become 0.

        Returns
        -------
        duties : ndarray of int (3N,)
            ``round(P / P_max * 65535)`` clipped to ``[0, cap]``.
        commanded_W : ndarray (3N,)
            ``duty / 65535 * P_max`` (W).
        """
        w = np.asarray(watts, float).reshape(len(self.config.channels))
        w = np.where(np.isfinite(w), np.maximum(w, 0.0), 0.0)
        pmax = self.config.max_power_W
        duty = np.clip(np.rint(w / pmax * proto.DUTY_FULL_SCALE), 0, self.cap_duty).astype(int)
        return duty, duty / proto.DUTY_FULL_SCALE * pmax

    def set_powers(self, watts: Any) -> np.ndarray:
        """Command the TCA powers (W, one per channel); returns what was commanded after the
        cap (W).

        Raises
        ------
        DeviceThermalLimitError
            Power was asked for after the device reported THERMAL_LIMIT (zero power is
            sent first, and is always accepted).
        """
        duty, cmd = self.watts_to_duties(watts)
        why = self.thermal_limit
        if why is not None and duty.any():
            self.set_duties((0,) * N_CHANNELS)
            raise DeviceThermalLimitError(f"rig port {self.port}: {why}")
        out = [0] * (max(self.config.channels) + 1)
        for ch, d in zip(self.config.channels, duty, strict=True):
            out[ch] = int(d)
        self.set_duties(out)
        return cmd

    def fans_to_duties(self, fractions: Any) -> tuple[tuple[int, ...], np.ndarray]:
        """SET_FANS duties (ascending channel order) for fan commands in fan order.

        Parameters
        ----------
        fractions
            Duty of fan 1, 2, ... in [0, 1] (``LinkConfig.fan_channels`` order); values
            outside are clipped, NaN runs the fan at full speed (the safe side: cooling).

        Returns
        -------
        duties : tuple of int
            The SET_FANS payload.
        commanded : ndarray
            The fractions those duties are, in fan order.
        """
        chans = self.config.fan_channels
        v = np.asarray(fractions, float).reshape(len(chans))
        v = np.where(np.isfinite(v), np.clip(v, 0.0, 1.0), 1.0)
        d = np.rint(v * proto.DUTY_FULL_SCALE).astype(int)
        by_ch = dict(zip(chans, d.tolist(), strict=True))
        return tuple(by_ch[c] for c in sorted(chans)), d / proto.DUTY_FULL_SCALE

    def set_fans(self, fractions: Any) -> np.ndarray:
        """Command the fan duties (fan order, 0..1); returns the commanded fractions."""
        duties, cmd = self.fans_to_duties(fractions)
        self._write(proto.SetFans(duties=duties))
        return cmd

    def heartbeat(self) -> None:
        """Refresh the command watchdog without changing the outputs."""
        self._write(proto.Heartbeat())

    def stop(self) -> bool:
        """All outputs off and watchdog disarmed; True if ACKed."""
        self.last_duties = (0,) * N_CHANNELS
        return self._request(proto.Stop())

    def clear_faults(self) -> bool:
        """Clear latched fault flags; True if ACKed (then THERMAL_LIMIT is forgotten too:
        the device raises it again if a channel is still held)."""
        ok = self._request(proto.ClearFaults())
        if ok:
            with self._cond:
                self._thermal_limit = None
        return ok

    # ------------------------------------------------------------------ handshake
    def _handshake(self) -> proto.HelloReply:
        c = self.config
        t_open = time.monotonic()
        # 1. wait silently for the boot announcement (the bootloader may eat our bytes);
        #    valid TELEMETRY means the application already runs (no DTR reset): go on.
        with self._cond:
            end = t_open + c.boot_wait_s
            while True:
                rep = next((m for _, m in self._replies if isinstance(m, proto.HelloReply)),
                           None)
                if rep is not None or self._latest is not None or self._lost is not None:
                    break
                left = end - time.monotonic()
                if left <= 0:
                    break
                self._cond.wait(min(left, 0.05))
        if self._lost is not None:
            raise LinkLostError(f"rig port {self.port} lost during the handshake: {self._lost}")
        # 2. ask
        t_hello = time.monotonic()
        while rep is None and time.monotonic() - t_hello < c.hello_timeout_s:
            t0 = time.monotonic()
            self._write(proto.Hello())
            rep = self._wait_reply(lambda m: isinstance(m, proto.HelloReply), t0,
                                   c.hello_interval_s)
        if rep is None:
            waited = time.monotonic() - t_open
            if self._bytes_rx == 0:
                why = ("received nothing at all: is this the Mega's port, is the firmware "
                       "flashed (docs/hardware.md, Flashing) and is the board powered?")
            elif self._decoder.frames_ok == 0:
                why = (f"received {self._bytes_rx} bytes but no valid frame "
                       f"({self._decoder.frames_rejected} rejected, last: "
                       f"{self._decoder.last_error}): wrong baud rate (the firmware uses "
                       f"{HOST_BAUD}) or not the tcawrist firmware")
            elif self.stats.echoed and self.stats.telemetry == 0:
                why = (f"the port sent back our own {self.stats.echoed} frame(s) and "
                       f"nothing else: a loopback (TX wired to RX, an echoing adapter or a "
                       f"pty with no device behind it), not the tcawrist firmware")
            elif self.stats.telemetry:
                why = "the device sends telemetry but does not answer HELLO"
            else:
                why = ("the device sends valid frames but no HELLO_REPLY and no telemetry: "
                       "check the firmware version")
            raise HandshakeTimeoutError(
                f"rig port {self.port}: no HELLO_REPLY within {waited:.1f} s; {why}")
        # 3. check
        if rep.protocol_version != proto.PROTOCOL_VERSION:
            fw = ".".join(map(str, rep.firmware_version))
            raise FirmwareMismatchError(
                f"rig port {self.port}: firmware {fw} speaks protocol version "
                f"{rep.protocol_version}, this host speaks version {proto.PROTOCOL_VERSION}; "
                f"flash the matching firmware (make -C firmware all, then avrdude, see "
                f"docs/hardware.md) or install the matching tcawrist")
        if rep.n_channels <= max(c.channels):
            raise FirmwareMismatchError(
                f"rig port {self.port}: firmware has {rep.n_channels} channels, the link is "
                f"configured for channels {c.channels}")
        if not 0 < rep.cmd_timeout_ms <= 2000:
            raise FirmwareMismatchError(
                f"rig port {self.port}: firmware command watchdog is {rep.cmd_timeout_ms} ms; "
                f"refusing to drive TCAs without a watchdog in 1..2000 ms")
        if rep.reset_cause & proto.ResetCause.WATCHDOG:
            self.events.append((time.monotonic(), "last reset was a hardware-watchdog reset "
                                "(firmware lock-up before this session)"))
        self.cap_duty = min(int(round(c.duty_cap * proto.DUTY_FULL_SCALE)), rep.max_duty)
        self.hello = rep
        # 4. clean slate: clear latched faults, caps (unused channels capped at 0)
        caps = [0] * N_CHANNELS
        for ch in c.channels:
            caps[ch] = self.cap_duty
        if not self.clear_faults():
            raise HandshakeTimeoutError(f"rig port {self.port}: CLEAR_FAULTS not acknowledged")
        if not self._request(proto.SetCaps(duties=tuple(caps[:rep.n_channels]))):
            raise HandshakeTimeoutError(f"rig port {self.port}: SET_CAPS not acknowledged")
        self._configure(rep)
        with self._cond:
            self._rebooted = False
        return rep

    def _configure_msg(self) -> proto.Configure:
        c = self.config
        return proto.Configure(fan_mask=c.fan_mask, n_imus=c.n_modules)

    def _configure(self, rep: proto.HelloReply) -> None:
        """CONFIGURE the fans and the IMUs (only for fans or an arm: an older firmware
        works as before for a wrist without fans)."""
        c = self.config
        if not c.needs_configure:
            return
        got = self._request_reply(self._configure_msg())
        if isinstance(got, proto.Ack):
            return
        fw = ".".join(map(str, rep.firmware_version))
        what = " and ".join(w for w, on in (("fan", bool(c.fan_channels)),
                                            (f"{c.n_modules}-IMU", c.n_modules > 1)) if on)
        if isinstance(got, proto.Nak) and got.code == proto.NakCode.UNKNOWN_TYPE:
            why = (f"it has no {what} support (CONFIGURE is new in 0.3.0): flash this "
                   f"firmware")
        elif isinstance(got, proto.Nak):
            code = (proto.NakCode(got.code).name if got.code in proto.NakCode._value2member_map_
                    else str(got.code))
            why = (f"it refuses fans on channels {list(c.fan_channels)} with {c.n_modules} "
                   f"IMU(s) ({code}): it was built with another FAN_ALLOWED_MASK")
        else:
            why = "no answer to CONFIGURE"
        raise FirmwareMismatchError(f"rig port {self.port}: firmware {fw}: {why} "
                                    f"(docs/hardware.md)")

    def rehandshake_after_reboot(self) -> None:
        """After an unexpected HELLO_REPLY: clear faults, restore the caps and the fans."""
        caps = [0] * N_CHANNELS
        for ch in self.config.channels:
            caps[ch] = self.cap_duty
        self.clear_faults()
        self._request(proto.SetCaps(duties=tuple(caps)))
        if self.config.needs_configure:
            self._request(self._configure_msg())

    def reconnect(self, timeout_s: float) -> proto.HelloReply:
        """Reopen the same port path and redo the handshake, for up to ``timeout_s``.

        Raises
        ------
        LinkLostError
            If the port did not come back (or the handshake failed) in time.
        """
        if self._ser is not None:  # zero first, if the port still takes a write
            try:
                self._ser.write(proto.encode(proto.SetPowers(duties=(0,) * N_CHANNELS,
                                                             seq=self._seq)))
                self.last_duties = (0,) * N_CHANNELS
            except Exception:  # noqa: BLE001 - the port is gone; the watchdog zeroes
                pass
        self._close_port()
        end = time.monotonic() + timeout_s
        last: Exception | None = None
        while True:
            try:
                self._ser = open_serial(self.port, self.config.baudrate, self.config.exclusive)
                self._lost = None
                self.hello = None
                self._start_reader()
                rep = self._handshake()
                self.stats.reconnects += 1
                self.events.append((time.monotonic(), "reconnected"))
                return rep
            except RigError as exc:
                last = exc
                self._close_port()
            if time.monotonic() >= end:
                raise LinkLostError(f"rig port {self.port}: did not come back within "
                                    f"{timeout_s:g} s (last error: {last})")
            time.sleep(0.2)


class N100Reader:
    """The N100 wired straight to the PC (its own USB-serial adapter), read in a thread.

    Parameters
    ----------
    port
        Serial device of the IMU's adapter.
    baudrate
        The N100's configured rate (115200 after reconfiguring it for the Mega; the
        factory setting is 921600, which a USB adapter can also do).
    exclusive
        Lock the port.

    Attributes
    ----------
    parser : N100Parser
        The FDILink parser (its counters tell the frame health).
    """

    def __init__(self, port: str, baudrate: int = 115_200, exclusive: bool = True) -> None:
        from tcawrist.hardware.n100 import N100Parser

        self.port, self.baudrate, self.exclusive = port, int(baudrate), exclusive
        self.parser = N100Parser()
        self._ser: Any = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._latest: Any = None
        self._latest_t = -math.inf
        self._lost: str | None = None

    @property
    def lost(self) -> str | None:
        """Why the IMU port failed (None while healthy)."""
        return self._lost

    def open(self, first_frame_timeout_s: float = 2.0) -> None:
        """Open the port and wait for the first AHRS frame.

        Raises
        ------
        PortNotFoundError, PortBusyError, PortPermissionError
            The port cannot be opened.
        HandshakeTimeoutError
            No valid AHRS frame within ``first_frame_timeout_s``.
        """
        self._ser = open_serial(self.port, self.baudrate, self.exclusive, what="IMU")
        self._lost = None
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, name="n100-reader", daemon=True)
        self._thread.start()
        end = time.monotonic() + first_frame_timeout_s
        while time.monotonic() < end:
            if self.latest()[0] is not None:
                return
            time.sleep(0.01)
        p = self.parser
        self.close()
        raise HandshakeTimeoutError(
            f"IMU port {self.port}: no valid N100 AHRS frame within {first_frame_timeout_s:g} s "
            f"({p.bytes_discarded} bytes discarded, {p.frames_rejected} frames rejected, "
            f"{p.frames_skipped} of other types); check the baud rate ({self.baudrate}) and "
            f"that AHRS output (0x41) is enabled")

    def _loop(self) -> None:
        import serial

        from tcawrist.hardware.n100 import N100Ahrs

        ser = self._ser
        while not self._stop.is_set():
            try:
                data = ser.read(max(1, ser.in_waiting))
            except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                if not self._stop.is_set():
                    self._lost = f"read failed: {exc}"
                return
            if not data:
                continue
            now = time.monotonic()
            for f in self.parser.feed(data):
                if isinstance(f, N100Ahrs):
                    with self._lock:
                        self._latest, self._latest_t = f, now

    def latest(self) -> tuple[Any, float]:
        """Latest :class:`~tcawrist.hardware.n100.N100Ahrs` and its host receive time."""
        with self._lock:
            return self._latest, self._latest_t

    def close(self) -> None:
        """Stop the thread and close the port."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        self._thread = None
        if self._ser is not None:
            try:
                self._ser.close()
            except Exception:  # noqa: BLE001
                pass
        self._ser = None
