"""Integer-only building blocks of the fixed-point controller, each a njit kernel + its builder.

Builders run outside the step (float64 / exact Python ints), check every width the kernel will
need and return a frozen description with the tables and the documented error bound. Kernels are
pure integer, allocate nothing and OR the ops' FLAG_* bits into ``status[0]``.

1. ``gauss_mu``: mu = exp(-((x - c) / w)^2) from a table of g(d) = exp(-d^2), linear interpolation.
2. ``recip``: 1 / x by normalisation (count leading zeros), a seed table and Newton-Raphson.
3. ``gl_mac``: Grunwald-Letnikov multiply-accumulate over a ring buffer, 48-bit accumulator
   (``gl_mac_pair``: two weight lanes over one ring in one pass, the same bits).
4. ``sqrt_fx``: square root, digit by digit (one result bit per step, no multiply), nearest or floor.

Bit-exact definitions and measured vs. bound errors: docs/fixed_point.md.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from fractions import Fraction
import math

import numpy as np
from numba import njit
from numba.cpython.unsafe.numbers import leading_zeros

from firmware_model.fixed import ops
from firmware_model.fixed.formats import ConfigError, Fmt, dsp_fits, DSP_A_BITS, DSP_B_BITS, ACC_BITS
from firmware_model.fixed.ops import (clamp_in, requant, ffrac, fhi, flo, fmag, fvalid, FLAG_BAD_FORMAT,
                                      FLAG_BAD_INPUT, FLAG_OVERFLOW, FLAG_DIV_ZERO, MAX_MAG_BITS)


@njit(cache=True)
def bit_length(a):
    """Number of significant bits of a >= 0: 64 - clz(a), LLVM's ctlz (one instruction, no
    float log2; until the eleventh session a binary search of six data-dependent branches, ~3 ns
    where this is ~0.6: 50 calls a step in the reciprocals). A negative a, which no caller passes,
    is returned as it is, as the binary search returned it."""
    x = np.int64(a)
    if x < 0:
        return x
    return np.int64(64) - np.int64(leading_zeros(x))


# --- 1. Gaussian membership --------------------------------------------------------------------
@dataclass(frozen=True)
class GaussLut:
    """Table T[i] = Q(exp(-(i h)^2)), i = 0..N, h = 2^log2_step, N h = d_max."""

    table: np.ndarray
    x_fmt: Fmt
    w_fmt: Fmt
    out_fmt: Fmt
    log2_step: int
    d_max: float
    shift: int            # bits of the exact distance below the table index
    entry_err: float      # max |T[i] - g(i h)| in value units (measured at build)
    interp_bound: float   # h^2/8 max|g''| = h^2/4
    bound: float          # |gauss_mu - exp(-d^2)| <= bound for every input (d from quantised 1/w)
    mult_widths: tuple    # signed widths of the interpolation multiplier (delta T, t)

    def mu(self, x, c, inv_w, status=None):
        """Python wrapper, scalars or arrays of raws."""
        own = status is None
        st = ops.new_status() if own else status
        xa, ca = np.broadcast_arrays(np.asarray(x, dtype=np.int64), np.asarray(c, dtype=np.int64))
        shape = xa.shape
        xa = np.array(xa, dtype=np.int64).ravel()
        ca = np.array(ca, dtype=np.int64).ravel()
        out = np.empty_like(xa)
        _gauss_vec(xa, ca, int(inv_w), self.x_fmt.code, self.w_fmt.code, self.shift, self.table, st, out)
        out = ops.finish(st, own, out)
        return int(out[0]) if shape == () else out.reshape(shape)


_GAUSS_LUTS: dict = {}


def build_gauss_lut(x_fmt: Fmt, w_fmt: Fmt, out_fmt: Fmt, log2_step: int = -8, log2_dmax: int = 2) -> GaussLut:
    """Gaussian LUT for inputs x, c in x_fmt and 1/w in w_fmt (unsigned); mu in out_fmt. Built
    once per set of formats in a process (it does not depend on the gains; every controller's
    table build asked for the same one), each caller gets its own copy of the table.
    """
    key = (x_fmt, w_fmt, out_fmt, int(log2_step), int(log2_dmax))
    lut = _GAUSS_LUTS.get(key)
    if lut is None:
        lut = _GAUSS_LUTS[key] = _build_gauss_lut(x_fmt, w_fmt, out_fmt, log2_step, log2_dmax)
    return dataclasses.replace(lut, table=lut.table.copy())


def _build_gauss_lut(x_fmt: Fmt, w_fmt: Fmt, out_fmt: Fmt, log2_step: int, log2_dmax: int) -> GaussLut:
    """build_gauss_lut's work (uncached).

    The distance d = |x - c| * (1/w) is formed exactly at frac = x.frac + w.frac; its bits above
    ``shift`` index the table, the bits below are the interpolation fraction.
    """
    if w_fmt.signed:
        raise ConfigError(f"gauss: 1/w format {w_fmt.name!r} must be unsigned")
    if log2_dmax - log2_step > 16:
        raise ConfigError(f"gauss: table of 2^{log2_dmax - log2_step} + 1 entries is too large (<= 2^16)")
    shift = x_fmt.frac_bits + w_fmt.frac_bits + log2_step
    if shift < 0:
        raise ConfigError(f"gauss: table step 2^{log2_step} finer than the distance resolution "
                          f"2^-{x_fmt.frac_bits + w_fmt.frac_bits}")
    if x_fmt.mag_bits + 1 + w_fmt.mag_bits > MAX_MAG_BITS:
        raise ConfigError("gauss: |x - c| * (1/w) does not fit int64")
    n = 1 << (log2_dmax - log2_step)
    h = math.ldexp(1.0, log2_step)
    d_max = math.ldexp(1.0, log2_dmax)
    g = [math.exp(-(i * h) ** 2) for i in range(n + 1)]  # i h exact: h is a power of two
    table = np.array([ops.quantize_exact(v, out_fmt, ops.RND_HALF_UP, ops.OVF_SAT)[0] for v in g], dtype=np.int64)
    if out_fmt.mag_bits + shift > MAX_MAG_BITS - 1:
        raise ConfigError("gauss: interpolation product delta_T * t does not fit int64")
    entry_err = max(abs(float(out_fmt.exact(t)) - v) for t, v in zip(table, g))
    interp = h * h / 4.0  # h^2/8 * max|g''|, g'' = (4 d^2 - 2) exp(-d^2), max |g''| = 2 at d = 0
    lsb = out_fmt.resolution
    inside = interp + entry_err + (lsb / 2.0 if shift > 0 else 0.0)
    bound = max(inside, math.exp(-d_max * d_max))
    return GaussLut(table, x_fmt, w_fmt, out_fmt, log2_step, d_max, shift, entry_err, interp, bound,
                    (out_fmt.mag_bits + 1, shift + 1))


@njit(cache=True)
def gauss_mu(x, c, inv_w, x_fmt, w_fmt, shift, table, status):
    """mu raw in the table's format. x, c raw in x_fmt; inv_w = 1/w raw in w_fmt (unsigned)."""
    x = clamp_in(x, x_fmt, status)
    c = clamp_in(c, x_fmt, status)
    inv_w = clamp_in(inv_w, w_fmt, status)
    dx = x - c
    if dx < 0:
        dx = -dx
    dr = dx * inv_w  # exact distance, frac = x.frac + w.frac (width checked by the builder)
    i = dr >> shift
    n = table.size - 1
    if i >= n:
        return np.int64(0)  # d >= d_max: exp(-d_max^2) is below the bound
    t0 = table[i]
    if shift == 0:
        return t0
    t = dr - (i << shift)
    # T0 + round_half_up((T1 - T0) t / 2^shift): stays within [T1, T0], so no overflow check
    return t0 + (((table[i + 1] - t0) * t + (np.int64(1) << (shift - 1))) >> shift)


@njit(cache=True)
def _gauss_vec(x, c, inv_w, x_fmt, w_fmt, shift, table, status, out):
    for k in range(x.size):
        out[k] = gauss_mu(x[k], c[k], inv_w, x_fmt, w_fmt, shift, table, status)


# --- 2. reciprocal -----------------------------------------------------------------------------
RECIP_P = 31  # mantissa m = |x| / 2^L in [1/2, 1) held with 31 fraction bits
RECIP_Q = 30  # iterate y ~ 1/m in (1, 2] held with 30 fraction bits: m y < 2^62


@dataclass(frozen=True)
class RecipLut:
    seed: np.ndarray       # (2^seed_bits,) int64, frac RECIP_Q
    seed_bits: int
    iterations: int
    rel_bound: float       # |y m - 1| bound after the iterations (incl. mantissa truncation)

    def bound(self, exact: float, out_fmt: Fmt, rnd: int = ops.RND_HALF_UP) -> float:
        """|recip - 1/x| bound when the result does not overflow out_fmt."""
        q = out_fmt.resolution * (0.5 if rnd in (ops.RND_HALF_UP, ops.RND_HALF_EVEN, ops.RND_HALF_AWAY) else 1.0)
        return abs(exact) * self.rel_bound + q

    def __call__(self, x, x_fmt: Fmt, out_fmt: Fmt, rnd=ops.RND_HALF_UP, ovf=ops.OVF_SAT, status=None):
        own = status is None
        st = ops.new_status() if own else status
        xa = np.asarray(x, dtype=np.int64)
        flat = np.array(xa, dtype=np.int64).ravel()
        out = np.empty_like(flat)
        _recip_vec(flat, x_fmt.code, out_fmt.code, self.seed, self.iterations, rnd, ovf, st, out)
        out = ops.finish(st, own, out)
        return int(out[0]) if xa.shape == () else out.reshape(xa.shape)


def build_recip(seed_bits: int = 7, iterations: int = 2) -> RecipLut:
    """Seed T[j] = round_half_up(2 / (a_j + b_j) * 2^Q) on m in [a_j, b_j) = [(2^S + j), (2^S + j + 1)) / 2^(S+1)."""
    if not 1 <= seed_bits <= 12:
        raise ConfigError(f"recip: seed_bits = {seed_bits} outside [1, 12]")
    if not 0 <= iterations <= 4:
        raise ConfigError(f"recip: iterations = {iterations} outside [0, 4]")
    s = seed_bits
    seed = []
    for j in range(1 << s):
        num = 1 << (RECIP_Q + s + 2)
        den = (1 << (s + 1)) + 2 * j + 1
        seed.append((2 * num + den) // (2 * den))  # floor(num/den + 1/2)
    half_q = 2.0 ** -(RECIP_Q + 1)
    eps = 2.0 ** -(s + 1) + half_q  # seed: (b - a)/(a + b) < 2^-(S+1), plus its rounding times m < 1
    for _ in range(iterations):
        # eps' = eps^2 + m y |alpha| + m |beta|, |alpha|, |beta| <= 2^-(Q+1), m y <= 1 + eps
        eps = eps * eps + (2.0 + eps) * half_q
    trunc = 2.0 ** -(RECIP_P - 1)  # m truncated to P bits when |x| has more: relative < 2^-30
    rel = ((1.0 + eps) / (1.0 - trunc) - 1.0) * (1.0 + 1e-9)
    return RecipLut(np.array(seed, dtype=np.int64), seed_bits, iterations, rel)


@njit(cache=True)
def recip(x, x_fmt, out_fmt, seed, iterations, rnd, ovf, status):
    """1 / x, x raw in x_fmt, result raw in out_fmt (rounded with rnd, overflow with ovf)."""
    if not (fvalid(x_fmt) and fvalid(out_fmt)) or rnd < 0 or rnd >= ops.N_RND or ovf < 0 or ovf >= ops.N_OVF:
        status[0] |= FLAG_BAD_FORMAT
        return np.int64(0)
    x = clamp_in(x, x_fmt, status)
    if x == 0:
        status[0] |= FLAG_DIV_ZERO
        return ops.fhi(out_fmt)
    a = -x if x < 0 else x
    L = bit_length(a)  # |x| = m 2^L, m in [1/2, 1)
    if L <= RECIP_P:
        m = a << (RECIP_P - L)
    else:
        m = a >> (L - RECIP_P)  # truncation, relative error < 2^-30
    s = bit_length(seed.size) - 1
    y = seed[(m >> (RECIP_P - 1 - s)) - (np.int64(1) << s)]
    two = np.int64(1) << (RECIP_P + RECIP_Q + 1)
    for _ in range(iterations):
        e = two - m * y                                             # 2 - m y, frac P + Q
        e = (e + (np.int64(1) << (RECIP_P - 1))) >> RECIP_P          # round half up to frac Q
        y = (y * e + (np.int64(1) << (RECIP_Q - 1))) >> RECIP_Q      # y (2 - m y), frac Q
    if x < 0:
        y = -y
    # 1/x = y 2^-Q 2^-(L - x.frac): exact value y at frac Q + L - x.frac
    return requant(y, RECIP_Q + L - ffrac(x_fmt) - ffrac(out_fmt), out_fmt, rnd, ovf, status)


@njit(cache=True)
def _recip_vec(x, x_fmt, out_fmt, seed, iterations, rnd, ovf, status, out):
    for k in range(x.size):
        out[k] = recip(x[k], x_fmt, out_fmt, seed, iterations, rnd, ovf, status)


# --- 3. Grunwald-Letnikov MAC ----------------------------------------------------------------------
@dataclass(frozen=True)
class GLMac:
    weights: np.ndarray   # (L,) int64 raw in w_fmt; weights[j] multiplies e_{k-j}
    e_fmt: Fmt
    w_fmt: Fmt
    out_fmt: Fmt
    acc_bits: int
    worst_acc: int        # sum_j |w_j| max|e| (raw at frac e.frac + w.frac): proves the acc fits
    weight_err: float     # sum_j |w_j - Q(w_j)| (value units)
    bound: float          # |gl_mac - sum w_j e_{k-j}| <= weight_err max|e| + LSB_out / 2

    @property
    def codes(self):
        return self.e_fmt.code, self.w_fmt.code, self.out_fmt.code


def weight_format(name: str, weights, total_bits: int = DSP_B_BITS) -> Fmt:
    """Signed format of total_bits with the fewest integer bits that hold every weight."""
    wmax = max(abs(float(v)) for v in np.asarray(weights, dtype=np.float64).ravel())
    if not math.isfinite(wmax):
        raise ConfigError(f"weights for {name!r} are not finite")
    int_bits = 0 if wmax == 0 else max(0, math.floor(math.log2(wmax)) + 1)
    # Q(wmax) must also fit after rounding up: add a bit if the largest weight rounds to 2^int
    f = Fmt(name, True, int_bits, total_bits - 1 - int_bits)
    if ops.quantize_exact(wmax, f)[1]:
        f = Fmt(name, True, int_bits + 1, total_bits - 2 - int_bits)
    return f


def build_gl_mac(weights, e_fmt: Fmt, w_fmt: Fmt, out_fmt: Fmt, acc_bits: int = ACC_BITS,
                 dsp=(DSP_A_BITS, DSP_B_BITS)) -> GLMac:
    """Quantise float GL weights (h^-a folded in) and prove the 48-bit accumulation cannot overflow."""
    w = np.asarray(weights, dtype=np.float64).ravel()
    if w.size < 1 or w.size > (1 << 20):
        raise ConfigError(f"gl_mac: memory length {w.size} outside [1, 2^20]")
    if not np.all(np.isfinite(w)):
        raise ConfigError("gl_mac: weights must be finite")
    if not dsp_fits(e_fmt, w_fmt, *dsp):
        raise ConfigError(f"gl_mac: {e_fmt.short} x {w_fmt.short} does not fit a {dsp[0]} x {dsp[1]} multiplier")
    if not 2 <= acc_bits <= 63:
        raise ConfigError(f"gl_mac: acc_bits = {acc_bits} outside [2, 63]")
    raw, flags = ops.quantize_exact_array(w, w_fmt, ops.RND_HALF_UP, ops.OVF_CHECKED)
    over = [int(j) for j in np.flatnonzero(flags)]
    if over:
        raise ConfigError(f"gl_mac: weight {over[0]} = {w[over[0]]:.6g} does not fit {w_fmt.short}")
    emax = max(-e_fmt.min_raw, e_fmt.max_raw)
    worst = sum(abs(int(v)) for v in raw) * emax
    if worst > (1 << (acc_bits - 1)) - 1:
        raise ConfigError(f"gl_mac: worst-case sum {worst} does not fit a {acc_bits}-bit accumulator")
    werr = float(_abs_error_sum(raw, w, w_fmt.frac_bits))
    emax_v = max(abs(e_fmt.min_value), abs(e_fmt.max_value))
    bound = werr * emax_v + out_fmt.resolution / 2.0
    return GLMac(raw, e_fmt, w_fmt, out_fmt, acc_bits, worst, werr, bound)


def _abs_error_sum(raw, values, frac_bits: int) -> Fraction:
    """sum_j |raw_j 2^-frac_bits - values_j| exactly (values float64, so dyadic: n_j / d_j with
    d_j a power of two), over the common denominator 2^frac_bits max d_j in integers; the same
    Fraction as summing Fractions term by term, some 20x faster (the table build of a run)."""
    if frac_bits < 0:
        return sum((abs(Fraction(int(r)) * Fraction(2) ** -frac_bits - Fraction(float(v))) for r, v in zip(raw, values)),
                   Fraction(0))
    ratios = [float(v).as_integer_ratio() for v in values]
    dmax = max(d for _, d in ratios)
    scale = 1 << frac_bits
    total = sum(abs(int(r) * d - n * scale) * (dmax // d) for r, (n, d) in zip(raw, ratios))
    return Fraction(total, scale * dmax)


@njit(cache=True)
def gl_mac_ok(H, L, pos, e_fmt, w_fmt, out_fmt, acc_bits, rnd, ovf):
    """gl_mac's precondition: valid formats and modes, L <= H, 0 <= pos < H, the exact sum fits
    int64 (mag e + mag w + bits of L <= 62) and a 2..63-bit accumulator."""
    return ((fvalid(e_fmt) and fvalid(w_fmt) and fvalid(out_fmt)) and L <= H and 0 <= pos < H
            and fmag(e_fmt) + fmag(w_fmt) + bit_length(L) <= MAX_MAG_BITS and 2 <= acc_bits <= 63
            and 0 <= rnd < ops.N_RND and 0 <= ovf < ops.N_OVF)


@njit(cache=True)
def gl_partial_sum_leaves(hist, pos, w, w_fmt, e_fmt, acc_bits):
    """Whether a partial sum of gl_mac (operands clamped to their formats, newest first) leaves
    the signed acc_bits accumulator: the per-sample test, run only when the bound of gl_mac's
    single pass does not exclude it."""
    H = hist.size
    acc_hi = (np.int64(1) << (acc_bits - 1)) - 1
    acc_lo = -acc_hi - 1
    w_hi, w_lo, e_hi, e_lo = fhi(w_fmt), flo(w_fmt), fhi(e_fmt), flo(e_fmt)
    s = np.int64(0)
    for j in range(w.size):
        i = pos - j if j <= pos else H + pos - j
        s += min(max(w[j], w_lo), w_hi) * min(max(hist[i], e_lo), e_hi)
        if s > acc_hi or s < acc_lo:
            return True
    return False


@njit(cache=True)
def gl_mac(hist, pos, w, e_fmt, w_fmt, out_fmt, acc_bits, rnd, ovf, status):
    """sum_j w[j] hist[(pos - j) mod H] in a signed acc_bits accumulator, then resized to out_fmt.

    hist[pos] is the newest sample. Every partial sum is checked against the accumulator range
    (FLAG_OVERFLOW), so an unflagged result equals a wrapping hardware accumulator of acc_bits;
    operands outside their formats are clamped to them and flag FLAG_BAD_INPUT (ops.clamp_in).

    One pass without a wrap test (hist[pos - j] while j <= pos, then hist[H + pos - j]); the
    operand checks are branch-free (clamps, their flag collected in a local); the partial sums are
    all bounded by sum_j |w_j e_j|, summed alongside: only when that bound leaves the accumulator
    is each partial sum tested (gl_partial_sum_leaves, a second pass in the same order).
    """
    H = hist.size
    L = w.size
    if not gl_mac_ok(H, L, pos, e_fmt, w_fmt, out_fmt, acc_bits, rnd, ovf):
        status[0] |= FLAG_BAD_FORMAT
        return np.int64(0)
    acc_hi = (np.int64(1) << (acc_bits - 1)) - 1
    w_hi, w_lo, e_hi, e_lo = fhi(w_fmt), flo(w_fmt), fhi(e_fmt), flo(e_fmt)
    # |w_j e_j| <= 2^(mag e + mag w), L terms: acc and mag stay below 2^62 (gl_mac_ok)
    acc = np.int64(0)
    mag = np.int64(0)
    bad = False
    for j in range(L):
        i = pos - j if j <= pos else H + pos - j
        wj = w[j]
        ej = hist[i]
        bad |= (wj > w_hi) | (wj < w_lo) | (ej > e_hi) | (ej < e_lo)
        p = min(max(wj, w_lo), w_hi) * min(max(ej, e_lo), e_hi)
        acc += p
        mag += p if p >= 0 else -p
    if bad:
        status[0] |= FLAG_BAD_INPUT
    if mag > acc_hi and gl_partial_sum_leaves(hist, pos, w, w_fmt, e_fmt, acc_bits):
        status[0] |= FLAG_OVERFLOW
    return requant(acc, ffrac(e_fmt) + ffrac(w_fmt) - ffrac(out_fmt), out_fmt, rnd, ovf, status)


@njit(cache=True)
def gl_mac_pair(hist, pos, w_a, w_b, e_fmt, wa_fmt, wb_fmt, oa_fmt, ob_fmt, acc_bits, rnd, ovf, status):
    """(gl_mac(hist, pos, w_a, e_fmt, wa_fmt, oa_fmt, ...), gl_mac(hist, pos, w_b, e_fmt, wb_fmt,
    ob_fmt, ...)) in one pass over the ring (the RTL's gl_mac_pair: one history, two weight lanes):
    the same results and flags as the two calls (which it makes when a precondition fails or the
    lanes differ in length)."""
    H = hist.size
    L = w_a.size
    if (w_b.size != L or not gl_mac_ok(H, L, pos, e_fmt, wa_fmt, oa_fmt, acc_bits, rnd, ovf)
            or not gl_mac_ok(H, L, pos, e_fmt, wb_fmt, ob_fmt, acc_bits, rnd, ovf)):
        return (gl_mac(hist, pos, w_a, e_fmt, wa_fmt, oa_fmt, acc_bits, rnd, ovf, status),
                gl_mac(hist, pos, w_b, e_fmt, wb_fmt, ob_fmt, acc_bits, rnd, ovf, status))
    acc_hi = (np.int64(1) << (acc_bits - 1)) - 1
    a_hi, a_lo, b_hi, b_lo, e_hi, e_lo = fhi(wa_fmt), flo(wa_fmt), fhi(wb_fmt), flo(wb_fmt), fhi(e_fmt), flo(e_fmt)
    acc_a = np.int64(0)
    acc_b = np.int64(0)
    mag_a = np.int64(0)
    mag_b = np.int64(0)
    bad = False
    for j in range(L):
        i = pos - j if j <= pos else H + pos - j
        ej = hist[i]
        wa = w_a[j]
        wb = w_b[j]
        bad |= (ej > e_hi) | (ej < e_lo) | (wa > a_hi) | (wa < a_lo) | (wb > b_hi) | (wb < b_lo)
        ec = min(max(ej, e_lo), e_hi)
        pa = min(max(wa, a_lo), a_hi) * ec
        pb = min(max(wb, b_lo), b_hi) * ec
        acc_a += pa
        acc_b += pb
        mag_a += pa if pa >= 0 else -pa
        mag_b += pb if pb >= 0 else -pb
    if bad:
        status[0] |= FLAG_BAD_INPUT
    if ((mag_a > acc_hi and gl_partial_sum_leaves(hist, pos, w_a, wa_fmt, e_fmt, acc_bits))
            or (mag_b > acc_hi and gl_partial_sum_leaves(hist, pos, w_b, wb_fmt, e_fmt, acc_bits))):
        status[0] |= FLAG_OVERFLOW
    ra = requant(acc_a, ffrac(e_fmt) + ffrac(wa_fmt) - ffrac(oa_fmt), oa_fmt, rnd, ovf, status)
    rb = requant(acc_b, ffrac(e_fmt) + ffrac(wb_fmt) - ffrac(ob_fmt), ob_fmt, rnd, ovf, status)
    return ra, rb


@njit(cache=True)
def ring_push(hist, pos, value):
    """Store the newest sample at hist[pos[0]], advance pos[0] and return the index written.

    Same layout as firmware_model.fractional: between steps pos[0] is the next slot to write;
    pass the returned index to gl_mac as the newest sample's position.
    """
    p = pos[0]
    hist[p] = value
    pos[0] = p + 1 if p + 1 < hist.size else 0
    return p


# --- 4. square root ---------------------------------------------------------------------------------
@njit(cache=True)
def isqrt_rem(n):
    """(floor(sqrt(n)), n - floor(sqrt(n))^2) for 0 <= n < 2^62: the binary digit-by-digit
    method (a subtract and two shifts per result bit, the restoring square-root datapath)."""
    r = np.int64(0)
    bit = np.int64(1) << 60  # the highest power of 4 below 2^62
    while bit > n:
        bit >>= 2
    while bit != 0:
        t = r + bit
        if n >= t:
            n -= t
            r = (r >> 1) + bit
        else:
            r >>= 1
        bit >>= 2
    return r, n


@njit(cache=True)
def sqrt_fx(x, x_fmt, out_fmt, rnd, ovf, status):
    """sqrt(x), x raw in an unsigned-valued x_fmt (a negative operand flags FLAG_BAD_INPUT and
    counts as 0), result raw in out_fmt. Needs d = 2 out.frac - x.frac >= 0 and x 2^d < 2^62.

    sqrt(x 2^-fx) 2^fo = sqrt(N), N = x 2^d, exactly; floor: isqrt(N); every nearest mode:
    isqrt(N) + (rem > isqrt(N)), because sqrt(N) = r + 1/2 would need N = r^2 + r + 1/4 (no ties).
    Error <= 1/2 LSB of out_fmt (nearest), < 1 LSB (RND_FLOOR, RND_ZERO)."""
    if not (fvalid(x_fmt) and fvalid(out_fmt)) or rnd < 0 or rnd >= ops.N_RND or ovf < 0 or ovf >= ops.N_OVF:
        status[0] |= FLAG_BAD_FORMAT
        return np.int64(0)
    x = clamp_in(x, x_fmt, status)
    if x < 0:
        status[0] |= ops.FLAG_BAD_INPUT
        x = np.int64(0)
    d = 2 * ffrac(out_fmt) - ffrac(x_fmt)
    if d < 0 or bit_length(x) + d > MAX_MAG_BITS:
        status[0] |= FLAG_BAD_FORMAT
        return np.int64(0)
    r, rem = isqrt_rem(x << d)
    if rnd != ops.RND_FLOOR and rnd != ops.RND_ZERO and rem > r:
        r += 1
    return requant(r, 0, out_fmt, rnd, ovf, status)


@njit(cache=True)
def _sqrt_vec(x, x_fmt, out_fmt, rnd, ovf, status, out):
    for k in range(x.size):
        out[k] = sqrt_fx(x[k], x_fmt, out_fmt, rnd, ovf, status)


def sqrt_raw(x, x_fmt: Fmt, out_fmt: Fmt, rnd=ops.RND_HALF_UP, ovf=ops.OVF_SAT, status=None):
    """Python wrapper of sqrt_fx (scalars or arrays of raws); ConfigError if the formats do not
    allow the exact shift (2 out.frac >= x.frac, x 2^d < 2^62 for the format's largest x)."""
    d = 2 * out_fmt.frac_bits - x_fmt.frac_bits
    if d < 0 or x_fmt.mag_bits + d > MAX_MAG_BITS:
        raise ConfigError(f"sqrt: {x_fmt.short} -> {out_fmt.short} needs 2 out.frac >= x.frac and "
                          f"x.mag + 2 out.frac - x.frac <= {MAX_MAG_BITS}")
    own = status is None
    st = ops.new_status() if own else status
    xa = np.asarray(x, dtype=np.int64)
    flat = np.array(xa, dtype=np.int64).ravel()
    out = np.empty_like(flat)
    _sqrt_vec(flat, x_fmt.code, out_fmt.code, rnd, ovf, st, out)
    out = ops.finish(st, own, out)
    return int(out[0]) if xa.shape == () else out.reshape(xa.shape)
