"""Float64 reference of the controller firmware: AFSMC or SMC outer loop + FOPID force loop.

One kernel, `step_kernel`, advances all four corners by one 1 kHz sample from that sample's sensor
values. Per corner it runs these stages in this order (docs/controller.md gives the equations
and the exact expression order; the fixed-point twin mirrors them one for one):

 1. input scaling     x_i = clip(signal_i / scale_i, +-clip)            (fuzzy.scale_clip)
 2. memberships       m_ik = exp(-((x_i - c_k) / w)^2)                   (fuzzy.memberships)
 3. normalisation     nu_ik = m_ik / sum_k m_ik                          (fuzzy.normalise)
 4. xi^T xi           xi2 = prod_i sum_k nu_ik^2: stages 2-4 by one exp per input on the
                      uniform grid of centres (fuzzy.xi2_grid; fuzzy.xi2_factorised is the
                      stage-by-stage form the fixed-point twin mirrors)
 5. surface           s = Zj' + c Zj                                     (surface)
 6. adaptive law      Fd uses phi_hat[k]; then
                      phi_hat[k+1] = phi_hat[k] + h ((gamma/2) s^2 xi2 - 2 mu phi_hat[k])
 7. Fd                AFSMC: Msj (-0.5 s phi_hat[k] xi2 - c Zj' - mu s)  (fd_afsmc)
                      SMC:   Msj (-c Zj' - K sat(s / Phi))               (fd_smc)
 8. force error       e = (Fd - Fj) / Fref
 9. GL operators      e pushed into the corner's history, D^-lambda e and D^eta e over the
                      last L samples in the same pass                   (fractional.gl_step)
10. FOPID             u = Kp e + clamp(Ki D^-lambda e, +-Iclamp) + Kd D^eta e
11. saturation        |u| <= u_max

SMC skips stages 1-4 and 6. KIND_PASSIVE writes u = 0 and touches no state.
KIND_AFSMC_BRUTE is the reference-only check: stage 4 by the 625-rule sum (not in firmware).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from . import fuzzy
from .config import (
    C_CLIP,
    C_H,
    C_ICLAMP,
    C_INV_FREF,
    C_INV_SCALE,
    C_MSJ,
    C_UMAX,
    N_CFG,  # noqa: F401  (re-exported for the fused loops)
    ControllerConfig,
)
from afsmc_common import ConfigError
from .fractional import OP_DERIVATIVE, OP_INTEGRAL, gl_step, gl_weights
from .gains import (
    CORNER_NAMES,
    G_C,
    G_ETA,
    G_GAMMA,
    G_K,
    G_KD,
    G_KI,
    G_KP,
    G_LAMBDA,
    G_MU,
    G_PHI,
    N_GAINS,
    GainSet,
    default_gains,
)

# Sensor columns (docs/architecture.md, "Sensor vector").
S_Z = 0  # body displacement at the corner Zj, m
S_ZD = 1  # its rate Zj', m/s
S_W = 2  # wheel displacement Wj, m
S_WD = 3  # its rate Wj', m/s
S_F = 4  # actuator force Fj, N
N_SENSORS = 5

KIND_PASSIVE = 0
KIND_SMC = 1
KIND_AFSMC = 2
KIND_AFSMC_BRUTE = 3  # reference-only: the 625-rule xi^T xi
KIND_NAMES = {"passive": KIND_PASSIVE, "smc": KIND_SMC, "afsmc": KIND_AFSMC, "afsmc-brute": KIND_AFSMC_BRUTE}

# Per-corner persistent state.
ST_PHI = 0  # phi_hat for the next sample
N_STATE = 1

# Per-corner diagnostics of the last sample (all zero for passive).
D_FD = 0  # desired force Fd, N
D_S = 1  # sliding surface s, m/s
D_PHI = 2  # phi_hat used in this sample's Fd (before the update); 0 for SMC
D_XI2 = 3  # xi^T xi; 0 for SMC
D_E = 4  # normalised force error e = (Fd - F) / Fref
D_U = 5  # valve command after saturation, V
D_U_UNSAT = 6  # Kp e + clamped integral + derivative, before saturation, V
D_UP = 7  # Kp e, V
D_UI = 8  # Ki D^-lambda e after its clamp, V
D_UD = 9  # Kd D^eta e, V
N_DIAG = 10
DIAG_COLUMNS = {
    "fd_n": D_FD,
    "s_mps": D_S,
    "phi_hat": D_PHI,
    "xi2": D_XI2,
    "force_error": D_E,
    "u_v": D_U,
    "u_unsat_v": D_U_UNSAT,
    "u_p_v": D_UP,
    "u_i_v": D_UI,
    "u_d_v": D_UD,
}


@njit(cache=True, inline="always")
def clamp(v, limit):
    if v > limit:
        return limit
    if v < -limit:
        return -limit
    return v


@njit(cache=True)
def surface(z, zd, c):
    """Stage 5: s = Zj' + c Zj (desired state 0, so e = Zj)."""
    return zd + c * z


@njit(cache=True)
def fd_afsmc(s, zd, phi, xi2, c, mu, msj):
    """Stage 7, AFSMC (eq. 27): Msj (-0.5 s phi_hat xi2 - c Zj' - mu s)."""
    adapt = ((0.5 * s) * phi) * xi2
    return msj * (((-adapt) - c * zd) - mu * s)


@njit(cache=True)
def adapt_phi(phi, s, xi2, gamma, mu, h):
    """Stage 6 (eq. 22, kappa = 2 mu / gamma), forward Euler: the next sample's phi_hat."""
    rate = ((0.5 * gamma) * (s * s)) * xi2 - (2.0 * mu) * phi
    return phi + h * rate


@njit(cache=True)
def fd_smc(s, zd, c, k, phi_bl, msj):
    """Stage 7, SMC baseline: Msj (-c Zj' - K sat(s / Phi))."""
    return msj * ((-(c * zd)) - k * clamp(s / phi_bl, 1.0))


# _nrt=False: allocation-free, so no reference counting of its nine array arguments per call
# (docs/performance.md, "Where a closed-loop sample goes"; as plant/model.py _OPTS).
@njit(cache=True, _nrt=False)
def step_kernel(kind, sensors, gains, cfg, gl_w, state, hist, pos, u_out, diag):
    """Advance the four corners by one sample; writes u_out (4,) and diag (4, N_DIAG)."""
    if kind == KIND_PASSIVE:
        for c in range(4):
            u_out[c] = 0.0
            for d in range(diag.shape[1]):
                diag[c, d] = 0.0
        return
    h = cfg[C_H]
    msj = cfg[C_MSJ]
    inv_fref = cfg[C_INV_FREF]
    u_max = cfg[C_UMAX]
    i_clamp = cfg[C_ICLAMP]
    # Two passes over the corners, the same operations per corner as one: the four corners' outer
    # laws are independent chains (the fuzzy basis, a division, the adaptive law) that the CPU
    # overlaps when they are not separated by the GL loops.
    for c in range(4):
        z = sensors[c, S_Z]
        zd = sensors[c, S_ZD]
        slope = gains[c, G_C]
        s = surface(z, zd, slope)
        if kind == KIND_SMC:
            phi = 0.0
            xi2 = 0.0
            fd = fd_smc(s, zd, slope, gains[c, G_K], gains[c, G_PHI], msj)
        else:
            clip = cfg[C_CLIP]
            x0 = fuzzy.scale_clip(z, cfg[C_INV_SCALE + S_Z], clip)
            x1 = fuzzy.scale_clip(zd, cfg[C_INV_SCALE + S_ZD], clip)
            x2 = fuzzy.scale_clip(sensors[c, S_W], cfg[C_INV_SCALE + S_W], clip)
            x3 = fuzzy.scale_clip(sensors[c, S_WD], cfg[C_INV_SCALE + S_WD], clip)
            if kind == KIND_AFSMC_BRUTE:
                xi2 = fuzzy.xi2_brute(x0, x1, x2, x3)
            else:
                xi2 = fuzzy.xi2_grid(x0, x1, x2, x3)
            mu = gains[c, G_MU]
            phi = state[c, ST_PHI]
            fd = fd_afsmc(s, zd, phi, xi2, slope, mu, msj)
            state[c, ST_PHI] = adapt_phi(phi, s, xi2, gains[c, G_GAMMA], mu, h)
        e = (fd - sensors[c, S_F]) * inv_fref
        diag[c, D_FD] = fd
        diag[c, D_S] = s
        diag[c, D_PHI] = phi
        diag[c, D_XI2] = xi2
        diag[c, D_E] = e
    for c in range(4):
        e = diag[c, D_E]
        d_int, d_der = gl_step(gl_w, c, hist, e)
        up = gains[c, G_KP] * e
        ui = clamp(gains[c, G_KI] * d_int, i_clamp)
        ud = gains[c, G_KD] * d_der
        u_unsat = (up + ui) + ud
        u = clamp(u_unsat, u_max)
        u_out[c] = u
        diag[c, D_U] = u
        diag[c, D_U_UNSAT] = u_unsat
        diag[c, D_UP] = up
        diag[c, D_UI] = ui
        diag[c, D_UD] = ud


def gl_weight_table(gains_array: np.ndarray, memory_len: int, h_s: float) -> np.ndarray:
    """(4, 2, L) GL weights of each corner's D^-lambda and D^eta, h^-a folded in."""
    g = np.asarray(gains_array, dtype=np.float64)
    if g.shape != (4, N_GAINS):
        raise ConfigError(f"gain array must have shape (4, {N_GAINS}), got {g.shape}")
    w = np.zeros((4, 2, int(memory_len)))
    for c in range(4):
        w[c, OP_INTEGRAL] = gl_weights(-g[c, G_LAMBDA], memory_len, h_s)
        w[c, OP_DERIVATIVE] = gl_weights(g[c, G_ETA], memory_len, h_s)
    return w


def _kind_code(kind) -> int:
    if isinstance(kind, str):
        if kind not in KIND_NAMES:
            raise ConfigError(f"controller kind '{kind}' must be one of {', '.join(KIND_NAMES)}")
        return KIND_NAMES[kind]
    if isinstance(kind, (int, np.integer)) and not isinstance(kind, bool) and int(kind) in KIND_NAMES.values():
        return int(kind)
    raise ConfigError(f"controller kind {kind!r} must be one of {', '.join(KIND_NAMES)} (or a KIND_* code)")


class ReferenceController:
    """The float reference of the four-corner controller, one `step` per 1 ms sample.

    `gains`: a GainSet (its `controller` must match the kind; None -> the default gains of the
    kind, ignored for passive). `kind`: "afsmc" | "smc" | "passive" | "afsmc-brute" or a KIND_*
    code; None -> `gains.controller`. `config`: ControllerConfig (None -> defaults).
    """

    def __init__(self, gains: GainSet | None = None, kind=None, config: ControllerConfig | None = None):
        if kind is None:
            if gains is None:
                raise ConfigError("ReferenceController needs gains or a kind")
            kind = gains.controller if isinstance(gains, GainSet) else None
        code = _kind_code(kind)
        self.kind_code = code
        self.name = next(n for n, v in KIND_NAMES.items() if v == code)
        config = ControllerConfig() if config is None else config
        if not isinstance(config, ControllerConfig):
            raise ConfigError(f"config must be a ControllerConfig, got {type(config).__name__}")
        self.config = config
        gain_kind = {KIND_SMC: "smc", KIND_AFSMC: "afsmc", KIND_AFSMC_BRUTE: "afsmc"}.get(code)
        if gain_kind is None:
            self.gains = gains
            self._gains = np.zeros((4, N_GAINS))
        else:
            if gains is None:
                gains = default_gains(gain_kind)
            if not isinstance(gains, GainSet):
                raise ConfigError(f"gains must be a GainSet, got {type(gains).__name__}")
            if gains.controller != gain_kind:
                raise ConfigError(f"gains are for controller '{gains.controller}', but the kind is '{self.name}'")
            self.gains = gains
            self._gains = gains.to_array()
        n_mem = config.memory_len
        self._cfg = config.to_array()
        self._gl_w = gl_weight_table(self._gains, n_mem, config.h_s)
        self._state = np.zeros((4, N_STATE))
        self._hist = np.zeros((4, n_mem))
        self._pos = np.zeros(1, dtype=np.int64)
        self._u = np.zeros(4)
        self._diag = np.zeros((4, N_DIAG))
        self._sensors = np.zeros((4, N_SENSORS))

    def reset(self) -> None:
        """Back to the power-on state: phi_hat = 0, empty error history."""
        self._state[:] = 0.0
        self._hist[:] = 0.0
        self._pos[0] = 0
        self._u[:] = 0.0
        self._diag[:] = 0.0

    def step(self, sensors) -> np.ndarray:
        """One sample: sensors (4, 5) [Zj, Zj', Wj, Wj', Fj] per corner -> valve volts (4,)."""
        s = np.asarray(sensors, dtype=np.float64)
        if s.shape != (4, N_SENSORS):
            raise ConfigError(f"sensors must have shape (4, {N_SENSORS}), got {s.shape}")
        if not np.isfinite(s).all():
            c, col = np.argwhere(~np.isfinite(s))[0]
            names = ("Z", "Zd", "W", "Wd", "F")
            raise ConfigError(f"sensor {names[col]} of corner {CORNER_NAMES[c]} is {s[c, col]!r}; sensors must be finite")
        self._sensors[...] = s
        step_kernel(self.kind_code, self._sensors, *self.kernel_args(), self._u, self._diag)
        return self._u.copy()

    @property
    def diag(self) -> np.ndarray:
        """(4, N_DIAG) diagnostics of the last sample (a copy); columns in DIAG_COLUMNS."""
        return self._diag.copy()

    @property
    def phi_hat(self) -> np.ndarray:
        """(4,) the adaptive estimate the next sample will use."""
        return self._state[:, ST_PHI].copy()

    def kernel_outputs(self) -> tuple:
        """(u (4,), diag (4, N_DIAG)): the arrays `step` writes, for a fused caller of the same
        kernel (hil/nodes/ecu_fast.py) to write into, so `diag` reads its last sample."""
        return (self._u, self._diag)

    def kernel_args(self) -> tuple:
        """(gains, cfg, gl_w, state, hist, pos): the controller's own arrays, for a fused loop
        calling `step_kernel(kind_code, sensors, *kernel_args(), u_out, diag)`; the loop mutates them."""
        return (self._gains, self._cfg, self._gl_w, self._state, self._hist, self._pos)
