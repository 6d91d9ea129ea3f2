"""The quantised float twin of the fixed-point firmware: an independent bit-true model.

At every quantisation point of the format table it rounds half up onto the format's grid and
clamps (saturating points) exactly as controller.fixed_step does. Values are held in their real
units; every one fits 53 bits (formats.check_float64_exact), so each product, sum, floor and
power-of-two scaling below is exact and the result equals the integer firmware bit for bit
(tests/test_quantised_reference.py compares them on 84 internal signals). It is written from the
float reference's stage order (firmware_model/reference.py), not from the integer code, so the two
are independent twins.

`QuantisedForceReference` is the twin of the AFSMC through the inner force loop
(fixed/force_loop.py), written from firmware_model/force_loop.py's stage order: the same outer law
(`q_afsmc_outer`), then the inner loop with its square root by float64 sqrt of the exact integer
(corrected with exact squares) and its reciprocals by `q_recip_value` (tests/test_fixed_force.py).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from afsmc_common import ConfigError
from firmware_model.config import ControllerConfig
from firmware_model.fixed import force_tables as _ff
from firmware_model.fixed import tables as _ft
from firmware_model.gains import GainSet
from firmware_model.force_loop import (FD_E, FD_FD, FD_KFF, FD_PHI, FD_S, FD_SPARE, FD_TRIM, FD_U, FD_XI2,
                                       FD_XVREF)
from firmware_model.reference import (D_E, D_FD, D_PHI, D_S, D_U, D_U_UNSAT, D_UD, D_UI, D_UP, D_XI2, KIND_AFSMC,
                                      N_DIAG, N_SENSORS, N_STATE, ST_PHI)

_Q_SCALE, _Q_INV, _Q_LO, _Q_HI = 0, 1, 2, 3
QS_OVERFLOW = 0  # qstat[0]: clamps at checked (must-hold) points; qstat[1 + k]: saturating point k


@njit(cache=True, inline="always")
def _qround(v, qf, i, qstat):
    """Round half up onto format i's grid, then clamp into its range (checked: counted)."""
    t = np.floor(v * qf[i, _Q_SCALE] + 0.5) * qf[i, _Q_INV]
    if t > qf[i, _Q_HI]:
        qstat[QS_OVERFLOW] += 1.0
        return qf[i, _Q_HI]
    if t < qf[i, _Q_LO]:
        qstat[QS_OVERFLOW] += 1.0
        return qf[i, _Q_LO]
    return t


@njit(cache=True, inline="always")
def _qsat(v, lim, qstat, k):
    if v > lim:
        qstat[k] += 1.0
        return lim
    if v < -lim:
        qstat[k] += 1.0
        return -lim
    return v


@njit(cache=True)
def _q_gauss(x, c, inv_w, qf, shift, table):
    """lut.gauss_mu in float64: distance in LSBs of x.frac + w.frac, table index, interpolation."""
    dr = abs(x - c) * inv_w * (qf[_ft.F_X, _Q_SCALE] * qf[_ft.F_INV_W, _Q_SCALE])
    step = math.ldexp(1.0, shift)
    i = np.floor(dr / step)
    n = table.size - 1
    if i >= n:
        return 0.0
    ii = int(i)
    t0 = table[ii]
    if shift == 0:
        return t0 * qf[_ft.F_MU, _Q_INV]
    t = dr - i * step
    return (t0 + np.floor(((table[ii + 1] - t0) * t + step * 0.5) / step)) * qf[_ft.F_MU, _Q_INV]


@njit(cache=True, inline="always")
def _mulshift(a, b, add, d):
    """floor((a b + add) / 2^d) exactly in float64 for integers 0 <= a, b < 2^32, 0 <= add < 2^31,
    17 <= d <= 31 (a b may need 64 bits: b is split into 16-bit halves)."""
    bh = np.floor(b / 65536.0)
    bl = b - bh * 65536.0
    p1 = a * bh
    p2 = a * bl + add
    k = math.ldexp(1.0, d - 16)
    q1 = np.floor(p1 / k)
    r1 = p1 - q1 * k
    return q1 + np.floor((r1 * 65536.0 + p2) / math.ldexp(1.0, d))


@njit(cache=True)
def _q_recip(x, qf, seed, iterations, qstat):
    """lut.recip in float64 (x > 0 here: the membership sum is >= exp(-4)): normalise, seed, Newton."""
    a = x * qf[_ft.F_MU_SUM, _Q_SCALE]
    if a <= 0.0:
        qstat[QS_OVERFLOW] += 1.0
        return qf[_ft.F_RECIP, _Q_HI]
    v = q_recip_value(a, math.frexp(qf[_ft.F_MU_SUM, _Q_SCALE])[1] - 1, seed, iterations)
    return _qround(v, qf, _ft.F_RECIP, qstat)


@njit(cache=True)
def q_recip_value(a, x_frac, seed, iterations):
    """lut.recip of the raw a > 0 (an exact integer held in float64, format frac x_frac) before its
    output rounding: normalise, seed, Newton; the value y 2^-(30 + L - x_frac), exact."""
    L = math.frexp(a)[1]
    m = np.floor(math.ldexp(a, 31 - L))
    s = math.frexp(float(seed.size))[1] - 1
    y = seed[int(np.floor(math.ldexp(m, s - 30))) - (1 << s)]
    for _ in range(iterations):
        e = 2147483648.0 - _mulshift(m, y, 1073741823.0, 31)
        y = _mulshift(y, e, 536870912.0, 30)
    # 1/x = y 2^-(30 + L - x.frac)
    return math.ldexp(y, -(30 + L - x_frac))


@njit(cache=True)
def q_sqrt_nearest(v, frac):
    """sqrt(v) rounded to nearest on the 2^-frac grid, for v >= 0 a multiple of 2^-frac with
    v 2^(2 frac) < 2^53: float64 sqrt of the exact integer N = v 2^(2 frac), corrected to
    floor(sqrt(N)) with exact squares, then r + 1 when N - r^2 > r (sqrt(N) >= r + 1/2)."""
    n = math.ldexp(v, 2 * frac)
    r = np.floor(np.sqrt(n))
    if r * r > n:
        r -= 1.0
    elif (r + 1.0) * (r + 1.0) <= n:
        r += 1.0
    if n - r * r > r:
        r += 1.0
    return math.ldexp(r, -frac)


@njit(cache=True)
def q_afsmc_outer(c, internals, qf, kq, pq, gauss, seed, state, qstat):
    """Stages 1-7 and the phi_hat update of corner c in float64 (the twin of controller.afsmc_outer),
    from the raw inputs already in internals[c, I_IN..]. Returns Fd (N, on the fd grid)."""
    shift = int(pq[_ft.P_SHIFT])
    iters = int(pq[_ft.P_ITER])
    z = internals[c, 0]
    zd = internals[c, 1]
    for i in range(4):
        xw = _qround(internals[c, _ft.I_IN + i] * pq[_ft.P_KX + i], qf, _ft.F_X_WIDE, qstat)
        x = _qround(_qsat(xw, pq[_ft.P_CLIP], qstat, _ft.SC_X), qf, _ft.F_X, qstat)
        internals[c, _ft.I_X + i] = x * qf[_ft.F_X, _Q_SCALE]
        msum = 0.0
        for k in range(5):
            m = _q_gauss(x, pq[_ft.P_C0 + k], pq[_ft.P_INV_W], qf, shift, gauss)
            internals[c, _ft.I_MU + 5 * i + k] = m * qf[_ft.F_MU, _Q_SCALE]
            msum = _qround(msum + m, qf, _ft.F_MU_SUM, qstat)
        internals[c, _ft.I_MSUM + i] = msum * qf[_ft.F_MU_SUM, _Q_SCALE]
        r = _q_recip(msum, qf, seed, iters, qstat)
        internals[c, _ft.I_RECIP + i] = r * qf[_ft.F_RECIP, _Q_SCALE]
        qa = 0.0
        for k in range(5):
            m = internals[c, _ft.I_MU + 5 * i + k] * qf[_ft.F_MU, _Q_INV]
            nu = _qround(m * r, qf, _ft.F_NU, qstat)
            internals[c, _ft.I_NU + 5 * i + k] = nu * qf[_ft.F_NU, _Q_SCALE]
            qa = _qround(qa + _qround(nu * nu, qf, _ft.F_NU_SQ, qstat), qf, _ft.F_Q_ACC, qstat)
        internals[c, _ft.I_Q + i] = _qround(qa, qf, _ft.F_Q, qstat) * qf[_ft.F_Q, _Q_SCALE]
    qv0 = internals[c, _ft.I_Q] * qf[_ft.F_Q, _Q_INV]
    qv1 = internals[c, _ft.I_Q + 1] * qf[_ft.F_Q, _Q_INV]
    qv2 = internals[c, _ft.I_Q + 2] * qf[_ft.F_Q, _Q_INV]
    qv3 = internals[c, _ft.I_Q + 3] * qf[_ft.F_Q, _Q_INV]
    p1 = _qround(qv0 * qv1, qf, _ft.F_XI2P, qstat)
    p2 = _qround(p1 * qv2, qf, _ft.F_XI2P, qstat)
    xi2 = _qround(p2 * qv3, qf, _ft.F_XI2, qstat)
    internals[c, _ft.I_XI2P] = p1 * qf[_ft.F_XI2P, _Q_SCALE]
    internals[c, _ft.I_XI2P + 1] = p2 * qf[_ft.F_XI2P, _Q_SCALE]
    internals[c, _ft.I_XI2] = xi2 * qf[_ft.F_XI2, _Q_SCALE]
    # surface
    a1 = _qround(zd * pq[_ft.P_KV], qf, _ft.F_S_ACC, qstat)
    a2 = _qround(z * kq[c, _ft.K_CZ], qf, _ft.F_S_ACC, qstat)
    sw = _qround(_qround(a1 + a2, qf, _ft.F_S_ACC, qstat), qf, _ft.F_S_WIDE, qstat)
    s = _qround(_qsat(sw, pq[_ft.P_S_LIM], qstat, _ft.SC_S), qf, _ft.F_S, qstat)
    sb = _qround(s, qf, _ft.F_S_B, qstat)
    # Fd with phi_hat[k], then the update
    phi = state[c, ST_PHI]
    phib = _qround(phi, qf, _ft.F_PHI_B, qstat)
    t1 = _qround(sb * phib, qf, _ft.F_T1, qstat)
    t2 = _qround(t1 * xi2, qf, _ft.F_T2, qstat)
    fa = _qround(kq[c, _ft.K_KHM] * t2, qf, _ft.F_FD_ACC, qstat)
    fb = _qround(kq[c, _ft.K_KCZ] * zd, qf, _ft.F_FD_ACC, qstat)
    fm = _qround(kq[c, _ft.K_KMU] * s, qf, _ft.F_FD_ACC, qstat)
    acc = _qround(-fa, qf, _ft.F_FD_ACC, qstat)
    acc = _qround(acc - fb, qf, _ft.F_FD_ACC, qstat)
    acc = _qround(acc - fm, qf, _ft.F_FD_ACC, qstat)
    fdw = _qsat(_qround(acc, qf, _ft.F_FD_WIDE, qstat), pq[_ft.P_FD_LIM], qstat, _ft.SC_FD)
    fd = _qround(fdw, qf, _ft.F_FD, qstat)
    s2 = _qround(s * sb, qf, _ft.F_S2, qstat)
    sx = _qround(s2 * xi2, qf, _ft.F_SX, qstat)
    inc = _qround(kq[c, _ft.K_G2H] * sx, qf, _ft.F_PHI_INC, qstat)
    leak = _qround(kq[c, _ft.K_M2H] * phib, qf, _ft.F_PHI_LEAK, qstat)
    phn = _qround(_qround(phi + inc, qf, _ft.F_PHI, qstat) - leak, qf, _ft.F_PHI, qstat)
    state[c, ST_PHI] = phn
    internals[c, _ft.I_S] = s * qf[_ft.F_S, _Q_SCALE]
    internals[c, _ft.I_S_B] = sb * qf[_ft.F_S_B, _Q_SCALE]
    internals[c, _ft.I_PHI] = phi * qf[_ft.F_PHI, _Q_SCALE]
    internals[c, _ft.I_PHI_B] = phib * qf[_ft.F_PHI_B, _Q_SCALE]
    internals[c, _ft.I_S2] = s2 * qf[_ft.F_S2, _Q_SCALE]
    internals[c, _ft.I_SX] = sx * qf[_ft.F_SX, _Q_SCALE]
    internals[c, _ft.I_PHI_INC] = inc * qf[_ft.F_PHI_INC, _Q_SCALE]
    internals[c, _ft.I_PHI_LEAK] = leak * qf[_ft.F_PHI_LEAK, _Q_SCALE]
    internals[c, _ft.I_PHI_NEXT] = phn * qf[_ft.F_PHI, _Q_SCALE]
    internals[c, _ft.I_T1] = t1 * qf[_ft.F_T1, _Q_SCALE]
    internals[c, _ft.I_T2] = t2 * qf[_ft.F_T2, _Q_SCALE]
    internals[c, _ft.I_FD] = fd * qf[_ft.F_FD, _Q_SCALE]
    return fd


@njit(cache=True)
def _step_quantised(sensors, in_lsb, in_max, qf, kq, pq, gauss, seed, w_int, w_der, state, hist, pos,
                    u_out, diag, internals, qstat):
    """The quantised float reference of the four corners (the fixed model's twin, values in SI)."""
    p = pos[0]
    n_mem = hist.shape[1]
    for c in range(4):
        for j in range(5):
            v = np.rint(sensors[c, j] / in_lsb[j])
            if v > in_max[j]:
                v = float(in_max[j])
            elif v < -in_max[j]:
                v = -float(in_max[j])
            internals[c, _ft.I_IN + j] = v  # raw, frac 0
        fd = q_afsmc_outer(c, internals, qf, kq, pq, gauss, seed, state, qstat)
        f_in = internals[c, 4]
        # force error
        e1 = _qround(pq[_ft.P_KINVF] * fd, qf, _ft.F_E_ACC, qstat)
        e2 = _qround(pq[_ft.P_KF] * f_in, qf, _ft.F_E_ACC, qstat)
        ew = _qround(_qround(e1 - e2, qf, _ft.F_E_ACC, qstat), qf, _ft.F_E_WIDE, qstat)
        e = _qround(_qsat(ew, pq[_ft.P_E_LIM], qstat, _ft.SC_E), qf, _ft.F_E, qstat)
        internals[c, _ft.I_E] = e * qf[_ft.F_E, _Q_SCALE]
        hist[c, p] = e
        # GL operators: exact sums (every partial sum < 2^47 LSBs), newest first, then one rounding
        acc_i = 0.0
        acc_d = 0.0
        idx = p
        for j in range(w_int.shape[1]):
            acc_i += w_int[c, j] * hist[c, idx]
            acc_d += w_der[c, j] * hist[c, idx]
            idx -= 1
            if idx < 0:
                idx = n_mem - 1
        di = _qround(acc_i, qf, _ft.F_D_INT, qstat)
        dd = _qround(acc_d, qf, _ft.F_D_DER, qstat)
        internals[c, _ft.I_D_INT] = di * qf[_ft.F_D_INT, _Q_SCALE]
        internals[c, _ft.I_D_DER] = dd * qf[_ft.F_D_DER, _Q_SCALE]
        up = _qround(kq[c, _ft.K_KP] * e, qf, _ft.F_U_P, qstat)
        uiw = _qround(kq[c, _ft.K_KI] * di, qf, _ft.F_U_I_WIDE, qstat)
        ui = _qround(_qsat(uiw, pq[_ft.P_ICLAMP], qstat, _ft.SC_UI), qf, _ft.F_U_I, qstat)
        ud = _qround(kq[c, _ft.K_KD] * dd, qf, _ft.F_U_D, qstat)
        uu = _qround(_qround(up + ui, qf, _ft.F_U_UNSAT, qstat) + ud, qf, _ft.F_U_UNSAT, qstat)
        u = _qround(_qsat(uu, pq[_ft.P_UMAX], qstat, _ft.SC_U), qf, _ft.F_U, qstat)
        internals[c, _ft.I_U_P] = up * qf[_ft.F_U_P, _Q_SCALE]
        internals[c, _ft.I_U_I] = ui * qf[_ft.F_U_I, _Q_SCALE]
        internals[c, _ft.I_U_D] = ud * qf[_ft.F_U_D, _Q_SCALE]
        internals[c, _ft.I_U_UNSAT] = uu * qf[_ft.F_U_UNSAT, _Q_SCALE]
        internals[c, _ft.I_U] = u * qf[_ft.F_U, _Q_SCALE]
        u_out[c] = u
        diag[c, D_FD] = fd
        diag[c, D_S] = internals[c, _ft.I_S] * qf[_ft.F_S, _Q_INV]
        diag[c, D_PHI] = internals[c, _ft.I_PHI_B] * qf[_ft.F_PHI_B, _Q_INV]
        diag[c, D_XI2] = internals[c, _ft.I_XI2] * qf[_ft.F_XI2, _Q_INV]
        diag[c, D_E] = e
        diag[c, D_U] = u
        diag[c, D_U_UNSAT] = uu
        diag[c, D_UP] = up
        diag[c, D_UI] = ui
        diag[c, D_UD] = ud
    pos[0] = p + 1 if p + 1 < n_mem else 0


class QuantisedReference:
    """The float reference in quantised mode: float64 arithmetic that rounds and saturates at every
    quantisation point of the format table as the firmware does (bit-identical to
    firmware_model.fixed.controller.FixedController on every internal signal). AFSMC only.
    Same interface as ReferenceController (`step`, `diag`, `reset`, `phi_hat`) plus `internals`
    ((4, tables.N_INT) raws as float64) and `qstat` (checked-point clamps, saturation counts)."""

    def __init__(self, gains: GainSet | None = None, config: ControllerConfig | None = None, table=None):
        t = _ft.build_tables(gains, config, table)
        self.tables = t
        self.gains = t.gains
        self.config = t.config
        self.kind_code = KIND_AFSMC
        self.name = "afsmc-quantised"
        v = t.values()
        self._qf = t.qfmt()
        self._kq = v["kc"]
        self._pq = v["pc"]
        self._gauss = v["gauss"]
        self._seed = v["seed"]
        self._w_int = v["w_int"]
        self._w_der = v["w_der"]
        self._in_lsb = np.array(_ft.IN_LSB, dtype=np.float64)
        self._in_max = np.array(_ft.IN_RAW_MAX, dtype=np.float64)
        n_mem = t.config.memory_len
        self._state = np.zeros((4, N_STATE))
        self._hist = np.zeros((4, n_mem))
        self._pos = np.zeros(1, dtype=np.int64)
        self._u = np.zeros(4)
        self._diag = np.zeros((4, N_DIAG))
        self._internals = np.zeros((4, _ft.N_INT))
        self._qstat = np.zeros(_ft.N_STATUS)
        self._sensors = np.zeros((4, N_SENSORS))

    def reset(self) -> None:
        for a in (self._state, self._hist, self._pos, self._u, self._diag, self._internals, self._qstat):
            a[...] = 0

    def step(self, sensors) -> np.ndarray:
        s = np.asarray(sensors, dtype=np.float64)
        if s.shape != (4, N_SENSORS):
            raise ConfigError(f"sensors must have shape (4, {N_SENSORS}), got {s.shape}")
        if not np.isfinite(s).all():
            raise ConfigError("sensors must be finite")
        self._sensors[...] = s
        _step_quantised(self._sensors, *self.kernel_args(), self._u, self._diag, self._internals, self._qstat)
        return self._u.copy()

    @property
    def diag(self) -> np.ndarray:
        return self._diag.copy()

    @property
    def internals(self) -> np.ndarray:
        return self._internals.copy()

    @property
    def qstat(self) -> np.ndarray:
        return self._qstat.copy()

    @property
    def phi_hat(self) -> np.ndarray:
        return self._state[:, ST_PHI].copy()

    def kernel_args(self) -> tuple:
        return (self._in_lsb, self._in_max, self._qf, self._kq, self._pq, self._gauss, self._seed,
                self._w_int, self._w_der, self._state, self._hist, self._pos)


# ==== the AFSMC through the inner force loop (the twin of fixed/force_loop.py) ======================
@njit(cache=True)
def _fv(fq, i, v):
    """Value v of format i as its raw (float64) for the internals record."""
    return v * fq[i, _Q_SCALE]


@njit(cache=True)
def q_inner(c, fd, raw, fq, fkq, fpq, seed, tw_int, tw_der, fstate, thist, p, fint, qstat):
    """The inner loop of corner c in float64, firmware_model.force_loop.inner_loop's stages with
    the firmware's rounding and clamps; raw = this corner's 7 raw sensors. Returns u (V)."""
    f = raw[4]
    pl = raw[5]
    xv = raw[6]
    iters = int(fpq[_ff.FP_ITER])
    if fstate[c, _ff.FS_STARTED] == 0.0:
        fstate[c, _ff.FS_KFF] = fkq[c, _ff.FK_KFF0]
    fd = _qround(_qsat(fd, fpq[_ff.FP_FD_MAX], qstat, _ff.FSC_FDMAX), fq, _ff.FF_FD_C, qstat)
    dv = _qsat(raw[1] - raw[3], fpq[_ff.FP_DV_LIM], qstat, _ff.FSC_DV)
    dvb = _qround(dv, fq, _ff.FF_DV_B, qstat)
    if fstate[c, _ff.FS_STARTED] == 0.0:
        fstate[c, _ff.FS_FDR] = fd
        fstate[c, _ff.FS_DV] = dv
        fstate[c, _ff.FS_FDP] = _qround(fd, fq, _ff.FF_FD_P, qstat)
        fstate[c, _ff.FS_XVR] = 0.0
        fstate[c, _ff.FS_STARTED] = 1.0
    pred = fpq[_ff.FP_PRED]
    fd_p = _qround(fd + pred * (fd - fstate[c, _ff.FS_FDR]), fq, _ff.FF_FD_P, qstat)
    dv_p = _qround(dv + pred * (dv - fstate[c, _ff.FS_DV]), fq, _ff.FF_DV_P, qstat)
    # FOPID trim on the normalised force error
    e = _qround(_qround(fpq[_ff.FP_KINVF] * fd, fq, _ff.FF_E_ACC, qstat)
                - _qround(fpq[_ff.FP_KF] * f, fq, _ff.FF_E_ACC, qstat), fq, _ff.FF_EF, qstat)
    thist[c, p] = e
    n_mem = thist.shape[1]
    acc_i = 0.0
    acc_d = 0.0
    idx = p
    for j in range(tw_int.shape[1]):
        acc_i += tw_int[c, j] * thist[c, idx]
        acc_d += tw_der[c, j] * thist[c, idx]
        idx -= 1
        if idx < 0:
            idx = n_mem - 1
    di = _qround(acc_i, fq, _ff.FF_D_INT_T, qstat)
    dd = _qround(acc_d, fq, _ff.FF_D_DER_T, qstat)
    up = _qround(fkq[c, _ff.FK_KP] * e, fq, _ff.FF_UP_T, qstat)
    ui = _qround(_qsat(_qround(fkq[c, _ff.FK_KI] * di, fq, _ff.FF_UI_T_WIDE, qstat), fpq[_ff.FP_UI_LIM], qstat,
                       _ff.FSC_UI), fq, _ff.FF_UI_T, qstat)
    ud = _qround(fkq[c, _ff.FK_KD] * dd, fq, _ff.FF_UD_T, qstat)
    u_trim = _qround(_qround(_qround(up + ui, fq, _ff.FF_UTR_ACC, qstat) + ud, fq, _ff.FF_UTR_ACC, qstat), fq,
                     _ff.FF_U_TRIM, qstat)
    # pressure rate and load flow, as spool metres at the supply radicand
    kff = fstate[c, _ff.FS_KFF]
    kffb = _qround(kff, fq, _ff.FF_KFF_B, qstat)
    ff = _qround(fpq[_ff.FP_C_FF] * dv_p, fq, _ff.FF_FF, qstat)
    r_rate = _qround(fpq[_ff.FP_C_RATE] * (fd_p - fstate[c, _ff.FS_FDP]), fq, _ff.FF_R_TERM, qstat)
    r_kf = _qround(fkq[c, _ff.FK_C_KF] * fd_p, fq, _ff.FF_R_TERM, qstat)
    r_kff = _qround(fkq[c, _ff.FK_C_KF_F] * f, fq, _ff.FF_R_TERM, qstat)
    r_trim = _qround(fpq[_ff.FP_C_TRIM] * u_trim, fq, _ff.FF_R_TERM, qstat)
    r_ff = _qround(kffb * ff, fq, _ff.FF_R_TERM, qstat)
    r_leak = _qround(fpq[_ff.FP_C_LEAK] * pl, fq, _ff.FF_R_TERM, qstat)
    qa = _qround(r_rate + r_kf, fq, _ff.FF_QV_ACC, qstat)
    qa = _qround(qa - r_kff, fq, _ff.FF_QV_ACC, qstat)
    qa = _qround(qa + r_trim, fq, _ff.FF_QV_ACC, qstat)
    qa = _qround(qa + r_ff, fq, _ff.FF_QV_ACC, qstat)
    qa = _qround(qa + r_leak, fq, _ff.FF_QV_ACC, qstat)
    q = _qround(_qsat(qa, fpq[_ff.FP_QV_LIM], qstat, _ff.FSC_QV), fq, _ff.FF_QV, qstat)
    # valve inversion: xv = q / sqrt(1 - sgn(q) PL / Psup), the radicand floored
    sgn = 1.0 if q >= 0.0 else -1.0
    pl_n = _qround(fpq[_ff.FP_KPL] * pl, fq, _ff.FF_PL_N, qstat)
    rad = fpq[_ff.FP_ONE] - sgn * pl_n
    if rad < fpq[_ff.FP_RAD_MIN]:
        qstat[_ff.FSC_RAD] += 1.0
        rad = fpq[_ff.FP_RAD_MIN]
    rad = _qround(rad, fq, _ff.FF_RAD, qstat)
    frac_sq = math.frexp(fq[_ff.FF_SQ, _Q_SCALE])[1] - 1
    sq = _qround(q_sqrt_nearest(rad, frac_sq), fq, _ff.FF_SQ, qstat)
    rsq = _qround(q_recip_value(sq * fq[_ff.FF_SQ, _Q_SCALE], frac_sq, seed, iters), fq, _ff.FF_RSQ, qstat)
    xv_want = _qround(q * rsq, fq, _ff.FF_XV_W, qstat)
    xv_max = fpq[_ff.FP_XV_MAX]
    xv_ref = _qround(_qsat(xv_want, xv_max, qstat, _ff.FSC_XV), fq, _ff.FF_XV_REF, qstat)
    # lag inversion + spool loop
    xv_prev = fstate[c, _ff.FS_XVR]
    u_raw = _qround(fpq[_ff.FP_INV_KC] * xv_ref + fkq[c, _ff.FK_C_LEAD] * (xv_ref - xv_prev), fq, _ff.FF_U_ACC, qstat)
    u_raw = _qround(u_raw + fkq[c, _ff.FK_C_KS] * xv_prev, fq, _ff.FF_U_ACC, qstat)
    u_raw = _qround(u_raw - fkq[c, _ff.FK_C_KSX] * xv, fq, _ff.FF_U_ACC, qstat)
    u_max = fpq[_ff.FP_UMAX_ACC]
    u = _qround(_qsat(u_raw, u_max, qstat, _ff.FSC_U), fq, _ff.FF_U, qstat)
    # adaptation, normalised by the running mean of dv^2 (floored)
    dv2 = _qround(dv * dvb, fq, _ff.FF_DV2, qstat)
    dvms = fstate[c, _ff.FS_DVMS]
    step = _qround(fpq[_ff.FP_A_MS] * _qround(_qround(dv2 - dvms, fq, _ff.FF_DDM, qstat), fq, _ff.FF_DDM_B, qstat),
                   fq, _ff.FF_DMS_INC, qstat)
    dvms = _qround(dvms + step, fq, _ff.FF_DVMS, qstat)
    fstate[c, _ff.FS_DVMS] = dvms
    dvf = dvms
    if dvf < fpq[_ff.FP_DVMS_FLOOR]:
        qstat[_ff.FSC_DVMS] += 1.0
        dvf = fpq[_ff.FP_DVMS_FLOOR]
    frac_ms = math.frexp(fq[_ff.FF_DVMS_F, _Q_SCALE])[1] - 1
    inv = _qround(q_recip_value(dvf * fq[_ff.FF_DVMS_F, _Q_SCALE], frac_ms, seed, iters), fq, _ff.FF_INV_MS, qstat)
    w_ad = _qround(fkq[c, _ff.FK_G_AD] * inv, fq, _ff.FF_W_AD, qstat)
    edb = _qround(_qround(e * dvb, fq, _ff.FF_ED, qstat), fq, _ff.FF_ED_B, qstat)
    inc = _qround(_qsat(_qround(edb * w_ad, fq, _ff.FF_INC_W, qstat), fpq[_ff.FP_INC_LIM], qstat, _ff.FSC_INC), fq,
                  _ff.FF_INC, qstat)
    adapt = abs(u_raw) < u_max and abs(xv_want) < xv_max
    if adapt:
        kff = kff + inc
    if kff < fpq[_ff.FP_KFF_LO]:
        qstat[_ff.FSC_KFF] += 1.0
        kff = fpq[_ff.FP_KFF_LO]
    elif kff > fpq[_ff.FP_KFF_HI]:
        qstat[_ff.FSC_KFF] += 1.0
        kff = fpq[_ff.FP_KFF_HI]
    kff = _qround(kff, fq, _ff.FF_KFF, qstat)
    # record (raws as float64), then the state
    fint[c, _ff.FI_PL] = pl
    fint[c, _ff.FI_XV] = xv
    fint[c, _ff.FI_FD_C] = _fv(fq, _ff.FF_FD_C, fd)
    fint[c, _ff.FI_DV] = dv
    fint[c, _ff.FI_DV_B] = _fv(fq, _ff.FF_DV_B, dvb)
    fint[c, _ff.FI_DV_P] = _fv(fq, _ff.FF_DV_P, dv_p)
    fint[c, _ff.FI_FF] = _fv(fq, _ff.FF_FF, ff)
    fint[c, _ff.FI_FD_P] = _fv(fq, _ff.FF_FD_P, fd_p)
    fint[c, _ff.FI_DFD] = _fv(fq, _ff.FF_DFD, fd_p - fstate[c, _ff.FS_FDP])
    fint[c, _ff.FI_EF] = _fv(fq, _ff.FF_EF, e)
    fint[c, _ff.FI_D_INT] = _fv(fq, _ff.FF_D_INT_T, di)
    fint[c, _ff.FI_D_DER] = _fv(fq, _ff.FF_D_DER_T, dd)
    fint[c, _ff.FI_UP] = _fv(fq, _ff.FF_UP_T, up)
    fint[c, _ff.FI_UI] = _fv(fq, _ff.FF_UI_T, ui)
    fint[c, _ff.FI_UD] = _fv(fq, _ff.FF_UD_T, ud)
    fint[c, _ff.FI_U_TRIM] = _fv(fq, _ff.FF_U_TRIM, u_trim)
    fint[c, _ff.FI_R_RATE] = _fv(fq, _ff.FF_R_TERM, r_rate)
    fint[c, _ff.FI_R_KF] = _fv(fq, _ff.FF_R_TERM, r_kf)
    fint[c, _ff.FI_R_KF_F] = _fv(fq, _ff.FF_R_TERM, r_kff)
    fint[c, _ff.FI_R_TRIM] = _fv(fq, _ff.FF_R_TERM, r_trim)
    fint[c, _ff.FI_R_FF] = _fv(fq, _ff.FF_R_TERM, r_ff)
    fint[c, _ff.FI_R_LEAK] = _fv(fq, _ff.FF_R_TERM, r_leak)
    fint[c, _ff.FI_QV_ACC] = _fv(fq, _ff.FF_QV_ACC, qa)
    fint[c, _ff.FI_QV] = _fv(fq, _ff.FF_QV, q)
    fint[c, _ff.FI_PL_N] = _fv(fq, _ff.FF_PL_N, pl_n)
    fint[c, _ff.FI_RAD] = _fv(fq, _ff.FF_RAD, rad)
    fint[c, _ff.FI_SQ] = _fv(fq, _ff.FF_SQ, sq)
    fint[c, _ff.FI_RSQ] = _fv(fq, _ff.FF_RSQ, rsq)
    fint[c, _ff.FI_XV_W] = _fv(fq, _ff.FF_XV_W, xv_want)
    fint[c, _ff.FI_XV_REF] = _fv(fq, _ff.FF_XV_REF, xv_ref)
    fint[c, _ff.FI_DXV] = _fv(fq, _ff.FF_DXV, xv_ref - xv_prev)
    fint[c, _ff.FI_U_ACC] = _fv(fq, _ff.FF_U_ACC, u_raw)
    fint[c, _ff.FI_U] = _fv(fq, _ff.FF_U, u)
    fint[c, _ff.FI_DV2] = _fv(fq, _ff.FF_DV2, dv2)
    fint[c, _ff.FI_DVMS] = _fv(fq, _ff.FF_DVMS, dvms)
    fint[c, _ff.FI_DVMS_F] = _fv(fq, _ff.FF_DVMS_F, dvf)
    fint[c, _ff.FI_INV_MS] = _fv(fq, _ff.FF_INV_MS, inv)
    fint[c, _ff.FI_W_AD] = _fv(fq, _ff.FF_W_AD, w_ad)
    fint[c, _ff.FI_ED_B] = _fv(fq, _ff.FF_ED_B, edb)
    fint[c, _ff.FI_INC] = _fv(fq, _ff.FF_INC, inc)
    fint[c, _ff.FI_KFF_B] = _fv(fq, _ff.FF_KFF_B, kffb)
    fint[c, _ff.FI_KFF_NEXT] = _fv(fq, _ff.FF_KFF, kff)
    fint[c, _ff.FI_ADAPT] = 1.0 if adapt else 0.0
    fstate[c, _ff.FS_KFF] = kff
    fstate[c, _ff.FS_FDP] = fd_p
    fstate[c, _ff.FS_FDR] = fd
    fstate[c, _ff.FS_DV] = dv
    fstate[c, _ff.FS_XVR] = xv_ref
    return u, e, xv_ref, u_trim, kff


@njit(cache=True)
def _q_fade(ax, x_on, x_off, slope, remb_fmt, fq, one, qstat):
    """outer_laws.equivalent_force's linear fade on the sensor grid: 1 up to x_on, 0 from x_off,
    between the rounded remainder to x_off times the precomputed slope, rounded, at most 1."""
    if ax <= x_on:
        return one
    if ax >= x_off:
        return 0.0
    w = _qround(slope * _qround(x_off - ax, fq, remb_fmt, qstat), fq, _ff.FF_EQ_FADE_W, qstat)
    if w > one:
        qstat[_ff.FSC_EQ_FADE] += 1.0
        return one
    return w


@njit(cache=True)
def q_equivalent(c, fd, raw, fq, fkq, fpq, fint, qstat):
    """afsmc-eq's equivalent control (outer_laws.equivalent_force) in float64 with the firmware's
    grids: d and dd in sensor LSBs, both fades, the cancellation rounded onto its port, the exact sum
    with the groundhook, the end stop and Fd, guarded to Fd's range and rounded onto it. Returns Fd' (N)."""
    one = fpq[_ff.FP_EQ_ONE]
    d = raw[0] - raw[2]
    dd = raw[1] - raw[3]
    fdd = _q_fade(abs(d), fkq[c, _ff.FK_EQ_D_ON], fkq[c, _ff.FK_EQ_D_OFF], fkq[c, _ff.FK_EQ_KFD], _ff.FF_EQ_D_REM_B,
                  fq, one, qstat)
    fvv = _q_fade(abs(dd), fkq[c, _ff.FK_EQ_V_ON], fkq[c, _ff.FK_EQ_V_OFF], fkq[c, _ff.FK_EQ_KFV],
                  _ff.FF_EQ_V_REM_B, fq, one, qstat)
    fade = _qround(fdd * fvv, fq, _ff.FF_EQ_FADE, qstat)
    cancel = _qround(fkq[c, _ff.FK_EQ_K_REL] * d + fkq[c, _ff.FK_EQ_C_REL] * dd, fq, _ff.FF_EQ_CANCEL, qstat)
    eq = fade * cancel + fkq[c, _ff.FK_EQ_C_GND] * raw[3]
    x = max(abs(d) - fkq[c, _ff.FK_EQ_D_END], 0.0)  # the end stop (exact: integers on the um grid)
    stop = fkq[c, _ff.FK_EQ_K_END] * x  # exact in float64 (<= 39 significant bits)
    fs = fd + eq - stop if d > 0.0 else fd + eq + stop
    out = _qround(_qsat(fs, fpq[_ff.FP_EQ_FD_LIM], qstat, _ff.FSC_EQ_FD), fq, _ff.FF_FD, qstat)
    fint[c, _ff.FI_EQ_D] = d
    fint[c, _ff.FI_EQ_DD] = dd
    fint[c, _ff.FI_EQ_FADE_D] = _fv(fq, _ff.FF_EQ_FADE_D, fdd)
    fint[c, _ff.FI_EQ_FADE_V] = _fv(fq, _ff.FF_EQ_FADE_V, fvv)
    fint[c, _ff.FI_EQ_FADE] = _fv(fq, _ff.FF_EQ_FADE, fade)
    fint[c, _ff.FI_EQ_CANCEL] = _fv(fq, _ff.FF_EQ_CANCEL, cancel)
    fint[c, _ff.FI_EQ_ACC] = _fv(fq, _ff.FF_EQ_ACC, eq)
    fint[c, _ff.FI_EQ_FD] = _fv(fq, _ff.FF_FD, out)
    return out


@njit(cache=True)
def _step_force_quantised(sensors, in_lsb, in_max, qf, kq, pq, gauss, seed, state, internals, fq, fkq, fpq,
                          tw_int, tw_der, fstate, thist, tpos, raw, u_out, diag, fint, qstat):
    """The quantised float twin of fixed_force_step (values in SI; sensors (4, 7))."""
    p = tpos[0]
    for c in range(4):
        for j in range(_ff.N_FULL_IN):
            v = np.rint(sensors[c, j] / in_lsb[j])
            if v > in_max[j]:
                v = float(in_max[j])
            elif v < -in_max[j]:
                v = -float(in_max[j])
            raw[j] = v
        for j in range(5):
            internals[c, _ft.I_IN + j] = raw[j]
        fd = q_afsmc_outer(c, internals, qf, kq, pq, gauss, seed, state, qstat)
        if fpq[_ff.FP_EQ_ON] != 0.0:  # afsmc-eq: the equivalent control added to Fd
            fd = q_equivalent(c, fd, raw, fq, fkq, fpq, fint, qstat)
        u, e, xv_ref, u_trim, kff = q_inner(c, fd, raw, fq, fkq, fpq, seed, tw_int, tw_der, fstate, thist, p,
                                            fint, qstat)
        u_out[c] = u
        diag[c, FD_FD] = fd
        diag[c, FD_S] = internals[c, _ft.I_S] * qf[_ft.F_S, _Q_INV]
        diag[c, FD_PHI] = internals[c, _ft.I_PHI_B] * qf[_ft.F_PHI_B, _Q_INV]
        diag[c, FD_XI2] = internals[c, _ft.I_XI2] * qf[_ft.F_XI2, _Q_INV]
        diag[c, FD_E] = e
        diag[c, FD_U] = u
        diag[c, FD_XVREF] = xv_ref
        diag[c, FD_TRIM] = u_trim
        diag[c, FD_KFF] = kff
        diag[c, FD_SPARE] = 0.0
    tpos[0] = p + 1 if p + 1 < thist.shape[1] else 0


class QuantisedForceReference:
    """The quantised float twin of fixed.force_loop.FixedForceController (the AFSMC through the
    inner force loop): `step(sensors (4, 7))`, `diag`, `reset`, `internals` (outer law, (4,
    tables.N_INT)), `inner_internals` ((4, force_tables.N_FI)), raws as float64, and `qstat`
    (checked-point clamps in [0], saturation counts in the status layout of the integer model)."""

    def __init__(self, gains: GainSet | None = None, config: ControllerConfig | None = None, inner_config=None,
                 inner_gains=None, memory_len: int = 64, table=None):
        t = _ff.build_force_tables(gains, config, inner_config, inner_gains, memory_len, table)
        self.tables = t
        o = t.outer
        v = o.values()
        fv = t.values()
        self._outer = (o.qfmt(), v["kc"], v["pc"], v["gauss"], v["seed"])
        self._inner = (t.qfmt(), fv["fkc"], fv["fpc"], fv["tw_int"], fv["tw_der"])
        self._in_lsb = np.array(_ff.FULL_LSB, dtype=np.float64)
        self._in_max = np.array(_ff.FULL_RAW_MAX, dtype=np.float64)
        self._state = np.zeros((4, N_STATE))
        self._internals = np.zeros((4, _ft.N_INT))
        self._fstate = np.zeros((4, _ff.N_FS))
        self._thist = np.zeros((4, int(memory_len)))
        self._tpos = np.zeros(1, dtype=np.int64)
        self._raw = np.zeros(_ff.N_FULL_IN)
        self._u = np.zeros(4)
        self._diag = np.zeros((4, N_DIAG))
        self._fint = np.zeros((4, _ff.N_FI))
        self._qstat = np.zeros(_ff.N_FSTATUS)
        self._sensors = np.zeros((4, _ff.N_FULL_IN))

    def reset(self) -> None:
        for a in (self._state, self._internals, self._fstate, self._thist, self._tpos, self._u, self._diag,
                  self._fint, self._qstat):
            a[...] = 0

    def step(self, sensors) -> np.ndarray:
        s = np.asarray(sensors, dtype=np.float64)
        if s.shape != (4, _ff.N_FULL_IN):
            raise ConfigError(f"sensors must have shape (4, {_ff.N_FULL_IN}), got {s.shape}")
        if not np.isfinite(s).all():
            raise ConfigError("sensors must be finite")
        self._sensors[...] = s
        _step_force_quantised(self._sensors, self._in_lsb, self._in_max, *self._outer, self._state, self._internals,
                              *self._inner, self._fstate, self._thist, self._tpos, self._raw, self._u, self._diag,
                              self._fint, self._qstat)
        return self._u.copy()

    @property
    def diag(self) -> np.ndarray:
        return self._diag.copy()

    @property
    def internals(self) -> np.ndarray:
        return self._internals.copy()

    @property
    def inner_internals(self) -> np.ndarray:
        return self._fint.copy()

    @property
    def qstat(self) -> np.ndarray:
        return self._qstat.copy()
