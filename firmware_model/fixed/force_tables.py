"""Integer constants and kernel layout of the fixed-point inner force loop (fixed/force_loop.py).

`build_force_tables(gains, config, inner_config, inner_gains, memory_len) -> ForceTables`: the
AFSMC outer law's tables (`tables.build_tables`, unchanged) plus the inner loop's per-corner and
global constants, each quantised half up into its format of the one table (`formats.toml`,
section "Inner force loop"; a constant that does not fit raises ConfigError naming it), the trim's
Grunwald-Letnikov weights (`lut.build_gl_mac`, L = memory_len) and the limits. The builder also
proves, from the quantised constants and the full input ranges, that the flow-demand and command
accumulators cannot overflow (`range_proof`).

Layout shared by the integer kernel and the quantised float twin (fixed/twin.py):

- `ffc (N_FF,)` format codes in `FFMT_NAMES` order (FF_* indices);
- `fkc (4, N_FK)` per-corner constants (FK_*), `fpc (N_FP,)` global constants and limits (FP_*);
- `tw_int, tw_der (4, L)` trim weights; `fstate (4, N_FS)` state; `fint (4, N_FI)` internals.

The actuator transducers PL and xv enter as raws of `PL_LSB_PA` and `XV_LSB_M`, the actuator-sensor
frame's scales read from the DBC (`tables.act_sensor_boundary_from_dbc`, as `tables.IN_LSB` for the
sensor frame); the input formats pl_in, xv_in must hold its raw limits (checked by the builder).
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math

import numpy as np

from afsmc_common import ConfigError
from firmware_model.config import ControllerConfig
from firmware_model.fixed import lut, ops, table_memo
from firmware_model.fixed.formats import DEFAULT_TABLE, FormatTable, Fmt, load_table
from firmware_model.fixed.tables import (IN_LSB, IN_RAW_MAX, FirmwareTables, act_sensor_boundary_from_dbc,
                                         build_tables_uncached, copy_tables)
from firmware_model.force_loop import (IG_GA, IG_KD, IG_KF, IG_KFF, IG_KI, IG_KP, IG_KS, IG_LAMBDA, IG_ETA,
                                       IG_LEAD, N_INNER_GAINS, InnerLoopConfig)
from firmware_model.fractional import gl_weights
from firmware_model.outer_laws import (EQ_C_GND, EQ_C_REL, EQ_D_END, EQ_D_OFF, EQ_D_ON, EQ_K_END, EQ_K_REL, EQ_V_OFF,
                                       EQ_V_ON, N_EQ_CORNER)
from firmware_model.gains import CORNER_NAMES, GainSet, InnerGains, default_gains, default_inner_gains

#: Transducer LSBs (Pa, m) and symmetric raw limits of the actuator-sensor frame, from the DBC at
#: import (int24 at 2.5 Pa, int22 at 1e-8 m today; tests/test_dbc_contract.py checks them with cantools).
(PL_LSB_PA, XV_LSB_M), (PL_RAW_MAX, XV_RAW_MAX) = act_sensor_boundary_from_dbc()
#: Sensor row of the inner loop: the DBC's five corner columns, then PL and xv.
FULL_LSB = tuple(IN_LSB) + (PL_LSB_PA, XV_LSB_M)
FULL_RAW_MAX = tuple(IN_RAW_MAX) + (PL_RAW_MAX, XV_RAW_MAX)
N_FULL_IN = 7
DV_LSB = IN_LSB[1]  # Z' and W' share it (checked at import)
if IN_LSB[1] != IN_LSB[3]:
    raise RuntimeError("the inner loop forms dv = Z' - W' on raws: their DBC LSBs must be equal")
Z_LSB = IN_LSB[0]  # Z and W share it (stage E forms d = Z - W on raws)
if IN_LSB[0] != IN_LSB[2]:
    raise RuntimeError("stage E forms d = Z - W on raws: their DBC LSBs must be equal")

# ---- formats the kernel uses, in kernel order (legacy names first) ------------------------------
FFMT_NAMES = (
    "zd_in", "wd_in", "f_in", "pl_in", "xv_in", "fd", "kinvf", "kf", "e_acc", "w_int", "w_der",
    "gl_int_acc", "gl_der_acc", "u",
    "il_pred", "c_rate", "c_kf", "c_kf_f", "c_trim", "c_ff", "c_leak", "kpl", "kp_t", "ki_t", "kd_t",
    "inv_kc", "c_lead", "c_ks", "c_ksx", "g_ad", "a_ms",
    "dv_w", "dv", "dv_b", "ddv", "pdv", "dv_p", "ff", "fd_c", "dfr", "pdf", "fd_p", "dfd",
    "ef", "d_int_t", "d_der_t", "up_t", "ui_t_wide", "ui_t", "ud_t", "utr_acc", "u_trim",
    "r_term", "qv_acc", "qv", "pl_n", "rad_w", "rad", "sq", "rsq", "xv_w", "xv_ref", "dxv", "u_acc",
    "dv2", "dvms", "ddm", "ddm_b", "dms_inc", "dvms_f", "inv_ms", "w_ad", "ed", "ed_b", "inc_w", "inc",
    "kff_sum", "kff", "kff_b",
    # stage E (equivalent control, afsmc-eq-fixed)
    "z_in", "w_in", "eq_d", "eq_ad", "eq_dd", "eq_av", "eq_dlim", "eq_vlim", "eq_d_rem", "eq_d_rem_b", "eq_v_rem",
    "eq_v_rem_b", "eq_kfd", "eq_kfv", "eq_fade_w", "eq_fade_d", "eq_fade_v", "eq_fade", "eq_one", "eq_on",
    "eq_k_rel", "eq_c_rel", "eq_c_gnd", "eq_cancel_acc", "eq_cancel", "eq_acc", "eq_fd_acc",
    "eq_k_end", "eq_x", "eq_stop",
)
(FF_ZD_IN, FF_WD_IN, FF_F_IN, FF_PL_IN, FF_XV_IN, FF_FD, FF_KINVF, FF_KF, FF_E_ACC, FF_W_INT, FF_W_DER,
 FF_GL_INT_ACC, FF_GL_DER_ACC, FF_U,
 FF_PRED, FF_C_RATE, FF_C_KF, FF_C_KF_F, FF_C_TRIM, FF_C_FF, FF_C_LEAK, FF_KPL, FF_KP_T, FF_KI_T, FF_KD_T,
 FF_INV_KC, FF_C_LEAD, FF_C_KS, FF_C_KSX, FF_G_AD, FF_A_MS,
 FF_DV_W, FF_DV, FF_DV_B, FF_DDV, FF_PDV, FF_DV_P, FF_FF, FF_FD_C, FF_DFR, FF_PDF, FF_FD_P, FF_DFD,
 FF_EF, FF_D_INT_T, FF_D_DER_T, FF_UP_T, FF_UI_T_WIDE, FF_UI_T, FF_UD_T, FF_UTR_ACC, FF_U_TRIM,
 FF_R_TERM, FF_QV_ACC, FF_QV, FF_PL_N, FF_RAD_W, FF_RAD, FF_SQ, FF_RSQ, FF_XV_W, FF_XV_REF, FF_DXV, FF_U_ACC,
 FF_DV2, FF_DVMS, FF_DDM, FF_DDM_B, FF_DMS_INC, FF_DVMS_F, FF_INV_MS, FF_W_AD, FF_ED, FF_ED_B, FF_INC_W, FF_INC,
 FF_KFF_SUM, FF_KFF, FF_KFF_B,
 FF_Z_IN, FF_W_IN, FF_EQ_D, FF_EQ_AD, FF_EQ_DD, FF_EQ_AV, FF_EQ_DLIM, FF_EQ_VLIM, FF_EQ_D_REM, FF_EQ_D_REM_B,
 FF_EQ_V_REM, FF_EQ_V_REM_B, FF_EQ_KFD, FF_EQ_KFV, FF_EQ_FADE_W, FF_EQ_FADE_D, FF_EQ_FADE_V, FF_EQ_FADE, FF_EQ_ONE,
 FF_EQ_ON, FF_EQ_K_REL, FF_EQ_C_REL, FF_EQ_C_GND, FF_EQ_CANCEL_ACC, FF_EQ_CANCEL, FF_EQ_ACC,
 FF_EQ_FD_ACC, FF_EQ_K_END, FF_EQ_X, FF_EQ_STOP) = range(len(FFMT_NAMES))
N_FF = len(FFMT_NAMES)

# ---- per-corner constants fkc[c, FK_*] ------------------------------------------------------------
FK_NAMES = ("c_kf", "c_kf_f", "kp_t", "ki_t", "kd_t", "c_lead", "c_ks", "c_ksx", "g_ad", "kff0",
            "eq_k_rel", "eq_c_rel", "eq_c_gnd", "eq_d_on", "eq_d_off", "eq_kfd", "eq_v_on", "eq_v_off", "eq_kfv",
            "eq_d_end", "eq_k_end")
(FK_C_KF, FK_C_KF_F, FK_KP, FK_KI, FK_KD, FK_C_LEAD, FK_C_KS, FK_C_KSX, FK_G_AD, FK_KFF0,
 FK_EQ_K_REL, FK_EQ_C_REL, FK_EQ_C_GND, FK_EQ_D_ON, FK_EQ_D_OFF, FK_EQ_KFD, FK_EQ_V_ON, FK_EQ_V_OFF,
 FK_EQ_KFV, FK_EQ_D_END, FK_EQ_K_END) = range(len(FK_NAMES))
N_FK = len(FK_NAMES)
FK_FMT = (FF_C_KF, FF_C_KF_F, FF_KP_T, FF_KI_T, FF_KD_T, FF_C_LEAD, FF_C_KS, FF_C_KSX, FF_G_AD, FF_KFF,
          FF_EQ_K_REL, FF_EQ_C_REL, FF_EQ_C_GND, FF_EQ_DLIM, FF_EQ_DLIM, FF_EQ_KFD, FF_EQ_VLIM, FF_EQ_VLIM, FF_EQ_KFV,
          FF_EQ_DLIM, FF_EQ_K_END)

# ---- global constants and limits fpc[FP_*] (raw in the format named) -----------------------------
FP_NAMES = ("pred", "c_rate", "c_trim", "c_ff", "c_leak", "kpl", "inv_kc", "a_ms", "kinvf", "kf",
            "fd_max", "dv_lim", "qv_lim", "one", "rad_min", "xv_max", "umax_acc", "ui_lim", "inc_lim",
            "kff_lo", "kff_hi", "dvms_floor", "iterations", "eq_on", "eq_one", "eq_fd_lim")
(FP_PRED, FP_C_RATE, FP_C_TRIM, FP_C_FF, FP_C_LEAK, FP_KPL, FP_INV_KC, FP_A_MS, FP_KINVF, FP_KF,
 FP_FD_MAX, FP_DV_LIM, FP_QV_LIM, FP_ONE, FP_RAD_MIN, FP_XV_MAX, FP_UMAX_ACC, FP_UI_LIM, FP_INC_LIM,
 FP_KFF_LO, FP_KFF_HI, FP_DVMS_FLOOR, FP_ITER, FP_EQ_ON, FP_EQ_ONE, FP_EQ_FD_LIM) = range(len(FP_NAMES))
N_FP = len(FP_NAMES)
#: Stage E's constants (all 0 when the stage is off: afsmc-force-fixed).
EQ_NAMES = tuple(n for n in FK_NAMES + FP_NAMES if n.startswith("eq_"))
#: Format of each global (None: a plain integer).
FP_FMT = (FF_PRED, FF_C_RATE, FF_C_TRIM, FF_C_FF, FF_C_LEAK, FF_KPL, FF_INV_KC, FF_A_MS, FF_KINVF, FF_KF,
          FF_FD_C, FF_DV_W, FF_QV_ACC, FF_RAD_W, FF_RAD, FF_XV_W, FF_U_ACC, FF_UI_T_WIDE, FF_INC_W,
          FF_KFF, FF_KFF, FF_DVMS, None, FF_EQ_ON, FF_EQ_ONE, FF_EQ_FD_ACC)

# ---- state fstate[c, FS_*] (raws) ---------------------------------------------------------------
FS_FDR, FS_FDP, FS_DV, FS_XVR, FS_KFF, FS_DVMS, FS_STARTED = range(7)
N_FS = 7

# ---- internals fint[c, FI_*]: the inner loop's signals of the last step ----------------------------
FI_NAMES = ("pl_in", "xv_in", "fd_c", "dv", "dv_b", "dv_p", "ff", "fd_p", "dfd", "ef", "d_int_t", "d_der_t",
            "up_t", "ui_t", "ud_t", "u_trim", "r_rate", "r_kf", "r_kf_f", "r_trim", "r_ff", "r_leak", "qv_acc",
            "qv", "pl_n", "rad", "sq", "rsq", "xv_w", "xv_ref", "dxv", "u_acc", "u", "dv2", "dvms", "dvms_f",
            "inv_ms", "w_ad", "ed_b", "inc", "kff_b", "kff_next", "adapt",
            "eq_d", "eq_dd", "eq_fade_d", "eq_fade_v", "eq_fade", "eq_cancel", "eq_acc", "eq_fd")
(FI_PL, FI_XV, FI_FD_C, FI_DV, FI_DV_B, FI_DV_P, FI_FF, FI_FD_P, FI_DFD, FI_EF, FI_D_INT, FI_D_DER,
 FI_UP, FI_UI, FI_UD, FI_U_TRIM, FI_R_RATE, FI_R_KF, FI_R_KF_F, FI_R_TRIM, FI_R_FF, FI_R_LEAK, FI_QV_ACC,
 FI_QV, FI_PL_N, FI_RAD, FI_SQ, FI_RSQ, FI_XV_W, FI_XV_REF, FI_DXV, FI_U_ACC, FI_U, FI_DV2, FI_DVMS, FI_DVMS_F,
 FI_INV_MS, FI_W_AD, FI_ED_B, FI_INC, FI_KFF_B, FI_KFF_NEXT, FI_ADAPT,
 FI_EQ_D, FI_EQ_DD, FI_EQ_FADE_D, FI_EQ_FADE_V, FI_EQ_FADE, FI_EQ_CANCEL, FI_EQ_ACC, FI_EQ_FD) = range(len(FI_NAMES))
N_FI = len(FI_NAMES)
#: FF_* format of each internals column (FI_ADAPT is a 0/1 flag: None).
FI_FMT = (FF_PL_IN, FF_XV_IN, FF_FD_C, FF_DV, FF_DV_B, FF_DV_P, FF_FF, FF_FD_P, FF_DFD, FF_EF, FF_D_INT_T,
          FF_D_DER_T, FF_UP_T, FF_UI_T, FF_UD_T, FF_U_TRIM, FF_R_TERM, FF_R_TERM, FF_R_TERM, FF_R_TERM, FF_R_TERM,
          FF_R_TERM, FF_QV_ACC, FF_QV, FF_PL_N, FF_RAD, FF_SQ, FF_RSQ, FF_XV_W, FF_XV_REF, FF_DXV, FF_U_ACC, FF_U,
          FF_DV2, FF_DVMS, FF_DVMS_F, FF_INV_MS, FF_W_AD, FF_ED_B, FF_INC, FF_KFF_B, FF_KFF, None,
          FF_EQ_D, FF_EQ_DD, FF_EQ_FADE_D, FF_EQ_FADE_V, FF_EQ_FADE, FF_EQ_CANCEL, FF_EQ_ACC, FF_FD)

# ---- status: the legacy layout (status[0] flags, [1..6] the outer law's saturating points), then
# the inner loop's points. "guard" points provably cannot change the result (see formats.toml).
FSAT_POINTS = ("fd_max", "dv", "qv_guard", "rad_floor", "xv", "u", "ui_t", "dvms_floor", "inc_guard", "kff",
               "eq_fade", "eq_fd_guard")
(FSC_FDMAX, FSC_DV, FSC_QV, FSC_RAD, FSC_XV, FSC_U, FSC_UI, FSC_DVMS, FSC_INC, FSC_KFF, FSC_EQ_FADE,
 FSC_EQ_FD) = range(8, 20)
N_FSTATUS = 20

#: Narrowing points of the inner loop (stage, from, to, rounding, overflow): what the kernel does.
FORCE_STAGES = (
    ("F0 clamp", "fd", "fd_c", "-", "SAT fd_max"), ("F1 dv", "zd_in - wd_in", "dv_w -> dv", "exact", "SAT dv"),
    ("F1 dv_b", "dv", "dv_b", "half_up", "checked"),
    ("F1 fd_p", "fd_c + P dfr", "fd_p", "half_up", "checked"), ("F1 dv_p", "dv + P ddv", "dv_p", "half_up", "checked"),
    ("F1 ff", "c_ff x dv_p", "ff", "half_up", "checked"),
    ("F2 ef", "kinvf fd_c - kf f_in", "e_acc -> ef", "half_up", "checked"),
    ("F2 GL", "gl acc (48 b)", "d_int_t/d_der_t", "half_up", "checked"),
    ("F2 trim", "Kp ef, Ki D, Kd D", "up_t/ui_t/ud_t", "exact", "SAT ui_t"),
    ("F2 u_trim", "utr_acc", "u_trim", "half_up", "checked"),
    ("F3 terms", "coef x signal", "r_term (frac 40)", "half_up", "checked"),
    ("F3 qv", "qv_acc", "qv", "half_up", "GUARD qv"), ("F3 pl_n", "kpl x pl_in", "pl_n", "half_up", "checked"),
    ("F3 rad", "1 - sgn(qv) pl_n", "rad", "exact", "SAT rad_floor"),
    ("F3 sqrt", "rad", "sq", "nearest (digit by digit)", "checked"),
    ("F3 rsq", "sq", "rsq", "half_up (recip)", "checked"), ("F3 xv", "qv x rsq", "xv_w", "half_up", "checked"),
    ("F3 xv_ref", "xv_w", "xv_ref", "-", "SAT xv"),
    ("F4 u", "u_acc (exact)", "u", "half_up", "SAT u"),
    ("F5 dv2", "dv x dv_b", "dv2", "exact", "checked"), ("F5 ddm_b", "dv2 - dvms", "ddm_b", "half_up", "checked"),
    ("F5 dvms", "dvms + a_ms ddm_b", "dvms", "exact", "checked"), ("F5 floor", "dvms", "dvms_f", "-", "SAT dvms_floor"),
    ("F5 inv", "dvms_f", "inv_ms", "half_up (recip)", "checked"), ("F5 w_ad", "g_ad x inv_ms", "w_ad", "half_up", "checked"),
    ("F5 ed_b", "ef x dv_b", "ed_b", "half_up", "checked"), ("F5 inc", "ed_b x w_ad", "inc", "exact", "GUARD inc"),
    ("F5 kff", "kff + inc", "kff", "exact", "SAT kff"), ("F5 kff_b", "kff", "kff_b", "half_up", "checked"),
    # stage E, before F0 (afsmc-eq-fixed only)
    ("E d", "z_in - w_in, |d|", "eq_d, eq_ad", "exact", "checked"),
    ("E dd", "zd_in - wd_in, |dd|", "eq_dd, eq_av", "exact", "checked"),
    ("E rem", "x_off - |x|", "eq_d_rem/eq_v_rem -> *_rem_b", "half_up", "checked"),
    ("E fade", "kfd d_rem_b, kfv v_rem_b", "eq_fade_w -> eq_fade_d/v", "half_up", "SAT eq_fade"),
    ("E fade2", "fade_d x fade_v", "eq_fade", "half_up", "checked"),
    ("E cancel", "k_rel d + c_rel dd", "eq_cancel_acc -> eq_cancel", "half_up", "checked"),
    ("E eq", "fade x cancel + c_gnd wd_in", "eq_acc", "exact", "checked"),
    ("E stop", "|d| - d_end beyond d_end, k_end x", "eq_x, eq_stop", "exact", "checked"),
    ("E fd", "fd + eq_acc -+ eq_stop", "eq_fd_acc -> fd", "half_up", "GUARD eq_fd"),
)


@dataclass
class ForceTables:
    """Everything the fixed inner loop loads (with the outer law's FirmwareTables)."""

    outer: FirmwareTables
    table: FormatTable
    inner_config: InnerLoopConfig
    inner_gains: np.ndarray  # (4, N_INNER_GAINS) float, IG_* columns
    ffc: np.ndarray
    fkc: np.ndarray
    fpc: np.ndarray
    tw_int: np.ndarray
    tw_der: np.ndarray
    trim_int: list = field(default_factory=list)  # lut.GLMac per corner (bounds)
    trim_der: list = field(default_factory=list)

    def fmt(self, index_or_name) -> Fmt:
        name = FFMT_NAMES[index_or_name] if isinstance(index_or_name, (int, np.integer)) else index_or_name
        return self.table[name]

    def value(self, raw, ff_index: int):
        """Raw(s) in format FFMT_NAMES[ff_index] as exact float64 values."""
        return np.ldexp(np.asarray(raw, dtype=np.float64), -self.fmt(ff_index).frac_bits)

    def qfmt(self) -> np.ndarray:
        """(N_FF, 4) float64 [2^frac, 2^-frac, min value, max value] per format (the float twin)."""
        out = np.zeros((N_FF, 4))
        for i, n in enumerate(FFMT_NAMES):
            f = self.table[n]
            out[i] = (math.ldexp(1.0, f.frac_bits), math.ldexp(1.0, -f.frac_bits), f.min_value, f.max_value)
        return out

    def values(self) -> dict[str, np.ndarray]:
        """The constants as exact float64 values (raw * 2^-frac), keyed like the kernel arrays."""
        fk = np.zeros(self.fkc.shape)
        for k in range(N_FK):
            fk[:, k] = self.value(self.fkc[:, k], FK_FMT[k])
        fp = np.zeros(N_FP)
        for k in range(N_FP):
            fp[k] = float(self.fpc[k]) if FP_FMT[k] is None else float(self.value(self.fpc[k], FP_FMT[k]))
        return {"fkc": fk, "fpc": fp, "tw_int": self.value(self.tw_int, FF_W_INT),
                "tw_der": self.value(self.tw_der, FF_W_DER)}

    def items(self):
        """(name, Fmt, int64 array) of every inner-loop constant, for exporters (stage E's only when
        it is on: an afsmc-force-fixed export is unchanged; the loader takes them as 0 if absent)."""
        skip = () if self.fpc[FP_EQ_ON] else EQ_NAMES
        for k, name in enumerate(FK_NAMES):
            if name not in skip:
                yield name, self.fmt(FK_FMT[k]), self.fkc[:, k].copy()
        for k, name in enumerate(FP_NAMES):
            if FP_FMT[k] is not None and name not in skip:
                yield name, self.fmt(FP_FMT[k]), self.fpc[k:k + 1].copy()
        yield "trim_w_int", self.fmt(FF_W_INT), self.tw_int.copy()
        yield "trim_w_der", self.fmt(FF_W_DER), self.tw_der.copy()


def _const(name: str, value: float, fmt: Fmt, what: str = "") -> int:
    raw, flags = ops.quantize_exact(float(value), fmt, ops.RND_HALF_UP, ops.OVF_CHECKED)
    if flags & ops.FLAGS_ERROR:
        where = f" ({what})" if what else ""
        raise ConfigError(f"inner-loop constant {name}{where} = {value:.6g} does not fit its format {fmt.short} "
                          f"[{fmt.min_value:.6g}, {fmt.max_value:.6g}]")
    return raw


def _floor_raw(value: float, fmt: Fmt) -> int:
    """Largest raw of fmt at or below value (a limit never exceeds the float design's)."""
    raw, flags = ops.quantize_exact(float(value), fmt, ops.RND_FLOOR, ops.OVF_CHECKED)
    if flags & ops.FLAGS_ERROR:
        raise ConfigError(f"inner-loop limit {value:.6g} does not fit its format {fmt.short}")
    return raw


def _inner_gain_array(gains: GainSet, inner_gains) -> np.ndarray:
    if inner_gains is None:
        inner_gains = (gains.inner_array() if getattr(gains, "inner", None) is not None
                       else np.array([gi.to_tuple() for gi in default_inner_gains()]))
    ig = np.array(inner_gains, dtype=np.float64)
    if ig.shape == (N_INNER_GAINS,):
        ig = np.tile(ig, (4, 1))
    if ig.shape != (4, N_INNER_GAINS):
        raise ConfigError(f"inner gains must have shape (4, {N_INNER_GAINS}), got {ig.shape}")
    for cname, row in zip(CORNER_NAMES, ig):
        InnerGains.from_dict(dict(zip(InnerGains.keys(), (float(v) for v in row))), cname)  # bounds
    return ig


#: build_force_tables' memo (firmware_model/fixed/table_memo.py): keyed on the value of every input
FORCE_TABLES_MEMO = table_memo.TableMemo()


def module_inputs() -> tuple:
    """The module constants build_force_tables reads besides build_tables' (part of its memo key)."""
    from firmware_model.fixed import tables

    return (tables.module_inputs(), IN_LSB, IN_RAW_MAX, PL_LSB_PA, XV_LSB_M, PL_RAW_MAX, XV_RAW_MAX, DV_LSB, Z_LSB)


def build_force_tables(gains: GainSet | None = None, config: ControllerConfig | None = None,
                       inner_config: InnerLoopConfig | None = None, inner_gains=None, memory_len: int = 64,
                       table: FormatTable | None = None) -> ForceTables:
    """All constants of the fixed AFSMC + inner force loop (None: the defaults; the inner gains
    from the gain set's inner block, else the defaults). ConfigError if one does not fit.

    Memoised on the value of every input (`FORCE_TABLES_MEMO`, table_memo's docstring): a repeated
    build returns a copy of the first one's result, holding this call's gains, configs and table."""
    gains = default_gains("afsmc") if gains is None else gains
    config = ControllerConfig() if config is None else config
    ic = InnerLoopConfig(h_s=config.h_s) if inner_config is None else inner_config
    try:
        ig_key = None if inner_gains is None else table_memo.exact(np.asarray(inner_gains, dtype=np.float64))
        tkey = table_memo.table_key(table, DEFAULT_TABLE)
        key = ("force", table_memo.gains_key(gains), table_memo.exact(config), table_memo.exact(ic), ig_key,
               table_memo.exact(memory_len), tkey, table_memo.exact(module_inputs()))
    except (table_memo.Unkeyable, TypeError, ValueError):
        return build_force_tables_uncached(gains, config, ic, inner_gains, memory_len, table)
    hit = FORCE_TABLES_MEMO.get(key)
    if hit is not None:
        t = table_memo.copy_format_table(hit.table) if table is None else table
        return copy_force_tables(hit, gains=gains, config=config, inner_config=ic, table=t)
    ft = build_force_tables_uncached(gains, config, ic, inner_gains, memory_len,
                                     table_memo.default_table(tkey, DEFAULT_TABLE) if table is None else table)
    FORCE_TABLES_MEMO.put(key, copy_force_tables(ft, table=table_memo.copy_format_table(ft.table)))
    return ft


def copy_force_tables(ft: ForceTables, *, table=None, gains=None, config=None, inner_config=None) -> ForceTables:
    """ft with new arrays throughout (its outer tables' too); the arguments given replace the
    format table (both levels), the gain set, the controller config and the inner config."""
    oc = {k: v for k, v in (("table", table), ("gains", gains), ("config", config)) if v is not None}
    fc = {k: v for k, v in (("table", table), ("inner_config", inner_config)) if v is not None}
    return table_memo.copy_arrays(ft, outer=copy_tables(ft.outer, **oc), **fc)


def build_force_tables_uncached(gains: GainSet | None = None, config: ControllerConfig | None = None,
                                inner_config: InnerLoopConfig | None = None, inner_gains=None,
                                memory_len: int = 64, table: FormatTable | None = None) -> ForceTables:
    """build_force_tables without its memo (the build itself)."""
    gains = default_gains("afsmc") if gains is None else gains
    config = ControllerConfig() if config is None else config
    ic = InnerLoopConfig(h_s=config.h_s) if inner_config is None else inner_config
    if not isinstance(ic, InnerLoopConfig):
        raise ConfigError(f"inner_config must be an InnerLoopConfig, got {type(ic).__name__}")
    if ic.h_s != config.h_s:
        raise ConfigError(f"inner-loop h_s = {ic.h_s:g} must equal the controller's h_s = {config.h_s:g}")
    if not (isinstance(memory_len, (int, np.integer)) and 1 <= memory_len <= 256):
        raise ConfigError(f"trim memory_len = {memory_len!r} must be an integer in [1, 256]")
    table = load_table() if table is None else table
    missing = [n for n in FFMT_NAMES if n not in table]
    if missing:
        raise ConfigError(f"format table lacks signals {missing}")
    outer = build_tables_uncached(gains, config, table)
    t = table
    ig = _inner_gain_array(gains, inner_gains)
    for n, rmax in (("pl_in", PL_RAW_MAX), ("xv_in", XV_RAW_MAX)):
        if t[n].frac_bits != 0 or t[n].min_raw > -rmax or t[n].max_raw < rmax:
            raise ConfigError(f"input format {n} = {t[n].short} must hold the raw range +-{rmax} as integers")
    h = ic.h_s
    ap = ic.piston_area_m2
    psup = ic.supply_pressure_pa
    inv_kq = 1.0 / (ic.flow_gamma * math.sqrt(psup))
    kc_v = ic.valve_gain_m_per_v
    ffc = np.array([t[n].code for n in FFMT_NAMES], dtype=np.int64)

    fkc = np.zeros((4, N_FK), dtype=np.int64)
    for c in range(4):
        g = ig[c]
        c_kf = g[IG_KF] * inv_kq / ap
        vals = (c_kf, c_kf * IN_LSB[4], g[IG_KP], g[IG_KI], g[IG_KD], g[IG_LEAD] * ic.valve_tau_s / (h * kc_v),
                g[IG_KS] / kc_v, g[IG_KS] * XV_LSB_M / kc_v, h * g[IG_GA] / DV_LSB, g[IG_KFF])
        for k in range(len(vals)):  # the inner gains; stage E: _equivalent_constants
            fkc[c, k] = _const(FK_NAMES[k], vals[k], t[FFMT_NAMES[FK_FMT[k]]], f"corner {CORNER_NAMES[c]}")

    fp = np.zeros(N_FP, dtype=np.int64)
    fmt = lambda k: t[FFMT_NAMES[FP_FMT[k]]]  # noqa: E731
    consts = {FP_PRED: ic.predict_samples, FP_C_RATE: inv_kq / (ap * h), FP_C_TRIM: psup * inv_kq,
              FP_C_FF: ic.oil_sigma * ap * inv_kq * DV_LSB, FP_C_LEAK: ic.leak_beta_per_s * inv_kq * PL_LSB_PA,
              FP_KPL: PL_LSB_PA / psup, FP_INV_KC: 1.0 / kc_v, FP_A_MS: h / ic.adapt_norm_tau_s,
              FP_KINVF: 1.0 / ic.fref_n, FP_KF: IN_LSB[4] / ic.fref_n}
    for k, v in consts.items():
        fp[k] = _const(FP_NAMES[k], v, fmt(k))
    fd_max = ic.fd_max_frac * ap * psup
    fp[FP_FD_MAX] = _floor_raw(fd_max, fmt(FP_FD_MAX))
    # on the 18-bit copy's grid, so rounding dv into dv_b cannot overflow (frac of dv_w = dv's)
    fp[FP_DV_LIM] = t["dv_b"].max_raw << (t["dv"].frac_bits - t["dv_b"].frac_bits)
    # the guard of qv at the 27-bit format's largest value, on the accumulator's grid
    fp[FP_QV_LIM] = t["qv"].max_raw << (t["qv_acc"].frac_bits - t["qv"].frac_bits)
    fp[FP_ONE] = _const("one", 1.0, fmt(FP_ONE))
    fp[FP_RAD_MIN] = _const("rad_min", ic.radicand_min_frac, fmt(FP_RAD_MIN), "radicand_min_frac")
    xv_max = kc_v * ic.u_max_v
    if xv_max > t["xv_ref"].max_value:
        raise ConfigError(f"spool limit Kc u_max = {xv_max:g} m does not fit xv_ref ({t['xv_ref'].short})")
    fp[FP_XV_MAX] = _floor_raw(xv_max, fmt(FP_XV_MAX))
    if ic.u_max_v > t["u"].max_value:
        raise ConfigError(f"u_max_v = {ic.u_max_v:g} does not fit the command format {t['u'].short}")
    fp[FP_UMAX_ACC] = _floor_raw(ic.u_max_v, fmt(FP_UMAX_ACC))
    if fp[FP_UMAX_ACC] & ((1 << (t["u_acc"].frac_bits - t["u"].frac_bits)) - 1):
        raise ConfigError(f"u_max_v = {ic.u_max_v:g} must be on the command grid {t['u'].short}")
    fp[FP_UI_LIM] = _floor_raw(min(ic.integral_clamp, t["ui_t"].max_value), fmt(FP_UI_LIM))
    fp[FP_INC_LIM] = _floor_raw(t["inc"].max_value, fmt(FP_INC_LIM))
    fp[FP_KFF_LO] = _const("kff_min", ic.kff_min, fmt(FP_KFF_LO))
    fp[FP_KFF_HI] = _const("kff_max", ic.kff_max, fmt(FP_KFF_HI))
    fp[FP_DVMS_FLOOR] = _const("adapt_norm_floor", (ic.adapt_norm_floor_mps / DV_LSB) ** 2, fmt(FP_DVMS_FLOOR),
                               "(adapt_norm_floor_mps / dv LSB)^2")
    fp[FP_ITER] = outer.recip_lut.iterations
    _equivalent_constants(gains, t, fkc, fp)

    # radicand floor: 1/sqrt must fit rsq; the guard of qv must keep xv_ref clamped
    rad_min_v = float(t["rad"].exact(fp[FP_RAD_MIN]))
    if 1.0 / math.sqrt(rad_min_v) >= t["rsq"].max_value:
        raise ConfigError(f"radicand_min_frac = {ic.radicand_min_frac:g}: 1/sqrt = {1 / math.sqrt(rad_min_v):.4g} "
                          f"does not fit rsq ({t['rsq'].short}); it must be > {1 / t['rsq'].max_value ** 2:.4g}")
    rad_max = 1.0 + PL_RAW_MAX * PL_LSB_PA / psup
    if t["qv"].max_value / math.sqrt(rad_max) * (1 - 1e-4) <= xv_max:
        raise ConfigError(f"the flow guard |qv| <= {t['qv'].max_value:g} m would bind below Kc u_max = {xv_max:g} m")
    # the normaliser's reciprocal must fit inv_ms, and w_ad at the floor
    floor_v = float(t["dvms_f"].exact(fp[FP_DVMS_FLOOR]))
    if 1.0 / floor_v > t["inv_ms"].max_value:
        raise ConfigError(f"adapt_norm_floor_mps = {ic.adapt_norm_floor_mps:g}: 1/floor does not fit inv_ms")
    gad_max = max(float(t["g_ad"].exact(v)) for v in fkc[:, FK_G_AD])
    if gad_max / floor_v > t["w_ad"].max_value:
        raise ConfigError(f"adaptation rate ga with adapt_norm_floor_mps = {ic.adapt_norm_floor_mps:g} does not fit w_ad")

    tw_int = np.zeros((4, memory_len), dtype=np.int64)
    tw_der = np.zeros((4, memory_len), dtype=np.int64)
    mi_all, md_all = [], []
    for c in range(4):
        mi = lut.build_gl_mac(gl_weights(-ig[c, IG_LAMBDA], memory_len, h), t["ef"], t["w_int"], t["d_int_t"])
        md = lut.build_gl_mac(gl_weights(ig[c, IG_ETA], memory_len, h), t["ef"], t["w_der"], t["d_der_t"])
        tw_int[c] = mi.weights
        tw_der[c] = md.weights
        mi_all.append(mi)
        md_all.append(md)
    ft = ForceTables(outer, t, ic, ig, ffc, fkc, fp, tw_int, tw_der, mi_all, md_all)
    problems = range_proof(ft)
    if problems:
        raise ConfigError("inner-loop formats: " + "; ".join(problems))
    return ft


def _equivalent_constants(gains: GainSet, t, fkc: np.ndarray, fp: np.ndarray) -> None:
    """Stage E's constants (fkc[:, FK_EQ_*], fp[FP_EQ_*]) from the gain set's equivalent block
    (outer_laws.EQ_* order); no block: eq_on = 0 and zeros (the stage is skipped). The limits are
    quantised onto the sensor grids first, the fade slopes are 1/(x_off - x_on) of the quantised
    limits (so a fade is 1 at x_on and 0 at x_off on the grid, up to the slope's rounding)."""
    eq = gains.equivalent_array() if getattr(gains, "equivalent", None) is not None else None
    if eq is None:
        return
    fp[FP_EQ_ON] = 1
    fp[FP_EQ_ONE] = _const("eq_one", 1.0, t["eq_one"])
    fp[FP_EQ_FD_LIM] = t["fd"].max_raw << (t["eq_fd_acc"].frac_bits - t["fd"].frac_bits)
    for c in range(4):
        row = eq[c * N_EQ_CORNER:(c + 1) * N_EQ_CORNER]
        where = f"corner {CORNER_NAMES[c]}"
        fkc[c, FK_EQ_K_REL] = _const("eq_k_rel", row[EQ_K_REL] * Z_LSB, t["eq_k_rel"], where + ", k_rel_n_per_m")
        fkc[c, FK_EQ_C_REL] = _const("eq_c_rel", row[EQ_C_REL] * DV_LSB, t["eq_c_rel"], where + ", c_rel_ns_per_m")
        fkc[c, FK_EQ_C_GND] = _const("eq_c_gnd", row[EQ_C_GND] * DV_LSB, t["eq_c_gnd"], where + ", c_gnd_ns_per_m")
        fkc[c, FK_EQ_D_END] = _const("eq_d_end", row[EQ_D_END] / Z_LSB, t["eq_dlim"], where + ", d_end_m")
        fkc[c, FK_EQ_K_END] = _const("eq_k_end", row[EQ_K_END] * Z_LSB, t["eq_k_end"], where + ", k_end_n_per_m")
        for kon, koff, kslope, ion, ioff, lsb, lim, unit in (
                (FK_EQ_D_ON, FK_EQ_D_OFF, FK_EQ_KFD, EQ_D_ON, EQ_D_OFF, Z_LSB, "eq_dlim", "d"),
                (FK_EQ_V_ON, FK_EQ_V_OFF, FK_EQ_KFV, EQ_V_ON, EQ_V_OFF, DV_LSB, "eq_vlim", "v")):
            on = _const(f"eq_{unit}_on", row[ion] / lsb, t[lim], where)
            off = _const(f"eq_{unit}_off", row[ioff] / lsb, t[lim], where)
            slope = f"eq_kf{unit}"
            if off - on < 1 or 1.0 / (off - on) > t[slope].max_value:
                names = ("d_on_m", "d_off_m") if unit == "d" else ("v_on_mps", "v_off_mps")
                span = math.ceil(1.0 / t[slope].max_value)
                raise ConfigError(f"{where}: equivalent control {names[1]} - {names[0]} = {(off - on) * lsb:.4g} "
                                  f"must be >= {span * lsb:.4g} for the fixed-point model ({slope} {t[slope].short})")
            fkc[c, kon], fkc[c, koff] = on, off
            fkc[c, kslope] = _const(slope, 1.0 / (off - on), t[slope], where)


def range_proof(ft: ForceTables) -> list[str]:
    """Worst cases from the quantised constants and the full input / signal ranges: the trim sum,
    the flow accumulator and the command accumulator must hold them ([] = sound)."""
    t = ft.table
    v = ft.values()
    fk, fp = v["fkc"], v["fpc"]
    problems = []
    ef = t["ef"].max_value
    d_int = max(m.worst_acc for m in ft.trim_int) * 2.0 ** -(t["ef"].frac_bits + t["w_int"].frac_bits)
    d_der = max(m.worst_acc for m in ft.trim_der) * 2.0 ** -(t["ef"].frac_bits + t["w_der"].frac_bits)
    for name, worst in (("d_int_t", d_int), ("d_der_t", d_der)):
        if worst > t[name].max_value:
            problems.append(f"{name} can reach {worst:.6g} > {t[name].max_value:.6g}")
    utr = fk[:, FK_KP].max() * ef + fp[FP_UI_LIM] + fk[:, FK_KD].max() * min(d_der, t["d_der_t"].max_value)
    if utr > t["utr_acc"].max_value or utr > t["u_trim"].max_value:
        problems.append(f"trim sum can reach {utr:.6g} > u_trim")
    # the prediction's own bounds: |x_p| <= |x| + P |x - x_prev| <= (1 + 2 P) max|x|
    grow = 1.0 + 2.0 * fp[FP_PRED]
    fdp = fp[FP_FD_MAX] * grow
    dvp = fp[FP_DV_LIM] * grow
    for name, worst in (("fd_p", fdp), ("dfd", 2 * fdp), ("dv_p", dvp), ("pdf", 2 * fp[FP_FD_MAX] * fp[FP_PRED]),
                        ("pdv", 2 * fp[FP_DV_LIM] * fp[FP_PRED])):
        if worst > t[name].max_value:
            problems.append(f"{name} can reach {worst:.6g} > {t[name].max_value:.6g} (predict_samples too large)")
    q = (fp[FP_C_RATE] * 2 * fdp + fk[:, FK_C_KF].max() * fdp
         + fk[:, FK_C_KF_F].max() * IN_RAW_MAX[4] + fp[FP_C_TRIM] * t["u_trim"].max_value
         + fp[FP_KFF_HI] * t["ff"].max_value + fp[FP_C_LEAK] * PL_RAW_MAX)
    if q > t["qv_acc"].max_value:
        problems.append(f"flow accumulator can reach {q:.6g} > qv_acc {t['qv_acc'].max_value:.6g}")
    ff = fp[FP_C_FF] * dvp
    if ff > t["ff"].max_value:
        problems.append(f"ff can reach {ff:.6g} > {t['ff'].max_value:.6g}")
    xv = fp[FP_XV_MAX]
    u = (fp[FP_INV_KC] * xv + fk[:, FK_C_LEAD].max() * 2 * xv + fk[:, FK_C_KS].max() * xv
         + fk[:, FK_C_KSX].max() * XV_RAW_MAX)
    if u > t["u_acc"].max_value:
        problems.append(f"command accumulator can reach {u:.6g} > u_acc {t['u_acc'].max_value:.6g}")
    # stage E over the full input ranges (|d|, |dd| <= 2 x the int22 raw limit)
    d_max = IN_RAW_MAX[0] + IN_RAW_MAX[2]
    dd_max = IN_RAW_MAX[1] + IN_RAW_MAX[3]
    canc = np.abs(fk[:, FK_EQ_K_REL]).max() * d_max + np.abs(fk[:, FK_EQ_C_REL]).max() * dd_max
    eqv = canc + fk[:, FK_EQ_C_GND].max() * IN_RAW_MAX[3]
    stop = fk[:, FK_EQ_K_END].max() * d_max  # the end stop at the full |d| range, d_end = 0
    for name, worst in (("eq_cancel_acc", canc), ("eq_cancel", canc), ("eq_acc", eqv), ("eq_x", d_max),
                        ("eq_stop", stop), ("eq_fd_acc", eqv + stop + t["fd"].max_value)):
        if worst > t[name].max_value:
            problems.append(f"{name} can reach {worst:.6g} > {t[name].max_value:.6g}")
    # a fade before its clamp: |x| > x_on (>= x_on + 1 raw) so x_off - |x| <= span - 1, rounded up by at
    # most half the port grid
    for kon, koff, ks, grid in ((FK_EQ_D_ON, FK_EQ_D_OFF, FK_EQ_KFD, "eq_d_rem_b"),
                                (FK_EQ_V_ON, FK_EQ_V_OFF, FK_EQ_KFV, "eq_v_rem_b")):
        half = 0.5 * t[grid].resolution
        worst = (fk[:, ks] * (fk[:, koff] - fk[:, kon] - 1 + half)).max()
        if worst > t["eq_fade_w"].max_value:
            problems.append(f"the {grid[3]} fade can reach {worst:.6g} > eq_fade_w {t['eq_fade_w'].max_value:.6g}")
    return problems
