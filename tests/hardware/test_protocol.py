"""Host protocol: round trips, framing, rejection and resynchronisation."""

from __future__ import annotations

import struct

import pytest

from tcawrist.hardware import protocol as p
from tcawrist.hardware.protocol import (
    Ack,
    ClearFaults,
    Configure,
    Decoder,
    FanTelemetry,
    FaultFlag,
    Heartbeat,
    Hello,
    HelloReply,
    ImuTelemetry,
    Nak,
    NakCode,
    ProtocolError,
    ResetCause,
    SetCaps,
    SetFans,
    SetPowers,
    Stop,
    Telemetry,
    decode_frame,
    encode,
    encode_body,
)

ALL_MESSAGES = [
    Hello(seq=1),
    Heartbeat(seq=2),
    Stop(seq=3),
    ClearFaults(seq=4),
    SetPowers(duties=(0, 65535, 1, 256, 0, 4096, 7, 8, 9), seq=5),
    SetCaps(duties=(100,) * 12, seq=6),
    HelloReply(
        protocol_version=1,
        firmware_version=(1, 2, 3),
        n_channels=12,
        max_duty=52428,
        cmd_timeout_ms=500,
        telemetry_period_ms=10,
        reset_cause=ResetCause.WATCHDOG,
        seq=7,
    ),
    Ack(acked_seq=9, acked_type=p.MsgType.STOP, seq=8),
    Nak(nak_seq=10, nak_type=2, code=NakCode.BAD_CRC, seq=9),
    Telemetry(
        time_ms=4_000_000_000,
        faults=FaultFlag.DUTY_CAPPED | FaultFlag.IMU_STALE,
        last_rx_seq=5,
        rx_rejected=2,
        imu_age_ms=12,
        imu_timestamp_us=-(2**62),
        quaternion=(0.5, -0.5, 0.5, -0.5),
        euler=(0.25, -1.5, 3.0),
        duties=tuple(range(0, 16000, 1000)),
        seq=10,
    ),
    Configure(fan_mask=0x0038, n_imus=3, seq=11),
    SetFans(duties=(65535, 0, 1234), seq=12),
    FanTelemetry(time_ms=99, fan_mask=0x0638, duties=(1, 2, 3, 4, 5),
                 rpm=(6000, 0, 1, 65535, 7), seq=13),
    ImuTelemetry(time_ms=5, indices=(1, 2), ages_ms=(3, 65535), timestamps_us=(-(2**62), 8),
                 quaternions=((0.5, 0.5, 0.5, 0.5), (1.0, 0.0, 0.0, 0.0)), seq=14),
]


@pytest.mark.parametrize("msg", ALL_MESSAGES, ids=lambda m: m.TYPE.name)
def test_round_trip_every_type(msg: p.Message) -> None:
    frame = encode(msg)
    assert frame[-1] == 0 and 0 not in frame[:-1]
    assert len(frame) <= p.MAX_FRAME
    dec = Decoder()
    assert dec.feed(frame) == [msg]
    assert decode_frame(frame[:-1]) == msg
    assert (dec.frames_ok, dec.frames_rejected) == (1, 0)


def test_every_msgtype_has_a_round_trip_case() -> None:
    assert {m.TYPE for m in ALL_MESSAGES} == set(p.MsgType)


def test_body_layout_of_set_powers() -> None:
    body = encode_body(SetPowers(duties=(0x1234, 0xFFFF), seq=0x42))
    # ver type seq len | n duty0 duty1 | crc16le
    assert body[:4] == bytes((1, 0x02, 0x42, 5))
    assert body[4:9] == bytes((2, 0x34, 0x12, 0xFF, 0xFF))
    assert int.from_bytes(body[9:], "little") == p.crc16_ccitt_false(body[:9])


def test_telemetry_payload_size_and_max_frame() -> None:
    msg = Telemetry(duties=(65535,) * p.MAX_CHANNELS)
    body = encode_body(msg)
    assert len(body) - 6 == 47 + 1 + 2 * p.MAX_CHANNELS
    assert len(encode(msg)) <= p.MAX_FRAME


def test_largest_new_telemetry_frames_fit() -> None:
    fans = FanTelemetry(fan_mask=0xFFFF, duties=(65535,) * 16, rpm=(65535,) * 16)
    imus = ImuTelemetry(indices=(0, 1, 2), ages_ms=(0,) * 3, timestamps_us=(0,) * 3,
                        quaternions=((1.0, 0.0, 0.0, 0.0),) * 3)
    assert len(encode_body(fans)) - 6 == 6 + 4 * 16
    assert len(encode_body(imus)) - 6 == 5 + 27 * 3
    assert max(len(encode(fans)), len(encode(imus))) <= p.MAX_FRAME


def test_decoder_handles_byte_by_byte_and_concatenated_frames() -> None:
    stream = b"".join(encode(m) for m in ALL_MESSAGES)
    dec = Decoder()
    got = [m for i in range(len(stream)) for m in dec.feed(stream[i : i + 1])]
    assert got == ALL_MESSAGES
    assert Decoder().feed(stream) == ALL_MESSAGES


def test_decoder_resyncs_after_garbage_and_counts_rejections() -> None:
    good = encode(SetPowers(duties=(1, 2, 3), seq=9))
    dec = Decoder()
    out = dec.feed(b"\x13\x37garbage\x00" + good + b"\xff" * 30 + b"\x00" + good)
    assert out == [SetPowers(duties=(1, 2, 3), seq=9)] * 2
    assert dec.frames_rejected == 2
    assert dec.frames_ok == 2


def test_decoder_bad_crc_is_rejected_with_reason() -> None:
    body = bytearray(encode_body(Heartbeat(seq=1)))
    body[-2] ^= 0xFF
    dec = Decoder()
    assert dec.feed(p.cobs_encode(bytes(body)) + b"\x00") == []
    assert dec.reasons[NakCode.BAD_CRC] == 1
    assert dec.last_error is not None and "CRC mismatch" in dec.last_error


def test_overlong_frame_rejected_then_recovers() -> None:
    dec = Decoder()
    assert dec.feed(b"\x01" * 500) == []
    assert dec.feed(b"\x00" + encode(Stop(seq=2))) == [Stop(seq=2)]
    assert dec.reasons[NakCode.FRAME_TOO_LONG] == 1
    with pytest.raises(ProtocolError, match=r"frame too long: 200 > 103 bytes"):
        decode_frame(b"\x01" * 200)


def test_reset_discards_partial_frame_silently() -> None:
    dec = Decoder()
    dec.feed(b"\xde\xad")  # e.g. bootloader noise after a DTR reset
    dec.reset()
    assert dec.feed(b"\xbe\xef\x00" + encode(Hello(seq=3))) == [Hello(seq=3)]
    assert dec.frames_rejected == 0


def test_version_mismatch_rejected_except_hello() -> None:
    dec = Decoder()
    assert dec.feed(encode(SetPowers(duties=(1,)), version=2)) == []
    assert dec.reasons[NakCode.BAD_VERSION] == 1
    assert dec.feed(encode(Hello(seq=4), version=2)) == [Hello(seq=4)]


@pytest.mark.parametrize(
    ("msg", "match"),
    [
        (SetPowers(duties=(70000,)), r"SET_POWERS\[0\] out of range: 70000 not in 0..65535"),
        (SetPowers(duties=(0,) * 17), r"too many channels in SET_POWERS: 17 > 16"),
        (Hello(seq=256), r"seq out of range: 256"),
        (Telemetry(euler=(1e39, 0.0, 0.0)), r"float32 range"),
        (Telemetry(time_ms=-1), r"time_ms out of range"),
        (HelloReply(firmware_version=(1, 2)), r"firmware_version needs 3 parts"),
        (Configure(fan_mask=1 << 16), r"fan_mask out of range"),
        (FanTelemetry(fan_mask=0x3, duties=(1,), rpm=(1,)),
         r"1 duties and 1 rpm values for 2 fan channels"),
        (ImuTelemetry(indices=(1, 2, 3, 4), ages_ms=(0,) * 4, timestamps_us=(0,) * 4,
                      quaternions=((1, 0, 0, 0),) * 4), r"too many IMUs in IMU_TELEMETRY: 4"),
        (ImuTelemetry(indices=(1,), ages_ms=(), timestamps_us=(0,),
                      quaternions=((1, 0, 0, 0),)), r"1 indices, 0 ages"),
    ],
)
def test_encode_rejects_bad_fields(msg: p.Message, match: str) -> None:
    with pytest.raises(ProtocolError, match=match):
        encode(msg)


def test_cobs_known_encodings() -> None:
    assert p.cobs_encode(b"") == b"\x01"
    assert p.cobs_encode(b"\x00") == b"\x01\x01"
    assert p.cobs_encode(b"\x11\x22\x00\x33") == b"\x03\x11\x22\x02\x33"
    data = bytes(range(1, 256))
    assert p.cobs_decode(p.cobs_encode(data)) == data
    assert p.cobs_decode(b"\x03\x11\x22\x02\x33") == b"\x11\x22\x00\x33"
    with pytest.raises(ProtocolError, match="overruns"):
        p.cobs_decode(b"\x05\x01")


def test_fraction_duty_helpers() -> None:
    assert p.fraction_to_duty(0.5) == 32768
    assert p.fraction_to_duty(-1.0) == 0
    assert p.fraction_to_duty(2.0) == 65535
    assert p.fraction_to_duty(float("nan")) == 0
    assert p.duty_to_fraction(65535) == 1.0


def test_telemetry_float_fields_are_float32() -> None:
    msg = Telemetry(euler=(0.1, 0.0, 0.0))
    (back,) = Decoder().feed(encode(msg))
    assert back.euler[0] == struct.unpack("<f", struct.pack("<f", 0.1))[0]
