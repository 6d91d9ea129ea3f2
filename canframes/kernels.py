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
def unpack_into(data, layout, out):
    """int64 raw value of every signal into out (n_signals,), sign-extended where the layout says so."""
    for i in range(layout.shape[0]):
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


@numba.njit(cache=True)
def unpack(data, layout):
    """int64 raw value of every signal (sign-extended where the layout says so)."""
    out = np.empty(layout.shape[0], np.int64)
    unpack_into(data, layout, out)
    return out


@numba.njit(cache=True)
def encode_sealed_into(out, header, values, qtab, layout, data_id):
    """`encode_sealed` into the preallocated frame `out` (uint8, the frame length; overwritten):
    returns the number saturated, or -1 - index at a NaN (out then partial). Allocation free."""
    out[:] = 0
    h = header.shape[0]
    for i in range(h):
        _put(out, layout[i, L_START], layout[i, L_LENGTH], header[i])
    n_sat = 0
    for k in range(values.shape[0]):
        r = np.rint((values[k] - qtab[k, Q_OFFSET]) / qtab[k, Q_SCALE])
        if r != r:
            return -1 - k
        if r > qtab[k, Q_RAW_MAX]:
            r = qtab[k, Q_RAW_MAX]
            n_sat += 1
        elif r < qtab[k, Q_RAW_MIN]:
            r = qtab[k, Q_RAW_MIN]
            n_sat += 1
        _put(out, layout[h + k, L_START], layout[h + k, L_LENGTH], np.int64(r))
    crc = p05_crc(out, out.shape[0], 0, data_id)
    out[0] = crc & 0xFF
    out[1] = crc >> 8
    return n_sat


@numba.njit(cache=True)
def encode_sealed(header, values, qtab, layout, nbytes, data_id):
    """Frame whose first len(header) signals take the given raws and the rest the scaled
    `values` (rounded half to even, saturated to [raw_min, raw_max]), sealed with the P05 CRC.
    Returns (frame uint8, number saturated), or (partial frame, -1 - index) at a NaN."""
    out = np.zeros(nbytes, np.uint8)
    n_sat = encode_sealed_into(out, header, values, qtab, layout, data_id)
    return out, n_sat


@numba.njit(cache=True)
def decode_scaled_into(data, layout, n_header, qtab, raws, vals):
    """`decode_scaled` into preallocated raws (n_signals,) int64 (the header raws first) and
    vals (m,) float64. Allocation free."""
    unpack_into(data, layout, raws)
    for k in range(qtab.shape[0]):
        vals[k] = np.float64(raws[n_header + k]) * qtab[k, Q_SCALE] + qtab[k, Q_OFFSET]


@numba.njit(cache=True)
def decode_scaled(data, layout, n_header, qtab):
    """(header raws int64, scaled values float64 = raw * scale + offset), the same float
    operations cantools performs, so the results are bit-identical to its decode."""
    raws = np.empty(layout.shape[0], np.int64)
    vals = np.empty(qtab.shape[0], np.float64)
    decode_scaled_into(data, layout, n_header, qtab, raws, vals)
    return raws[:n_header], vals


# ------------------------------------------------------------------ E2E Profile 5 receiver
# The one classification of a received frame (canframes.e2e.E2EReceiver is its Python face; the
# HIL ECU's fused per-frame call runs it inline). A receiver's state is an int64 array of
# E2E_STATE_LEN: the reference counter (-1: none yet), the frames lost before OK_SOME_LOST
# frames, then one count per status. Its configuration: int64 [frame_id, length, data_id,
# max_delta_counter].

E2E_OK, E2E_OK_SOME_LOST, E2E_REPEATED, E2E_JUMPED, E2E_BAD_CRC, E2E_WRONG_LENGTH, E2E_WRONG_ID = range(7)
E2E_N_STATUS = 7
E2E_LAST, E2E_LOST, E2E_COUNTS = 0, 1, 2
E2E_STATE_LEN = E2E_COUNTS + E2E_N_STATUS
E2E_CFG_ID, E2E_CFG_LENGTH, E2E_CFG_DATA_ID, E2E_CFG_MAX_DELTA = 0, 1, 2, 3


@numba.njit(cache=True)
def e2e_classify(state, cfg, arbitration_id, data):
    """The status of one frame: checks in the order ID, length, CRC, counter, the first failure
    classifies. Updates the reference counter (first valid frame: OK; JUMPED resynchronises;
    REPEATED and corrupt frames leave it) and the lost count; not the status counts."""
    if arbitration_id != cfg[E2E_CFG_ID]:
        return E2E_WRONG_ID
    if len(data) != cfg[E2E_CFG_LENGTH]:
        return E2E_WRONG_LENGTH
    if p05_crc(data, cfg[E2E_CFG_LENGTH], 0, cfg[E2E_CFG_DATA_ID]) != (np.int64(data[0]) | (np.int64(data[1]) << 8)):
        return E2E_BAD_CRC
    return e2e_counter(state, cfg[E2E_CFG_MAX_DELTA], np.int64(data[2]))


@numba.njit(cache=True)
def e2e_counter(state, max_delta, counter):
    """The alive-counter rule of a frame that passed ID, length and CRC (also the offline fault
    model's, closedloop.frame_faults.CounterReceiver): the first frame is OK; the same counter is
    REPEATED (reference kept); a step of 1 is OK, of 2..max_delta OK_SOME_LOST (the gap counted
    in lost), more JUMPED (the reference resynchronises)."""
    last = state[E2E_LAST]
    if last < 0:
        state[E2E_LAST] = counter
        return E2E_OK
    delta = (counter - last) & 0xFF
    if delta == 0:
        return E2E_REPEATED
    state[E2E_LAST] = counter
    if delta == 1:
        return E2E_OK
    if delta <= max_delta:
        state[E2E_LOST] += delta - 1
        return E2E_OK_SOME_LOST
    return E2E_JUMPED


@numba.njit(cache=True)
def e2e_check(state, cfg, arbitration_id, data):
    """e2e_classify, the status counted in state. Returns the status (E2E_OK .. E2E_WRONG_ID)."""
    status = e2e_classify(state, cfg, arbitration_id, data)
    state[E2E_COUNTS + status] += 1
    return status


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
