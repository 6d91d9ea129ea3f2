"""Bus-load arithmetic against frame lengths counted by hand from the ISO 11898-1 layouts."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from canframes.busload import (
    DATA_BPS,
    NOMINAL_BPS,
    classic_frame_bits,
    classic_schedule,
    fd_frame_bits,
    fd_frame_time_s,
    fd_schedule,
    markdown_table,
    path_time_s,
    peak_load,
    total_load,
)
from afsmc_common import ConfigError

DOC = Path(__file__).resolve().parents[1] / "docs" / "can.md"


@pytest.mark.parametrize(
    "n_bytes, extended, bits",
    [
        # 8 bytes, base: 47 + 64 = 111 fixed bits; SOF..CRC is 34 + 64 = 98 stuffable bits,
        # worst case a stuff bit after bits 5, 9, ..., 97: 24. 111 + 24 = 135.
        (8, False, 135),
        # 0 bytes, base: 47 fixed; 34 stuffable -> stuff after 5, 9, ..., 33: 8. 55.
        (0, False, 55),
        # 8 bytes, extended: 67 + 64 = 131 fixed; 54 + 64 = 118 stuffable -> 29. 160.
        (8, True, 160),
    ],
)
def test_classic_frame_bits_by_hand(n_bytes, extended, bits):
    assert classic_frame_bits(n_bytes, extended=extended) == bits


@pytest.mark.parametrize(
    "n_bytes, nominal, data",
    [
        # Nominal rate: SOF..BRS 17 + stuff after bits 5, 9, 13 (3) + CRC delimiter 1 + ACK 2 +
        # EOF 7 + IFS 3 = 33, for every length.
        # 64 bytes: stuffable SOF..data 17 + 5 + 512 = 534 -> (534 - 1) // 4 = 133 stuff bits,
        # 130 of them in the data phase. Data phase: ESI+DLC 5 + 512 + 130 + stuff count 4 +
        # CRC-21 21 + fixed stuff 7 = 679.
        (64, 33, 679),
        # 16 bytes: 150 stuffable -> 37, 34 in the data phase; 5 + 128 + 34 + 4 + CRC-17 17 + 6 = 194.
        (16, 33, 194),
        # 12 bytes: 118 stuffable -> 29, 26 in data; 5 + 96 + 26 + 4 + 17 + 6 = 154.
        (12, 33, 154),
        # 0 bytes: 22 stuffable -> 5, 2 in data; 5 + 0 + 2 + 4 + 17 + 6 = 34.
        (0, 33, 34),
    ],
)
def test_fd_frame_bits_by_hand(n_bytes, nominal, data):
    assert fd_frame_bits(n_bytes) == (nominal, data)


def test_fd_frame_time_of_the_sensor_frame():
    # 33 bits at 500 kbit/s + 679 bits at 2 Mbit/s = 66 us + 339.5 us.
    assert fd_frame_time_s(64, nominal_bps=500_000, data_bps=2_000_000) == pytest.approx(405.5e-6, abs=1e-12)


def test_bit_counts_grow_with_payload():
    lengths = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
    data_bits = [fd_frame_bits(n)[1] for n in lengths]
    assert data_bits == sorted(data_bits) and len(set(data_bits)) == len(data_bits)
    assert fd_frame_bits(20)[1] - fd_frame_bits(16)[1] > 32  # the CRC grows from 17 to 21 bits


def test_the_1khz_schedule_fits_on_can_fd_with_margin():
    rows = fd_schedule(NOMINAL_BPS, DATA_BPS)
    # Sensor 405.5 us + actuator sensors 245.5 us + command 163 us each 1 ms; diag 405.5 us each
    # 10 ms: 85.455 %.
    assert total_load(rows) == pytest.approx(0.85455, abs=1e-9)
    assert 1.0 - total_load(rows) > 0.14
    # The paper's controllers' sessions (no actuator frame): as before it, 60.905 %, and the
    # millisecond that also carries Diag 974 us of 1000.
    paper = fd_schedule(NOMINAL_BPS, DATA_BPS, without=("AFSMC_ActSensor",))
    assert total_load(paper) == pytest.approx(0.60905, abs=1e-9)
    assert peak_load(paper) == pytest.approx(0.974, abs=1e-9) and peak_load(paper) < 1.0


def test_the_actuator_frame_by_hand():
    # 32 bytes: stuffable 17 + 5 + 256 = 278 -> (278 - 1) // 4 = 69 stuff bits, 66 in the data
    # phase; 5 + 256 + 66 + 4 + CRC-21 21 + 7 = 359 data bits: 66 us + 179.5 us.
    assert fd_frame_bits(32) == (33, 359)
    assert fd_frame_time_s(32, nominal_bps=500_000, data_bps=2_000_000) == pytest.approx(245.5e-6, abs=1e-12)


def test_what_the_actuator_frame_costs_at_2_and_5_mbits():
    """At the DBC's 2 Mbit/s a force-family sample's frames take 814 us of each millisecond: the
    64-byte Diag (405.5 us) fits in no millisecond without delaying the next sensor frame (the
    busiest millisecond is 1219.5 us), and the round trip on the wire alone exceeds the real-time
    default deadline of 800 us. A 5 Mbit/s data phase carries all of it (docs/can.md)."""
    rows = fd_schedule(NOMINAL_BPS, DATA_BPS)
    assert path_time_s() == pytest.approx(814e-6, abs=1e-12) and path_time_s() > 800e-6
    assert path_time_s(("AFSMC_Sensor", "AFSMC_Command")) == pytest.approx(568.5e-6, abs=1e-12)
    assert peak_load(rows) == pytest.approx(1.2195, abs=1e-9) and peak_load(rows) > 1.0
    assert 1e-3 - path_time_s() < fd_frame_time_s(64)  # no gap for Diag
    fast = fd_schedule(NOMINAL_BPS, 5_000_000)
    # 33 bits at 500 kbit/s (66 us) + data bits at 5 Mbit/s: 679 -> 135.8, 359 -> 71.8, 194 -> 38.8 us
    assert path_time_s(data_bps=5_000_000) == pytest.approx((3 * 66 + (679 + 359 + 194) / 5) * 1e-6, abs=1e-12)
    assert peak_load(fast) == pytest.approx((3 * 66 + (679 + 359 + 194) / 5 + 66 + 679 / 5) / 1000, abs=1e-9)
    assert peak_load(fast) < 0.65 and path_time_s(data_bps=5_000_000) < 0.45e-3


def test_classic_can_at_500k_does_not_fit():
    rows = classic_schedule(500_000)
    # Even without per-frame E2E headers: 8 + 4 + 2 frames of 135 bits each 1 ms, 8 each 10 ms.
    assert total_load(rows) == pytest.approx((14 * 135 + 0.8 * 135) / 500, abs=1e-9)
    assert total_load(rows) > 2.5
    assert total_load(classic_schedule(1_000_000)) > 1.0  # not at the classical maximum either


def test_invalid_lengths_and_rates_raise():
    with pytest.raises(ConfigError, match="CAN FD payload"):
        fd_frame_bits(13)
    with pytest.raises(ConfigError, match="classical CAN payload"):
        classic_frame_bits(9)
    with pytest.raises(ConfigError, match="data_bps"):
        fd_frame_time_s(8, data_bps=0)


def test_docs_show_the_current_tables():
    text = DOC.read_text()
    for table in (markdown_table(fd_schedule()), markdown_table(classic_schedule()),
                  markdown_table(fd_schedule(without=("AFSMC_ActSensor",))),
                  markdown_table(fd_schedule(data_bps=5_000_000))):
        assert table in text
    assert re.search(r"85\.45 %", text) and re.search(r"60\.9\d? %", text)
