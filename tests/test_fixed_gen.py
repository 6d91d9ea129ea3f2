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
from firmware_model.fixed.controller import INPUT_RAW_MAX, FixedController
from firmware_model.fixed.force_loop import FULL_INPUT_RAW_MAX, FixedForceController
from firmware_model.fixed.formats import load_table
from firmware_model.gains import GAINS_DIR, load_gains, paper_table_iv

EQ_GAINS = load_gains(GAINS_DIR / "afsmc_eq.json")  # the registry's default for afsmc-eq(-fixed)


def _stimulus(n: int, seed: int, lim=FULL_INPUT_RAW_MAX) -> np.ndarray:
    """(n, 4, 7) raw sensor rows (4, 5 with the legacy lim): heavy-tailed random values, every 7th
    row at the extremes of every input (both signs), every 11th row zero; saturates x_clip, s, fd,
    u, the fades and the guards."""
    rng = np.random.default_rng(seed)
    s = (rng.uniform(-1.0, 1.0, (n, 4, lim.size)) ** 3 * lim * 1.3).astype(np.int64)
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
            sensors = row * np.array([1e-6, 1e-5, 1e-6, 1e-5, 0.02, 1e3, 1e-6])[None, :row.shape[1]] * 1.7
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


def test_generated_legacy_step_bit_identical():
    """afsmc-fixed (the paper's AFSMC + FOPID), default gains, 100 samples with saturation."""
    gen = FixedController(use_generated=True)
    ref = FixedController(use_generated=False)
    assert gen.generated and not ref.generated
    status = _same_trace(gen, ref, _stimulus(100, 4, INPUT_RAW_MAX))
    assert (status[1:7] > 0).sum() >= 4, status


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
    assert not FixedController(table=t).generated and FixedController().generated


def test_inlined_gl_pair_general_loop_in_the_step():
    """The GL pairs are inlined into the generated step (codegen.INLINED_AND_KEPT): with rings holding
    values outside the error's format (state from outside: a tampered ring), the step's copy leaves
    its vectorised path for the general loop, and the bits equal the generic step's on every array
    (the kept pair functions are checked on their own in test_every_glpair_op_matches_the_generic_pair)."""
    gen, ref = _pair(EQ_GAINS)
    stim = _stimulus(90, 21)
    _same_trace(gen, ref, stim[:70])
    rng = np.random.default_rng(22)
    bad = rng.integers(-(1 << 20), 1 << 20, size=gen._thist.shape)
    bad[:, ::3] = rng.integers(-1000, 1000, size=bad[:, ::3].shape)  # in-range taps between
    bad[1] = rng.integers(-1000, 1000, size=bad.shape[1])  # one corner in range: the fast path
    for c in (gen, ref):
        c._thist[...] = bad
        c._status[0] = 0
    status = _same_trace(gen, ref, stim[70:])
    assert status[0] & ops.FLAG_BAD_INPUT, status[0]


def test_sqrt_loop_started_at_the_bound_is_isqrt():
    """OpWriter.isqrt_lines (the restoring square root started at the highest power of 4 below the
    radicand's bound) against math.isqrt (exact): every n up to 2^12, the powers of 4, their
    neighbours and the squares' around them up to the bound, random n; for the shipped sqrt's bound
    and small ones."""
    import math

    rng = np.random.default_rng(23)
    for n_max in (1, 2, 3, 4, 5, 15, 16, 17, 1000, ((1 << 22) - 1) << 20, (1 << 61) + 12345):
        src = "\n".join(["def f(x):"] + codegen.OpWriter.isqrt_lines("x", 0, n_max) + ["    return r, rem"])
        ns = {}
        exec(src, ns)
        f = ns["f"]
        cand = set(range(min(n_max, 1 << 12) + 1))
        k = 1
        while k <= n_max:
            r = math.isqrt(k)
            cand |= {k - 1, k, k + 1, r * r - 1, r * r, r * r + 1, (r + 1) ** 2 - 1}
            k *= 4
        cand |= {n_max, n_max - 1} | {int(x) for x in rng.integers(0, n_max, size=300, endpoint=True)}
        for n in sorted(x for x in cand if 0 <= x <= n_max):
            r = math.isqrt(n)
            assert f(n) == (r, n - r * r), (n_max, n)


def test_cold_hint_is_the_identity_and_marks_every_recording_branch():
    """hints.unlikely returns its boolean (both values, in compiled code); in step_gen.py every
    `if`/`elif` whose body starts by writing status[...] has its test wrapped in it, and no other."""
    import ast

    from numba import njit

    from firmware_model.fixed.hints import unlikely

    @njit
    def pick(x):
        return 1 if unlikely(x > 0) else 2

    assert (pick(1), pick(-1), pick(0)) == (1, 2, 2)
    tree = ast.parse(codegen.OUT_PATH.read_text())
    n_hinted = n_plain = 0
    for node in ast.walk(tree):
        if isinstance(node, ast.If):
            hinted = (isinstance(node.test, ast.Call) and isinstance(node.test.func, ast.Name)
                      and node.test.func.id == "unlikely")
            records = codegen.writes_status(node.body[0])
            # and by the text, independently of the generator's own predicate
            assert records == ast.unparse(node.body[0]).startswith("status["), ast.unparse(node.body[0])
            assert hinted == records, ast.unparse(node).splitlines()[0]
            n_hinted += hinted
            n_plain += not hinted
    assert n_hinted > 500 and n_plain > 20, (n_hinted, n_plain)


def _interleave_src(src):
    import ast

    fd = ast.parse(src).body[0]
    return codegen.interleave_loops(fd, {"K": 3}, loops=(("stage", "i"),))


@pytest.mark.parametrize("body, why", [
    ("    t = 0\n    for stage_1_i in range(4):\n        a[stage_1_i] = t\n        t = a[stage_1_i] + 1\n",
     "read before it is assigned"),                                     # a scalar carried over
    ("    for stage_1_i in range(3):\n        a[stage_1_i + 1] = a[stage_1_i] + 1\n", "share an array cell"),
    ("    for stage_1_i in range(3):\n        b[0] = a[stage_1_i]\n", "share an array cell"),  # same cell written
    ("    for stage_1_i in range(3):\n        if status[0] > 0:\n            a[stage_1_i] = 1\n", "status read"),
    ("    for stage_1_i in range(3):\n        a[stage_1_i] = g(a)\n", "call of g"),
    ("    for stage_1_i in range(3):\n        x = a[stage_1_i]\n        b[x] = 1\n", "depends on a value computed"),
    ("    for stage_1_i in range(3):\n        if a[stage_1_i] > 0:\n            y = 1\n        b[stage_1_i] = y\n",
     "read before it is assigned"),                                     # assigned on one path only
    # the review's four (thirteenth session), each accepted before and wrong when interleaved:
    ("    for stage_1_i in range(2):\n        a[stage_1_i] = 7\n        b[stage_1_i] = a[1]\n",
     "share an array cell"),                                            # a literal index against a loop index
    ("    for stage_1_i in range(2):\n        a[0][stage_1_i] = 7\n        b[stage_1_i] = a[0][1 - stage_1_i]\n",
     "not an array name"),                                              # a subscript of a subscript
    ("    for stage_1_i in range(2):\n        status[0] += a[stage_1_i]\n        status[0] |= 1\n",
     "both"),                                                           # += and |= on one cell
    ("    for stage_1_i in range(2):\n        stage_1_i = stage_1_i + 2\n        b[stage_1_i - 2] = a[stage_1_i]\n",
     "loop variable"),                                                  # the loop variable reassigned
    ("    for stage_1_i in range(2):\n        a[c, stage_1_i] = 7\n        b[stage_1_i] = a[K - 3, 1 - stage_1_i]\n",
     "share an array cell"),                                            # an unknown index part (c) proves nothing
])
def test_interleave_refuses_dependent_iterations(body, why):
    """codegen.check_independent refuses a loop whose iterations depend on each other (a carried
    scalar, a cell one iteration writes and another reads or writes, status read, an impure call,
    an index computed in the loop, a name assigned on one path only)."""
    with pytest.raises(ConfigError, match=why):
        _interleave_src("def f(a, b, status):\n" + body)


def test_interleave_keeps_the_values():
    """An independent loop (a nested loop carrying a scalar it initialises, an if, status updated
    with |= and +=, reads of a read-only array at computed indices) interleaved: run as Python, the
    same arrays as the loop itself on random inputs; the loop is gone (its copies side by side)."""
    import ast

    src = """def f(a, b, g, status):
    for stage_1_i in range(4):
        acc = 0
        for k in range(3):
            v = g[(a[stage_1_i] + k) % 5]
            if v > 2:
                status[0] |= 4
                v = 2
            acc = acc + v * (k + 1)
        b[stage_1_i, 0] = acc
        if acc < 0:
            status[1] += 1
        b[stage_1_i, 1] = a[stage_1_i] - acc + K
"""
    fd, done = _interleave_src(src)
    assert done == 1 and "stage_1_i" not in ast.unparse(fd) and "acc_v3" in ast.unparse(fd)
    ns_a, ns_b = {"K": 3}, {"K": 3}
    exec(src, ns_a)
    exec(ast.unparse(fd), ns_b)
    rng = np.random.default_rng(24)
    for _ in range(50):
        a = rng.integers(-9, 9, 4)
        g = rng.integers(-4, 5, 5)
        outs = []
        for ns in (ns_a, ns_b):
            b, st = np.zeros((4, 2), dtype=np.int64), np.zeros(2, dtype=np.int64)
            ns["f"](a, b, g, st)
            outs.append((b, st))
        assert np.array_equal(outs[0][0], outs[1][0]) and np.array_equal(outs[0][1], outs[1][1])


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
@pytest.mark.parametrize("gains", ["default", "table-iv"])
def test_generated_legacy_step_bit_identical_long(gains):
    """afsmc-fixed: 2000 samples, default gains and Table IV, raw and through the float boundary."""
    g = None if gains == "default" else paper_table_iv()
    gen, ref = FixedController(g, use_generated=True), FixedController(g, use_generated=False)
    _same_trace(gen, ref, _stimulus(2000, 13, INPUT_RAW_MAX))
    gen.reset()
    ref.reset()
    _same_trace(gen, ref, _stimulus(500, 14, INPUT_RAW_MAX), float_boundary=True)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["afsmc-eq-fixed", "afsmc-force-fixed", "afsmc-fixed"])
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


# ---- op by op: every specialised op the generator wrote for formats.toml against the generic op ----
def _fmt_range(code):
    s, i, f = ops.decode(code)
    return (-(1 << (i + f)) if s else 0), (1 << (i + f)) - 1


def _operands(rng, code, proven, n=60):
    """Extremes, zero, random values of the format; just outside it too unless the op takes the
    operand as proven in range (then its clamp was left out)."""
    lo, hi = _fmt_range(code)
    v = [lo, hi, 0, lo + 1, hi - 1] + [int(x) for x in rng.integers(lo, hi, size=n, endpoint=True)]
    if not proven:
        v += [lo - 1, hi + 1, lo - 12345, hi + 12345]
    return v


def _ties(rng, a_code, b_code, d, kind, n=40):
    """Operand pairs whose exact result has remainder 2^(d-1) + e (e = -1, 0, 1) below the output
    grid: the cases every rounding mode decides differently (found by solving modulo 2^d)."""
    if d <= 0:
        return []
    (alo, ahi), (blo, bhi) = _fmt_range(a_code), _fmt_range(b_code)
    _, _, fa = ops.decode(a_code)
    _, _, fb = ops.decode(b_code)
    m = 1 << d
    out = []
    for _ in range(n):
        e = int(rng.integers(-1, 2))
        target = (m >> 1) + e
        b = int(rng.integers(blo, bhi, endpoint=True))
        if kind == "fx_mul":
            if b % 2 == 0:
                b = b + 1 if b < bhi else b - 1
            if b == 0 or not blo <= b <= bhi:
                continue
            a0 = target * pow(b % m, -1, m) % m
        else:  # add/sub: solve for the operand on the finer grid (shift 0 after alignment)
            fm = max(fa, fb)
            sa, sb = fm - fa, fm - fb
            sign = -1 if kind == "fx_sub" else 1
            if sa == 0:
                a0 = (target - sign * (b << sb)) % m
            else:
                a = int(rng.integers(alo, ahi, endpoint=True))
                b0 = ((target - (a << sa)) * sign) % m
                for cand in (b0, b0 - m):
                    if blo <= cand <= bhi:
                        out.append((a, cand))
                continue
        for cand in (a0, a0 - m, a0 + m * int(rng.integers(-(ahi // m) - 1, ahi // m + 1))):
            if alo <= cand <= ahi:
                out.append((cand, b))
    return out


def _generic(kind, codes, rnd, ovf, args, st):
    if kind == "fx_mul":
        return ops.fx_mul(args[0], codes[0], args[1], codes[1], codes[2], rnd, ovf, st)
    if kind in ("fx_add", "fx_sub"):
        f = ops.fx_add if kind == "fx_add" else ops.fx_sub
        return f(args[0], codes[0], args[1], codes[1], codes[2], rnd, ovf, st)
    return getattr(ops, kind)(args[0], codes[0], codes[1], rnd, ovf, st)


def test_every_specialised_op_matches_the_generic_op():
    """Each op written for formats.toml (run as plain Python: its integers never leave int64 by the
    generator's proofs) against the generic njit op on extremes, out-of-range operands (clamps),
    random values and rounding ties (remainder half - 1, half, half + 1): result and flags."""
    from firmware_model.fixed import lut

    gen = codegen.Generator(load_table())
    gen.run()
    rng = np.random.default_rng(5)
    env = {n: getattr(ops, n) for n in dir(ops) if n.startswith("FLAG_")}
    env.update(bit_length=lut.bit_length, isqrt_rem=lut.isqrt_rem)
    seed = lut.build_recip(7, 2).seed
    gauss = codegen.force_tables.build_force_tables().outer.gauss
    n_ops = n_ties = 0
    for name, meta in gen.ops.meta.items():
        src = gen.op_sources[name]
        ns = dict(env)
        exec("\n".join(src.splitlines()[1:]), ns)  # without the njit decorator
        fn = ns[name]
        kind, codes, rnd, ovf, proven = meta[:5]
        cases = []
        if kind in ("fx_mul", "fx_add", "fx_sub"):
            a_v, b_v = _operands(rng, codes[0], proven[0]), _operands(rng, codes[1], proven[1])
            cases = [(a, b) for a, b in zip(a_v, b_v[::-1])] + [(a, b) for a in a_v[:5] for b in b_v[:5]]
            _, _, fa = ops.decode(codes[0])
            _, _, fb = ops.decode(codes[1])
            _, _, fo = ops.decode(codes[2])
            d = (fa + fb - fo) if kind == "fx_mul" else (max(fa, fb) - fo)
            ties = _ties(rng, codes[0], codes[1], d, kind)
            n_ties += len(ties)
            cases += ties
        elif kind in ("fx_resize", "fx_neg", "fx_abs"):
            cases = [(a,) for a in _operands(rng, codes[0], proven[0])]
            _, _, fa = ops.decode(codes[0])
            _, _, fo = ops.decode(codes[1])
            d = fa - fo
            lo, hi = _fmt_range(codes[0])
            if d > 0:
                for _ in range(40):
                    r = (int(rng.integers(lo >> d, hi >> d, endpoint=True)) << d) + (1 << (d - 1)) + int(rng.integers(-1, 2))
                    if lo <= r <= hi:
                        cases.append((r,))
                        n_ties += 1
        for args in cases:
            st_a, st_b = ops.new_status(), ops.new_status()
            if kind in ("gauss_mu", "recip", "sqrt_fx"):
                continue
            got = fn(*args, st_a)
            want = _generic(kind, codes, rnd, ovf, args, st_b)
            assert (got, int(st_a[0])) == (int(want), int(st_b[0])), (name, args)
        if kind == "recip":
            for (x,) in [(a,) for a in _operands(rng, codes[0], proven[0], n=300)]:
                st_a, st_b = ops.new_status(), ops.new_status()
                got = fn(x, seed, st_a)
                want = lut.recip(x, codes[0], codes[1], seed, meta[5], rnd, ovf, st_b)
                assert (got, int(st_a[0])) == (int(want), int(st_b[0])), (name, x)
        elif kind == "sqrt_fx":
            for x in _operands(rng, codes[0], proven[0], n=300):
                st_a, st_b = ops.new_status(), ops.new_status()
                got = fn(x, st_a)
                want = lut.sqrt_fx(x, codes[0], codes[1], rnd, ovf, st_b)
                assert (got, int(st_a[0])) == (int(want), int(st_b[0])), (name, x)
        elif kind == "gauss_mu":
            xs = _operands(rng, codes[0], proven[0], n=100)
            for x, c in zip(xs, xs[::-1]):
                for inv_w in (0, 4, 7, -1, 9):
                    st_a, st_b = ops.new_status(), ops.new_status()
                    got = fn(x, c, inv_w, gauss, st_a)
                    shift = meta[2]  # gauss's meta holds its shift where the others hold rnd
                    want = lut.gauss_mu(x, c, inv_w, codes[0], codes[1], shift, gauss, st_b)
                    assert (got, int(st_a[0])) == (int(want), int(st_b[0])), (name, x, c, inv_w)
        n_ops += 1
    assert n_ops >= 80 and n_ties >= 500, (n_ops, n_ties)


def _gl_cases(rng, e, wa, wb, acc_hi):
    """(hist, pos, w_a, w_b) cases for a glpair op: in range at every ring position (the vectorised
    path), at the formats' extremes, one operand one past its limit (each of e, w_a, w_b: the general
    loop), L < H, L beyond the length the vectorised path proves (with partial sums that leave the
    accumulator), and failed preconditions (the generic pair)."""
    (elo, ehi), (alo, ahi), (blo, bhi) = _fmt_range(e), _fmt_range(wa), _fmt_range(wb)

    def ring(h, lo=elo, hi=ehi):
        return rng.integers(lo, hi, size=h, endpoint=True).astype(np.int64)

    def weights(n):
        return (rng.integers(alo, ahi, size=n, endpoint=True).astype(np.int64),
                rng.integers(blo, bhi, size=n, endpoint=True).astype(np.int64))

    cases = []
    for h, n in ((64, 64), (64, 40), (7, 7), (1, 1)):
        for pos in range(h):
            cases.append((ring(h), pos, *weights(n)))
    ext = np.array([elo, ehi] * 32, dtype=np.int64)
    cases.append((ext, 5, np.full(64, alo, dtype=np.int64), np.full(64, bhi, dtype=np.int64)))
    cases.append((ext, 63, np.full(64, ahi, dtype=np.int64), np.full(64, blo, dtype=np.int64)))
    for pos in (0, 17, 63):
        for which, bad in (("e", ehi + 1), ("e", elo - 1), ("e", 1 << 40), ("a", ahi + 1), ("a", alo - 1),
                           ("b", bhi + 1), ("b", blo - 1), ("b", -(1 << 35))):
            h = ring(64)
            w_a, w_b = weights(64)
            j = int(rng.integers(0, 64))
            {"e": h, "a": w_a, "b": w_b}[which][j] = bad
            cases.append((h, pos, w_a, w_b))
    # beyond the proven length: max-magnitude operands of one sign, so the partial sums leave 48 bits
    long = acc_hi // ((ehi + 1) * (max(ahi, bhi) + 1)) + 1
    for pos in (0, long // 2):
        cases.append((np.full(long, elo, dtype=np.int64), pos, np.full(long, alo, dtype=np.int64),
                      np.full(long, blo, dtype=np.int64)))
        cases.append((ring(long), pos, *weights(long)))
    # a partial sum leaves the accumulator, the sum does not (the flag from gl_partial_sum_leaves alone)
    n = 2 * long + 2
    w = np.where(np.arange(n) <= long, alo, ahi).astype(np.int64)
    cases.append((np.full(n, elo, dtype=np.int64), n - 1, w, w.copy() if (alo, ahi) == (blo, bhi) else
                  np.where(np.arange(n) <= long, blo, bhi).astype(np.int64)))
    h = ring(64)
    w_a, w_b = weights(64)
    cases += [(h, -1, w_a, w_b), (h, 64, w_a, w_b), (h, 3, w_a, w_b[:63]), (h[:32], 3, w_a, w_b)]
    return cases, long


def test_every_glpair_op_matches_the_generic_pair():
    """Each GL pair written for formats.toml (the compiled op in step_gen, what the step calls)
    against lut.gl_mac_pair: both values and the flags, on the cases of _gl_cases. The shipped
    table's pairs take the vectorised path (the source has it) and the general loop is reached too."""
    from firmware_model.fixed import lut

    gen = codegen.Generator(load_table())
    gen.run()
    assert len(gen.ops.gl_meta) >= 2
    rng = np.random.default_rng(11)
    for name, ((e, wa, wb, oa, ob), acc_bits, rnd, ovf) in gen.ops.gl_meta.items():
        assert "ok = (eo >> " in gen.op_sources[name], f"{name}: no vectorised path"
        fn = getattr(step_gen, name)
        cases, long = _gl_cases(rng, e, wa, wb, (1 << (acc_bits - 1)) - 1)
        flags = 0
        for hist, pos, w_a, w_b in cases:
            st_a, st_b = ops.new_status(), ops.new_status()
            got = fn(hist, pos, w_a, w_b, st_a)
            want = lut.gl_mac_pair(hist, pos, w_a, w_b, e, wa, wb, oa, ob, acc_bits, rnd, ovf, st_b)
            assert (tuple(int(x) for x in got), int(st_a[0])) == (tuple(int(x) for x in want), int(st_b[0])), (
                name, hist.size, pos, w_a.size)
            flags |= int(st_b[0])
        assert flags & ops.FLAG_BAD_INPUT and flags & ops.FLAG_OVERFLOW, (name, flags)


def test_generator_refuses_an_interleaved_loop_it_no_longer_finds(monkeypatch):
    """A loop listed in INTERLEAVED_LOOPS that the generator does not interleave (renamed, or
    unrolled because its formats differ) is an error, not a silently slower step."""
    monkeypatch.setattr(codegen, "INTERLEAVED_LOOPS", codegen.INTERLEAVED_LOOPS + (("fuzzy_basis", "zz"),))
    with pytest.raises(ConfigError, match="lists fuzzy_basis/zz, which no entry"):
        codegen.generate()
    monkeypatch.setattr(codegen, "INTERLEAVED_LOOPS", (("no_such_stage", "i"),))
    with pytest.raises(ConfigError, match="not a kernel function"):
        codegen.generate()


def test_a_process_may_prefer_the_generic_step():
    """prefer_generated_step(False) makes use_generated=None mean the generic step (what afsmc demo's
    workers run); an explicit use_generated still wins; the call returns the previous setting."""
    from firmware_model.fixed.controller import prefer_generated_step

    old = prefer_generated_step(False)
    try:
        assert old is None
        assert not FixedForceController(EQ_GAINS).generated and not FixedController(load_gains(GAINS_DIR / "tuned_afsmc.json")).generated
        assert FixedForceController(EQ_GAINS, use_generated=True).generated
    finally:
        assert prefer_generated_step(old) is False
    assert FixedForceController(EQ_GAINS).generated
