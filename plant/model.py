"""The 22-state nonlinear full car with four hydraulic actuators (MODEL.md section 1).

State vector order (also in docs/model.md):

    x[0:3]   q   = (Zc heave m, alpha roll rad, phi pitch rad)
    x[3:7]   W1..W4 wheel displacement, m
    x[7:10]  q'  rates
    x[10:14] W1'..W4', m/s
    x[14:18] PL1..PL4 load pressure, Pa
    x[18:22] xv1..xv4 spool position, m

Exogenous inputs come as tables sampled every half plant sub-step, so RK4's stages read them
without interpolation: row k holds time k * dt_sub / 2 (road height and rate per wheel, body
torques Tx (roll) and Ty (pitch)). The valve command `u` (volts, per corner) is held over a
controller sample, as a DAC would hold it.

Travel limits (issue 14): bump stops past `bump_stop_jounce_m` / `bump_stop_rebound_m` and a tyre
that cannot pull (its total force, static load + dynamic term, is held at >= 0), both exactly
inactive inside the limits (docs/model.md, "Bump stops and tyre lift-off").

Kernels (`rhs`, `rk4_step`, `advance`, `sample_outputs`) are what the fused closed
loops call; the validated Python wrappers are in `plant.sim`. docs/model.md has the equations as
implemented and why the kernels are written the way they are ("Speed").
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .params import (
    P_A,
    P_AP,
    P_B,
    P_BETA,
    P_CS,
    P_CT,
    P_D,
    P_FRIC_V,
    P_HGAMMA,
    P_JX,
    P_JY,
    P_KC,
    P_KS,
    P_KT,
    P_LOAD,
    P_MS,
    P_MU,
    P_PSI,
    P_PSUP,
    P_RELIEF,
    P_RELIEF_BAND,
    P_SIGMA,
    P_STOP_C,
    P_STOP_JOUNCE,
    P_STOP_K,
    P_STOP_K3,
    P_STOP_REBOUND,
    P_TAU,
    P_THETA,
)

X_Q = 0
X_W = 3
X_QD = 7
X_WD = 10
X_PL = 14
X_XV = 18
N_X = 22

STATE_NAMES = (
    ["Zc", "roll", "pitch"]
    + [f"W{j + 1}" for j in range(4)]
    + ["Zc_dot", "roll_dot", "pitch_dot"]
    + [f"W{j + 1}_dot" for j in range(4)]
    + [f"PL{j + 1}" for j in range(4)]
    + [f"xv{j + 1}" for j in range(4)]
)

# Actuator modes (the kernels' `actuated` argument; False/True still mean none/hydraulic).
ACT_NONE = 0  # passive car: actuator removed, F = 0
ACT_HYDRAULIC = 1  # the valve-controlled cylinder of eq. 6-9 (u in V)
ACT_FORCE = 2  # ideal force actuator: F = u (N) exactly, PL and xv frozen (the outer-law bound)
ACT_BYPASS = 3  # failsafe: the bypass valve connects the chambers (u ignored, the valve closes)
#: How fast the load pressure bleeds through the open bypass valve, 1/s. 1e4 1/s at the 0.1 ms
#: sub-step (g h = 1) stays well inside RK4's stability bound; the bypass is laminar and wide, so
#: the strut carries only its seal friction while the passive spring and damper carry the car.
BYPASS_RATE_PER_S = 1.0e4

# Status codes returned by the kernels (0 = fine).
STATUS_OK = 0
STATUS_NONFINITE = 1
STATUS_BAD_MODE = 2  # advance_c got an actuator mode that is no ACT_* code

#: Rows of the scratch array `advance` needs: 4 RK4 slopes + 1 stage state.
N_WORK = 5
#: Values `sample_outputs` records per sample: [Zc'', roll'', pitch'', Z1..Z4, Z1''..Z4'', F1..F4].
N_SAMPLE_OUT = 15

# Compiler options of every kernel (docs/model.md, "Speed"):
# - error_model="numpy": under numba's default each float division carries a ZeroDivisionError
#   branch; those raise paths also defeat numba's reference-count pruning, so every call paid
#   atomic incref/decref on each array argument. That, not the arithmetic, made the old rhs slow.
#   Divisors here are validated parameters (> 0), never state.
# - no fastmath, not even "contract": fused multiply-adds would save 5-20 % of a sub-step, but
#   where LLVM forms them depends on what it inlines and merges where, and the recorded Z and F
#   must equal what corner_kinematics / actuator_force give elsewhere (hil's sensors) bit for bit.
#   Plain IEEE rounding makes the same formula give the same bits wherever it is compiled.
# Inlining: small scalar helpers are left to LLVM, which inlines them if each is small: a corner
# is two of them (`_strut`, `_actuator`) because one function holding both was too big for LLVM's
# inliner once the stops and lift-off were in it, and every actuated corner became a call (2.5x
# per sub-step, docs/performance.md). `_deriv` and `_rk4` take arrays, so they are inlined at
# numba level (a call would bring reference counts back). numba copies the callee's IR at every
# such site, and its compile time grows with the copies: keep those sites few (one `_deriv` per
# `_rk4`, whose stages are a loop; `_steps` is called per mode, not inlined). Inlining further up
# (into `advance`'s callers), or the old one-function corner with `inline="always"` (64 sites),
# made compiling take minutes.
# _nrt=False: no kernel here allocates, and with NRT on every call between them increfs and decrefs
# each array argument (atomic operations: x, the exo tables, p, work, per call, four calls deep per
# sample). Off: 0.02-0.1 us less a sample (bench.sample_split, docs/performance.md "Where a
# closed-loop sample goes"). numba's underscore option, as firmware_model/fixed/codegen.NJIT_STEP.
_OPTS = dict(cache=True, error_model="numpy", _nrt=False)

# sin(pi s / 2) on |s| < 1 as s + s Q(s^2), Q of degree 7: a relative-weight least-squares fit
# on Chebyshev nodes (script in docs/model.md). Max error 1.22 eps absolute, 1.7 eps relative,
# checked against an extended-precision sine in tests/test_model.py (writing s + s Q instead of
# s P keeps the rounding of the leading coefficient pi/2 out of the result). libm's sin was the
# largest single cost of an actuated step (16 calls per sub-step, on the critical path);
# Estrin's scheme keeps the polynomial's dependency chain short (four multiply-add levels).
_SIN_Q = (
    0.5707963267948964,  # pi/2 - 1
    -0.6459640975062191,
    0.07969262624561743,
    -0.004681754131056913,
    0.00016044116846060375,
    -3.5988091038025703e-06,
    5.688202388518766e-08,
    -6.446187126137334e-10,
)


@njit(**_OPTS)
def _sin_half_pi(s):
    c = _SIN_Q
    t = s * s
    t2 = t * t
    lo = (c[0] + c[1] * t) + (c[2] + c[3] * t) * t2
    hi = (c[4] + c[5] * t) + (c[6] + c[7] * t) * t2
    return s + (lo + hi * (t2 * t2)) * s


@njit(**_OPTS)
def _friction(dv, psi, inv_vf):
    """Eq. 10: psi sgn(dv) outside the smoothing band, psi sin(pi/2 dv/v_f) inside it."""
    s = dv * inv_vf
    if s >= 1.0:
        return psi
    if s <= -1.0:
        return -psi
    return psi * _sin_half_pi(s)


@njit(**_OPTS)
def corner_kinematics(x, p, j):
    """(Zj, Zj', Zj - Wj, Zj' - Wj', c_roll, c_pitch) of corner j, from Z = T q (MODEL.md)."""
    h = 0.5 * p[P_D]
    if j == 0:
        cr, cp = -h, p[P_A]
    elif j == 1:
        cr, cp = h, p[P_A]
    elif j == 2:
        cr, cp = h, -p[P_B]
    else:
        cr, cp = -h, -p[P_B]
    z = x[X_Q] + cr * x[X_Q + 1] + cp * x[X_Q + 2]
    zd = x[X_QD] + cr * x[X_QD + 1] + cp * x[X_QD + 2]
    return z, zd, z - x[X_W + j], zd - x[X_WD + j], cr, cp


@njit(**_OPTS)
def friction_force(dv, p):
    """Eq. 10: psi sgn(dv) for |dv| >= v_f, psi sin(pi dv / (2 v_f)) inside (v_f = 0.01 m/s)."""
    return _friction(dv, p[P_PSI], 1.0 / p[P_FRIC_V])


@njit(**_OPTS)
def actuator_force(x, p, j, dv):
    """F = Ap PL - Ffr (eq. 6, 7)."""
    return p[P_AP] * x[X_PL + j] - friction_force(dv, p)


@njit(**_OPTS)
def relief_flow(pl, psup, g, band, inv_2band):
    """Pressure-limiting term of PL' (Pa/s, to subtract): 0 while |PL| <= Psup, then
    g sgn(PL) H(|PL| - Psup) with H a C1 hinge (s^2 / (2 band) on [0, band], s - band/2 above).

    Models the cross-port relief valves at supply pressure; with the ideal four-way valve's
    chambers at (Psup +- PL) / 2 the same bound is the low chamber reaching tank pressure
    (cavitation), so one term covers both (docs/model.md, "Bounded actuator").
    """
    s = abs(pl) - psup
    if s <= 0.0:
        return 0.0
    hinge = s * s * inv_2band if s < band else s - 0.5 * band
    return math.copysign(g * hinge, pl)


@njit(**_OPTS)
def stop_force(dl, dv, stop):
    """Bump/rebound stop force of one corner, N, the sign of the spring's Fk (adds to Fk + Fc).

    stop = (jounce, rebound, k, k3, c) = constants(p)[6]. Penetration e past the contact travel
    (dl > rebound or dl < -jounce): k e + k3 e^3 + c e e', never negative (an elastomer pushes,
    it does not pull when it is left faster than it springs back). The damping share grows with
    e (Hunt-Crossley form), so the force starts from 0 at contact: no jump. The caller branches on
    contact, so below the limits nothing is added and the sums are bit-identical to a car without
    stops (docs/model.md, "Bump stops and tyre lift-off").
    """
    jounce, rebound, k, k3, c = stop
    if dl > rebound:
        e = dl - rebound
        f = e * (k + k3 * e * e + c * dv)
        return f if f > 0.0 else 0.0
    e = -jounce - dl
    f = e * (k + k3 * e * e - c * dv)
    return -f if f > 0.0 else 0.0


@njit(**_OPTS)
def constants(p):
    """Everything the rhs reads from p, as nested tuples of scalars, reciprocals precomputed.

    Built once per `advance` call. Read inside the step loop instead, p would be reloaded after
    every store to x or work (numba cannot prove the arrays do not alias) and the divisions by
    the masses, inertias and tau could not leave the loop.
    """
    body = (0.5 * p[P_D], p[P_A], p[P_B], p[P_THETA], 1.0 / p[P_MS], 1.0 / p[P_JX], 1.0 / p[P_JY])
    hyd = (
        p[P_PSI],
        1.0 / p[P_FRIC_V],
        p[P_AP],
        p[P_PSUP],
        p[P_SIGMA] * p[P_AP],
        p[P_BETA],
        p[P_HGAMMA],
        p[P_KC],
        1.0 / p[P_TAU],
        p[P_RELIEF],
        p[P_RELIEF_BAND],
        0.5 / p[P_RELIEF_BAND],
    )
    # the tyre's limit is -load: its total force (static load + dynamic term) cannot pull
    c1 = (p[P_KS], p[P_CS], p[P_KT], p[P_CT], 1.0 / p[P_MU], -p[P_LOAD])
    c2 = (p[P_KS + 1], p[P_CS + 1], p[P_KT + 1], p[P_CT + 1], 1.0 / p[P_MU + 1], -p[P_LOAD + 1])
    c3 = (p[P_KS + 2], p[P_CS + 2], p[P_KT + 2], p[P_CT + 2], 1.0 / p[P_MU + 2], -p[P_LOAD + 2])
    c4 = (p[P_KS + 3], p[P_CS + 3], p[P_KT + 3], p[P_CT + 3], 1.0 / p[P_MU + 3], -p[P_LOAD + 3])
    stop = (p[P_STOP_JOUNCE], p[P_STOP_REBOUND], p[P_STOP_K], p[P_STOP_K3], p[P_STOP_C])
    return body, hyd, c1, c2, c3, c4, stop


@njit(**_OPTS)
def _strut(dl, dv, w, wd, r, rd, cc, theta, stop):
    """The passive part of one corner: (spring + damper + stop force, tyre force), N.

    cc = (Ks, Cs, Kt, Ct, 1/mu, -static tyre load) of the corner, stop = constants(p)[6].
    """
    ks, cs, kt, ct, inv_mu, neg_load = cc
    # dv |dv| == dv^2 sgn(dv) exactly, without a branch
    f_pass = ks * dl + theta * ks * dl * dl * dl + cs * dv + theta * cs * dv * abs(dv)
    if dl > stop[1] or dl < -stop[0]:
        # only in contact: f_pass is left untouched (bit for bit) inside the travel
        f_pass = f_pass + stop_force(dl, dv, stop)
    tyre = -kt * (w - r) - ct * (wd - rd)
    # Lift-off: the total tyre force, static load + tyre, cannot be tensile. Clamping the sum at 0
    # (tyre at -load) is continuous in the state, damping share included: at separation the force
    # reaches 0 and stays there, nothing pulls the wheel down; in the air the wheel falls at
    # load / mu (gravity plus the spring's static preload). In contact tyre is untouched.
    if tyre < neg_load:
        tyre = neg_load
    return f_pass, tyre


@njit(**_OPTS)
def _actuator(dv, pl, xv, uj, hyd, actuated):
    """The actuator of one corner: (force on the body, PL', xv'); hyd = constants(p)[1].

    `actuated`: an ACT_* mode (False/True = ACT_NONE/ACT_HYDRAULIC); ACT_FORCE applies uj in N.
    """
    if actuated == ACT_FORCE:
        return uj, 0.0, 0.0
    if actuated == ACT_BYPASS:
        # The failsafe (issue 14): with the chambers connected the piston flow passes through the
        # bypass, PL decays, and the actuator adds only Ap PL (-> 0) and its seal friction. The
        # spool returns to centre with its own lag (the valve is switched off).
        psi, inv_vf, ap, psup, sigma_ap, beta, gamma, kc, inv_tau, g_rel, band, inv_2band = hyd
        return ap * pl - _friction(dv, psi, inv_vf), -BYPASS_RATE_PER_S * pl, -xv * inv_tau
    if actuated:
        psi, inv_vf, ap, psup, sigma_ap, beta, gamma, kc, inv_tau, g_rel, band, inv_2band = hyd
        f_act = ap * pl - _friction(dv, psi, inv_vf)
        # sgn(xv) PL; at xv = 0 the flow term is 0 whatever the sign, so copysign's +1 is harmless
        radicand = psup - math.copysign(1.0, xv) * pl
        if radicand < 0.0:
            radicand = 0.0  # past supply pressure no flow enters (MODEL.md)
        pl_dot = -sigma_ap * dv - beta * pl + gamma * xv * math.sqrt(radicand)
        # exactly 0.0 inside the bound: x - 0.0 == x, so runs that never reach Psup are unchanged
        pl_dot = pl_dot - relief_flow(pl, psup, g_rel, band, inv_2band)
        return f_act, pl_dot, (kc * uj - xv) * inv_tau
    return 0.0, 0.0, 0.0


@njit(inline="always", **_OPTS)
def _deriv(x, uv, r, rd, tq, c, actuated, dx):
    """dx = f(x) with command uv, exogenous row (r, rd, tq) and constants c, all tuples.

    x is read into scalars first and dx written once at the end, so no store forces a reload.
    """
    body, hyd, c1, c2, c3, c4, stop = c
    h, a, b, theta, inv_ms, inv_jx, inv_jy = body
    zc = x[X_Q]
    roll = x[X_Q + 1]
    pitch = x[X_Q + 2]
    zcd = x[X_QD]
    rolld = x[X_QD + 1]
    pitchd = x[X_QD + 2]
    wd1, wd2, wd3, wd4 = x[X_WD], x[X_WD + 1], x[X_WD + 2], x[X_WD + 3]
    # Z = T q with T's rows (1, -h, a), (1, h, a), (1, h, -b), (1, -h, -b)
    z1 = zc - h * roll + a * pitch
    z2 = zc + h * roll + a * pitch
    z3 = zc + h * roll - b * pitch
    z4 = zc - h * roll - b * pitch
    # Each corner is two calls, the passive strut and the actuator, both inlined by LLVM (see
    # _OPTS); the force on the body and the wheel's acceleration are combined here.
    dv1 = zcd - h * rolld + a * pitchd - wd1
    dv2 = zcd + h * rolld + a * pitchd - wd2
    dv3 = zcd + h * rolld - b * pitchd - wd3
    dv4 = zcd - h * rolld - b * pitchd - wd4
    fp1, ty1 = _strut(z1 - x[X_W], dv1, x[X_W], wd1, r[0], rd[0], c1, theta, stop)
    fp2, ty2 = _strut(z2 - x[X_W + 1], dv2, x[X_W + 1], wd2, r[1], rd[1], c2, theta, stop)
    fp3, ty3 = _strut(z3 - x[X_W + 2], dv3, x[X_W + 2], wd3, r[2], rd[2], c3, theta, stop)
    fp4, ty4 = _strut(z4 - x[X_W + 3], dv4, x[X_W + 3], wd4, r[3], rd[3], c4, theta, stop)
    fa1, pld1, xvd1 = _actuator(dv1, x[X_PL], x[X_XV], uv[0], hyd, actuated)
    fa2, pld2, xvd2 = _actuator(dv2, x[X_PL + 1], x[X_XV + 1], uv[1], hyd, actuated)
    fa3, pld3, xvd3 = _actuator(dv3, x[X_PL + 2], x[X_XV + 2], uv[2], hyd, actuated)
    fa4, pld4, xvd4 = _actuator(dv4, x[X_PL + 3], x[X_XV + 3], uv[3], hyd, actuated)
    f1 = fa1 - fp1
    f2 = fa2 - fp2
    f3 = fa3 - fp3
    f4 = fa4 - fp4
    wdd1 = (ty1 - f1) * c1[4]
    wdd2 = (ty2 - f2) * c2[4]
    wdd3 = (ty3 - f3) * c3[4]
    wdd4 = (ty4 - f4) * c4[4]
    # q'' = diag(Ms, Jx, Jy)^-1 (T^T f + [0, Tx, Ty])
    zcdd = (f1 + f2 + f3 + f4) * inv_ms
    # left-right differences first: a symmetric car on a symmetric road gets exactly zero roll
    rolldd = (h * ((f2 - f1) + (f3 - f4)) + tq[0]) * inv_jx
    pitchdd = (a * (f1 + f2) - b * (f3 + f4) + tq[1]) * inv_jy

    dx[X_Q] = zcd
    dx[X_Q + 1] = rolld
    dx[X_Q + 2] = pitchd
    dx[X_W] = wd1
    dx[X_W + 1] = wd2
    dx[X_W + 2] = wd3
    dx[X_W + 3] = wd4
    dx[X_QD] = zcdd
    dx[X_QD + 1] = rolldd
    dx[X_QD + 2] = pitchdd
    dx[X_WD] = wdd1
    dx[X_WD + 1] = wdd2
    dx[X_WD + 2] = wdd3
    dx[X_WD + 3] = wdd4
    dx[X_PL] = pld1
    dx[X_PL + 1] = pld2
    dx[X_PL + 2] = pld3
    dx[X_PL + 3] = pld4
    dx[X_XV] = xvd1
    dx[X_XV + 1] = xvd2
    dx[X_XV + 2] = xvd3
    dx[X_XV + 3] = xvd4


@njit(**_OPTS)
def exo_row(road_tab, rate_tab, torque_tab, k):
    """Exogenous row k as tuples (road, road rate, torque): no array views, no refcounts."""
    return (
        (road_tab[k, 0], road_tab[k, 1], road_tab[k, 2], road_tab[k, 3]),
        (rate_tab[k, 0], rate_tab[k, 1], rate_tab[k, 2], rate_tab[k, 3]),
        (torque_tab[k, 0], torque_tab[k, 1]),
    )


@njit(**_OPTS)
def rhs(x, u, road, road_rate, torque, p, actuated, dx):
    """dx = f(x, u, road, torque) for one exogenous row. `actuated` False: actuator removed (F = 0)."""
    _deriv(
        x,
        (u[0], u[1], u[2], u[3]),
        (road[0], road[1], road[2], road[3]),
        (road_rate[0], road_rate[1], road_rate[2], road_rate[3]),
        (torque[0], torque[1]),
        constants(p),
        actuated,
        dx,
    )


@njit(inline="always", **_OPTS)
def _rk4(x, uv, road_tab, rate_tab, torque_tab, k, c, actuated, h, work, stride=1):
    """One RK4 step of length h from exo row k (time of x) to row k + 2 stride (time + h), in
    place; the exo rows are h / (2 stride) apart (stride 2: a paired step over two sub-steps)."""
    hh = 0.5 * h
    xs = work[4]
    # The four stages as one loop over one copy of the rhs (numba copies an inlined body at every
    # call site; four unrolled stages made four copies per actuator mode). Stage s reads exo row
    # k + (s + 1) // 2 (k, k + 1, k + 1, k + 2) and state x, xs, xs, xs; it leaves
    # xs = x + (h/2, h/2, h)[s] k_s for the next stage.
    for s in range(4):
        r, rd, tq = exo_row(road_tab, rate_tab, torque_tab, k + stride * ((s + 1) // 2))
        ks = work[s]
        _deriv(x if s == 0 else xs, uv, r, rd, tq, c, actuated, ks)
        if s < 3:
            hs = h if s == 2 else hh
            for i in range(N_X):
                xs[i] = x[i] + hs * ks[i]
    k1 = work[0]
    k2 = work[1]
    k3 = work[2]
    k4 = work[3]
    h6 = h / 6.0
    finite = True
    for i in range(N_X):
        x[i] += h6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        finite &= math.isfinite(x[i])
    return STATUS_OK if finite else STATUS_NONFINITE


@njit(**_OPTS)
def rk4_step(x, u, road_tab, rate_tab, torque_tab, k, p, actuated, h, work):
    """One RK4 step of length h from exo row k (time of x) to row k + 2 (time + h), in place."""
    uv = (u[0], u[1], u[2], u[3])
    return _rk4(x, uv, road_tab, rate_tab, torque_tab, k, constants(p), actuated, h, work)


#: Paired sub-steps (issue 15): where the next two sub-steps of a sample are smooth, one RK4 step
#: of twice the length replaces them (half the rhs evaluations); elsewhere the two sub-steps are
#: taken as before. "Smooth" is decided at the pair's start from the state and a slope (the
#: previous step's last stage, `_steps`), by what costs RK4 its order or its accuracy at 2 h
#: (docs/model.md, "Paired sub-steps"):
#: - a spool zero crossing: the flow term gamma xv sqrt(Psup - sgn(xv) PL) has a kink there. With
#:   u held xv follows Kc u + (xv0 - Kc u) e^(-t / tau), monotone, so a crossing within 2 h is a
#:   sign change between xv0 and its closed-form value at 2 h;
#: - the load pressure near supply (the radicand's square root, the relief band at g = 1e4 1/s):
#:   |PL| or its linear extrapolation over 2 h at or above PAIR_PL_FRACTION Psup;
#: - the flow term's own rate, gamma |xv| / (2 sqrt(radicand)), times 2 h above PAIR_Z_MAX;
#: - a bump stop within reach or a tyre near lift-off (the force is C0 there): the travel's or
#:   the tyre force's linear extrapolation over 2 h within the margins below;
#: - the bypass mode (PL decays at 1e4 1/s, g 2 h = 2: stable but not accurate): never paired.
PAIR_PL_FRACTION = 0.95
#: the largest |lambda| 2 h of the flow term's rate on a paired step (RK4's error on that mode
#: per step ~ z^5 / 120: 2.6e-4 of its amplitude at 0.5; a 10 V valve at PL = 0 made z = 0.24
#: on the 0.1 ms sub-step)
PAIR_Z_MAX = 0.5
#: m: the travel's margin to a stop's contact point (its extrapolation error over 0.2 ms at
#: 100 m/s^2 of relative acceleration is 2e-6 m)
PAIR_STOP_MARGIN_M = 1e-3
#: of the static load: the tyre force's margin to lift-off
PAIR_TYRE_MARGIN = 0.05


@njit(**_OPTS)
def _corner_smooth(dl, dv, w, wd, wdd, r0, rd0, r2, rd2, pl, pld, xv0, xinf, cc, stop, psup, gamma, h2, e2, hydraulic):
    """One corner's part of `pair_is_smooth`, on scalars (LLVM inlines it: no arrays, no
    reference counts)."""
    dl2 = dl + h2 * dv
    hi = stop[1] - PAIR_STOP_MARGIN_M
    lo = PAIR_STOP_MARGIN_M - stop[0]
    if dl > hi or dl2 > hi or dl < lo or dl2 < lo:
        return False
    kt, ct, neg_load = cc[2], cc[3], cc[5]
    floor = neg_load * (1.0 - PAIR_TYRE_MARGIN)  # neg_load < 0: a margin above -load
    if -kt * (w - r0) - ct * (wd - rd0) < floor:
        return False
    if -kt * (w + h2 * wd - r2) - ct * (wd + h2 * wdd - rd2) < floor:
        return False
    if hydraulic:
        pl2 = pl + h2 * pld
        lim = PAIR_PL_FRACTION * psup
        if abs(pl) >= lim or abs(pl2) >= lim:
            return False
        xv2 = xinf + (xv0 - xinf) * e2
        if (xv0 > 0.0 and xv2 <= 0.0) or (xv0 < 0.0 and xv2 >= 0.0) or (xv0 == 0.0 and xv2 != 0.0):
            return False
        # the flow term's own rate, d(PL')/dPL = -gamma |xv| / (2 sqrt(Psup - sgn(xv) PL)), times
        # 2 h at most PAIR_Z_MAX, in squares (no sqrt): (gamma |xv| 2h)^2 <= (2 Z)^2 radicand
        sv = 1.0 if xv0 > 0.0 else -1.0
        rad = min(psup - sv * pl, psup - sv * pl2)
        g = gamma * max(abs(xv0), abs(xv2)) * h2
        if g * g > (4.0 * PAIR_Z_MAX * PAIR_Z_MAX) * rad:
            return False
    return True


@njit(inline="always", **_OPTS)
def pair_is_smooth(x, dx, uv, road_tab, rate_tab, k_end, c, actuated, h2, e2):
    """Whether the two sub-steps from x (slope dx) to exo row k_end may be one RK4 step of h2."""
    body, hyd, c1, c2, c3, c4, stop = c
    h, a, b = body[0], body[1], body[2]
    psup, gamma, kc = hyd[3], hyd[6], hyd[7]
    hyd_on = actuated == ACT_HYDRAULIC
    k0 = k_end - 4
    zc, roll, pitch = x[X_Q], x[X_Q + 1], x[X_Q + 2]
    zcd, rolld, pitchd = x[X_QD], x[X_QD + 1], x[X_QD + 2]
    za = zc + a * pitch
    zb = zc - b * pitch
    va = zcd + a * pitchd
    vb = zcd - b * pitchd
    return (
        _corner_smooth(za - h * roll - x[X_W], va - h * rolld - x[X_WD], x[X_W], x[X_WD], dx[X_WD],
                       road_tab[k0, 0], rate_tab[k0, 0], road_tab[k_end, 0], rate_tab[k_end, 0],
                       x[X_PL], dx[X_PL], x[X_XV], kc * uv[0], c1, stop, psup, gamma, h2, e2, hyd_on)
        and _corner_smooth(za + h * roll - x[X_W + 1], va + h * rolld - x[X_WD + 1], x[X_W + 1], x[X_WD + 1],
                           dx[X_WD + 1], road_tab[k0, 1], rate_tab[k0, 1], road_tab[k_end, 1], rate_tab[k_end, 1],
                           x[X_PL + 1], dx[X_PL + 1], x[X_XV + 1], kc * uv[1], c2, stop, psup, gamma, h2, e2, hyd_on)
        and _corner_smooth(zb + h * roll - x[X_W + 2], vb + h * rolld - x[X_WD + 2], x[X_W + 2], x[X_WD + 2],
                           dx[X_WD + 2], road_tab[k0, 2], rate_tab[k0, 2], road_tab[k_end, 2], rate_tab[k_end, 2],
                           x[X_PL + 2], dx[X_PL + 2], x[X_XV + 2], kc * uv[2], c3, stop, psup, gamma, h2, e2, hyd_on)
        and _corner_smooth(zb - h * roll - x[X_W + 3], vb - h * rolld - x[X_WD + 3], x[X_W + 3], x[X_WD + 3],
                           dx[X_WD + 3], road_tab[k0, 3], rate_tab[k0, 3], road_tab[k_end, 3], rate_tab[k_end, 3],
                           x[X_PL + 3], dx[X_PL + 3], x[X_XV + 3], kc * uv[3], c4, stop, psup, gamma, h2, e2, hyd_on)
    )


@njit(**_OPTS)
def _steps(x, uv, road_tab, rate_tab, torque_tab, k0, n_sub, c, actuated, h_sub, work):
    """n_sub RK4 sub-steps of h_sub, paired into steps of 2 h_sub where smooth (above); stops at
    the first step that leaves a non-finite state.

    The pair's slope is the last stage's (work[3], f at the previous step's end point up to
    O(h)): the decision is a prediction with margins, so it needs no rhs of its own, and the
    two paths are two copies of the rhs (one `_rk4` each), each with its step a constant.
    """
    pairs = actuated != ACT_BYPASS
    h2 = 2.0 * h_sub
    e2 = math.exp(-h2 * c[1][8])  # the spool's decay over 2 h (c[1][8] = 1 / tau)
    j = 0
    while j < n_sub:
        k = k0 + 2 * j
        if pairs and j + 1 < n_sub and pair_is_smooth(x, work[3], uv, road_tab, rate_tab, k + 4, c, actuated, h2, e2):
            status = _rk4(x, uv, road_tab, rate_tab, torque_tab, k, c, actuated, h2, work, 2)
            j += 2
        else:
            status = _rk4(x, uv, road_tab, rate_tab, torque_tab, k, c, actuated, h_sub, work, 1)
            j += 1
        if status != STATUS_OK:
            return status
    return STATUS_OK


@njit(**_OPTS)
def advance_c(x, uv, road_tab, rate_tab, torque_tab, k0, n_sub, c, actuated, h_sub, work):
    """`advance` with the command and constants as tuples (what plant.sim's loop calls).

    One compiled copy of the sub-step loop per actuator mode, each with the mode a constant: the
    global ACT_* reaches `_steps` as a literal type, so numba compiles a `_steps` (and an
    `_actuator`) per mode with the other modes' branches gone. LLVM can hoist a bool test out of
    the loop (the old True/False flag cost nothing), but not the three-way ACT_* comparisons inside
    each corner, which made every sub-step 2.1-2.8x slower (337 -> 713 ns actuated, 231 -> 649 ns
    passive, measured). A bool stays accepted. `_steps` is called, not inlined: one call per
    sample, and four inlined copies made this function's compile ~1.5x longer (measured).
    """
    if actuated == ACT_HYDRAULIC:
        return _steps(x, uv, road_tab, rate_tab, torque_tab, k0, n_sub, c, ACT_HYDRAULIC, h_sub, work)
    if actuated == ACT_NONE:
        return _steps(x, uv, road_tab, rate_tab, torque_tab, k0, n_sub, c, ACT_NONE, h_sub, work)
    if actuated == ACT_FORCE:
        return _steps(x, uv, road_tab, rate_tab, torque_tab, k0, n_sub, c, ACT_FORCE, h_sub, work)
    if actuated == ACT_BYPASS:
        return _steps(x, uv, road_tab, rate_tab, torque_tab, k0, n_sub, c, ACT_BYPASS, h_sub, work)
    return STATUS_BAD_MODE  # not an ACT_* code: nothing is integrated (callers validate the mode first)


@njit(**_OPTS)
def advance(x, u, road_tab, rate_tab, torque_tab, k0, n_sub, p, actuated, h_sub, work):
    """n_sub RK4 sub-steps with u held, starting at exo row k0. Returns a status code.

    A non-finite state stops the loop at the sub-step that produced it (x keeps that value).
    """
    uv = (u[0], u[1], u[2], u[3])
    return advance_c(x, uv, road_tab, rate_tab, torque_tab, k0, n_sub, constants(p), actuated, h_sub, work)


@njit(**_OPTS)
def outputs_c(x, uv, r, rd, tq, c, actuated, p, dx):
    """The N_SAMPLE_OUT recorded values as a tuple; dx receives f(x).

    Z and F come from corner_kinematics / actuator_force, as the sensors do (closedloop.loop).
    """
    _deriv(x, uv, r, rd, tq, c, actuated, dx)
    zcdd = dx[X_QD]
    rolldd = dx[X_QD + 1]
    pitchdd = dx[X_QD + 2]
    z1, _, _, dv1, cr1, cp1 = corner_kinematics(x, p, 0)
    z2, _, _, dv2, cr2, cp2 = corner_kinematics(x, p, 1)
    z3, _, _, dv3, cr3, cp3 = corner_kinematics(x, p, 2)
    z4, _, _, dv4, cr4, cp4 = corner_kinematics(x, p, 3)
    if actuated == ACT_FORCE:
        fa = uv
    elif actuated:
        fa = (actuator_force(x, p, 0, dv1), actuator_force(x, p, 1, dv2),
              actuator_force(x, p, 2, dv3), actuator_force(x, p, 3, dv4))  # fmt: skip
    else:
        fa = (0.0, 0.0, 0.0, 0.0)
    return (
        zcdd, rolldd, pitchdd, z1, z2, z3, z4,
        zcdd + cr1 * rolldd + cp1 * pitchdd,
        zcdd + cr2 * rolldd + cp2 * pitchdd,
        zcdd + cr3 * rolldd + cp3 * pitchdd,
        zcdd + cr4 * rolldd + cp4 * pitchdd,
        fa[0], fa[1], fa[2], fa[3],
    )  # fmt: skip


@njit(**_OPTS)
def sample_outputs(x, u, road, road_rate, torque, p, actuated, dx, out_row):
    """What a sample records besides x, into out_row (N_SAMPLE_OUT values).

    Layout: [Zc'', roll'', pitch'', Z1..Z4, Z1''..Z4'', F1..F4]; dx receives f(x).
    """
    y = outputs_c(
        x,
        (u[0], u[1], u[2], u[3]),
        (road[0], road[1], road[2], road[3]),
        (road_rate[0], road_rate[1], road_rate[2], road_rate[3]),
        (torque[0], torque[1]),
        constants(p),
        actuated,
        p,
        dx,
    )
    for i in range(N_SAMPLE_OUT):
        out_row[i] = y[i]


def new_work() -> np.ndarray:
    return np.zeros((N_WORK, N_X), dtype=np.float64)
