"""numba kernels of the LMS1xx framing and scan decoder: the CoLa-B checksum, CoLa-A tokenising and channel
conversion, one pass each.

A 541-value CoLa-A telegram is about 2.3 KB of hex tokens; parsing them with `int(token, 16)` one by one
costs ~60 us in CPython, the kernel does the whole telegram in a few us.
"""

from __future__ import annotations

import numpy as np

from daemon.core.jit import njit

KIND_HEX = 0
KIND_DECIMAL = 1
KIND_OTHER = 2  # not a number (command, name, channel name, string contents)


@njit
def tokenize_cola_a(buf: np.ndarray, vals: np.ndarray, starts: np.ndarray, ends: np.ndarray,
                    kinds: np.ndarray) -> int:
    """Split `buf` (uint8) at spaces and parse each token as a CoLa-A number.

    Fills `vals` (int64), `starts`/`ends` (byte offsets) and `kinds` per token; returns the token count.
    A token of more than 15 digits is KIND_OTHER (it cannot be a CoLa number and would overflow).
    """
    n = buf.shape[0]
    i = 0
    t = 0
    while i < n:
        c = buf[i]
        if c == 32:
            i += 1
            continue
        starts[t] = i
        decimal = c == 43 or c == 45
        negative = c == 45
        if decimal:
            i += 1
        value = 0
        digits = 0
        ok = True
        while i < n:
            c = buf[i]
            if c == 32:
                break
            if decimal:
                d = c - 48 if 48 <= c <= 57 else -1
                if d < 0:
                    ok = False
                elif digits < 16:
                    value = value * 10 + d
            else:
                if 48 <= c <= 57:
                    d = c - 48
                elif 65 <= c <= 70:
                    d = c - 55
                elif 97 <= c <= 102:
                    d = c - 87
                else:
                    d = -1
                if d < 0:
                    ok = False
                elif digits < 16:
                    value = value * 16 + d
            digits += 1
            i += 1
        ends[t] = i
        if ok and 0 < digits <= 15:
            kinds[t] = KIND_DECIMAL if decimal else KIND_HEX
            vals[t] = -value if negative else value
        else:
            kinds[t] = KIND_OTHER
            vals[t] = 0
        t += 1
    return t


@njit
def copy_channel_values(vals: np.ndarray, kinds: np.ndarray, first: int, count: int, max_value: int,
                        out: np.ndarray) -> int:
    """Copy `count` parsed tokens from `first` into `out`; returns the index of the first bad one, or -1."""
    for k in range(count):
        v = vals[first + k]
        if kinds[first + k] == KIND_OTHER or v < 0 or v > max_value:
            return first + k
        out[k] = v
    return -1


@njit
def xor_fold(data: bytes) -> int:
    """XOR of every byte: the CoLa-B checksum, for the scan client's framer. Takes the payload `bytes` itself
    (no numpy view to make); in the daemon's scan path it costs a quarter of `framing.xor_checksum`, numpy's
    reduce, on a 1.2 KB scan (measured in place)."""
    acc = 0
    for byte in data:
        acc ^= byte
    return acc


@njit
def scale_ranges(raw: np.ndarray, scale: float, offset_mm: float, min_m: float, max_m: float,
                 ranges: np.ndarray, valid: np.ndarray) -> int:
    """Ranges in m from raw distance values (mm = raw * scale + offset) and their validity; returns #valid.

    Raw 0 is no echo; ranges outside [min_m, max_m] are not trusted.
    """
    good = 0
    for k in range(raw.shape[0]):
        r = (raw[k] * scale + offset_mm) * 0.001
        ranges[k] = r
        ok = raw[k] != 0 and r >= min_m and r <= max_m
        valid[k] = ok
        if ok:
            good += 1
    return good



@njit
def be_distance_channel(data: bytes, start: int, scale: float, offset_mm: float, min_m: float, max_m: float,
                        values: np.ndarray, ranges: np.ndarray, valid: np.ndarray) -> int:
    """A CoLa-B 16-bit distance channel read from the payload itself into `values` (its big-endian u16 from
    `start`), with `scale_ranges`' ranges and validity; returns the count of valid ones. One call where the scan
    path made a byte-swapped copy with numpy first. The caller has checked that the bytes are there and makes
    the arrays (numpy's own: an array numba allocates has a base, so the planner could not adopt it uncopied).
    """
    good = 0
    for k in range(values.shape[0]):
        raw = np.uint16((np.uint16(data[start + 2 * k]) << 8) | data[start + 2 * k + 1])
        values[k] = raw
        r = (raw * scale + offset_mm) * 0.001
        ranges[k] = r
        ok = raw != 0 and r >= min_m and r <= max_m
        valid[k] = ok
        if ok:
            good += 1
    return good


_HEADER_WIDTHS = (16, 16, 32, 8, 8, 16, 16, 32, 32, 8, 8, 8, 8, 16, 32, 32, 16)
_TIME_WIDTHS = (16, 8, 8, 8, 8, 8, 32)
MAX_FAST_CHANNELS = 16
MAX_FAST_ENCODERS = 8
WALK_OUT_SIZE = 64 + 8 * MAX_FAST_CHANNELS * 2 + 2 * MAX_FAST_ENCODERS
"""Enough room in `walk_cola_a_scan`'s output for every layout the fast path accepts."""


@njit
def _unsigned_ok(vals: np.ndarray, kinds: np.ndarray, i: int, bits: int) -> bool:
    v = vals[i]
    return kinds[i] != KIND_OTHER and v >= 0 and v < (np.int64(1) << bits)


@njit
def _signed32(vals: np.ndarray, kinds: np.ndarray, i: int) -> tuple[bool, int]:
    v = vals[i]
    if kinds[i] == KIND_HEX:
        if v >= np.int64(1) << 32:
            return False, 0
        if v >= np.int64(1) << 31:
            v -= np.int64(1) << 32
        return True, v
    if kinds[i] == KIND_DECIMAL and -(np.int64(1) << 31) <= v < (np.int64(1) << 31):
        return True, v
    return False, 0


@njit
def walk_cola_a_scan(vals: np.ndarray, kinds: np.ndarray, starts: np.ndarray, ends: np.ndarray, n: int,
                     out: np.ndarray) -> int:
    """The field structure of a tokenised CoLa-A LMDscandata, in one pass: the fast path of the decoder.

    Writes, in order: the 17 header values; per encoder position, speed; per channel group (16-bit, then
    8-bit) the channel count, then per channel the name's token index, scale and offset (raw IEEE bits),
    start angle, step, count and the index of its first value token; the position flag (+ 6 REAL bits, rotation
    type, name flag); the time flag (+ 7 values); the event flag (+ the type's token index and 3 values).
    Returns the number of values written, or -1 when the telegram is anything but well-formed and common
    (device name or comment blocks, more than 16 channels, a bad token, bytes left over): the caller then
    takes the general path, which also words the error.
    """
    o = 0
    i = 2  # command and name
    if n < 19:
        return -1
    for k in range(17):
        if not _unsigned_ok(vals, kinds, i, _HEADER_WIDTHS[k]):
            return -1
        out[o] = vals[i]
        o += 1
        i += 1
    n_enc = vals[i - 1]
    if n_enc > MAX_FAST_ENCODERS or i + 2 * n_enc > n:
        return -1
    for _ in range(n_enc):
        if not (_unsigned_ok(vals, kinds, i, 32) and _unsigned_ok(vals, kinds, i + 1, 16)):
            return -1
        out[o] = vals[i]
        out[o + 1] = vals[i + 1]
        o += 2
        i += 2
    for group in range(2):
        max_value = 0xFFFF if group == 0 else 0xFF
        if i >= n or not _unsigned_ok(vals, kinds, i, 16):
            return -1
        n_ch = vals[i]
        if n_ch > MAX_FAST_CHANNELS:
            return -1
        out[o] = n_ch
        o += 1
        i += 1
        for _ in range(n_ch):
            if i + 6 > n or ends[i] - starts[i] != 5:
                return -1
            for k in (1, 2):
                if kinds[i + k] != KIND_HEX or ends[i + k] - starts[i + k] != 8:
                    return -1
            ok, start = _signed32(vals, kinds, i + 3)
            if not (ok and _unsigned_ok(vals, kinds, i + 4, 16) and _unsigned_ok(vals, kinds, i + 5, 16)):
                return -1
            count = vals[i + 5]
            first = i + 6
            if first + count > n:
                return -1
            for k in range(first, first + count):
                if kinds[k] == KIND_OTHER or vals[k] < 0 or vals[k] > max_value:
                    return -1
            out[o] = i
            out[o + 1] = vals[i + 1]
            out[o + 2] = vals[i + 2]
            out[o + 3] = start
            out[o + 4] = vals[i + 4]
            out[o + 5] = count
            out[o + 6] = first
            o += 7
            i = first + count
    # Position block.
    if i >= n or not _unsigned_ok(vals, kinds, i, 16):
        return -1
    out[o] = vals[i]
    o += 1
    i += 1
    if vals[i - 1]:
        if i + 8 > n:
            return -1
        for k in range(6):
            if kinds[i + k] != KIND_HEX or ends[i + k] - starts[i + k] != 8:
                return -1
            out[o] = vals[i + k]
            o += 1
        if not (_unsigned_ok(vals, kinds, i + 6, 8) and _unsigned_ok(vals, kinds, i + 7, 8)):
            return -1
        out[o] = vals[i + 6]
        out[o + 1] = vals[i + 7]
        o += 2
        i += 8
    # Device name and comment: strings, left to the general path.
    for _ in range(2):
        if i >= n or kinds[i] == KIND_OTHER or vals[i] != 0:
            return -1
        i += 1
    # Time block.
    if i >= n or not _unsigned_ok(vals, kinds, i, 16):
        return -1
    out[o] = vals[i]
    o += 1
    i += 1
    if vals[i - 1]:
        if i + 7 > n:
            return -1
        for k in range(7):
            if not _unsigned_ok(vals, kinds, i + k, _TIME_WIDTHS[k]):
                return -1
            out[o] = vals[i + k]
            o += 1
        i += 7
    # Event block.
    if i >= n or not _unsigned_ok(vals, kinds, i, 16):
        return -1
    out[o] = vals[i]
    o += 1
    i += 1
    if vals[i - 1]:
        if i + 4 > n or ends[i] - starts[i] != 4:
            return -1
        ok, angle = _signed32(vals, kinds, i + 3)
        if not (ok and _unsigned_ok(vals, kinds, i + 1, 32) and _unsigned_ok(vals, kinds, i + 2, 32)):
            return -1
        out[o] = i
        out[o + 1] = vals[i + 1]
        out[o + 2] = vals[i + 2]
        out[o + 3] = angle
        o += 4
        i += 4
    if i != n:
        return -1
    return o
