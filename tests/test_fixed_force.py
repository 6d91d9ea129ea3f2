"""The fixed-point inner force loop (afsmc-force-fixed): formats, the square-root block against
exact integer arithmetic, the reciprocal-square-root chain against Fraction, the quantised float
twin bit for bit, and the closed loop against the float design (afsmc-force).
"""

from __future__ import annotations

import math
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from numba import njit

from afsmc_common import ConfigError
from firmware_model.fixed import ops
from firmware_model.fixed.controller import afsmc_outer
from firmware_model.fixed.force_loop import FixedForceController, equivalent, fixed_inner
from firmware_model.fixed.force_tables import (FFMT_NAMES, FI_NAMES, FORCE_STAGES, FP_EQ_ON, FSAT_POINTS,
                                               FULL_LSB, FULL_RAW_MAX, build_force_tables)
from firmware_model.fixed.formats import Fmt, check_float64_exact, check_table, load_table
from firmware_model.fixed.lut import build_recip, sqrt_raw
from firmware_model.fixed.tables import INTERNAL_NAMES
from firmware_model.fixed.twin import QuantisedForceReference
from firmware_model.force_loop import InnerLoopConfig
from firmware_model.gains import GAINS_DIR, InnerGains, load_gains

GAINS = load_gains(GAINS_DIR / "afsmc_force.json")  # the registry's default for afsmc-force(-fixed)
#: the default inner gains with the FOPID trim switched on (the default trim is zero)
TRIM = np.array([[733.0, 15.0, 1.0, 1.0, 3.0, 150.0, 800.0, 0.5, 0.6, 0.4]] * 4)
LSB = np.array(FULL_LSB)
RAW_MAX = np.array(FULL_RAW_MAX)


# ---------------------------------------------------------------------------------------- formats
def test_inner_formats_are_in_the_one_table_and_sound():
    t = load_table()
    assert check_table(t) == [] and check_float64_exact(t) == []
    assert set(FFMT_NAMES) <= set(t.signals)
    assert all(t[n].range is not None for n in FFMT_NAMES)
    # every declared saturating point of the inner loop is a named narrowing of the kernel
    named = " ".join(s[4] for s in FORCE_STAGES)
    for p in FSAT_POINTS:
        assert p.replace("_guard", "") in named.replace("GUARD ", "").replace("SAT ", ""), p
    assert len(FI_NAMES) == len(set(FI_NAMES))


def test_force_tables_refuse_configs_that_do_not_fit():
    with pytest.raises(ConfigError, match="radicand_min_frac"):
        build_force_tables(GAINS, inner_config=InnerLoopConfig(radicand_min_frac=0.01))
    with pytest.raises(ConfigError, match="c_lead .* does not fit"):
        build_force_tables(GAINS, inner_config=InnerLoopConfig(valve_gain_m_per_v=1e-4))
    with pytest.raises(ConfigError, match="memory_len"):
        build_force_tables(GAINS, memory_len=1000)
    ft = build_force_tables(GAINS)
    for name, fmt, arr in ft.items():
        assert arr.dtype == np.int64 and arr.min() >= fmt.min_raw and arr.max() <= fmt.max_raw, name


# ------------------------------------------------------------------------------- square-root block
def _nearest_isqrt(n: int) -> int:
    return (math.isqrt(4 * n) + 1) // 2  # floor(sqrt(n) + 1/2), exact


@pytest.mark.parametrize("xf, of", [((0, 4, 4), (0, 2, 6)), ((0, 5, 3), (0, 3, 5)), ((0, 8, 0), (0, 5, 0))])
def test_sqrt_block_exhaustive(xf, of):
    x_fmt, o_fmt = Fmt("x", *xf), Fmt("o", *of)
    raws = np.arange(0, x_fmt.max_raw + 1, dtype=np.int64)
    d = 2 * o_fmt.frac_bits - x_fmt.frac_bits
    near = sqrt_raw(raws, x_fmt, o_fmt, ops.RND_HALF_UP, ops.OVF_CHECKED)
    flo = sqrt_raw(raws, x_fmt, o_fmt, ops.RND_FLOOR, ops.OVF_CHECKED)
    for r, a, b in zip(raws.tolist(), near.tolist(), flo.tolist()):
        n = r << d
        assert b == math.isqrt(n) and a == _nearest_isqrt(n), (r, a, b)
        assert max(2 * a - 1, 0) ** 2 <= 4 * n <= (2 * a + 1) ** 2  # |a - sqrt(n)| <= 1/2 LSB, by squares


@settings(max_examples=150, deadline=None)
@given(st.integers(0, (1 << 40) - 1), st.integers(0, int(3.03 * 2**20)))
def test_sqrt_block_wide_and_the_radicand_format(n, rad):
    w = sqrt_raw(n, Fmt("x", False, 40, 0), Fmt("o", False, 21, 0))
    assert w == _nearest_isqrt(n)
    t = load_table()
    s = sqrt_raw(rad, t["rad"], t["sq"])
    assert s == _nearest_isqrt(rad << 20)


def test_sqrt_refuses_formats_it_cannot_shift_exactly():
    with pytest.raises(ConfigError, match="sqrt"):
        sqrt_raw(4, Fmt("x", False, 2, 20), Fmt("o", False, 1, 4))  # 2 out.frac < x.frac


def test_inverse_square_root_chain_error_against_exact_arithmetic():
    """rad -> sq (sqrt, nearest) -> rsq (recip, half up) over the radicand's whole range against
    1/sqrt(rad) at 50 digits: |rsq - 1/sqrt(rad)| <= ds / (s (s - ds)) + rel_recip / s + LSB_rsq / 2,
    ds = LSB_sq / 2 (the stated bound, docs/fixed_point.md section 8)."""
    from decimal import Decimal, getcontext

    getcontext().prec = 50
    t = load_table()
    rad_f, sq_f, rsq_f = t["rad"], t["sq"], t["rsq"]
    rc = build_recip(7, 2)
    lo, hi = rad_f.quantize(0.05), rad_f.quantize(3.03)
    raws = np.unique(np.concatenate([np.arange(lo, hi, 997), [lo, lo + 1, hi - 1, hi, 1 << 20]])).astype(np.int64)
    sq = sqrt_raw(raws, rad_f, sq_f)
    rsq = rc(sq, sq_f, rsq_f, ops.RND_HALF_UP, ops.OVF_CHECKED)
    ds = Decimal(2) ** -(sq_f.frac_bits + 1)
    worst, worst_ratio = Decimal(0), Decimal(0)
    for r, q, y in zip(raws.tolist(), sq.tolist(), rsq.tolist()):
        exact = 1 / (Decimal(r) / Decimal(2) ** rad_f.frac_bits).sqrt()
        s = Decimal(q) / Decimal(2) ** sq_f.frac_bits
        bound = ds / (s * (s - ds)) + Decimal(rc.rel_bound) / s + Decimal(2) ** -(rsq_f.frac_bits + 1)
        err = abs(Decimal(y) / Decimal(2) ** rsq_f.frac_bits - exact)
        assert err <= bound, (r, float(err), float(bound))
        worst = max(worst, err)
        worst_ratio = max(worst_ratio, err / bound)
    assert worst > Decimal(0.45) * Decimal(2) ** -rsq_f.frac_bits  # the output rounding dominates
    assert worst_ratio > Decimal(0.5)  # and the bound is not loose


# --------------------------------------------------------------------------------- bit-exact twin
def _same(fx: FixedForceController, q: QuantisedForceReference, k: int):
    for a, b, names in ((fx.internals, q.internals, INTERNAL_NAMES), (fx.inner_internals, q.inner_internals, FI_NAMES)):
        a = a.astype(np.float64)
        if not np.array_equal(a, b):
            c, j = np.argwhere(a != b)[0]
            pytest.fail(f"sample {k}: corner {c} signal {names[j]}: fixed {a[c, j]!r} twin {b[c, j]!r}")
    assert np.array_equal(fx.diag, q.diag)
    st_fx, st_q = fx.status, q.qstat.astype(np.int64)
    assert np.array_equal(st_fx[1:], st_q[1:]), (st_fx, st_q)


_PHYS = np.array([60000, 150000, 60000, 150000, 150000, 500000, 900000])  # physical raw scale per column


def _segment(seed: int, kind: int, n: int = 20) -> np.ndarray:
    """n raw (4, 7) frames: kind 0 small, 1 physical noise, 2 past the frame range (the boundary
    saturates; valve and clamps saturate), 3 smooth physical sines (the adaptation runs)."""
    rng = np.random.default_rng(seed)
    if kind == 3:
        t = np.arange(n)[:, None, None]
        amp = rng.uniform(0.05, 1.0, (1, 4, 7)) * _PHYS
        w = rng.uniform(0.01, 0.3, (1, 4, 7))
        return np.round(amp * np.sin(w * t + rng.uniform(0, 6.3, (1, 4, 7)))).astype(np.int64)
    m = {0: _PHYS // 100, 1: _PHYS, 2: RAW_MAX + 5}[kind]
    return rng.integers(-m, m + 1, size=(n, 4, 7))


# Sequences of 80 samples (the trim ring of 64 wraps) built from four 20-sample segments, each
# drawn by its own seed and kind (small buffers for hypothesis, varied signals for the model).
_segments = st.lists(st.tuples(st.integers(0, 2**32 - 1), st.integers(0, 3)), min_size=4, max_size=4)


@settings(max_examples=15, deadline=None)
@given(_segments, st.booleans())
def test_bit_exact_on_random_sequences(segments, with_trim):
    ig = TRIM if with_trim else None
    fx, q = FixedForceController(GAINS, inner_gains=ig), QuantisedForceReference(GAINS, inner_gains=ig)
    frames = np.concatenate([_segment(sd, kind) for sd, kind in segments])
    for k, raw in enumerate(frames):
        s = raw * LSB
        uf, uq = fx.step(s), q.step(s)
        _same(fx, q, k)
        assert np.array_equal(uf, uq)
    assert q.qstat[0] == 0
    assert fx.status[0] & ops.FLAGS_ERROR == 0, fx.flags


def test_bit_exact_at_the_saturating_points():
    """Deterministic: every kind of segment, and both signs at the range ends, so each declared
    saturating point of the inner loop fires (and the twin counts it alike)."""
    edge = TRIM.copy()
    edge[:, 4] = 50.0  # the fastest adaptation
    fx, q = FixedForceController(GAINS, inner_gains=edge), QuantisedForceReference(GAINS, inner_gains=edge)
    # then a steady push: dv = 0.05 m/s, F = -2000 N (e > 0, so e dv > 0), the spool where the
    # loop wants it (valve not saturated): kff climbs into its upper clamp
    push = np.zeros((30, 4, 7), dtype=np.int64)
    push[:, :, 1], push[:, :, 4], push[:, :, 6] = 5000, -100000, 100000
    frames = np.concatenate([_segment(11 + i, i % 4) for i in range(16)] + [push])
    for k, raw in enumerate(frames):
        fx.step(raw * LSB)
        q.step(raw * LSB)
        _same(fx, q, k)
    sat = fx.saturations
    for p in ("fd_max", "dv", "rad_floor", "xv", "u", "dvms_floor", "kff"):
        assert sat[p] > 0, (p, sat)
    assert fx.status[0] & ops.FLAGS_ERROR == 0, fx.flags


def _full_trace(res):
    """The (N, 4, 7) sensor rows a run's controller read: its corner sensors, then PL and xv (exact)."""
    from plant.model import X_PL, X_XV

    return np.concatenate([res.sensors, res.x[:, None, X_PL:X_PL + 4].transpose(0, 2, 1),
                           res.x[:, None, X_XV:X_XV + 4].transpose(0, 2, 1)], axis=2)


def test_bit_exact_on_a_closed_loop_trace_and_fused_equals_stepwise():
    from closedloop.loop import run_closed_loop
    from plant.params import VehicleParams
    from plant.sim import make_excitation

    v = VehicleParams()
    ex = make_excitation("iso8608:D", "braking", duration_s=0.8, speed_mps=25.0, seed=5, vehicle=v)
    run = run_closed_loop(v, ex, "afsmc-force-fixed", inner_gains=TRIM)
    assert run.controller == "afsmc-force-fixed" and "kff" in run.arrays()
    fx, q = FixedForceController(GAINS, inner_gains=TRIM), QuantisedForceReference(GAINS, inner_gains=TRIM)
    full = _full_trace(run)
    for k in range(full.shape[0]):
        uf = fx.step(full[k])
        q.step(full[k])
        _same(fx, q, k)
        assert np.array_equal(uf, run.u[k]) and np.array_equal(fx.diag, run.diag[k])
    assert fx.status[0] & ops.FLAGS_ERROR == 0 and q.qstat[0] == 0


# ------------------------------------------------------------------------- fixed vs float closed loop
COMFORT = ("heave_wk_rms", "pitch_w_rms", "roll_w_rms", "tyre_load_rms_n", "travel_max_m")


def compare_fixed_float(road, torque, speed, duration_s, seed, vehicle=None):
    """(max relative difference per metric incl. cost1, max |u_fixed - u_float| V, fixed controller
    status) of afsmc-force-fixed against afsmc-force, same road, default gains."""
    from closedloop.loop import run_closed_loop, run_controller
    from closedloop.registry import make_controller
    from plant.comfort import comfort_metrics
    from plant.metrics import costs
    from plant.params import VehicleParams
    from plant.sim import make_excitation

    v = vehicle or VehicleParams()
    ex = make_excitation(road, torque, duration_s=duration_s, speed_mps=speed, seed=seed, vehicle=v)
    a = run_closed_loop(v, ex, "afsmc-force")
    ctrl = make_controller("afsmc-force-fixed")
    b = run_controller(v, ex, ctrl, "afsmc-force-fixed")
    ma, mb = comfort_metrics(a, v), comfort_metrics(b, v)
    rel = {k: abs(mb[k] / ma[k] - 1.0) for k in COMFORT}
    ca, cb = costs(a.Z, a.Z_dd, a.W)["cost1"], costs(b.Z, b.Z_dd, b.W)["cost1"]
    rel["cost1"] = abs(cb / ca - 1.0)
    return rel, float(np.max(np.abs(a.u - b.u))), ctrl


@pytest.mark.parametrize("road, torque, speed", [("iso8608:C", "braking", 20.0), ("iso8608:D", None, 30.0)])
def test_fixed_matches_float_on_short_runs(road, torque, speed):
    rel, du, ctrl = compare_fixed_float(road, torque, speed, 1.5, 41)
    assert max(rel.values()) <= 0.01, rel
    assert du <= 0.5, du
    assert ctrl.status[0] & ops.FLAGS_ERROR == 0, ctrl.flags
    sat = ctrl.saturations
    assert sat["dv"] == 0 and sat["qv_guard"] == 0 and sat["inc_guard"] == 0 and sat["ui_t"] == 0, sat


@pytest.mark.slow
@pytest.mark.parametrize("road", ["iso8608:B", "iso8608:C", "iso8608:D"])
@pytest.mark.parametrize("speed", [10.0, 20.0, 30.0])
@pytest.mark.parametrize("torque", [None, "braking+cornering"])
def test_fixed_matches_float_iso8608_grid(road, speed, torque):
    seed = 300 + int(speed) + {"iso8608:B": 0, "iso8608:C": 1, "iso8608:D": 2}[road] * 100
    rel, du, ctrl = compare_fixed_float(road, torque, speed, 5.0, seed)
    assert max(rel.values()) <= 0.01, rel
    assert du <= 0.5, du
    assert ctrl.status[0] & ops.FLAGS_ERROR == 0, ctrl.flags


# ------------------------------------------------------------------------------------ registry
def test_registry_kind():
    from closedloop import registry

    spec = registry.get("afsmc-force-fixed")
    assert spec.family == registry.FAMILY_FORCE_FIXED and spec.inner_loop
    assert spec.frames_capable and spec.frame_kind == "afsmc_force" and not spec.batchable  # carries its law's kind
    with pytest.raises(ConfigError, match="ideal actuator"):
        registry.make_controller("afsmc-force-fixed", actuator="ideal")
    g = registry.resolve_gains("afsmc-force-fixed")
    assert g.inner is not None and g == registry.resolve_gains("afsmc-force")
    assert InnerGains.keys()[0] == "kF"


# ------------------------------------------------------------------- the step's loops (issue 13)
@njit(cache=True)
def _corner_by_corner(sfull, fc, kc, pc, gauss, seed, state, internals, ffc, fkc, fpc, tw_int, tw_der, fstate,
                      thist, tpos, fint, u_out, status):
    """fixed_force_step as it was before its corner loop was split (docs/performance.md, issue 13,
    thirteenth session): each corner's outer law, stage E and inner loop in turn."""
    p = tpos[0]
    for c in range(4):
        fd = afsmc_outer(sfull, c, fc, kc, pc, gauss, seed, state, internals, status)
        if fpc[FP_EQ_ON] != 0:
            fd = equivalent(c, fd, sfull, ffc, fkc, fpc, fint, status)
        u_out[c] = fixed_inner(c, fd, sfull, ffc, fkc, fpc, seed, tw_int, tw_der, fstate, thist, p, fint, status)
    tpos[0] = p + 1 if p + 1 < thist.shape[1] else 0


@pytest.mark.parametrize("eq", [False, True])
def test_split_corner_loops_equal_the_corner_by_corner_step(eq):
    """fixed_force_step runs its corners stage group by stage group (the outer laws and stage E,
    then inner_head, valve_inversion and inner_tail, each for all four corners): every array it
    writes, sample after sample, equals the corner-by-corner order's (afsmc_outer, equivalent,
    fixed_inner per corner), for the generic step and the generated one, eq on and off, on
    segments of every kind (saturating points, the first sample, the ring wrapping: 340 samples)."""
    from firmware_model.fixed import step_gen
    from firmware_model.fixed.force_loop import fixed_force_step

    gains = load_gains(GAINS_DIR / "afsmc_eq.json") if eq else GAINS
    fx = FixedForceController(gains, inner_gains=None if eq else TRIM)
    assert fx.generated and bool(fx.tables.fpc[FP_EQ_ON]) == eq
    frames = np.concatenate([_segment(40 + i, i % 4) for i in range(17)])
    steps = {"corner_by_corner": _corner_by_corner, "generic": fixed_force_step, "generated": step_gen.fixed_force_step}
    args = fx.sample_args()[2:]  # sfull .. status
    runs = {}
    for name, fn in steps.items():
        fx.reset()
        arrays = [a.copy() for a in args]
        u = np.zeros(4, dtype=np.int64)
        trace = []
        for raw in frames:
            arrays[0][...] = raw
            fn(*arrays[:-1], u, arrays[-1])
            trace.append(np.concatenate([u] + [a.ravel() for a in arrays[1:]]))
        runs[name] = np.array(trace)
    ref = runs.pop("corner_by_corner")
    assert (ref[:, :4] != 0).any()
    for name, tr in runs.items():
        if not np.array_equal(tr, ref):
            k = np.argwhere((tr != ref).any(axis=1))[0][0]
            pytest.fail(f"{name}: sample {k} differs from the corner-by-corner step")
