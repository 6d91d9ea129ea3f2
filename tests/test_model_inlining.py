"""The plant's sub-step loops keep every corner inlined (docs/performance.md, "The plant's sub-step").

A corner helper that LLVM stops inlining is not a wrong result but a 2x slower actuated sub-step
(issue 14's stops and lift-off did that silently). Only the optimised IR shows it, and numba keeps
no IR for a kernel loaded from its cache, so a child process compiles `model.advance_c` into an
empty cache folder (~10-20 s: slow) and lists what its code calls.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Prints the plant.model functions that the _steps functions in advance_c's optimised IR call,
# and how many _steps specialisations on a literal mode there are (PYTHONPATH: a checkout root).
PROBE = r"""
import json, re
import numpy as np
from plant import model
from plant.params import VehicleParams
tab, tq = np.zeros((3, 4)), np.zeros((3, 2))
model.advance(np.zeros(22), np.zeros(4), tab, tab, tq, 0, 1, VehicleParams().to_array(), model.ACT_HYDRAULIC, 1e-4,
              model.new_work())
ir = "".join(model.advance_c.inspect_llvm(s) for s in model.advance_c.signatures)
mangled = re.compile(r"_ZN5plant5model(\d+)(\w+)")
def name(sym):  # numba's mangled names: _ZN5plant5model<len><name>B...
    m = mangled.match(sym)
    return m[2][: int(m[1])]
# calls made inside the _steps bodies (the sub-step loops), per function definition in the module
called, n_steps = set(), 0
for fn in re.split(r"\ndefine ", ir)[1:]:
    head = re.match(r"[^@]*@\"?([\w.$]+)", fn)[1]
    if head.startswith("_ZN5plant5model6_steps"):
        n_steps += "Literal" in head
        called |= {name(c) for c in re.findall(r"call [^@\n]*@\"?(_ZN5plant5model\w+)", fn)}
print(json.dumps({"called_in_steps": sorted(called), "steps_literal_modes": n_steps}))
"""


def probe(root: Path, cache_dir: Path, source: str = PROBE, timeout_s: float = 900.0) -> dict:
    """Run `source` in a child process with `root` on its path and an empty numba cache folder;
    its last printed line is JSON (numba keeps no IR for a cached kernel: it must compile)."""
    env = dict(os.environ, PYTHONPATH=str(root), NUMBA_CACHE_DIR=str(cache_dir))
    env.pop("AFSMC_NUMBA_CACHE_AUTO", None)
    out = subprocess.run([sys.executable, "-c", source], env=env, cwd=root, capture_output=True, text=True,
                         timeout=timeout_s, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_sub_step_loops_call_no_corner_helper(tmp_path):
    got = probe(ROOT, tmp_path)
    # one _steps per ACT_* mode, the mode a literal constant in each (advance_c's dispatch)
    assert got["steps_literal_modes"] == 4, got
    # nothing of plant.model is called inside them: no _strut, no _actuator, no stop_force
    assert got["called_in_steps"] == [], got
