"""Is the plant's explicit RK4 sub-step stable for this vehicle? (issue 14)

The plant integrates with classical RK4 at a fixed sub-step h (0.1 ms by default). RK4 is explicit:
a linear mode with eigenvalue lambda is integrated without growth only if |R(lambda h)| <= 1, with
R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24 its stability polynomial (on the negative real axis down to
z = -2.785, on the imaginary axis up to |z| = 2 sqrt 2). A vehicle whose fastest mode leaves that
region (a 1e12 N/m tyre: omega = 1.6e5 rad/s, omega h = 16) used to blow up to NaN; since the bump
stops and tyre lift-off bound the contact forces, such a run chatters against the lift-off clamp,
stays finite and ends with plausible-looking nonsense. So the run is refused before it starts.

What is checked: the eigenvalues of the plant linearised at rest on a flat road with zero command,
in the run's actuator mode (the Jacobian of plant.model.rhs by central differences; at rest every
limiting term -- stops, lift-off, relief -- is inactive and the friction is inside its smooth band),
and for the hydraulic actuator also with every load pressure inside the relief valves' linear part
(|PL| = Psup + 2 band: the relief rate g adds to the leakage there).
Modes with a positive real part are the vehicle's own instability (a negative spring), not the
integrator's: they are left to diverge and be reported as they do. Not checked: stiffening in
contact (a bump stop's cubic term reaches the default RK4 limit only at metres of penetration) and
the controller's own dynamics (they act at the 1 ms sample, not the sub-step).
"""

from __future__ import annotations

import functools

import numpy as np

from . import model

#: |R(z)| above 1 by less than this is rounding in the Jacobian, not growth.
AMPLIFICATION_TOL = 1e-9
#: Step of the central differences, per state kind (m, rad, m/s, rad/s, Pa, m of spool travel):
#: small against each state's scale, large against its rounding, and small enough that no
#: limiting term switches inside +-eps (a tyre of up to ~3e13 N/m stays below its static load at
#: 1e-10 m; a one-sided difference through the lift-off clamp would report half the stiffness).
_EPS = np.array([1e-10] * 7 + [1e-8] * 7 + [1.0] * 4 + [1e-10] * 4)


def rk4_amplification(z: np.ndarray | complex) -> np.ndarray:
    """|R(z)| of classical RK4 (Horner)."""
    z = np.asarray(z, dtype=np.complex128)
    return np.abs(1.0 + z * (1.0 + z * (0.5 + z * (1.0 / 6.0 + z / 24.0))))


def jacobian(p: np.ndarray, mode: int, x0: np.ndarray | None = None) -> np.ndarray:
    """d(dx)/dx (N_X, N_X) at x0 (default: rest), u = 0, road and torque 0, by central differences."""
    p = np.ascontiguousarray(p, dtype=np.float64)
    x0 = np.zeros(model.N_X) if x0 is None else np.asarray(x0, dtype=np.float64)
    zero4, zero2 = np.zeros(4), np.zeros(2)
    dxp, dxm = np.zeros(model.N_X), np.zeros(model.N_X)
    jac = np.zeros((model.N_X, model.N_X))
    for i in range(model.N_X):
        xp, xm = x0.copy(), x0.copy()
        xp[i] += _EPS[i]
        xm[i] -= _EPS[i]
        model.rhs(xp, zero4, zero4, zero4, zero2, p, np.int64(mode), dxp)
        model.rhs(xm, zero4, zero4, zero4, zero2, p, np.int64(mode), dxm)
        jac[:, i] = (dxp - dxm) / (2.0 * _EPS[i])
    return jac


def _step_limit(lam: complex, h_s: float) -> float:
    """The largest step (<= 1e3 h) at which lam h is still in RK4's region, by bisection along
    the ray from 0 (the region is star-shaped along every ray of the left half-plane we meet)."""
    if rk4_amplification(lam * 1e3 * h_s) <= 1.0 + AMPLIFICATION_TOL:
        return 1e3 * h_s
    lo, hi = 0.0, 1e3 * h_s
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if rk4_amplification(lam * mid) <= 1.0 + AMPLIFICATION_TOL:
            lo = mid
        else:
            hi = mid
    return lo


@functools.lru_cache(maxsize=256)
def _analyse(p_bytes: bytes, mode: int, h_s: float) -> tuple[float, float, str] | None:
    p = np.frombuffer(p_bytes, dtype=np.float64)
    points = [np.zeros(model.N_X)]
    if mode == model.ACT_HYDRAULIC:
        relief = np.zeros(model.N_X)
        relief[model.X_PL:model.X_PL + 4] = p[model.P_PSUP] + 2.0 * p[model.P_RELIEF_BAND]
        points.append(relief)
    pairs = [np.linalg.eig(jacobian(p, mode, x0)) for x0 in points]
    lam = np.concatenate([a for a, _ in pairs])
    vec = np.concatenate([b for _, b in pairs], axis=1)
    worst = None
    for k, lk in enumerate(lam):
        if lk.real > 1e-9 * abs(lk) + 1e-9:
            continue  # the vehicle's own instability: not the integrator's business
        amp = float(rk4_amplification(lk * h_s))
        if amp > 1.0 + AMPLIFICATION_TOL and (worst is None or amp > worst[0]):
            # the state the mode lives in: its largest eigenvector component, each state scaled
            # by its difference step (a proxy of its scale) so metres and pascals compare
            state = model.STATE_NAMES[int(np.argmax(np.abs(vec[:, k]) / _EPS))].removesuffix("_dot")
            worst = (amp, abs(lk), _step_limit(lk, h_s), state)
    if worst is None:
        return None
    amp, mag, h_max, state = worst
    return mag, h_max, state


def unstable_mode(p: np.ndarray, mode: int, h_s: float) -> tuple[float, float, str] | None:
    """None if RK4 at step h_s integrates every non-growing mode of the plant (mode: an ACT_*
    code) without growth; else (|lambda| in 1/s, the largest stable step in s, the state the
    fastest offending mode lives in)."""
    p = np.ascontiguousarray(p, dtype=np.float64)
    return _analyse(p.tobytes(), int(mode), float(h_s))
