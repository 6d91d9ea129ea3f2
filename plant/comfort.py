"""Ride comfort of the car body per ISO 2631-1, and the run measures a comfort objective limits.

Quantities (all from the body's rigid motion at its centre of gravity, a seated occupant there):

- heave: vertical acceleration Zc'' weighted with Wk (ISO 2631-1 Table 3, seat surface z);
- roll and pitch: angular accelerations alpha'', phi'' (rad/s^2) weighted with We (ISO 2631-1
  Table 4, rotational on the supporting seat surface) and multiplied by the standard's factors
  for comfort of a seated person (ISO 2631-1:1997 clause 8.2.2.2): rx (roll) 0.63 m/rad,
  ry (pitch) 0.40 m/rad, so both come out in m/s^2 and can be compared with (and combined
  with) the heave value;
- dynamic tyre load Kt (W - r) + Ct (W' - r') per corner (its RMS, N) and peak suspension
  travel max |Zj - Wj| (m);
- the share of a command's power above 50 Hz (a limit cycle or chatter indicator).

Weightings: each is a product of analog second-order sections (band limiting high pass
f1 = 0.4 Hz and low pass f2 = 100 Hz, Butterworth; acceleration-velocity transition; for Wk the
upward step), exactly as ISO 2631-1 Annex A defines them. Constants: REFERENCES.md for Wk; We
is f3 = f4 = 1 Hz, Q4 = 0.63, no upward step, gain 1 (ISO 2631-1 Table A.2; ISO 8041-1:2017
Annex B Table B.4 tabulates its factors, which tests/test_comfort.py checks against).

Digital sections: each analog section through the bilinear transform, prewarped at the section's
characteristic frequency, in closed form (`bilinear_section`; no scipy.signal, whose import
costs more than a short run). Two implementations of the same filters:

- offline (`comfort_metrics`, `weighted`): the sections over stored arrays (`sos_filter`, a
  numba kernel in scipy.signal.sosfilt's operation order: the same bits);
- per sample (`accumulate_sample`): the same sections as a numba kernel that keeps its filter
  states and sums in one preallocated float64 array `acc` (layout `A_*`), for the batch evaluator
  and fused loops. `acc_summary` / `acc_values_into` turn the sums into the metrics.

Both filter from rest (as a measurement that starts at t = 0), so on the same samples they
agree to rounding (tests/test_comfort.py, which also holds the sections and the filtering to
scipy.signal's bilinear, butter and sosfilt).
"""

from __future__ import annotations

import functools
import math
from fractions import Fraction

import numpy as np
from numba import njit

from .model import X_W, X_WD
from .params import P_CT, P_KT, P_LOAD, ConfigError

# ---------------------------------------------------------------------------------------------
# Weighting constants (ISO 2631-1 Annex A; frequencies Hz)

BAND_F1_HZ = 0.4  # band-limiting high pass (all weightings used here)
BAND_F2_HZ = 100.0  # band-limiting low pass
BAND_Q = 1.0 / math.sqrt(2.0)  # Butterworth

WK_F3_HZ = 12.5  # a-v transition
WK_F4_HZ = 12.5
WK_Q4 = 0.63
WK_F5_HZ = 2.37  # upward step
WK_Q5 = 0.91
WK_F6_HZ = 3.35
WK_Q6 = 0.91

WE_F3_HZ = 1.0  # a-v transition; We has no upward step
WE_F4_HZ = 1.0
WE_Q4 = 0.63

#: Multiplying factors for comfort, seated person, rotational vibration on the supporting seat
#: surface (ISO 2631-1:1997, 8.2.2.2): rx (roll about the longitudinal axis), ry (pitch).
ROLL_FACTOR_M_PER_RAD = 0.63
PITCH_FACTOR_M_PER_RAD = 0.40

#: The command's "high-frequency" band starts here (issue 12, gate c), Hz.
COMMAND_HF_HZ = 50.0

WEIGHTINGS = ("Wk", "We")


def _band_limit() -> list[tuple[np.ndarray, np.ndarray, float]]:
    w1, w2 = 2 * math.pi * BAND_F1_HZ, 2 * math.pi * BAND_F2_HZ
    high_pass = (np.array([1.0, 0.0, 0.0]), np.array([1.0, w1 / BAND_Q, w1 * w1]), BAND_F1_HZ)
    low_pass = (np.array([0.0, 0.0, w2 * w2]), np.array([1.0, w2 / BAND_Q, w2 * w2]), BAND_F2_HZ)
    return [high_pass, low_pass]


def _transition(f3_hz: float, f4_hz: float, q4: float) -> tuple[np.ndarray, np.ndarray, float]:
    """a-v transition (1 + s/w3) / (1 + s/(Q4 w4) + s^2/w4^2), numerator and denominator scaled by w4^2."""
    w3, w4 = 2 * math.pi * f3_hz, 2 * math.pi * f4_hz
    return (np.array([0.0, w4 * w4 / w3, w4 * w4]), np.array([1.0, w4 / q4, w4 * w4]), f4_hz)


def analog_sections(name: str) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Weighting `name` ("Wk" or "We") as analog (b, a, prewarp_hz) sections, polynomials in s."""
    if name == "Wk":
        w5, w6 = 2 * math.pi * WK_F5_HZ, 2 * math.pi * WK_F6_HZ
        # upward step (w5/w6)^2 (1 + s/(Q5 w5) + s^2/w5^2) / (1 + s/(Q6 w6) + s^2/w6^2)
        step = (
            np.array([1.0, w5 / WK_Q5, w5 * w5]),
            np.array([1.0, w6 / WK_Q6, w6 * w6]),
            math.sqrt(WK_F5_HZ * WK_F6_HZ),
        )
        return _band_limit() + [_transition(WK_F3_HZ, WK_F4_HZ, WK_Q4), step]
    if name == "We":
        return _band_limit() + [_transition(WE_F3_HZ, WE_F4_HZ, WE_Q4)]
    raise ConfigError(f"frequency weighting '{name}' must be one of {', '.join(WEIGHTINGS)}")


def analog_response(name: str, f_hz) -> np.ndarray:
    """Complex W(j 2 pi f) of the standard's analog definition of weighting `name`."""
    s = 2j * np.pi * np.asarray(f_hz, dtype=np.float64)
    h = np.ones_like(s)
    for b, a, _ in analog_sections(name):
        h = h * np.polyval(b, s) / np.polyval(a, s)
    return h


def _check_fs(fs_hz) -> float:
    if isinstance(fs_hz, bool) or not isinstance(fs_hz, (int, float)) or not (fs_hz > 2.0 * BAND_F2_HZ):
        raise ConfigError(f"weighting sample rate {fs_hz!r} Hz must be > {2 * BAND_F2_HZ:g} Hz")
    return float(fs_hz)


def bilinear_section(b, a, k: float) -> np.ndarray:
    """One analog section b(s) / a(s) (coefficients of s^2, s, 1) -> digital [b0, b1, b2, 1, a1, a2]
    (coefficients of z^0, z^-1, z^-2; a0 scaled to 1) by s = k (z - 1) / (z + 1), both
    polynomials multiplied through by (z + 1)^2. k = 2 fs is the plain bilinear transform.

    Evaluated in exact rational arithmetic from the float inputs and rounded once: each
    coefficient is the double nearest the exact transform (scipy.signal.bilinear's floating-point
    sums land within an ulp or two of it). Why it matters: the 0.4 Hz band limit's poles sit
    1.8e-3 from z = 1 at 1 kHz, and an ulp in a1 or a2 moves the weighted signal by ~1e-12."""
    kq = Fraction(k)
    kk = kq * kq

    def mapped(c):
        c2, c1, c0 = (Fraction(float(v)) for v in c)
        return c2 * kk + c1 * kq + c0, 2 * (c0 - c2 * kk), c2 * kk - c1 * kq + c0

    n0, n1, n2 = mapped(b)
    d0, d1, d2 = mapped(a)
    return np.array([float(n0 / d0), float(n1 / d0), float(n2 / d0), 1.0, float(d1 / d0), float(d2 / d0)])


def _bilinear_prewarped(b, a, f_warp_hz: float, fs_hz: float) -> np.ndarray:
    """One analog section -> digital [b0, b1, b2, 1, a1, a2], exact at f_warp_hz."""
    wp = 2.0 * math.pi * f_warp_hz
    # k = wp / tan(wp / 2 fs) instead of 2 fs makes the analog and digital responses coincide at
    # wp (each corner of the weighting stays exact).
    return bilinear_section(b, a, wp / math.tan(wp / (2.0 * fs_hz)))


def weighting_sos(name: str, fs_hz: float) -> np.ndarray:
    """Digital weighting `name` at fs_hz as second-order sections (scipy sos layout)."""
    fs_hz = _check_fs(fs_hz)
    return np.array([_bilinear_prewarped(b, a, f, fs_hz) for b, a, f in analog_sections(name)])


#: Order of the command's high pass (Butterworth).
COMMAND_HF_ORDER = 4


def command_hf_sos(fs_hz: float, f_hz: float = COMMAND_HF_HZ) -> np.ndarray:
    """4th-order Butterworth high pass at f_hz (prewarped): the per-sample proxy of 'power above
    f_hz'. Its skirt lets (f/f_hz)^8 of the power through below f_hz (2.6e-3 at 25 Hz).

    Analog: s^2 / (s^2 + 2 sin(theta_m) wc s + wc^2) per pole pair, theta_m = (2m - 1) pi / 2N
    (the Butterworth poles on the circle of radius wc), corner prewarped to wc = 2 fs tan(pi f / fs),
    then the plain bilinear transform; each section has gain 1 at Nyquist. Sections in
    scipy.signal.zpk2sos's order: the pair nearest the unit circle (highest Q) last."""
    fs_hz = _check_fs(fs_hz)
    if not (0.0 < f_hz < 0.5 * fs_hz):
        raise ConfigError(f"command high-frequency band {f_hz!r} Hz must be in (0, {0.5 * fs_hz:g}) Hz")
    wc = 2.0 * math.tan(math.pi * f_hz / fs_hz) * fs_hz  # prewarped corner for fs
    n = COMMAND_HF_ORDER
    return np.array([bilinear_section((1.0, 0.0, 0.0), (1.0, 2.0 * math.sin((2 * m - 1) * math.pi / (2 * n)) * wc, wc * wc),
                                      2.0 * fs_hz)
                     for m in range(n // 2, 0, -1)])


@njit(cache=True, error_model="numpy")
def sos_filter_into(sos, x, z, y):
    """Each column of x (N, C) through the sections sos (S, 6) from rest into y (N, C); z (S, 2) is
    the state scratch. Transposed direct form II in the operation order of scipy.signal.sosfilt
    (and of the accumulator's `_chain`), so all three give the same bits."""
    n_sec = sos.shape[0]
    for c in range(x.shape[1]):
        for i in range(n_sec):
            z[i, 0] = 0.0
            z[i, 1] = 0.0
        for n in range(x.shape[0]):
            v = x[n, c]
            for i in range(n_sec):
                y0 = sos[i, 0] * v + z[i, 0]
                z[i, 0] = sos[i, 1] * v - sos[i, 4] * y0 + z[i, 1]
                z[i, 1] = sos[i, 2] * v - sos[i, 5] * y0
                v = y0
            y[n, c] = v


def sos_filter(sos, x) -> np.ndarray:
    """x (N,) or (N, C) filtered along its first axis by the sections sos (S, 6), from rest."""
    sos = np.ascontiguousarray(sos, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    if sos.ndim != 2 or sos.shape[1] != 6 or x.ndim not in (1, 2):
        raise ConfigError(f"sos_filter takes sections (S, 6) and a signal (N,) or (N, C), got {sos.shape} and {x.shape}")
    x2 = np.ascontiguousarray(x.reshape(-1, 1) if x.ndim == 1 else x)
    y = np.empty_like(x2)
    sos_filter_into(sos, x2, np.zeros((sos.shape[0], 2)), y)
    return y.reshape(x.shape)


def weighted(signal, name: str, fs_hz: float) -> np.ndarray:
    """Signal weighted by `name` (filtered from rest)."""
    return sos_filter(weighting_sos(name, fs_hz), signal)


def rms(a) -> float:
    a = np.asarray(a, dtype=np.float64)
    return float(np.sqrt(np.mean(a * a))) if a.size else 0.0


def hf_power_fraction(cmd, fs_hz: float, f_hz: float = COMMAND_HF_HZ) -> float:
    """Share of the power of cmd (N,) or (N, C) above f_hz, by FFT (the definition; all channels
    pooled). 0 for an all-zero command."""
    c = np.asarray(cmd, dtype=np.float64)
    c = c.reshape(c.shape[0], -1)
    spec = np.abs(np.fft.rfft(c, axis=0)) ** 2
    f = np.fft.rfftfreq(c.shape[0], 1.0 / fs_hz)
    total = float(spec.sum())
    return float(spec[f > f_hz].sum() / total) if total > 0.0 else 0.0


# ---------------------------------------------------------------------------------------------
# Offline metrics

COMFORT_KEYS = (
    "heave_wk_rms",  # m/s^2
    "roll_w_rms",  # 0.63 m/rad x We-weighted roll acceleration RMS, m/s^2
    "pitch_w_rms",  # 0.40 m/rad x We-weighted pitch acceleration RMS, m/s^2
    "heave_rms",  # unweighted, m/s^2
    "roll_rms",  # rad/s^2
    "pitch_rms",  # rad/s^2
    "tyre_load_rms_n",  # worst corner's dynamic tyre load RMS, N
    "travel_max_m",  # max |Zj - Wj| over corners and samples, m
    "command_hf_fraction",  # share of the command power above 50 Hz (per-sample proxy filter)
)

#: Table labels and units of COMFORT_KEYS (the CLI's and the reports' tables; here, not in
#: plant.plots, so that printing a table does not import matplotlib).
COMFORT_LABELS = {
    "heave_wk_rms": ("heave acc Wk RMS (ISO 2631-1)", "m/s^2"),
    "roll_w_rms": ("roll acc We RMS x 0.63", "m/s^2"),
    "pitch_w_rms": ("pitch acc We RMS x 0.40", "m/s^2"),
    "heave_rms": ("heave acc RMS (unweighted)", "m/s^2"),
    "roll_rms": ("roll acc RMS (unweighted)", "rad/s^2"),
    "pitch_rms": ("pitch acc RMS (unweighted)", "rad/s^2"),
    "tyre_load_rms_n": ("tyre load RMS, worst corner", "N"),
    "travel_max_m": ("suspension travel peak", "m"),
    "command_hf_fraction": ("command power above 50 Hz", "share"),
}


def comfort_from_signals(heave_dd, roll_dd, pitch_dd, travel_m, tyre_n, fs_hz: float, command=None) -> dict:
    """The COMFORT_KEYS of stored signals: accelerations (N,), travel and tyre load (N, 4),
    optional command (N, 4) (its high-frequency share uses the same filter as the accumulator;
    `hf_power_fraction` is the FFT definition)."""
    fs_hz = _check_fs(fs_hz)
    heave_dd = np.asarray(heave_dd, dtype=np.float64)
    n = heave_dd.shape[0]
    if n < 1:
        raise ConfigError("comfort metrics need at least one sample")
    travel_m = np.asarray(travel_m, dtype=np.float64).reshape(n, 4)
    tyre_n = np.asarray(tyre_n, dtype=np.float64).reshape(n, 4)
    out = {
        "heave_wk_rms": rms(weighted(heave_dd, "Wk", fs_hz)),
        "roll_w_rms": ROLL_FACTOR_M_PER_RAD * rms(weighted(roll_dd, "We", fs_hz)),
        "pitch_w_rms": PITCH_FACTOR_M_PER_RAD * rms(weighted(pitch_dd, "We", fs_hz)),
        "heave_rms": rms(heave_dd),
        "roll_rms": rms(roll_dd),
        "pitch_rms": rms(pitch_dd),
        "tyre_load_rms_n": float(np.max(np.sqrt(np.mean(tyre_n * tyre_n, axis=0)))),
        "travel_max_m": float(np.max(np.abs(travel_m))),
    }
    if command is None:
        out["command_hf_fraction"] = 0.0
    else:
        c = np.asarray(command, dtype=np.float64).reshape(n, -1)
        total = float(np.sum(c * c))
        hf = sos_filter(command_hf_sos(fs_hz), c)
        out["command_hf_fraction"] = float(np.sum(hf * hf) / total) if total > 0.0 else 0.0
    return out


def dynamic_tyre_loads_n(W, W_dot, road_m, road_rate_mps, vehicle) -> np.ndarray:
    """Dynamic tyre load the plant applies per corner, (N, 4), N: Kt (W - r) + Ct (W' - r')
    capped at the static load (a wheel off the ground has lost its static load and no more; the
    uncapped term would be its height above the road times Kt: 936x static RMS on iso8608:H at
    100 m/s). The plant's lift-off (plant.model) and the evaluator hold the same cap."""
    dyn = vehicle.tyre_stiffness_n_per_m * (W - road_m) + vehicle.tyre_damping_ns_per_m * (W_dot - road_rate_mps)
    return np.minimum(dyn, vehicle.static_tyre_loads_n())


def comfort_metrics(result, vehicle, command=None) -> dict:
    """COMFORT_KEYS of a plant.sim.SimResult (or LoopResult); command defaults to result.u."""

    q_dot_w = result.x[:, X_WD : X_WD + 4]
    tyre = dynamic_tyre_loads_n(result.W, q_dot_w, result.road_m, result.road_rate_mps, vehicle)
    cmd = result.u if command is None else command
    return comfort_from_signals(
        result.Zc_dd, result.roll_dd, result.pitch_dd, result.Z - result.W, tyre, 1.0 / result.dt_s, cmd
    )


# ---------------------------------------------------------------------------------------------
# Per-sample accumulator

# Filters of the coefficient table (rows of `accumulator_coefficients`), each N_SEC sections.
FLT_WK = 0
FLT_WE = 1
FLT_HF = 2
N_FLT = 3
N_SEC = 4  # max sections per filter; shorter filters are padded with pass-through sections

# Slots of the accumulator array `acc` (float64, N_ACC_COMFORT).
A_N = 0  # samples accumulated
A_HEAVE_WK2 = 1  # sum of (Wk heave)^2
A_ROLL_WE2 = 2  # sum of (We roll'')^2 (factor applied at the end)
A_PITCH_WE2 = 3
A_HEAVE2 = 4
A_ROLL2 = 5
A_PITCH2 = 6
A_TYRE2 = 7  # 4 slots: sum of dynamic tyre load^2 per corner
A_TRAVEL_MAX = 11
A_CMD2 = 12  # sum over corners of command^2
A_CMD_HF2 = 13  # sum over corners of (high-passed command)^2
A_STATE = 14  # filter states: heave Wk, roll We, pitch We (N_SEC x 2 each), then 4 command HP
N_ACC_COMFORT = A_STATE + 3 * 2 * N_SEC + 4 * 2 * N_SEC

# Values `acc_values_into` writes (same order as COMFORT_KEYS).
N_COMFORT = len(COMFORT_KEYS)


def accumulator_coefficients(fs_hz: float) -> np.ndarray:
    """(N_FLT, N_SEC, 6) section table [b0, b1, b2, 1, a1, a2] of Wk, We and the command HP (a new array)."""
    return _accumulator_coefficients(float(fs_hz)).copy()


@functools.lru_cache(maxsize=8)
def _accumulator_coefficients(fs_hz: float) -> np.ndarray:
    # Kept per rate: the sections' exact bilinear maps take ~2 ms, and the batch evaluator asks
    # for the same rate at every call (the tuner's thousands); callers get a copy.
    coef = np.zeros((N_FLT, N_SEC, 6))
    coef[:, :, 0] = 1.0  # pass-through padding
    coef[:, :, 3] = 1.0
    for row, sos in ((FLT_WK, weighting_sos("Wk", fs_hz)), (FLT_WE, weighting_sos("We", fs_hz)), (FLT_HF, command_hf_sos(fs_hz))):
        coef[row, : sos.shape[0]] = sos
    return coef


def new_accumulator() -> np.ndarray:
    return np.zeros(N_ACC_COMFORT)


@njit(cache=True, error_model="numpy")
def _chain(coef, flt, acc, s0, v):
    """Filter sample v through filter `flt`'s sections (transposed direct form II), states at acc[s0:]."""
    for i in range(N_SEC):
        b0 = coef[flt, i, 0]
        b1 = coef[flt, i, 1]
        b2 = coef[flt, i, 2]
        a1 = coef[flt, i, 4]
        a2 = coef[flt, i, 5]
        k = s0 + 2 * i
        y = b0 * v + acc[k]
        acc[k] = b1 * v - a1 * y + acc[k + 1]
        acc[k + 1] = b2 * v - a2 * y
        v = y
    return v


@njit(cache=True, error_model="numpy")
def _add_body(coef, acc, heave_dd, roll_dd, pitch_dd):
    s = A_STATE
    hw = _chain(coef, FLT_WK, acc, s, heave_dd)
    rw = _chain(coef, FLT_WE, acc, s + 2 * N_SEC, roll_dd)
    pw = _chain(coef, FLT_WE, acc, s + 4 * N_SEC, pitch_dd)
    acc[A_N] += 1.0
    acc[A_HEAVE_WK2] += hw * hw
    acc[A_ROLL_WE2] += rw * rw
    acc[A_PITCH_WE2] += pw * pw
    acc[A_HEAVE2] += heave_dd * heave_dd
    acc[A_ROLL2] += roll_dd * roll_dd
    acc[A_PITCH2] += pitch_dd * pitch_dd


@njit(cache=True, error_model="numpy")
def _add_corner(coef, acc, j, travel_m, tyre_n, cmd):
    acc[A_TYRE2 + j] += tyre_n * tyre_n
    d = abs(travel_m)
    if d > acc[A_TRAVEL_MAX]:
        acc[A_TRAVEL_MAX] = d
    ch = _chain(coef, FLT_HF, acc, A_STATE + (6 + 2 * j) * N_SEC, cmd)
    acc[A_CMD2] += cmd * cmd
    acc[A_CMD_HF2] += ch * ch


@njit(cache=True, error_model="numpy")
def accumulate_signals(coef, acc, heave_dd, roll_dd, pitch_dd, travel_m, tyre_n, cmd):
    """Add one sample: body accelerations (scalars), travel and tyre load (4,), command (4,)."""
    _add_body(coef, acc, heave_dd, roll_dd, pitch_dd)
    for j in range(4):
        _add_corner(coef, acc, j, travel_m[j], tyre_n[j], cmd[j])


@njit(cache=True, error_model="numpy")
def accumulate_sample(coef, acc, x, y, road, road_rate, p, cmd):
    """Add one plant sample: state x, recorded outputs y (plant.model layout: Zc'', roll'',
    pitch'', Z1..4, ...), the road row under the wheels, the parameter vector, command (4,)."""
    _add_body(coef, acc, y[0], y[1], y[2])
    for j in range(4):
        # same expression as plant.metrics.dynamic_tyre_loads_n (capped at the static load)
        tyre = p[P_KT + j] * (x[X_W + j] - road[j]) + p[P_CT + j] * (x[X_WD + j] - road_rate[j])
        if tyre > p[P_LOAD + j]:
            tyre = p[P_LOAD + j]
        _add_corner(coef, acc, j, y[3 + j] - x[X_W + j], tyre, cmd[j])


@njit(cache=True, error_model="numpy")
def acc_values_into(acc, out):
    """The COMFORT_KEYS values of an accumulator into out (N_COMFORT,)."""
    n = acc[A_N]
    inv = 1.0 / n if n > 0.0 else 0.0
    out[0] = math.sqrt(acc[A_HEAVE_WK2] * inv)
    out[1] = ROLL_FACTOR_M_PER_RAD * math.sqrt(acc[A_ROLL_WE2] * inv)
    out[2] = PITCH_FACTOR_M_PER_RAD * math.sqrt(acc[A_PITCH_WE2] * inv)
    out[3] = math.sqrt(acc[A_HEAVE2] * inv)
    out[4] = math.sqrt(acc[A_ROLL2] * inv)
    out[5] = math.sqrt(acc[A_PITCH2] * inv)
    worst = 0.0
    for j in range(4):
        v = acc[A_TYRE2 + j]
        if v > worst:
            worst = v
    out[6] = math.sqrt(worst * inv)
    out[7] = acc[A_TRAVEL_MAX]
    out[8] = acc[A_CMD_HF2] / acc[A_CMD2] if acc[A_CMD2] > 0.0 else 0.0


def acc_summary(acc: np.ndarray) -> dict:
    """The COMFORT_KEYS of an accumulator as plain floats."""
    out = np.zeros(N_COMFORT)
    acc_values_into(np.asarray(acc, dtype=np.float64), out)
    return dict(zip(COMFORT_KEYS, (float(v) for v in out)))
