"""Fixed-point firmware model: the format table, the tables, integer-only IR, closed loop."""

import dataclasses
import re

import numpy as np
import pytest
from numba import njit

from afsmc_common import ConfigError
from firmware_model.fixed import ops
from firmware_model.fixed.controller import FixedController
from firmware_model.fixed.formats import Fmt, Product, check_float64_exact, check_table, load_table
from firmware_model.fixed.tables import FMT_NAMES, build_tables
from firmware_model.gains import GainSet, default_gains
from firmware_model.reference import DIAG_COLUMNS, N_DIAG, ReferenceController

MODERATE = GainSet.uniform("afsmc", {"Kp": 10, "Ki": 1, "Kd": 1, "lambda": 0.5, "eta": 0.5, "c": 3,
                                     "gamma": 0.5, "mu": 2})
_FP = re.compile(r"\b(double|float|half|fp128|x86_fp80|fadd|fsub|fmul|fdiv|frem|fneg|fcmp|sitofp|uitofp|"
                 r"fptosi|fptoui|fpext|fptrunc)\b")


def test_format_table_is_sound_and_float64_exact():
    t = load_table()
    assert check_table(t) == []
    assert check_float64_exact(t) == []
    assert set(FMT_NAMES) <= set(t.signals)
    assert all(t[n].range is not None for n in FMT_NAMES)


def test_check_table_catches_broken_tables():
    t = load_table()
    wide = dataclasses.replace(t, signals=dict(t.signals))
    wide.signals["kp"] = Fmt("kp", False, 9, 17)  # 27 signed bits: no longer fits 25 x 18 with e
    wide.signals["e"] = Fmt("e", True, 1, 17, range=t["e"].range)  # 19 bits
    probs = check_table(wide)
    assert any("u_p" in p and "multiplier" in p for p in probs)
    assert any("gl_der" in p for p in probs)  # 256 x w x wider e exceeds the 48-bit accumulator
    narrow = dataclasses.replace(t, signals=dict(t.signals))
    narrow.signals["s"] = Fmt("s", True, 1, 22, range=t["s"].range)  # cannot hold +-4 m/s
    assert any("'s'" in p for p in check_table(narrow))
    bad = dataclasses.replace(t, products=dict(t.products))
    bad.products["oops"] = Product("oops", "phi", "fd_acc")
    assert any("oops" in p for p in check_table(bad))


def test_tables_fit_their_formats_and_scale():
    tb = build_tables(MODERATE)
    names = set()
    for name, fmt, arr in tb.items():
        names.add(name)
        assert arr.dtype == np.int64
        assert arr.min() >= fmt.min_raw and arr.max() <= fmt.max_raw, name
    assert {"kp", "ki", "kd", "cz", "kmu", "g2h", "m2h", "gauss_table", "recip_seed",
            "w_int", "w_der", "kx", "u_max", "integral_clamp"} <= names
    v = tb.values()
    kc = v["kc"][0]
    assert kc[6] == pytest.approx(10.0, rel=1e-6) and kc[7] == 1.0 and kc[8] == 1.0
    assert kc[4] == pytest.approx(0.5 * 0.5e-3, rel=1e-4) and kc[5] == pytest.approx(4e-3, rel=1e-4)
    assert v["pc"][9] == 10.0  # u_max exactly
    assert tb.w_int.shape == (4, 256) and tb.gl_der[0].bound < 0.02


def test_tables_reject_bad_configs():
    with pytest.raises(ConfigError, match="AFSMC"):
        build_tables(default_gains("smc"))
    from firmware_model.config import ControllerConfig

    with pytest.raises(ConfigError, match="kx"):
        build_tables(MODERATE, ControllerConfig(z_scale_m=0.01))
    with pytest.raises(ConfigError, match="u_max"):
        build_tables(MODERATE, ControllerConfig(u_max_v=50.0))


def _ir_has_float(fn) -> list[str]:
    hits = []
    for sig, ir in fn.inspect_llvm().items():
        hits += _FP.findall(ir)
    return hits


_IR_SCRIPT = """
import json, warnings
warnings.filterwarnings("error", message="Inspection disabled")  # cached code has no valid IR
import numpy as np
from firmware_model.fixed.controller import FixedController, fixed_step
from firmware_model.gains import default_gains
from firmware_model.fixed.force_loop import FixedForceController, fixed_force_step
from firmware_model.fixed import step_gen
for gen in (False, True):  # the generic steps, and the ones generated for formats.toml (step_gen)
    FixedController(default_gains("afsmc"), use_generated=gen).step_raw(np.full((4, 5), 100, dtype=np.int64))
    FixedForceController(use_generated=gen).step_raw(np.full((4, 7), 100, dtype=np.int64))
print(json.dumps({name: {str(n): ir for n, ir in fn.inspect_llvm().items()}
                  for name, fn in (("fixed_step", fixed_step), ("fixed_force_step", fixed_force_step),
                                   ("gen_fixed_step", step_gen.fixed_step),
                                   ("gen_fixed_force_step", step_gen.fixed_force_step))}))
"""


def test_compiled_step_has_no_floating_point(tmp_path):
    """The integer steps' LLVM IR (the legacy FOPID step and the inner force loop's, generic and
    generated for formats.toml) holds no floating-point type or instruction. numba returns no
    valid IR for code loaded from its cache, so the step is compiled in a fresh process with an
    empty cache (NUMBA_CACHE_DIR, which _afsmc_cache respects)."""
    import json
    import os
    import subprocess
    import sys

    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    p = subprocess.run([sys.executable, "-c", _IR_SCRIPT], env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    kernels = json.loads(p.stdout.strip().splitlines()[-1])
    # the legacy step and the AFSMC through the inner force loop (fixed/force_loop.py)
    for name, irs in kernels.items():
        assert len(irs) == 1, f"{name} was not compiled (or compiled twice)"
        ir = next(iter(irs.values()))
        assert "define" in ir and len(ir) > 20000, name  # the whole step, not a placeholder
        assert _FP.findall(ir) == [], (name, sorted(set(_FP.findall(ir))))
    # the callees are linked in (the generated step writes its square root inline,
    # codegen.OpWriter.isqrt_lines, and calls the generic GL pair on a failed precondition)
    assert "isqrt_rem" in next(iter(kernels["fixed_force_step"].values()))
    for name in ("fixed_force_step", "gen_fixed_force_step"):
        assert "gl_mac_pair" in next(iter(kernels[name].values()))

    @njit
    def tiny(a):
        return a[0] * 0.5

    tiny(np.zeros(2, dtype=np.int64))
    assert "sitofp" in _ir_has_float(tiny) and "double" in _ir_has_float(tiny)

    @njit
    def tiny_int(a):
        return a[0] >> 1

    tiny_int(np.zeros(2, dtype=np.int64))
    assert _ir_has_float(tiny_int) == []


def test_interface_and_open_loop_agreement():
    ctrl = FixedController(MODERATE)
    ref = ReferenceController(MODERATE)
    assert ctrl.name == "afsmc-fixed" and ctrl.diag.shape == (4, N_DIAG)
    rng = np.random.default_rng(3)
    for k in range(400):
        s = np.empty((4, 5))
        s[:, 0] = 0.02 * np.sin(k / 40) + rng.normal(0, 2e-3, 4)
        s[:, 1] = 0.2 * np.cos(k / 40) + rng.normal(0, 2e-2, 4)
        s[:, 2] = 0.01 * np.sin(k / 9)
        s[:, 3] = 0.4 * np.cos(k / 9)
        s[:, 4] = 200 * np.sin(k / 25)
        s = np.round(s / [1e-6, 1e-5, 1e-6, 1e-5, 0.02]) * [1e-6, 1e-5, 1e-6, 1e-5, 0.02]  # frame values
        uf, ur = ctrl.step(s), ref.step(s)
        df, dr = ctrl.diag, ref.diag
        # documented per-block budget (docs/fixed_point.md section 8): e within 2 LSB of 2^-14,
        # Fd within 0.01 N, u within 5 mV at these gains
        assert np.max(np.abs(df[:, DIAG_COLUMNS["force_error"]] - dr[:, DIAG_COLUMNS["force_error"]])) < 2 * 2**-14
        assert np.max(np.abs(df[:, DIAG_COLUMNS["fd_n"]] - dr[:, DIAG_COLUMNS["fd_n"]])) < 0.01
        assert np.max(np.abs(uf - ur)) < 5e-3
    assert ctrl.status[0] & ops.FLAGS_ERROR == 0
    ctrl.reset()
    assert not ctrl.internals.any() and not ctrl.status.any()
    with pytest.raises(ConfigError, match="finite"):
        ctrl.step(np.full((4, 5), np.nan))
    with pytest.raises(ConfigError, match="shape"):
        ctrl.step(np.zeros((4, 4)))


def test_fused_loop_equals_stepwise_and_is_flag_free():
    from closedloop.loop import run_closed_loop
    from closedloop.registry import make_controller
    from closedloop.stepper import run_stepwise
    from plant.params import VehicleParams
    from plant.sim import make_excitation

    v = VehicleParams()
    ex = make_excitation("bump:0.05", "braking", duration_s=0.6, seed=1, vehicle=v)
    a = run_closed_loop(v, ex, "afsmc-fixed", gains=MODERATE, can_quantization=True)
    c = make_controller("afsmc-fixed", MODERATE)
    b = run_stepwise(v, ex, c, can_quantization=True)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.u, b.u) and np.array_equal(a.diag, b.diag)
    assert c.status[0] & ops.FLAGS_ERROR == 0
    assert c.saturations["u"] == 0
