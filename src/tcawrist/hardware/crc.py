"""CRC routines shared by the host protocol and the N100 IMU parser.

Three CRCs are used, all defined in the catalogue of parametrised CRC algorithms
(Greg Cook, "reveng"):

========================  ======  ======  ======  =====  ======  ========
name                      width   poly    init    refl   xorout  check
========================  ======  ======  ======  =====  ======  ========
CRC-16/IBM-3740           16      0x1021  0xFFFF  no     0x0000  0x29B1
CRC-16/XMODEM             16      0x1021  0x0000  no     0x0000  0x31C3
CRC-8/MAXIM-DOW           8       0x31    0x00    yes    0x00    0xA1
========================  ======  ======  ======  =====  ======  ========

CRC-16/IBM-3740 is better known as "CRC-16/CCITT-FALSE"; it protects host protocol
frames (see ``docs/protocol.md``). CRC-16/XMODEM and CRC-8/MAXIM protect Wheeltec
N100 FDILink frames. The 16-bit CRCs use :func:`binascii.crc_hqx` (C speed), which
implements exactly the non-reflected 0x1021 CRC with a caller-chosen initial value.
"""

from __future__ import annotations

import binascii

__all__ = [
    "CRC16_CCITT_FALSE_INIT",
    "crc16_ccitt_false",
    "crc16_xmodem",
    "crc8_maxim",
]

CRC16_CCITT_FALSE_INIT = 0xFFFF


def _make_crc8_maxim_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0x8C if crc & 1 else crc >> 1
        table.append(crc)
    return tuple(table)


_CRC8_MAXIM_TABLE = _make_crc8_maxim_table()


def crc16_ccitt_false(data: bytes | bytearray | memoryview, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, not reflected, xorout 0).

    Parameters
    ----------
    data : bytes-like
        Bytes to checksum.
    crc : int, optional
        Running CRC to continue from (default: the algorithm's initial value 0xFFFF).

    Returns
    -------
    int
        16-bit CRC; ``crc16_ccitt_false(b"123456789") == 0x29B1``.
    """
    return binascii.crc_hqx(data, crc)


def crc16_xmodem(data: bytes | bytearray | memoryview, crc: int = 0x0000) -> int:
    """CRC-16/XMODEM (poly 0x1021, init 0x0000, not reflected, xorout 0).

    Parameters
    ----------
    data : bytes-like
        Bytes to checksum.
    crc : int, optional
        Running CRC to continue from (default 0).

    Returns
    -------
    int
        16-bit CRC; ``crc16_xmodem(b"123456789") == 0x31C3``.
    """
    return binascii.crc_hqx(data, crc)


def crc8_maxim(data: bytes | bytearray | memoryview, crc: int = 0x00) -> int:
    """CRC-8/MAXIM-DOW (poly 0x31 reflected = 0x8C, init 0, xorout 0).

    Parameters
    ----------
    data : bytes-like
        Bytes to checksum.
    crc : int, optional
        Running CRC to continue from (default 0).

    Returns
    -------
    int
        8-bit CRC; ``crc8_maxim(b"123456789") == 0xA1``.
    """
    table = _CRC8_MAXIM_TABLE
    for byte in bytes(data):
        crc = table[crc ^ byte]
    return crc
