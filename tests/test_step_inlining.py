"""The sample step's layers are inlined into the loops (docs/performance.md, "The step's call overhead").

`sense`, `sample_step`, `controller_step` and `plant_step` take the step's named tuples; as
separate compiled calls numba increfs and decrefs every array inside them, ~1 us per sample
(measured). Inlined, the calls and the reference counts are gone. Losing it is not a wrong result,
only a slower loop, and only the IR shows it. numba keeps no IR for a kernel loaded from its cache,
so a child process compiles `run_samples` into an empty cache folder (~1 min: slow) and lists
the closedloop.step functions its optimised IR still calls (the family's kernel, an overload, is
the one call by design). (Mutation: `controller_step` without `inline="always"` -> it is called,
and this fails.)
"""

from __future__ import annotations

from pathlib import Path

import pytest
from test_model_inlining import probe

ROOT = Path(__file__).resolve().parents[1]

PROBE = r"""
import json, re
import numpy as np
from plant.params import VehicleParams
from plant.sim import make_excitation
from closedloop import registry, step
from closedloop.loop import controller_struct, plant_mode
v = VehicleParams()
exc = make_excitation("zero", None, duration_s=0.01, speed_mps=20.0, seed=0, vehicle=v)
spec = registry.get("passive"); ctrl = registry.make_controller("passive", None, None)
n = exc.n_sub_steps // 10
step.run_samples(n, controller_struct(ctrl, spec), step.new_plant(v.to_array(), plant_mode(spec, ctrl)),
                 step.exo_of(exc, 10), step.can_quant(False), step.sensor_model(n + 1, None, False, 0),
                 step.new_io(), step.new_record(n))
ir = "".join(step.run_samples.inspect_llvm(s) for s in step.run_samples.signatures)
mangled = re.compile(r"_ZN10closedloop4step(\d+)(\w+)")
def name(sym):
    m = mangled.match(sym)
    return m[2][: int(m[1])]
called = set()
for fn in re.split(r"\ndefine ", ir)[1:]:
    called |= {name(c) for c in re.findall(r"call [^@\n]*@\"?(_ZN10closedloop4step\w+)", fn)}
# the firmware_model functions the loop's IR names (non-inlined kernels, by module path)
fw = sorted({m[1] for m in re.finditer(r"_ZN\d+firmware_model((?:\d+[a-z_]+)+?)\d+[a-z_]", ir)})
print(json.dumps({"called": sorted(called), "ir_chars": len(ir), "fw_modules": fw}))
"""


@pytest.mark.slow
def test_run_samples_calls_no_step_layer(tmp_path):
    got = probe(ROOT, tmp_path, PROBE, timeout_s=1500.0)
    assert got["ir_chars"] > 10_000, got  # the probe saw the loop's IR
    # (run_samples itself is called: by its CPython wrapper)
    assert not set(got["called"]) & {"sense", "sample_step", "controller_step", "plant_step"}, got
    # The run's own family only (closedloop.step: one Controller class per family): a passive run
    # is the float family, and its loop holds no fixed-point or force-loop code. (Mutation: c9b7cb1,
    # one class for every family behind run-time branches -> 73 firmware_model symbols, among them
    # fixed.controller and force_loop, IR 2.75 MB against 0.86 MB.)
    assert not [m for m in got["fw_modules"] if m.startswith(("5fixed", "10force_loop", "10outer_laws"))], got
