"""Fixed-point building blocks: each against float64 / exact truth with its documented bound, and
bit for bit against an independent Python-integer re-implementation written here."""

from fractions import Fraction
import math

import numpy as np
import pytest

from firmware_model.fixed import lut, ops
from firmware_model.fixed.formats import ConfigError, Fmt

HALF = Fraction(1, 2)
RNDS = [ops.RND_HALF_UP, ops.RND_HALF_EVEN, ops.RND_FLOOR, ops.RND_HALF_AWAY, ops.RND_ZERO]


def ref_quant(v: Fraction, fmt: Fmt, rnd=ops.RND_HALF_UP, ovf=ops.OVF_SAT) -> int:
    t = v * Fraction(2) ** fmt.frac_bits
    x = {ops.RND_HALF_UP: lambda: math.floor(t + HALF), ops.RND_HALF_EVEN: lambda: round(t),
         ops.RND_FLOOR: lambda: math.floor(t), ops.RND_ZERO: lambda: math.trunc(t),
         ops.RND_HALF_AWAY: lambda: (1 if t >= 0 else -1) * math.floor(abs(t) + HALF)}[rnd]()
    lo, hi = fmt.min_raw, fmt.max_raw
    if lo <= x <= hi:
        return x
    assert ovf != ops.OVF_WRAP
    return min(max(x, lo), hi)


def test_bit_length():
    vals = [0, 1, 2, 3, 4, 7, 8, 255, 256, 2**31 - 1, 2**31, 2**32, 2**62 - 1, 2**62, 2**63 - 1]
    rng = np.random.default_rng(1)
    vals += [int(v) for v in rng.integers(0, 2**62, 2000)] + [int(v) >> int(s) for v, s in
                                                             zip(rng.integers(0, 2**62, 2000), rng.integers(0, 62, 2000))]
    for v in vals:
        assert lut.bit_length(v) == v.bit_length(), v


# --- Gaussian membership ---------------------------------------------------------------------------
def py_gauss(x, c, inv_w, shift, table):
    d = abs(x - c) * inv_w
    i, t = divmod(d, 2**shift)
    if i >= len(table) - 1:
        return 0
    return table[i] + math.floor(Fraction((table[i + 1] - table[i]) * t, 2**shift) + HALF)


GAUSS_CASES = [  # (x_fmt, w_fmt, out_fmt, log2_step, log2_dmax, 1/w)
    (Fmt("x", True, 1, 14), Fmt("iw", False, 3, 0), Fmt("mu", False, 1, 16), -8, 2, 4),   # the controller's
    (Fmt("x", True, 2, 9), Fmt("iw", False, 2, 0), Fmt("mu", False, 0, 12), -4, 2, 3),    # coarse, 1.0 saturates
    (Fmt("x", True, 1, 10), Fmt("iw", False, 2, 4), Fmt("mu", False, 1, 14), -6, 2, 2.5),  # fractional 1/w
]


@pytest.mark.parametrize("case", GAUSS_CASES, ids=["s1.14-h2^-8", "s2.9-h2^-4", "s1.10-w0.4"])
def test_gauss_exhaustive(case):
    xf, wf, of, l2h, l2d, inv_w = case
    g = lut.build_gauss_lut(xf, wf, of, log2_step=l2h, log2_dmax=l2d)
    h = 2.0**l2h
    # the table, independently: T_i = round_half_up(exp(-(i h)^2) 2^F), saturated
    want_table = [min(math.floor(Fraction(math.exp(-(i * h) ** 2)) * 2**of.frac_bits + HALF), of.max_raw)
                  for i in range(2 ** (l2d - l2h) + 1)]
    assert list(g.table) == want_table
    iw = wf.quantize(inv_w)
    assert wf.exact(iw) == Fraction(inv_w)  # exact 1/w, so the bound applies to the true mu
    xs = np.arange(xf.min_raw, xf.max_raw + 1)
    table = [int(v) for v in g.table]
    worst = 0.0
    for c in (-1.0, -0.5, 0.0, 0.5, 1.0):
        cr = xf.quantize(c)
        st = ops.new_status()
        mu = g.mu(xs, cr, iw, status=st)
        assert st[0] == 0
        truth = np.exp(-(((xs - cr) * 2.0**-xf.frac_bits) * inv_w) ** 2)
        err = np.abs(mu * 2.0**-of.frac_bits - truth)
        worst = max(worst, float(err.max()))
        assert err.max() <= g.bound * (1 + 1e-12), (c, err.max(), g.bound)
        if c in (-1.0, 0.5):  # bit for bit against the Python re-implementation (every input)
            assert [py_gauss(int(x), cr, iw, g.shift, table) for x in xs] == list(mu)
        # symmetric about c, non-increasing in |x - c|, 0 beyond d_max
        d = np.abs(xs - cr)
        by_d = {}
        for di, m in zip(d, mu):
            by_d.setdefault(int(di), set()).add(int(m))
        assert all(len(v) == 1 for v in by_d.values())
        ds = sorted(by_d)
        assert all(next(iter(by_d[a])) >= next(iter(by_d[b])) for a, b in zip(ds, ds[1:]))
        assert np.all(mu[d * iw * 2.0**-(xf.frac_bits + wf.frac_bits) >= g.d_max] == 0)
    # the bound is not vacuous: the measured worst case comes within a factor 2 of it
    assert worst > 0.5 * g.bound, (worst, g.bound)


def test_gauss_builder_refuses_bad_widths():
    x, o = Fmt("x", True, 1, 14), Fmt("mu", False, 1, 16)
    with pytest.raises(ConfigError):
        lut.build_gauss_lut(x, Fmt("iw", True, 3, 0), o)  # signed 1/w
    with pytest.raises(ConfigError):
        lut.build_gauss_lut(Fmt("x", True, 1, 4), Fmt("iw", False, 3, 0), o, log2_step=-8)  # finer than input
    with pytest.raises(ConfigError):
        lut.build_gauss_lut(Fmt("x", True, 20, 30), Fmt("iw", False, 3, 10), o)  # |x-c|/w beyond int64


def test_gauss_flags_out_of_format_inputs():
    x, w, o = Fmt("x", True, 1, 14), Fmt("iw", False, 3, 0), Fmt("mu", False, 1, 16)
    g = lut.build_gauss_lut(x, w, o)
    st = ops.new_status()
    assert lut.gauss_mu(x.max_raw + 5, 0, 4, x.code, w.code, g.shift, g.table, st) == \
        lut.gauss_mu(x.max_raw, 0, 4, x.code, w.code, g.shift, g.table, ops.new_status())
    assert st[0] == ops.FLAG_BAD_INPUT


# --- reciprocal ---------------------------------------------------------------------------------
def py_recip(x, x_fmt, out_fmt, seed, iterations, rnd=ops.RND_HALF_UP):
    a = abs(x)
    L = a.bit_length()
    m = a * 2 ** (31 - L) if L <= 31 else a // 2 ** (L - 31)
    s = len(seed).bit_length() - 1
    y = seed[m // 2 ** (30 - s) - 2**s]
    for _ in range(iterations):
        e = math.floor(Fraction(2**62 - m * y, 2**31) + HALF)
        y = math.floor(Fraction(y * e, 2**30) + HALF)
    if x < 0:
        y = -y
    return ref_quant(Fraction(y, 1) * Fraction(2) ** (x_fmt.frac_bits - 30 - L), out_fmt, rnd)


def test_recip_seed_table():
    r = lut.build_recip(seed_bits=7)
    for j, t in enumerate(r.seed):
        a, b = Fraction(128 + j, 256), Fraction(129 + j, 256)
        assert t == math.floor(2 / (a + b) * 2**30 + HALF)


@pytest.mark.parametrize("rnd", [ops.RND_HALF_UP, ops.RND_FLOOR])
def test_recip_exhaustive_16_bit(rnd):
    xf, of = Fmt("x", True, 3, 12), Fmt("r", True, 13, 16)
    r = lut.build_recip()
    xs = np.array([v for v in range(xf.min_raw, xf.max_raw + 1) if v != 0])
    st = ops.new_status()
    got = r(xs, xf, of, rnd=rnd, ovf=ops.OVF_CHECKED, status=st)
    assert st[0] == 0
    exact = 1.0 / (xs * 2.0**-12)
    err = np.abs(got * 2.0**-16 - exact)
    bound = np.array([r.bound(e, of, rnd) for e in exact])
    assert np.all(err <= bound * (1 + 1e-9)), float((err / bound).max())
    sel = xs[::7]  # bit for bit on every 7th input (the pure-Python model is slow)
    seed = [int(v) for v in r.seed]
    assert [py_recip(int(x), xf, of, seed, 2, rnd) for x in sel] == list(got[::7])


def test_recip_mantissa_dense_sweep():
    """y = 1/m for m in [1/2, 1) as raw: u0.31 input and u2.30 output make the kernel return y.
    Measured relative error of y against the exact 1/m must sit under rel_bound, and for a short
    seed + one iteration (error dominated by eps0^2) come close to it."""
    xf, of = Fmt("m", False, 0, 31), Fmt("y", False, 2, 30)
    rng = np.random.default_rng(7)
    for seed_bits, iters, tight in [(7, 2, False), (4, 1, True), (6, 1, True)]:
        r = lut.build_recip(seed_bits, iters)
        edges = [(2**seed_bits + j) << (30 - seed_bits) for j in range(2**seed_bits)]
        ms = np.unique(np.concatenate([rng.integers(2**30, 2**31, 200_000), edges, np.array(edges) - 1,
                                       np.array(edges) + 1, [2**30, 2**31 - 1]]))
        ms = ms[(ms >= 2**30) & (ms < 2**31)]
        st = ops.new_status()
        y = r(ms, xf, of, status=st)
        assert st[0] == 0
        rel = np.abs((y.astype(object) * ms.astype(object) - 2**61)).max() / 2**61
        assert rel <= r.rel_bound, (seed_bits, iters, float(rel), r.rel_bound)
        if tight:
            assert rel > 0.5 * r.rel_bound, (seed_bits, iters, float(rel), r.rel_bound)


def test_recip_wide_input_truncation_path():
    """|x| with more than 31 significant bits (mantissa truncated): within bound, bit for bit."""
    xf, of = Fmt("x", True, 20, 20), Fmt("r", True, 21, 40)
    r = lut.build_recip()
    rng = np.random.default_rng(3)
    xs = rng.integers(xf.min_raw, xf.max_raw, 3000)
    xs = np.concatenate([xs, [xf.min_raw, xf.max_raw, 2**31, -(2**31) - 1, 2**40 - 1]])
    xs = xs[xs != 0]
    st = ops.new_status()
    got = r(xs, xf, of, status=st)
    seed = [int(v) for v in r.seed]
    for x, g in zip(xs, got):
        exact = Fraction(2**20, int(x))
        assert abs(of.exact(int(g)) - exact) <= Fraction(r.bound(float(exact), of)) * (1 + Fraction(1, 10**9))
        assert g == py_recip(int(x), xf, of, seed, 2)


def test_recip_zero_and_overflow_are_flagged():
    xf, of = Fmt("x", True, 3, 12), Fmt("r", True, 3, 20)
    r = lut.build_recip()
    st = ops.new_status()
    assert lut.recip(0, xf.code, of.code, r.seed, 2, 0, ops.OVF_CHECKED, st) == of.max_raw
    assert st[0] == ops.FLAG_DIV_ZERO
    st = ops.new_status()
    assert lut.recip(1, xf.code, of.code, r.seed, 2, 0, ops.OVF_CHECKED, st) == of.max_raw  # 1/2^-12 = 4096 > 8
    assert lut.recip(-1, xf.code, of.code, r.seed, 2, 0, ops.OVF_CHECKED, st) == of.min_raw
    assert st[0] == ops.FLAG_OVERFLOW
    with pytest.raises(ops.FixedOverflowError):
        r(0, xf, of)
    with pytest.raises(ConfigError):
        lut.build_recip(seed_bits=0)


# --- Grunwald-Letnikov MAC -----------------------------------------------------------------------
def gl_weights(a, n, h=1e-3):
    """w_0 = 1, w_j = (1 - (1 + a)/j) w_{j-1}, times h^-a (MODEL.md section 2)."""
    w = [1.0]
    for j in range(1, n):
        w.append((1.0 - (1.0 + a) / j) * w[-1])
    return np.array(w) * h ** (-a)


def py_mac(hist, pos, w_raw, e_fmt, w_fmt, out_fmt, rnd):
    H = len(hist)
    acc = sum(int(w_raw[j]) * int(hist[(pos - j) % H]) for j in range(len(w_raw)))
    assert abs(acc) < 2**47
    return ref_quant(Fraction(acc, 2 ** (e_fmt.frac_bits + w_fmt.frac_bits)), out_fmt, rnd)


@pytest.mark.parametrize("e_bits, w_bits", [(25, 18), (18, 25)])
@pytest.mark.parametrize("alpha", [0.7, -0.5, 0.3])
def test_gl_mac_against_exact_and_python(alpha, e_bits, w_bits):
    L, H = 512, 600
    wf = gl_weights(alpha, L)
    e_fmt = Fmt("e", True, 2, e_bits - 3)
    w_fmt = lut.weight_format("w", wf, w_bits)  # signed, fewest int bits
    out_fmt = Fmt("u", True, 11, 24)
    mac = lut.build_gl_mac(wf, e_fmt, w_fmt, out_fmt)
    assert mac.worst_acc < 2**47
    dw = [w_fmt.exact(int(mac.weights[j])) - Fraction(float(wf[j])) for j in range(L)]
    rng = np.random.default_rng(11)
    for trial, pos in enumerate([0, 5, H - 1, 299]):
        hist = rng.integers(e_fmt.min_raw, e_fmt.max_raw + 1, H)
        if trial == 1:  # adversarial: every error sample at full scale against its weight's error
            for j in range(L):
                hist[(pos - j) % H] = e_fmt.min_raw if dw[j] > 0 else e_fmt.max_raw
        st = ops.new_status()
        for rnd in RNDS:
            got = lut.gl_mac(hist, pos, mac.weights, *mac.codes, 48, rnd, ops.OVF_CHECKED, st)
            assert got == py_mac(hist, pos, mac.weights, e_fmt, w_fmt, out_fmt, rnd)
        assert st[0] == 0
        got = lut.gl_mac(hist, pos, mac.weights, *mac.codes, 48, ops.RND_HALF_UP, ops.OVF_CHECKED, st)
        es = [e_fmt.exact(int(hist[(pos - j) % H])) for j in range(L)]
        truth = sum(Fraction(float(wf[j])) * es[j] for j in range(L))
        err = abs(out_fmt.exact(int(got)) - truth)
        tight = sum(abs(dw[j]) * abs(es[j]) for j in range(L))
        assert err <= tight + Fraction(out_fmt.resolution) / 2
        assert err <= Fraction(mac.bound)
        if trial == 1:  # the documented bound is attained (up to the final half LSB)
            assert err >= Fraction(mac.bound) * Fraction(9, 10) - Fraction(out_fmt.resolution)


def test_weight_format_is_minimal():
    for wmax in [0.3, 1.0, 1.9999999, 125.9, 0.031]:
        f = lut.weight_format("w", [wmax, -wmax / 2])
        assert f.total_bits == 18
        assert ops.quantize_exact(wmax, f)[1] == 0
        if f.int_bits > 0:
            smaller = Fmt("w", True, f.int_bits - 1, f.frac_bits + 1)
            assert ops.quantize_exact(wmax, smaller)[1] != 0


def test_gl_mac_accumulator_overflow_is_refused_and_flagged():
    e_fmt, w_fmt, out_fmt = Fmt("e", True, 2, 22), Fmt("w", True, 17, 0), Fmt("u", True, 30, 20)
    L = 512
    big = np.full(L, float(w_fmt.max_raw))
    with pytest.raises(ConfigError, match="48-bit"):
        lut.build_gl_mac(big, e_fmt, w_fmt, out_fmt)  # 512 * 2^17 * 2^24 = 2^50 worst case
    with pytest.raises(ConfigError, match="multiplier"):
        lut.build_gl_mac(big[:4], Fmt("e", True, 4, 22), w_fmt, out_fmt)  # 27 x 18
    w = np.full(L, w_fmt.max_raw, dtype=np.int64)
    hist = np.full(L, e_fmt.max_raw, dtype=np.int64)
    st = ops.new_status()
    got = lut.gl_mac(hist, 0, w, e_fmt.code, w_fmt.code, out_fmt.code, 48, 0, ops.OVF_CHECKED, st)
    assert st[0] & ops.FLAG_OVERFLOW
    assert got == ref_quant(Fraction(L * w_fmt.max_raw * e_fmt.max_raw, 2**22), out_fmt)  # still exact, flagged
    st = ops.new_status()
    hist[:] = 1  # small errors: the same weights never leave 48 bits
    lut.gl_mac(hist, 0, w, e_fmt.code, w_fmt.code, out_fmt.code, 48, 0, ops.OVF_CHECKED, st)
    assert st[0] == 0
    st = ops.new_status()
    assert lut.gl_mac(hist[:10], 0, w, e_fmt.code, w_fmt.code, out_fmt.code, 48, 0, 0, st) == 0
    assert st[0] == ops.FLAG_BAD_FORMAT  # more weights than history


def py_mac_definition(hist, pos, w, e_fmt, w_fmt, out_fmt, acc_bits, rnd):
    """gl_mac's definition sample by sample: (result, flags). Operands outside their formats are
    clamped (FLAG_BAD_INPUT), every partial sum, newest first, is tested against the signed
    acc_bits accumulator (FLAG_OVERFLOW), the sum is rounded into out_fmt (checked)."""
    flags, acc = 0, 0
    lo_hi = lambda f: (f.min_raw, f.max_raw)  # noqa: E731
    for j in range(len(w)):
        ops_ = []
        for v, f in ((int(w[j]), w_fmt), (int(hist[(pos - j) % len(hist)]), e_fmt)):
            lo, hi = lo_hi(f)
            if not lo <= v <= hi:
                flags |= ops.FLAG_BAD_INPUT
            ops_.append(min(max(v, lo), hi))
        acc += ops_[0] * ops_[1]
        if not -(2 ** (acc_bits - 1)) <= acc < 2 ** (acc_bits - 1):
            flags |= ops.FLAG_OVERFLOW
    t = Fraction(acc, 2 ** (e_fmt.frac_bits + w_fmt.frac_bits))
    x = ref_quant(t, out_fmt, rnd, ops.OVF_SAT)
    if x != ref_quant(t, Fmt("wide", True, 62 - out_fmt.frac_bits, out_fmt.frac_bits), rnd):
        flags |= ops.FLAG_OVERFLOW
    return x, flags


def test_gl_mac_and_pair_flags_follow_the_per_sample_definition():
    """gl_mac's single pass (bounded partial sums, branch-free clamps) and gl_mac_pair's fused
    lanes against the sample-by-sample definition: partial sums that leave a narrow accumulator
    and come back (flagged though the total fits), operands outside their formats, every ring
    wrap position; the pair equals its two gl_mac calls in values and flags, also when one lane's
    precondition fails."""
    e_fmt, w_fmt, out_fmt = Fmt("e", True, 3, 12), Fmt("w", True, 5, 12), Fmt("u", True, 12, 12)
    w2_fmt = Fmt("w2", True, 3, 16)
    rng = np.random.default_rng(5)
    H, acc_bits = 37, 34
    cases = []
    for L in (1, 5, 36, 37):
        for pos in (0, 1, 17, H - 1):
            hist = rng.integers(e_fmt.min_raw, e_fmt.max_raw + 1, H)
            w = rng.integers(w_fmt.min_raw, w_fmt.max_raw + 1, L)
            cases.append((hist, pos, w))
            # leave and come back: full-scale products of one sign, then of the other
            ud = np.where(np.arange(L) < L // 2, w_fmt.max_raw, w_fmt.min_raw)
            cases.append((np.full(H, e_fmt.max_raw), pos, ud))
            bad = hist.copy()
            bad[(pos - L // 2) % H] = e_fmt.max_raw + 5  # outside e's format
            wb = w.copy()
            wb[L - 1] = w_fmt.min_raw - 3
            cases.append((bad, pos, wb))
    seen = 0
    for hist, pos, w in cases:
        hist = np.ascontiguousarray(hist, dtype=np.int64)
        w = np.ascontiguousarray(w, dtype=np.int64)
        for rnd in (ops.RND_HALF_UP, ops.RND_FLOOR):
            st = ops.new_status()
            got = lut.gl_mac(hist, pos, w, e_fmt.code, w_fmt.code, out_fmt.code, acc_bits, rnd, ops.OVF_CHECKED, st)
            assert (int(got), int(st[0])) == py_mac_definition(hist, pos, w, e_fmt, w_fmt, out_fmt, acc_bits, rnd)
            seen |= int(st[0])
            # the second lane in another weight format, one weight outside it
            w2 = np.ascontiguousarray(np.clip(w[::-1] * 3, w2_fmt.min_raw, w2_fmt.max_raw), dtype=np.int64)
            w2[len(w2) // 3] = w2_fmt.max_raw + 2
            st2 = ops.new_status()
            pair = lut.gl_mac_pair(hist, pos, w, w2, e_fmt.code, w_fmt.code, w2_fmt.code, out_fmt.code, e_fmt.code,
                                   acc_bits, rnd, ops.OVF_CHECKED, st2)
            a = py_mac_definition(hist, pos, w, e_fmt, w_fmt, out_fmt, acc_bits, rnd)
            b = py_mac_definition(hist, pos, w2, e_fmt, w2_fmt, e_fmt, acc_bits, rnd)
            assert (int(pair[0]), int(pair[1]), int(st2[0])) == (a[0], b[0], a[1] | b[1])
    assert seen & ops.FLAG_OVERFLOW and seen & ops.FLAG_BAD_INPUT
    # one lane's precondition fails (a 62-bit product): that lane is 0 and flags BAD_FORMAT, the other runs
    hist, w = np.ascontiguousarray(cases[0][0], dtype=np.int64), np.ascontiguousarray(cases[0][2], dtype=np.int64)
    wide = Fmt("wide", True, 40, 10)
    st = ops.new_status()
    pair = lut.gl_mac_pair(hist, 0, w, w, e_fmt.code, wide.code, w_fmt.code, out_fmt.code, out_fmt.code, acc_bits,
                           ops.RND_HALF_UP, ops.OVF_CHECKED, st)
    ref = py_mac_definition(hist, 0, w, e_fmt, w_fmt, out_fmt, acc_bits, ops.RND_HALF_UP)
    assert (int(pair[0]), int(pair[1])) == (0, ref[0]) and int(st[0]) == ops.FLAG_BAD_FORMAT | ref[1]


def test_ring_push():
    hist = np.zeros(4, dtype=np.int64)
    pos = np.array([0], dtype=np.int64)
    newest = [lut.ring_push(hist, pos, v) for v in range(1, 7)]
    assert newest == [0, 1, 2, 3, 0, 1] and pos[0] == 2 and list(hist) == [5, 6, 3, 4]
    w = np.array([1, 10, 100, 1000], dtype=np.int64)
    f = Fmt("i", True, 20, 0)
    st = ops.new_status()
    # newest (6) times w0, then 5, 4, 3
    assert lut.gl_mac(hist, newest[-1], w, f.code, f.code, f.code, 48, 0, 0, st) == 6 + 50 + 400 + 3000
