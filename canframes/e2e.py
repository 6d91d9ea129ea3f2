"""End-to-end protection of the HIL's CAN frames (AUTOSAR E2E Profile 5, plus Profile 1 helpers).

Why Profile 5 and not Profile 1: our sensor and diagnostic frames are 64-byte CAN FD frames. A
CRC-8 (Profile 1's SAE J1850 polynomial 0x1D) keeps Hamming distance 4 only up to 119 data bits and
falls to HD 2 past 247 bits, so over 512 bits it no longer guarantees detection of every 2-bit
error. CRC-16/CCITT-FALSE (polynomial 0x1021) keeps HD 4 up to 32751 bits. Profile 1's 4-bit
counter (0..14) also wraps every 15 ms at 1 kHz, so a burst of 15 lost frames is invisible;
Profile 5's 8-bit counter wraps every 256 ms.

Profile 5 layout (offset 0, as every afsmc frame uses it): bytes 0-1 the CRC, little-endian;
byte 2 the alive counter 0..255. The CRC runs over the bytes after the CRC field up to the frame
length, then over the 16-bit Data ID, low byte first; start value 0xFFFF, no final XOR.

The CRCs are table driven and compiled with numba (`kernels.py`): a pure-Python table CRC-16
over 64 bytes costs about 6 us, the compiled loop about 0.6 us including the dispatch.
"""

from __future__ import annotations

import enum
from collections.abc import MutableMapping

import numpy as np

from afsmc_common import ConfigError

from . import kernels as _k

#: The receive-side failsafe rule of both nodes (hil.nodes) and of the offline frame-fault model
#: (closedloop.frame_faults): consecutive cycles without a valid frame (the plant: command; the
#: ECU: sensor) before the node goes to failsafe, and consecutive valid frames in failsafe before
#: it trusts the stream again (the roles of AUTOSAR E2E's MaxErrorStateValid / MinOkStateInit).
FAILSAFE_AFTER_MISSES = 3
RECOVER_AFTER_VALID = 5

# ----------------------------------------------------------------------------------------- CRCs

CRC8_SAE_J1850_POLY = _k.CRC8_SAE_J1850_POLY
CRC16_CCITT_POLY = _k.CRC16_CCITT_POLY


def _as_buffer(data) -> bytes:
    # One argument type means one numba specialisation to compile (bytearray would be another);
    # the copy of at most 64 bytes costs ~0.1 us.
    return data if type(data) is bytes else bytes(data)


def crc8_sae_j1850(data, init: int = 0xFF, xorout: int = 0xFF) -> int:
    """CRC-8/SAE-J1850 (poly 0x1D, MSB first). The defaults are the catalogue parameters
    (check value 0x4B on b"123456789"); Profile 1 uses init 0, xorout 0."""
    buf = _as_buffer(data)
    return int(_k.crc8_update(buf, 0, len(buf), init & 0xFF)) ^ (xorout & 0xFF)


def crc16_ccitt_false(data, init: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final XOR; check 0x29B1).
    Pass a previous result as `init` to continue a CRC over a further chunk."""
    buf = _as_buffer(data)
    return int(_k.crc16_update(buf, 0, len(buf), init & 0xFFFF))


# ------------------------------------------------------------------------------- Profile 1 (P01)


def p01_crc(data, data_id: int, length: int | None = None) -> int:
    """Profile 1 CRC, Data ID mode BOTH: CRC-8/SAE-J1850 with init 0 and no final XOR over the
    Data ID low byte, high byte, then data[1:length] (byte 0 holds the CRC). `length` counts the
    whole protected frame including the CRC byte, as autosar-e2e's `length` does."""
    buf = _as_buffer(data)
    n = len(buf) if length is None else length
    reg = _k.crc8_update(bytes((data_id & 0xFF, (data_id >> 8) & 0xFF)), 0, 2, 0)
    return int(_k.crc8_update(buf, 1, n, reg))


def p01_protect(buf: bytearray, data_id: int, counter: int, length: int | None = None) -> None:
    """Write the Profile 1 counter (low nibble of byte 1, 0..14) and CRC (byte 0) in place."""
    if not 0 <= counter <= 14:
        raise ConfigError(f"Profile 1 counter must be in 0..14, got {counter}")
    buf[1] = (buf[1] & 0xF0) | counter
    buf[0] = p01_crc(buf, data_id, length)


# ------------------------------------------------------------------------------- Profile 5 (P05)


def p05_crc(data, data_id: int, length: int | None = None, offset: int = 0) -> int:
    """Profile 5 CRC of `data[:length]` with the 2-byte CRC field at byte `offset` skipped."""
    buf = _as_buffer(data)
    n = len(buf) if length is None else length
    return int(_k.p05_crc(buf, n, offset, data_id & 0xFFFF))


def p05_protect(buf: bytearray, data_id: int, counter: int, offset: int = 0) -> None:
    """Write the alive counter (mod 256) at byte offset+2 and the CRC at bytes offset..offset+1."""
    buf[offset + 2] = counter & 0xFF
    crc = p05_crc(buf, data_id, len(buf), offset)
    buf[offset] = crc & 0xFF
    buf[offset + 1] = crc >> 8


def p05_seal(body: bytes, data_id: int) -> bytes:
    """`body` with its CRC field (bytes 0-1, any content) replaced by the Profile 5 CRC; the
    counter must already be in byte 2. The encoders' hot path: one CRC and one concatenation."""
    crc = int(_k.p05_crc(body, len(body), 0, data_id & 0xFFFF))
    return bytes((crc & 0xFF, crc >> 8)) + body[2:]


def p05_check(data, data_id: int) -> bool:
    """True when the stored CRC matches the recomputed one (the counter is not judged here)."""
    buf = _as_buffer(data)
    if len(buf) < 3:
        return False
    return p05_crc(buf, data_id) == (buf[0] | (buf[1] << 8))


# ------------------------------------------------------------------------------------- receiver


class E2EStatus(enum.IntEnum):
    """How a receiver classified one frame. Only OK and OK_SOME_LOST frames are usable."""

    OK = 0  # counter advanced by exactly 1 (or the first frame after reset)
    OK_SOME_LOST = 1  # counter advanced by 2..max_delta_counter: valid data, frames lost before it
    REPEATED = 2  # same counter as the last accepted frame
    JUMPED = 3  # counter advanced by more than max_delta_counter (the receiver resynchronises)
    BAD_CRC = 4
    WRONG_LENGTH = 5
    WRONG_ID = 6

    @property
    def usable(self) -> bool:
        return self <= E2EStatus.OK_SOME_LOST


if [int(s) for s in E2EStatus] != [_k.E2E_OK, _k.E2E_OK_SOME_LOST, _k.E2E_REPEATED, _k.E2E_JUMPED, _k.E2E_BAD_CRC,
                                   _k.E2E_WRONG_LENGTH, _k.E2E_WRONG_ID]:
    raise RuntimeError("E2EStatus differs from the kernel's status codes (canframes/kernels.py)")


class _StatusCounts(MutableMapping):
    """E2EReceiver.counts: a dict-like view {E2EStatus: count} of the receiver's state array."""

    __slots__ = ("_state",)

    def __init__(self, state) -> None:
        self._state = state

    def __getitem__(self, status) -> int:
        return int(self._state[_k.E2E_COUNTS + E2EStatus(status)])

    def __setitem__(self, status, n) -> None:
        self._state[_k.E2E_COUNTS + E2EStatus(status)] = n

    def __delitem__(self, status) -> None:
        raise TypeError("an E2EReceiver counts every status")

    def __iter__(self):
        return iter(E2EStatus)

    def __len__(self) -> int:
        return len(E2EStatus)

    def __repr__(self) -> str:
        return repr(dict(self))


_STATUS_OF = tuple(E2EStatus)


class E2EReceiver:
    """Receiver-side Profile 5 check for one frame (ID, length, Data ID) with counters.

    The checks run in the order ID, length, CRC, counter; the first failure classifies the frame.
    The first valid frame after construction or `reset()` is OK (there is no previous counter). A
    JUMPED frame is rejected but its counter becomes the reference, so the stream recovers on the
    next frame, as in AUTOSAR's Profile 5 check; REPEATED and corrupt frames leave the reference
    unchanged.

    The classification is the compiled `kernels.e2e_check`, and everything the receiver knows
    lives in `state` (int64, kernels.E2E_STATE_LEN: reference counter, lost, per-status counts)
    with its configuration in `config` (int64 [frame_id, length, data_id, max_delta_counter]):
    a compiled caller (the HIL ECU's per-frame call, hil/nodes/ecu_fast.py) runs the same kernel
    on the same arrays, and `counts`, `lost`, `last_counter` read them.
    """

    def __init__(self, frame_id: int, length: int, data_id: int, max_delta_counter: int = 1) -> None:
        if not isinstance(max_delta_counter, int) or not 1 <= max_delta_counter <= 254:
            raise ConfigError(f"max_delta_counter must be an integer in 1..254, got {max_delta_counter!r}")
        if not 3 <= length <= 64:
            raise ConfigError(f"E2E frame length must be in 3..64 bytes, got {length!r}")
        if not 0 <= data_id <= 0xFFFF:
            raise ConfigError(f"E2E data_id must be in 0..65535, got {data_id!r}")
        self.frame_id = frame_id
        self.length = length
        self.data_id = data_id
        self.max_delta_counter = max_delta_counter
        self.config = np.array([frame_id, length, data_id, max_delta_counter], dtype=np.int64)
        self.config.setflags(write=False)
        self.state = np.zeros(_k.E2E_STATE_LEN, dtype=np.int64)
        self.state[_k.E2E_LAST] = -1
        self.counts = _StatusCounts(self.state)

    @property
    def lost(self) -> int:
        """Frames missing before OK_SOME_LOST frames (the sum of the gaps)."""
        return int(self.state[_k.E2E_LOST])

    @lost.setter
    def lost(self, n: int) -> None:
        self.state[_k.E2E_LOST] = n

    @property
    def last_counter(self) -> int | None:
        last = int(self.state[_k.E2E_LAST])
        return None if last < 0 else last

    @last_counter.setter
    def last_counter(self, counter: int | None) -> None:
        self.state[_k.E2E_LAST] = -1 if counter is None else counter & 0xFF

    def reset(self) -> None:
        """Forget the reference counter (a new session); the counts are kept."""
        self.state[_k.E2E_LAST] = -1

    def check(self, arbitration_id: int, data) -> E2EStatus:
        return _STATUS_OF[_k.e2e_check(self.state, self.config, int(arbitration_id), _as_buffer(data))]

    def accept(self, arbitration_id: int, data) -> bytes | None:
        """The frame's bytes when usable, else None (the rejection is counted)."""
        if self.check(arbitration_id, data).usable:
            return bytes(data)
        return None

    @property
    def rejected(self) -> int:
        return sum(n for s, n in self.counts.items() if not s.usable)


class FailsafeMonitor:
    """Per-cycle validity of the incoming stream -> failsafe state.

    `update(valid)` once per cycle: FAILSAFE_AFTER_MISSES consecutive invalid cycles enter failsafe
    (in that very cycle); in failsafe RECOVER_AFTER_VALID consecutive valid cycles leave it (in the
    cycle of the last one). Returns the state for this cycle.
    """

    def __init__(self, n_fail: int = FAILSAFE_AFTER_MISSES, n_recover: int = RECOVER_AFTER_VALID):
        self.n_fail = n_fail
        self.n_recover = n_recover
        self.reset()

    def reset(self) -> None:
        self.active = False
        self.misses = 0  # consecutive invalid cycles
        self.valid_run = 0  # consecutive valid cycles while in failsafe
        self.entries = 0
        self.exits = 0
        self.invalid_cycles = 0
        self.failsafe_cycles = 0
        self.entered_at: list[int] = []  # cycle numbers (0-based calls to update)
        self._cycle = 0

    def update(self, valid: bool) -> bool:
        if valid:
            self.misses = 0
            if self.active:
                self.valid_run += 1
                if self.valid_run >= self.n_recover:
                    self.active = False
                    self.exits += 1
        else:
            self.invalid_cycles += 1
            self.valid_run = 0
            self.misses += 1
            if not self.active and self.misses >= self.n_fail:
                self.active = True
                self.entries += 1
                self.entered_at.append(self._cycle)
        self.failsafe_cycles += self.active
        self._cycle += 1
        return self.active

    def report(self) -> dict:
        return {"entries": self.entries, "exits": self.exits, "invalid_cycles": self.invalid_cycles,
                "failsafe_cycles": self.failsafe_cycles, "entered_at_cycle": list(self.entered_at)}
