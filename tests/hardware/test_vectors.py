"""The Python codecs reproduce tests/vectors/protocol_vectors.json byte for byte.

The same file is checked by the host-compiled C test (see test_firmware.py), so
the two implementations cannot drift apart silently.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from tcawrist.hardware import n100, protocol
from tcawrist.hardware.crc import crc8_maxim, crc16_ccitt_false, crc16_xmodem

VECTORS = Path(__file__).resolve().parents[1] / "vectors" / "protocol_vectors.json"
DATA: dict[str, Any] = json.loads(VECTORS.read_text())
CLASSES = {
    cls.TYPE.name: cls
    for cls in (
        protocol.Hello,
        protocol.SetPowers,
        protocol.Heartbeat,
        protocol.Stop,
        protocol.ClearFaults,
        protocol.SetCaps,
        protocol.Configure,
        protocol.SetFans,
        protocol.HelloReply,
        protocol.Ack,
        protocol.Telemetry,
        protocol.Nak,
        protocol.FanTelemetry,
        protocol.ImuTelemetry,
    )
}


def _msg(entry: dict[str, Any]) -> protocol.Message:
    return CLASSES[entry["type"]](**entry["fields"], seq=entry["seq"])


def test_header_constants() -> None:
    assert DATA["protocol_version"] == protocol.PROTOCOL_VERSION
    assert DATA["max_frame"] == protocol.MAX_FRAME
    c = DATA["crc_checks"]
    data = c["input_ascii"].encode()
    assert (crc16_ccitt_false(data), crc16_xmodem(data), crc8_maxim(data)) == (
        c["crc16_ccitt_false"],
        c["crc16_xmodem"],
        c["crc8_maxim"],
    )


def test_vectors_cover_every_message_type() -> None:
    assert {e["type"] for e in DATA["messages"]} == {t.name for t in protocol.MsgType}


@pytest.mark.parametrize("entry", DATA["messages"], ids=lambda e: e["name"])
def test_message_vector_encodes_and_decodes(entry: dict[str, Any]) -> None:
    msg = _msg(entry)
    assert int(msg.TYPE) == entry["type_id"]
    assert protocol.encode_body(msg).hex() == entry["body"]
    assert protocol.encode(msg).hex() == entry["frame"]
    dec = protocol.Decoder()
    assert dec.feed(bytes.fromhex(entry["frame"])) == [msg]


@pytest.mark.parametrize("entry", DATA["invalid_frames"], ids=lambda e: e["name"])
def test_invalid_vector_rejected_with_code(entry: dict[str, Any]) -> None:
    dec = protocol.Decoder()
    assert dec.feed(bytes.fromhex(entry["frame"])) == []
    assert dec.frames_rejected == 1
    assert dec.reasons == {protocol.NakCode[entry["code"]]: 1}
    assert int(protocol.NakCode[entry["code"]]) == entry["code_id"]


@pytest.mark.parametrize("entry", DATA["n100_frames"], ids=lambda e: e["name"])
def test_n100_vector(entry: dict[str, Any]) -> None:
    cls = {"AHRS": n100.N100Ahrs, "IMU": n100.N100Imu}[entry["type"]]
    fields = {k: tuple(v) if isinstance(v, list) else v for k, v in entry["fields"].items()}
    rec = cls(**fields, seq=entry["seq"])
    assert n100.encode_n100(rec).hex() == entry["frame"]
    assert n100.N100Parser().feed(bytes.fromhex(entry["frame"])) == [rec]


@pytest.mark.parametrize("entry", DATA["n100_invalid"], ids=lambda e: e["name"])
def test_n100_invalid_vector(entry: dict[str, Any]) -> None:
    parser = n100.N100Parser()
    assert parser.feed(bytes.fromhex(entry["frame"])) == []
    good = bytes.fromhex(DATA["n100_frames"][0]["frame"])
    assert [f.seq for f in parser.feed(good)] == [good[3]]


def test_n100_stream_vector() -> None:
    s = DATA["n100_stream"]
    parser = n100.N100Parser()
    out = parser.feed(bytes.fromhex(s["stream"]))
    assert [f.seq for f in out] == s["expected_seqs"]
    assert [f.TYPE.name for f in out] == s["expected_types"]
    assert parser.frames_skipped == s["skipped"]


def test_vector_file_is_up_to_date() -> None:
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "make_vectors", VECTORS.with_name("make_vectors.py")
    )
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.build() == DATA
