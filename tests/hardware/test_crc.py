"""CRC check values and cross-checks against a bit-by-bit reference."""

from __future__ import annotations

import random

import pytest

from tcawrist.hardware.crc import crc8_maxim, crc16_ccitt_false, crc16_xmodem

CHECK = b"123456789"


def _ref_crc16(data: bytes, init: int) -> int:
    crc = init
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def _ref_crc8_maxim(data: bytes) -> int:
    crc = 0
    for byte in data:
        for i in range(8):
            mix = (crc ^ (byte >> i)) & 1
            crc >>= 1
            if mix:
                crc ^= 0x8C
    return crc


def test_crc16_xmodem_check_value() -> None:
    assert crc16_xmodem(CHECK) == 0x31C3


def test_crc16_ccitt_false_check_value() -> None:
    assert crc16_ccitt_false(CHECK) == 0x29B1


def test_crc8_maxim_check_value() -> None:
    assert crc8_maxim(CHECK) == 0xA1


def test_empty_inputs_return_init() -> None:
    assert crc16_xmodem(b"") == 0x0000
    assert crc16_ccitt_false(b"") == 0xFFFF
    assert crc8_maxim(b"") == 0x00


@pytest.mark.parametrize("seed", range(5))
def test_crcs_match_bitwise_reference(seed: int) -> None:
    rnd = random.Random(seed)
    for _ in range(200):
        data = bytes(rnd.randrange(256) for _ in range(rnd.randrange(0, 80)))
        assert crc16_xmodem(data) == _ref_crc16(data, 0x0000)
        assert crc16_ccitt_false(data) == _ref_crc16(data, 0xFFFF)
        assert crc8_maxim(data) == _ref_crc8_maxim(data)


def test_crc_incremental_equals_one_shot() -> None:
    a, b = b"12345", b"6789"
    assert crc16_ccitt_false(b, crc16_ccitt_false(a)) == 0x29B1
    assert crc16_xmodem(b, crc16_xmodem(a)) == 0x31C3
    assert crc8_maxim(b, crc8_maxim(a)) == 0xA1
