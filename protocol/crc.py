"""CRC-8H2F (AUTOSAR ``Crc_CalculateCRC8H2F``) and the E2E profile 2 CRC, table-driven.

Polynomial 0x2F, initial value 0xFF, final XOR 0xFF, no reflection: check value 0xDF for the
ASCII bytes ``123456789``. Profile 2 computes it over data bytes 1..n-1 followed by
``DataIDList[counter]``. For 8-byte frames :func:`profile2_crc_word` works on the frame as one
little-endian integer with a 64 KiB table that takes two bytes per lookup (four lookups a frame).

>>> hex(crc8h2f(b"123456789"))
'0xdf'
"""

from __future__ import annotations

from collections.abc import Iterable

POLYNOMIAL = 0x2F
INITIAL = 0xFF
FINAL_XOR = 0xFF


def _table() -> bytes:
    out = bytearray(256)
    for i in range(256):
        crc = i
        for _ in range(8):
            crc = ((crc << 1) ^ POLYNOMIAL) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        out[i] = crc
    return bytes(out)


#: CRC of one byte for every register value: ``crc = TABLE[crc ^ byte]``
TABLE = _table()
#: two bytes a lookup: ``TABLE2[(b1 | b2 << 8) ^ crc] == TABLE[TABLE[crc ^ b1] ^ b2]``
TABLE2 = bytes(TABLE[TABLE[i & 0xFF] ^ (i >> 8)] for i in range(1 << 16))


def crc8h2f(data: Iterable[int]) -> int:
    """CRC-8H2F of ``data`` (bytes or any iterable of byte values)."""
    table = TABLE
    crc = INITIAL
    for byte in data:
        crc = table[crc ^ byte]
    return crc ^ FINAL_XOR


def profile2_crc(data: bytes | bytearray, data_id: int) -> int:
    """The E2E profile 2 CRC of a frame: bytes 1..n-1 (byte 0 is the CRC) then ``data_id``."""
    table = TABLE
    crc = INITIAL
    for byte in data[1:]:
        crc = table[crc ^ byte]
    return table[crc ^ data_id] ^ FINAL_XOR


def profile2_crc_word(word: int, data_id: int) -> int:
    """:func:`profile2_crc` of the 8-byte frame whose little-endian integer is ``word``."""
    t = TABLE2
    crc = t[(word >> 8 & 0xFFFF) ^ INITIAL]
    crc = t[(word >> 24 & 0xFFFF) ^ crc]
    crc = t[(word >> 40 & 0xFFFF) ^ crc]
    return t[(word >> 56 | data_id << 8) ^ crc] ^ FINAL_XOR
