"""Inner force loop the hydraulic actuator can follow (docs/controller.md, "Inner force loop").

Per corner, from a desired force fd_n (any outer law) and the sensor row
[Z, Z', W, W', F, PL, xv] it computes the valve command u_v in five parts:

 1. prediction     one sample ahead: dv_p = dv + P (dv - dv_prev), fd_p = fd + P (fd - fd_prev)
 2. pressure rate  r = (fd_p - fd_prev_p) / (Ap h)  +  kF (fd_p - F) / Ap  +  Psup u_trim
                   u_trim = Kp e + clamp(Ki D^-lambda e) + Kd D^eta e,   e = (fd - F) / Fref
                   (the FOPID trim, bounded GL memory as in the legacy loop, in units of Psup/s)
 3. load-flow inversion   q = r + kff sigma Ap dv_p + beta PL        (Pa/s, what the valve must supply)
                   xv_ref = q / (gamma sqrt(max(Psup - sgn(q) PL, rad_min Psup)))
 4. spool loop     u = (xv_ref + lead tau (xv_ref - xv_ref_prev) / h + ks (xv_ref_prev - xv)) / Kc
                   (the measured spool position closes a loop around the 33 ms valve: its time
                   constant becomes tau / (1 + ks) and its gain errors are divided by 1 + ks)
 5. adaptation     kff += h ga e dv / max(<dv^2>, floor),  clamped to [kff_min, kff_max]
                   (the piston-flow cancellation is the term whose error the oil column turns into
                   a stiffness eps sigma Ap^2 ~ eps 5 MN/m; no feedback the valve allows can reject
                   that, so its one unknown scale is learnt from the force error's correlation
                   with dv: a structured disturbance observer)

The model constants (Ap, sigma, gamma, Psup, Kc, tau, beta) are the controller's own copy,
`InnerLoopConfig`, not the plant's: the robustness corners perturb the plant only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from numba import njit

from afsmc_common import ConfigError

from .fractional import gl_step
from .reference import clamp as _clamp  # one saturating clamp for the reference and the inner loop

# Extended sensor row the inner loop reads (the legacy 5 columns first, then the actuator's own).
S_Z, S_ZD, S_W, S_WD, S_F, S_PL, S_XV = 0, 1, 2, 3, 4, 5, 6
N_INNER_SENSORS = 7

# Global inner-loop constants (icfg), packed by InnerLoopConfig.to_array().
IC_H = 0  # sample period, s
IC_AP = 1  # piston area, m^2
IC_SIGMA_AP = 2  # sigma Ap, Pa/m
IC_GAMMA = 3  # valve flow coefficient, Pa/(m s sqrt(Pa))
IC_PSUP = 4  # supply pressure, Pa
IC_KC = 5  # valve gain, m/V
IC_TAU = 6  # valve time constant, s
IC_BETA = 7  # leakage, 1/s
IC_UMAX = 8  # valve command limit, V
IC_FD_MAX = 9  # demand limit, N
IC_RAD_MIN = 10  # radicand floor, Pa
IC_PRED = 11  # prediction horizon, samples
IC_INV_FREF = 12  # 1 / Fref, 1/N
IC_ICLAMP = 13  # clamp of the trim's integral term, -
IC_KFF_MIN = 14
IC_KFF_MAX = 15
IC_NORM_RATE = 16  # 1 / time constant of the dv^2 running mean, 1/s
IC_NORM_FLOOR = 17  # floor of the normaliser, m^2/s^2
N_ICFG = 18

# Per-corner inner-loop gains (columns of the (4, N_INNER_GAINS) inner gain array).
IG_KF = 0  # force/pressure loop bandwidth kF, 1/s
IG_KS = 1  # spool position loop gain ks, -
IG_LEAD = 2  # valve-lag compensation share (1 = full tau xv_ref'), -
IG_KFF = 3  # initial piston-flow feedforward scale kff, -
IG_GA = 4  # normalised adaptation rate of kff, 1/s (0: fixed feedforward)
IG_KP = 5  # FOPID trim: Kp, 1/s
IG_KI = 6  # Ki, 1/s^(1 + lambda)
IG_KD = 7  # Kd, s^(eta - 1)
IG_LAMBDA = 8
IG_ETA = 9
N_INNER_GAINS = 10

# Per-corner inner-loop state.
IS_FD_PREV = 0  # last sample's predicted demand, N
IS_DV_PREV = 1  # last sample's measured dv, m/s
IS_FDR_PREV = 2  # last sample's raw demand, N
IS_XVREF_PREV = 3  # last sample's spool reference, m
IS_KFF = 4  # adapted feedforward scale
IS_STARTED = 5  # 0 before the first sample (no differences yet)
IS_DVMS = 6  # running mean of dv^2 (the adaptation's normaliser), m^2/s^2
N_ISTATE = 7


@njit(cache=True, inline="always")
def inner_loop(c, fd_n, sensors, ig, icfg, gl_w, istate, hist, pos, out):
    """Corner c: valve command (V) for demand fd_n from the sensor row sensors[c] (N_INNER_SENSORS).

    ig: (4, N_INNER_GAINS) gains; icfg: (N_ICFG,); gl_w: (4, 2, L) trim GL weights (h^-a folded
    in); istate: (4, N_ISTATE); hist: (4, L) trim error history, newest first (fractional's
    shift register; pos stays 0). out receives
    (e, xv_ref, u_trim, kff) for the diagnostics. Returns u in V (saturated).
    Any outer law can call it per corner, once per sample. Allocation-free.
    """
    h = icfg[IC_H]
    ap = icfg[IC_AP]
    psup = icfg[IC_PSUP]
    fd = _clamp(fd_n, icfg[IC_FD_MAX])
    f = sensors[c, S_F]
    pl = sensors[c, S_PL]
    dv = sensors[c, S_ZD] - sensors[c, S_WD]
    pred = icfg[IC_PRED]
    if istate[c, IS_STARTED] == 0.0:
        istate[c, IS_FDR_PREV] = fd
        istate[c, IS_DV_PREV] = dv
        istate[c, IS_FD_PREV] = fd
        istate[c, IS_XVREF_PREV] = 0.0
        istate[c, IS_KFF] = ig[c, IG_KFF]
        istate[c, IS_STARTED] = 1.0
    fd_p = fd + pred * (fd - istate[c, IS_FDR_PREV])
    dv_p = dv + pred * (dv - istate[c, IS_DV_PREV])
    # FOPID trim on the normalised force error (bounded GL memory, as the legacy loop)
    e = (fd - f) * icfg[IC_INV_FREF]
    acc_i, acc_d = gl_step(gl_w, c, hist, e)
    u_trim = ig[c, IG_KP] * e + _clamp(ig[c, IG_KI] * acc_i, icfg[IC_ICLAMP]) + ig[c, IG_KD] * acc_d
    inv_ap = 1.0 / ap
    r = (fd_p - istate[c, IS_FD_PREV]) * inv_ap / h + ig[c, IG_KF] * (fd_p - f) * inv_ap + psup * u_trim
    kff = istate[c, IS_KFF]
    q = r + kff * icfg[IC_SIGMA_AP] * dv_p + icfg[IC_BETA] * pl
    rad = psup - math.copysign(1.0, q) * pl
    if rad < icfg[IC_RAD_MIN]:
        rad = icfg[IC_RAD_MIN]
    xv_max = icfg[IC_KC] * icfg[IC_UMAX]
    xv_want = q / (icfg[IC_GAMMA] * math.sqrt(rad))
    xv_ref = _clamp(xv_want, xv_max)
    # the spool should be at last sample's reference now: its error is corrected at gain ks,
    # the lag inversion moves it on to this sample's reference over the coming interval
    xv_prev = istate[c, IS_XVREF_PREV]
    lead = ig[c, IG_LEAD] * icfg[IC_TAU] * (xv_ref - xv_prev) / h
    spool = ig[c, IG_KS] * (xv_prev - sensors[c, S_XV])
    u_raw = (xv_ref + lead + spool) / icfg[IC_KC]
    u = _clamp(u_raw, icfg[IC_UMAX])
    # adaptation: too much feedforward makes F follow +dv, so e dv < 0 pulls kff down; divided
    # by the running mean of dv^2 (floored) so it converges as fast on a smooth road as a rough one
    dvms = istate[c, IS_DVMS] + h * icfg[IC_NORM_RATE] * (dv * dv - istate[c, IS_DVMS])
    istate[c, IS_DVMS] = dvms
    if dvms < icfg[IC_NORM_FLOOR]:
        dvms = icfg[IC_NORM_FLOOR]
    # frozen while the valve saturates: the force error then says nothing about the feedforward
    if abs(u_raw) < icfg[IC_UMAX] and abs(xv_want) < xv_max:
        kff = kff + h * ig[c, IG_GA] * e * dv / dvms
    if kff < icfg[IC_KFF_MIN]:
        kff = icfg[IC_KFF_MIN]
    elif kff > icfg[IC_KFF_MAX]:
        kff = icfg[IC_KFF_MAX]
    istate[c, IS_KFF] = kff
    istate[c, IS_FD_PREV] = fd_p
    istate[c, IS_FDR_PREV] = fd
    istate[c, IS_DV_PREV] = dv
    istate[c, IS_XVREF_PREV] = xv_ref
    out[0] = e
    out[1] = xv_ref
    out[2] = u_trim
    out[3] = kff
    return u


@dataclass(frozen=True)
class InnerLoopConfig:
    """The inner loop's model of the actuator and its limits (defaults: the nominal plant)."""

    h_s: float = 1e-3
    piston_area_m2: float = 3.35e-4
    oil_sigma: float = 4.515e13
    flow_gamma: float = 1.545e9
    supply_pressure_pa: float = 10342500.0
    valve_gain_m_per_v: float = 0.001
    valve_tau_s: float = 1.0 / 30.0
    leak_beta_per_s: float = 1.0
    u_max_v: float = 10.0
    fd_max_frac: float = 0.9  # demand limit as a share of Ap Psup
    radicand_min_frac: float = 0.05  # floor of Psup - sgn PL on the valve inversion
    predict_samples: float = 1.0
    fref_n: float = 3.35e-4 * 10342500.0
    integral_clamp: float = 0.5  # |Ki D^-lambda e| <= this (units of Psup/s)
    kff_min: float = 0.5
    kff_max: float = 1.5
    adapt_norm_tau_s: float = 0.1  # time constant of the running mean of dv^2
    adapt_norm_floor_mps: float = 0.02  # below this RMS dv the adaptation slows (no excitation)

    def __post_init__(self) -> None:
        ranges = _ICFG_RANGES
        for fl in fields(self):
            v = getattr(self, fl.name)
            lo, hi = ranges[fl.name]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (lo <= float(v) <= hi):
                raise ConfigError(f"inner-loop setting '{fl.name}' = {v!r} must be a number in [{lo:g}, {hi:g}]")
            object.__setattr__(self, fl.name, float(v))
        if self.kff_min > self.kff_max:
            raise ConfigError(f"inner-loop setting 'kff_min' = {self.kff_min} must be <= 'kff_max' = {self.kff_max}")

    @classmethod
    def from_vehicle(cls, vehicle, **changes) -> "InnerLoopConfig":
        """The controller's model taken from a VehicleParams (its actuator fields)."""
        return cls(
            piston_area_m2=vehicle.piston_area_m2, oil_sigma=vehicle.oil_sigma, flow_gamma=vehicle.flow_gamma,
            supply_pressure_pa=vehicle.supply_pressure_pa, valve_gain_m_per_v=vehicle.valve_gain_m_per_v,
            valve_tau_s=vehicle.valve_tau_s, leak_beta_per_s=vehicle.leak_beta_per_s,
            fref_n=vehicle.piston_area_m2 * vehicle.supply_pressure_pa, **changes,
        )

    def to_array(self) -> np.ndarray:
        c = np.zeros(N_ICFG)
        c[IC_H] = self.h_s
        c[IC_AP] = self.piston_area_m2
        c[IC_SIGMA_AP] = self.oil_sigma * self.piston_area_m2
        c[IC_GAMMA] = self.flow_gamma
        c[IC_PSUP] = self.supply_pressure_pa
        c[IC_KC] = self.valve_gain_m_per_v
        c[IC_TAU] = self.valve_tau_s
        c[IC_BETA] = self.leak_beta_per_s
        c[IC_UMAX] = self.u_max_v
        c[IC_FD_MAX] = self.fd_max_frac * self.piston_area_m2 * self.supply_pressure_pa
        c[IC_RAD_MIN] = self.radicand_min_frac * self.supply_pressure_pa
        c[IC_PRED] = self.predict_samples
        c[IC_INV_FREF] = 1.0 / self.fref_n
        c[IC_ICLAMP] = self.integral_clamp
        c[IC_KFF_MIN] = self.kff_min
        c[IC_KFF_MAX] = self.kff_max
        c[IC_NORM_RATE] = 1.0 / self.adapt_norm_tau_s
        c[IC_NORM_FLOOR] = self.adapt_norm_floor_mps**2
        return c


_ICFG_RANGES = {
    "h_s": (1e-5, 1e-2),
    "piston_area_m2": (1e-6, 1.0),
    "oil_sigma": (1e6, 1e18),
    "flow_gamma": (1e3, 1e15),
    "supply_pressure_pa": (1e4, 1e9),
    "valve_gain_m_per_v": (1e-7, 1.0),
    "valve_tau_s": (1e-5, 10.0),
    "leak_beta_per_s": (0.0, 1e4),
    "u_max_v": (1e-3, 100.0),
    "fd_max_frac": (0.0, 1.0),
    "radicand_min_frac": (1e-3, 1.0),
    "predict_samples": (0.0, 3.0),
    "fref_n": (1.0, 1e6),
    "integral_clamp": (0.0, 1e3),
    "kff_min": (0.0, 1.0),
    "kff_max": (1.0, 3.0),
    "adapt_norm_tau_s": (1e-3, 100.0),
    "adapt_norm_floor_mps": (1e-4, 1.0),
}


# ==== The four-corner step: an outer law's fd per corner, then the inner loop =====================
from . import fuzzy  # noqa: E402
from . import outer_laws as _ol  # noqa: E402
from . import reference as _ref  # noqa: E402
from .config import C_CLIP, C_H, C_INV_SCALE, C_MSJ  # noqa: E402
from .gains import G_C, G_GAMMA, G_K, G_MU, G_PHI  # noqa: E402

#: Outer laws of the inner-loop step: the legacy kinds' codes, plus two measurement laws.
KIND_ZERO_FD = 100  # Fd = 0 (the transparency gate)
KIND_SKY_SIMPLE = 101  # Fd = -c_sky Zj' per corner (c_sky in extra[X_CSKY], N s/m)
KIND_SINE_FD = 102  # Fd = A sin(phase), the same on all corners (stepped-sine tracking test)
KIND_SKYHOOK = 110  # modal skyhook + groundhook (firmware_model.outer_laws, its parameter vector in `law`)
KIND_LQR = 111  # LQR of the linearised full car (firmware_model.outer_laws, K and its model in `law`)
KIND_AFSMC_EQ = 112  # the AFSMC + its nominal-model equivalent control (outer_laws.equivalent_force, `law`)
OUTER_KINDS = {"smc": _ref.KIND_SMC, "afsmc": _ref.KIND_AFSMC, "zero": KIND_ZERO_FD, "sky-simple": KIND_SKY_SIMPLE,
               "sine": KIND_SINE_FD, "skyhook": KIND_SKYHOOK, "lqr": KIND_LQR, "afsmc-eq": KIND_AFSMC_EQ}
# The measurement laws' parameters and state (the `extra` vector of step_inner).
X_CSKY = 0  # skyhook coefficient, N s/m
X_AMP = 1  # sine amplitude, N
X_FREQ = 2  # sine frequency, Hz
X_PHASE = 3  # sine phase now, rad (advanced by step_inner)
N_EXTRA = 4

# Diagnostics columns written by step_inner (same width as reference.N_DIAG, so LoopResult holds them).
FD_FD = _ref.D_FD
FD_S = _ref.D_S
FD_PHI = _ref.D_PHI
FD_XI2 = _ref.D_XI2
FD_E = _ref.D_E
FD_U = _ref.D_U
FD_XVREF = 6  # spool reference, m
FD_TRIM = 7  # FOPID trim, Psup/s units
FD_KFF = 8  # adapted feedforward scale
FD_SPARE = 9
#: Names of step_inner's diagnostics columns (the NPZ keys of an inner-loop run).
DIAG_COLUMNS = {"fd_n": FD_FD, "s_mps": FD_S, "phi_hat": FD_PHI, "xi2": FD_XI2, "force_error": FD_E,
                "u_v": FD_U, "xv_ref_m": FD_XVREF, "u_trim": FD_TRIM, "kff": FD_KFF}


@njit(cache=True, inline="always")
def outer_fd(kind, c, sensors, gains, cfg, state, extra, law):
    """The outer law's desired force at corner c (updates the AFSMC's phi_hat). Returns (fd, s, phi, xi2)."""
    z = sensors[c, S_Z]
    zd = sensors[c, S_ZD]
    if kind == KIND_ZERO_FD:
        return 0.0, 0.0, 0.0, 0.0
    if kind == KIND_SKY_SIMPLE:
        return -extra[X_CSKY] * zd, 0.0, 0.0, 0.0
    if kind == KIND_SINE_FD:
        return extra[X_AMP] * math.sin(extra[X_PHASE]), 0.0, 0.0, 0.0
    slope = gains[c, G_C]
    s = _ref.surface(z, zd, slope)
    msj = cfg[C_MSJ]
    if kind == _ref.KIND_SMC:
        return _ref.fd_smc(s, zd, slope, gains[c, G_K], gains[c, G_PHI], msj), s, 0.0, 0.0
    clip = cfg[C_CLIP]
    x0 = fuzzy.scale_clip(z, cfg[C_INV_SCALE + 0], clip)
    x1 = fuzzy.scale_clip(zd, cfg[C_INV_SCALE + 1], clip)
    x2 = fuzzy.scale_clip(sensors[c, S_W], cfg[C_INV_SCALE + 2], clip)
    x3 = fuzzy.scale_clip(sensors[c, S_WD], cfg[C_INV_SCALE + 3], clip)
    xi2 = fuzzy.xi2_grid(x0, x1, x2, x3)
    mu = gains[c, G_MU]
    phi = state[c, _ref.ST_PHI]
    fd = _ref.fd_afsmc(s, zd, phi, xi2, slope, mu, msj)
    state[c, _ref.ST_PHI] = _ref.adapt_phi(phi, s, xi2, gains[c, G_GAMMA], mu, cfg[C_H])
    if kind == KIND_AFSMC_EQ:
        fd += _ol.equivalent_force(c, sensors, law)
    return fd, s, phi, xi2


# _nrt=False: allocation-free; with NRT each call increfed and decrefed its ~19 array arguments
# and those of gl_step / equivalent_force per corner: 857 -> 530 ns a step (bench.fixed, idle).
@njit(cache=True, _nrt=False)
def step_inner(kind, ideal, sensors, gains, cfg, state, extra, law, law_state, law_scratch, fd_buf,
               ig, icfg, gl_w, istate, hist, pos, scratch, u_out, diag):
    """All four corners: outer law -> fd; `ideal`: u = fd (N, clamped to the demand limit),
    else u = inner_loop(...) (V). sensors: (4, N_INNER_SENSORS). The modal laws (skyhook, LQR)
    compute all four corners' fd first (outer_laws.outer_step into fd_buf, from `law` and its
    state); the corner laws (AFSMC, SMC, the measurement laws) one corner at a time, into
    fd_buf as well."""
    modal = kind == KIND_SKYHOOK or kind == KIND_LQR
    if modal:
        _ol.outer_step(_ol.LAW_SKYHOOK if kind == KIND_SKYHOOK else _ol.LAW_LQR, sensors, law, law_state,
                       law_scratch, fd_buf)
    # The outer law of all four corners first, then the four inner loops: the same operations per
    # corner as one pass (each touches only its corner's state), in an order that lets the CPU
    # overlap the corners' independent chains.
    for c in range(4):
        if modal:
            s, phi, xi2 = 0.0, 0.0, 0.0
        else:
            fd, s, phi, xi2 = outer_fd(kind, c, sensors, gains, cfg, state, extra, law)
            fd_buf[c] = fd
        diag[c, FD_FD] = fd_buf[c]
        diag[c, FD_S] = s
        diag[c, FD_PHI] = phi
        diag[c, FD_XI2] = xi2
    for c in range(4):
        fd = fd_buf[c]
        if ideal:
            u = _clamp(fd, icfg[IC_FD_MAX])
            for i in range(4):
                scratch[i] = 0.0
        else:
            u = inner_loop(c, fd, sensors, ig, icfg, gl_w, istate, hist, pos, scratch)
        u_out[c] = u
        diag[c, FD_E] = scratch[0]
        diag[c, FD_U] = u
        diag[c, FD_XVREF] = scratch[1]
        diag[c, FD_TRIM] = scratch[2]
        diag[c, FD_KFF] = scratch[3]
        diag[c, FD_SPARE] = 0.0
    if kind == KIND_SINE_FD:
        extra[X_PHASE] += 2.0 * math.pi * extra[X_FREQ] * icfg[IC_H]


def trim_weights(ig: np.ndarray, memory_len: int, h_s: float) -> np.ndarray:
    """(4, 2, L) GL weights of the trim's D^-lambda and D^eta per corner (h^-a folded in)."""
    from .fractional import gl_weights

    w = np.zeros((4, 2, int(memory_len)))
    for c in range(4):
        w[c, 0] = gl_weights(-ig[c, IG_LAMBDA], memory_len, h_s)
        w[c, 1] = gl_weights(ig[c, IG_ETA], memory_len, h_s)
    return w


KIND_AFSMC_OUTER = _ref.KIND_AFSMC  # the AFSMC law's desired force (its FOPID replaced by the inner loop)
KIND_SMC_OUTER = _ref.KIND_SMC


class ForceLoopController:
    """An outer law through the inner force loop (or onto an ideal force actuator), with the
    reference controllers' interface: `step(sensors (4, N_INNER_SENSORS)) -> u`, `diag`,
    `reset()`, and `kernel_args()` (the arrays of closedloop.step.ForceCtrl, in its field order).

    kind: an OUTER_KINDS code. gains: a GainSet for the AFSMC / SMC laws (its inner block, if
    any, gives the inner gains); law: the parameter vector of the skyhook / LQR laws
    (outer_laws); inner_gains: (4, N_INNER_GAINS) or (N_INNER_GAINS,) overriding both;
    ideal: u is the force in N (the plant's ideal actuator), else volts.
    """

    def __init__(self, kind: int, *, gains=None, law=None, config=None, ideal: bool = False, inner_gains=None,
                 inner_config: "InnerLoopConfig | None" = None, memory_len: int = 64, c_sky_ns_per_m: float = 0.0,
                 sine_amp_n: float = 0.0, sine_freq_hz: float = 0.0, name: str | None = None):
        from .config import ControllerConfig
        from .gains import CORNER_NAMES, N_GAINS, InnerGains, default_inner_gains

        if kind not in OUTER_KINDS.values():
            raise ConfigError(f"outer law code {kind!r} must be one of {sorted(OUTER_KINDS.values())}")
        self.kind = int(kind)
        self.name = name or next(n for n, v in OUTER_KINDS.items() if v == kind)
        self.config = ControllerConfig() if config is None else config
        self.gains = gains
        g = gains.to_array() if gains is not None else np.zeros((4, N_GAINS))
        if kind in (KIND_AFSMC_OUTER, KIND_SMC_OUTER, KIND_AFSMC_EQ) and gains is None:
            raise ConfigError(f"outer law '{self.name}' needs a gain set")
        modal = kind in (KIND_SKYHOOK, KIND_LQR)
        takes_law = modal or kind == KIND_AFSMC_EQ
        if takes_law and law is None:
            raise ConfigError(f"outer law '{self.name}' needs its parameter vector")
        if inner_gains is None:
            inner_gains = (gains.inner_array() if gains is not None and getattr(gains, "inner", None) is not None
                           else np.array([gi.to_tuple() for gi in default_inner_gains()]))
        ig = np.array(inner_gains, dtype=np.float64)
        if ig.shape == (N_INNER_GAINS,):
            ig = np.tile(ig, (4, 1))
        if ig.shape != (4, N_INNER_GAINS):
            raise ConfigError(f"inner gains must have shape (4, {N_INNER_GAINS}), got {ig.shape}")
        for cname, row in zip(CORNER_NAMES, ig):
            InnerGains.from_dict(dict(zip(InnerGains.keys(), (float(v) for v in row))), cname)  # bounds
        self.inner_gains = ig
        icfg = (inner_config or InnerLoopConfig(h_s=self.config.h_s)).to_array()
        from .outer_laws import new_law_state

        law_state, law_scratch = new_law_state()
        self._args = (
            np.int64(kind), bool(ideal), np.ascontiguousarray(g), self.config.to_array(), np.zeros((4, _ref.N_STATE)),
            np.array([float(c_sky_ns_per_m), float(sine_amp_n), float(sine_freq_hz), 0.0]),
            np.ascontiguousarray(law if takes_law else np.zeros(0), dtype=np.float64), law_state, law_scratch, np.zeros(4),
            ig, icfg, trim_weights(ig, memory_len, self.config.h_s), np.zeros((4, N_ISTATE)),
            np.zeros((4, int(memory_len))), np.zeros(1, dtype=np.int64), np.zeros(4),
        )
        self.ideal = bool(ideal)
        self._u = np.zeros(4)
        self._diag = np.zeros((4, _ref.N_DIAG))
        self._initial = [a.copy() if isinstance(a, np.ndarray) else a for a in self._args]

    def kernel_outputs(self) -> tuple:
        """(u (4,), diag (4, N_DIAG)): the arrays `step` writes, for a fused caller of the same
        kernel (hil/nodes/ecu_fast.py) to write into, so `diag` reads its last sample."""
        return (self._u, self._diag)

    def kernel_args(self) -> tuple:
        return self._args

    def reset(self) -> None:
        for a, a0 in zip(self._args, self._initial):
            if isinstance(a, np.ndarray):
                a[...] = a0
        self._u[:] = 0.0
        self._diag[:] = 0.0

    def step(self, sensors) -> np.ndarray:
        s = np.ascontiguousarray(sensors, dtype=np.float64)
        if s.shape != (4, N_INNER_SENSORS):
            raise ConfigError(f"the inner force loop reads sensors of shape (4, {N_INNER_SENSORS}) (the corner "
                              f"sensors, then PL and xv), got {s.shape}")
        a = self._args
        step_inner(a[0], a[1], s, *a[2:], self._u, self._diag)
        return self._u.copy()

    @property
    def diag(self) -> np.ndarray:
        return self._diag.copy()
