"""Block configurations and their vectors, computed by the numba fixed-point model.

The model (firmware_model.fixed.ops / lut) is the independent side: every expected output
here is what its njit kernel returns, element by element with a fresh status array (so each
saturation / wrap / div-by-zero flag is known per vector and compared with the RTL's flag bit).
Inputs mix exhaustive sweeps of small formats, uniform random raws and the extremes (min, max,
0, +-1, rounding ties) that make the blocks saturate.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from firmware_model.fixed import lut, ops
from firmware_model.fixed.formats import Fmt

from hdl_ref import gen
from hdl_ref.gen import Instance, Port

F = Fmt.parse

# (in, out, rnd, ovf): every rounding mode with sat and wrap on a down-sizing pair, then pairs that
# shift left, change signedness, have negative int/frac bits, or shift right by 64 bits
RESIZE_CASES = (
    [(F("a", "s3.6"), F("y", "s1.3"), r, o) for r in range(ops.N_RND) for o in (ops.OVF_SAT, ops.OVF_WRAP)]
    + [(F("a", "s3.6"), F("y", "s1.3"), ops.RND_HALF_UP, ops.OVF_CHECKED),
       (F("a", "u4.4"), F("y", "s2.1"), ops.RND_HALF_UP, ops.OVF_SAT),
       (F("a", "s2.5"), F("y", "u1.7"), ops.RND_HALF_UP, ops.OVF_SAT),
       (F("a", "s2.5"), F("y", "u1.7"), ops.RND_HALF_EVEN, ops.OVF_WRAP),
       (F("a", "s1.14"), F("y", "s1.14"), ops.RND_HALF_UP, ops.OVF_SAT),
       (F("a", "s-2.10"), F("y", "s0.4"), ops.RND_HALF_UP, ops.OVF_SAT),
       (F("a", "s4.2"), F("y", "s2.-1"), ops.RND_HALF_AWAY, ops.OVF_SAT),
       (F("a", "s20.40"), F("y", "s1.2"), ops.RND_HALF_UP, ops.OVF_SAT),
       (F("a", "s2.45"), F("y", "s9.16"), ops.RND_HALF_EVEN, ops.OVF_SAT),
       (F("a", "s0.62"), F("y", "s3.-2"), ops.RND_HALF_UP, ops.OVF_SAT),
       (F("a", "s0.62"), F("y", "s3.-2"), ops.RND_FLOOR, ops.OVF_SAT),
       (F("a", "s0.62"), F("y", "s3.-2"), ops.RND_ZERO, ops.OVF_SAT),
       # fx_resize's overflow from the high bits and the low carry: widening (never overflows),
       # unsigned -> unsigned with a rounding carry out, signed -> unsigned (wrap, checked), a
       # one-bit signed output (no magnitude bits), the shared product's 43 bits into a narrow output
       (F("a", "s1.3"), F("y", "s5.6"), ops.RND_HALF_UP, ops.OVF_SAT),
       (F("a", "u2.3"), F("y", "u4.3"), ops.RND_HALF_UP, ops.OVF_CHECKED),
       (F("a", "u4.4"), F("y", "u4.2"), ops.RND_HALF_UP, ops.OVF_SAT),
       (F("a", "s3.6"), F("y", "u2.0"), ops.RND_HALF_EVEN, ops.OVF_WRAP),
       (F("a", "s3.6"), F("y", "u2.0"), ops.RND_HALF_UP, ops.OVF_CHECKED),
       (F("a", "s3.4"), F("y", "s0.0"), ops.RND_HALF_UP, ops.OVF_SAT),
       (F("a", "s3.4"), F("y", "s0.0"), ops.RND_FLOOR, ops.OVF_WRAP),
       (F("a", "s10.32"), F("y", "s1.14"), ops.RND_HALF_UP, ops.OVF_CHECKED)]
)

# (a, b, out, rnd, ovf): a 25 x 18 DSP product, unsigned operands, every rounding mode on a small
# exhaustive pair, wrap
MUL_CASES = (
    [(F("a", "s2.2"), F("b", "u2.1"), F("y", "s1.2"), r, ops.OVF_SAT) for r in range(ops.N_RND)]
    + [(F("a", "s2.2"), F("b", "u2.1"), F("y", "s1.2"), ops.RND_HALF_UP, ops.OVF_WRAP),
       (F("a", "s1.14"), F("b", "s1.14"), F("y", "s1.14"), ops.RND_HALF_UP, ops.OVF_SAT),
       (F("a", "s7.17"), F("b", "s2.15"), F("y", "s9.16"), ops.RND_HALF_UP, ops.OVF_SAT),
       (F("a", "u3.0"), F("b", "s1.14"), F("y", "s3.14"), ops.RND_HALF_UP, ops.OVF_SAT),
       (F("a", "s2.22"), F("b", "s7.10"), F("y", "s3.12"), ops.RND_HALF_EVEN, ops.OVF_CHECKED)]
)

N_COMB = 1024


def _sample(fmt: Fmt, n: int, rng) -> np.ndarray:
    """n raws of fmt: exhaustive if the format has <= n values, else extremes + ties + random."""
    lo, hi = fmt.min_raw, fmt.max_raw
    if hi - lo + 1 <= n:
        v = np.arange(lo, hi + 1, dtype=np.int64)
        return np.resize(v, n)
    special = [lo, lo + 1, -1, 0, 1, hi - 1, hi]
    special = [s for s in special if lo <= s <= hi]
    for k in (1, 2, 3, 8, 20, 40, 61):  # x.1000..0 patterns: rounding ties at every shift
        for base in (0, 1, 5):
            for sgn in (1, -1):
                s = sgn * ((base << k) + (1 << (k - 1)))
                if lo <= s <= hi:
                    special.append(s)
    r = rng.integers(lo, hi, size=n, endpoint=True, dtype=np.int64)
    r[: len(special)] = special[:n]
    return r


def _flag(st) -> int:
    return 1 if int(st[0]) & (ops.FLAG_SAT | ops.FLAG_WRAP | ops.FLAG_OVERFLOW) else 0


def comb_bank(seed: int = 1):
    """fx_resize and fx_mul instances and their vectors (one build, all driven in parallel)."""
    rng = np.random.default_rng(seed)
    insts, vec = [], []
    for k, (a, y, rnd, ovf) in enumerate(RESIZE_CASES):
        x = _sample(a, N_COMB, rng)
        exp_y, exp_o = [], []
        for v in x:
            st = ops.new_status()
            exp_y.append(int(ops.fx_resize(int(v), a.code, y.code, rnd, ovf, st)))
            exp_o.append(_flag(st))
            assert not int(st[0]) & ops.FLAG_BAD_FORMAT
        name = f"rs{k}"
        params = {**gen.fmt_params("IN", a), **gen.fmt_params("OUT", y), "RND": rnd, "OVF": ovf}
        insts.append(Instance("fx_resize", name, params, [Port("x", a.total_bits, "in"),
                     Port("y", y.total_bits, "out"), Port("ovf", 1, "out")]))
        vec.append({"name": name, "desc": f"resize {a.short}->{y.short} {ops.RND_NAMES[rnd]} {ops.OVF_NAMES[ovf]}",
                    "inputs": {"x": [a.total_bits, x.tolist()]},
                    "outputs": {"y": [y.total_bits, int(y.signed), exp_y], "ovf": [1, 0, exp_o]}})
    for k, (a, b, y, rnd, ovf) in enumerate(MUL_CASES):
        na, nb = a.max_raw - a.min_raw + 1, b.max_raw - b.min_raw + 1
        if na * nb <= N_COMB:  # every pair
            av, bv = np.meshgrid(np.arange(a.min_raw, a.max_raw + 1), np.arange(b.min_raw, b.max_raw + 1))
            xa, xb = np.resize(av.ravel(), N_COMB), np.resize(bv.ravel(), N_COMB)
        else:
            xa, xb = _sample(a, N_COMB, rng), _sample(b, N_COMB, rng)
            # extremes against extremes: the corner products that saturate or round-carry
            ea = [a.min_raw, a.max_raw, 0, -1 if a.signed else 1]
            eb = [b.min_raw, b.max_raw, 0, -1 if b.signed else 1]
            pairs = [(i, j) for i in ea for j in eb]
            for m, (i, j) in enumerate(pairs):
                xa[-1 - m], xb[-1 - m] = i, j
            rng.shuffle(xb[:N_COMB // 2])
        exp_y, exp_o = [], []
        for va, vb in zip(xa, xb):
            st = ops.new_status()
            exp_y.append(int(ops.fx_mul(int(va), a.code, int(vb), b.code, y.code, rnd, ovf, st)))
            exp_o.append(_flag(st))
            assert not int(st[0]) & ops.FLAG_BAD_FORMAT
        name = f"mu{k}"
        params = {**gen.fmt_params("A", a), **gen.fmt_params("B", b), **gen.fmt_params("OUT", y),
                  "RND": rnd, "OVF": ovf}
        insts.append(Instance("fx_mul", name, params, [Port("a", a.total_bits, "in"), Port("b", b.total_bits, "in"),
                     Port("y", y.total_bits, "out"), Port("ovf", 1, "out")]))
        vec.append({"name": name, "desc": f"mul {a.short}x{b.short}->{y.short} {ops.RND_NAMES[rnd]} {ops.OVF_NAMES[ovf]}",
                    "inputs": {"a": [a.total_bits, xa.tolist()], "b": [b.total_bits, xb.tolist()]},
                    "outputs": {"y": [y.total_bits, int(y.signed), exp_y], "ovf": [1, 0, exp_o]}})
    return insts, {"kind": "comb", "steps": N_COMB, "instances": vec}


# (x, 1/w, out, log2_step, log2_dmax): lut.py's documented cases; the first is the controller's
GAUSS_CASES = [
    (F("x", "s1.14"), F("iw", "u3.0"), F("mu", "u1.16"), -8, 2),
    (F("x", "s2.9"), F("iw", "u2.0"), F("mu", "u0.12"), -4, 2),
    (F("x", "s1.10"), F("iw", "u2.4"), F("mu", "u1.14"), -6, 2),
]
N_GAUSS = 2048


def gauss_bank(gen_dir: Path, seed: int = 2):
    rng = np.random.default_rng(seed)
    insts, vec = [], []
    for k, (xf, wf, of, l2h, l2d) in enumerate(GAUSS_CASES):
        g = lut.build_gauss_lut(xf, wf, of, log2_step=l2h, log2_dmax=l2d)
        tfile = gen.gauss_table_file(g, gen_dir / f"gauss{k}.hex")
        x = _sample(xf, N_GAUSS, rng)
        c = rng.choice([xf.min_raw, xf.max_raw, 0, xf.quantize(0.5), xf.quantize(-1.0),
                        *rng.integers(xf.min_raw, xf.max_raw, 8, endpoint=True)], N_GAUSS)
        iw = rng.integers(wf.min_raw, wf.max_raw, N_GAUSS, endpoint=True)
        iw[: N_GAUSS // 2] = wf.quantize(1.0 / 0.25 if wf.max_value >= 4 else wf.max_value)
        iw[:16] = wf.max_raw  # the largest distance scale: most inputs beyond d_max
        exp = []
        for vx, vc, vw in zip(x, c, iw):
            st = ops.new_status()
            exp.append(int(lut.gauss_mu(int(vx), int(vc), int(vw), xf.code, wf.code, g.shift, g.table, st)))
            assert int(st[0]) == 0
        name = f"g{k}"
        n_log2 = l2d - l2h
        params = {**gen.fmt_params("X", xf), **gen.fmt_params("W", wf, signed=False),
                  **gen.fmt_params("OUT", of), "SHIFT": g.shift, "N_LOG2": n_log2, "TABLE_FILE": str(tfile)}
        # the first (the controller's) format also with PIPE = 1, with PIPE = PIPE_IN = PIPE_RD = 1,
        # as afsmc_top instantiates it, and with PIPE_AD = 1 too, as force_top does
        for pipe, pin, prd, pad in ((0, 0, 0, 0), (1, 0, 0, 0), (1, 1, 1, 0), (1, 1, 1, 1)) if k == 0 else ((0, 0, 0, 0),):
            nm = name + ("p" if pipe else "") + ("i" if pin else "") + ("r" if prd else "") + ("a" if pad else "")
            insts.append(Instance("gauss_mu", nm, {**params, "PIPE": pipe, "PIPE_IN": pin, "PIPE_RD": prd, "PIPE_AD": pad}, [
                Port("in_valid", 1, "in"), Port("x", xf.total_bits, "in"), Port("c", xf.total_bits, "in"),
                Port("inv_w", wf.total_bits, "in"), Port("out_valid", 1, "out"), Port("mu", of.total_bits, "out")],
                clocked=True))
            vec.append({"name": nm, "desc": f"gauss {xf.short} 1/w {wf.short} -> {of.short} h=2^{l2h} PIPE={pipe} "
                                            f"PIPE_IN={pin} PIPE_RD={prd} PIPE_AD={pad}", "latency": 2 + pipe + pin + prd + pad,
                        "inputs": {"x": [xf.total_bits, x.tolist()], "c": [xf.total_bits, c.tolist()],
                                   "inv_w": [wf.total_bits, iw.tolist()]},
                        "outputs": {"mu": [of.total_bits, int(of.signed), exp]}})
    return insts, {"kind": "pipe", "steps": N_GAUSS, "instances": vec}


# (x, out, seed_bits, iterations, rnd, ovf[, params]); params: recip.v's OUT_REG / PIPE (force_top's
# three recips, in its formats, run with both, and PIPE with one step and with the seed only)
RECIP_CASES = [
    (F("x", "s3.12"), F("y", "s13.16"), 7, 2, ops.RND_HALF_UP, ops.OVF_SAT),    # exhaustive-doc case
    (F("x", "s20.20"), F("y", "s5.30"), 7, 2, ops.RND_HALF_UP, ops.OVF_SAT),    # mantissa truncation
    (F("x", "u0.31"), F("y", "u2.30"), 7, 2, ops.RND_HALF_UP, ops.OVF_SAT),     # y itself
    (F("x", "s3.12"), F("y", "s1.14"), 4, 1, ops.RND_FLOOR, ops.OVF_SAT),       # saturating, 1 step
    (F("x", "s1.14"), F("y", "s6.9"), 5, 0, ops.RND_HALF_EVEN, ops.OVF_WRAP),   # seed only, wrap
    (F("x", "s20.20"), F("y", "s5.30"), 7, 2, ops.RND_HALF_UP, ops.OVF_SAT, {"OUT_REG": 1, "PIPE": 1}),
    (F("x", "u0.31"), F("y", "u2.30"), 7, 2, ops.RND_HALF_UP, ops.OVF_CHECKED, {"OUT_REG": 1, "PIPE": 1}),
    (F("x", "s3.12"), F("y", "s1.14"), 4, 1, ops.RND_FLOOR, ops.OVF_SAT, {"PIPE": 1}),
    (F("x", "s1.14"), F("y", "s6.9"), 5, 0, ops.RND_HALF_EVEN, ops.OVF_WRAP, {"OUT_REG": 1, "PIPE": 1}),
    (F("x", "s38.4"), F("y", "u-21.45"), 7, 2, ops.RND_HALF_UP, ops.OVF_CHECKED, {"OUT_REG": 1, "PIPE": 1}),
    # NARROW (overflow from bit lengths, unsigned x): force_top's two recips in their formats (the
    # shared one takes dvms_f's magnitude bits unsigned), the outer law's own pair, and a saturating one
    (F("x", "u38.4"), F("y", "u-21.45"), 7, 2, ops.RND_HALF_UP, ops.OVF_CHECKED, {"OUT_REG": 1, "PIPE": 1, "NARROW": 1}),
    (F("x", "u1.20"), F("y", "u3.14"), 7, 2, ops.RND_HALF_UP, ops.OVF_CHECKED, {"OUT_REG": 1, "PIPE": 1, "NARROW": 1}),
    (F("x", "u3.16"), F("y", "u6.18"), 7, 2, ops.RND_HALF_UP, ops.OVF_CHECKED, {"OUT_REG": 1, "PIPE": 1, "NARROW": 1}),
    (F("x", "u3.12"), F("y", "s1.14"), 7, 2, ops.RND_HALF_UP, ops.OVF_SAT, {"OUT_REG": 1, "PIPE": 1, "NARROW": 1}),
]
N_RECIP = 400


def recip_bank(gen_dir: Path, seed: int = 3):
    rng = np.random.default_rng(seed)
    insts, vec = [], []
    for k, (xf, of, sb, it, rnd, ovf, *opt) in enumerate(RECIP_CASES):
        rparams = opt[0] if opt else {}
        rl = lut.build_recip(seed_bits=sb, iterations=it)
        sfile = gen.recip_seed_file(rl, gen_dir / f"recip{k}.hex")
        x = _sample(xf, N_RECIP, rng)
        # powers of two and seed-interval edges: normalisation and table-index corner cases
        p2 = [1 << s for s in range(xf.mag_bits)]
        edges = [((1 << sb) + j) << max(0, xf.mag_bits - sb - 1) for j in range(0, 1 << sb, max(1, (1 << sb) // 8))]
        extra = [v for v in p2 + [e - 1 for e in edges] + edges if 0 <= v <= xf.max_raw]
        if xf.signed:
            extra += [-v for v in extra]
        extra = extra[: N_RECIP // 2]
        x[8: 8 + len(extra)] = extra
        exp_y, exp_o, exp_z = [], [], []
        for v in x:
            st = ops.new_status()
            exp_y.append(int(lut.recip(int(v), xf.code, of.code, rl.seed, it, rnd, ovf, st)))
            exp_o.append(_flag(st))
            exp_z.append(1 if int(st[0]) & ops.FLAG_DIV_ZERO else 0)
        name = f"r{k}"
        params = {**gen.fmt_params("X", xf), **gen.fmt_params("OUT", of), "SEED_BITS": sb, "ITER": it,
                  "RND": rnd, "OVF": ovf, **rparams, "SEED_FILE": str(sfile)}
        insts.append(Instance("recip", name, params, [
            Port("start", 1, "in"), Port("x", xf.total_bits, "in"), Port("done", 1, "out"),
            Port("busy", 1, "out"), Port("y", of.total_bits, "out"), Port("ovf", 1, "out"),
            Port("div_zero", 1, "out")], clocked=True))
        vec.append({"name": name, "desc": f"recip {xf.short}->{of.short} S={sb} it={it} {ops.RND_NAMES[rnd]} "
                    f"{ops.OVF_NAMES[ovf]}" + "".join(f" {n}={v}" for n, v in rparams.items()),
                    "cycles": recip_cycles(it, **{n.lower(): v for n, v in rparams.items()}, signed=xf.signed),
                    "inputs": {"x": [xf.total_bits, x.tolist()]},
                    "outputs": {"y": [of.total_bits, int(of.signed), exp_y], "ovf": [1, 0, exp_o],
                                "div_zero": [1, 0, exp_z]}})
    return insts, {"kind": "seq", "steps": N_RECIP, "instances": vec}


def recip_cycles(iterations: int, out_reg: int = 0, pipe: int = 0, signed: bool = False, narrow: int = 0) -> int:
    """start -> done latency of recip.v (its FSM: latch, normalise, seed, 4 per step, output; OUT_REG:
    the z register; PIPE: the seed-load state, 6 per step, a signed x's bit-length state; NARROW
    changes no latency)."""
    return 3 + 4 * iterations + out_reg + pipe * (1 + 2 * iterations + int(signed))


# (x, out, rnd, ovf): every rounding mode exhaustively on a small pair; a signed x (negatives are
# the model's bad input); outputs that overflow under each mode (unsigned and signed wrap); then
# the force loop's own radicand -> root pair (formats.toml rad -> sq) and a 40-bit integer root
N_SQRT = 1500
SQRT_CASES = (
    [(F("x", "u4.4"), F("y", "u2.4"), r, ops.OVF_SAT) for r in range(ops.N_RND)]
    + [(F("x", "s3.4"), F("y", "u2.3"), ops.RND_HALF_UP, ops.OVF_CHECKED),
       (F("x", "u6.0"), F("y", "u2.1"), ops.RND_HALF_UP, ops.OVF_SAT),
       (F("x", "u6.0"), F("y", "u2.1"), ops.RND_FLOOR, ops.OVF_CHECKED),
       (F("x", "u6.0"), F("y", "s2.1"), ops.RND_HALF_UP, ops.OVF_WRAP),
       (F("x", "u2.20"), F("y", "u1.20"), ops.RND_HALF_UP, ops.OVF_CHECKED),
       (F("x", "u40.0"), F("y", "u21.0"), ops.RND_HALF_EVEN, ops.OVF_SAT)]
)


def sqrt_cycles(x_fmt: Fmt, out_fmt: Fmt) -> int:
    """start -> done latency of sqrt_fx.v: one cycle per result bit (N = x 2^d has x.mag + d bits,
    rounded up to even), then the rounding / output cycle."""
    nb = x_fmt.mag_bits + 2 * out_fmt.frac_bits - x_fmt.frac_bits
    return (nb + nb % 2) // 2 + 1


def sqrt_bank(seed: int = 8):
    """sqrt_fx instances: exhaustive for the small formats; at full width the extremes, every
    power of two, perfect squares and their neighbours (the root's digit boundaries) and the
    nearest-mode decision points rem = r, r + 1 (N = r^2 + r, r^2 + r + 1), then random raws."""
    import math

    rng = np.random.default_rng(seed)
    insts, vec = [], []
    for k, (xf, of, rnd, ovf) in enumerate(SQRT_CASES):
        x = _sample(xf, N_SQRT, rng)
        if xf.max_raw - xf.min_raw + 1 > N_SQRT:
            d = 2 * of.frac_bits - xf.frac_bits
            extra = [1 << b for b in range(xf.mag_bits)]
            for r0 in rng.integers(1, math.isqrt(xf.max_raw << d), 60):   # N = x 2^d near r^2, r^2 + r
                for n in (r0 * r0 - 1, r0 * r0, r0 * r0 + 1, r0 * r0 + r0, r0 * r0 + r0 + 1):
                    if n >= 0 and n % (1 << d) == 0 and n >> d <= xf.max_raw:
                        extra.append(n >> d)
                    extra += [v for v in ((n >> d), (n >> d) + 1) if 0 <= v <= xf.max_raw]
            # the largest inputs: sqrt rounds up to the output's 2^int (an overflow of u1.20)
            extra += [xf.max_raw - j for j in range(8)]
            x[16: 16 + len(extra)] = extra[: N_SQRT - 16]
        exp_y, exp_o, exp_b = [], [], []
        for v in x:
            st = ops.new_status()
            exp_y.append(int(lut.sqrt_raw(int(v), xf, of, rnd, ovf, st)))
            exp_o.append(_flag(st))
            exp_b.append(1 if int(st[0]) & ops.FLAG_BAD_INPUT else 0)
            assert not int(st[0]) & ops.FLAG_BAD_FORMAT
        name = f"q{k}"
        params = {**gen.fmt_params("X", xf), **gen.fmt_params("OUT", of), "RND": rnd, "OVF": ovf}
        insts.append(Instance("sqrt_fx", name, params, [
            Port("start", 1, "in"), Port("x", xf.total_bits, "in"), Port("done", 1, "out"),
            Port("busy", 1, "out"), Port("y", of.total_bits, "out"), Port("ovf", 1, "out"),
            Port("bad", 1, "out")], clocked=True))
        vec.append({"name": name, "desc": f"sqrt {xf.short}->{of.short} {ops.RND_NAMES[rnd]} {ops.OVF_NAMES[ovf]}",
                    "cycles": sqrt_cycles(xf, of), "inputs": {"x": [xf.total_bits, x.tolist()]},
                    "outputs": {"y": [of.total_bits, int(of.signed), exp_y], "ovf": [1, 0, exp_o],
                                "bad": [1, 0, exp_b]}})
    return insts, {"kind": "seq", "steps": N_SQRT, "instances": vec}


def gl_mac_cycles(L: int) -> int:
    return L + 3


def gl_bank(gen_dir: Path, seed: int = 4, n_samples: int | None = None):
    """Two gl_mac instances: a short memory over a non-power-of-two ring with full-scale weights
    (the accumulator's high bits, output saturation) and the controller's shape, L = H = 256,
    with the fractional weights of D^-0.3 and D^0.7 (h = 1 ms)."""
    rng = np.random.default_rng(seed)
    e_fmt, w_fmt = F("e", "s2.15"), F("w", "s7.17")
    cases = []
    # A: L 24 < H 29, 4 banks, 2 sets of near-full-scale random weights; out narrow so it saturates
    wa = rng.integers(w_fmt.min_raw, w_fmt.max_raw, (2, 24), endpoint=True)
    wa[0, :4] = [w_fmt.max_raw, w_fmt.min_raw, w_fmt.max_raw, w_fmt.min_raw]
    cases.append(dict(L=24, H=29, bank_bits=2, n_banks=4, w=wa, w_fmt=w_fmt, out=F("y", "s9.14"),
                      rnd=ops.RND_HALF_UP, ovf=ops.OVF_SAT, n=n_samples or 64))
    # B: the controller's shape
    hh = 1e-3
    wsets = []
    for a in (-0.3, 0.7):
        c = np.empty(256)
        c[0] = 1.0
        for j in range(1, 256):
            c[j] = c[j - 1] * (1.0 - (a + 1.0) / j)
        wsets.append(c * hh ** -a)
    wsets = np.array(wsets)
    wf_b = lut.weight_format("w", wsets, 25)
    cases.append(dict(L=256, H=256, bank_bits=1, n_banks=1, w=wsets, w_fmt=wf_b, out=F("y", "s12.14"),
                      rnd=ops.RND_HALF_UP, ovf=ops.OVF_SAT, n=n_samples or 264))
    insts, vec = [], []
    for k, cs in enumerate(cases):
        L, H = cs["L"], cs["H"]
        wf, of = cs["w_fmt"], cs["out"]
        macs = []
        for s in range(cs["w"].shape[0]):
            if cs["w"].dtype.kind == "f":
                macs.append(lut.build_gl_mac(cs["w"][s], e_fmt, wf, of))
            else:  # raw weights: re-use the builder's proof through their exact values
                macs.append(lut.build_gl_mac(cs["w"][s].astype(np.float64) * wf.resolution, e_fmt, wf, of))
        wraw = np.array([m.weights for m in macs])
        wfile = gen.gl_weight_file(wraw, wf, gen_dir / f"glw{k}.hex")
        n = cs["n"]
        e = rng.integers(e_fmt.min_raw, e_fmt.max_raw, (n, cs["n_banks"]), endpoint=True)
        # a stretch of full-scale samples whose signs follow weight set 0: the largest sums
        sgn = np.where(wraw[0] >= 0, 1, -1)
        for t in range(min(L, n // 2)):
            e[n // 4 + t, 0] = e_fmt.max_raw if sgn[min(L - 1, L - 1 - t)] > 0 else e_fmt.min_raw
        e[:3] = [[e_fmt.max_raw] * cs["n_banks"], [e_fmt.min_raw] * cs["n_banks"], [0] * cs["n_banks"]]
        hist = np.zeros((cs["n_banks"], H), dtype=np.int64)
        exp = []
        pos = 0
        for t in range(n):
            row = []
            for b in range(cs["n_banks"]):
                hist[b, pos] = e[t, b]
                outs = []
                for s, m in enumerate(macs):
                    st = ops.new_status()
                    outs.append(int(lut.gl_mac(hist[b], pos, m.weights, e_fmt.code, wf.code, of.code, 48,
                                               cs["rnd"], cs["ovf"], st)))
                    assert not int(st[0]) & ops.FLAGS_ERROR
                row.append(outs)
            exp.append(row)
            pos = pos + 1 if pos + 1 < H else 0
        name = f"gl{k}"
        wsel_bits = max(1, (len(macs) - 1).bit_length())
        params = {**gen.fmt_params("E", e_fmt, signed=False), **gen.fmt_params("W", wf, signed=False),
                  **gen.fmt_params("OUT", of), "ACC_BITS": 48, "L": L, "H": H, "BANK_BITS": cs["bank_bits"],
                  "WSEL_BITS": wsel_bits, "RND": cs["rnd"], "OVF": cs["ovf"], "W_FILE": str(wfile)}
        insts.append(Instance("gl_mac", name, params, [
            Port("push", 1, "in"), Port("start", 1, "in"), Port("advance", 1, "in"),
            Port("bank", cs["bank_bits"], "in"), Port("wsel", wsel_bits, "in"), Port("e_in", e_fmt.total_bits, "in"),
            Port("done", 1, "out"), Port("busy", 1, "out"), Port("y", of.total_bits, "out")], clocked=True))
        vec.append({"name": name, "desc": f"gl_mac L={L} H={H} e {e_fmt.short} w {wf.short} -> {of.short}",
                    "cycles": gl_mac_cycles(L), "n_banks": cs["n_banks"], "n_sets": len(macs),
                    "e_bits": e_fmt.total_bits, "y_bits": of.total_bits, "y_signed": int(of.signed),
                    "e": e.tolist(), "expected": exp})
    return insts, {"kind": "gl", "instances": vec}


def gl_fin_cycles(L: int, d: int, rd_reg: int) -> int:
    """fin -> done of a pre-MAC (gl_ring) when fin comes d cycles after the pre edge: the j = 0
    term is read once the older samples are (L - 1 cycles after pre) and fin has written it."""
    return max(L - d - 1, 1) + 3 + rd_reg


def gl_pair_bank(gen_dir: Path, seed: int = 6):
    """gl_mac_pair as afsmc_top uses it: one ring, two lanes with their own formats, each taking
    only row W_ROW of a 4-set weight file. Each sample is either the split MAC (pre, then fin
    d cycles later: d sweeps every alignment of fin with the end of the older samples' reads,
    then random) or a full push + start MAC; every output, the fin -> done latency and the
    pair's ring over > H samples are compared with the model's gl_mac."""
    rng = np.random.default_rng(seed)
    e_fmt = F("e", "s2.15")
    cases = [dict(L=24, H=29, rd_reg=1, row=2, wa=F("wa", "s7.17"), ya=F("ya", "s9.14"), wb=F("wb", "s3.20"),
                  yb=F("yb", "s12.14")),
             dict(L=16, H=16, rd_reg=0, row=3, wa=F("wa", "s3.20"), ya=F("ya", "s12.14"), wb=F("wb", "s7.17"),
                  yb=F("yb", "s9.14"))]
    insts, vec = [], []
    for k, cs in enumerate(cases):
        L, H, rd = cs["L"], cs["H"], cs["rd_reg"]
        params = {**gen.fmt_params("E", e_fmt, signed=False), "ACC_BITS": 48, "L": L, "H": H,
                  "W_ROW": cs["row"], "W_ROWS": 4, "RD_REG": rd, "RND": ops.RND_HALF_UP, "OVF": ops.OVF_SAT}
        lanes = []
        for lane in ("a", "b"):
            wf, of = cs[f"w{lane}"], cs[f"y{lane}"]
            w = rng.integers(wf.min_raw, wf.max_raw, (4, L), endpoint=True)
            w[cs["row"], :2] = [wf.max_raw, wf.min_raw]
            m = lut.build_gl_mac(w[cs["row"]].astype(np.float64) * wf.resolution, e_fmt, wf, of)
            assert np.array_equal(m.weights, w[cs["row"]])
            # the other rows are in the file but must not be read: a wrong row changes the output
            params.update({f"{lane.upper()}_W_INT": wf.int_bits, f"{lane.upper()}_W_FRAC": wf.frac_bits,
                           **gen.fmt_params(f"{lane.upper()}_OUT", of),
                           f"{lane.upper()}_W_FILE": str(gen.gl_weight_file(w, wf, gen_dir / f"glp{k}{lane}.hex"))})
            lanes.append((m, wf, of))
        n = 3 * H + 2 * L
        e = rng.integers(e_fmt.min_raw, e_fmt.max_raw, n, endpoint=True)
        e[:3] = [e_fmt.max_raw, e_fmt.min_raw, 0]
        # modes: every fin delay 0 .. L + 3 once (the end of the older samples' reads is at L - 2),
        # then random delays, with full push + start MACs mixed in
        modes = [["pre", d] for d in range(L + 4)]
        while len(modes) < n:
            modes.append(["full", 0] if rng.random() < 0.2 else ["pre", int(rng.integers(0, 2 * L))])
        hist = np.zeros(H, dtype=np.int64)
        exp, cyc = [], []
        pos = 0
        for t in range(n):
            hist[pos] = e[t]
            outs = []
            for m, wf, of in lanes:
                st = ops.new_status()
                outs.append(int(lut.gl_mac(hist, pos, m.weights, e_fmt.code, wf.code, of.code, 48,
                                           ops.RND_HALF_UP, ops.OVF_SAT, st)))
                assert not int(st[0]) & ops.FLAGS_ERROR
            exp.append(outs)
            mode, d = modes[t]
            cyc.append(gl_fin_cycles(L, d, rd) if mode == "pre" else gl_mac_cycles(L) + rd)
            pos = pos + 1 if pos + 1 < H else 0
        name = f"glp{k}"
        insts.append(Instance("gl_mac_pair", name, params, [
            Port("push", 1, "in"), Port("start", 1, "in"), Port("pre", 1, "in"), Port("fin", 1, "in"),
            Port("advance", 1, "in"), Port("e_in", e_fmt.total_bits, "in"), Port("done", 1, "out"),
            Port("busy", 1, "out"), Port("ya", cs["ya"].total_bits, "out"), Port("yb", cs["yb"].total_bits, "out")],
            clocked=True))
        vec.append({"name": name, "desc": f"gl_mac_pair L={L} H={H} RD_REG={rd} row {cs['row']} of 4",
                    "e_bits": e_fmt.total_bits, "y_bits": [cs["ya"].total_bits, cs["yb"].total_bits],
                    "y_signed": [int(cs["ya"].signed), int(cs["yb"].signed)], "e": e.tolist(), "modes": modes,
                    "expected": exp, "cycles": cyc})
    return insts, {"kind": "glp", "instances": vec}


def all_banks(gen_dir: Path) -> dict:
    """Every block bank: name -> (instances, vectors). One wrapper holds them all."""
    gen_dir = Path(gen_dir)
    gen_dir.mkdir(parents=True, exist_ok=True)
    return {"comb": comb_bank(), "pipe": gauss_bank(gen_dir), "seq": recip_bank(gen_dir), "gl": gl_bank(gen_dir),
            "glp": gl_pair_bank(gen_dir), "sqrt": sqrt_bank(), "stages": stage_bank()}


def build_blocks(sim: str):
    """Generate tables, vectors and the wrapper, build it for sim; returns (build dir, banks)."""
    from hdl_ref import runner
    root = runner.build_root() / sim
    gen_dir = root / "blocks_gen"
    banks = all_banks(gen_dir)
    insts = [i for b in banks.values() for i in b[0]]
    top = "tb_blocks"
    wrapper = gen.write_wrapper(gen_dir / f"{top}.v", top, insts)
    sources = gen.rtl_sources(sorted({i.module for i in insts})) + [wrapper]
    from firmware_model.fixed.formats import load_table

    from hdl_ref import top as top_gen
    gen.formats_header(load_table(), gen_dir / top_gen.FORMATS_INCLUDE)  # the stage modules include it
    bdir = runner.build(sim, "blocks", sources, top, includes=[gen_dir])
    return bdir, banks


# ---- stage modules (hdl_ref.stages): vectors from the numba stage functions -----------------
N_STAGE_RANDOM = 100   # random rows per gain set and corner
STAGE_ROADS_S = 0.3    # closed-loop rows: every sample of this long a run on each of top_vectors.ROADS


def _stage_gain_sets():
    from firmware_model.gains import GainSet, default_gains, paper_table_iv

    moderate = GainSet.uniform("afsmc", {"Kp": 10, "Ki": 1, "Kd": 1, "lambda": 0.5, "eta": 0.5, "c": 3,
                                         "gamma": 0.5, "mu": 2})
    return [("default", default_gains("afsmc")), ("table_iv", paper_table_iv()), ("moderate", moderate)]


def _const_values(ft) -> dict:
    """Constant name -> per-corner raws (4,) as the stage modules' const ports take them."""
    return {n: (a.copy() if a.size == 4 else np.full(4, a[0])) for n, _, a in ft.items() if a.ndim == 1}


def _stage_call(stage: str, row, ft, c: int, status):
    """Run the numba stage function on row as corner c's internals row; returns the new row."""
    from firmware_model.fixed import controller as ctl
    from firmware_model.fixed.tables import INTERNAL_NAMES

    fn = getattr(ctl, stage)
    internals = np.zeros((4, row.shape[0]), dtype=np.int64)
    internals[c] = row
    if stage == "xi_sq":
        fn(internals, c, ft.fc, status)
    elif stage == "desired_force":
        fn(internals, c, row[INTERNAL_NAMES.index("phi")], ft.fc, ft.kc, ft.pc, status)
    elif stage == "phi_update":
        fn(internals, c, ft.fc, ft.kc, status)
    elif stage == "force_error":
        fn(internals, c, ft.fc, ft.pc, status)
    else:
        fn(internals, c, ft.fc, ft.kc, ft.pc, status)
    return internals[c].copy()


def stage_rows(seed: int = 5):
    """(internals row, tables, corner) triples: every sample of closed-loop runs with the default
    gains (three roads with torques), then rows whose columns are random over their full formats
    (a tenth at the format extremes) for three gain sets and every corner."""
    from firmware_model.fixed.tables import INTERNAL_NAMES, build_tables

    from hdl_ref import stages
    from hdl_ref.tb import top_vectors as tv

    out = []
    ft0 = build_tables(tv.gains())
    for road, torque in tv.ROADS:
        tr = tv.trace(road, torque, STAGE_ROADS_S)
        for k in range(tr["internals"].shape[0]):
            for c in range(4):
                out.append((tr["internals"][k, c].copy(), ft0, c))
    cols = {}
    for m in stages.modules().values():
        for name, f, kind in m.inputs:
            if kind == "column":
                cols[name] = f
    rng = np.random.default_rng(seed)
    n_in = len(INTERNAL_NAMES)
    for _, g in _stage_gain_sets():
        ft = build_tables(g)
        for c in range(4):
            rows = np.zeros((N_STAGE_RANDOM, n_in), dtype=np.int64)
            for name, f in cols.items():
                rows[:, INTERNAL_NAMES.index(name)] = _sample(f, N_STAGE_RANDOM, rng)
            out += [(r, ft, c) for r in rows]
    return out


def stage_bank(rows=None):
    """One instance per stage module; every row drives all of them (the same step count)."""
    from firmware_model.fixed.tables import INTERNAL_NAMES, N_STATUS, SAT_POINTS

    from hdl_ref import stages

    rows = stage_rows() if rows is None else rows
    consts_of = {}
    for _, ft, _ in rows:
        if id(ft) not in consts_of:
            consts_of[id(ft)] = _const_values(ft)
    insts, vec = [], []
    for name, m in stages.modules().items():
        ins = {n: [] for n, _, _ in m.inputs}
        exp = {c: [] for c, _ in m.outputs}
        ovf, sat = [], []
        for row, ft, c in rows:
            consts = consts_of[id(ft)]
            for n, _, kind in m.inputs:
                ins[n].append(int(row[INTERNAL_NAMES.index(n)]) if kind == "column" else int(consts[n][c]))
            st = np.zeros(N_STATUS, dtype=np.int64)  # flags in [0], saturation counts in [1..6]
            r = _stage_call(name, row, ft, c, st)
            for col, _ in m.outputs:
                exp[col].append(int(r[INTERNAL_NAMES.index(col)]))
            ovf.append(int(st[0] != 0))
            sat.append(sum(int(st[1 + SAT_POINTS.index(pt)] > 0) << i for i, pt in enumerate(m.sat_points)))
        ports = ([Port(n, f.total_bits, "in") for n, f, _ in m.inputs]
                 + [Port(col, f.total_bits, "out") for col, f in m.outputs] + [Port("ovf", 1, "out")])
        outputs = {col: [f.total_bits, int(f.signed), exp[col]] for col, f in m.outputs}
        outputs["ovf"] = [1, 0, ovf]
        if m.sat_points:
            ports.append(Port("sat", len(m.sat_points), "out"))
            outputs["sat"] = [len(m.sat_points), 0, sat]
        insts.append(Instance(name, f"st_{name}", {}, ports))
        vec.append({"name": f"st_{name}", "desc": f"stage {name}",
                    "inputs": {n: [f.total_bits, ins[n]] for n, f, _ in m.inputs}, "outputs": outputs})
    return insts, {"kind": "comb", "steps": len(rows), "instances": vec}
