"""Regenerate ``tests/vectors/protocol_vectors.json`` from the Python reference codec.

Run ``python tests/vectors/make_vectors.py`` after changing the protocol; both the
pytest suite and the host-compiled C test (``make -C firmware test``) check every
vector in the file byte for byte, so a divergence between the Python and C
implementations fails one of them.
"""

from __future__ import annotations

import json
import struct
from dataclasses import asdict
from pathlib import Path
from typing import Any

from tcawrist.hardware import n100, protocol
from tcawrist.hardware.crc import crc8_maxim, crc16_ccitt_false, crc16_xmodem
from tcawrist.hardware.protocol import (
    Ack,
    ClearFaults,
    Configure,
    FanTelemetry,
    FaultFlag,
    Heartbeat,
    Hello,
    HelloReply,
    ImuTelemetry,
    Nak,
    NakCode,
    ResetCause,
    SetCaps,
    SetFans,
    SetPowers,
    Stop,
    Telemetry,
    cobs_encode,
    encode,
    encode_body,
)

OUT = Path(__file__).with_name("protocol_vectors.json")


def f32(x: float) -> float:
    """Round to the nearest float32 so that JSON -> strtod -> float is exact."""
    return struct.unpack("<f", struct.pack("<f", x))[0]


def _fields(msg: Any) -> dict[str, Any]:
    d = asdict(msg)
    d.pop("seq")
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, tuple):
            v = [list(x) if isinstance(x, tuple) else x for x in v]
        elif isinstance(v, int):
            v = int(v)
        out[k] = v
    return out


def _raw(body_wo_crc: bytes) -> str:
    """Frame a hand-made body (CRC appended) so it is well formed on the wire."""
    body = body_wo_crc + crc16_ccitt_false(body_wo_crc).to_bytes(2, "little")
    return (cobs_encode(body) + b"\x00").hex()


def messages() -> list[Any]:
    return [
        Hello(seq=0),
        Hello(seq=255),
        Heartbeat(seq=17),
        Stop(seq=3),
        ClearFaults(seq=4),
        SetPowers(duties=(), seq=1),
        SetPowers(duties=(0, 1, 255, 256, 0x1234, 65535, 0, 0, 32768), seq=2),
        SetPowers(duties=tuple(range(0, 12 * 5000, 5000)), seq=200),
        SetPowers(duties=(0,) * 16, seq=0),
        SetCaps(duties=(52428,) * 12, seq=9),
        HelloReply(
            protocol_version=1,
            firmware_version=(0, 3, 1),
            n_channels=12,
            max_duty=52428,
            cmd_timeout_ms=500,
            telemetry_period_ms=10,
            reset_cause=ResetCause.POWER_ON | ResetCause.WATCHDOG,
            seq=0,
        ),
        Ack(acked_seq=3, acked_type=int(protocol.MsgType.STOP), seq=5),
        Nak(nak_seq=77, nak_type=0x02, code=int(NakCode.BAD_CHANNEL_COUNT), seq=6),
        Telemetry(
            time_ms=123456,
            faults=FaultFlag.WATCHDOG_TRIPPED | FaultFlag.IMU_STALE,
            last_rx_seq=200,
            rx_rejected=3,
            imu_age_ms=7,
            imu_timestamp_us=1234567890123,
            quaternion=(f32(0.7071067811865476), 0.0, f32(-0.7071067811865476), 0.0),
            euler=(0.5, -0.25, f32(3.14159265)),
            duties=(0, 1000, 65535, 0, 0, 0, 0, 0, 0, 0, 0, 42),
            seq=99,
        ),
        Telemetry(
            time_ms=5273,
            faults=FaultFlag.THERMAL_LIMIT | FaultFlag.DUTY_CAPPED,
            last_rx_seq=17,
            imu_age_ms=3,
            duties=(0, 52428, 52428) + (0,) * 9,
            seq=7,
        ),
        Telemetry(
            time_ms=0xFFFFFFFF,
            faults=FaultFlag(0xFF),
            last_rx_seq=0,
            rx_rejected=65535,
            imu_age_ms=65535,
            imu_timestamp_us=-1,
            duties=(),
            seq=255,
        ),
        Configure(fan_mask=0x0038, n_imus=1, seq=10),
        Configure(fan_mask=0, n_imus=3, seq=11),
        Configure(fan_mask=0x0600, n_imus=2, seq=12),
        SetFans(duties=(65535, 0, 32768), seq=13),
        SetFans(duties=(), seq=14),
        FanTelemetry(time_ms=4321, fan_mask=0x0038, duties=(65535, 0, 32768),
                     rpm=(5400, 0, 2700), seq=15),
        FanTelemetry(time_ms=0xFFFFFFFF, fan_mask=0x0200, duties=(1,), rpm=(65535,), seq=16),
        FanTelemetry(time_ms=0, fan_mask=0, seq=17),
        ImuTelemetry(
            time_ms=98765,
            indices=(1, 2),
            ages_ms=(4, 65535),
            timestamps_us=(1234567890123, -1),
            quaternions=((f32(0.7071067811865476), 0.0, f32(0.7071067811865476), 0.0),
                         (1.0, 0.0, 0.0, 0.0)),
            seq=18,
        ),
        ImuTelemetry(
            time_ms=7,
            indices=(0, 1, 2),
            ages_ms=(0, 1, 2),
            timestamps_us=(10, 20, 30),
            quaternions=((0.5, -0.5, 0.5, -0.5), (0.0, 1.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)),
            seq=19,
        ),
        ImuTelemetry(time_ms=1, seq=20),
    ]


def invalid_frames() -> list[dict[str, str]]:
    good = encode_body(SetPowers(duties=(100, 200), seq=8))
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0x01
    flipped = bytearray(good)
    flipped[5] ^= 0x40
    return [
        {
            "name": "crc_low_bit",
            "code": "BAD_CRC",
            "frame": (cobs_encode(bytes(bad_crc)) + b"\x00").hex(),
        },
        {
            "name": "payload_bit_flip",
            "code": "BAD_CRC",
            "frame": (cobs_encode(bytes(flipped)) + b"\x00").hex(),
        },
        {
            "name": "version_2",
            "code": "BAD_VERSION",
            "frame": encode(SetPowers(duties=(1,), seq=1), version=2).hex(),
        },
        {
            "name": "length_field_mismatch",
            "code": "BAD_LENGTH",
            "frame": _raw(bytes((1, 0x02, 1, 4, 1, 0x10, 0x00))),
        },
        {
            "name": "channels_vs_length",
            "code": "BAD_LENGTH",
            "frame": _raw(bytes((1, 0x02, 1, 3, 2, 0x10, 0x00))),
        },
        {
            "name": "too_many_channels",
            "code": "BAD_CHANNEL_COUNT",
            "frame": _raw(bytes((1, 0x02, 1, 35, 17)) + b"\x01\x00" * 17),
        },
        {
            "name": "heartbeat_with_payload",
            "code": "BAD_LENGTH",
            "frame": _raw(bytes((1, 0x03, 1, 1, 0xAA))),
        },
        {"name": "unknown_type", "code": "UNKNOWN_TYPE", "frame": _raw(bytes((1, 0x7F, 1, 0)))},
        {
            "name": "too_short",
            "code": "BAD_LENGTH",
            "frame": (cobs_encode(b"\x01\x03\x00") + b"\x00").hex(),
        },
        {"name": "cobs_overrun", "code": "BAD_FRAMING", "frame": "0901020300"},
        {
            "name": "configure_short",
            "code": "BAD_LENGTH",
            "frame": _raw(bytes((1, 0x07, 1, 2, 0x38, 0x00))),
        },
        {
            "name": "set_fans_vs_length",
            "code": "BAD_LENGTH",
            "frame": _raw(bytes((1, 0x08, 1, 3, 2, 0xFF, 0xFF))),
        },
        {
            "name": "fan_telemetry_vs_mask",
            "code": "BAD_LENGTH",
            "frame": _raw(bytes((1, 0x85, 1, 10, 0, 0, 0, 0, 0x38, 0x00, 1, 0, 2, 0))),
        },
        {
            "name": "imu_telemetry_too_many",
            "code": "BAD_CHANNEL_COUNT",
            "frame": _raw(bytes((1, 0x86, 1, 5, 0, 0, 0, 0, 4))),
        },
        {
            "name": "imu_telemetry_vs_length",
            "code": "BAD_LENGTH",
            "frame": _raw(bytes((1, 0x86, 1, 6, 0, 0, 0, 0, 1, 0))),
        },
        {"name": "too_long", "code": "FRAME_TOO_LONG", "frame": "11" * 120 + "00"},
    ]


def n100_frames() -> list[Any]:
    return [
        n100.N100Ahrs(
            roll_speed=0.125,
            pitch_speed=-0.5,
            heading_speed=2.0,
            roll=f32(0.1),
            pitch=f32(-0.2),
            heading=f32(1.5707963),
            quaternion=(f32(0.9238795), 0.0, 0.0, f32(0.38268343)),
            timestamp_us=1_000_000,
            seq=1,
        ),
        n100.N100Ahrs(seq=255, timestamp_us=-5),
        n100.N100Imu(
            gyro=(0.01, -0.02, 0.03),
            accel=(0.0, 0.0, 9.80665),
            mag=(0.25, 0.5, -1.0),
            temperature=31.5,
            pressure=101325.0,
            pressure_temperature=30.25,
            timestamp_us=2**40 + 7,
            seq=2,
        ),
    ]


def n100_entries() -> tuple[list[dict[str, Any]], list[dict[str, str]], dict[str, Any]]:
    frames = []
    for fr in n100_frames():
        fields = _fields(fr)
        fields = {
            k: (
                [f32(x) for x in v]
                if isinstance(v, list)
                else (f32(v) if isinstance(v, float) else v)
            )
            for k, v in fields.items()
        }
        frames.append(
            {
                "name": f"{fr.TYPE.name.lower()}_seq{fr.seq}",
                "type": fr.TYPE.name,
                "seq": fr.seq,
                "fields": fields,
                "frame": n100.encode_n100(fr).hex(),
            }
        )
    good = bytearray(n100.encode_n100(n100_frames()[0]))
    bad_hdr = bytearray(good)
    bad_hdr[4] ^= 0xFF
    bad_pay = bytearray(good)
    bad_pay[20] ^= 0x01
    bad_end = bytearray(good)
    bad_end[-1] = 0x00
    bad_len = bytearray(n100.build_frame(0x41, bytes(good[7:-2]), seq=1))
    invalid = [
        {"name": "bad_header_crc", "frame": bytes(bad_hdr).hex()},
        {"name": "bad_payload_crc", "frame": bytes(bad_pay).hex()},
        {"name": "bad_end_byte", "frame": bytes(bad_end).hex()},
        {"name": "ahrs_wrong_length", "frame": bytes(bad_len).hex()},
        {"name": "truncated", "frame": bytes(good[:30]).hex()},
    ]
    f = [bytes.fromhex(e["frame"]) for e in frames]
    unknown = n100.build_frame(0x42, b"\x01\x02\x03", seq=9)
    stream = (
        b"\x00\xfc\xfd\x55"
        + f[0]
        + bytes(bad_pay)
        + b"\xfc\x41"
        + f[1]
        + unknown
        + bytes(good[:25])
        + f[2]
        + bytes(bad_hdr)
        + f[0]
    )
    stream_entry = {
        "stream": stream.hex(),
        "expected_seqs": [1, 255, 2, 1],
        "expected_types": ["AHRS", "AHRS", "IMU", "AHRS"],
        "skipped": 1,
    }
    return frames, invalid, stream_entry


def build() -> dict[str, Any]:
    msgs = []
    for m in messages():
        msgs.append(
            {
                "name": f"{m.TYPE.name.lower()}_seq{m.seq}",
                "type": m.TYPE.name,
                "type_id": int(m.TYPE),
                "seq": m.seq,
                "fields": _fields(m),
                "body": encode_body(m).hex(),
                "frame": encode(m).hex(),
            }
        )
    frames, inv, stream = n100_entries()
    check = b"123456789"
    return {
        "protocol_version": protocol.PROTOCOL_VERSION,
        "max_frame": protocol.MAX_FRAME,
        "crc_checks": {
            "input_ascii": check.decode(),
            "crc16_ccitt_false": crc16_ccitt_false(check),
            "crc16_xmodem": crc16_xmodem(check),
            "crc8_maxim": crc8_maxim(check),
        },
        "messages": msgs,
        "invalid_frames": inv_codes(invalid_frames()),
        "n100_frames": frames,
        "n100_invalid": inv,
        "n100_stream": stream,
        "fault_flags": {f.name: int(f) for f in FaultFlag if f.name and f.value},
    }


def inv_codes(entries: list[dict[str, str]]) -> list[dict[str, Any]]:
    return [{**e, "code_id": int(NakCode[e["code"]])} for e in entries]


def main() -> None:
    OUT.write_text(json.dumps(build(), indent=1) + "\n")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
