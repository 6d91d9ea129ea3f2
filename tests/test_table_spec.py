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
models load) and the exported JSON document, for the default AFSMC gains and Table IV; and (second
half) every inner-loop constant of build_force_tables (afsmc-force-fixed) and its export, for the
default gains/afsmc_force.json and another set (per-corner inner gains, a non-nominal InnerLoopConfig),
and stage E's constants (afsmc-eq-fixed, gains/afsmc_eq.json) in the kernel and in its export.
"""

from __future__ import annotations

import decimal
from fractions import Fraction
import math

import numpy as np
import pytest

from afsmc_common import ConfigError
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


# =================================================================================================
# The inner force loop (afsmc-force-fixed): every constant build_force_tables gives fixed_force_step
# =================================================================================================
# Written from docs/fixed_point.md section 8 ("Units": c_rate = inv_kq/(Ap h), c_kf = kF inv_kq/Ap,
# c_kf_f = c_kf LSB_F, c_trim = Psup inv_kq, c_ff = sigma Ap inv_kq LSB_dv, c_leak = beta inv_kq
# LSB_PL, kpl = LSB_PL/Psup, inv_kc = 1/Kc, c_lead = lead tau/(h Kc), c_ks = ks/Kc, c_ksx = ks
# LSB_xv/Kc, g_ad = h ga/LSB_dv, a_ms = h/tau_norm; inv_kq = 1/(gamma sqrt(Psup))) and the float
# design's parameters (MODEL.md section 2 for the actuator, docs/controller.md "Inner force loop"
# for the limits), rounded as force_tables states: coefficients and set points half up; the clamps
# of the float design (0.9 Ap Psup, Kc u_max, u_max, the trim's integral clamp, the inc guard)
# floored, so a limit never exceeds the float design's; the dv and qv guards at the largest value of
# their narrower copy (dv_b, qv) on the wide grid. sqrt(Psup) is bracketed by integer square roots
# (math.isqrt at 10^-30), so every value is an exact interval and both ends must round alike.

PL_LSB = Fraction("2.5")    # AFSMC_ActSensor PL, Pa (docs/can.md)
XV_LSB = Fraction("1e-8")   # AFSMC_ActSensor xv, m
#: MODEL.md section 2 (the nominal actuator) and the float design's limits (docs/controller.md)
INNER_SPEC = {"piston_area_m2": "3.35e-4", "oil_sigma": "4.515e13", "flow_gamma": "1.545e9",
              "supply_pressure_pa": "10342500", "valve_gain_m_per_v": "0.001", "valve_tau_s": "1/30",
              "leak_beta_per_s": "1", "u_max_v": "10", "fd_max_frac": "0.9", "radicand_min_frac": "0.05",
              "predict_samples": "1", "integral_clamp": "0.5", "kff_min": "0.5", "kff_max": "1.5",
              "adapt_norm_tau_s": "0.1", "adapt_norm_floor_mps": "0.02"}


class Iv:
    """A closed interval [lo, hi] of Fractions with the arithmetic the constants need."""

    def __init__(self, lo, hi=None):
        self.lo, self.hi = Fraction(lo), Fraction(lo if hi is None else hi)
        assert self.lo <= self.hi

    @classmethod
    def of(cls, *candidates):
        c = [Fraction(x) for x in candidates]
        return cls(min(c), max(c))

    def _combine(self, other, op):
        o = other if isinstance(other, Iv) else Iv(other)
        v = [op(a, b) for a in (self.lo, self.hi) for b in (o.lo, o.hi)]
        return Iv(min(v), max(v))

    def __mul__(self, o):
        return self._combine(o, lambda a, b: a * b)

    __rmul__ = __mul__

    def __truediv__(self, o):
        o = o if isinstance(o, Iv) else Iv(o)
        assert o.lo > 0 or o.hi < 0
        return self._combine(o, lambda a, b: a / b)

    def __rtruediv__(self, o):
        return Iv(o) / self

    def ends(self):
        return [self.lo, self.hi]


def sqrt_iv(x: Iv) -> Iv:
    """[floor(sqrt(lo) 10^30), ceil(sqrt(hi) 10^30)] / 10^30, exact (math.isqrt)."""
    s = 10 ** 30

    def lo_hi(v):
        n = v.numerator * v.denominator * s * s  # sqrt(v) = sqrt(n) / (den s)
        r = math.isqrt(n)
        return Fraction(r, v.denominator * s), Fraction(r + 1, v.denominator * s)
    return Iv(lo_hi(x.lo)[0], lo_hi(x.hi)[1])


def floor_raw(x: Iv, fmt, what):
    raws = {math.floor(v * Fraction(2) ** fmt.frac_bits) for v in x.ends()}
    assert len(raws) == 1, f"{what}: floor decision not proven ({sorted(raws)})"
    r = raws.pop()
    assert fmt.min_raw <= r <= fmt.max_raw, f"{what}: {r} does not fit {fmt.short}"
    return r


def inner_spec(ic, spec: dict) -> dict:
    """{field: Iv} of the inner loop's parameters: the decimal the spec states and the float the
    code holds (ic), both in the interval."""
    return {k: Iv.of(Fraction(spec[k]), getattr(ic, k)) for k in spec}


def expected_inner(inner: list, ic, spec: dict, trim_len: int, config=None, equivalent=None) -> dict:
    """{force_tables name: int64 array} for per-corner inner gain dicts `inner`, the InnerLoopConfig
    `ic` (floats) and its decimal spec values `spec`; `equivalent`: per-corner equivalent-control
    dicts (afsmc-eq-fixed's stage E) or None (the stage off: eq_on 0, its constants 0)."""
    from firmware_model.fixed.tables import IN_LSB
    from firmware_model.fixed.force_tables import PL_LSB_PA, XV_LSB_M

    cfg = ControllerConfig() if config is None else config
    t = load_table()
    s = inner_spec(ic, spec)
    h = Iv.of(*H_S, cfg.h_s, ic.h_s)
    lsb_f = Iv.of(DBC_LSB[4], IN_LSB[4])
    lsb_dv = Iv.of(DBC_LSB[1], IN_LSB[1], IN_LSB[3])
    lsb_pl, lsb_xv = Iv.of(PL_LSB, PL_LSB_PA), Iv.of(XV_LSB, XV_LSB_M)
    ap, psup, kc = s["piston_area_m2"], s["supply_pressure_pa"], s["valve_gain_m_per_v"]
    fref = Iv.of(*(ap * psup).ends(), ic.fref_n)
    inv_kq = 1 / (s["flow_gamma"] * sqrt_iv(psup))

    def hu(x: Iv, name, what=""):
        return q_half_up(x.ends(), t[name], what or name)

    F = Fraction
    ex = {}
    per = {  # (format, value of corner gains g)
        "c_kf": ("c_kf", lambda g: F(g["kF"]) * inv_kq / ap),
        "c_kf_f": ("c_kf_f", lambda g: F(g["kF"]) * inv_kq / ap * lsb_f),
        "kp_t": ("kp_t", lambda g: Iv(g["Kp"])), "ki_t": ("ki_t", lambda g: Iv(g["Ki"])),
        "kd_t": ("kd_t", lambda g: Iv(g["Kd"])),
        "c_lead": ("c_lead", lambda g: F(g["lead"]) * s["valve_tau_s"] / (h * kc)),
        "c_ks": ("c_ks", lambda g: F(g["ks"]) / kc),
        "c_ksx": ("c_ksx", lambda g: F(g["ks"]) * lsb_xv / kc),
        "g_ad": ("g_ad", lambda g: h * F(g["ga"]) / lsb_dv),
        "kff0": ("kff", lambda g: Iv(g["kff"])),
    }
    for name, (fname, f) in per.items():
        ex[name] = [hu(f(g), fname, f"{name} corner {c}") for c, g in enumerate(inner)]
    ex["pred"] = [hu(s["predict_samples"], "il_pred")]
    ex["c_rate"] = [hu(inv_kq / (ap * h), "c_rate")]
    ex["c_trim"] = [hu(psup * inv_kq, "c_trim")]
    ex["c_ff"] = [hu(s["oil_sigma"] * ap * inv_kq * lsb_dv, "c_ff")]
    ex["c_leak"] = [hu(s["leak_beta_per_s"] * inv_kq * lsb_pl, "c_leak")]
    ex["kpl"] = [hu(lsb_pl / psup, "kpl")]
    ex["inv_kc"] = [hu(1 / kc, "inv_kc")]
    ex["a_ms"] = [hu(h / s["adapt_norm_tau_s"], "a_ms")]
    ex["kinvf"] = [hu(1 / fref, "kinvf")]
    ex["kf"] = [hu(lsb_f / fref, "kf")]
    ex["fd_max"] = [floor_raw(s["fd_max_frac"] * ap * psup, t["fd_c"], "fd_max")]
    ex["dv_lim"] = [t["dv_b"].max_raw * 2 ** (t["dv"].frac_bits - t["dv_b"].frac_bits)]
    ex["qv_lim"] = [t["qv"].max_raw * 2 ** (t["qv_acc"].frac_bits - t["qv"].frac_bits)]
    ex["one"] = [2 ** t["rad_w"].frac_bits]
    ex["rad_min"] = [hu(s["radicand_min_frac"], "rad")]
    ex["xv_max"] = [floor_raw(kc * s["u_max_v"], t["xv_w"], "xv_max")]
    ex["umax_acc"] = [floor_raw(s["u_max_v"], t["u_acc"], "umax_acc")]
    ui_max = F(t["ui_t"].max_raw, 2 ** t["ui_t"].frac_bits)
    ex["ui_lim"] = [floor_raw(Iv(min(s["integral_clamp"].lo, ui_max), min(s["integral_clamp"].hi, ui_max)),
                              t["ui_t_wide"], "ui_lim")]
    ex["inc_lim"] = [floor_raw(Iv(F(t["inc"].max_raw, 2 ** t["inc"].frac_bits)), t["inc_w"], "inc_lim")]
    ex["kff_lo"] = [hu(s["kff_min"], "kff")]
    ex["kff_hi"] = [hu(s["kff_max"], "kff")]
    fl = s["adapt_norm_floor_mps"] / lsb_dv
    ex["dvms_floor"] = [hu(fl * fl, "dvms")]
    hs = sorted({*H_S, Fraction(cfg.h_s), Fraction(ic.h_s)})
    ex["trim_w_int"] = np.stack([gl_expected(-F(g["lambda"]), trim_len, hs, t["w_int"], f"trim_w_int c{c}")
                                 for c, g in enumerate(inner)])
    ex["trim_w_der"] = np.stack([gl_expected(F(g["eta"]), trim_len, hs, t["w_der"], f"trim_w_der c{c}")
                                 for c, g in enumerate(inner)])
    ex.update(expected_equivalent(equivalent, t))
    return {k: np.asarray(v, dtype=np.int64) for k, v in ex.items()}


def expected_equivalent(equivalent, t) -> dict:
    """Stage E's constants (docs/fixed_point.md 8.7): the gains times the sensor LSBs (N per raw),
    the fade limits and the end stop's d_end in raws, the slopes 1 / (x_off - x_on) of the raw limits, 1 on the fade grid and
    the guard at Fd's largest raw on the sum's grid."""
    from firmware_model.fixed.tables import IN_LSB

    F = Fraction
    if equivalent is None:
        return {}
    ex = {"eq_on": [1], "eq_one": [2 ** t["eq_one"].frac_bits],
          "eq_fd_lim": [t["fd"].max_raw * 2 ** (t["eq_fd_acc"].frac_bits - t["fd"].frac_bits)]}
    names = ("eq_k_rel", "eq_c_rel", "eq_c_gnd", "eq_d_on", "eq_d_off", "eq_kfd", "eq_v_on", "eq_v_off", "eq_kfv",
             "eq_d_end", "eq_k_end")
    lsb_z = Iv.of(DBC_LSB[0], IN_LSB[0], IN_LSB[2])
    lsb_dv = Iv.of(DBC_LSB[1], IN_LSB[1], IN_LSB[3])
    hu = lambda x, name, what: q_half_up(x.ends(), t[name], what)  # noqa: E731
    ex.update({n: [] for n in names})
    for c, e in enumerate(equivalent):
        ex["eq_k_rel"].append(hu(F(e["k_rel_n_per_m"]) * lsb_z, "eq_k_rel", f"k_rel c{c}"))
        ex["eq_c_rel"].append(hu(F(e["c_rel_ns_per_m"]) * lsb_dv, "eq_c_rel", f"c_rel c{c}"))
        ex["eq_c_gnd"].append(hu(F(e["c_gnd_ns_per_m"]) * lsb_dv, "eq_c_gnd", f"c_gnd c{c}"))
        # the end stop (a block without it: none, k_end 0 at d_end 0.1 m)
        ex["eq_d_end"].append(hu(F(e.get("d_end_m", "0.1")) / lsb_z, "eq_dlim", f"d_end c{c}"))
        ex["eq_k_end"].append(hu(F(e.get("k_end_n_per_m", 0)) * lsb_z, "eq_k_end", f"k_end c{c}"))
        for x, lsb, lim in (("d", lsb_z, "eq_dlim"), ("v", lsb_dv, "eq_vlim")):
            on_key, off_key = ("d_on_m", "d_off_m") if x == "d" else ("v_on_mps", "v_off_mps")
            on = hu(F(e[on_key]) / lsb, lim, f"{on_key} c{c}")
            off = hu(F(e[off_key]) / lsb, lim, f"{off_key} c{c}")
            ex[f"eq_{x}_on"].append(on)
            ex[f"eq_{x}_off"].append(off)
            ex[f"eq_kf{x}"].append(hu(Iv(F(1, off - on)), f"eq_kf{x}", f"kf{x} c{c}"))
    return ex


#: the other gain set: Table IV outside, inner gains different on every corner (trim on, the bounds'
#: ends: lambda 1 and 0.05, eta 0 and 0.97, Kd 3, ks 0 and 20, ga 0 and 50), a non-nominal config
OTHER_INNER = [
    {"kF": 733.1130546025753, "ks": 15.0, "lead": 1.0, "kff": 1.0, "ga": 3.0, "Kp": 150.0, "Ki": 800.0,
     "Kd": 0.5, "lambda": 0.6, "eta": 0.4},
    {"kF": 500.0, "ks": 9.0, "lead": 0.8, "kff": 1.2, "ga": 10.0, "Kp": 50.0, "Ki": 2000.0, "Kd": 3.0,
     "lambda": 0.3, "eta": 0.9},
    {"kF": 300.0, "ks": 20.0, "lead": 0.5, "kff": 0.7, "ga": 50.0, "Kp": 400.0, "Ki": 0.0, "Kd": 0.0,
     "lambda": 1.0, "eta": 0.0},
    {"kF": 900.0, "ks": 0.0, "lead": 0.0, "kff": 1.5, "ga": 0.0, "Kp": 0.0, "Ki": 1.0, "Kd": 0.1,
     "lambda": 0.05, "eta": 0.97},
]
OTHER_SPEC = dict(INNER_SPEC, valve_tau_s="0.025", leak_beta_per_s="0.5", predict_samples="2",
                  integral_clamp="0.4", kff_min="0.6", kff_max="1.4", adapt_norm_tau_s="0.2",
                  adapt_norm_floor_mps="0.03", radicand_min_frac="0.08", fd_max_frac="0.8")


def _inner_case(name):
    from firmware_model.force_loop import InnerLoopConfig
    from firmware_model.gains import GAINS_DIR, InnerGains, load_gains

    if name == "default":
        g = load_gains(GAINS_DIR / "afsmc_force.json")  # the registry's default for afsmc-force(-fixed)
        return g, InnerLoopConfig(), INNER_SPEC, 64
    if name == "eq":
        return load_gains(GAINS_DIR / "afsmc_eq.json"), InnerLoopConfig(), INNER_SPEC, 64  # afsmc-eq(-fixed)
    changed = {k: float(Fraction(v)) for k, v in OTHER_SPEC.items() if v != INNER_SPEC[k]}
    ic = InnerLoopConfig(**changed)
    inner = tuple(InnerGains.from_dict(d, c) for d, c in zip(OTHER_INNER, ("FL", "FR", "RR", "RL")))
    return paper_table_iv().with_inner(inner), ic, OTHER_SPEC, 48


@pytest.fixture(scope="module", params=["default", "other", "eq"])
def inner_case(request):
    from firmware_model.fixed.force_tables import build_force_tables

    g, ic, spec, n = _inner_case(request.param)
    ft = build_force_tables(g, inner_config=ic, memory_len=n)
    inner = [gi.to_dict() for gi in g.inner]
    eq = None if g.equivalent is None else [e.to_dict() for e in g.equivalent]
    return request.param, g, ic, n, ft, expected_inner(inner, ic, spec, n, equivalent=eq)


def test_every_inner_loop_constant_equals_the_spec(inner_case):
    """ForceTables.items() (what the export writes) and the kernel's own arrays fkc, fpc, tw_int,
    tw_der (what fixed_force_step reads) entry by entry."""
    from firmware_model.fixed import force_tables as FT

    name, g, ic, n, ft, expected = inner_case
    built = {k: a for k, _, a in ft.items()}
    assert mismatches(built, expected) == []
    off = np.zeros(4, dtype=np.int64)  # stage E off: its constants are 0 and not exported
    for k, kname in enumerate(FT.FK_NAMES):
        assert np.array_equal(ft.fkc[:, k], expected.get(kname, off) if kname in FT.EQ_NAMES else expected[kname]), kname
    for k, kname in enumerate(FT.FP_NAMES):
        if FT.FP_FMT[k] is not None:
            assert ft.fpc[k] == (expected.get(kname, off) if kname in FT.EQ_NAMES else expected[kname])[0], kname
    assert ft.fpc[FT.FP_ITER] == 2
    assert np.array_equal(ft.tw_int, expected["trim_w_int"]) and np.array_equal(ft.tw_der, expected["trim_w_der"])
    # not degenerate: the other set differs on every corner, its trim weights have long tails
    if name == "other":
        assert len({tuple(r) for r in expected["trim_w_der"]}) == 4 and len(set(expected["c_kf"])) == 4
        t = load_table()
        assert expected["trim_w_der"][2, 0] == 1 << t["w_der"].frac_bits  # eta = 0: D^0 is the identity
        assert np.count_nonzero(expected["trim_w_der"][2]) == 1
        assert np.count_nonzero(expected["trim_w_int"]) == 4 * n


def test_exported_force_document_equals_the_spec(inner_case):
    """The afsmc-force-fixed JSON (afsmc-eq-fixed's for the "eq" case: also stage E's il_eq_*
    tables, each from expected_equivalent's Fractions): its il_* tables from the spec above, its
    outer-law tables from expected_tables (the outer law's own check). The table names must be
    exactly the expected ones, so a stage-E constant missing from the export or one it should not
    hold fails too."""
    from firmware_model import export

    name, g, ic, n, ft, expected = inner_case
    controller = "afsmc-force-fixed"
    if name == "eq":  # the force export refuses the block rather than drop it; afsmc-eq-fixed carries it
        with pytest.raises(ConfigError, match="has an 'equivalent' block \\(afsmc-eq-fixed\\)"):
            export.build_document(g, controller=controller, inner_config=ic, trim_memory_len=n)
        controller = "afsmc-eq-fixed"
        assert sum(k.startswith("eq_") for k in expected) == 14  # 11 per corner (9 + the end stop's 2), eq_on, eq_one, eq_fd_lim
    doc, _ = export.build_document(g, controller=controller, inner_config=ic, trim_memory_len=n)
    assert doc["payload"]["controller"] == controller
    got = {k: np.asarray(t["raw"], dtype=np.int64) for k, t in doc["payload"]["tables"].items()}
    outer = expected_tables(g)
    want = {export.INNER_PREFIX + k: v for k, v in expected.items()}
    want.update({k: outer[k] for k in export.FORCE_OUTER_TABLES})
    assert mismatches(got, want) == []


def test_one_lsb_in_any_inner_constant_is_caught(inner_case):
    name, g, ic, n, ft, expected = inner_case
    built = {k: np.array(a) for k, _, a in ft.items()}
    for tname, a in built.items():
        for i in range(a.size):
            for d in (-1, 1):
                a.ravel()[i] += d
                assert mismatches(built, expected), (tname, i, d)
                a.ravel()[i] -= d
    assert mismatches(built, expected) == []
