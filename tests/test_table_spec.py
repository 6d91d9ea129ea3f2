"""Every constant the fixed-point firmware loads, recomputed from the spec with exact arithmetic.

Nothing here calls tables.build_tables' helpers (lut.build_gauss_lut, build_recip, build_gl_mac,
fractional.gl_weights, ops.quantize_exact): each entry is written from its definition in
/work/shared/spec/MODEL.md and docs/fixed_point.md (sections 5 and 7), evaluated in
fractions.Fraction, and rounded half up onto the format table's grid. Transcendental values
(exp(-d^2) of the Gaussian LUT, h^-a of the Grunwald-Letnikov weights) come from the decimal module
at 60 significant digits, whose exp / ln are correctly rounded; each is carried as an interval
[v (1 - 1e-55), v (1 + 1e-55)] and the test requires both ends to round to the same integer, so
the rounding decision is proven, not assumed. Where the spec states a decimal number that the code
holds as a float (h = 1 ms, the DBC LSBs, Fref = Ap Psup, the scales), both the decimal and the
float are put in the interval: a decision that depended on which one is used would fail here too.

Checked: build_tables(...).items() (what the export, the C header, the memh ROMs, the RTL and both
models load) and the exported JSON document, for the default AFSMC gains and Table IV.
"""

from __future__ import annotations

import decimal
from fractions import Fraction
import math

import numpy as np
import pytest

from firmware_model.config import FREF_N, ControllerConfig
from firmware_model.fixed.formats import load_table
from firmware_model.gains import default_gains, paper_table_iv

D = decimal.Context(prec=60)
REL = Fraction(1, 10 ** 55)  # |decimal result / exact - 1| bound at 60 digits after a few roundings

# --- spec values (MODEL.md section 2, docs/controller.md "Configuration", docs/can.md) --------------
H_S = [Fraction(1, 1000)]                        # h = 1 ms
MSJ = Fraction(290)
FREF = Fraction("3.35e-4") * Fraction(10342500)  # Ap Psup, N
CENTRES = [Fraction(-1), Fraction(-1, 2), Fraction(0), Fraction(1, 2), Fraction(1)]
WIDTH = Fraction(1, 4)
CLIP = Fraction(3, 2)
U_MAX = Fraction(10)
SCALES = [Fraction("0.05"), Fraction("0.5"), Fraction("0.05"), Fraction("1.0")]  # Z, Z', W, W'
DBC_LSB = [Fraction("1e-6"), Fraction("1e-5"), Fraction("1e-6"), Fraction("1e-5"), Fraction("0.02")]
GAUSS_STEP = Fraction(1, 256)                    # h = 2^-8, D_max = 4: 1025 entries
GAUSS_N = 1024
SEED_BITS, RECIP_Q = 7, 30


def vals(*candidates):
    """The interval of exact candidates for one spec value (decimal and float readings)."""
    return [Fraction(c) for c in candidates]


def q_half_up(values, fmt, what, saturate=False):
    """floor(v 2^frac + 1/2) for every candidate v (Fractions); all must agree and fit fmt
    (or, with saturate, be clamped into it)."""
    scale = Fraction(2) ** fmt.frac_bits
    raws = {math.floor(v * scale + Fraction(1, 2)) for v in values}
    assert len(raws) == 1, f"{what}: rounding decision not proven ({sorted(raws)}): {[float(v) for v in values]}"
    r = raws.pop()
    if saturate:
        return max(fmt.min_raw, min(r, fmt.max_raw))
    assert fmt.min_raw <= r <= fmt.max_raw, f"{what}: {r} does not fit {fmt.short}"
    return r


def dec_interval(d: decimal.Decimal):
    v = Fraction(d)
    return [v * (1 - REL), v * (1 + REL)]


def gauss_expected(fmt):
    """T[i] = round_half_up(exp(-(i h)^2) 2^F), saturated to the format (1.0 fits u1.16)."""
    out = []
    for i in range(GAUSS_N + 1):
        d2 = (i * GAUSS_STEP) ** 2                       # exact, a finite decimal (h = 2^-8)
        e = D.exp(D.minus(decimal.Decimal(d2.numerator) / decimal.Decimal(d2.denominator)))
        cand = [Fraction(1)] if i == 0 else dec_interval(e)
        out.append(q_half_up(cand, fmt, f"gauss[{i}]", saturate=True))
    return np.array(out, dtype=np.int64)


def seed_expected(fmt):
    """seed[j] = 2 / (a_j + b_j) at frac Q: the minimax seed of 1/m on m in [a_j, b_j),
    a_j = 1/2 + j 2^-(S+1), b_j = a_j + 2^-(S+1) (docs/fixed_point.md 5.2)."""
    out = []
    for j in range(1 << SEED_BITS):
        a = Fraction(1, 2) + Fraction(j, 2 ** (SEED_BITS + 1))
        b = a + Fraction(1, 2 ** (SEED_BITS + 1))
        y = Fraction(2) / (a + b) * 2 ** RECIP_Q
        out.append(math.floor(y + Fraction(1, 2)))
    assert fmt.frac_bits == RECIP_Q  # the seed table is stored at the iteration's frac Q
    return np.array(out, dtype=np.int64)


def h_pow_interval(a: Fraction, hs):
    """h^-a for every h reading (decimal 1 ms and the float the code uses), as an interval."""
    out = []
    for h in hs:
        lnh = D.ln(decimal.Decimal(h.numerator) / decimal.Decimal(h.denominator))
        z = D.multiply(D.minus(decimal.Decimal(a.numerator) / decimal.Decimal(a.denominator)), lnh)
        out += dec_interval(D.exp(z))
    return [min(out), max(out)]


def gl_expected(order: float, n: int, hs, fmt, what):
    """w_0 = 1, w_j = (1 - (1 + a)/j) w_{j-1} (MODEL.md eq. 28), times h^-a, rounded half up."""
    a = Fraction(order)  # the gain as stored (a float: its exact value)
    lo, hi = h_pow_interval(a, hs)
    w = Fraction(1)
    out = []
    for j in range(n):
        if j:
            w *= 1 - (1 + a) / j
        out.append(q_half_up(sorted([w * lo, w * hi]), fmt, f"{what}[{j}]"))
    return np.array(out, dtype=np.int64)


def sym_limit(fmt, value=None):
    """The largest raw of fmt with |raw 2^-frac| <= value (the format's maximum if None)."""
    if value is None:
        return fmt.max_raw
    return min(math.floor(Fraction(value) * 2 ** fmt.frac_bits), fmt.max_raw)


def expected_tables(gains, config=None):
    """{table name: int64 array} from the spec, the gains and the config (defaults as the spec)."""
    cfg = ControllerConfig() if config is None else config
    t = load_table()
    hs = H_S + [Fraction(cfg.h_s)]
    fref = vals(FREF, FREF_N, cfg.fref_n)
    lsb = [vals(d, f) for d, f in zip(DBC_LSB, cfg_lsb())]
    scales = [vals(s, f) for s, f in zip(SCALES, cfg.fuzzy_scales)]
    assert Fraction(cfg.msj_kg) == MSJ and Fraction(cfg.u_max_v) == U_MAX and cfg.integral_clamp_v is None
    assert Fraction(cfg.fuzzy_clip) == CLIP
    g = {name: [gains.corners[c].to_dict()[name] for c in range(4)]
         for name in ("Kp", "Ki", "Kd", "lambda", "eta", "c", "gamma", "mu")}
    F = Fraction
    ex = {}
    ex["kx"] = [q_half_up([l / s for l in lsb[i] for s in scales[i]], t["kx"], f"kx[{i}]") for i in range(4)]
    ex["kv"] = [q_half_up(lsb[1], t["kv"], "kv")]
    ex["kinvf"] = [q_half_up([1 / f for f in fref], t["kinvf"], "kinvf")]
    ex["kf"] = [q_half_up([l / f for l in lsb[4] for f in fref], t["kf"], "kf")]
    per = {  # per-corner constants: docs/fixed_point.md section 7 (decimal constants folded in)
        "cz": lambda c: [F(g["c"][c]) * l for l in lsb[0]],
        "kcz": lambda c: [MSJ * F(g["c"][c]) * l for l in lsb[1]],
        "kmu": lambda c: [MSJ * F(g["mu"][c])],
        "khm": lambda c: [MSJ / 2],
        "g2h": lambda c: [h * F(g["gamma"][c]) / 2 for h in hs],
        "m2h": lambda c: [2 * F(g["mu"][c]) * h for h in hs],
        "kp": lambda c: [F(g["Kp"][c])],
        "ki": lambda c: [F(g["Ki"][c])],
        "kd": lambda c: [F(g["Kd"][c])],
    }
    for name, f in per.items():
        ex[name] = [q_half_up(f(c), t[name], f"{name} corner {c}") for c in range(4)]
    ex["clip"] = [q_half_up([CLIP], t["x"], "clip")]
    ex["centres"] = [q_half_up([c], t["x"], "centre") for c in CENTRES]
    ex["inv_w"] = [q_half_up([1 / WIDTH], t["inv_w"], "inv_w")]
    # limits: s to +-(4 - 2^-15) (the largest s that the 18-bit s_b holds), Fd, e to their formats'
    # symmetric maxima, u_i and u to +-u_max (docs/fixed_point.md section 7)
    assert t["s_b"].int_bits == t["s"].int_bits
    ex["s_limit"] = [sym_limit(t["s"], Fraction(2) ** t["s"].int_bits - Fraction(1, 2 ** t["s_b"].frac_bits))]
    ex["fd_limit"] = [sym_limit(t["fd"])]
    ex["e_limit"] = [sym_limit(t["e"])]
    ex["integral_clamp"] = [sym_limit(t["u_i"], U_MAX)]
    ex["u_max"] = [sym_limit(t["u"], U_MAX)]
    ex["gauss_table"] = gauss_expected(t["gauss_table"])
    ex["recip_seed"] = seed_expected(t["recip_seed"])
    n = cfg.memory_len
    ex["w_int"] = np.stack([gl_expected(-g["lambda"][c], n, hs, t["w_int"], f"w_int c{c}") for c in range(4)])
    ex["w_der"] = np.stack([gl_expected(g["eta"][c], n, hs, t["w_der"], f"w_der c{c}") for c in range(4)])
    return {k: np.asarray(v, dtype=np.int64) for k, v in ex.items()}


def cfg_lsb():
    """The LSBs the firmware derived (from the DBC): they enter the interval with the spec's."""
    from firmware_model.fixed.tables import IN_LSB
    return IN_LSB


GAIN_SETS = {"default": lambda: default_gains("afsmc"), "table_iv": paper_table_iv}


@pytest.fixture(scope="module", params=list(GAIN_SETS))
def case(request):
    from firmware_model.fixed.tables import build_tables

    g = GAIN_SETS[request.param]()
    return request.param, g, build_tables(g), expected_tables(g)


def mismatches(built: dict, expected: dict) -> list[str]:
    out = []
    if sorted(built) != sorted(expected):
        out.append(f"table names differ: {sorted(set(built) ^ set(expected))}")
    for name in sorted(set(built) & set(expected)):
        a, b = np.asarray(built[name]), expected[name]
        if a.shape != b.shape:
            out.append(f"{name}: shape {a.shape} != spec {b.shape}")
        elif not np.array_equal(a, b):
            i = int(np.flatnonzero(a.ravel() != b.ravel())[0])
            out.append(f"{name}[{i}]: firmware {int(a.ravel()[i])} != spec {int(b.ravel()[i])}")
    return out


def test_every_table_entry_equals_the_spec(case):
    name, g, tables, expected = case
    built = {n: a for n, _, a in tables.items()}
    assert mismatches(built, expected) == []
    # the tables are not degenerate: the LUT falls from 1.0 to 0, the seeds span (1, 2], the GL
    # weights have their long tails
    gt = expected["gauss_table"]
    assert gt[0] == 1 << 16 and gt[-1] == 0 and np.all(np.diff(gt) <= 0) and np.count_nonzero(gt) == 879  # exp(-d^2) 2^16 >= 1/2 up to d = 3.43
    assert expected["recip_seed"][0] > expected["recip_seed"][-1] > 1 << RECIP_Q
    assert np.count_nonzero(expected["w_der"]) > 4 * 200


def test_kernel_constants_equal_the_spec(case):
    """The kernel's own arrays (kc, pc: what fixed_step and the RTL generator read) and its two
    build parameters (LUT shift, Newton steps) from the spec too, not only the export view."""
    from firmware_model.fixed import tables as T

    name, g, tables, expected = case
    t = load_table()
    assert tables.pc[T.P_SHIFT] == t["x"].frac_bits + t["inv_w"].frac_bits - 8  # dr bits below i = d / 2^-8
    assert tables.pc[T.P_ITER] == 2
    for k, kname in enumerate(T.K_NAMES):
        assert np.array_equal(tables.kc[:, k], expected[kname]), kname
    assert np.array_equal(tables.pc[T.P_KX:T.P_KX + 4], expected["kx"])
    assert np.array_equal(tables.pc[T.P_C0:T.P_C0 + 5], expected["centres"])
    for p, kname in ((T.P_KV, "kv"), (T.P_KINVF, "kinvf"), (T.P_KF, "kf"), (T.P_CLIP, "clip"),
                     (T.P_ICLAMP, "integral_clamp"), (T.P_UMAX, "u_max"), (T.P_INV_W, "inv_w"),
                     (T.P_S_LIM, "s_limit"), (T.P_FD_LIM, "fd_limit"), (T.P_E_LIM, "e_limit")):
        assert tables.pc[p] == expected[kname][0], kname
    assert np.array_equal(tables.gauss, expected["gauss_table"])
    assert np.array_equal(tables.seed, expected["recip_seed"])
    assert np.array_equal(tables.w_int, expected["w_int"]) and np.array_equal(tables.w_der, expected["w_der"])


def test_exported_document_equals_the_spec(case):
    """The JSON master copy (what `afsmc gains export` writes and the RTL's memh come from)."""
    from firmware_model import export

    name, g, tables, expected = case
    doc, _ = export.build_document(g)
    got = {n: np.asarray(t["raw"], dtype=np.int64) for n, t in doc["payload"]["tables"].items()}
    assert mismatches(got, expected) == []


def test_one_lsb_in_any_lut_entry_is_caught(case):
    """The comparison sees a single-LSB change of any Gaussian LUT entry and of any seed."""
    name, g, tables, expected = case
    built = {n: np.array(a) for n, _, a in tables.items()}
    for tname in ("gauss_table", "recip_seed"):
        for i in range(built[tname].size):
            for d in (-1, 1):
                built[tname][i] += d
                assert mismatches(built, expected), (tname, i, d)
                built[tname][i] -= d
    assert mismatches(built, expected) == []


def test_rounding_decisions_are_proven_with_margin():
    """The interval widths are far below the distance to any rounding tie the tables meet: the
    closest Gaussian LUT entry to a tie (exp(-d^2) 2^16 + 1/2 nearest an integer) is measured."""
    t = load_table()
    margin = []
    for i in range(1, GAUSS_N + 1):
        d2 = (i * GAUSS_STEP) ** 2
        e = Fraction(D.exp(D.minus(decimal.Decimal(d2.numerator) / decimal.Decimal(d2.denominator))))
        x = e * 2 ** t["gauss_table"].frac_bits + Fraction(1, 2)
        margin.append(abs(x - round(x)))
    assert min(margin) > 1e-12  # vs. the interval half-width 1e-55 * 2^16
