"""The few facts every layer shares, and nothing else (layer 0: imports no afsmc package).

- `ConfigError`: the one exception type for a user mistake (one-line message naming the bad
  field and its allowed range; the CLI prints it and exits 2).
- `CORNERS`: corner order everywhere (the paper's 1..4).
- `DBC_PATH`: the CAN FD database, the contract between the plant side and the ECU side.
- `SAMPLE_PERIOD_S`: the controller sample period, read from the DBC's cycle time of the sensor
  and command frames (`timing.py`), and `check_sample_period` for anything that takes a `dt_s`.
- `code_version()`: which code produced a result (`version.py`).
"""

from __future__ import annotations

from .errors import ConfigError

#: Corner order used everywhere: 1 front-left, 2 front-right, 3 rear-right, 4 rear-left.
CORNERS = ("FL", "FR", "RR", "RL")
N_CORNERS = len(CORNERS)

from .timing import DBC_PATH, SAMPLE_PERIOD_S, check_sample_period
from .version import code_version

__all__ = [
    "CORNERS",
    "DBC_PATH",
    "N_CORNERS",
    "SAMPLE_PERIOD_S",
    "ConfigError",
    "check_sample_period",
    "code_version",
]
