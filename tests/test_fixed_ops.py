"""firmware_model.fixed.ops against two independent models: exact Fraction arithmetic (written
here, not imported) and APyTypes (an independent bit-true library). Small formats exhaustively,
large formats (25 x 18 -> 48, 32-bit resizes) with hypothesis."""

from fractions import Fraction
import itertools
import math

import apytypes as apy
import numpy as np
import pytest
from hypothesis import assume, given, settings, strategies as st, HealthCheck

from firmware_model.fixed import ops
from firmware_model.fixed.formats import ConfigError, Fmt

QM, OM = apy.QuantizationMode, apy.OverflowMode
RNDS = [ops.RND_HALF_UP, ops.RND_HALF_EVEN, ops.RND_FLOOR, ops.RND_HALF_AWAY, ops.RND_ZERO]
OVFS = [ops.OVF_SAT, ops.OVF_CHECKED, ops.OVF_WRAP]
# Our modes -> APyTypes. Checked against APyTypes' own docstrings: RND is "ties toward +inf",
# RND_INF is "ties away from zero", RND_CONV is "ties to even", TRN is "toward -inf".
APY_Q = {ops.RND_HALF_UP: QM.RND, ops.RND_HALF_EVEN: QM.RND_CONV, ops.RND_FLOOR: QM.TRN,
         ops.RND_HALF_AWAY: QM.RND_INF, ops.RND_ZERO: QM.TRN_ZERO}


# --- independent exact reference -------------------------------------------------------------
def ref_round(t: Fraction, rnd) -> int:
    if rnd == ops.RND_HALF_UP:
        return math.floor(t + Fraction(1, 2))
    if rnd == ops.RND_HALF_EVEN:
        return round(t)  # Python rounds a Fraction half to even
    if rnd == ops.RND_FLOOR:
        return math.floor(t)
    if rnd == ops.RND_HALF_AWAY:
        return (1 if t >= 0 else -1) * math.floor(abs(t) + Fraction(1, 2))
    return math.trunc(t)


def ref_overflow(x: int, fmt, ovf) -> tuple[int, bool]:
    s, i, f = fmt
    lo = -(2 ** (i + f)) if s else 0
    hi = 2 ** (i + f) - 1
    if lo <= x <= hi:
        return x, False
    if ovf == ops.OVF_WRAP:
        n = s + i + f
        x %= 2 ** n
        if s and x >= 2 ** (n - 1):
            x -= 2 ** n
        return x, True
    return min(max(x, lo), hi), True


def ref_quant(v: Fraction, fmt, rnd, ovf) -> tuple[int, bool]:
    """(raw, overflowed) for exact value v into fmt = (signed, int_bits, frac_bits)."""
    return ref_overflow(ref_round(v * Fraction(2) ** fmt[2], rnd), fmt, ovf)


def ref_all(vals, fmt) -> dict:
    """{(rnd, ovf): [raw, ...]} for every mode; each value is scaled and rounded once per rnd."""
    scale = Fraction(2) ** fmt[2]
    out = {(r, o): [] for r in RNDS for o in OVFS}
    for v in vals:
        t = v * scale
        for r in RNDS:
            x = ref_round(t, r)
            for o in OVFS:
                out[(r, o)].append(ref_overflow(x, fmt, o)[0])
    return out


def val(r, fmt) -> Fraction:
    return Fraction(int(r)) / Fraction(2) ** fmt[2]


def all_raws(fmt):
    s, i, f = fmt
    return list(range(-(2 ** (i + f)) if s else 0, 2 ** (i + f)))


def code(fmt):
    return ops.fmt_code(*fmt)


# --- APyTypes side -------------------------------------------------------------------------------
def apy_fmt(fmt):
    """APyTypes is always two's complement and counts the sign bit in int_bits; an unsigned
    format is held with one extra (zero) sign bit."""
    s, i, f = fmt
    return i + 1, f


def apy_array(raws, fmt):
    ib, fb = apy_fmt(fmt)
    n = ib + fb
    return apy.APyFixedArray([int(r) & ((1 << n) - 1) for r in raws], int_bits=ib, frac_bits=fb)


def apy_scalar(raw, fmt):
    ib, fb = apy_fmt(fmt)
    return apy.APyFixed(int(raw) & ((1 << (ib + fb)) - 1), int_bits=ib, frac_bits=fb)


def _signed_bits(p, n):
    return p - (1 << n) if p >> (n - 1) else p


def apy_cast(x, fmt, rnd, ovf):
    """Raws of APyTypes' quantise-then-overflow of x into fmt (x an exact APyFixed[Array]).

    Two casts, because APyTypes 0.5.1's single cast(SAT or WRAP) returns wrong values when the
    source int_bits + target frac_bits exceed 64 (e.g. APyFixed(2**61, int_bits=63, frac_bits=0)
    .cast(int_bits=1, frac_bits=2, overflow=SAT) gives -1.0, not 0.75): first quantise with room
    to spare (no overflow possible), then overflow at the same frac bits (no quantisation).
    """
    s, i, f = fmt
    q = APY_Q[rnd]
    roomy = x.cast(int_bits=max(x.int_bits + 1, 2 - f), frac_bits=f, quantization=q, overflow=OM.WRAP)
    if s or ovf == ops.OVF_WRAP:
        # an n-bit wrap leaves the same bit pattern whether read as signed or unsigned
        ib = i + 1 if s else i
        y = roomy.cast(int_bits=ib, frac_bits=f, quantization=QM.TRN,
                       overflow=OM.WRAP if ovf == ops.OVF_WRAP else OM.SAT)
        n = ib + f
        conv = (lambda p: _signed_bits(p, n)) if s else (lambda p: p)
    else:
        # APyTypes has no unsigned saturation: clip the roomy quantised value here
        n, hi, y = roomy.bits, (1 << (i + f)) - 1, roomy
        conv = lambda p: min(max(_signed_bits(p, n), 0), hi)  # noqa: E731
    bits = y.to_bits()
    return [conv(p) for p in bits] if isinstance(bits, list) else conv(bits)


# --- formats used in the exhaustive sweeps -----------------------------------------------------
# (signed, int_bits, frac_bits); 8-bit for unary ops, 6-bit for binary ops (all pairs).
UN_IN = [(1, 3, 4), (0, 4, 4), (1, -2, 9), (1, 9, -2)]
UN_OUT = [(1, 3, 4), (1, 1, 2), (1, 4, 0), (0, 2, 1), (1, 6, 6), (0, 7, 3), (1, -1, 5), (1, 5, -1)]
BIN_CASES = [  # (a, b, out)
    ((1, 2, 3), (1, 2, 3), (1, 2, 2)),
    ((1, 1, 4), (0, 3, 3), (1, 3, 1)),
    ((0, 3, 3), (1, 0, 5), (0, 2, 4)),
    ((1, 4, 1), (1, -1, 6), (1, 1, 3)),
    ((1, 2, 3), (1, 3, 2), (1, 6, 8)),
]


def check_against_refs(got, want, x_apy, ofmt, rnd, ovf):
    assert list(map(int, got)) == want[(rnd, ovf)], (ofmt, rnd, ovf)
    assert list(map(int, got)) == list(apy_cast(x_apy, ofmt, rnd, ovf)), (ofmt, rnd, ovf)


@pytest.mark.parametrize("ifmt", UN_IN)
def test_resize_exhaustive(ifmt):
    raws = all_raws(ifmt)
    exact = [val(r, ifmt) for r in raws]
    xa = apy_array(raws, ifmt)
    for ofmt in UN_OUT:
        want = ref_all(exact, ofmt)
        for rnd, ovf in itertools.product(RNDS, OVFS):
            got = ops.resize(np.array(raws), code(ifmt), code(ofmt), rnd, ovf, status=ops.new_status())
            check_against_refs(got, want, xa, ofmt, rnd, ovf)


@pytest.mark.parametrize("op", ["neg", "abs"])
@pytest.mark.parametrize("ifmt", UN_IN)
def test_neg_abs_exhaustive(op, ifmt):
    raws = all_raws(ifmt)
    xa = apy_array(raws, ifmt)
    if op == "neg":
        exact, xr, fn = [-val(r, ifmt) for r in raws], -xa, ops.neg
    else:
        exact, xr, fn = [abs(val(r, ifmt)) for r in raws], abs(xa), ops.absolute
    for ofmt in UN_OUT:
        want = ref_all(exact, ofmt)
        for rnd, ovf in itertools.product(RNDS, OVFS):
            got = fn(np.array(raws), code(ifmt), code(ofmt), rnd, ovf, status=ops.new_status())
            check_against_refs(got, want, xr, ofmt, rnd, ovf)


@pytest.mark.parametrize("op", ["add", "sub", "mul"])
@pytest.mark.parametrize("case", BIN_CASES)
def test_binary_exhaustive(op, case):
    fa, fb, fo = case
    pairs = list(itertools.product(all_raws(fa), all_raws(fb)))
    a = np.array([p[0] for p in pairs])
    b = np.array([p[1] for p in pairs])
    A, B = apy_array(a, fa), apy_array(b, fb)
    fn, pyop = {"add": (ops.add, lambda x, y: x + y), "sub": (ops.sub, lambda x, y: x - y),
                "mul": (ops.mul, lambda x, y: x * y)}[op]
    exact = [pyop(val(x, fa), val(y, fb)) for x, y in pairs]
    xr = pyop(A, B)
    want = ref_all(exact, fo)
    for rnd, ovf in itertools.product(RNDS, OVFS):
        got = fn(a, code(fa), b, code(fb), code(fo), rnd, ovf, status=ops.new_status())
        check_against_refs(got, want, xr, fo, rnd, ovf)


SHIFTS = [0, 1, -1, 3, -3, 62, 63, 64, 70, -62, -63, -64, -70, 600, -600, 2**62, -(2**62)]


@pytest.mark.parametrize("ifmt", [(1, 3, 4), (0, 4, 4)])
def test_shift_counts(ifmt):
    raws = all_raws(ifmt)
    outs = [(1, 3, 4), (0, 4, 4), (1, 60, 2), (1, -50, 112), (1, 62, 0), (1, -1, 63)]
    for n, ofmt in itertools.product(SHIFTS, outs):
        # 2^(2^62) cannot be formed; any |n| >= 600 already moves every value of these formats
        # below 2^-300 or above 2^300, far past every output grid and range, so 600 stands in
        ne = max(-600, min(600, n))
        want = ref_all([val(r, ifmt) * Fraction(2) ** ne for r in raws], ofmt)
        for rnd, ovf in itertools.product(RNDS, OVFS):
            got = ops.shift(np.array(raws), code(ifmt), n, code(ofmt), rnd, ovf, status=ops.new_status())
            assert list(map(int, got)) == want[(rnd, ovf)], (n, ofmt, rnd, ovf)


@pytest.mark.parametrize("d", [0, 1, 62, 63, 64, 70])
def test_resize_shift_distances_at_the_int64_edge(d):
    """Frac differences of 0, 62, 63, 64, 70 in both directions, with the extreme raws of
    62-magnitude-bit formats (|raw| up to 2^62), against both references."""
    cases = [((1, 62 - d, d), (1, 62, 0)),    # right shift by d, |raw| up to 2^62
             ((1, 62, 0), (1, 62 - d, d)),    # left shift by d
             ((0, 62 - d, d), (0, 62, 0)),
             ((0, 62, 0), (1, 62 - d, d)),
             ((1, 0, 0), (1, 62 - d, d))]     # the 1-bit format {-1, 0}
    for ifmt, ofmt in cases:
        s, i, f = ifmt
        lo, hi = (-(2 ** (i + f)) if s else 0), 2 ** (i + f) - 1
        near = {-(2 ** max(0, d - 1)), -3, -1, 0, 1, 3, 2 ** max(0, d - 1), 2 ** max(0, d - 1) + 1}
        raws = sorted({lo, lo + 1, hi - 1, hi} | {r for r in near if lo <= r <= hi})
        for r, rnd, ovf in itertools.product(raws, RNDS, OVFS):
            st_ = ops.new_status()
            got = int(ops.fx_resize(r, code(ifmt), code(ofmt), rnd, ovf, st_))
            want, over = ref_quant(val(r, ifmt), ofmt, rnd, ovf)
            assert got == want, (ifmt, ofmt, r, rnd, ovf)
            assert got == apy_cast(apy_scalar(r, ifmt), ofmt, rnd, ovf)
            assert bool(st_[0]) == over


def test_modes_differ_on_the_swept_inputs():
    """The sweeps above contain ties and negative halves, so each pair of rounding modes and
    each pair of overflow modes gives a different answer somewhere (else the tests prove less)."""
    ifmt, ofmt = (1, 3, 4), (1, 1, 2)
    raws = np.array(all_raws(ifmt))
    res = {(r, o): tuple(ops.resize(raws, code(ifmt), code(ofmt), r, o, status=ops.new_status()))
           for r in RNDS for o in OVFS}
    for r1, r2 in itertools.combinations(RNDS, 2):
        assert res[(r1, ops.OVF_SAT)] != res[(r2, ops.OVF_SAT)], (r1, r2)
    assert res[(0, ops.OVF_SAT)] != res[(0, ops.OVF_WRAP)]
    assert res[(0, ops.OVF_SAT)] == res[(0, ops.OVF_CHECKED)]  # same value, different flag


def test_flags_per_element():
    """Overflow is never silent: SAT raises FLAG_SAT, CHECKED FLAG_OVERFLOW, WRAP FLAG_WRAP,
    exactly on the inputs the exact model says overflow, and nothing else."""
    ifmt, ofmt = (1, 3, 4), (1, 1, 2)
    expect_flag = {ops.OVF_SAT: ops.FLAG_SAT, ops.OVF_CHECKED: ops.FLAG_OVERFLOW, ops.OVF_WRAP: ops.FLAG_WRAP}
    n_over = 0
    for r, rnd, ovf in itertools.product(all_raws(ifmt), RNDS, OVFS):
        s = ops.new_status()
        ops.fx_resize(r, code(ifmt), code(ofmt), rnd, ovf, s)
        over = ref_quant(val(r, ifmt), ofmt, rnd, ovf)[1]
        n_over += over
        assert int(s[0]) == (expect_flag[ovf] if over else 0)
    assert n_over > 0
    # the sticky bit survives later clean ops
    s = ops.new_status()
    ops.fx_resize(127, code(ifmt), code(ofmt), 0, ops.OVF_CHECKED, s)
    ops.fx_resize(0, code(ifmt), code(ofmt), 0, ops.OVF_CHECKED, s)
    assert int(s[0]) == ops.FLAG_OVERFLOW


def test_defaults_are_half_up_and_saturate():
    f, o = Fmt("f", True, 3, 4), Fmt("o", True, 1, 0)
    # 0.5 -> 1 (half up), -0.5 -> 0 (half up, not away), 7.9 -> 1 (saturate, not wrap)
    assert ops.resize(8, f, o) == 1
    assert ops.resize(-8, f, o) == 0
    st_ = ops.new_status()
    assert ops.resize(127, f, o, status=st_) == 1 and st_[0] == ops.FLAG_SAT
    assert ops.fx_from_float(0.75, (1, 1, 1)) == 2  # 0.75 = 1.5 LSB -> 2 LSB


def test_bad_input_and_bad_format_are_flagged_never_wrapped():
    f = code((1, 3, 4))
    s = ops.new_status()
    assert ops.fx_resize(1000, f, f, 0, 0, s) == 127 and s[0] == ops.FLAG_BAD_INPUT
    s = ops.new_status()
    assert ops.fx_mul(-1000, f, 1, f, f, 0, 0, s) == -8 and s[0] & ops.FLAG_BAD_INPUT
    # product of 32 and 31 magnitude bits: 63 > 62, refused at run time and by the wrapper
    big, big2 = code((1, 16, 16)), code((1, 16, 15))
    s = ops.new_status()
    assert ops.fx_mul(5, big, 5, big2, big, 0, 0, s) == 0 and s[0] == ops.FLAG_BAD_FORMAT
    with pytest.raises(ConfigError):
        ops.mul(5, big, 5, big2, big)
    ok = code((1, 15, 16))  # 31 + 31 = 62: allowed, and the extreme product 2^62 is exact
    s = ops.new_status()
    assert ops.fx_mul(-(2**31), ok, -(2**31), ok, code((1, 62, 0)), 0, 0, s) == 2**30 and s[0] == 0
    s = ops.new_status()
    assert ops.fx_add(1, code((1, 61, 0)), 1, code((1, 0, 2)), f, 0, 0, s) == 0 and s[0] == ops.FLAG_BAD_FORMAT
    s = ops.new_status()
    assert ops.fx_resize(1, f, f, 9, 0, s) == 0 and s[0] & ops.FLAG_BAD_FORMAT
    s = ops.new_status()
    assert ops.fx_resize(1, -5, f, 0, 0, s) == 0 and s[0] & ops.FLAG_BAD_FORMAT
    with pytest.raises(ConfigError):
        ops.resize(1, f, f, rnd=7)
    with pytest.raises(ConfigError):
        ops.fmt_code(1, 40, 23)
    with pytest.raises(ops.FixedOverflowError):
        ops.resize(127, f, code((1, 1, 2)), ovf=ops.OVF_CHECKED)  # no status array: raises


def test_fx_from_float_and_to_float():
    fmt = (1, 2, 5)
    for x in [0.0, 1 / 64, -1 / 64, 3.999, -4.0, 1 / 3, -2.71828, 2.0**-7, -(2.0**-7)]:
        for rnd in RNDS:
            assert ops.quantize_exact(x, fmt, rnd)[0] == ref_quant(Fraction(x), fmt, rnd, ops.OVF_SAT)[0]
    assert ops.to_float(ops.fx_from_float(-2.71875, fmt), fmt) == -2.71875
    assert ops.fx_to_float(-87, code(fmt)) == -87 / 32
    with pytest.raises(ConfigError):
        ops.fx_from_float(4.0, fmt)  # checked by default: a constant that does not fit is an error
    with pytest.raises(ConfigError):
        ops.fx_from_float(float("nan"), fmt)
    assert list(ops.from_float_array([0.5, -0.25], fmt)) == [16, -8]


# --- large formats with hypothesis ---------------------------------------------------------------
def _fmt_strategy(total):
    """Signed formats of exactly `total` bits with the binary point anywhere (and beyond)."""
    return st.integers(-8, total + 8).map(lambda f: (1, total - 1 - f, f))


def _raw_in(fmt):
    s, i, f = fmt
    lo, hi = (-(2 ** (i + f)) if s else 0), 2 ** (i + f) - 1
    return st.one_of(st.integers(lo, hi), st.sampled_from([lo, hi, 0, -1 if s else 1, lo + 1, hi - 1]))


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data(), fa=_fmt_strategy(25), fb=_fmt_strategy(18), fo_frac=st.integers(-10, 80),
       rnd=st.sampled_from(RNDS), ovf=st.sampled_from(OVFS))
def test_mul_25x18_into_48(data, fa, fb, fo_frac, rnd, ovf):
    fo = (1, 47 - fo_frac, fo_frac)
    a, b = data.draw(_raw_in(fa)), data.draw(_raw_in(fb))
    got = int(ops.fx_mul(a, code(fa), b, code(fb), code(fo), rnd, ovf, ops.new_status()))
    assert got == ref_quant(val(a, fa) * val(b, fb), fo, rnd, ovf)[0]
    assert got == apy_cast(apy_scalar(a, fa) * apy_scalar(b, fb), fo, rnd, ovf)


@settings(max_examples=400, deadline=None)
@given(data=st.data(), fa=_fmt_strategy(32), o_bits=st.integers(1, 63), o_frac=st.integers(-20, 90),
       signed_out=st.booleans(), rnd=st.sampled_from(RNDS), ovf=st.sampled_from(OVFS))
def test_resize_32_bit(data, fa, o_bits, o_frac, signed_out, rnd, ovf):
    s = int(signed_out)
    fo = (s, o_bits - s - o_frac, o_frac)
    assume(not ops.format_problem(*fo))
    r = data.draw(_raw_in(fa))
    got = int(ops.fx_resize(r, code(fa), code(fo), rnd, ovf, ops.new_status()))
    assert got == ref_quant(val(r, fa), fo, rnd, ovf)[0]
    assert got == apy_cast(apy_scalar(r, fa), fo, rnd, ovf)


@settings(max_examples=300, deadline=None)
@given(data=st.data(), fa=_fmt_strategy(32), fb=_fmt_strategy(30), o_frac=st.integers(-5, 45),
       sub=st.booleans(), rnd=st.sampled_from(RNDS), ovf=st.sampled_from(OVFS))
def test_add_sub_32_bit(data, fa, fb, o_frac, sub, rnd, ovf):
    fo = (1, 31 - o_frac, o_frac)
    assume(ops.add_fits(fa, fb))
    a, b = data.draw(_raw_in(fa)), data.draw(_raw_in(fb))
    fn = ops.fx_sub if sub else ops.fx_add
    got = int(fn(a, code(fa), b, code(fb), code(fo), rnd, ovf, ops.new_status()))
    exact = val(a, fa) - val(b, fb) if sub else val(a, fa) + val(b, fb)
    assert got == ref_quant(exact, fo, rnd, ovf)[0]
    xa, xb = apy_scalar(a, fa), apy_scalar(b, fb)
    assert got == apy_cast(xa - xb if sub else xa + xb, fo, rnd, ovf)


def test_quantize_exact_float_path_equals_the_fraction_path():
    """quantize_exact's integer path for float64 inputs (n / 2^k) gives the raw and flags of its
    Fraction path on random values, exact ties (half an LSB) and their neighbours one float ulp
    away, both signs, every rounding and overflow mode, formats with negative and large frac."""
    import math

    rng = np.random.default_rng(8)
    fmts = [(1, 2, 5), (0, 9, 15), (1, 10, 13), (0, -15, 32), (1, 19, -2), (1, 1, 22), (0, 1, 16), (1, 40, 20)]
    n = 0
    for fmt in fmts:
        s, i, f = fmt
        for _ in range(150):
            m = int(rng.integers(-(1 << (i + f + 1)), 1 << (i + f + 1)))
            tie = math.ldexp(m + 0.5, -f)
            cands = [tie, math.nextafter(tie, math.inf), math.nextafter(tie, -math.inf), -tie,
                     float(rng.normal()) * 2.0 ** i, math.ldexp(float(m), -f)]
            for x in cands:
                for rnd in RNDS:
                    for ovf in (ops.OVF_SAT, ops.OVF_CHECKED, ops.OVF_WRAP):
                        assert ops.quantize_exact(x, fmt, rnd, ovf) == ops.quantize_exact(Fraction(x), fmt, rnd, ovf), \
                            (x, fmt, rnd, ovf)
                        n += 1
    assert n > 50000


def test_quantize_exact_array_matches_quantize_exact():
    """ops.quantize_exact_array (the GL weight tables' vectorised path) against quantize_exact one
    value at a time: random values over many scales, exact ties (k + 1/2) 2^-f and their one-ulp
    neighbours (both signs), zeros, -0.0, subnormals, values beyond the format (flags), |v 2^f|
    at and beyond 2^52 (the scalar fallback), f = 0 and unsigned formats, the other modes."""
    from firmware_model.fixed.formats import Fmt

    rng = np.random.default_rng(23)
    fmts = [Fmt("w", True, 1, 22), Fmt("w", True, 10, 13), Fmt("u", False, 3, 21), Fmt("z", True, 20, 0),
            Fmt("n", True, 30, -4), Fmt("b", True, 9, 50)]
    for fm in fmts:
        f = fm.frac_bits
        k = rng.integers(-(1 << 20), 1 << 20, 300)
        ties = np.ldexp(k + 0.5, -f)
        vals = np.concatenate([
            rng.standard_normal(300) * 10.0 ** rng.integers(-8, 4, 300), ties, np.nextafter(ties, np.inf),
            np.nextafter(ties, -np.inf), -ties, [0.0, -0.0, 5e-324, -5e-324, 2.2e-308],
            [fm.max_value, fm.min_value, fm.max_value * 2, fm.min_value * 2 - 1, np.ldexp(1.0, 52 - f),
             np.ldexp(1.0, 52 - f) - np.ldexp(1.0, -f - 1), -np.ldexp(1.0, 53 - f)]])
        for rnd in (ops.RND_HALF_UP, ops.RND_HALF_EVEN, ops.RND_FLOOR):
            inner = vals[np.abs(np.ldexp(vals, f)) < 2.0 ** 51]  # the vectorised path (f >= 0)
            for sub in (inner, vals, vals[-7:], inner[::-1]):
                raw, flags = ops.quantize_exact_array(sub, fm, rnd, ops.OVF_CHECKED)
                want = [ops.quantize_exact(float(v), fm, rnd, ops.OVF_CHECKED) for v in sub]
                assert raw.dtype == np.int64 and flags.dtype == np.int64
                assert [(int(r), int(g)) for r, g in zip(raw, flags)] == want, (fm.short, rnd)
