"""The quantised float twin of the fixed-point firmware: an independent bit-true model.

At every quantisation point of the format table it rounds half up onto the format's grid and
clamps (saturating points) exactly as controller.fixed_step does. Values are held in their real
units; every one fits 53 bits (formats.check_float64_exact), so each product, sum, floor and
power-of-two scaling below is exact and the result equals the integer firmware bit for bit
(tests/test_quantised_reference.py compares them on 84 internal signals). It is written from the
float reference's stage order (firmware_model/reference.py), not from the integer code, so the two
are independent twins.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from afsmc_common import ConfigError
from firmware_model.config import ControllerConfig
from firmware_model.fixed import tables as _ft
from firmware_model.gains import GainSet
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
    L = math.frexp(a)[1]
    m = np.floor(math.ldexp(a, 31 - L))
    s = math.frexp(float(seed.size))[1] - 1
    y = seed[int(np.floor(math.ldexp(m, s - 30))) - (1 << s)]
    for _ in range(iterations):
        e = 2147483648.0 - _mulshift(m, y, 1073741823.0, 31)
        y = _mulshift(y, e, 536870912.0, 30)
    # 1/x = y 2^-(30 + L - x.frac)
    v = math.ldexp(y, -(30 + L - (math.frexp(qf[_ft.F_MU_SUM, _Q_SCALE])[1] - 1)))
    return _qround(v, qf, _ft.F_RECIP, qstat)


@njit(cache=True)
def _step_quantised(sensors, in_lsb, in_max, qf, kq, pq, gauss, seed, w_int, w_der, state, hist, pos,
                    u_out, diag, internals, qstat):
    """The quantised float reference of the four corners (the fixed model's twin, values in SI)."""
    p = pos[0]
    n_mem = hist.shape[1]
    shift = int(pq[_ft.P_SHIFT])
    iters = int(pq[_ft.P_ITER])
    for c in range(4):
        for j in range(5):
            v = np.rint(sensors[c, j] / in_lsb[j])
            if v > in_max[j]:
                v = float(in_max[j])
            elif v < -in_max[j]:
                v = -float(in_max[j])
            internals[c, _ft.I_IN + j] = v  # raw, frac 0
        z = internals[c, 0]
        zd = internals[c, 1]
        f_in = internals[c, 4]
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
        diag[c, D_S] = s
        diag[c, D_PHI] = phib
        diag[c, D_XI2] = xi2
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
