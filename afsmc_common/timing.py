"""The controller sample period, from the one place it is defined: the DBC's cycle times.

The sensor frame (plant -> ECU) and the command frame (ECU -> plant) are cyclic at the sample
rate (`GenMsgCycleTime`, ms). Everything else that has a `dt_s` (the offline loops, the batch
evaluator, the HIL nodes, the controller's `h_s`, exported gain tables) takes this value or is
refused by `check_sample_period` with a one-line error. Read with a regular expression so this
layer needs no CAN library.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

from .errors import ConfigError

#: Frames whose cycle time is the sample period.
SAMPLE_FRAMES = ("AFSMC_Sensor", "AFSMC_Command")

_BO = re.compile(r"^BO_\s+(\d+)\s+(\w+)\s*:", re.M)
_CYCLE = re.compile(r'^BA_\s+"GenMsgCycleTime"\s+BO_\s+(\d+)\s+(\d+)\s*;', re.M)


def cycle_times_ms(dbc_path: Path) -> dict[str, int]:
    """{frame name: GenMsgCycleTime in ms} for every frame that declares one."""
    text = Path(dbc_path).read_text(encoding="ascii")
    names = {int(fid): name for fid, name in _BO.findall(text)}
    return {names[int(fid)]: int(ms) for fid, ms in _CYCLE.findall(text) if int(fid) in names}


def sample_period_from_dbc(dbc_path: Path) -> float:
    """The common cycle time of the sample frames, in s (they must agree and be > 0)."""
    cycles = cycle_times_ms(dbc_path)
    missing = [f for f in SAMPLE_FRAMES if f not in cycles]
    if missing:
        raise RuntimeError(f"{dbc_path}: no GenMsgCycleTime for {', '.join(missing)}")
    values = {cycles[f] for f in SAMPLE_FRAMES}
    if len(values) != 1 or min(values) <= 0:
        raise RuntimeError(f"{dbc_path}: sample frames must share one cycle time > 0, got "
                           + ", ".join(f"{f} {cycles[f]} ms" for f in SAMPLE_FRAMES))
    return values.pop() * 1e-3


#: The CAN FD database both nodes are built from (the contract between plant side and ECU side).
DBC_PATH = Path(__file__).with_name("afsmc.dbc")

#: The controller sample period, s (1 ms with the shipped DBC).
SAMPLE_PERIOD_S: float = sample_period_from_dbc(DBC_PATH)


def check_sample_period(dt_s: float, what: str = "dt_s") -> float:
    """Return `dt_s` if it is the DBC's sample period, else raise ConfigError (one line)."""
    try:
        value = float(dt_s)
    except (TypeError, ValueError):
        raise ConfigError(f"{what} must be a number, got {dt_s!r}") from None
    if not math.isclose(value, SAMPLE_PERIOD_S, rel_tol=1e-9, abs_tol=0.0):
        raise ConfigError(
            f"{what} = {value!r} s does not match the sample period {SAMPLE_PERIOD_S!r} s "
            f"(GenMsgCycleTime of {' and '.join(SAMPLE_FRAMES)} in the DBC)"
        )
    return SAMPLE_PERIOD_S
