"""Host <-> firmware binary protocol (see ``docs/protocol.md``, the specification).

Wire format: every frame is ``COBS(body) + b"\\x00"`` where ::

    body = version:u8 | type:u8 | seq:u8 | length:u8 | payload[length] | crc16:u16le

and ``crc16`` is CRC-16/CCITT-FALSE over ``version .. payload``. All multi-byte
fields are little-endian; floats are IEEE-754 float32.

:func:`encode` turns a message dataclass into wire bytes; :class:`Decoder` is the
incremental, never-raising parser that resynchronises on the next ``0x00``.
"""

from __future__ import annotations

import enum
import math
import struct
from collections import Counter
from dataclasses import dataclass, field
from typing import ClassVar, TypeAlias

from tcawrist.hardware.crc import crc16_ccitt_false

__all__ = [
    "CMD_TIMEOUT_MS_DEFAULT",
    "DUTY_FULL_SCALE",
    "MAX_BODY",
    "MAX_CHANNELS",
    "MAX_ENCODED",
    "MAX_FRAME",
    "MAX_PAYLOAD",
    "PROTOCOL_VERSION",
    "Ack",
    "ClearFaults",
    "Configure",
    "Decoder",
    "FaultFlag",
    "FanTelemetry",
    "Heartbeat",
    "Hello",
    "HelloReply",
    "ImuTelemetry",
    "MAX_IMU_ENTRIES",
    "Message",
    "MsgType",
    "Nak",
    "NakCode",
    "ProtocolError",
    "ResetCause",
    "SetCaps",
    "SetFans",
    "SetPowers",
    "Stop",
    "Telemetry",
    "cobs_decode",
    "cobs_encode",
    "decode_frame",
    "duty_to_fraction",
    "encode",
    "encode_body",
    "fraction_to_duty",
]

PROTOCOL_VERSION = 1
"""Version byte carried in every frame; bumped on any incompatible layout change."""

HEADER_SIZE = 4
CRC_SIZE = 2
MAX_PAYLOAD = 96
"""Largest payload accepted by either side (bytes)."""
MAX_BODY = HEADER_SIZE + MAX_PAYLOAD + CRC_SIZE
"""Largest un-stuffed body: 102 bytes."""
MAX_ENCODED = MAX_BODY + (MAX_BODY + 253) // 254
"""Largest COBS-encoded body, without the delimiter: 103 bytes."""
MAX_FRAME = MAX_ENCODED + 1
"""Largest frame on the wire including the ``0x00`` delimiter: 104 bytes."""
MAX_CHANNELS = 16
"""Protocol limit on PWM channels in one message (the Mega firmware has 12)."""
DUTY_FULL_SCALE = 0xFFFF
"""Duty value meaning 100 % on time."""
CMD_TIMEOUT_MS_DEFAULT = 500
"""Firmware default for the software command watchdog."""
MAX_IMU_ENTRIES = 3
"""Largest number of IMU samples in one IMU_TELEMETRY (the Mega firmware sends at most 2:
the IMUs on Serial2 and Serial3; the one on Serial1 is in TELEMETRY)."""


class ProtocolError(ValueError):
    """A frame or message violates the protocol.

    Parameters
    ----------
    message : str
        Human-readable description naming the problem.
    code : NakCode
        Machine-readable category (the same codes the firmware puts in a NAK).
    """

    def __init__(self, message: str, code: NakCode) -> None:
        super().__init__(message)
        self.code = code


class MsgType(enum.IntEnum):
    """Message type byte. Host-to-device types are < 0x80, device-to-host >= 0x80."""

    HELLO = 0x01
    SET_POWERS = 0x02
    HEARTBEAT = 0x03
    STOP = 0x04
    CLEAR_FAULTS = 0x05
    SET_CAPS = 0x06
    CONFIGURE = 0x07
    SET_FANS = 0x08
    HELLO_REPLY = 0x81
    ACK = 0x82
    TELEMETRY = 0x83
    NAK = 0x84
    FAN_TELEMETRY = 0x85
    IMU_TELEMETRY = 0x86


class NakCode(enum.IntEnum):
    """Reason codes carried by :class:`Nak` and :attr:`ProtocolError.code`."""

    BAD_CRC = 1
    BAD_FRAMING = 2
    BAD_LENGTH = 3
    BAD_VERSION = 4
    UNKNOWN_TYPE = 5
    FRAME_TOO_LONG = 6
    BAD_CHANNEL_COUNT = 7
    BAD_VALUE = 8


class FaultFlag(enum.IntFlag):
    """Telemetry fault bitfield. All bits except ``IMU_STALE`` latch until CLEAR_FAULTS."""

    NONE = 0
    WATCHDOG_TRIPPED = 1 << 0
    PROTOCOL_ERROR = 1 << 1
    IMU_STALE = 1 << 2
    DUTY_CAPPED = 1 << 3
    HW_WATCHDOG_RESET = 1 << 4
    BROWNOUT_RESET = 1 << 5
    RX_OVERFLOW = 1 << 6
    IMU_CRC_ERROR = 1 << 7
    THERMAL_LIMIT = 1 << 8
    """The device-side thermal bound of a channel reached its limit; that channel is
    held at zero until the bound has cooled (``docs/hardware.md``, safety)."""


class ResetCause(enum.IntFlag):
    """ATmega2560 MCUSR bits as reported in :class:`HelloReply`."""

    NONE = 0
    POWER_ON = 1 << 0
    EXTERNAL = 1 << 1
    BROWN_OUT = 1 << 2
    WATCHDOG = 1 << 3
    JTAG = 1 << 4


def fraction_to_duty(fraction: float) -> int:
    """Convert an on-time fraction in [0, 1] to a protocol duty value (0..65535).

    Parameters
    ----------
    fraction : float
        Requested on-time fraction; values outside [0, 1] are clipped, NaN maps to 0.

    Returns
    -------
    int
        Duty in ``0 .. DUTY_FULL_SCALE``.
    """
    if not math.isfinite(fraction):
        return DUTY_FULL_SCALE if fraction > 0 else 0
    return int(round(min(max(fraction, 0.0), 1.0) * DUTY_FULL_SCALE))


def duty_to_fraction(duty: int) -> float:
    """Convert a protocol duty value (0..65535) to an on-time fraction in [0, 1]."""
    return duty / DUTY_FULL_SCALE


def _check_u8(name: str, value: int) -> None:
    if not 0 <= value <= 0xFF:
        raise ProtocolError(f"{name} out of range: {value} not in 0..255", NakCode.BAD_VALUE)


def _check_u16(name: str, value: int) -> None:
    if not 0 <= value <= 0xFFFF:
        raise ProtocolError(f"{name} out of range: {value} not in 0..65535", NakCode.BAD_VALUE)


def _pack_channels(name: str, values: tuple[int, ...]) -> bytes:
    if len(values) > MAX_CHANNELS:
        raise ProtocolError(
            f"too many channels in {name}: {len(values)} > {MAX_CHANNELS}",
            NakCode.BAD_CHANNEL_COUNT,
        )
    for i, v in enumerate(values):
        _check_u16(f"{name}[{i}]", v)
    return struct.pack(f"<B{len(values)}H", len(values), *values)


def _unpack_channels(name: str, payload: bytes, offset: int = 0) -> tuple[int, ...]:
    if len(payload) < offset + 1:
        raise ProtocolError(f"{name} payload too short: {len(payload)} bytes", NakCode.BAD_LENGTH)
    n = payload[offset]
    if n > MAX_CHANNELS:
        raise ProtocolError(
            f"too many channels in {name}: {n} > {MAX_CHANNELS}", NakCode.BAD_CHANNEL_COUNT
        )
    expected = offset + 1 + 2 * n
    if len(payload) != expected:
        raise ProtocolError(
            f"{name} payload length {len(payload)} != {expected} for {n} channels",
            NakCode.BAD_LENGTH,
        )
    return struct.unpack_from(f"<{n}H", payload, offset + 1)


class _Base:
    """Shared behaviour of all message dataclasses (``TYPE`` + payload codec)."""

    TYPE: ClassVar[MsgType]
    seq: int

    def pack_payload(self) -> bytes:  # pragma: no cover - overridden
        raise NotImplementedError

    @classmethod
    def unpack_payload(cls, payload: bytes, seq: int) -> _Base:  # pragma: no cover
        raise NotImplementedError


class _Empty(_Base):
    """Messages without payload."""

    def pack_payload(self) -> bytes:
        return b""

    @classmethod
    def unpack_payload(cls, payload: bytes, seq: int) -> _Base:
        if payload:
            raise ProtocolError(
                f"{cls.TYPE.name} payload must be empty, got {len(payload)} bytes",
                NakCode.BAD_LENGTH,
            )
        return cls(seq=seq)  # type: ignore[call-arg]


@dataclass(frozen=True)
class Hello(_Empty):
    """Handshake request (host -> device). The device answers with :class:`HelloReply`."""

    TYPE: ClassVar[MsgType] = MsgType.HELLO
    seq: int = 0


@dataclass(frozen=True)
class Heartbeat(_Empty):
    """Keeps the command watchdog alive without changing the outputs (host -> device)."""

    TYPE: ClassVar[MsgType] = MsgType.HEARTBEAT
    seq: int = 0


@dataclass(frozen=True)
class Stop(_Empty):
    """Set every channel to zero and disarm the command watchdog (host -> device)."""

    TYPE: ClassVar[MsgType] = MsgType.STOP
    seq: int = 0


@dataclass(frozen=True)
class ClearFaults(_Empty):
    """Clear the latched fault flags (host -> device)."""

    TYPE: ClassVar[MsgType] = MsgType.CLEAR_FAULTS
    seq: int = 0


@dataclass(frozen=True)
class _Channels(_Base):
    duties: tuple[int, ...] = ()
    seq: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "duties", tuple(int(d) for d in self.duties))

    def pack_payload(self) -> bytes:
        return _pack_channels(self.TYPE.name, self.duties)

    @classmethod
    def unpack_payload(cls, payload: bytes, seq: int) -> _Base:
        return cls(duties=_unpack_channels(cls.TYPE.name, payload), seq=seq)


@dataclass(frozen=True)
class SetPowers(_Channels):
    """Set the PWM duty of channels ``0 .. len(duties)-1`` (host -> device).

    ``duties[i]`` is 0..65535 (full scale = 100 %). Channels not listed are set to
    zero. The firmware clamps each value to that channel's cap and re-arms the
    command watchdog.
    """

    TYPE: ClassVar[MsgType] = MsgType.SET_POWERS


@dataclass(frozen=True)
class SetCaps(_Channels):
    """Set per-channel duty caps (host -> device); the firmware never exceeds its
    compile-time hard cap whatever is asked here. ``duties`` holds the caps."""

    TYPE: ClassVar[MsgType] = MsgType.SET_CAPS


_HELLO_REPLY = struct.Struct("<BBBBBHHHB")


@dataclass(frozen=True)
class HelloReply(_Base):
    """Handshake reply (device -> host); also sent unsolicited once after boot."""

    TYPE: ClassVar[MsgType] = MsgType.HELLO_REPLY
    protocol_version: int = PROTOCOL_VERSION
    firmware_version: tuple[int, int, int] = (0, 0, 0)
    n_channels: int = 0
    max_duty: int = 0
    cmd_timeout_ms: int = CMD_TIMEOUT_MS_DEFAULT
    telemetry_period_ms: int = 0
    reset_cause: ResetCause = ResetCause.NONE
    seq: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "firmware_version", tuple(self.firmware_version))
        object.__setattr__(self, "reset_cause", ResetCause(self.reset_cause))

    def pack_payload(self) -> bytes:
        if len(self.firmware_version) != 3:
            raise ProtocolError(
                f"firmware_version needs 3 parts, got {len(self.firmware_version)}",
                NakCode.BAD_VALUE,
            )
        for name, v in (
            ("protocol_version", self.protocol_version),
            ("n_channels", self.n_channels),
            ("reset_cause", int(self.reset_cause)),
        ):
            _check_u8(name, v)
        for i, v in enumerate(self.firmware_version):
            _check_u8(f"firmware_version[{i}]", v)
        for name, v in (
            ("max_duty", self.max_duty),
            ("cmd_timeout_ms", self.cmd_timeout_ms),
            ("telemetry_period_ms", self.telemetry_period_ms),
        ):
            _check_u16(name, v)
        return _HELLO_REPLY.pack(
            self.protocol_version,
            *self.firmware_version,
            self.n_channels,
            self.max_duty,
            self.cmd_timeout_ms,
            self.telemetry_period_ms,
            int(self.reset_cause),
        )

    @classmethod
    def unpack_payload(cls, payload: bytes, seq: int) -> _Base:
        if len(payload) != _HELLO_REPLY.size:
            raise ProtocolError(
                f"HELLO_REPLY payload length {len(payload)} != {_HELLO_REPLY.size}",
                NakCode.BAD_LENGTH,
            )
        pv, fa, fb, fc, n, cap, tmo, per, rc = _HELLO_REPLY.unpack(payload)
        return cls(
            protocol_version=pv,
            firmware_version=(fa, fb, fc),
            n_channels=n,
            max_duty=cap,
            cmd_timeout_ms=tmo,
            telemetry_period_ms=per,
            reset_cause=ResetCause(rc),
            seq=seq,
        )


@dataclass(frozen=True)
class Ack(_Base):
    """Positive acknowledgement of STOP, CLEAR_FAULTS, SET_CAPS and CONFIGURE (device -> host)."""

    TYPE: ClassVar[MsgType] = MsgType.ACK
    acked_seq: int = 0
    acked_type: int = 0
    seq: int = 0

    def pack_payload(self) -> bytes:
        _check_u8("acked_seq", self.acked_seq)
        _check_u8("acked_type", int(self.acked_type))
        return bytes((self.acked_seq, int(self.acked_type)))

    @classmethod
    def unpack_payload(cls, payload: bytes, seq: int) -> _Base:
        if len(payload) != 2:
            raise ProtocolError(f"ACK payload length {len(payload)} != 2", NakCode.BAD_LENGTH)
        return cls(acked_seq=payload[0], acked_type=payload[1], seq=seq)


@dataclass(frozen=True)
class Nak(_Base):
    """Negative acknowledgement (device -> host): a frame was rejected.

    For ``BAD_CRC``/``BAD_FRAMING``/``FRAME_TOO_LONG`` the ``nak_seq``/``nak_type``
    fields are whatever bytes were found and must not be trusted.
    """

    TYPE: ClassVar[MsgType] = MsgType.NAK
    nak_seq: int = 0
    nak_type: int = 0
    code: int = 0
    seq: int = 0

    def pack_payload(self) -> bytes:
        for name, v in (
            ("nak_seq", self.nak_seq),
            ("nak_type", int(self.nak_type)),
            ("code", int(self.code)),
        ):
            _check_u8(name, v)
        return bytes((self.nak_seq, int(self.nak_type), int(self.code)))

    @classmethod
    def unpack_payload(cls, payload: bytes, seq: int) -> _Base:
        if len(payload) != 3:
            raise ProtocolError(f"NAK payload length {len(payload)} != 3", NakCode.BAD_LENGTH)
        return cls(nak_seq=payload[0], nak_type=payload[1], code=payload[2], seq=seq)


_TELEMETRY = struct.Struct("<IHBHHq4f3f")


@dataclass(frozen=True)
class Telemetry(_Base):
    """Periodic device state (device -> host).

    Attributes
    ----------
    time_ms : int
        Device millisecond counter (wraps at 2**32).
    faults : FaultFlag
        Fault bitfield.
    last_rx_seq : int
        Sequence number of the last valid host frame.
    rx_rejected : int
        Host frames rejected since boot (saturates at 65535).
    imu_age_ms : int
        Milliseconds since the last valid N100 AHRS frame (65535 = never / stale).
    imu_timestamp_us : int
        N100 timestamp of that frame (int64, microseconds).
    quaternion : tuple of 4 float
        N100 orientation (w, x, y, z).
    euler : tuple of 3 float
        N100 roll, pitch, heading in rad.
    duties : tuple of int
        Duty applied on each channel after capping (0..65535).
    """

    TYPE: ClassVar[MsgType] = MsgType.TELEMETRY
    time_ms: int = 0
    faults: FaultFlag = FaultFlag.NONE
    last_rx_seq: int = 0
    rx_rejected: int = 0
    imu_age_ms: int = 0xFFFF
    imu_timestamp_us: int = 0
    quaternion: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    euler: tuple[float, float, float] = (0.0, 0.0, 0.0)
    duties: tuple[int, ...] = ()
    seq: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "faults", FaultFlag(self.faults))
        object.__setattr__(self, "quaternion", tuple(float(q) for q in self.quaternion))
        object.__setattr__(self, "euler", tuple(float(e) for e in self.euler))
        object.__setattr__(self, "duties", tuple(int(d) for d in self.duties))

    def pack_payload(self) -> bytes:
        if not 0 <= self.time_ms <= 0xFFFFFFFF:
            raise ProtocolError(f"time_ms out of range: {self.time_ms}", NakCode.BAD_VALUE)
        if not -(2**63) <= self.imu_timestamp_us < 2**63:
            raise ProtocolError(
                f"imu_timestamp_us out of int64 range: {self.imu_timestamp_us}",
                NakCode.BAD_VALUE,
            )
        _check_u16("faults", int(self.faults))
        _check_u8("last_rx_seq", self.last_rx_seq)
        _check_u16("rx_rejected", self.rx_rejected)
        _check_u16("imu_age_ms", self.imu_age_ms)
        if len(self.quaternion) != 4 or len(self.euler) != 3:
            raise ProtocolError(
                f"quaternion/euler need 4/3 values, got {len(self.quaternion)}/{len(self.euler)}",
                NakCode.BAD_VALUE,
            )
        try:
            head = _TELEMETRY.pack(
                self.time_ms,
                int(self.faults),
                self.last_rx_seq,
                self.rx_rejected,
                self.imu_age_ms,
                self.imu_timestamp_us,
                *self.quaternion,
                *self.euler,
            )
        except OverflowError as exc:
            raise ProtocolError(
                f"telemetry float out of float32 range: {exc}", NakCode.BAD_VALUE
            ) from exc
        return head + _pack_channels("TELEMETRY.duties", self.duties)

    @classmethod
    def unpack_payload(cls, payload: bytes, seq: int) -> _Base:
        if len(payload) < _TELEMETRY.size + 1:
            raise ProtocolError(
                f"TELEMETRY payload too short: {len(payload)} < {_TELEMETRY.size + 1}",
                NakCode.BAD_LENGTH,
            )
        t, faults, rxs, rej, age, ts, qw, qx, qy, qz, r, p, h = _TELEMETRY.unpack_from(payload)
        duties = _unpack_channels("TELEMETRY", payload, _TELEMETRY.size)
        return cls(
            time_ms=t,
            faults=FaultFlag(faults),
            last_rx_seq=rxs,
            rx_rejected=rej,
            imu_age_ms=age,
            imu_timestamp_us=ts,
            quaternion=(qw, qx, qy, qz),
            euler=(r, p, h),
            duties=duties,
            seq=seq,
        )


_CONFIGURE = struct.Struct("<HB")


@dataclass(frozen=True)
class Configure(_Base):
    """The session's hardware configuration (host -> device); ACKed, or NAKed with
    ``BAD_VALUE`` when the firmware cannot do it.

    Attributes
    ----------
    fan_mask : int
        Channels that drive fans (bit ``i`` = channel ``i``): each is a 25 kHz PWM output
        whose duty is set with :class:`SetFans`, not with :class:`SetPowers`; the other
        channels of its timer are off while it is a fan (``docs/hardware.md``, fans).
    n_imus : int
        N100 streams the device reads and forwards (1: Serial1 only, in TELEMETRY; 2, 3:
        also Serial2, Serial3, in :class:`ImuTelemetry`).

    The device zeroes every heater and runs every fan at full speed when it applies a
    configuration; a reset returns it to ``fan_mask = 0, n_imus = 1``.
    """

    TYPE: ClassVar[MsgType] = MsgType.CONFIGURE
    fan_mask: int = 0
    n_imus: int = 1
    seq: int = 0

    def pack_payload(self) -> bytes:
        _check_u16("fan_mask", self.fan_mask)
        _check_u8("n_imus", self.n_imus)
        return _CONFIGURE.pack(self.fan_mask, self.n_imus)

    @classmethod
    def unpack_payload(cls, payload: bytes, seq: int) -> _Base:
        if len(payload) != _CONFIGURE.size:
            raise ProtocolError(
                f"CONFIGURE payload length {len(payload)} != {_CONFIGURE.size}",
                NakCode.BAD_LENGTH,
            )
        mask, n = _CONFIGURE.unpack(payload)
        return cls(fan_mask=mask, n_imus=n, seq=seq)


@dataclass(frozen=True)
class SetFans(_Channels):
    """Set the fan duties (host -> device), one per channel of the configured
    ``fan_mask`` in ascending channel order; 65535 is full speed, 0 the fan's lowest.

    The count must equal the number of fan channels (else ``BAD_CHANNEL_COUNT``). Like
    SET_POWERS it re-arms the command watchdog; when the watchdog trips, or on any other
    zeroing of the outputs (STOP, HELLO, a rejected frame, a reset), every fan returns to
    full speed.
    """

    TYPE: ClassVar[MsgType] = MsgType.SET_FANS


def _popcount(mask: int) -> int:
    return bin(mask).count("1")


_FAN_HEAD = struct.Struct("<IH")


@dataclass(frozen=True)
class FanTelemetry(_Base):
    """Fan state (device -> host), sent after every TELEMETRY while fans are configured.

    Attributes
    ----------
    time_ms : int
        Device millisecond counter (the TELEMETRY it follows has the same).
    fan_mask : int
        The configured fan channels.
    duties : tuple of int
        Fan duty applied on each fan channel, ascending channel order (65535 = full).
    rpm : tuple of int
        Tachometer reading of each fan (revolutions per minute, 2 pulses per revolution,
        over the last 500 ms window; 0 = no pulses: stalled or no tach wired).
    """

    TYPE: ClassVar[MsgType] = MsgType.FAN_TELEMETRY
    time_ms: int = 0
    fan_mask: int = 0
    duties: tuple[int, ...] = ()
    rpm: tuple[int, ...] = ()
    seq: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "duties", tuple(int(d) for d in self.duties))
        object.__setattr__(self, "rpm", tuple(int(r) for r in self.rpm))

    def pack_payload(self) -> bytes:
        if not 0 <= self.time_ms <= 0xFFFFFFFF:
            raise ProtocolError(f"time_ms out of range: {self.time_ms}", NakCode.BAD_VALUE)
        _check_u16("fan_mask", self.fan_mask)
        n = _popcount(self.fan_mask)
        if len(self.duties) != n or len(self.rpm) != n:
            raise ProtocolError(
                f"FAN_TELEMETRY: {len(self.duties)} duties and {len(self.rpm)} rpm values "
                f"for {n} fan channels", NakCode.BAD_CHANNEL_COUNT)
        for i, (d, r) in enumerate(zip(self.duties, self.rpm, strict=True)):
            _check_u16(f"duties[{i}]", d)
            _check_u16(f"rpm[{i}]", r)
        pairs = [v for dr in zip(self.duties, self.rpm, strict=True) for v in dr]
        return _FAN_HEAD.pack(self.time_ms, self.fan_mask) + struct.pack(f"<{2 * n}H", *pairs)

    @classmethod
    def unpack_payload(cls, payload: bytes, seq: int) -> _Base:
        if len(payload) < _FAN_HEAD.size:
            raise ProtocolError(f"FAN_TELEMETRY payload too short: {len(payload)} bytes",
                                NakCode.BAD_LENGTH)
        t, mask = _FAN_HEAD.unpack_from(payload)
        n = _popcount(mask)
        if len(payload) != _FAN_HEAD.size + 4 * n:
            raise ProtocolError(
                f"FAN_TELEMETRY payload length {len(payload)} != {_FAN_HEAD.size + 4 * n} "
                f"for {n} fan channels", NakCode.BAD_LENGTH)
        v = struct.unpack_from(f"<{2 * n}H", payload, _FAN_HEAD.size)
        return cls(time_ms=t, fan_mask=mask, duties=v[0::2], rpm=v[1::2], seq=seq)


_IMU_HEAD = struct.Struct("<IB")
_IMU_ENTRY = struct.Struct("<BHq4f")


@dataclass(frozen=True)
class ImuTelemetry(_Base):
    """The extra N100 streams of an arm (device -> host), sent after every TELEMETRY
    while ``n_imus > 1`` is configured.

    Attributes
    ----------
    time_ms : int
        Device millisecond counter.
    indices : tuple of int
        IMU index of each entry (0: Serial1, which TELEMETRY carries; 1: Serial2; 2:
        Serial3): the module it sits on, counted from the mount.
    ages_ms : tuple of int
        Milliseconds since that IMU's last valid AHRS frame (65535 = never).
    timestamps_us : tuple of int
        N100 timestamp of that frame (int64, microseconds).
    quaternions : tuple of (w, x, y, z)
        Orientation of each IMU.
    """

    TYPE: ClassVar[MsgType] = MsgType.IMU_TELEMETRY
    time_ms: int = 0
    indices: tuple[int, ...] = ()
    ages_ms: tuple[int, ...] = ()
    timestamps_us: tuple[int, ...] = ()
    quaternions: tuple[tuple[float, float, float, float], ...] = ()
    seq: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "indices", tuple(int(i) for i in self.indices))
        object.__setattr__(self, "ages_ms", tuple(int(a) for a in self.ages_ms))
        object.__setattr__(self, "timestamps_us", tuple(int(t) for t in self.timestamps_us))
        object.__setattr__(self, "quaternions", tuple(tuple(float(v) for v in q)
                                                      for q in self.quaternions))

    def pack_payload(self) -> bytes:
        if not 0 <= self.time_ms <= 0xFFFFFFFF:
            raise ProtocolError(f"time_ms out of range: {self.time_ms}", NakCode.BAD_VALUE)
        n = len(self.indices)
        if n > MAX_IMU_ENTRIES:
            raise ProtocolError(f"too many IMUs in IMU_TELEMETRY: {n} > {MAX_IMU_ENTRIES}",
                                NakCode.BAD_CHANNEL_COUNT)
        if not (len(self.ages_ms) == len(self.timestamps_us) == len(self.quaternions) == n):
            raise ProtocolError(
                f"IMU_TELEMETRY: {n} indices, {len(self.ages_ms)} ages, "
                f"{len(self.timestamps_us)} timestamps, {len(self.quaternions)} quaternions",
                NakCode.BAD_VALUE)
        out = bytearray(_IMU_HEAD.pack(self.time_ms, n))
        for i, (idx, age, ts, q) in enumerate(zip(self.indices, self.ages_ms,
                                                   self.timestamps_us, self.quaternions,
                                                   strict=True)):
            _check_u8(f"indices[{i}]", idx)
            _check_u16(f"ages_ms[{i}]", age)
            if not -(2**63) <= ts < 2**63:
                raise ProtocolError(f"timestamps_us[{i}] out of int64 range: {ts}",
                                    NakCode.BAD_VALUE)
            if len(q) != 4:
                raise ProtocolError(f"quaternions[{i}] needs 4 values, got {len(q)}",
                                    NakCode.BAD_VALUE)
            try:
                out += _IMU_ENTRY.pack(idx, age, ts, *q)
            except OverflowError as exc:
                raise ProtocolError(f"IMU_TELEMETRY float out of float32 range: {exc}",
                                    NakCode.BAD_VALUE) from exc
        return bytes(out)

    @classmethod
    def unpack_payload(cls, payload: bytes, seq: int) -> _Base:
        if len(payload) < _IMU_HEAD.size:
            raise ProtocolError(f"IMU_TELEMETRY payload too short: {len(payload)} bytes",
                                NakCode.BAD_LENGTH)
        t, n = _IMU_HEAD.unpack_from(payload)
        if n > MAX_IMU_ENTRIES:
            raise ProtocolError(f"too many IMUs in IMU_TELEMETRY: {n} > {MAX_IMU_ENTRIES}",
                                NakCode.BAD_CHANNEL_COUNT)
        if len(payload) != _IMU_HEAD.size + n * _IMU_ENTRY.size:
            raise ProtocolError(
                f"IMU_TELEMETRY payload length {len(payload)} != "
                f"{_IMU_HEAD.size + n * _IMU_ENTRY.size} for {n} IMUs", NakCode.BAD_LENGTH)
        rows = [_IMU_ENTRY.unpack_from(payload, _IMU_HEAD.size + k * _IMU_ENTRY.size)
                for k in range(n)]
        return cls(time_ms=t, indices=tuple(r[0] for r in rows),
                   ages_ms=tuple(r[1] for r in rows), timestamps_us=tuple(r[2] for r in rows),
                   quaternions=tuple(tuple(r[3:7]) for r in rows), seq=seq)


Message: TypeAlias = (
    Hello
    | SetPowers
    | Heartbeat
    | Stop
    | ClearFaults
    | SetCaps
    | Configure
    | SetFans
    | HelloReply
    | Ack
    | Telemetry
    | Nak
    | FanTelemetry
    | ImuTelemetry
)
"""Union of all message dataclasses."""

_BY_TYPE: dict[int, type[_Base]] = {
    cls.TYPE: cls
    for cls in (
        Hello,
        SetPowers,
        Heartbeat,
        Stop,
        ClearFaults,
        SetCaps,
        Configure,
        SetFans,
        HelloReply,
        Ack,
        Telemetry,
        Nak,
        FanTelemetry,
        ImuTelemetry,
    )
}
_VERSIONLESS = frozenset({MsgType.HELLO, MsgType.HELLO_REPLY})


def cobs_encode(data: bytes) -> bytes:
    """Consistent-overhead byte stuffing: remove every ``0x00`` from ``data``.

    Parameters
    ----------
    data : bytes
        Raw bytes.

    Returns
    -------
    bytes
        Encoded bytes (no delimiter appended), ``len(data) + 1 + len(data)//254`` long
        at most, containing no zero byte.
    """
    out = bytearray(b"\x00")
    code_idx = 0
    code = 1
    for b in data:
        if b == 0:
            out[code_idx] = code
            code_idx = len(out)
            out.append(0)
            code = 1
            continue
        out.append(b)
        code += 1
        if code == 0xFF:
            out[code_idx] = code
            code_idx = len(out)
            out.append(0)
            code = 1
    out[code_idx] = code
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    """Strictly decode one COBS block sequence (without delimiter).

    Raises
    ------
    ProtocolError
        ``BAD_FRAMING`` if ``data`` is empty, contains a zero byte or a code byte
        points past the end.
    """
    n = len(data)
    if n == 0:
        raise ProtocolError("empty COBS frame", NakCode.BAD_FRAMING)
    out = bytearray()
    i = 0
    while i < n:
        code = data[i]
        if code == 0:
            raise ProtocolError(f"zero byte inside COBS frame at offset {i}", NakCode.BAD_FRAMING)
        end = i + code
        if end > n:
            raise ProtocolError(
                f"COBS block at offset {i} overruns frame: needs {end} > {n} bytes",
                NakCode.BAD_FRAMING,
            )
        chunk = data[i + 1 : end]
        if 0 in chunk:
            raise ProtocolError("zero byte inside COBS block", NakCode.BAD_FRAMING)
        out += chunk
        i = end
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


def encode_body(msg: Message, version: int = PROTOCOL_VERSION) -> bytes:
    """Build the un-stuffed body ``version|type|seq|len|payload|crc16le`` of ``msg``.

    Raises
    ------
    ProtocolError
        If a field is out of range or the payload exceeds :data:`MAX_PAYLOAD`.
    """
    _check_u8("seq", msg.seq)
    _check_u8("version", version)
    payload = msg.pack_payload()
    if len(payload) > MAX_PAYLOAD:
        raise ProtocolError(
            f"payload too long: {len(payload)} > {MAX_PAYLOAD} bytes", NakCode.FRAME_TOO_LONG
        )
    head = bytes((version, int(msg.TYPE), msg.seq, len(payload))) + payload
    return head + crc16_ccitt_false(head).to_bytes(2, "little")


def encode(msg: Message, version: int = PROTOCOL_VERSION) -> bytes:
    """Encode ``msg`` into one wire frame ``COBS(body) + b"\\x00"``.

    Parameters
    ----------
    msg : Message
        Any message dataclass.
    version : int, optional
        Protocol version byte (tests use other values to exercise rejection).

    Returns
    -------
    bytes
        The frame, at most :data:`MAX_FRAME` bytes.
    """
    return cobs_encode(encode_body(msg, version)) + b"\x00"


def decode_body(body: bytes) -> Message:
    """Parse and verify an un-stuffed body (see :func:`encode_body`).

    Raises
    ------
    ProtocolError
        Naming the first check that failed (length, CRC, version, type, payload).
    """
    n = len(body)
    if n < HEADER_SIZE + CRC_SIZE:
        raise ProtocolError(
            f"frame too short: {n} < {HEADER_SIZE + CRC_SIZE} bytes", NakCode.BAD_LENGTH
        )
    if n > MAX_BODY:
        raise ProtocolError(f"frame too long: {n} > {MAX_BODY} bytes", NakCode.FRAME_TOO_LONG)
    crc_rx = body[-2] | (body[-1] << 8)
    crc_calc = crc16_ccitt_false(body[:-2])
    if crc_rx != crc_calc:
        raise ProtocolError(
            f"CRC mismatch: got 0x{crc_rx:04X}, computed 0x{crc_calc:04X}", NakCode.BAD_CRC
        )
    version, mtype, seq, length = body[0], body[1], body[2], body[3]
    if length != n - HEADER_SIZE - CRC_SIZE:
        raise ProtocolError(
            f"length field {length} != actual payload {n - HEADER_SIZE - CRC_SIZE} bytes",
            NakCode.BAD_LENGTH,
        )
    cls = _BY_TYPE.get(mtype)
    if cls is None:
        raise ProtocolError(f"unknown message type 0x{mtype:02X}", NakCode.UNKNOWN_TYPE)
    if version != PROTOCOL_VERSION and mtype not in _VERSIONLESS:
        raise ProtocolError(
            f"unsupported protocol version {version} (expected {PROTOCOL_VERSION})",
            NakCode.BAD_VERSION,
        )
    return cls.unpack_payload(body[HEADER_SIZE:-CRC_SIZE], seq)  # type: ignore[return-value]


def decode_frame(frame: bytes) -> Message:
    """Decode one COBS-encoded frame (delimiter already stripped) into a message.

    Raises
    ------
    ProtocolError
        If the frame is too long, badly stuffed or fails any body check.
    """
    if len(frame) > MAX_ENCODED:
        raise ProtocolError(
            f"frame too long: {len(frame)} > {MAX_ENCODED} bytes", NakCode.FRAME_TOO_LONG
        )
    return decode_body(cobs_decode(frame))


@dataclass
class Decoder:
    """Incremental frame decoder: feed it any bytes, get whole messages back.

    Never raises on malformed input: bad frames are dropped and counted, and the
    decoder resynchronises on the next ``0x00`` delimiter. Bytes received before the
    first delimiter (e.g. bootloader noise after a DTR reset) form one frame that is
    normally rejected; call :meth:`reset` after opening the port to skip it silently.

    Attributes
    ----------
    frames_ok : int
        Frames decoded successfully.
    frames_rejected : int
        Frames dropped.
    reasons : collections.Counter
        Rejections per :class:`NakCode`.
    last_error : str or None
        Message of the most recent rejection.
    """

    frames_ok: int = 0
    frames_rejected: int = 0
    reasons: Counter[NakCode] = field(default_factory=Counter)
    last_error: str | None = None
    _buf: bytearray = field(default_factory=bytearray, repr=False)
    _overflow: bool = field(default=False, repr=False)
    _skip: bool = field(default=False, repr=False)

    def reset(self, discard_partial: bool = True) -> None:
        """Forget any partial frame; if ``discard_partial`` the bytes up to the next
        delimiter are also skipped without being counted as a rejection."""
        self._buf.clear()
        self._overflow = False
        self._skip = discard_partial

    def feed(self, data: bytes | bytearray | memoryview) -> list[Message]:
        """Consume ``data`` and return the messages completed by it, in order.

        Parameters
        ----------
        data : bytes-like
            Any number of received bytes.

        Returns
        -------
        list of Message
            Possibly empty.
        """
        out: list[Message] = []
        raw = bytes(data)
        start = 0
        while True:
            z = raw.find(b"\x00", start)
            if z < 0:
                self._append(raw[start:])
                return out
            self._append(raw[start:z])
            self._end_frame(out)
            start = z + 1

    def _append(self, chunk: bytes) -> None:
        if self._overflow or self._skip or not chunk:
            return
        if len(self._buf) + len(chunk) > MAX_ENCODED:
            self._overflow = True
            self._buf.clear()
        else:
            self._buf += chunk

    def _reject(self, exc: ProtocolError) -> None:
        self.frames_rejected += 1
        self.reasons[exc.code] += 1
        self.last_error = str(exc)

    def _end_frame(self, out: list[Message]) -> None:
        if self._skip:
            self._skip = False
            self._buf.clear()
            return
        if self._overflow:
            self._overflow = False
            self._reject(
                ProtocolError(f"frame too long: > {MAX_ENCODED} bytes", NakCode.FRAME_TOO_LONG)
            )
            return
        if not self._buf:
            return  # idle delimiter
        try:
            msg = decode_frame(bytes(self._buf))
        except ProtocolError as exc:
            self._reject(exc)
        else:
            self.frames_ok += 1
            out.append(msg)
        finally:
            self._buf.clear()
