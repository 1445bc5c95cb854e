"""CRC-8 SAE J1850 (poly 0x1D, init 0xFF, xorout 0xFF), as used by the i-MiEV steering frame 0x236."""

from __future__ import annotations


def _table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_J1850 = _table(0x1D)


def crc8_j1850(data: bytes | bytearray | memoryview) -> int:
    """CRC-8 SAE J1850 of `data`. The check value of b"123456789" is 0x4B."""
    crc = 0xFF
    table = _J1850
    for byte in data:
        crc = table[crc ^ byte]
    return crc ^ 0xFF
