"""Integer-only fixed-point model of the controller firmware (AFSMC + FOPID, four corners).

`fixed_step` advances the four corners by one sample on int64 raws only, stage by stage as
`firmware_model/reference.py` (docs/controller.md); every signal's format comes from the one table
(`formats.toml`, loaded by `tables.build_tables`), every narrowing names its rounding
(`RND_HALF_UP`) and overflow mode (`OVF_CHECKED`: must never trigger, raises FLAG_OVERFLOW) and the
six declared saturating points clamp explicitly and count (status[1..6], `tables.SAT_POINTS`).

Stages per corner (raws; see docs/fixed_point.md section 7 for the formats):

 1. x_i   = clip(round(in_i * kx_i), +-clip)                       [SAT x_clip]
 2. mu_ik = gauss_mu(x_i, c_k)                                      (lut, interpolated 1025-entry LUT)
 3. r_i   = recip(((((mu_i0 + mu_i1) + mu_i2) + mu_i3) + mu_i4)),  nu_ik = round(mu_ik * r_i)
 4. q_i   = round(sum_k nu_ik^2) (exact MAC),  xi2 = round(round(round(q0 q1) q2) q3)
 5. s     = sat(round(kv zd_in + cz z_in))                          [SAT s], s_b = round(s) (18 bits)
 6. phi_b = round(phi);  later phi' = (phi + round(g2h round(round(s s_b) xi2))) - m2h phi_b
 7. Fd    = sat(round(((-(khm round(round(s_b phi_b) xi2))) - kcz zd_in) - kmu s))   [SAT fd]
 8. e     = sat(round(kinvf Fd - kf f_in))                          [SAT e]; hist[c, pos] = e
 9. I, D  = gl_mac_pair over the ring buffer (two 48-bit accumulators), rounded into d_int, d_der
10. u_p = round(Kp e), u_i = clamp(round(Ki I), Iclamp) [SAT u_i], u_d = Kd D (exact)
11. u     = clamp((u_p + u_i) + u_d, u_max)                         [SAT u]

Stages 1-4a are `fuzzy_basis`, stages 1-7 with the phi_hat update `afsmc_outer` (shared with the
inner force loop, fixed/force_loop.py); stages 4b-8 and 10-11 are the functions xi_sq, sliding_surface, desired_force, phi_update,
force_error and fopid (corner c's internals row in, results written back), each the twin of the
RTL module of its name.

The sensor conversion float -> raw is the ADC / CAN-frame quantisation point and happens outside
the step (`quantise_inputs`): raw = round_half_even(value / LSB) saturated to the frame's symmetric
range, which recovers a CAN frame's raw exactly (its values are raw * LSB).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from firmware_model.config import ControllerConfig
from afsmc_common import ConfigError
from firmware_model.gains import CORNER_NAMES, GainSet
from firmware_model.fixed import ops, step_gen
from firmware_model.fixed.formats import ACC_BITS, FormatTable
from firmware_model.fixed.lut import gauss_mu, gl_mac_pair, recip
from firmware_model.fixed.ops import (OVF_CHECKED, RND_HALF_UP, fx_add, fx_mul, fx_neg, fx_resize, fx_sub,
                                      fx_to_float)
from firmware_model.fixed.tables import (
    F_D_DER, F_D_INT, F_E, F_E_ACC, F_E_WIDE, F_F_IN, F_FD, F_FD_ACC, F_FD_WIDE, F_G2H, F_INV_W, F_KCZ,
    F_KD, F_KF, F_KHM, F_KI, F_KINVF, F_KMU, F_KP, F_KV, F_KX, F_M2H, F_MU, F_MU_SUM, F_NU, F_NU_SQ, F_PHI,
    F_PHI_B, F_PHI_INC, F_PHI_LEAK, F_Q, F_Q_ACC, F_RECIP, F_S, F_S2, F_S_ACC, F_S_B, F_S_WIDE, F_SX, F_T1,
    F_T2, F_U, F_U_D, F_U_I, F_U_I_WIDE, F_U_P, F_U_UNSAT, F_W_DER, F_W_INT, F_X, F_X_WIDE, F_XI2,
    F_XI2P, F_Z_IN, F_ZD_IN, F_CZ, I_D_DER, I_D_INT, I_E, I_FD, I_IN, I_MSUM, I_MU, I_NU, I_PHI, I_PHI_B,
    I_PHI_INC, I_PHI_LEAK, I_PHI_NEXT, I_Q, I_RECIP, I_S, I_S2, I_S_B, I_SX, I_T1, I_T2, I_U, I_U_D,
    I_U_I, I_U_P, I_U_UNSAT, I_X, I_XI2, I_XI2P, IN_LSB, IN_RAW_MAX, K_CZ, K_G2H, K_KCZ, K_KD, K_KHM, K_KI,
    K_KMU, K_KP, K_M2H, N_INT, N_STATUS, P_C0, P_CLIP, P_E_LIM, P_FD_LIM, P_ICLAMP, P_INV_W, P_ITER,
    P_KF, P_KINVF, P_KV, P_KX, P_S_LIM, P_SHIFT, P_UMAX, SAT_POINTS, SC_E, SC_FD, SC_S, SC_U, SC_UI, SC_X,
    FirmwareTables, build_tables,
)

# The diagnostics columns are the float reference's (the loop records them the same way).
D_FD, D_S, D_PHI, D_XI2, D_E, D_U, D_U_UNSAT, D_UP, D_UI, D_UD = range(10)
N_DIAG = 10
ST_PHI = 0
N_STATE = 1
RND = RND_HALF_UP
CHK = OVF_CHECKED
#: The firmware's input LSBs and raw limits per sensor column, as arrays for the kernels.
INPUT_LSB = np.array(IN_LSB, dtype=np.float64)
INPUT_RAW_MAX = np.array(IN_RAW_MAX, dtype=np.int64)

#: Narrowing points: (stage, from, to, rounding, overflow). The kernel implements exactly these.
STAGES = (
    ("1 scaling", "in x kx", "x_wide", "half_up", "checked"), ("1 clip", "x_wide", "x", "-", "SAT x_clip"),
    ("2 memberships", "x", "mu", "LUT (half_up interp)", "-"), ("3 sum", "mu", "mu_sum", "exact", "checked"),
    ("3 recip", "mu_sum", "recip", "half_up", "checked"), ("3 nu", "mu x recip", "nu", "half_up", "checked"),
    ("4 q", "sum nu^2", "q", "half_up", "checked"), ("4 xi2", "q x q", "xi2p/xi2", "half_up", "checked"),
    ("5 s", "s_acc", "s_wide", "half_up", "checked"), ("5 s sat", "s_wide", "s", "-", "SAT s"),
    ("5 s_b", "s", "s_b", "half_up", "checked"), ("6 phi_b", "phi", "phi_b", "half_up", "checked"),
    ("6 s2", "s x s_b", "s2", "half_up", "checked"), ("6 sx", "s2 x xi2", "sx", "half_up", "checked"),
    ("6 phi'", "phi + phi_inc - phi_leak", "phi", "half_up", "checked"),
    ("7 t1/t2", "s_b x phi_b, t1 x xi2", "t1/t2", "half_up", "checked"),
    ("7 Fd", "fd_acc", "fd_wide", "half_up", "checked"), ("7 Fd sat", "fd_wide", "fd", "-", "SAT fd"),
    ("8 e", "e_acc", "e_wide", "half_up", "checked"), ("8 e sat", "e_wide", "e", "-", "SAT e"),
    ("9 GL", "gl acc (48 b)", "d_int/d_der", "half_up", "checked"),
    ("10 u_p", "Kp x e", "u_p", "half_up", "checked"), ("10 u_i", "Ki x d_int", "u_i_wide", "half_up", "checked"),
    ("10 u_i clamp", "u_i_wide", "u_i", "-", "SAT u_i"), ("10 u_d", "Kd x d_der", "u_d", "exact", "checked"),
    ("11 u", "u_unsat", "u", "-", "SAT u"),
)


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


# Stages 4b-8 and 10-11 of corner c: what fixed_step calls, and the numba twins of the RTL
# modules of the same names (hdl_ref/rtl/<name>.v, generated by hdl_ref.stages). Inputs are read
# from internals row c, results written to it, saturations counted in status. Row c is indexed,
# not sliced: slice views made the step 1.6x slower. They are inlined into their callers (numba's
# inline="always": no reference counting of their array arguments per call, force_loop.py's note).


@njit(cache=True, inline="always")
def xi_sq(internals, c, fc, status):
    """Stage 4b: xi^T xi of the factorised 625-rule basis, round(round(round(q0 q1) q2) q3)."""
    p1 = fx_mul(internals[c, I_Q], fc[F_Q], internals[c, I_Q + 1], fc[F_Q], fc[F_XI2P], RND, CHK, status)
    p2 = fx_mul(p1, fc[F_XI2P], internals[c, I_Q + 2], fc[F_Q], fc[F_XI2P], RND, CHK, status)
    xi2 = fx_mul(p2, fc[F_XI2P], internals[c, I_Q + 3], fc[F_Q], fc[F_XI2], RND, CHK, status)
    internals[c, I_XI2P] = p1
    internals[c, I_XI2P + 1] = p2
    internals[c, I_XI2] = xi2
    return xi2


@njit(cache=True, inline="always")
def sliding_surface(internals, c, fc, kc, pc, status):
    """Stage 5: s = sat(round(kv zd_in + cz z_in)) [SAT s], s_b = round(s) (18 bits)."""
    a1 = fx_mul(internals[c, I_IN + 1], fc[F_ZD_IN], pc[P_KV], fc[F_KV], fc[F_S_ACC], RND, CHK, status)
    a2 = fx_mul(internals[c, I_IN], fc[F_Z_IN], kc[c, K_CZ], fc[F_CZ], fc[F_S_ACC], RND, CHK, status)
    sw = fx_resize(fx_add(a1, fc[F_S_ACC], a2, fc[F_S_ACC], fc[F_S_ACC], RND, CHK, status),
                   fc[F_S_ACC], fc[F_S_WIDE], RND, CHK, status)
    sw = _sat(sw, pc[P_S_LIM], status, SC_S)
    s = fx_resize(sw, fc[F_S_WIDE], fc[F_S], RND, CHK, status)
    internals[c, I_S] = s
    internals[c, I_S_B] = fx_resize(s, fc[F_S], fc[F_S_B], RND, CHK, status)
    return s


@njit(cache=True, inline="always")
def desired_force(internals, c, phi, fc, kc, pc, status):
    """Stages 6a-7 with phi_hat[k] = phi: phi_b = round(phi), Fd = sat(round(((-(khm round(round(
    s_b phi_b) xi2))) - kcz zd_in) - kmu s)) [SAT fd]."""
    sb, s, xi2, zd = internals[c, I_S_B], internals[c, I_S], internals[c, I_XI2], internals[c, I_IN + 1]
    phib = fx_resize(phi, fc[F_PHI], fc[F_PHI_B], RND, CHK, status)
    t1 = fx_mul(sb, fc[F_S_B], phib, fc[F_PHI_B], fc[F_T1], RND, CHK, status)
    t2 = fx_mul(t1, fc[F_T1], xi2, fc[F_XI2], fc[F_T2], RND, CHK, status)
    fa = fx_mul(kc[c, K_KHM], fc[F_KHM], t2, fc[F_T2], fc[F_FD_ACC], RND, CHK, status)
    fb = fx_mul(kc[c, K_KCZ], fc[F_KCZ], zd, fc[F_ZD_IN], fc[F_FD_ACC], RND, CHK, status)
    fm = fx_mul(kc[c, K_KMU], fc[F_KMU], s, fc[F_S], fc[F_FD_ACC], RND, CHK, status)
    acc = fx_neg(fa, fc[F_FD_ACC], fc[F_FD_ACC], RND, CHK, status)
    acc = fx_sub(acc, fc[F_FD_ACC], fb, fc[F_FD_ACC], fc[F_FD_ACC], RND, CHK, status)
    acc = fx_sub(acc, fc[F_FD_ACC], fm, fc[F_FD_ACC], fc[F_FD_ACC], RND, CHK, status)
    fdw = _sat(fx_resize(acc, fc[F_FD_ACC], fc[F_FD_WIDE], RND, CHK, status), pc[P_FD_LIM], status, SC_FD)
    fd = fx_resize(fdw, fc[F_FD_WIDE], fc[F_FD], RND, CHK, status)
    internals[c, I_PHI] = phi
    internals[c, I_PHI_B] = phib
    internals[c, I_T1] = t1
    internals[c, I_T2] = t2
    internals[c, I_FD] = fd
    return fd


@njit(cache=True, inline="always")
def phi_update(internals, c, fc, kc, status):
    """Stage 6b: phi_hat[k+1] = (phi + round(g2h round(round(s s_b) xi2))) - round(m2h phi_b)."""
    s, sb, xi2, phi, phib = internals[c, I_S], internals[c, I_S_B], internals[c, I_XI2], internals[c, I_PHI], internals[c, I_PHI_B]
    s2 = fx_mul(s, fc[F_S], sb, fc[F_S_B], fc[F_S2], RND, CHK, status)
    sx = fx_mul(s2, fc[F_S2], xi2, fc[F_XI2], fc[F_SX], RND, CHK, status)
    inc = fx_mul(kc[c, K_G2H], fc[F_G2H], sx, fc[F_SX], fc[F_PHI_INC], RND, CHK, status)
    leak = fx_mul(kc[c, K_M2H], fc[F_M2H], phib, fc[F_PHI_B], fc[F_PHI_LEAK], RND, CHK, status)
    phn = fx_add(phi, fc[F_PHI], inc, fc[F_PHI_INC], fc[F_PHI], RND, CHK, status)
    phn = fx_sub(phn, fc[F_PHI], leak, fc[F_PHI_LEAK], fc[F_PHI], RND, CHK, status)
    internals[c, I_S2] = s2
    internals[c, I_SX] = sx
    internals[c, I_PHI_INC] = inc
    internals[c, I_PHI_LEAK] = leak
    internals[c, I_PHI_NEXT] = phn
    return phn


@njit(cache=True, inline="always")
def force_error(internals, c, fc, pc, status):
    """Stage 8: e = sat(round(kinvf Fd - kf f_in)) [SAT e] (the value written to the ring)."""
    e1 = fx_mul(pc[P_KINVF], fc[F_KINVF], internals[c, I_FD], fc[F_FD], fc[F_E_ACC], RND, CHK, status)
    e2 = fx_mul(pc[P_KF], fc[F_KF], internals[c, I_IN + 4], fc[F_F_IN], fc[F_E_ACC], RND, CHK, status)
    ew = fx_resize(fx_sub(e1, fc[F_E_ACC], e2, fc[F_E_ACC], fc[F_E_ACC], RND, CHK, status),
                   fc[F_E_ACC], fc[F_E_WIDE], RND, CHK, status)
    e = fx_resize(_sat(ew, pc[P_E_LIM], status, SC_E), fc[F_E_WIDE], fc[F_E], RND, CHK, status)
    internals[c, I_E] = e
    return e


@njit(cache=True, inline="always")
def fopid(internals, c, fc, kc, pc, status):
    """Stages 10-11: u = clamp((round(Kp e) + clamp(round(Ki I), Iclamp)) + Kd D, u_max)
    [SAT u_i, SAT u], I = d_int and D = d_der from the GL MACs."""
    up = fx_mul(kc[c, K_KP], fc[F_KP], internals[c, I_E], fc[F_E], fc[F_U_P], RND, CHK, status)
    uiw = fx_mul(kc[c, K_KI], fc[F_KI], internals[c, I_D_INT], fc[F_D_INT], fc[F_U_I_WIDE], RND, CHK, status)
    ui = fx_resize(_sat(uiw, pc[P_ICLAMP], status, SC_UI), fc[F_U_I_WIDE], fc[F_U_I], RND, CHK, status)
    ud = fx_mul(kc[c, K_KD], fc[F_KD], internals[c, I_D_DER], fc[F_D_DER], fc[F_U_D], RND, CHK, status)
    uu = fx_add(up, fc[F_U_P], ui, fc[F_U_I], fc[F_U_UNSAT], RND, CHK, status)
    uu = fx_add(uu, fc[F_U_UNSAT], ud, fc[F_U_D], fc[F_U_UNSAT], RND, CHK, status)
    u = fx_resize(_sat(uu, pc[P_UMAX], status, SC_U), fc[F_U_UNSAT], fc[F_U], RND, CHK, status)
    internals[c, I_U_P] = up
    internals[c, I_U_I] = ui
    internals[c, I_U_D] = ud
    internals[c, I_U_UNSAT] = uu
    internals[c, I_U] = u
    return u


@njit(cache=True, inline="always")
def fuzzy_basis(internals, c, fc, pc, gauss, seed, status):
    """Stages 1-4a of corner c from its raw inputs (internals[c, I_IN..]): x_i = clip(round(in_i
    kx_i)) [SAT x_clip], mu_ik (LUT), r_i = recip(sum_k mu_ik), nu_ik = round(mu_ik r_i),
    q_i = round(sum_k nu_ik^2)."""
    for i in range(4):
        xw = fx_mul(internals[c, I_IN + i], fc[F_Z_IN + i], pc[P_KX + i], fc[F_KX], fc[F_X_WIDE], RND, CHK, status)
        xw = _sat(xw, pc[P_CLIP], status, SC_X)
        xi = fx_resize(xw, fc[F_X_WIDE], fc[F_X], RND, CHK, status)
        internals[c, I_X + i] = xi
        msum = np.int64(0)
        for k in range(5):
            m = gauss_mu(xi, pc[P_C0 + k], pc[P_INV_W], fc[F_X], fc[F_INV_W], pc[P_SHIFT], gauss, status)
            internals[c, I_MU + 5 * i + k] = m
            msum = fx_add(msum, fc[F_MU_SUM], m, fc[F_MU], fc[F_MU_SUM], RND, CHK, status)
        internals[c, I_MSUM + i] = msum
        r = recip(msum, fc[F_MU_SUM], fc[F_RECIP], seed, pc[P_ITER], RND, CHK, status)
        internals[c, I_RECIP + i] = r
        qa = np.int64(0)
        for k in range(5):
            nu = fx_mul(internals[c, I_MU + 5 * i + k], fc[F_MU], r, fc[F_RECIP], fc[F_NU], RND, CHK, status)
            internals[c, I_NU + 5 * i + k] = nu
            sq = fx_mul(nu, fc[F_NU], nu, fc[F_NU], fc[F_NU_SQ], RND, CHK, status)
            qa = fx_add(qa, fc[F_Q_ACC], sq, fc[F_NU_SQ], fc[F_Q_ACC], RND, CHK, status)
        internals[c, I_Q + i] = fx_resize(qa, fc[F_Q_ACC], fc[F_Q], RND, CHK, status)


@njit(cache=True, inline="always")
def afsmc_outer(sin, c, fc, kc, pc, gauss, seed, state, internals, status):
    """Stages 1-7 and the phi_hat update of corner c (the integer AFSMC outer law): copies the raw
    inputs sin[c, 0..4] into internals row c, then fuzzy basis, xi^T xi, surface, Fd (with
    phi_hat[k] = state[c, ST_PHI]) and phi_hat[k+1] into state. Returns Fd raw (format fd).
    Shared by fixed_step (legacy FOPID) and the inner force loop (fixed/force_loop.py)."""
    for j in range(5):
        internals[c, I_IN + j] = sin[c, j]
    fuzzy_basis(internals, c, fc, pc, gauss, seed, status)
    xi_sq(internals, c, fc, status)
    sliding_surface(internals, c, fc, kc, pc, status)
    fd = desired_force(internals, c, state[c, ST_PHI], fc, kc, pc, status)
    state[c, ST_PHI] = phi_update(internals, c, fc, kc, status)
    return fd


@njit(cache=True)
def fixed_step(sin, fc, kc, pc, gauss, seed, w_int, w_der, state, hist, pos, u_out, internals, status):
    """One sample of the four corners, int64 only. sin (4, 5) raw sensor inputs; writes u_out (4,)
    raw in `u`, internals (4, N_INT) and the status (flags in status[0], saturation counts)."""
    p = pos[0]
    n_mem = hist.shape[1]
    for c in range(4):
        afsmc_outer(sin, c, fc, kc, pc, gauss, seed, state, internals, status)
        e = force_error(internals, c, fc, pc, status)
        hist[c, p] = e
        # stage 9: GL operators, newest first
        hc = hist[c]
        di, dd = gl_mac_pair(hc, p, w_int[c], w_der[c], fc[F_E], fc[F_W_INT], fc[F_W_DER], fc[F_D_INT], fc[F_D_DER],
                             ACC_BITS, RND, CHK, status)
        internals[c, I_D_INT] = di
        internals[c, I_D_DER] = dd
        u = fopid(internals, c, fc, kc, pc, status)
        u_out[c] = u
    pos[0] = p + 1 if p + 1 < n_mem else 0


@njit(cache=True)
def quantise_inputs(sensors, in_lsb, in_max, out):
    """The ADC / CAN-frame boundary: raw = round_half_even(value / LSB), saturated to +-raw_max."""
    for c in range(4):
        for j in range(5):
            v = np.rint(sensors[c, j] / in_lsb[j])
            m = in_max[j]
            if v > m:
                out[c, j] = m
            elif v < -m:
                out[c, j] = -m
            else:
                out[c, j] = np.int64(v)


@njit(cache=True)
def diag_from_internals(fc, internals, u_v, diag):
    """Raw -> float volts/SI for the recorded diagnostics (outside the integer step)."""
    for c in range(4):
        u_v[c] = fx_to_float(internals[c, I_U], fc[F_U])
        diag[c, D_FD] = fx_to_float(internals[c, I_FD], fc[F_FD])
        diag[c, D_S] = fx_to_float(internals[c, I_S], fc[F_S])
        diag[c, D_PHI] = fx_to_float(internals[c, I_PHI_B], fc[F_PHI_B])
        diag[c, D_XI2] = fx_to_float(internals[c, I_XI2], fc[F_XI2])
        diag[c, D_E] = fx_to_float(internals[c, I_E], fc[F_E])
        diag[c, D_U] = u_v[c]
        diag[c, D_U_UNSAT] = fx_to_float(internals[c, I_U_UNSAT], fc[F_U_UNSAT])
        diag[c, D_UP] = fx_to_float(internals[c, I_U_P], fc[F_U_P])
        diag[c, D_UI] = fx_to_float(internals[c, I_U_I], fc[F_U_I])
        diag[c, D_UD] = fx_to_float(internals[c, I_U_D], fc[F_U_D])


@njit(cache=True)
def fixed_sample(sensors, in_lsb, in_max, sin, fc, kc, pc, gauss, seed, w_int, w_der, state, hist, pos,
                 internals, status, u_raw, u_v, diag):
    """Boundary (float sensors -> raws), the integer step, then raws -> volts and diagnostics."""
    quantise_inputs(sensors, in_lsb, in_max, sin)
    fixed_step(sin, fc, kc, pc, gauss, seed, w_int, w_der, state, hist, pos, u_raw, internals, status)
    diag_from_internals(fc, internals, u_v, diag)


#: What `use_generated=None` means in this process (`prefer_generated_step`): None or True, the
#: generated step where the tables allow; False, the generic step.
_PREFER_GENERATED: bool | None = None


def prefer_generated_step(prefer: bool | None) -> bool | None:
    """Set what a fixed-point controller built with `use_generated=None` runs in this process.
    The two steps compute the same integers (tests/test_fixed_gen.py); they differ in speed (the
    generated afsmc-eq-fixed step ~1 us a sample against ~12 us) and in compile time on an empty
    numba cache (~50 s CPU against ~15 s). A process that runs a few thousand samples, as
    `afsmc demo`'s workers do, is faster with the generic one. Returns the previous setting."""
    global _PREFER_GENERATED
    old, _PREFER_GENERATED = _PREFER_GENERATED, prefer
    return old


def runs_generated_step(own: bool, use_generated: bool | None) -> bool:
    """Whether a fixed-point controller runs fixed/step_gen.py's step: its tables are the ones the
    step was generated for (`own`, step_gen.matches) and `use_generated` is not False (None: this
    process's `prefer_generated_step`); True asks for it and is refused (ConfigError) when the
    tables are not its own."""
    if use_generated and not own:
        raise ConfigError("use_generated=True: these format tables are not the ones fixed/step_gen.py was "
                          "generated for (regenerate it: python -m firmware_model.fixed.codegen)")
    if use_generated is None:
        use_generated = _PREFER_GENERATED
    return own and use_generated is not False


class FixedController:
    """The fixed-point firmware model with the float reference's interface (`step`, `diag`).

    `gains`: an AFSMC GainSet (None: default AFSMC gains); `config`: ControllerConfig (None:
    defaults); `table`: a FormatTable (None: formats.toml). Raises ConfigError if a constant does
    not fit its format. `use_generated`: None (default) runs the step generated for formats.toml
    (fixed/step_gen.py) when the tables are the ones it was generated for, else the generic step;
    False always the generic step; True the generated one (ConfigError if the tables are not its own).
    """

    name = "afsmc-fixed"

    def __init__(self, gains: GainSet | None = None, config: ControllerConfig | None = None,
                 table: FormatTable | None = None, use_generated: bool | None = None):
        self.tables: FirmwareTables = build_tables(gains, config, table)
        #: the generated step runs (the tables are its own and use_generated is not False)
        self.generated = runs_generated_step(step_gen.matches(self.tables.fc, pc=self.tables.pc), use_generated)
        self._sample_fn = step_gen.fixed_sample if self.generated else fixed_sample
        self._step_fn = step_gen.fixed_step if self.generated else fixed_step
        self.gains = self.tables.gains
        self.config = self.tables.config
        t = self.tables
        n_mem = self.config.memory_len
        self._in_lsb = INPUT_LSB.copy()
        self._in_max = INPUT_RAW_MAX.copy()
        self._sin = np.zeros((4, 5), dtype=np.int64)
        self._state = np.zeros((4, N_STATE), dtype=np.int64)
        self._hist = np.zeros((4, n_mem), dtype=np.int64)
        self._pos = np.zeros(1, dtype=np.int64)
        self._internals = np.zeros((4, N_INT), dtype=np.int64)
        self._status = np.zeros(N_STATUS, dtype=np.int64)
        self._u_raw = np.zeros(4, dtype=np.int64)
        self._u = np.zeros(4)
        self._diag = np.zeros((4, N_DIAG))
        self._sensors = np.zeros((4, 5))
        self._consts = (t.fc, t.kc, t.pc, t.gauss, t.seed, t.w_int, t.w_der)

    def reset(self) -> None:
        """Power-on state: phi_hat = 0, empty history, status cleared."""
        for a in (self._state, self._hist, self._pos, self._internals, self._status, self._u_raw, self._u,
                  self._diag):
            a[...] = 0

    def step(self, sensors) -> np.ndarray:
        """sensors (4, 5) float [Zj, Zj', Wj, Wj', Fj] -> valve volts (4,) (a copy)."""
        s = np.asarray(sensors, dtype=np.float64)
        if s.shape != (4, 5):
            raise ConfigError(f"sensors must have shape (4, 5), got {s.shape}")
        if not np.isfinite(s).all():
            c, col = np.argwhere(~np.isfinite(s))[0]
            names = ("Z", "Zd", "W", "Wd", "F")
            raise ConfigError(f"sensor {names[col]} of corner {CORNER_NAMES[c]} is {s[c, col]!r}; sensors must be finite")
        self._sensors[...] = s
        self._sample_fn(self._sensors, *self.kernel_args(), self._u_raw, self._u, self._diag)
        return self._u.copy()

    def step_raw(self, sin) -> np.ndarray:
        """The integer step on raw sensor inputs (4, 5) int64 (no boundary); returns u raws."""
        a = np.ascontiguousarray(sin, dtype=np.int64)
        if a.shape != (4, 5):
            raise ConfigError(f"raw sensors must have shape (4, 5), got {a.shape}")
        self._sin[...] = a
        self._step_fn(self._sin, *self._consts, self._state, self._hist, self._pos, self._u_raw,
                      self._internals, self._status)
        diag_from_internals(self.tables.fc, self._internals, self._u, self._diag)
        return self._u_raw.copy()

    @property
    def diag(self) -> np.ndarray:
        return self._diag.copy()

    def snapshot(self) -> dict:
        """Copies of every array the step reads or writes (state, ring, internals, status, u), by name."""
        return {n: a.copy() for n, a in (("sin", self._sin), ("state", self._state), ("hist", self._hist),
                                        ("pos", self._pos), ("internals", self._internals), ("status", self._status),
                                        ("u_raw", self._u_raw), ("u", self._u), ("diag", self._diag))}

    @property
    def internals(self) -> np.ndarray:
        """(4, N_INT) int64 raws of the last step (columns tables.INTERNAL_NAMES)."""
        return self._internals.copy()

    @property
    def status(self) -> np.ndarray:
        """status[0] sticky FLAG_* bits (ops.FLAGS_ERROR must stay clear), status[1..6] saturation counts."""
        return self._status.copy()

    @property
    def flags(self) -> list[str]:
        return ops.flag_names(int(self._status[0]))

    @property
    def saturations(self) -> dict[str, int]:
        return {n: int(self._status[1 + k]) for k, n in enumerate(SAT_POINTS)}

    @property
    def phi_hat(self) -> np.ndarray:
        return np.ldexp(self._state[:, ST_PHI].astype(np.float64), -self.tables.fmt(F_PHI).frac_bits)

    @property
    def phi_raw(self) -> np.ndarray:
        """(4,) int64 raw phi_hat the next sample will use (format F_PHI)."""
        return self._state[:, ST_PHI].copy()

    @property
    def ring_position(self) -> int:
        """Where the next error sample goes in the GL history ring."""
        return int(self._pos[0])

    @property
    def history_raw(self) -> np.ndarray:
        """(4, L) int64 raw GL history ring (a copy)."""
        return self._hist.copy()

    def kernel_outputs(self) -> tuple:
        """(u (4,), diag (4, N_DIAG)): the arrays `step` writes, for a fused caller of the same
        kernel (hil/nodes/ecu_fast.py) to write into, so `diag` reads its last sample."""
        return (self._u, self._diag)

    def kernel_args(self) -> tuple:
        """(in_lsb, in_max, sin, fc, kc, pc, gauss, seed, w_int, w_der, state, hist, pos, internals,
        status): the controller's own arrays for `fixed_sample(sensors, *kernel_args(), u_raw, u_v,
        diag)` in a fused loop (allocation free; the loop owns u_raw, u_v and diag)."""
        return (self._in_lsb, self._in_max, self._sin, *self._consts, self._state, self._hist, self._pos,
                self._internals, self._status)
