"""Integer-only fixed-point model of the AFSMC through the inner force loop (registry kind
`afsmc-force-fixed`; the float design is firmware_model/force_loop.py, docs/controller.md).

Per corner: the integer AFSMC outer law (`controller.afsmc_outer`, the legacy stages 1-7, shared)
gives Fd; `fixed_inner` then runs the inner loop on int64 raws, one fixed-point operation per
line with its output format from the one table (formats.toml, "Inner force loop"), rounding
RND_HALF_UP and overflow OVF_CHECKED (must never trigger) except at the declared saturating points
counted in status[8..17] (`force_tables.FSAT_POINTS`). Stages (formats in docs/fixed_point.md
section 8):

 F0  fd_c  = sat(Fd, 0.9 Ap Psup)                                          [SAT fd_max]
 F1  dv    = sat(zd_in - wd_in) [SAT dv], dv_b = round(dv);  fd_p = round(fd_c + P (fd_c - fd_c[k-1])),
     dv_p  = round(dv + P (dv - dv[k-1])),  ff = round(c_ff dv_p)            (prediction)
 F2  ef    = round(kinvf fd_c - kf f_in); ring[pos] = ef; GL MACs (L = 64) -> D^-lambda, D^eta;
     u_trim = round(Kp ef + sat(Ki D^-lambda) [SAT ui_t] + Kd D^eta)         (FOPID trim)
 F3  qv    = guard(round(c_rate (fd_p - fd_p[k-1]) + c_kf fd_p - c_kf_f f_in + c_trim u_trim
                         + kff_b ff + c_leak pl_in))                         [GUARD qv]
     rad   = max(1 - sgn(qv) round(kpl pl_in), rad_min)                      [SAT rad_floor]
     sq    = sqrt(rad) (lut.sqrt_fx),  rsq = recip(sq) (lut.recip),  xv_ref = sat(round(qv rsq), Kc u_max) [SAT xv]
 F4  u     = sat(inv_kc xv_ref + c_lead (xv_ref - xv_ref[k-1]) + c_ks xv_ref[k-1] - c_ksx xv_in, u_max) [SAT u]
 E   (afsmc-eq-fixed, before F0) fd += fade_d(|z-w|) fade_v(|zd-wd|) (k_rel d + c_rel dd) + c_gnd wd
         - sgn(d) k_end max(|d| - d_end, 0)                                  [SAT eq_fade, GUARD eq_fd]
 F5  dvms  = dvms + a_ms round(dv dv_b - dvms);  w_ad = round(g_ad recip(max(dvms, floor))) [SAT dvms_floor]
     kff   = sat(kff + guard(round(ef dv_b) w_ad), [kff_min, kff_max])  unless the valve saturates [SAT kff]

The flow demand is carried in metres of spool at the supply radicand: every Pa/s term of the
float design is multiplied by inv_kq = 1 / (gamma sqrt(Psup)), folded into its coefficient, so
q / (gamma sqrt(Psup - sgn PL)) becomes qv / sqrt(rad) with rad = 1 - sgn(qv) PL / Psup.

The sensor conversion float -> raw is the ADC / frame boundary (`quantise_full`), outside the step.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from afsmc_common import ConfigError
from firmware_model.config import ControllerConfig
from firmware_model.fixed import ops, step_gen
from firmware_model.fixed.controller import afsmc_outer, runs_generated_step
from firmware_model.fixed.formats import ACC_BITS, FormatTable
from firmware_model.fixed.force_tables import (
    FF_A_MS, FF_C_FF, FF_C_KF, FF_C_KF_F, FF_C_KS, FF_C_KSX, FF_C_LEAD, FF_C_LEAK, FF_C_RATE, FF_C_TRIM, FF_D_DER_T,
    FF_D_INT_T, FF_DDM, FF_DDM_B, FF_DDV, FF_DFD, FF_DFR, FF_DMS_INC, FF_DV, FF_DV2, FF_DV_B, FF_DV_P, FF_DV_W,
    FF_DVMS, FF_DVMS_F, FF_DXV, FF_E_ACC, FF_ED, FF_ED_B, FF_EF, FF_F_IN, FF_FD, FF_FD_C, FF_FD_P, FF_FF, FF_G_AD,
    FF_INC, FF_INC_W, FF_INV_KC, FF_INV_MS, FF_KD_T, FF_KF, FF_KFF, FF_KFF_B, FF_KFF_SUM, FF_KI_T, FF_KINVF,
    FF_KP_T, FF_KPL, FF_PDF, FF_PDV, FF_PL_IN, FF_PL_N, FF_PRED, FF_QV, FF_QV_ACC, FF_R_TERM, FF_RAD, FF_RAD_W,
    FF_RSQ, FF_SQ, FF_U, FF_U_ACC, FF_U_TRIM, FF_UD_T, FF_UI_T, FF_UI_T_WIDE, FF_UP_T, FF_UTR_ACC, FF_W_AD,
    FF_W_DER, FF_W_INT, FF_WD_IN, FF_XV_IN, FF_XV_REF, FF_XV_W, FF_ZD_IN,
    FI_ADAPT, FI_D_DER, FI_D_INT, FI_DFD, FI_DV, FI_DV2, FI_DV_B, FI_DV_P, FI_DVMS, FI_DVMS_F, FI_DXV, FI_ED_B,
    FI_EF, FI_FD_C, FI_FD_P, FI_FF, FI_INC, FI_INV_MS, FI_KFF_B, FI_KFF_NEXT, FI_PL, FI_PL_N, FI_QV, FI_QV_ACC,
    FI_R_FF, FI_R_KF, FI_R_KF_F, FI_R_LEAK, FI_R_RATE, FI_R_TRIM, FI_RAD, FI_RSQ, FI_SQ, FI_U, FI_U_ACC, FI_U_TRIM,
    FI_UD, FI_UI, FI_UP, FI_W_AD, FI_XV, FI_XV_REF, FI_XV_W,
    FK_C_KF, FK_C_KF_F, FK_C_KS, FK_C_KSX, FK_C_LEAD, FK_G_AD, FK_KD, FK_KFF0, FK_KI, FK_KP,
    FP_A_MS, FP_C_FF, FP_C_LEAK, FP_C_RATE, FP_C_TRIM, FP_DV_LIM, FP_DVMS_FLOOR, FP_FD_MAX, FP_INC_LIM,
    FP_INV_KC, FP_ITER, FP_KF, FP_KFF_HI, FP_KFF_LO, FP_KINVF, FP_KPL, FP_ONE, FP_PRED, FP_QV_LIM, FP_RAD_MIN,
    FP_UI_LIM, FP_UMAX_ACC, FP_XV_MAX,
    FS_DV, FS_DVMS, FS_FDP, FS_FDR, FS_KFF, FS_STARTED, FS_XVR,
    FSAT_POINTS, FSC_DV, FSC_DVMS, FSC_FDMAX, FSC_INC, FSC_KFF, FSC_QV, FSC_RAD, FSC_U, FSC_UI, FSC_XV,
    FULL_LSB, FULL_RAW_MAX, N_FI, N_FS, N_FSTATUS, N_FULL_IN, ForceTables, build_force_tables,
    FF_EQ_ACC, FF_EQ_AD, FF_EQ_AV, FF_EQ_C_GND, FF_EQ_C_REL, FF_EQ_CANCEL, FF_EQ_CANCEL_ACC, FF_EQ_D, FF_EQ_D_REM,
    FF_EQ_D_REM_B, FF_EQ_DD, FF_EQ_DLIM, FF_EQ_FADE, FF_EQ_FADE_D, FF_EQ_FADE_V, FF_EQ_FADE_W, FF_EQ_FD_ACC,
    FF_EQ_K_REL, FF_EQ_KFD, FF_EQ_KFV, FF_EQ_V_REM, FF_EQ_V_REM_B, FF_EQ_VLIM, FF_W_IN, FF_Z_IN,
    FF_EQ_K_END, FF_EQ_STOP, FF_EQ_X, FK_EQ_D_END, FK_EQ_K_END,
    FI_EQ_ACC, FI_EQ_CANCEL, FI_EQ_D, FI_EQ_DD, FI_EQ_FADE, FI_EQ_FADE_D, FI_EQ_FADE_V, FI_EQ_FD,
    FK_EQ_C_GND, FK_EQ_C_REL, FK_EQ_D_OFF, FK_EQ_D_ON, FK_EQ_K_REL, FK_EQ_KFD, FK_EQ_KFV, FK_EQ_V_OFF, FK_EQ_V_ON,
    FP_EQ_FD_LIM, FP_EQ_ON, FP_EQ_ONE, FSC_EQ_FADE, FSC_EQ_FD,
)
from firmware_model.fixed.lut import gl_mac_pair, recip, sqrt_fx
from firmware_model.fixed.ops import (OVF_CHECKED, RND_HALF_UP, fx_abs, fx_add, fx_mul, fx_resize, fx_sub,
                                      fx_to_float)
from firmware_model.fixed.tables import (F_FD, F_PHI_B, F_S, F_XI2, I_FD, I_PHI_B, I_S, I_XI2, N_INT)
from firmware_model.force_loop import (FD_E, FD_FD, FD_KFF, FD_PHI, FD_S, FD_SPARE, FD_TRIM, FD_U, FD_XI2,
                                       FD_XVREF, N_INNER_SENSORS, InnerLoopConfig)
from firmware_model.gains import CORNER_NAMES, GainSet
from firmware_model.reference import N_DIAG

RND = RND_HALF_UP
CHK = OVF_CHECKED
#: The full sensor row's LSBs and raw limits (DBC corner columns, then PL and xv), for the kernels.
FULL_INPUT_LSB = np.array(FULL_LSB, dtype=np.float64)
FULL_INPUT_RAW_MAX = np.array(FULL_RAW_MAX, dtype=np.int64)
N_STATE = 1  # the outer law's phi_hat (controller.ST_PHI)


@njit(cache=True, inline="always")
def _sat(v, lim, status, k):
    """Declared saturating point k: clamp to [-lim, lim] and count the event in status[k]."""
    if v > lim:
        status[k] += 1
        return lim
    if v < -lim:
        status[k] += 1
        return -lim
    return v


# The stages below (fade .. adapt_kff, fixed_inner) are inlined into fixed_force_step (numba's
# inline="always"): as calls, each one paid numba's reference counting of its array arguments (an
# atomic incref/decref pair per array) and the calling convention, about 1.5 us of the 4-corner
# step. The fixed-point ops inside them stay calls: inlining those too made the step's compile
# about 5x longer for some 20 % (docs/performance.md, "The fixed-point step").
@njit(cache=True, inline="always")
def fade(ax, x_on, x_off, slope, lim_fmt, ax_fmt, rem_fmt, remb_fmt, slope_fmt, ffc, one, status):
    """One linear fade of stage E on raws: 1 if |x| <= x_on, 0 if |x| >= x_off, else
    sat(round(slope round(x_off - |x|)), 1) [SAT eq_fade] (slope = 1/(x_off - x_on), precomputed)."""
    if ax <= x_on:  # same grid (frac 0)
        return one
    if ax >= x_off:
        return 0
    rem = fx_sub(x_off, ffc[lim_fmt], ax, ffc[ax_fmt], ffc[rem_fmt], RND, CHK, status)
    remb = fx_resize(rem, ffc[rem_fmt], ffc[remb_fmt], RND, CHK, status)
    fw = fx_mul(slope, ffc[slope_fmt], remb, ffc[remb_fmt], ffc[FF_EQ_FADE_W], RND, CHK, status)
    if fw > one:  # eq_fade_w and the fades share u1.16
        status[FSC_EQ_FADE] += 1
        fw = one
    return fw


@njit(cache=True, inline="always")
def equivalent(c, fd, sfull, ffc, fkc, fpc, fint, status):
    """Stage E (afsmc-eq-fixed): fd' = round(guard(fd + round(fade_d fade_v) round(k_rel d + c_rel dd)
    + c_gnd wd_in -+ k_end x)) [GUARD eq_fd], d = z_in - w_in, dd = zd_in - wd_in, x = |d| - d_end
    beyond d_end (else 0; the end stop, subtracted for d > 0) (outer_laws.equivalent_force on the
    sensor grids). Returns fd' raw (format fd)."""
    one = fpc[FP_EQ_ONE]
    d = fx_sub(sfull[c, 0], ffc[FF_Z_IN], sfull[c, 2], ffc[FF_W_IN], ffc[FF_EQ_D], RND, CHK, status)
    ad = fx_abs(d, ffc[FF_EQ_D], ffc[FF_EQ_AD], RND, CHK, status)
    fdd = fade(ad, fkc[c, FK_EQ_D_ON], fkc[c, FK_EQ_D_OFF], fkc[c, FK_EQ_KFD], FF_EQ_DLIM, FF_EQ_AD, FF_EQ_D_REM,
               FF_EQ_D_REM_B, FF_EQ_KFD, ffc, one, status)
    dd = fx_sub(sfull[c, 1], ffc[FF_ZD_IN], sfull[c, 3], ffc[FF_WD_IN], ffc[FF_EQ_DD], RND, CHK, status)
    av = fx_abs(dd, ffc[FF_EQ_DD], ffc[FF_EQ_AV], RND, CHK, status)
    fvv = fade(av, fkc[c, FK_EQ_V_ON], fkc[c, FK_EQ_V_OFF], fkc[c, FK_EQ_KFV], FF_EQ_VLIM, FF_EQ_AV, FF_EQ_V_REM,
               FF_EQ_V_REM_B, FF_EQ_KFV, ffc, one, status)
    fa = fx_mul(fdd, ffc[FF_EQ_FADE_D], fvv, ffc[FF_EQ_FADE_V], ffc[FF_EQ_FADE], RND, CHK, status)
    ck = fx_mul(fkc[c, FK_EQ_K_REL], ffc[FF_EQ_K_REL], d, ffc[FF_EQ_D], ffc[FF_EQ_CANCEL_ACC], RND, CHK, status)
    cc = fx_mul(fkc[c, FK_EQ_C_REL], ffc[FF_EQ_C_REL], dd, ffc[FF_EQ_DD], ffc[FF_EQ_CANCEL_ACC], RND, CHK, status)
    ca = fx_add(ck, ffc[FF_EQ_CANCEL_ACC], cc, ffc[FF_EQ_CANCEL_ACC], ffc[FF_EQ_CANCEL_ACC], RND, CHK, status)
    cn = fx_resize(ca, ffc[FF_EQ_CANCEL_ACC], ffc[FF_EQ_CANCEL], RND, CHK, status)
    t1 = fx_mul(fa, ffc[FF_EQ_FADE], cn, ffc[FF_EQ_CANCEL], ffc[FF_EQ_ACC], RND, CHK, status)
    t2 = fx_mul(fkc[c, FK_EQ_C_GND], ffc[FF_EQ_C_GND], sfull[c, 3], ffc[FF_WD_IN], ffc[FF_EQ_ACC], RND, CHK, status)
    eq = fx_add(t1, ffc[FF_EQ_ACC], t2, ffc[FF_EQ_ACC], ffc[FF_EQ_ACC], RND, CHK, status)
    fs = fx_add(fd, ffc[FF_FD], eq, ffc[FF_EQ_ACC], ffc[FF_EQ_FD_ACC], RND, CHK, status)
    # the end stop: x and its product run on every sample (0 within d_end), the RTL's mux order
    x = 0
    if ad > fkc[c, FK_EQ_D_END]:  # same grid (frac 0)
        x = fx_sub(ad, ffc[FF_EQ_AD], fkc[c, FK_EQ_D_END], ffc[FF_EQ_DLIM], ffc[FF_EQ_X], RND, CHK, status)
    st = fx_mul(fkc[c, FK_EQ_K_END], ffc[FF_EQ_K_END], x, ffc[FF_EQ_X], ffc[FF_EQ_STOP], RND, CHK, status)
    if d > 0:  # towards static: against d's sign
        fs = fx_sub(fs, ffc[FF_EQ_FD_ACC], st, ffc[FF_EQ_STOP], ffc[FF_EQ_FD_ACC], RND, CHK, status)
    else:
        fs = fx_add(fs, ffc[FF_EQ_FD_ACC], st, ffc[FF_EQ_STOP], ffc[FF_EQ_FD_ACC], RND, CHK, status)
    fdn = fx_resize(_sat(fs, fpc[FP_EQ_FD_LIM], status, FSC_EQ_FD), ffc[FF_EQ_FD_ACC], ffc[FF_FD], RND, CHK, status)
    fint[c, FI_EQ_D] = d
    fint[c, FI_EQ_DD] = dd
    fint[c, FI_EQ_FADE_D] = fdd
    fint[c, FI_EQ_FADE_V] = fvv
    fint[c, FI_EQ_FADE] = fa
    fint[c, FI_EQ_CANCEL] = cn
    fint[c, FI_EQ_ACC] = eq
    fint[c, FI_EQ_FD] = fdn
    return fdn


@njit(cache=True, inline="always")
def predict(c, fd, sfull, ffc, fpc, fstate, fint, status):
    """F0-F1: the demand clamp, dv and the one-sample prediction of fd and dv (first sample: no
    differences). Returns (fd_c, dv, dv_b, fd_p, dfd, ff)."""
    fdc = fx_resize(_sat(fd, fpc[FP_FD_MAX], status, FSC_FDMAX), ffc[FF_FD], ffc[FF_FD_C], RND, CHK, status)
    dvw = fx_sub(sfull[c, 1], ffc[FF_ZD_IN], sfull[c, 3], ffc[FF_WD_IN], ffc[FF_DV_W], RND, CHK, status)
    dv = fx_resize(_sat(dvw, fpc[FP_DV_LIM], status, FSC_DV), ffc[FF_DV_W], ffc[FF_DV], RND, CHK, status)
    dvb = fx_resize(dv, ffc[FF_DV], ffc[FF_DV_B], RND, CHK, status)
    if fstate[c, FS_STARTED] == 0:
        fstate[c, FS_FDR] = fdc
        fstate[c, FS_DV] = dv
        fstate[c, FS_FDP] = fx_resize(fdc, ffc[FF_FD_C], ffc[FF_FD_P], RND, CHK, status)
        fstate[c, FS_XVR] = 0
        fstate[c, FS_STARTED] = 1
    dfr = fx_sub(fdc, ffc[FF_FD_C], fstate[c, FS_FDR], ffc[FF_FD_C], ffc[FF_DFR], RND, CHK, status)
    pdf = fx_mul(fpc[FP_PRED], ffc[FF_PRED], dfr, ffc[FF_DFR], ffc[FF_PDF], RND, CHK, status)
    fdp = fx_add(fdc, ffc[FF_FD_C], pdf, ffc[FF_PDF], ffc[FF_FD_P], RND, CHK, status)
    dfd = fx_sub(fdp, ffc[FF_FD_P], fstate[c, FS_FDP], ffc[FF_FD_P], ffc[FF_DFD], RND, CHK, status)
    ddv = fx_sub(dv, ffc[FF_DV], fstate[c, FS_DV], ffc[FF_DV], ffc[FF_DDV], RND, CHK, status)
    pdv = fx_mul(fpc[FP_PRED], ffc[FF_PRED], ddv, ffc[FF_DDV], ffc[FF_PDV], RND, CHK, status)
    dvp = fx_add(dv, ffc[FF_DV], pdv, ffc[FF_PDV], ffc[FF_DV_P], RND, CHK, status)
    ff = fx_mul(fpc[FP_C_FF], ffc[FF_C_FF], dvp, ffc[FF_DV_P], ffc[FF_FF], RND, CHK, status)
    fint[c, FI_FD_C] = fdc
    fint[c, FI_DV] = dv
    fint[c, FI_DV_B] = dvb
    fint[c, FI_DV_P] = dvp
    fint[c, FI_FF] = ff
    fint[c, FI_FD_P] = fdp
    fint[c, FI_DFD] = dfd
    return fdc, dv, dvb, fdp, dfd, ff


@njit(cache=True, inline="always")
def trim(c, fdc, sfull, ffc, fkc, fpc, tw_int, tw_der, thist, p, fint, status):
    """F2: force error ef = round(kinvf fd_c - kf f_in) into the ring at p, the two GL MACs and
    u_trim = round(Kp ef + sat(Ki D^-lambda ef, Iclamp) [SAT ui_t] + Kd D^eta ef). Returns (ef, u_trim)."""
    e1 = fx_mul(fpc[FP_KINVF], ffc[FF_KINVF], fdc, ffc[FF_FD_C], ffc[FF_E_ACC], RND, CHK, status)
    e2 = fx_mul(fpc[FP_KF], ffc[FF_KF], sfull[c, 4], ffc[FF_F_IN], ffc[FF_E_ACC], RND, CHK, status)
    ef = fx_resize(fx_sub(e1, ffc[FF_E_ACC], e2, ffc[FF_E_ACC], ffc[FF_E_ACC], RND, CHK, status),
                   ffc[FF_E_ACC], ffc[FF_EF], RND, CHK, status)
    thist[c, p] = ef
    hc = thist[c]
    di, dd = gl_mac_pair(hc, p, tw_int[c], tw_der[c], ffc[FF_EF], ffc[FF_W_INT], ffc[FF_W_DER], ffc[FF_D_INT_T],
                         ffc[FF_D_DER_T], ACC_BITS, RND, CHK, status)
    up = fx_mul(fkc[c, FK_KP], ffc[FF_KP_T], ef, ffc[FF_EF], ffc[FF_UP_T], RND, CHK, status)
    uiw = fx_mul(fkc[c, FK_KI], ffc[FF_KI_T], di, ffc[FF_D_INT_T], ffc[FF_UI_T_WIDE], RND, CHK, status)
    ui = fx_resize(_sat(uiw, fpc[FP_UI_LIM], status, FSC_UI), ffc[FF_UI_T_WIDE], ffc[FF_UI_T], RND, CHK, status)
    ud = fx_mul(fkc[c, FK_KD], ffc[FF_KD_T], dd, ffc[FF_D_DER_T], ffc[FF_UD_T], RND, CHK, status)
    ua = fx_add(up, ffc[FF_UP_T], ui, ffc[FF_UI_T], ffc[FF_UTR_ACC], RND, CHK, status)
    ua = fx_add(ua, ffc[FF_UTR_ACC], ud, ffc[FF_UD_T], ffc[FF_UTR_ACC], RND, CHK, status)
    ut = fx_resize(ua, ffc[FF_UTR_ACC], ffc[FF_U_TRIM], RND, CHK, status)
    fint[c, FI_EF] = ef
    fint[c, FI_D_INT] = di
    fint[c, FI_D_DER] = dd
    fint[c, FI_UP] = up
    fint[c, FI_UI] = ui
    fint[c, FI_UD] = ud
    fint[c, FI_U_TRIM] = ut
    return ef, ut


@njit(cache=True, inline="always")
def flow_demand(c, fdp, dfd, ut, ff, sfull, ffc, fkc, fpc, fstate, fint, status):
    """F3a: qv = guard(round(((((r_rate + r_kf) - r_kf_f) + r_trim) + r_ff) + r_leak)), each term a
    product rounded onto the accumulator's grid (frac 40), the sum exact [GUARD qv]."""
    kffb = fx_resize(fstate[c, FS_KFF], ffc[FF_KFF], ffc[FF_KFF_B], RND, CHK, status)
    r1 = fx_mul(fpc[FP_C_RATE], ffc[FF_C_RATE], dfd, ffc[FF_DFD], ffc[FF_R_TERM], RND, CHK, status)
    r2 = fx_mul(fkc[c, FK_C_KF], ffc[FF_C_KF], fdp, ffc[FF_FD_P], ffc[FF_R_TERM], RND, CHK, status)
    r3 = fx_mul(fkc[c, FK_C_KF_F], ffc[FF_C_KF_F], sfull[c, 4], ffc[FF_F_IN], ffc[FF_R_TERM], RND, CHK, status)
    r4 = fx_mul(fpc[FP_C_TRIM], ffc[FF_C_TRIM], ut, ffc[FF_U_TRIM], ffc[FF_R_TERM], RND, CHK, status)
    r5 = fx_mul(kffb, ffc[FF_KFF_B], ff, ffc[FF_FF], ffc[FF_R_TERM], RND, CHK, status)
    r6 = fx_mul(fpc[FP_C_LEAK], ffc[FF_C_LEAK], sfull[c, 5], ffc[FF_PL_IN], ffc[FF_R_TERM], RND, CHK, status)
    qa = fx_add(r1, ffc[FF_R_TERM], r2, ffc[FF_R_TERM], ffc[FF_QV_ACC], RND, CHK, status)
    qa = fx_sub(qa, ffc[FF_QV_ACC], r3, ffc[FF_R_TERM], ffc[FF_QV_ACC], RND, CHK, status)
    qa = fx_add(qa, ffc[FF_QV_ACC], r4, ffc[FF_R_TERM], ffc[FF_QV_ACC], RND, CHK, status)
    qa = fx_add(qa, ffc[FF_QV_ACC], r5, ffc[FF_R_TERM], ffc[FF_QV_ACC], RND, CHK, status)
    qa = fx_add(qa, ffc[FF_QV_ACC], r6, ffc[FF_R_TERM], ffc[FF_QV_ACC], RND, CHK, status)
    qv = fx_resize(_sat(qa, fpc[FP_QV_LIM], status, FSC_QV), ffc[FF_QV_ACC], ffc[FF_QV], RND, CHK, status)
    fint[c, FI_KFF_B] = kffb
    fint[c, FI_R_RATE] = r1
    fint[c, FI_R_KF] = r2
    fint[c, FI_R_KF_F] = r3
    fint[c, FI_R_TRIM] = r4
    fint[c, FI_R_FF] = r5
    fint[c, FI_R_LEAK] = r6
    fint[c, FI_QV_ACC] = qa
    fint[c, FI_QV] = qv
    return qv


@njit(cache=True, inline="always")
def valve_inversion(c, qv, sfull, ffc, fpc, seed, fint, status):
    """F3b: rad = max(1 - sgn(qv) round(kpl pl_in), rad_min) [SAT rad_floor], sq = sqrt(rad),
    rsq = recip(sq), xv_w = round(qv rsq), xv_ref = sat(xv_w, Kc u_max) [SAT xv]. Returns (xv_w, xv_ref)."""
    pln = fx_mul(fpc[FP_KPL], ffc[FF_KPL], sfull[c, 5], ffc[FF_PL_IN], ffc[FF_PL_N], RND, CHK, status)
    if qv >= 0:
        radw = fx_sub(fpc[FP_ONE], ffc[FF_RAD_W], pln, ffc[FF_PL_N], ffc[FF_RAD_W], RND, CHK, status)
    else:
        radw = fx_add(fpc[FP_ONE], ffc[FF_RAD_W], pln, ffc[FF_PL_N], ffc[FF_RAD_W], RND, CHK, status)
    if radw < fpc[FP_RAD_MIN]:  # same frac (20): the floor of the float design
        status[FSC_RAD] += 1
        radw = fpc[FP_RAD_MIN]
    rad = fx_resize(radw, ffc[FF_RAD_W], ffc[FF_RAD], RND, CHK, status)
    sq = sqrt_fx(rad, ffc[FF_RAD], ffc[FF_SQ], RND, CHK, status)
    rsq = recip(sq, ffc[FF_SQ], ffc[FF_RSQ], seed, fpc[FP_ITER], RND, CHK, status)
    xvw = fx_mul(qv, ffc[FF_QV], rsq, ffc[FF_RSQ], ffc[FF_XV_W], RND, CHK, status)
    xvr = fx_resize(_sat(xvw, fpc[FP_XV_MAX], status, FSC_XV), ffc[FF_XV_W], ffc[FF_XV_REF], RND, CHK, status)
    fint[c, FI_PL_N] = pln
    fint[c, FI_RAD] = rad
    fint[c, FI_SQ] = sq
    fint[c, FI_RSQ] = rsq
    fint[c, FI_XV_W] = xvw
    fint[c, FI_XV_REF] = xvr
    return xvw, xvr


@njit(cache=True, inline="always")
def spool_command(c, xvr, sfull, ffc, fkc, fpc, fstate, fint, status):
    """F4: u_acc = ((inv_kc xv_ref + c_lead (xv_ref - xv_ref[k-1])) + c_ks xv_ref[k-1]) - c_ksx xv_in
    (exact), u = sat(u_acc, u_max) [SAT u]. Returns (u_acc, u)."""
    xprev = fstate[c, FS_XVR]
    dxv = fx_sub(xvr, ffc[FF_XV_REF], xprev, ffc[FF_XV_REF], ffc[FF_DXV], RND, CHK, status)
    u1 = fx_mul(fpc[FP_INV_KC], ffc[FF_INV_KC], xvr, ffc[FF_XV_REF], ffc[FF_U_ACC], RND, CHK, status)
    u2 = fx_mul(fkc[c, FK_C_LEAD], ffc[FF_C_LEAD], dxv, ffc[FF_DXV], ffc[FF_U_ACC], RND, CHK, status)
    u3 = fx_mul(fkc[c, FK_C_KS], ffc[FF_C_KS], xprev, ffc[FF_XV_REF], ffc[FF_U_ACC], RND, CHK, status)
    u4 = fx_mul(fkc[c, FK_C_KSX], ffc[FF_C_KSX], sfull[c, 6], ffc[FF_XV_IN], ffc[FF_U_ACC], RND, CHK, status)
    ua = fx_add(u1, ffc[FF_U_ACC], u2, ffc[FF_U_ACC], ffc[FF_U_ACC], RND, CHK, status)
    ua = fx_add(ua, ffc[FF_U_ACC], u3, ffc[FF_U_ACC], ffc[FF_U_ACC], RND, CHK, status)
    ua = fx_sub(ua, ffc[FF_U_ACC], u4, ffc[FF_U_ACC], ffc[FF_U_ACC], RND, CHK, status)
    u = fx_resize(_sat(ua, fpc[FP_UMAX_ACC], status, FSC_U), ffc[FF_U_ACC], ffc[FF_U], RND, CHK, status)
    fint[c, FI_DXV] = dxv
    fint[c, FI_U_ACC] = ua
    fint[c, FI_U] = u
    return ua, u


@njit(cache=True, inline="always")
def adapt_kff(c, ef, dv, dvb, adapt, ffc, fkc, fpc, seed, fstate, fint, status):
    """F5: dvms' = dvms + a_ms round(dv dv_b - dvms); w_ad = round(g_ad recip(max(dvms', floor)))
    [SAT dvms_floor]; kff' = sat(kff + guard(round(ef dv_b) w_ad), [kff_min, kff_max]) [GUARD inc,
    SAT kff], the increment skipped unless `adapt` (valve not saturated). Returns kff'."""
    dv2 = fx_mul(dv, ffc[FF_DV], dvb, ffc[FF_DV_B], ffc[FF_DV2], RND, CHK, status)
    dvms = fstate[c, FS_DVMS]
    ddm = fx_sub(dv2, ffc[FF_DV2], dvms, ffc[FF_DVMS], ffc[FF_DDM], RND, CHK, status)
    ddmb = fx_resize(ddm, ffc[FF_DDM], ffc[FF_DDM_B], RND, CHK, status)
    dinc = fx_mul(fpc[FP_A_MS], ffc[FF_A_MS], ddmb, ffc[FF_DDM_B], ffc[FF_DMS_INC], RND, CHK, status)
    dvms = fx_add(dvms, ffc[FF_DVMS], dinc, ffc[FF_DMS_INC], ffc[FF_DVMS], RND, CHK, status)
    fstate[c, FS_DVMS] = dvms
    dvf = dvms
    if dvf < fpc[FP_DVMS_FLOOR]:  # same format (dvms, dvms_f)
        status[FSC_DVMS] += 1
        dvf = fpc[FP_DVMS_FLOOR]
    inv = recip(dvf, ffc[FF_DVMS_F], ffc[FF_INV_MS], seed, fpc[FP_ITER], RND, CHK, status)
    wad = fx_mul(fkc[c, FK_G_AD], ffc[FF_G_AD], inv, ffc[FF_INV_MS], ffc[FF_W_AD], RND, CHK, status)
    ed = fx_mul(ef, ffc[FF_EF], dvb, ffc[FF_DV_B], ffc[FF_ED], RND, CHK, status)
    edb = fx_resize(ed, ffc[FF_ED], ffc[FF_ED_B], RND, CHK, status)
    incw = fx_mul(edb, ffc[FF_ED_B], wad, ffc[FF_W_AD], ffc[FF_INC_W], RND, CHK, status)
    inc = fx_resize(_sat(incw, fpc[FP_INC_LIM], status, FSC_INC), ffc[FF_INC_W], ffc[FF_INC], RND, CHK, status)
    kff = fstate[c, FS_KFF]
    if adapt:
        ks = fx_add(kff, ffc[FF_KFF], inc, ffc[FF_INC], ffc[FF_KFF_SUM], RND, CHK, status)
    else:
        ks = fx_resize(kff, ffc[FF_KFF], ffc[FF_KFF_SUM], RND, CHK, status)
    if ks < fpc[FP_KFF_LO]:  # same frac (30): the float design's clamp
        status[FSC_KFF] += 1
        ks = fpc[FP_KFF_LO]
    elif ks > fpc[FP_KFF_HI]:
        status[FSC_KFF] += 1
        ks = fpc[FP_KFF_HI]
    kffn = fx_resize(ks, ffc[FF_KFF_SUM], ffc[FF_KFF], RND, CHK, status)
    fint[c, FI_DV2] = dv2
    fint[c, FI_DVMS] = dvms
    fint[c, FI_DVMS_F] = dvf
    fint[c, FI_INV_MS] = inv
    fint[c, FI_W_AD] = wad
    fint[c, FI_ED_B] = edb
    fint[c, FI_INC] = inc
    fint[c, FI_KFF_NEXT] = kffn
    fint[c, FI_ADAPT] = 1 if adapt else 0
    return kffn


@njit(cache=True, inline="always")
def inner_head(c, fd, sfull, ffc, fkc, fpc, tw_int, tw_der, fstate, thist, p, fint, status):
    """Stages F0-F3a of corner c (fixed_inner's first part): the demand clamp and prediction, the
    trim (the ring at p) and the flow demand. Returns qv raw; every value the tail reads is in fint."""
    fint[c, FI_PL] = sfull[c, 5]
    fint[c, FI_XV] = sfull[c, 6]
    if fstate[c, FS_STARTED] == 0:
        fstate[c, FS_KFF] = fkc[c, FK_KFF0]
    fdc, dv, dvb, fdp, dfd, ff = predict(c, fd, sfull, ffc, fpc, fstate, fint, status)
    ef, ut = trim(c, fdc, sfull, ffc, fkc, fpc, tw_int, tw_der, thist, p, fint, status)
    return flow_demand(c, fdp, dfd, ut, ff, sfull, ffc, fkc, fpc, fstate, fint, status)


@njit(cache=True, inline="always")
def inner_tail(c, xvw, xvr, sfull, ffc, fkc, fpc, seed, fstate, fint, status):
    """Stages F4-F5 of corner c (fixed_inner's last part) after the valve inversion (xv_w, xv_ref):
    the spool command, the kff adaptation and the state update; reads inner_head's values from
    fint. Returns u raw."""
    ua, u = spool_command(c, xvr, sfull, ffc, fkc, fpc, fstate, fint, status)
    # frozen while the valve saturates (the float design's condition, on the same grids)
    adapt = (-fpc[FP_UMAX_ACC] < ua < fpc[FP_UMAX_ACC]) and (-fpc[FP_XV_MAX] < xvw < fpc[FP_XV_MAX])
    dv = fint[c, FI_DV]
    fstate[c, FS_KFF] = adapt_kff(c, fint[c, FI_EF], dv, fint[c, FI_DV_B], adapt, ffc, fkc, fpc, seed, fstate, fint,
                                  status)
    fstate[c, FS_FDP] = fint[c, FI_FD_P]
    fstate[c, FS_FDR] = fint[c, FI_FD_C]
    fstate[c, FS_DV] = dv
    fstate[c, FS_XVR] = xvr
    return u


@njit(cache=True, inline="always")
def fixed_inner(c, fd, sfull, ffc, fkc, fpc, seed, tw_int, tw_der, fstate, thist, p, fint, status):
    """The inner loop of corner c (stages F0-F5) for demand fd (raw, format fd) and the raw sensor
    row sfull[c] = [z, zd, w, wd, f, pl, xv]; updates fstate[c] and the ring at p. Returns u raw."""
    qv = inner_head(c, fd, sfull, ffc, fkc, fpc, tw_int, tw_der, fstate, thist, p, fint, status)
    xvw, xvr = valve_inversion(c, qv, sfull, ffc, fpc, seed, fint, status)
    return inner_tail(c, xvw, xvr, sfull, ffc, fkc, fpc, seed, fstate, fint, status)


@njit(cache=True)
def fixed_force_step(sfull, fc, kc, pc, gauss, seed, state, internals, ffc, fkc, fpc, tw_int, tw_der, fstate,
                     thist, tpos, fint, u_out, status):
    """One sample of the four corners, int64 only: the integer AFSMC outer law (controller.afsmc_outer),
    stage E when the tables switch it on (fpc[FP_EQ_ON], afsmc-eq-fixed), then the inner loop. sfull (4, 7) raw sensors; writes u_out (4,) raw in `u`, the outer law's
    internals (4, tables.N_INT), the inner loop's fint (4, N_FI) and status (N_FSTATUS).

    The corners run stage group by stage group (the outer laws and stage E, inner_head, the valve
    inversions, inner_tail: each for all four corners) rather than corner by corner, so that the
    long dependent chains of one corner (the valve inversion's square root and reciprocal, the kff
    adaptation's reciprocal) sit beside the next corner's, within the out-of-order window: 5-8 %
    off the generated 4-corner step (docs/performance.md, "The fixed-point step", thirteenth
    session). The values are fixed_inner's, corner by corner: the corners share no cell (each
    stage reads and writes row c of the state and internals arrays, the ring's row c, the
    read-only tables), status is only ORed into and counted (commutative), and the values handed
    from one group to the next (fd, qv, xv_w, xv_ref, and what inner_tail reads) are the ones
    stored in fint / internals row c, which no other corner writes (tests/test_fixed_force.py,
    the corner-by-corner order against both steps)."""
    p = tpos[0]
    for c in range(4):
        fd = afsmc_outer(sfull, c, fc, kc, pc, gauss, seed, state, internals, status)
        if fpc[FP_EQ_ON] != 0:  # afsmc-eq-fixed: the equivalent control added to Fd
            equivalent(c, fd, sfull, ffc, fkc, fpc, fint, status)
    for c in range(4):
        fd = fint[c, FI_EQ_FD] if fpc[FP_EQ_ON] != 0 else internals[c, I_FD]
        inner_head(c, fd, sfull, ffc, fkc, fpc, tw_int, tw_der, fstate, thist, p, fint, status)
    for c in range(4):
        valve_inversion(c, fint[c, FI_QV], sfull, ffc, fpc, seed, fint, status)
    for c in range(4):
        u_out[c] = inner_tail(c, fint[c, FI_XV_W], fint[c, FI_XV_REF], sfull, ffc, fkc, fpc, seed, fstate, fint, status)
    tpos[0] = p + 1 if p + 1 < thist.shape[1] else 0


@njit(cache=True)
def quantise_full(sensors, in_lsb, in_max, out):
    """The ADC / frame boundary of the 7-column row: raw = round_half_even(value / LSB), saturated."""
    for c in range(4):
        for j in range(N_FULL_IN):
            v = np.rint(sensors[c, j] / in_lsb[j])
            m = in_max[j]
            if v > m:
                out[c, j] = m
            elif v < -m:
                out[c, j] = -m
            else:
                out[c, j] = np.int64(v)


@njit(cache=True)
def force_diag(fc, ffc, fpc, internals, fint, u_v, diag):
    """Raws -> volts and SI for the recorded diagnostics (force_loop.DIAG_COLUMNS; outside the step).
    fd_n is the demand the inner loop gets (with stage E: the outer law's + the equivalent control)."""
    for c in range(4):
        u_v[c] = fx_to_float(fint[c, FI_U], ffc[FF_U])
        if fpc[FP_EQ_ON] != 0:
            diag[c, FD_FD] = fx_to_float(fint[c, FI_EQ_FD], ffc[FF_FD])
        else:
            diag[c, FD_FD] = fx_to_float(internals[c, I_FD], fc[F_FD])
        diag[c, FD_S] = fx_to_float(internals[c, I_S], fc[F_S])
        diag[c, FD_PHI] = fx_to_float(internals[c, I_PHI_B], fc[F_PHI_B])
        diag[c, FD_XI2] = fx_to_float(internals[c, I_XI2], fc[F_XI2])
        diag[c, FD_E] = fx_to_float(fint[c, FI_EF], ffc[FF_EF])
        diag[c, FD_U] = u_v[c]
        diag[c, FD_XVREF] = fx_to_float(fint[c, FI_XV_REF], ffc[FF_XV_REF])
        diag[c, FD_TRIM] = fx_to_float(fint[c, FI_U_TRIM], ffc[FF_U_TRIM])
        diag[c, FD_KFF] = fx_to_float(fint[c, FI_KFF_NEXT], ffc[FF_KFF])
        diag[c, FD_SPARE] = 0.0


@njit(cache=True)
def fixed_force_sample(sensors, in_lsb, in_max, sfull, fc, kc, pc, gauss, seed, state, internals, ffc, fkc, fpc,
                       tw_int, tw_der, fstate, thist, tpos, fint, status, u_raw, u_v, diag):
    """Boundary (float sensors (4, 7) -> raws), the integer step, then raws -> volts and diagnostics."""
    quantise_full(sensors, in_lsb, in_max, sfull)
    fixed_force_step(sfull, fc, kc, pc, gauss, seed, state, internals, ffc, fkc, fpc, tw_int, tw_der, fstate,
                     thist, tpos, fint, u_raw, status)
    force_diag(fc, ffc, fpc, internals, fint, u_v, diag)


class FixedForceController:
    """The AFSMC through the inner force loop as integer-only firmware, with the float
    ForceLoopController's interface (`step(sensors (4, 7)) -> u`, `diag`, `reset()`).

    gains: an AFSMC GainSet (None: the default; its inner block, if any, gives the inner gains);
    inner_gains overrides them; inner_config: the loop's actuator model (None: nominal);
    memory_len: the trim's GL memory (64, as the float loop). ConfigError if a constant does not fit.
    use_generated: None (default) runs the step generated for formats.toml (fixed/step_gen.py) when
    the tables are the ones it was generated for, else the generic step; False always the generic
    step; True the generated one (ConfigError if the tables are not its own). Same bits either way.
    """

    ideal = False

    def __init__(self, gains: GainSet | None = None, config: ControllerConfig | None = None,
                 inner_config: InnerLoopConfig | None = None, inner_gains=None, memory_len: int = 64,
                 table: FormatTable | None = None, use_generated: bool | None = None):
        self.tables: ForceTables = build_force_tables(gains, config, inner_config, inner_gains, memory_len, table)
        #: a gain set with an equivalent block switches stage E on: the model of afsmc-eq
        self.name = "afsmc-eq-fixed" if self.tables.fpc[FP_EQ_ON] else "afsmc-force-fixed"
        o = self.tables.outer
        self.gains = o.gains
        self.config = o.config
        self.inner_config = self.tables.inner_config
        self._in_lsb = FULL_INPUT_LSB.copy()
        self._in_max = FULL_INPUT_RAW_MAX.copy()
        self._sfull = np.zeros((4, N_FULL_IN), dtype=np.int64)
        self._state = np.zeros((4, N_STATE), dtype=np.int64)
        self._internals = np.zeros((4, N_INT), dtype=np.int64)
        self._fstate = np.zeros((4, N_FS), dtype=np.int64)
        self._thist = np.zeros((4, int(memory_len)), dtype=np.int64)
        self._tpos = np.zeros(1, dtype=np.int64)
        self._fint = np.zeros((4, N_FI), dtype=np.int64)
        self._status = np.zeros(N_FSTATUS, dtype=np.int64)
        self._u_raw = np.zeros(4, dtype=np.int64)
        self._u = np.zeros(4)
        self._diag = np.zeros((4, N_DIAG))
        self._sensors = np.zeros((4, N_FULL_IN))
        t = self.tables
        self._outer = (o.fc, o.kc, o.pc, o.gauss, o.seed)
        self._inner = (t.ffc, t.fkc, t.fpc, t.tw_int, t.tw_der)
        #: the step generated for formats.toml (fixed/step_gen.py) when these tables are the ones it
        #: was generated for (format codes and the constants it takes as literals), else the generic one
        self.generated = runs_generated_step(step_gen.matches(o.fc, t.ffc, o.pc, t.fpc), use_generated)
        self._sample_fn = step_gen.fixed_force_sample if self.generated else fixed_force_sample
        self._step_fn = step_gen.fixed_force_step if self.generated else fixed_force_step

    def reset(self) -> None:
        """Power-on state: phi_hat = 0, kff = kff0 at the first sample, empty trim history."""
        for a in (self._state, self._internals, self._fstate, self._thist, self._tpos, self._fint, self._status,
                  self._u_raw, self._u, self._diag):
            a[...] = 0

    def step(self, sensors) -> np.ndarray:
        """sensors (4, 7) float [Z, Z', W, W', F, PL, xv] -> valve volts (4,) (a copy)."""
        s = np.asarray(sensors, dtype=np.float64)
        if s.shape != (4, N_INNER_SENSORS):
            raise ConfigError(f"the inner force loop reads sensors of shape (4, {N_INNER_SENSORS}) (the corner "
                              f"sensors, then PL and xv), got {s.shape}")
        if not np.isfinite(s).all():
            c, col = np.argwhere(~np.isfinite(s))[0]
            names = ("Z", "Zd", "W", "Wd", "F", "PL", "xv")
            raise ConfigError(f"sensor {names[col]} of corner {CORNER_NAMES[c]} is {s[c, col]!r}; sensors must be finite")
        self._sensors[...] = s
        self._sample_fn(self._sensors, *self.sample_args(), self._u_raw, self._u, self._diag)
        return self._u.copy()

    def step_raw(self, sfull) -> np.ndarray:
        """The integer step on raw sensors (4, 7) int64 (no boundary); returns u raws."""
        a = np.ascontiguousarray(sfull, dtype=np.int64)
        if a.shape != (4, N_FULL_IN):
            raise ConfigError(f"raw sensors must have shape (4, {N_FULL_IN}), got {a.shape}")
        self._sfull[...] = a
        self._step_fn(self._sfull, *self._outer, self._state, self._internals, *self._inner, self._fstate,
                      self._thist, self._tpos, self._fint, self._u_raw, self._status)
        force_diag(self.tables.outer.fc, self.tables.ffc, self.tables.fpc, self._internals, self._fint, self._u, self._diag)
        return self._u_raw.copy()

    def sample_args(self) -> tuple:
        """The arrays of `fixed_force_sample(sensors, *sample_args(), u_raw, u_v, diag)` (allocation free)."""
        return (self._in_lsb, self._in_max, self._sfull, *self._outer, self._state, self._internals, *self._inner,
                self._fstate, self._thist, self._tpos, self._fint, self._status)

    def kernel_outputs(self) -> tuple:
        """(u (4,), diag (4, N_DIAG)): the arrays `step` writes, for a fused caller of the same
        kernel (hil/nodes/ecu_fast.py) to write into, so `diag` reads its last sample."""
        return (self._u, self._diag)

    def kernel_args(self) -> tuple:
        """Same as sample_args (the closed loop's closedloop.step.FixedForceCtrl field order)."""
        return self.sample_args()

    @property
    def diag(self) -> np.ndarray:
        return self._diag.copy()

    def snapshot(self) -> dict:
        """Copies of every array the step reads or writes (state, rings, internals, status, u), by name."""
        return {n: a.copy() for n, a in (("sfull", self._sfull), ("state", self._state), ("internals", self._internals),
                                        ("fstate", self._fstate), ("thist", self._thist), ("tpos", self._tpos),
                                        ("fint", self._fint), ("status", self._status), ("u_raw", self._u_raw),
                                        ("u", self._u), ("diag", self._diag))}

    @property
    def internals(self) -> np.ndarray:
        """(4, tables.N_INT) raws of the outer law's signals of the last step."""
        return self._internals.copy()

    @property
    def inner_internals(self) -> np.ndarray:
        """(4, force_tables.N_FI) raws of the inner loop's signals of the last step (FI_NAMES)."""
        return self._fint.copy()

    @property
    def status(self) -> np.ndarray:
        """status[0] sticky FLAG_* bits (ops.FLAGS_ERROR must stay clear), [1..6] the outer law's and
        [8..17] the inner loop's saturation counts."""
        return self._status.copy()

    @property
    def flags(self) -> list[str]:
        return ops.flag_names(int(self._status[0]))

    @property
    def saturations(self) -> dict[str, int]:
        from firmware_model.fixed.tables import SAT_POINTS

        # the outer law's points (the legacy FOPID's e, u_i, u do not run here), then the inner loop's
        out = {n: int(self._status[1 + k]) for k, n in enumerate(SAT_POINTS) if n in ("x_clip", "s", "fd")}
        out.update({n: int(self._status[8 + k]) for k, n in enumerate(FSAT_POINTS)})
        return out

    @property
    def kff(self) -> np.ndarray:
        return np.ldexp(self._fstate[:, FS_KFF].astype(np.float64), -self.tables.fmt(FF_KFF).frac_bits)
