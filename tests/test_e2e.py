"""E2E protection: our CRCs and profiles against published check values, crccheck and autosar-e2e."""

from __future__ import annotations

import pytest
from crccheck.crc import Crc8SaeJ1850, Crc16CcittFalse
from e2e.crc import calculate_crc16
from e2e.p01 import E2E_P01_DATAID_BOTH, e2e_p01_protect
from e2e.p05 import e2e_p05_check, e2e_p05_protect
from hypothesis import given, settings
from hypothesis import strategies as st

# The first call of each numba kernel compiles it (or loads it from the cache); that one-off
# cost must not count against hypothesis' per-example deadline.
relaxed = settings(deadline=None)

from canframes.e2e import (
    E2EReceiver,
    E2EStatus,
    crc8_sae_j1850,
    crc16_ccitt_false,
    p01_crc,
    p01_protect,
    p05_check,
    p05_crc,
    p05_protect,
)
from afsmc_common import ConfigError

payloads = st.binary(min_size=0, max_size=64)
data_ids = st.integers(0, 0xFFFF)


# ------------------------------------------------------------------------------------ CRC-8


@pytest.mark.parametrize(
    "data, crc",
    [(b"123456789", 0x4B), (bytes.fromhex("00000000"), 0x59), (bytes.fromhex("F20183"), 0x37),
     (bytes.fromhex("FFFFFFFF"), 0x74)],
)
def test_crc8_sae_j1850_published_vectors(data, crc):
    assert crc8_sae_j1850(data) == crc


@relaxed
@given(payloads)
def test_crc8_matches_crccheck(data):
    assert crc8_sae_j1850(data) == Crc8SaeJ1850.calc(data)


# ----------------------------------------------------------------------------------- CRC-16


def test_crc16_ccitt_false_check_value():
    assert crc16_ccitt_false(b"123456789") == 0x29B1


@relaxed
@given(payloads)
def test_crc16_matches_crccheck_and_autosar_library(data):
    assert crc16_ccitt_false(data) == Crc16CcittFalse.calc(data) == calculate_crc16(data)


@relaxed
@given(payloads, payloads)
def test_crc16_continues_over_chunks(a, b):
    assert crc16_ccitt_false(b, init=crc16_ccitt_false(a)) == crc16_ccitt_false(a + b)


def test_crc_accepts_bytearray_and_memoryview():
    assert crc16_ccitt_false(bytearray(b"123456789")) == crc16_ccitt_false(memoryview(b"123456789")) == 0x29B1


# -------------------------------------------------------------------------------- Profile 1


def test_p01_reference_vector():
    # REFERENCES.md: data_id 0x123, 8 zero bytes, mode BOTH -> 0xCC at counter 0, 0x91 at 1.
    # "length 7" there counts the bytes after the CRC byte: autosar-e2e's `length` is the whole
    # frame (8), and with length=7 it gives 0x93, so check both tools agree on that reading.
    for counter, crc in ((0, 0xCC), (1, 0x91)):
        ours = bytearray(8)
        p01_protect(ours, 0x123, counter)
        assert ours[0] == crc and ours[1] == counter
        lib = bytearray(8)
        lib[1] = counter
        e2e_p01_protect(lib, 0x123, data_id_mode=E2E_P01_DATAID_BOTH, length=8, increment_counter=False)
        assert lib == ours
    assert p01_crc(bytes(8), 0x123, length=7) == 0x93


@relaxed
@given(st.binary(min_size=2, max_size=32), data_ids, st.integers(0, 14))
def test_p01_matches_autosar_library(data, data_id, counter):
    ours = bytearray(data)
    p01_protect(ours, data_id, counter)
    lib = bytearray(data)
    lib[1] = (lib[1] & 0xF0) | counter
    e2e_p01_protect(lib, data_id, data_id_mode=E2E_P01_DATAID_BOTH, increment_counter=False)
    assert ours == lib


def test_p01_counter_range():
    with pytest.raises(ConfigError, match="0..14"):
        p01_protect(bytearray(8), 1, 15)


# -------------------------------------------------------------------------------- Profile 5


@relaxed
@given(st.binary(min_size=3, max_size=64), data_ids, st.integers(0, 255))
def test_p05_matches_autosar_library(data, data_id, counter):
    ours = bytearray(data)
    p05_protect(ours, data_id, counter)
    lib = bytearray(data)
    lib[2] = counter
    e2e_p05_protect(lib, data_id, increment_counter=False)
    assert ours == lib
    assert p05_check(ours, data_id) and e2e_p05_check(ours, data_id)


@relaxed
@given(st.binary(min_size=8, max_size=64), data_ids)
def test_p05_crc_with_offset_matches_library(data, data_id):
    lib = bytearray(data)
    e2e_p05_protect(lib, data_id, offset=4, increment_counter=False)
    assert p05_crc(lib, data_id, offset=4) == lib[4] | (lib[5] << 8)


@relaxed
@given(st.binary(min_size=3, max_size=64), data_ids, st.data())
def test_p05_detects_every_single_bit_flip(data, data_id, draw):
    frame = bytearray(data)
    p05_protect(frame, data_id, 7)
    bit = draw.draw(st.integers(0, 8 * len(frame) - 1))
    frame[bit // 8] ^= 1 << (bit % 8)
    assert not p05_check(frame, data_id)
    assert not e2e_p05_check(frame, data_id)


def test_p05_data_id_is_protected():
    frame = bytearray(16)
    p05_protect(frame, 0x0A51, 3)
    assert p05_check(frame, 0x0A51) and not p05_check(frame, 0x0A52)


# --------------------------------------------------------------------------------- receiver

FID, LEN, DID = 0x100, 16, 0x0A51


def frame(counter: int, payload: int = 0) -> bytes:
    buf = bytearray(LEN)
    buf[5] = payload & 0xFF
    p05_protect(buf, DID, counter)
    return bytes(buf)


def test_receiver_accepts_a_consecutive_stream_across_the_wrap():
    rx = E2EReceiver(FID, LEN, DID)
    statuses = [rx.check(FID, frame(c & 0xFF)) for c in range(250, 262)]
    assert statuses == [E2EStatus.OK] * 12
    assert rx.counts[E2EStatus.OK] == 12 and rx.rejected == 0


def test_receiver_classifies_and_never_returns_failed_frames():
    rx = E2EReceiver(FID, LEN, DID, max_delta_counter=3)
    good = frame(10)
    assert rx.accept(FID, good) == good
    assert rx.check(FID, frame(10, payload=1)) is E2EStatus.REPEATED
    corrupt = bytearray(frame(11))
    corrupt[9] ^= 0x40
    assert rx.accept(FID, bytes(corrupt)) is None
    assert rx.check(FID, frame(11)[:-1]) is E2EStatus.WRONG_LENGTH
    assert rx.check(FID + 1, frame(11)) is E2EStatus.WRONG_ID
    assert rx.check(FID, frame(11)) is E2EStatus.OK  # rejects above left the reference at 10
    assert rx.check(FID, frame(14)) is E2EStatus.OK_SOME_LOST  # gap 3 = max_delta_counter
    assert rx.lost == 2
    assert rx.accept(FID, frame(18)) is None  # gap 4 > 3
    assert rx.counts[E2EStatus.JUMPED] == 1
    assert rx.check(FID, frame(19)) is E2EStatus.OK  # resynchronised on the jumped frame
    assert rx.counts[E2EStatus.BAD_CRC] == 1
    assert rx.rejected == 5
    assert sum(rx.counts.values()) == 9


def test_receiver_default_gap_is_strict_and_reset_forgets_reference():
    rx = E2EReceiver(FID, LEN, DID)
    rx.check(FID, frame(0))
    assert rx.check(FID, frame(2)) is E2EStatus.JUMPED
    rx.reset()
    assert rx.check(FID, frame(200)) is E2EStatus.OK


def test_receiver_rejects_frame_protected_with_another_data_id():
    rx = E2EReceiver(FID, LEN, DID)
    buf = bytearray(LEN)
    p05_protect(buf, DID + 1, 0)
    assert rx.check(FID, bytes(buf)) is E2EStatus.BAD_CRC


@pytest.mark.parametrize("bad", [0, 255, 1.5, None])
def test_receiver_max_delta_counter_range(bad):
    with pytest.raises(ConfigError, match="max_delta_counter"):
        E2EReceiver(FID, LEN, DID, max_delta_counter=bad)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.sampled_from(["next", "repeat", "skip", "flip"]), min_size=1, max_size=40))
def test_receiver_against_a_model(ops):
    """Random good, repeated, skipped and corrupted frames. Model: a frame is usable iff its CRC
    is valid (judged by autosar-e2e) and its counter is one past the reference, the counter of
    the last CRC-valid, non-repeated frame (any counter is usable while there is no reference)."""
    rx = E2EReceiver(FID, LEN, DID)
    counter, ref = 0, None
    for op in ops:
        counter = (counter + {"next": 1, "skip": 2}.get(op, 0)) & 0xFF
        data = bytearray(frame(counter))
        if op == "flip":
            data[7] ^= 1
        crc_ok = e2e_p05_check(bytearray(data), DID)
        delta = None if ref is None else (counter - ref) & 0xFF
        usable = crc_ok and (delta is None or delta == 1)
        assert (rx.accept(FID, bytes(data)) is not None) == usable
        if crc_ok and delta != 0:
            ref = counter


class _ReferenceReceiver:
    """A plain-Python Profile 5 receiver written from the rules (independent of the kernel): ID,
    length, CRC (autosar-e2e's check), then the counter against the reference."""

    def __init__(self, max_delta):
        self.max_delta = max_delta
        self.last = None
        self.lost = 0
        self.counts = {s: 0 for s in E2EStatus}

    def check(self, fid, data):
        if fid != FID:
            s = E2EStatus.WRONG_ID
        elif len(data) != LEN:
            s = E2EStatus.WRONG_LENGTH
        elif not e2e_p05_check(bytearray(data), DID):
            s = E2EStatus.BAD_CRC
        elif self.last is None:
            self.last, s = data[2], E2EStatus.OK
        else:
            delta = (data[2] - self.last) % 256
            if delta == 0:
                s = E2EStatus.REPEATED
            else:
                self.last = data[2]
                if delta == 1:
                    s = E2EStatus.OK
                elif delta <= self.max_delta:
                    self.lost += delta - 1
                    s = E2EStatus.OK_SOME_LOST
                else:
                    s = E2EStatus.JUMPED
        self.counts[s] += 1
        return s


_OPS = st.one_of(
    st.tuples(st.just("next"), st.just(1)), st.tuples(st.just("dup"), st.just(0)),
    st.tuples(st.just("jump"), st.integers(2, 255)), st.tuples(st.just("corrupt"), st.integers(0, 8 * LEN - 1)),
    st.tuples(st.just("length"), st.integers(0, 70)), st.tuples(st.just("id"), st.integers(1, 0x7FF)),
    st.tuples(st.just("reset"), st.just(0)))


@settings(max_examples=80, deadline=None)
@given(st.integers(1, 254), st.lists(_OPS, min_size=1, max_size=60))
def test_kernel_receiver_matches_a_python_reference(max_delta, ops):
    """Random streams of good, duplicated, jumped (any gap), bit-flipped, wrong-length and
    wrong-ID frames and resets: the compiled receiver's status of every frame, its counts, lost
    and reference counter equal the plain-Python reference's."""
    rx = E2EReceiver(FID, LEN, DID, max_delta_counter=max_delta)
    ref = _ReferenceReceiver(max_delta)
    counter = 0
    for op, arg in ops:
        fid = FID
        if op == "reset":
            rx.reset()
            ref.last = None
            continue
        counter = (counter + (arg if op in ("next", "jump") else 0)) & 0xFF
        data = bytearray(frame(counter, payload=counter * 7))
        if op == "corrupt":
            data[arg // 8] ^= 1 << (arg % 8)
        elif op == "length":
            data = (data * 5)[:arg] if arg != LEN else data + b"\0"
        elif op == "id":
            fid = FID ^ arg
        assert rx.check(fid, bytes(data)) == ref.check(fid, bytes(data))
        assert rx.last_counter == ref.last and rx.lost == ref.lost
    assert dict(rx.counts) == ref.counts
    assert rx.rejected == sum(n for s, n in ref.counts.items() if s > E2EStatus.OK_SOME_LOST)
