"""Atomic JSON files for optimiser checkpoints and results.

A checkpoint is rewritten every cycle of a run that may take hours, so a crash or a kill in the
middle of a write must leave either the previous complete file or the new complete file, never
a truncated one: write a temporary file in the same directory, fsync it, then `os.replace` it
over the target (atomic on POSIX and Windows when both are on the same filesystem).

Floats go through `repr`, which round-trips float64 exactly, so a resumed run continues from
bit-identical positions. JSON has no infinity; costs of +inf (a diverged simulation) are
stored as the string "inf" and restored by `decode_costs`.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

CHECKPOINT_FORMAT = "afsmc.abc-checkpoint/1"
RESULT_FORMAT = "afsmc.abc-result/1"


def write_json_atomic(path: str | os.PathLike, obj: Any) -> None:
    """Write `obj` as JSON to `path` so that readers never see a partial file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump(obj, fh, allow_nan=False, indent=1)
            fh.write("\n")
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        # A KeyboardInterrupt during the write must not leave temp files behind either.
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def read_json(path: str | os.PathLike) -> Any:
    with open(path, encoding="utf-8") as fh:
        return json.load(fh)


def encode_costs(costs) -> list:
    return [("inf" if math.isinf(c) else float(c)) for c in np.asarray(costs, dtype=np.float64).ravel()]


def decode_costs(values) -> np.ndarray:
    return np.array([math.inf if v == "inf" else float(v) for v in values], dtype=np.float64)


def encode_cost(c: float):
    return "inf" if math.isinf(c) else float(c)


def decode_cost(v) -> float:
    return math.inf if v == "inf" else float(v)
