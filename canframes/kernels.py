"""numba kernels of the frame layer: CRCs, bit packing, scaling. All in one module on purpose:
numba's on-disk cache only notices edits to the file a function lives in, so kernels that call
each other (or read each other's tables) must share a file to never run stale machine code.

A message layout is an int64 table (n_signals, 3): start bit (Intel/little-endian numbering),
length in bits, 1 if the raw value is two's complement. A scaled block's table is float64
(m, 4): scale, offset, raw_min, raw_max.
"""

from __future__ import annotations

import numba
import numpy as np

CRC8_SAE_J1850_POLY = 0x1D
CRC16_CCITT_POLY = 0x1021

L_START, L_LENGTH, L_SIGNED = 0, 1, 2
Q_SCALE, Q_OFFSET, Q_RAW_MIN, Q_RAW_MAX = 0, 1, 2, 3


def msb_first_table(poly: int, width_bits: int) -> np.ndarray:
    """Byte-wise lookup table of a non-reflected CRC: the register after shifting one byte in."""
    top = 1 << (width_bits - 1)
    mask = (1 << width_bits) - 1
    table = np.empty(256, dtype=np.int64)
    for byte in range(256):
        reg = byte << (width_bits - 8)
        for _ in range(8):
            reg = ((reg << 1) ^ poly) if reg & top else (reg << 1)
        table[byte] = reg & mask
    return table


CRC8_TABLE = msb_first_table(CRC8_SAE_J1850_POLY, 8)
CRC16_TABLE = msb_first_table(CRC16_CCITT_POLY, 16)


@numba.njit(cache=True)
def crc8_update(data, start, stop, reg):
    for i in range(start, stop):
        reg = CRC8_TABLE[(reg ^ data[i]) & 0xFF]
    return reg


@numba.njit(cache=True)
def crc16_update(data, start, stop, reg):
    for i in range(start, stop):
        reg = ((reg << 8) & 0xFFFF) ^ CRC16_TABLE[((reg >> 8) ^ data[i]) & 0xFF]
    return reg


@numba.njit(cache=True)
def p05_crc(data, length, offset, data_id):
    """AUTOSAR E2E Profile 5 CRC: CRC-16/CCITT-FALSE over data[:length] minus the 2-byte CRC
    field at `offset`, then the Data ID low byte, high byte."""
    reg = crc16_update(data, 0, offset, 0xFFFF)
    reg = crc16_update(data, offset + 2, length, reg)
    reg = ((reg << 8) & 0xFFFF) ^ CRC16_TABLE[((reg >> 8) ^ data_id) & 0xFF]
    reg = ((reg << 8) & 0xFFFF) ^ CRC16_TABLE[((reg >> 8) ^ (data_id >> 8)) & 0xFF]
    return reg


@numba.njit(cache=True)
def _put(out, start, length, raw):
    v = raw & ((np.int64(1) << length) - 1)
    byte = start >> 3
    sh = start & 7
    v <<= sh  # at most 32 + 7 bits: no overflow of int64
    for j in range((length + sh + 7) >> 3):
        out[byte + j] |= (v >> (8 * j)) & 0xFF


@numba.njit(cache=True)
def pack(raws, layout, nbytes):
    """uint8 frame with every signal's raw integer at its bits (the CRC field as given)."""
    out = np.zeros(nbytes, np.uint8)
    for i in range(layout.shape[0]):
        _put(out, layout[i, L_START], layout[i, L_LENGTH], raws[i])
    return out


@numba.njit(cache=True)
def unpack(data, layout):
    """int64 raw value of every signal (sign-extended where the layout says so)."""
    n = layout.shape[0]
    out = np.empty(n, np.int64)
    for i in range(n):
        start = layout[i, L_START]
        length = layout[i, L_LENGTH]
        byte = start >> 3
        sh = start & 7
        v = np.int64(0)
        for j in range((length + sh + 7) >> 3):
            v |= np.int64(data[byte + j]) << (8 * j)
        v = (v >> sh) & ((np.int64(1) << length) - 1)
        if layout[i, L_SIGNED] and (v >> (length - 1)) & 1:
            v -= np.int64(1) << length
        out[i] = v
    return out


@numba.njit(cache=True)
def encode_sealed(header, values, qtab, layout, nbytes, data_id):
    """Frame whose first len(header) signals take the given raws and the rest the scaled
    `values` (rounded half to even, saturated to [raw_min, raw_max]), sealed with the P05 CRC.
    Returns (frame uint8, number saturated), or (partial frame, -1 - index) at a NaN."""
    out = np.zeros(nbytes, np.uint8)
    h = header.shape[0]
    for i in range(h):
        _put(out, layout[i, L_START], layout[i, L_LENGTH], header[i])
    n_sat = 0
    for k in range(values.shape[0]):
        r = np.rint((values[k] - qtab[k, Q_OFFSET]) / qtab[k, Q_SCALE])
        if r != r:
            return out, -1 - k
        if r > qtab[k, Q_RAW_MAX]:
            r = qtab[k, Q_RAW_MAX]
            n_sat += 1
        elif r < qtab[k, Q_RAW_MIN]:
            r = qtab[k, Q_RAW_MIN]
            n_sat += 1
        _put(out, layout[h + k, L_START], layout[h + k, L_LENGTH], np.int64(r))
    crc = p05_crc(out, nbytes, 0, data_id)
    out[0] = crc & 0xFF
    out[1] = crc >> 8
    return out, n_sat


@numba.njit(cache=True)
def decode_scaled(data, layout, n_header, qtab):
    """(header raws int64, scaled values float64 = raw * scale + offset), the same float
    operations cantools performs, so the results are bit-identical to its decode."""
    raws = unpack(data, layout)
    m = qtab.shape[0]
    vals = np.empty(m, np.float64)
    for k in range(m):
        vals[k] = np.float64(raws[n_header + k]) * qtab[k, Q_SCALE] + qtab[k, Q_OFFSET]
    return raws[:n_header], vals


@numba.njit(cache=True)
def quantize_into(values, scale, offset, raw_min, raw_max, out):
    """decode(encode(values)) element-wise on 1-D arrays, without a frame. Returns the number of
    saturated elements, or -1 at a NaN (that element of `out` is NaN, the rest unspecified)."""
    n_sat = 0
    for i in range(values.shape[0]):
        r = np.rint((values[i] - offset[i]) / scale[i])
        if r != r:
            out[i] = np.nan
            return -1
        if r > raw_max[i]:
            r = raw_max[i]
            n_sat += 1
        elif r < raw_min[i]:
            r = raw_min[i]
            n_sat += 1
        out[i] = r * scale[i] + offset[i]
    return n_sat
