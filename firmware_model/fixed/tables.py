"""Every integer constant the fixed-point firmware loads, built from a gain set and a config.

`build_tables(gains, config) -> FirmwareTables`: per-corner gains quantised into their formats
(round half up, checked: a constant that does not fit its format raises ConfigError naming it),
the Gaussian LUT (`lut.build_gauss_lut`), the reciprocal seed table (`lut.build_recip`), the
Grunwald-Letnikov weights of D^-lambda and D^eta per corner with h^-a folded in
(`lut.build_gl_mac`, which also proves the 48-bit accumulation), the input scales and the limits.
The sensor LSBs and raw limits (`IN_LSB`, `IN_RAW_MAX`) are read from the DBC (and the actuator-sensor
frame's, `act_sensor_boundary_from_dbc`, for the inner force loop).
All formats come from the one table, `formats.toml` (or a `FormatTable` passed in, e.g. by the
word-length sweep).

The kernel layout (index constants below) is shared by `controller.fixed_step` and the quantised
float reference (`firmware_model.reference`, quantised mode):

- `fc (N_F,)` the format codes of the signals in `FMT_NAMES` order (F_* indices);
- `kc (4, N_K)` per-corner constants (K_*), `pc (N_P,)` global constants (P_*);
- `gauss (N+1,)`, `seed (2^S,)`, `w_int (4, L)`, `w_der (4, L)`.

`FirmwareTables.items()` yields `(name, Fmt, np.int64 array)` for exporters (C / Verilog / JSON).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction
import math
from pathlib import Path
import re

import numpy as np

from firmware_model.config import ControllerConfig
from afsmc_common import CORNERS, DBC_PATH, ConfigError
from firmware_model.fractional import gl_weights
from firmware_model.fuzzy import MF_CENTRES, MF_WIDTH
from firmware_model.gains import (G_C, G_ETA, G_GAMMA, G_KD, G_KI, G_KP, G_LAMBDA, G_MU, GainSet,
                                  default_gains)
from firmware_model.fixed import lut, ops, table_memo
from firmware_model.fixed.formats import DEFAULT_TABLE, FormatTable, Fmt, load_table

# ---- sensor boundary (docs/can.md): DBC resolution and symmetric raw range per sensor column ----
#: DBC signals of the sensor columns: `<prefix>_<corner>` in frame IN_FRAME, column order Z, Z', W, W', F.
IN_FRAME = "AFSMC_Sensor"
IN_SIGNALS = ("Z", "ZD", "W", "WD", "F")
#: The actuator-sensor frame's columns (the inner force loop's PL and xv), column order PL, XV.
ACT_FRAME = "AFSMC_ActSensor"
ACT_SIGNALS = ("PL", "XV")
# SG_ name : start|length@order sign (scale,offset) [min|max], read as the DBC's own text, so the
# LSB is the float the DBC writes and the raw limit is exact
_SG = re.compile(r"^\s*SG_\s+(\w+)\s*:\s*(\d+)\|(\d+)@([01])([+-])\s*\(([^,()]+),([^,()]+)\)\s*"
                 r"\[([^|\]]+)\|([^|\]]+)\]", re.M)
_BO = re.compile(r"^BO_\s+\d+\s+(\w+)\s*:", re.M)


def frame_boundary_from_dbc(frame: str, prefixes, dbc_path=DBC_PATH) -> tuple[tuple[float, ...], tuple[int, ...]]:
    """(LSB, raw limit) per column of a per-corner frame, read from the DBC (the one place they are
    defined): column `prefix` is the signals `<prefix>_<corner>` of frame `frame`.

    Each column's four corner signals must agree, be signed with offset 0 and have a symmetric
    physical range; the raw limit is the largest raw inside it, exactly (Fraction of the DBC text).
    Read with a regular expression (no CAN library below canframes/). RuntimeError if the DBC
    breaks one of these assumptions, since then the firmware's input formats need redesigning."""
    text = Path(dbc_path).read_text(encoding="ascii")
    frames = list(_BO.finditer(text))
    body = None
    for i, m in enumerate(frames):
        if m.group(1) == frame:
            body = text[m.end():frames[i + 1].start() if i + 1 < len(frames) else len(text)]
    if body is None:
        raise RuntimeError(f"{dbc_path}: no frame {frame}")
    sigs = {m.group(1): m.groups()[1:] for m in _SG.finditer(body)}
    lsb, raw_max = [], []
    for prefix in prefixes:
        seen = set()
        for corner in CORNERS:
            name = f"{prefix}_{corner}"
            if name not in sigs:
                raise RuntimeError(f"{dbc_path}: {frame} lacks signal {name}")
            _, length, _, sign, scale, offset, lo, hi = sigs[name]
            seen.add((int(length), sign, scale.strip(), offset.strip(), lo.strip(), hi.strip()))
        if len(seen) != 1:
            raise RuntimeError(f"{dbc_path}: signals {prefix}_* differ between corners: {sorted(seen)}")
        length, sign, scale, offset, lo, hi = seen.pop()
        q, lo_v, hi_v = Fraction(scale), Fraction(lo), Fraction(hi)
        if sign != "-" or Fraction(offset) != 0 or q <= 0 or lo_v != -hi_v:
            raise RuntimeError(f"{dbc_path}: {prefix}_* must be signed, offset 0, scale > 0 and "
                               f"symmetric, got ({scale},{offset}) [{lo}|{hi}] @{sign}")
        r = math.floor(hi_v / q)
        if r > (1 << (length - 1)) - 1:
            raise RuntimeError(f"{dbc_path}: range of {prefix}_* does not fit its {length} bits")
        lsb.append(float(scale))
        raw_max.append(int(r))
    return tuple(lsb), tuple(raw_max)


def sensor_boundary_from_dbc(dbc_path=DBC_PATH) -> tuple[tuple[float, ...], tuple[int, ...]]:
    """(LSB, raw limit) of the sensor frame's columns Z, Z', W, W', F (`frame_boundary_from_dbc`)."""
    return frame_boundary_from_dbc(IN_FRAME, IN_SIGNALS, dbc_path)


def act_sensor_boundary_from_dbc(dbc_path=DBC_PATH) -> tuple[tuple[float, ...], tuple[int, ...]]:
    """(LSB, raw limit) of the actuator-sensor frame's columns PL (Pa) and xv (m), which the inner
    force loop reads (fixed/force_tables.py; `frame_boundary_from_dbc`)."""
    return frame_boundary_from_dbc(ACT_FRAME, ACT_SIGNALS, dbc_path)


#: Z m, Z' m/s, W m, W' m/s, F N per raw, and the symmetric raw limits (int22 x 4, int20 today),
#: derived from the DBC at import (tests/test_dbc_contract.py checks them with cantools).
IN_LSB, IN_RAW_MAX = sensor_boundary_from_dbc()

# ---- signal formats, in kernel order -------------------------------------------------------------
FMT_NAMES = (
    "z_in", "zd_in", "w_in", "wd_in", "f_in",
    "kx", "kv", "cz", "kcz", "kmu", "khm", "g2h", "m2h", "kinvf", "kf", "kp", "ki", "kd",
    "w_int", "w_der", "inv_w", "gauss_table",
    "x_wide", "x", "mu", "mu_sum", "recip", "nu", "nu_sq", "q_acc", "q", "xi2p", "xi2",
    "s_acc", "s_wide", "s", "s_b", "s2", "sx", "phi", "phi_b", "phi_inc", "phi_leak",
    "t1", "t2", "fd_acc", "fd_wide", "fd", "e_acc", "e_wide", "e",
    "d_int", "d_der", "u_p", "u_i_wide", "u_i", "u_d", "u_unsat", "u",
)
(F_Z_IN, F_ZD_IN, F_W_IN, F_WD_IN, F_F_IN,
 F_KX, F_KV, F_CZ, F_KCZ, F_KMU, F_KHM, F_G2H, F_M2H, F_KINVF, F_KF, F_KP, F_KI, F_KD,
 F_W_INT, F_W_DER, F_INV_W, F_GAUSS,
 F_X_WIDE, F_X, F_MU, F_MU_SUM, F_RECIP, F_NU, F_NU_SQ, F_Q_ACC, F_Q, F_XI2P, F_XI2,
 F_S_ACC, F_S_WIDE, F_S, F_S_B, F_S2, F_SX, F_PHI, F_PHI_B, F_PHI_INC, F_PHI_LEAK,
 F_T1, F_T2, F_FD_ACC, F_FD_WIDE, F_FD, F_E_ACC, F_E_WIDE, F_E,
 F_D_INT, F_D_DER, F_U_P, F_U_I_WIDE, F_U_I, F_U_D, F_U_UNSAT, F_U) = range(len(FMT_NAMES))
N_F = len(FMT_NAMES)

# ---- per-corner constants kc[c, K_*] ----------------------------------------------------------------
K_CZ, K_KCZ, K_KMU, K_KHM, K_G2H, K_M2H, K_KP, K_KI, K_KD = range(9)
N_K = 9
K_FMT = (F_CZ, F_KCZ, F_KMU, F_KHM, F_G2H, F_M2H, F_KP, F_KI, F_KD)
K_NAMES = ("cz", "kcz", "kmu", "khm", "g2h", "m2h", "kp", "ki", "kd")

# ---- global constants pc[P_*] ------------------------------------------------------------------------
P_KX = 0        # 4 entries, sensor column order Z, Z', W, W'
P_KV = 4
P_KINVF = 5
P_KF = 6
P_CLIP = 7      # raw in x
P_ICLAMP = 8    # raw in u_i
P_UMAX = 9      # raw in u
P_INV_W = 10    # raw in inv_w
P_C0 = 11       # 5 centres, raw in x
P_SHIFT = 16    # gauss LUT shift (bits of the distance below the table index)
P_ITER = 17     # Newton-Raphson iterations of the reciprocal
P_S_LIM = 18    # raw in s
P_FD_LIM = 19   # raw in fd
P_E_LIM = 20    # raw in e
N_P = 21

# ---- internals: the integer signals of the last step, per corner (4, N_INT) -----------------------
I_IN = 0         # 5 sensor inputs
I_X = 5          # 4 scaled inputs
I_MU = 9         # 20 memberships, I_MU + 5 i + k
I_MSUM = 29      # 4
I_RECIP = 33     # 4
I_NU = 37        # 20
I_Q = 57         # 4
I_XI2P = 61      # 2 partial products
I_XI2 = 63
I_S = 64
I_S_B = 65
I_PHI = 66       # phi_hat accumulator used in this sample (before the update)
I_PHI_B = 67
I_S2 = 68
I_SX = 69
I_PHI_INC = 70
I_PHI_LEAK = 71
I_PHI_NEXT = 72
I_T1 = 73
I_T2 = 74
I_FD = 75
I_E = 76
I_D_INT = 77
I_D_DER = 78
I_U_P = 79
I_U_I = 80
I_U_D = 81
I_U_UNSAT = 82
I_U = 83
N_INT = 84


def internal_formats() -> list[int]:
    """F_* index of each internals column (for converting raws to values)."""
    f = [F_Z_IN, F_ZD_IN, F_W_IN, F_WD_IN, F_F_IN] + [F_X] * 4 + [F_MU] * 20 + [F_MU_SUM] * 4
    f += [F_RECIP] * 4 + [F_NU] * 20 + [F_Q] * 4 + [F_XI2P] * 2
    f += [F_XI2, F_S, F_S_B, F_PHI, F_PHI_B, F_S2, F_SX, F_PHI_INC, F_PHI_LEAK, F_PHI, F_T1, F_T2,
          F_FD, F_E, F_D_INT, F_D_DER, F_U_P, F_U_I, F_U_D, F_U_UNSAT, F_U]
    assert len(f) == N_INT
    return f


INTERNAL_NAMES = (["z_in", "zd_in", "w_in", "wd_in", "f_in"] + [f"x{i}" for i in range(4)]
                  + [f"mu{i}{k}" for i in range(4) for k in range(5)] + [f"mu_sum{i}" for i in range(4)]
                  + [f"recip{i}" for i in range(4)] + [f"nu{i}{k}" for i in range(4) for k in range(5)]
                  + [f"q{i}" for i in range(4)] + ["xi2p0", "xi2p1", "xi2", "s", "s_b", "phi", "phi_b",
                  "s2", "sx", "phi_inc", "phi_leak", "phi_next", "t1", "t2", "fd", "e", "d_int", "d_der",
                  "u_p", "u_i", "u_d", "u_unsat", "u"])

# Gaussian LUT and reciprocal design (docs/fixed_point.md 5.1 first row, 5.2 default).
GAUSS_LOG2_STEP = -8
GAUSS_LOG2_DMAX = 2
RECIP_SEED_BITS = 7
RECIP_ITERATIONS = 2

# Status array: status[0] the ops' sticky FLAG_* bits; status[1 + k] counts saturation events at
# the declared saturating point k (not errors).
SAT_POINTS = ("x_clip", "s", "fd", "e", "u_i", "u")
SC_X, SC_S, SC_FD, SC_E, SC_UI, SC_U = range(1, 7)
N_STATUS = 8


@dataclass
class FirmwareTables:
    """Everything the firmware loads. Arrays are int64 raws in the named formats."""

    table: FormatTable
    config: ControllerConfig
    gains: GainSet
    fc: np.ndarray          # (N_F,) format codes
    kc: np.ndarray          # (4, N_K)
    pc: np.ndarray          # (N_P,)
    gauss: np.ndarray       # gauss LUT
    seed: np.ndarray        # reciprocal seed
    w_int: np.ndarray       # (4, L)
    w_der: np.ndarray       # (4, L)
    gauss_lut: lut.GaussLut = None
    recip_lut: lut.RecipLut = None
    gl_int: list = field(default_factory=list)   # lut.GLMac per corner (bounds)
    gl_der: list = field(default_factory=list)

    def fmt(self, index_or_name) -> Fmt:
        name = FMT_NAMES[index_or_name] if isinstance(index_or_name, (int, np.integer)) else index_or_name
        return self.table[name]

    def items(self):
        """(name, Fmt, int64 array) of every constant and table, for exporters."""
        t = self.table
        yield "kx", t["kx"], self.pc[P_KX:P_KX + 4].copy()
        yield "kv", t["kv"], self.pc[P_KV:P_KV + 1].copy()
        yield "kinvf", t["kinvf"], self.pc[P_KINVF:P_KINVF + 1].copy()
        yield "kf", t["kf"], self.pc[P_KF:P_KF + 1].copy()
        for k, name in enumerate(K_NAMES):
            yield name, t[FMT_NAMES[K_FMT[k]]], self.kc[:, k].copy()
        yield "clip", t["x"], self.pc[P_CLIP:P_CLIP + 1].copy()
        yield "centres", t["x"], self.pc[P_C0:P_C0 + 5].copy()
        yield "inv_w", t["inv_w"], self.pc[P_INV_W:P_INV_W + 1].copy()
        yield "s_limit", t["s"], self.pc[P_S_LIM:P_S_LIM + 1].copy()
        yield "fd_limit", t["fd"], self.pc[P_FD_LIM:P_FD_LIM + 1].copy()
        yield "e_limit", t["e"], self.pc[P_E_LIM:P_E_LIM + 1].copy()
        yield "integral_clamp", t["u_i"], self.pc[P_ICLAMP:P_ICLAMP + 1].copy()
        yield "u_max", t["u"], self.pc[P_UMAX:P_UMAX + 1].copy()
        yield "gauss_table", t["gauss_table"], self.gauss.copy()
        yield "recip_seed", t["recip_seed"], self.seed.copy()
        yield "w_int", t["w_int"], self.w_int.copy()
        yield "w_der", t["w_der"], self.w_der.copy()

    def qfmt(self) -> np.ndarray:
        """(N_F, 4) float64 [2^frac, 2^-frac, min value, max value] per format (quantised reference)."""
        out = np.zeros((N_F, 4))
        for i, n in enumerate(FMT_NAMES):
            f = self.table[n]
            out[i] = (math.ldexp(1.0, f.frac_bits), math.ldexp(1.0, -f.frac_bits), f.min_value, f.max_value)
        return out

    def values(self) -> dict[str, np.ndarray]:
        """The constants as exact float64 values (raw * 2^-frac), keyed like the kernel arrays."""
        def val(raw, fi):
            return np.ldexp(np.asarray(raw, dtype=np.float64), -self.table[FMT_NAMES[fi]].frac_bits)
        kc = np.zeros(self.kc.shape)
        for k in range(N_K):
            kc[:, k] = val(self.kc[:, k], K_FMT[k])
        pc = self.pc.astype(np.float64)  # shift, iterations stay integers
        for i in range(4):
            pc[P_KX + i] = val(self.pc[P_KX + i], F_KX)
        pc[P_KV] = val(self.pc[P_KV], F_KV)
        pc[P_KINVF] = val(self.pc[P_KINVF], F_KINVF)
        pc[P_KF] = val(self.pc[P_KF], F_KF)
        pc[P_CLIP] = val(self.pc[P_CLIP], F_X)
        pc[P_ICLAMP] = val(self.pc[P_ICLAMP], F_U_I)
        pc[P_UMAX] = val(self.pc[P_UMAX], F_U)
        pc[P_INV_W] = val(self.pc[P_INV_W], F_INV_W)
        for k in range(5):
            pc[P_C0 + k] = val(self.pc[P_C0 + k], F_X)
        pc[P_S_LIM] = val(self.pc[P_S_LIM], F_S)
        pc[P_FD_LIM] = val(self.pc[P_FD_LIM], F_FD)
        pc[P_E_LIM] = val(self.pc[P_E_LIM], F_E)
        return {"kc": kc, "pc": pc, "gauss": self.gauss.astype(np.float64), "seed": self.seed.astype(np.float64),
                "w_int": val(self.w_int, F_W_INT), "w_der": val(self.w_der, F_W_DER)}


def _const(name: str, value: float, fmt: Fmt, what: str = "") -> int:
    raw, flags = ops.quantize_exact(float(value), fmt, ops.RND_HALF_UP, ops.OVF_CHECKED)
    if flags & ops.FLAGS_ERROR:
        where = f" ({what})" if what else ""
        raise ConfigError(f"constant {name}{where} = {value:.6g} does not fit its format {fmt.short} "
                          f"[{fmt.min_value:.6g}, {fmt.max_value:.6g}]")
    return raw


def _sym_limit(fmt: Fmt, value: float | None = None, grid: Fmt | None = None) -> int:
    """Largest raw r in fmt with |r| <= value (or the format's symmetric maximum), on `grid`'s LSB."""
    hi = fmt.max_raw
    if grid is not None:  # keep the limit representable in a coarser format (no overflow when narrowed)
        step = 1 << (fmt.frac_bits - grid.frac_bits)
        hi = (grid.max_raw * step) if grid.max_raw * step <= hi else hi
    if value is None:
        return hi
    raw = int(np.floor(float(value) * 2.0 ** fmt.frac_bits))
    return max(0, min(raw, hi))


#: build_tables' memo (firmware_model/fixed/table_memo.py): keyed on the value of every input
TABLES_MEMO = table_memo.TableMemo()


def module_inputs() -> tuple:
    """The module constants build_tables reads (part of its memo key)."""
    return (IN_LSB, IN_RAW_MAX, GAUSS_LOG2_STEP, GAUSS_LOG2_DMAX, RECIP_SEED_BITS, RECIP_ITERATIONS,
            tuple(MF_CENTRES), MF_WIDTH)


def checked_inputs(gains: GainSet | None, config: ControllerConfig | None) -> tuple[GainSet, ControllerConfig]:
    """(gains, config) with their defaults (the default AFSMC gains, ControllerConfig()), or a
    ConfigError naming the one of the wrong type."""
    config = ControllerConfig() if config is None else config
    if not isinstance(config, ControllerConfig):
        raise ConfigError(f"config must be a ControllerConfig, got {type(config).__name__}")
    gains = default_gains("afsmc") if gains is None else gains
    if not isinstance(gains, GainSet):
        raise ConfigError(f"gains must be a GainSet, got {type(gains).__name__}")
    return gains, config


def build_tables(gains: GainSet | None = None, config: ControllerConfig | None = None,
                 table: FormatTable | None = None) -> FirmwareTables:
    """All firmware constants for an AFSMC gain set (None: the default AFSMC gains) and config.

    Memoised on the value of every input (`TABLES_MEMO`, table_memo's docstring): a repeated build
    returns a copy of the first one's result, holding this call's gains, config and table."""
    gains, config = checked_inputs(gains, config)
    try:
        tkey = table_memo.table_key(table, DEFAULT_TABLE)
        key = ("tables", table_memo.gains_key(gains), table_memo.exact(config), tkey,
               table_memo.exact(module_inputs()))
    except table_memo.Unkeyable:
        return build_tables_uncached(gains, config, table)
    hit = TABLES_MEMO.get(key)
    if hit is not None:
        t = table_memo.copy_format_table(hit.table) if table is None else table
        return copy_tables(hit, gains=gains, config=config, table=t)
    ft = build_tables_uncached(gains, config,
                               table_memo.default_table(tkey, DEFAULT_TABLE) if table is None else table)
    TABLES_MEMO.put(key, copy_tables(ft, table=table_memo.copy_format_table(ft.table)))
    return ft


def copy_tables(ft: FirmwareTables, **changes) -> FirmwareTables:
    """ft with new arrays (its LUT and GL objects' too); `changes` replace fields (table, gains, config)."""
    return table_memo.copy_arrays(ft, **changes)


def build_tables_uncached(gains: GainSet | None = None, config: ControllerConfig | None = None,
                          table: FormatTable | None = None) -> FirmwareTables:
    """build_tables without its memo (the build itself)."""
    gains, config = checked_inputs(gains, config)
    if gains.controller != "afsmc":
        raise ConfigError(f"the fixed-point firmware implements the AFSMC; gains are for '{gains.controller}'")
    table = load_table() if table is None else table
    missing = [n for n in FMT_NAMES if n not in table]
    if missing:
        raise ConfigError(f"format table lacks signals {missing}")
    t = table
    for n, rmax in zip(FMT_NAMES[F_Z_IN:F_F_IN + 1], IN_RAW_MAX):
        if t[n].frac_bits != 0 or t[n].min_raw > -rmax or t[n].max_raw < rmax:
            raise ConfigError(f"input format {n} = {t[n].short} must hold the DBC raw range +-{rmax} "
                              f"as integers (frac 0)")
    g = gains.to_array()
    h = config.h_s
    msj = config.msj_kg
    fc = np.array([t[n].code for n in FMT_NAMES], dtype=np.int64)

    kc = np.zeros((4, N_K), dtype=np.int64)
    for c in range(4):
        corner = ("FL", "FR", "RR", "RL")[c]
        vals = (g[c, G_C] * IN_LSB[0], msj * g[c, G_C] * IN_LSB[1], msj * g[c, G_MU], 0.5 * msj,
                h * 0.5 * g[c, G_GAMMA], 2.0 * g[c, G_MU] * h, g[c, G_KP], g[c, G_KI], g[c, G_KD])
        for k in range(N_K):
            kc[c, k] = _const(K_NAMES[k], vals[k], t[FMT_NAMES[K_FMT[k]]], f"corner {corner}")

    pc = np.zeros(N_P, dtype=np.int64)
    for i, scale in enumerate(config.fuzzy_scales):
        pc[P_KX + i] = _const("kx", IN_LSB[i] / scale, t["kx"], f"input {i}: DBC LSB / scale")
    pc[P_KV] = _const("kv", IN_LSB[1], t["kv"])
    pc[P_KINVF] = _const("kinvf", 1.0 / config.fref_n, t["kinvf"], "1 / fref_n")
    pc[P_KF] = _const("kf", IN_LSB[4] / config.fref_n, t["kf"], "F LSB / fref_n")
    x = t["x"]
    pc[P_CLIP] = _const("clip", config.fuzzy_clip, x, "fuzzy_clip")
    pc[P_ICLAMP] = _sym_limit(t["u_i"], min(config.integral_limit_v, t["u_i"].max_value))
    if config.u_max_v > t["u"].max_value:
        raise ConfigError(f"u_max_v = {config.u_max_v:g} does not fit the command format {t['u'].short}")
    pc[P_UMAX] = _sym_limit(t["u"], config.u_max_v)
    pc[P_INV_W] = _const("inv_w", 1.0 / MF_WIDTH, t["inv_w"])
    for k, cen in enumerate(MF_CENTRES):
        pc[P_C0 + k] = _const("centre", cen, x)
    gl = lut.build_gauss_lut(x, t["inv_w"], t["gauss_table"], GAUSS_LOG2_STEP, GAUSS_LOG2_DMAX)
    if t["mu"].short != t["gauss_table"].short:
        raise ConfigError("format of 'mu' must equal that of 'gauss_table' (the LUT's output)")
    pc[P_SHIFT] = gl.shift
    rc = lut.build_recip(RECIP_SEED_BITS, RECIP_ITERATIONS)
    pc[P_ITER] = rc.iterations
    pc[P_S_LIM] = _sym_limit(t["s"], grid=t["s_b"])
    pc[P_FD_LIM] = _sym_limit(t["fd"])
    pc[P_E_LIM] = _sym_limit(t["e"])

    n_mem = config.memory_len
    w_int = np.zeros((4, n_mem), dtype=np.int64)
    w_der = np.zeros((4, n_mem), dtype=np.int64)
    macs_i, macs_d = [], []
    for c in range(4):
        mi = lut.build_gl_mac(gl_weights(-g[c, G_LAMBDA], n_mem, h), t["e"], t["w_int"], t["d_int"])
        md = lut.build_gl_mac(gl_weights(g[c, G_ETA], n_mem, h), t["e"], t["w_der"], t["d_der"])
        w_int[c] = mi.weights
        w_der[c] = md.weights
        macs_i.append(mi)
        macs_d.append(md)
    return FirmwareTables(t, config, gains, fc, kc, pc, gl.table.copy(), rc.seed.copy(), w_int, w_der,
                          gl, rc, macs_i, macs_d)
