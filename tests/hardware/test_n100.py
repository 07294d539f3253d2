"""N100 FDILink parser against frames built from the documented byte layout."""

from __future__ import annotations

import random
import struct

from tcawrist.hardware.crc import crc8_maxim, crc16_xmodem
from tcawrist.hardware.n100 import N100Ahrs, N100Imu, N100Parser, build_frame, encode_n100


def _manual_ahrs_frame(seq: int, values: tuple[float, ...], ts: int) -> bytes:
    """Independent construction straight from the byte layout in the spec."""
    payload = struct.pack("<10f", *values) + struct.pack("<q", ts)
    head = bytes((0xFC, 0x41, 48, seq))
    c16 = crc16_xmodem(payload)
    return head + bytes((crc8_maxim(head), c16 >> 8, c16 & 0xFF)) + payload + b"\xfd"


AHRS_VALUES = (0.5, -0.25, 1.0, 0.125, -0.5, 3.0, 1.0, 0.0, 0.0, 0.0)


def test_manual_frame_parses_to_fields() -> None:
    frame = _manual_ahrs_frame(7, AHRS_VALUES, 123456789)
    assert len(frame) == 7 + 48 + 1
    (ahrs,) = N100Parser().feed(frame)
    assert ahrs == N100Ahrs(
        roll_speed=0.5,
        pitch_speed=-0.25,
        heading_speed=1.0,
        roll=0.125,
        pitch=-0.5,
        heading=3.0,
        quaternion=(1.0, 0.0, 0.0, 0.0),
        timestamp_us=123456789,
        seq=7,
    )
    assert encode_n100(ahrs) == frame


def test_imu_frame_round_trip() -> None:
    imu = N100Imu(
        gyro=(0.5, 0.25, -0.125),
        accel=(0.0, 0.0, 9.75),
        mag=(1.0, 2.0, 3.0),
        temperature=25.5,
        pressure=100000.0,
        pressure_temperature=24.0,
        timestamp_us=2**40,
        seq=200,
    )
    frame = encode_n100(imu)
    assert frame[:4] == bytes((0xFC, 0x40, 56, 200)) and len(frame) == 64
    assert N100Parser().feed(frame) == [imu]


def test_bad_header_crc_rejected() -> None:
    frame = bytearray(_manual_ahrs_frame(1, AHRS_VALUES, 0))
    frame[4] ^= 0x01
    parser = N100Parser()
    assert parser.feed(bytes(frame)) == []
    assert parser.header_crc_errors == 1


def test_bad_payload_crc_rejected() -> None:
    frame = bytearray(_manual_ahrs_frame(1, AHRS_VALUES, 0))
    frame[10] ^= 0x80
    parser = N100Parser()
    assert parser.feed(bytes(frame)) == []
    assert parser.payload_crc_errors == 1


def test_bad_end_byte_and_wrong_length_rejected() -> None:
    frame = bytearray(_manual_ahrs_frame(1, AHRS_VALUES, 0))
    frame[-1] = 0xFE
    parser = N100Parser()
    assert parser.feed(bytes(frame)) == []
    assert parser.end_errors == 1
    short = build_frame(0x41, bytes(40), seq=1)  # AHRS must carry 48 bytes
    assert parser.feed(short) == []
    assert parser.length_errors == 1


def test_truncated_frame_then_good_frame() -> None:
    good = _manual_ahrs_frame(2, AHRS_VALUES, 99)
    parser = N100Parser()
    out = parser.feed(good[:40] + good)
    assert [f.seq for f in out] == [2]
    assert parser.frames_rejected >= 1
    # a truncated frame at the end of the stream is held back, never returned
    assert parser.feed(good[:30]) == []


def test_garbage_between_frames_and_odd_chunking() -> None:
    f1 = _manual_ahrs_frame(1, AHRS_VALUES, 1)
    f2 = encode_n100(N100Imu(seq=2))
    unknown = build_frame(0x42, b"\x01\x02", seq=3)
    stream = b"\xfc\xfd\x00junk" + f1 + b"\xfc\x41\x30" + unknown + f2 + b"\xfc" + f1
    parser = N100Parser()
    out = [fr for i in range(0, len(stream), 5) for fr in parser.feed(stream[i : i + 5])]
    assert [(type(f).__name__, f.seq) for f in out] == [
        ("N100Ahrs", 1),
        ("N100Imu", 2),
        ("N100Ahrs", 1),
    ]
    assert parser.frames_skipped == 1
    assert parser.bytes_discarded > 0


def test_buffer_stays_bounded_on_endless_garbage() -> None:
    parser = N100Parser()
    for _ in range(50):
        parser.feed(b"\xfc" + bytes(range(256)) * 4)
    assert len(parser._buf) < 7 + 255 + 1


def _burst_stream(rng: random.Random, n_segments: int) -> tuple[bytes, int]:
    """Valid AHRS frames between bursts of 0xFC, 0xFC-heavy garbage, broken frames
    and fake headers (valid CRC-8, unknown type, 255-byte length) full of 0xFC."""
    out = bytearray()
    frames = 0
    for _ in range(n_segments):
        kind = rng.randrange(6)
        if kind <= 1:
            out += b"\xfc" * rng.randint(1, 700)
        elif kind == 2:
            head = bytes((0xFC, 0x77, 255, rng.randrange(256)))
            out += head + bytes((crc8_maxim(head), 0, 0)) + b"\xfc" * 256
        elif kind == 3:
            out += bytes(0xFC if rng.random() < 0.75 else rng.randrange(256) for _ in range(300))
        elif kind == 4:
            bad = bytearray(encode_n100(N100Ahrs(seq=rng.randrange(256))))
            bad[rng.randrange(len(bad))] ^= 1 << rng.randrange(8)
            out += bad[: rng.randint(1, len(bad))]
        else:
            frames += 1
            out += encode_n100(N100Ahrs(roll=rng.random(), seq=frames % 256, timestamp_us=frames))
    return bytes(out), frames


def test_resync_on_bursts_of_0xfc_is_linear_and_loses_no_frame(monkeypatch) -> None:
    from tcawrist.hardware import n100

    rng = random.Random(20240911)
    stream, frames = _burst_stream(rng, 3000)
    calls = {"crc8": 0, "crc16_bytes": 0}
    real8, real16 = n100.crc8_maxim, n100.crc16_xmodem

    def crc8(data: bytes) -> int:
        calls["crc8"] += 1
        return real8(data)

    def crc16(data: bytes) -> int:
        calls["crc16_bytes"] += len(data)
        return real16(data)

    monkeypatch.setattr(n100, "crc8_maxim", crc8)
    monkeypatch.setattr(n100, "crc16_xmodem", crc16)
    parser = N100Parser()
    got = []
    i = 0
    feeds = 0
    while i < len(stream):  # seeded random chunking, byte-sized chunks included
        k = rng.choice((1, 1, 7, 64, 500))
        got += parser.feed(stream[i : i + k])
        i += k
        feeds += 1
    assert [f.timestamp_us for f in got] == list(range(1, frames + 1))
    # work: one header CRC per 0xFC (+ one re-check of a pending header per feed call),
    # payload CRCs only for candidates whose header passed
    assert calls["crc8"] <= stream.count(0xFC) + feeds
    assert calls["crc16_bytes"] <= len(stream)
    assert len(parser._buf) < 7 + 255 + 1
    # the same counters whatever the chunking
    whole = N100Parser()
    monkeypatch.setattr(n100, "crc8_maxim", real8)
    monkeypatch.setattr(n100, "crc16_xmodem", real16)
    assert len(whole.feed(stream)) == frames
    for name in ("header_crc_errors", "length_errors", "end_errors", "payload_crc_errors",
                 "frames_skipped", "bytes_discarded"):
        assert getattr(whole, name) == getattr(parser, name), name
