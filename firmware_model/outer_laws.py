"""Baseline outer laws: sensor frame -> desired actuator force per corner (issue 12).

Each law reads only the sensor frame ([Zj, Zj', Wj, Wj', Fj] per corner, reference.S_*) and
its own parameter vector (constants the firmware is built with: geometry, a model of the car
for the LQR), and writes fd_n (4,) in newtons, clipped to +-f_max. The force is then
realised by an inner loop (`inner_loop(fd_n, ...) -> u_v`, another module) or, for the bound,
applied exactly by the plant's ideal force actuator (hil/force_loop.py).

- `skyhook_groundhook`: modal skyhook (heave, roll, pitch rates of the body, reconstructed from
  the four corner rates by least squares and optionally high-passed at f_hp, damped to inertial
  space with c_heave, c_roll, c_pitch; the modal force distributed to the corners by the
  minimum-norm solution) + relative damping term c_rel (Zj' - Wj') (c_rel > 0 cancels part of
  the passive damper, which is what transmits the road to the body above the body modes) +
  groundhook c_ground Wj' (damps wheel hop, needed once the passive damping is cancelled).
  Parameters: `skyhook_params`.
- `lqr_force`: u = -K x_hat with x_hat = [travel d (4), tyre deflection e (4), body rates
  q' (3), wheel rates W' (4), comfort-filter states xf (8)] from the sensors: d = Z - W,
  q' = pinv(T) Z', e estimated from the wheel's equation of motion kt e = ks d + cs (Z' - W')
  - F - mu W'' (W'' by a first difference of W' over one sample, optionally low-passed), xf the
  states of the Wk / We filters (without their band limits) driven by the body accelerations
  (first differences of q'). K, the filters and the model constants come from a gain file
  written by the LQR design (design/lqr_design.py, python-control's `control.lqr`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from numba import njit

from afsmc_common import ConfigError
from .reference import S_F, S_W, S_WD, S_Z, S_ZD, clamp  # the one saturating clamp

LAW_SKYHOOK = 1
LAW_LQR = 2

# Equivalent-control vector of the AFSMC with a nominal suspension model (afsmc-eq): corner c's
# fields at c * N_EQ_CORNER + EQ_* (gains.EquivalentGains, the gain file's "equivalent" block).
EQ_K_REL = 0  # N/m on Zj - Wj (> 0 cancels part of the passive spring)
EQ_C_REL = 1  # N s/m on Zj' - Wj' (> 0 cancels part of the passive damper)
EQ_C_GND = 2  # N s/m on Wj' (groundhook: the force on the wheel is -fd)
EQ_D_ON = 3  # travel |Zj - Wj| up to which the cancellation acts in full, m
EQ_D_OFF = 4  # travel from which it is off (linear fade between), m
EQ_V_ON = 5  # relative speed |Zj' - Wj'| up to which the cancellation acts in full, m/s
EQ_V_OFF = 6  # relative speed from which it is off (linear fade between), m/s
EQ_D_END = 7  # travel |Zj - Wj| beyond which the soft end stop pushes back, m
EQ_K_END = 8  # the end stop's rate, N/m on |Zj - Wj| - d_end (0: no stop)
N_EQ_CORNER = 9
N_EQ = 4 * N_EQ_CORNER
LAW_NAMES = {"skyhook": LAW_SKYHOOK, "lqr": LAW_LQR}

# Skyhook parameter vector.
SK_M = 0  # 16: modal skyhook matrix (4 x 4, row-major), N s/m: fd = -M HP(Z')
SK_C_REL = 16  # N s/m on Zj' - Wj'
SK_C_GROUND = 17  # N s/m on Wj'
SK_F_MAX = 18  # N
SK_HP_ALPHA = 19  # first-order high pass on Z' before the skyhook: 1 / (1 + 2 pi f_hp h); 1 = off
N_SK = 20
# Skyhook state (the law state array is shared, see N_LAW_STATE).
SKS_ZD = 0  # 4: last sample's Z'
SKS_HP = 4  # 4: high-passed Z'
SKS_PRIMED = 8

# LQR parameter vector. x_hat = [d (4), e (4), q' (3), W' (4), xf (N_LQR_F)] where xf are the
# states of the comfort weighting filters the design weighted the body accelerations with (zero
# columns of K when it did not), driven by the body accelerations estimated by differencing q'.
N_LQR_F = 8
N_LQR_X = 15 + N_LQR_F
LQ_K = 0  # 4 x N_LQR_X, row-major
LQ_PINV = LQ_K + 4 * N_LQR_X  # 3 x 4: q' = pinv(T) Z'
LQ_KS = LQ_PINV + 12  # 4 corners: the controller's model of spring, damper, unsprung mass, tyre
LQ_CS = LQ_KS + 4
LQ_MU = LQ_CS + 4
LQ_KT = LQ_MU + 4
LQ_F_MAX = LQ_KT + 4
LQ_INV_H = LQ_F_MAX + 1  # 1 / sample period, 1/s
LQ_E_ALPHA = LQ_INV_H + 1  # first-order low pass on the tyre-deflection estimate: 1 - exp(-2 pi f h); 1 = off
LQ_FA = LQ_E_ALPHA + 1  # N_LQR_F x N_LQR_F: discrete filter state matrix (zero-order hold at h)
LQ_FB = LQ_FA + N_LQR_F * N_LQR_F  # N_LQR_F x 3: its input matrix (heave'', roll'', pitch'')
N_LQ = LQ_FB + 3 * N_LQR_F
# LQR state.
LQS_WD = 0  # 4: last sample's W'
LQS_QD = 4  # 3: last sample's q'
LQS_E = 7  # 4: low-passed tyre deflection
LQS_XF = 11  # N_LQR_F: weighting filter states
LQS_PRIMED = LQS_XF + N_LQR_F
N_LQS = LQS_PRIMED + 1
N_LAW_STATE = max(N_LQS, SKS_PRIMED + 1)


def corner_transform(half_track_m: float, cg_to_front_m: float, cg_to_rear_m: float) -> np.ndarray:
    """T (4, 3): corner heights Z = T (Zc, roll, pitch), corner order FL, FR, RR, RL (docs/model.md)."""
    h, a, b = half_track_m, cg_to_front_m, cg_to_rear_m
    return np.array([[1.0, -h, a], [1.0, h, a], [1.0, h, -b], [1.0, -h, -b]])


def _positive(name, v, allow_zero=True):
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) and (v >= 0.0 if allow_zero else v > 0.0)
    if not ok:
        raise ConfigError(f"outer-law parameter '{name}' = {v!r} must be a finite number {'>= 0' if allow_zero else '> 0'}")
    return float(v)


def skyhook_params(
    *,
    c_heave_ns_per_m: float,
    c_roll_nms_per_rad: float,
    c_pitch_nms_per_rad: float,
    c_rel_ns_per_m: float = 0.0,
    c_ground_ns_per_m: float = 0.0,
    f_hp_hz: float = 0.0,
    f_max_n: float = 3464.7,
    half_track_m: float = 0.755,
    cg_to_front_m: float = 1.011,
    cg_to_rear_m: float = 1.803,
    h_s: float = 1e-3,
) -> np.ndarray:
    """The skyhook + groundhook parameter vector (defaults: the paper's car geometry and Ap Psup).
    f_hp_hz > 0 high-passes the body rates first: the body then follows road undulations slower
    than f_hp instead of holding its height against them (which costs travel)."""
    ch = _positive("c_heave_ns_per_m", c_heave_ns_per_m)
    cr = _positive("c_roll_nms_per_rad", c_roll_nms_per_rad)
    cp = _positive("c_pitch_nms_per_rad", c_pitch_nms_per_rad)
    if not (isinstance(c_rel_ns_per_m, (int, float)) and np.isfinite(c_rel_ns_per_m) and abs(c_rel_ns_per_m) <= 1e5):
        raise ConfigError(f"outer-law parameter 'c_rel_ns_per_m' = {c_rel_ns_per_m!r} must be finite, |c| <= 1e5")
    t = corner_transform(
        _positive("half_track_m", half_track_m, False), _positive("cg_to_front_m", cg_to_front_m, False),
        _positive("cg_to_rear_m", cg_to_rear_m, False),
    )  # fmt: skip
    g_inv = np.linalg.inv(t.T @ t)
    m = t @ g_inv @ np.diag([ch, cr, cp]) @ g_inv @ t.T
    p = np.zeros(N_SK)
    p[SK_M : SK_M + 16] = m.reshape(-1)
    p[SK_C_REL] = float(c_rel_ns_per_m)
    p[SK_C_GROUND] = _positive("c_ground_ns_per_m", c_ground_ns_per_m)
    p[SK_F_MAX] = _positive("f_max_n", f_max_n, False)
    p[SK_HP_ALPHA] = 1.0 / (1.0 + 2.0 * np.pi * _positive("f_hp_hz", f_hp_hz) * _positive("h_s", h_s, False))
    return p


@njit(cache=True, _nrt=False)
def equivalent_force(c, sensors, params):
    """The AFSMC's nominal-model equivalent control at corner c (N): fade (k_rel d + c_rel d') +
    c_gnd Wj' - k_end max(|d| - d_end, 0) sgn d, d = Zj - Wj, fade = fade_d(|d|) fade_v(|d'|). The paper leaves the suspension forces the body feels to the fuzzy
    estimator (which stays inert at a comfort optimum); a sliding-mode equivalent control that
    knows them in part cancels the passive damper, the path that carries the road to the body
    between the body modes and wheel hop (where Wk weighs most). The cancellation fades out
    towards the end of travel (d_on -> d_off), where the passive damper is what keeps the wheel
    off the stops, and at high relative speed (v_on -> v_off): cancelling the damper pushes oil
    into the motion (active power), so the load pressure rises with the piston flow and the
    valve, whose flow falls as sqrt(Psup - |PL|), runs out of opening first there. The
    groundhook damps the wheel hop the cancellation would otherwise excite. Beyond d_end a soft
    end stop (a spring of rate k_end on the travel past d_end, towards static) keeps the peak
    travel on rough roads off the bump stops (issue 12's 0.08 m; docs/controller.md, "Peak
    travel: a soft end stop"): with the damper's cancellation faded out there, the passive damper
    alone let class D roads at 25-30 m/s reach 0.09 m."""
    z = sensors[c, S_Z]
    w = sensors[c, S_W]
    wd = sensors[c, S_WD]
    d = z - w
    ad = abs(d)
    b = c * N_EQ_CORNER
    d_on = params[b + EQ_D_ON]
    d_off = params[b + EQ_D_OFF]
    if ad <= d_on:
        fade = 1.0
    elif ad >= d_off:
        fade = 0.0
    else:
        fade = (d_off - ad) / (d_off - d_on)
    dd = sensors[c, S_ZD] - wd
    av = abs(dd)
    v_on = params[b + EQ_V_ON]
    v_off = params[b + EQ_V_OFF]
    if av >= v_off:
        fade = 0.0
    elif av > v_on:
        fade *= (v_off - av) / (v_off - v_on)
    cancel = params[b + EQ_K_REL] * d + params[b + EQ_C_REL] * dd
    out = fade * cancel + params[b + EQ_C_GND] * wd
    x = ad - params[b + EQ_D_END]
    if x > 0.0:  # the end stop: towards static, so against d's sign
        stop = params[b + EQ_K_END] * x
        out = out - stop if d > 0.0 else out + stop
    return out


@njit(cache=True)
def skyhook_groundhook(sensors, params, state, fd_out):
    """fd = -M HP(Z') + c_rel (Z' - W') + c_ground W', clipped (module docstring)."""
    f_max = params[SK_F_MAX]
    c_rel = params[SK_C_REL]
    c_g = params[SK_C_GROUND]
    alpha = params[SK_HP_ALPHA]
    primed = state[SKS_PRIMED] > 0.5
    for k in range(4):
        zd = sensors[k, S_ZD]
        # backward-Euler first-order high pass; alpha = 1 passes Z' unchanged from the first sample
        if primed:
            state[SKS_HP + k] = alpha * (state[SKS_HP + k] + zd - state[SKS_ZD + k])
        else:
            state[SKS_HP + k] = zd if alpha == 1.0 else 0.0
        state[SKS_ZD + k] = zd
    state[SKS_PRIMED] = 1.0
    for j in range(4):
        sky = 0.0
        for k in range(4):
            sky += params[SK_M + 4 * j + k] * state[SKS_HP + k]
        wd = sensors[j, S_WD]
        fd = -sky + c_rel * (sensors[j, S_ZD] - wd) + c_g * wd
        fd_out[j] = clamp(fd, f_max)


@njit(cache=True)
def lqr_state(sensors, params, state, x_hat):
    """The LQR's state estimate x_hat (N_LQR_X,) from one sensor frame; updates the law's state."""
    inv_h = params[LQ_INV_H]
    alpha = params[LQ_E_ALPHA]
    primed = state[LQS_PRIMED] > 0.5
    for j in range(4):
        d = sensors[j, S_Z] - sensors[j, S_W]
        wd = sensors[j, S_WD]
        dv = sensors[j, S_ZD] - wd
        wdd = (wd - state[LQS_WD + j]) * inv_h if primed else 0.0
        susp = params[LQ_KS + j] * d + params[LQ_CS + j] * dv
        e = (susp - sensors[j, S_F] - params[LQ_MU + j] * wdd) / params[LQ_KT + j]
        if primed:
            e = state[LQS_E + j] + alpha * (e - state[LQS_E + j])
        state[LQS_E + j] = e
        x_hat[j] = d
        x_hat[4 + j] = e
        x_hat[11 + j] = wd
        state[LQS_WD + j] = wd
    for i in range(3):
        acc = 0.0
        for k in range(4):
            acc += params[LQ_PINV + 4 * i + k] * sensors[k, S_ZD]
        x_hat[8 + i] = acc
    # weighting filters: x_hat holds xf[k]; then xf[k+1] = Ad xf[k] + Bd a[k], a[k] from q' differences
    for i in range(N_LQR_F):
        x_hat[15 + i] = state[LQS_XF + i]
    for i in range(N_LQR_F):
        v = 0.0
        for m in range(N_LQR_F):
            v += params[LQ_FA + N_LQR_F * i + m] * x_hat[15 + m]
        if primed:
            for m in range(3):
                v += params[LQ_FB + 3 * i + m] * (x_hat[8 + m] - state[LQS_QD + m]) * inv_h
        state[LQS_XF + i] = v
    for m in range(3):
        state[LQS_QD + m] = x_hat[8 + m]
    state[LQS_PRIMED] = 1.0


@njit(cache=True)
def lqr_force(sensors, params, state, x_hat, fd_out):
    """fd = -K x_hat, clipped; x_hat (N_LQR_X,) is scratch (left holding the estimate)."""
    lqr_state(sensors, params, state, x_hat)
    f_max = params[LQ_F_MAX]
    for j in range(4):
        acc = 0.0
        for i in range(N_LQR_X):
            acc += params[LQ_K + N_LQR_X * j + i] * x_hat[i]
        fd_out[j] = clamp(-acc, f_max)


@njit(cache=True)
def outer_step(law, sensors, params, state, scratch, fd_out):
    """Dispatch one sample of law LAW_* (state and scratch: the law's arrays, see new_law_state)."""
    if law == LAW_SKYHOOK:
        skyhook_groundhook(sensors, params, state, fd_out)
    elif law == LAW_LQR:
        lqr_force(sensors, params, state, scratch, fd_out)
    else:
        for j in range(4):
            fd_out[j] = 0.0


def new_law_state() -> tuple[np.ndarray, np.ndarray]:
    """(state, scratch) arrays sized for every law."""
    return np.zeros(N_LAW_STATE), np.zeros(N_LQR_X)


LQR_SCHEMA = "afsmc-lqr/1"


def lqr_params_from_gain_file(path, h_s: float = 1e-3, f_max_n: float | None = None) -> np.ndarray:
    """The LQR parameter vector from a gain file written by design/lqr_design.py."""
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        raise ConfigError(f"LQR gain file {path}: cannot read it ({e})") from None
    return lqr_params_from_dict(doc, h_s, f_max_n, str(path))


def lqr_params_from_dict(doc: dict, h_s: float = 1e-3, f_max_n: float | None = None, where: str = "LQR gains") -> np.ndarray:
    if doc.get("schema") != LQR_SCHEMA:
        raise ConfigError(f"{where}: schema must be '{LQR_SCHEMA}', got {doc.get('schema')!r}")
    k = np.asarray(doc["K"], dtype=np.float64)
    if k.shape != (4, N_LQR_X) or not np.all(np.isfinite(k)):
        raise ConfigError(f"{where}: K must be a finite 4 x {N_LQR_X} matrix, got shape {k.shape}")
    m = doc["model"]
    p = np.zeros(N_LQ)
    p[LQ_K : LQ_K + 4 * N_LQR_X] = k.reshape(-1)
    t = corner_transform(m["half_track_m"], m["cg_to_front_m"], m["cg_to_rear_m"])
    p[LQ_PINV : LQ_PINV + 12] = np.linalg.pinv(t).reshape(-1)
    for slot, name in ((LQ_KS, "ks_n_per_m"), (LQ_CS, "cs_ns_per_m"), (LQ_MU, "mu_kg"), (LQ_KT, "kt_n_per_m")):
        v = np.asarray(m[name], dtype=np.float64)
        if v.shape != (4,) or not np.all(v > 0.0):
            raise ConfigError(f"{where}: model {name} must be 4 positive corner values")
        p[slot : slot + 4] = v
    p[LQ_F_MAX] = _positive("f_max_n", float(doc.get("f_max_n", 3464.7) if f_max_n is None else f_max_n), False)
    h_s = _positive("h_s", h_s, False)
    p[LQ_INV_H] = 1.0 / h_s
    f_e = _positive("tyre_estimate_lowpass_hz", float(doc.get("tyre_estimate_lowpass_hz", 0.0)))
    p[LQ_E_ALPHA] = 1.0 - np.exp(-2.0 * np.pi * f_e * h_s) if f_e > 0.0 else 1.0
    flt = doc.get("filter")
    if flt is not None:
        a, b = np.asarray(flt["A"], dtype=np.float64), np.asarray(flt["B"], dtype=np.float64)
        if a.shape != (N_LQR_F, N_LQR_F) or b.shape != (N_LQR_F, 3):
            raise ConfigError(f"{where}: filter A must be {N_LQR_F} x {N_LQR_F} and B {N_LQR_F} x 3")
        ad, bd = zoh_discretise(a, b, h_s)
        p[LQ_FA : LQ_FA + N_LQR_F * N_LQR_F] = ad.reshape(-1)
        p[LQ_FB : LQ_FB + 3 * N_LQR_F] = bd.reshape(-1)
    return p


def zoh_discretise(a: np.ndarray, b: np.ndarray, h_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(Ad, Bd) of x' = A x + B u under a zero-order hold of h_s: scipy.signal.cont2discrete's
    "zoh" step for step (expm of the block matrix [[A, B], [0, 0]] h_s, the same scipy.linalg
    call on the same array), so the same bits (tests/test_outer_laws.py), without importing
    scipy.signal (1.0 s; scipy.linalg 0.4 s)."""
    import scipy.linalg

    em_upper = np.hstack((a, b))
    em_lower = np.hstack((np.zeros((b.shape[1], a.shape[0])), np.zeros((b.shape[1], b.shape[1]))))
    em = np.vstack((em_upper, em_lower))
    ms = scipy.linalg.expm(h_s * em)[: a.shape[0], :]
    return ms[:, 0 : a.shape[1]], ms[:, a.shape[1] :]


SKYHOOK_SCHEMA = "afsmc-skyhook/1"
_SKYHOOK_KEYS = ("c_heave_ns_per_m", "c_roll_nms_per_rad", "c_pitch_nms_per_rad", "c_rel_ns_per_m", "c_ground_ns_per_m",
                 "f_hp_hz", "f_max_n", "half_track_m", "cg_to_front_m", "cg_to_rear_m", "h_s")  # fmt: skip


def skyhook_params_from_dict(doc: dict, where: str = "skyhook gains") -> np.ndarray:
    """The skyhook parameter vector from a gain document {"schema", "params": {...}}."""
    if doc.get("schema") != SKYHOOK_SCHEMA:
        raise ConfigError(f"{where}: schema must be '{SKYHOOK_SCHEMA}', got {doc.get('schema')!r}")
    prm = doc.get("params", {})
    unknown = set(prm) - set(_SKYHOOK_KEYS)
    if unknown:
        raise ConfigError(f"{where}: unknown parameter '{sorted(unknown)[0]}' (allowed: {', '.join(_SKYHOOK_KEYS)})")
    return skyhook_params(**prm)


def skyhook_params_from_file(path) -> np.ndarray:
    """The skyhook parameter vector from a gain file (schema afsmc-skyhook/1)."""
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        raise ConfigError(f"skyhook gain file {path}: cannot read it ({e})") from None
    if not isinstance(doc, dict):
        raise ConfigError(f"skyhook gain file {path}: must hold a JSON object")
    return skyhook_params_from_dict(doc, str(path))
