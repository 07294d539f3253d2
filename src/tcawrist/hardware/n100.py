"""Wheeltec N100 IMU "FDILink" frame parser and builder.

Frame layout (see ``docs/protocol.md``, section "N100 FDILink")::

    0xFC | type | len | seq | crc8 | crc16_hi | crc16_lo | payload[len] | 0xFD

* ``crc8``  = CRC-8/MAXIM over the four bytes ``FC type len seq``;
* ``crc16`` = CRC-16/XMODEM over ``payload``, stored big-endian;
* payload fields are little-endian float32, followed by an int64 timestamp (µs).

Known types: ``0x40`` IMU (56-byte payload) and ``0x41`` AHRS (48-byte payload).
Valid frames of other types are skipped and counted.
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass, field
from typing import ClassVar, TypeAlias

from tcawrist.hardware.crc import crc8_maxim, crc16_xmodem

__all__ = [
    "FRAME_END",
    "FRAME_HEADER",
    "HEADER_SIZE",
    "N100Ahrs",
    "N100Error",
    "N100Frame",
    "N100Imu",
    "N100Parser",
    "N100Type",
    "build_frame",
    "encode_n100",
]

FRAME_HEADER = 0xFC
FRAME_END = 0xFD
HEADER_SIZE = 7
"""``FC type len seq crc8 crc16_hi crc16_lo``."""
MAX_FRAME = HEADER_SIZE + 255 + 1


class N100Error(ValueError):
    """An N100 message cannot be built (bad field values or payload size)."""


class N100Type(enum.IntEnum):
    """FDILink frame types handled here."""

    IMU = 0x40
    AHRS = 0x41


_IMU = struct.Struct("<12fq")
_AHRS = struct.Struct("<10fq")


def _f32(name: str, values: tuple[float, ...]) -> tuple[float, ...]:
    for v in values:
        if math.isfinite(v) and abs(v) > 3.4028234663852886e38:
            raise N100Error(f"{name} value {v} out of float32 range")
    return values


@dataclass(frozen=True)
class N100Imu:
    """Raw-sensor frame (type 0x40).

    Attributes
    ----------
    gyro : tuple of 3 float
        Angular rate x, y, z (rad/s).
    accel : tuple of 3 float
        Acceleration x, y, z (m/s^2).
    mag : tuple of 3 float
        Magnetic field x, y, z.
    temperature, pressure, pressure_temperature : float
        IMU temperature, barometric pressure and barometer temperature.
    timestamp_us : int
        Device timestamp (µs).
    seq : int
        Frame sequence byte.
    """

    TYPE: ClassVar[N100Type] = N100Type.IMU
    gyro: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accel: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mag: tuple[float, float, float] = (0.0, 0.0, 0.0)
    temperature: float = 0.0
    pressure: float = 0.0
    pressure_temperature: float = 0.0
    timestamp_us: int = 0
    seq: int = 0

    def to_payload(self) -> bytes:
        """Pack the 56-byte little-endian payload."""
        vals = _f32(
            "IMU",
            (
                *self.gyro,
                *self.accel,
                *self.mag,
                self.temperature,
                self.pressure,
                self.pressure_temperature,
            ),
        )
        if len(vals) != 12:
            raise N100Error(f"IMU needs 3+3+3+3 floats, got {len(vals)}")
        return _IMU.pack(*vals, self.timestamp_us)

    @classmethod
    def from_payload(cls, payload: bytes, seq: int) -> N100Imu:
        """Unpack a 56-byte payload."""
        v = _IMU.unpack(payload)
        return cls(
            gyro=v[0:3],
            accel=v[3:6],
            mag=v[6:9],
            temperature=v[9],
            pressure=v[10],
            pressure_temperature=v[11],
            timestamp_us=v[12],
            seq=seq,
        )


@dataclass(frozen=True)
class N100Ahrs:
    """Attitude frame (type 0x41).

    Attributes
    ----------
    roll_speed, pitch_speed, heading_speed : float
        Angular rates (rad/s).
    roll, pitch, heading : float
        Euler angles (rad).
    quaternion : tuple of 4 float
        Orientation (w, x, y, z).
    timestamp_us : int
        Device timestamp (µs).
    seq : int
        Frame sequence byte.
    """

    TYPE: ClassVar[N100Type] = N100Type.AHRS
    roll_speed: float = 0.0
    pitch_speed: float = 0.0
    heading_speed: float = 0.0
    roll: float = 0.0
    pitch: float = 0.0
    heading: float = 0.0
    quaternion: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    timestamp_us: int = 0
    seq: int = 0

    def to_payload(self) -> bytes:
        """Pack the 48-byte little-endian payload."""
        vals = _f32(
            "AHRS",
            (
                self.roll_speed,
                self.pitch_speed,
                self.heading_speed,
                self.roll,
                self.pitch,
                self.heading,
                *self.quaternion,
            ),
        )
        if len(vals) != 10:
            raise N100Error(f"AHRS needs 6+4 floats, got {len(vals)}")
        return _AHRS.pack(*vals, self.timestamp_us)

    @classmethod
    def from_payload(cls, payload: bytes, seq: int) -> N100Ahrs:
        """Unpack a 48-byte payload."""
        v = _AHRS.unpack(payload)
        return cls(
            roll_speed=v[0],
            pitch_speed=v[1],
            heading_speed=v[2],
            roll=v[3],
            pitch=v[4],
            heading=v[5],
            quaternion=v[6:10],
            timestamp_us=v[10],
            seq=seq,
        )


N100Frame: TypeAlias = N100Imu | N100Ahrs
_PAYLOAD_LEN = {N100Type.IMU: _IMU.size, N100Type.AHRS: _AHRS.size}
_CLASSES: dict[int, type[N100Imu] | type[N100Ahrs]] = {
    N100Type.IMU: N100Imu,
    N100Type.AHRS: N100Ahrs,
}


def build_frame(frame_type: int, payload: bytes, seq: int = 0) -> bytes:
    """Build a complete FDILink frame around ``payload``.

    Parameters
    ----------
    frame_type : int
        Type byte (0..255).
    payload : bytes
        Payload (0..255 bytes).
    seq : int, optional
        Sequence byte (0..255).

    Returns
    -------
    bytes
        ``FC type len seq crc8 crc16_hi crc16_lo payload FD``.
    """
    if not 0 <= frame_type <= 0xFF or not 0 <= seq <= 0xFF:
        raise N100Error(f"type/seq out of range: type={frame_type} seq={seq}")
    if len(payload) > 0xFF:
        raise N100Error(f"payload too long: {len(payload)} > 255 bytes")
    head = bytes((FRAME_HEADER, frame_type, len(payload), seq))
    crc16 = crc16_xmodem(payload)
    return (
        head
        + bytes((crc8_maxim(head), crc16 >> 8, crc16 & 0xFF))
        + bytes(payload)
        + bytes((FRAME_END,))
    )


def encode_n100(msg: N100Frame) -> bytes:
    """Build the FDILink frame for an :class:`N100Imu` or :class:`N100Ahrs`."""
    return build_frame(int(msg.TYPE), msg.to_payload(), msg.seq)


@dataclass
class N100Parser:
    """Incremental FDILink parser; never raises on malformed input.

    A candidate frame starts at each ``0xFC``. It is rejected (and scanning resumes
    one byte after that ``0xFC``, so a real frame hidden inside is still found) if
    the header CRC-8, the payload length of a known type, the end byte or the
    payload CRC-16 is wrong. Valid frames of unknown types are skipped.

    Attributes
    ----------
    frames_ok, frames_skipped : int
        Known frames returned / valid frames of unknown type ignored.
    header_crc_errors, payload_crc_errors, end_errors, length_errors : int
        Rejections by cause.
    bytes_discarded : int
        Bytes dropped while hunting for a header.
    """

    frames_ok: int = 0
    frames_skipped: int = 0
    header_crc_errors: int = 0
    payload_crc_errors: int = 0
    end_errors: int = 0
    length_errors: int = 0
    bytes_discarded: int = 0
    _buf: bytearray = field(default_factory=bytearray, repr=False)

    @property
    def frames_rejected(self) -> int:
        """Total candidate frames rejected for any reason."""
        return (
            self.header_crc_errors + self.payload_crc_errors + self.end_errors + self.length_errors
        )

    def feed(self, data: bytes | bytearray | memoryview) -> list[N100Frame]:
        """Consume bytes and return the complete, valid IMU/AHRS frames among them.

        Parameters
        ----------
        data : bytes-like
            Received bytes, any chunking.

        Returns
        -------
        list of N100Imu or N100Ahrs
        """
        buf = self._buf
        buf += data
        out: list[N100Frame] = []
        n = len(buf)
        i = 0
        keep = n
        while True:
            j = buf.find(FRAME_HEADER, i)
            if j < 0:
                self.bytes_discarded += n - i
                break
            self.bytes_discarded += j - i
            if n - j < HEADER_SIZE:
                keep = j
                break
            if crc8_maxim(buf[j : j + 4]) != buf[j + 4]:
                self.header_crc_errors += 1
                i = j + 1
                continue
            ftype, length, seq = buf[j + 1], buf[j + 2], buf[j + 3]
            expected = _PAYLOAD_LEN.get(ftype)  # type: ignore[call-overload]
            if expected is not None and length != expected:
                self.length_errors += 1
                i = j + 1
                continue
            total = HEADER_SIZE + length + 1
            if n - j < total:
                keep = j
                break
            if buf[j + total - 1] != FRAME_END:
                self.end_errors += 1
                i = j + 1
                continue
            payload = bytes(buf[j + HEADER_SIZE : j + HEADER_SIZE + length])
            if crc16_xmodem(payload) != (buf[j + 5] << 8 | buf[j + 6]):
                self.payload_crc_errors += 1
                i = j + 1
                continue
            cls = _CLASSES.get(ftype)
            if cls is None:
                self.frames_skipped += 1
            else:
                out.append(cls.from_payload(payload, seq))
                self.frames_ok += 1
            i = j + total
        if keep >= n:
            buf.clear()
        else:
            del buf[:keep]
        return out
