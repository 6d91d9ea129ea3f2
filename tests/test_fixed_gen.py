"""The fixed-point step generated for formats.toml (firmware_model/fixed/codegen.py -> step_gen.py):
current with its generator, bit-identical to the generic step on every array the step writes
(u, internals, state, rings, status flags and saturation counts, diagnostics), selected only for
the tables it was generated for, and refusing formats that would need a shift of 64 bits or more.

The reference is the generic kernel (force_loop.fixed_force_step), itself checked against the
quantised float twin and exact arithmetic in test_fixed_force / test_fixed_equivalent / test_fixed_ops.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from afsmc_common import ConfigError
from firmware_model.fixed import codegen, ops, step_gen
from firmware_model.fixed.force_loop import FULL_INPUT_RAW_MAX, FixedForceController
from firmware_model.fixed.formats import load_table
from firmware_model.gains import GAINS_DIR, load_gains, paper_table_iv

EQ_GAINS = load_gains(GAINS_DIR / "afsmc_eq.json")  # the registry's default for afsmc-eq(-fixed)


def _stimulus(n: int, seed: int) -> np.ndarray:
    """(n, 4, 7) raw sensor rows: heavy-tailed random values, every 7th row at the extremes of every
    input (both signs), every 11th row zero; saturates x_clip, s, fd, u, the fades and the guards."""
    rng = np.random.default_rng(seed)
    lim = FULL_INPUT_RAW_MAX
    s = (rng.uniform(-1.0, 1.0, (n, 4, 7)) ** 3 * lim * 1.3).astype(np.int64)
    s[::7] = rng.choice([-1, 1], size=s[::7].shape) * lim
    s[::11] = 0
    return np.clip(s, -lim, lim)


def _pair(gains, **kw):
    gen = FixedForceController(gains, use_generated=True, **kw)
    ref = FixedForceController(gains, use_generated=False, **kw)
    return gen, ref


def _same_trace(gen, ref, stim, float_boundary=False):
    for k, row in enumerate(stim):
        if float_boundary:
            sensors = row * np.array([1e-6, 1e-5, 1e-6, 1e-5, 0.02, 1e3, 1e-6])[None, :] * 1.7
            gen.step(sensors)
            ref.step(sensors)
        else:
            gen.step_raw(row)
            ref.step_raw(row)
        a, b = gen.snapshot(), ref.snapshot()
        for name in a:
            assert np.array_equal(a[name], b[name]), f"sample {k}: {name} differs"
    return ref.status


def test_generated_module_is_current():
    """step_gen.py is what the generator writes for formats.toml today (kernels and table)."""
    assert codegen.generate() == codegen.OUT_PATH.read_text(), \
        "firmware_model/fixed/step_gen.py is stale: python -m firmware_model.fixed.codegen"


def test_generated_step_bit_identical_with_saturation():
    """afsmc-eq-fixed, default gains, 150 samples (the 64-sample ring wraps twice), raw and through the
    float boundary; the declared saturating points and the error guards fire, identically."""
    gen, ref = _pair(EQ_GAINS)
    assert gen.generated and not ref.generated
    status = _same_trace(gen, ref, _stimulus(150, 1))
    assert (status[1:] > 0).sum() >= 8, status  # most saturating points were reached
    gen.reset()
    ref.reset()
    _same_trace(gen, ref, _stimulus(40, 2), float_boundary=True)


def test_other_tables_select_the_generic_step():
    """A format table differing in one signal's format (still sound) gets the generic step, which
    runs on it (different bits than the shipped table's); use_generated=True is refused for it."""
    t = load_table()
    t.signals["xi2p"] = dataclasses.replace(t.signals["xi2p"], frac_bits=t.signals["xi2p"].frac_bits + 1)
    mutated = FixedForceController(EQ_GAINS, table=t)
    assert not mutated.generated
    shipped = FixedForceController(EQ_GAINS)
    assert shipped.generated
    stim = _stimulus(30, 3)
    differ = False
    for row in stim:
        differ |= not np.array_equal(mutated.step_raw(row), shipped.step_raw(row)) or not np.array_equal(
            mutated.internals, shipped.internals)
    assert differ
    with pytest.raises(ConfigError, match="use_generated"):
        FixedForceController(EQ_GAINS, table=t, use_generated=True)


def test_generator_refuses_shifts_of_64_bits():
    """Formats whose narrowing needs a shift >= 64 (or a product beyond int64) are refused, one line."""
    w = codegen.OpWriter()
    wide, coarse = ops.fmt_code(1, 1, 61), ops.fmt_code(1, 61, -10)
    with pytest.raises(ConfigError, match="shift by 71 >= 64") as e:
        w.resize(wide, coarse, ops.RND_HALF_UP, ops.OVF_CHECKED)
    assert "\n" not in str(e.value)
    with pytest.raises(ConfigError, match="left shift"):
        w.resize(coarse, wide, ops.RND_HALF_UP, ops.OVF_CHECKED)
    with pytest.raises(ConfigError, match="exceeds 62 magnitude bits"):
        w.mul(ops.fmt_code(1, 20, 20), ops.fmt_code(1, 20, 20), wide, ops.RND_HALF_UP, ops.OVF_CHECKED)


@pytest.mark.slow
@pytest.mark.parametrize("case", ["eq-default", "eq-table-iv", "eq-abc", "force-default"])
def test_generated_step_bit_identical_long(case):
    """2000-sample sequences (the ring wraps ~30 times) for other gain sets and afsmc-force-fixed
    (stage E off: the same generated step), raw and through the float boundary."""
    from closedloop.registry import resolve_gains

    gains = {"eq-default": EQ_GAINS,
             # Table IV's outer gains with the shipped inner and equivalent blocks
             "eq-table-iv": dataclasses.replace(EQ_GAINS, corners=paper_table_iv().corners),
             "eq-abc": load_gains(GAINS_DIR / "afsmc_eq_abc.json"),
             "force-default": resolve_gains("afsmc-force-fixed")}[case]
    gen, ref = _pair(gains)
    _same_trace(gen, ref, _stimulus(2000, 11))
    gen.reset()
    ref.reset()
    _same_trace(gen, ref, _stimulus(500, 12), float_boundary=True)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["afsmc-eq-fixed", "afsmc-force-fixed"])
def test_generated_closed_loop_bit_identical(name, monkeypatch):
    """The closed loop with the CAN quantisation on a bump road and a random road: every recorded
    array equal with the generated step and with the generic one (matches() forced False)."""
    from closedloop.loop import run_closed_loop
    from plant.params import VehicleParams
    from plant.sim import make_excitation

    v = VehicleParams()
    for road, speed in (("iso8608:D", 25.0), ("bump:0.08", 10.0)):
        e = make_excitation(road, "braking", duration_s=2.0, speed_mps=speed, seed=3, vehicle=v)
        a = run_closed_loop(v, e, name, can_quantization=True)
        with monkeypatch.context() as m:
            m.setattr(step_gen, "matches", lambda *args, **kw: False)
            b = run_closed_loop(v, e, name, can_quantization=True)
        for f in ("x", "y", "u", "diag", "sensors"):
            assert np.array_equal(getattr(a, f), getattr(b, f)), (road, f)
