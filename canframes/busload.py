"""Worst-case bus load of the afsmc schedule (ISO 11898-1:2015 frame formats).

Bits are counted for data frames with the worst-case number of stuff bits, including the
3-bit intermission (IFS) that separates back-to-back frames.

Classical CAN, base format (11-bit ID): SOF 1, ID 11, RTR 1, IDE 1, r0 1, DLC 4, data 8N, CRC 15
(34 + 8N bits subject to dynamic stuffing), then CRC delimiter 1, ACK slot 1, ACK delimiter 1,
EOF 7, IFS 3: 47 + 8N bits before stuffing. Extended format adds SRR 1, ID 18, r1 1 (54 + 8N
stuffed bits, 67 + 8N in all). A stuff bit follows every 5 equal bits and belongs to the next
run, so L stuffed bits carry at most floor((L - 1) / 4) stuff bits: 135 bits for 8 bytes (the
textbook 111 + 24), 160 extended.

CAN FD (ISO format, with the stuff-bit count), base format:

- arbitration phase, nominal rate: SOF 1, ID 11, RRS 1, IDE 1, FDF 1, res 1, BRS 1 (17 bits;
  the rate switches at BRS's sample point: counting all of BRS here is conservative); after the
  data phase CRC delimiter 1 (switch back at its sample point: counted here, conservative),
  ACK slot 1, ACK delimiter 1, EOF 7, IFS 3.
- data phase, data rate: ESI 1, DLC 4, data 8N; stuff count 4 (3-bit Gray code + parity); CRC 17
  (N <= 16) or 21 (N > 16); fixed stuff bits in the CRC field: one before the stuff count and
  one after every 4 bits, 6 for CRC-17, 7 for CRC-21.
- dynamic stuffing from SOF to the end of the data field (22 + 8N bits, extended 41 + 8N): at most
  floor((L - 1) / 4), of which those after stuffed bits 5, 9, 13 (base) fall in the arbitration
  phase; the rest, at the data rate. A dynamic stuff bit right after the last data bit is counted
  as well as the fixed one that precedes the stuff count (at most one bit of pessimism).
"""

from __future__ import annotations

import dataclasses
import math

from afsmc_common import ConfigError

from .codec import DATABASE, LAYOUTS

FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
NOMINAL_BPS: int = int(DATABASE.dbc.attributes["Baudrate"].value)
DATA_BPS: int = int(DATABASE.dbc.attributes["BaudrateCANFD"].value)


def _worst_stuff_bits(stuffed_bits: int) -> int:
    return (stuffed_bits - 1) // 4


def classic_frame_bits(n_bytes: int, *, extended: bool = False) -> int:
    """Worst-case bits of a classical CAN data frame, IFS included."""
    if not 0 <= n_bytes <= 8:
        raise ConfigError(f"classical CAN payload must be 0..8 bytes, got {n_bytes!r}")
    stuffed = (54 if extended else 34) + 8 * n_bytes
    return stuffed + _worst_stuff_bits(stuffed) + 13


def fd_frame_bits(n_bytes: int, *, extended: bool = False) -> tuple[int, int]:
    """Worst-case (nominal-rate bits, data-rate bits) of a CAN FD data frame with BRS, IFS included."""
    if n_bytes not in FD_LENGTHS:
        raise ConfigError(f"CAN FD payload must be one of {FD_LENGTHS} bytes, got {n_bytes!r}")
    arbitration = 36 if extended else 17
    stuffed = arbitration + 5 + 8 * n_bytes
    stuff_total = _worst_stuff_bits(stuffed)
    stuff_arbitration = (arbitration - 2) // 4  # stuff bits after stuffed bits 5, 9, ... < arbitration
    crc_bits, fixed_stuff = (17, 6) if n_bytes <= 16 else (21, 7)
    nominal = arbitration + stuff_arbitration + 1 + 2 + 7 + 3
    data = 5 + 8 * n_bytes + (stuff_total - stuff_arbitration) + 4 + crc_bits + fixed_stuff
    return nominal, data


def _check_rate(name: str, bps) -> float:
    if not isinstance(bps, (int, float)) or not 10_000 <= bps <= 16_000_000:
        raise ConfigError(f"{name} must be in 10000..16000000 bit/s, got {bps!r}")
    return float(bps)


def fd_frame_time_s(n_bytes: int, *, nominal_bps: float = NOMINAL_BPS, data_bps: float = DATA_BPS,
                    extended: bool = False) -> float:
    nominal, data = fd_frame_bits(n_bytes, extended=extended)
    return nominal / _check_rate("nominal_bps", nominal_bps) + data / _check_rate("data_bps", data_bps)


def classic_frame_time_s(n_bytes: int, *, bps: float = NOMINAL_BPS, extended: bool = False) -> float:
    return classic_frame_bits(n_bytes, extended=extended) / _check_rate("bps", bps)


@dataclasses.dataclass(frozen=True)
class FrameLoad:
    name: str
    frame_id: int
    payload_bytes: int
    n_frames: int  # bus frames per cycle (1 for CAN FD; ceil(payload / 8) on classical CAN)
    cycle_s: float | None  # None: event-driven, not in the cyclic load
    nominal_bits: int  # per cycle
    data_bits: int
    time_s: float  # bus time per cycle

    @property
    def load(self) -> float:
        return 0.0 if self.cycle_s is None else self.time_s / self.cycle_s


def fd_schedule(nominal_bps: float = NOMINAL_BPS, data_bps: float = DATA_BPS,
                without: tuple[str, ...] = ()) -> list[FrameLoad]:
    """Every DBC message (but those named in `without`) as one CAN FD frame at its GenMsgCycleTime."""
    rows = []
    for lay in sorted(LAYOUTS.values(), key=lambda m: m.frame_id):
        if lay.name in without:
            continue
        nominal, data = fd_frame_bits(lay.length)
        rows.append(FrameLoad(lay.name, lay.frame_id, lay.length, 1, lay.cycle_time_s, nominal, data,
                              fd_frame_time_s(lay.length, nominal_bps=nominal_bps, data_bps=data_bps)))
    return rows


def classic_schedule(bps: float = NOMINAL_BPS) -> list[FrameLoad]:
    """The same payloads over classical CAN, ceil(N / 8) full 8-byte frames per message. This
    leaves out the E2E header each classical frame would need, so it underestimates the load."""
    rows = []
    for lay in sorted(LAYOUTS.values(), key=lambda m: m.frame_id):
        n = math.ceil(lay.length / 8)
        bits = n * classic_frame_bits(8)
        rows.append(FrameLoad(lay.name, lay.frame_id, lay.length, n, lay.cycle_time_s, bits, 0,
                              n * classic_frame_time_s(8, bps=bps)))
    return rows


def total_load(rows: list[FrameLoad]) -> float:
    """Fraction of bus time the cyclic frames occupy (1.0 = 100 %)."""
    return sum(r.load for r in rows)


#: The frames of one control sample, in the order they follow each other on the bus: the plant's
#: sensor frames, then the ECU's answer (frames are not pre-empted: the command waits for them).
SAMPLE_PATH = ("AFSMC_Sensor", "AFSMC_ActSensor", "AFSMC_Command")


def path_time_s(names: tuple[str, ...] = SAMPLE_PATH, nominal_bps: float = NOMINAL_BPS,
                data_bps: float = DATA_BPS) -> float:
    """Bus time of the named frames back to back: the least round trip a sample can have on the
    wire (the ECU's computation comes on top)."""
    return sum(fd_frame_time_s(LAYOUTS[n].length, nominal_bps=nominal_bps, data_bps=data_bps) for n in names)


def peak_load(rows: list[FrameLoad], window_s: float = 1e-3) -> float:
    """Bus-time fraction of the busiest `window_s`: each cyclic frame counted as often as it can
    fall in the window (ceil(window / cycle)), e.g. the millisecond that also carries Diag."""
    busy = sum(math.ceil(window_s / r.cycle_s - 1e-9) * r.time_s for r in rows if r.cycle_s is not None)
    return busy / window_s


def markdown_table(rows: list[FrameLoad]) -> str:
    lines = [
        "| frame | ID | bytes | frames/cycle | cycle | nominal bits | data bits | bus time | load |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        cycle = "event" if r.cycle_s is None else f"{r.cycle_s * 1e3:g} ms"
        lines.append(
            f"| {r.name} | 0x{r.frame_id:03X} | {r.payload_bytes} | {r.n_frames} | {cycle} | {r.nominal_bits} | "
            f"{r.data_bits} | {r.time_s * 1e6:.1f} us | {100 * r.load:.2f} % |"
        )
    lines.append(f"| **total (cyclic)** | | | | | | | | **{100 * total_load(rows):.2f} %** |")
    lines.append(f"| busiest 1 ms | | | | | | | | {100 * peak_load(rows):.2f} % |")
    return "\n".join(lines)


if __name__ == "__main__":
    print(f"CAN FD {NOMINAL_BPS / 1e3:g} kbit/s / {DATA_BPS / 1e6:g} Mbit/s\n")
    print(markdown_table(fd_schedule()))
    print("\nwithout AFSMC_ActSensor (the paper's controllers' sessions)\n")
    print(markdown_table(fd_schedule(without=("AFSMC_ActSensor",))))
    print(f"\nCAN FD {NOMINAL_BPS / 1e3:g} kbit/s / 5 Mbit/s\n")
    print(markdown_table(fd_schedule(data_bps=5_000_000)))
    for d in (DATA_BPS, 5_000_000):
        print(f"sample path at {d / 1e6:g} Mbit/s: {path_time_s(data_bps=d) * 1e6:.1f} us "
              f"(without AFSMC_ActSensor {path_time_s(('AFSMC_Sensor', 'AFSMC_Command'), data_bps=d) * 1e6:.1f} us)")
    print(f"\nClassical CAN {NOMINAL_BPS / 1e3:g} kbit/s\n")
    print(markdown_table(classic_schedule()))
