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
from numba import njit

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


@njit(cache=True)
def jacobian_kernel(p, mode, x0, eps, jac):
    """jac = d(dx)/dx at x0 (u, road, torque 0) by central differences; p, x0, eps float64
    arrays, jac (N_X, N_X) written in place. One compiled loop: from Python the 44 RHS calls
    cost ~1 ms per Jacobian, about as much as a short campaign run's own set-up."""
    n = x0.shape[0]
    zero4 = np.zeros(4)
    zero2 = np.zeros(2)
    xp = np.empty(n)
    xm = np.empty(n)
    dxp = np.empty(n)
    dxm = np.empty(n)
    for i in range(n):
        for k in range(n):
            xp[k] = x0[k]
            xm[k] = x0[k]
        xp[i] += eps[i]
        xm[i] -= eps[i]
        model.rhs(xp, zero4, zero4, zero4, zero2, p, mode, dxp)
        model.rhs(xm, zero4, zero4, zero4, zero2, p, mode, dxm)
        for k in range(n):
            jac[k, i] = (dxp[k] - dxm[k]) / (2.0 * eps[i])


def jacobian(p: np.ndarray, mode: int, x0: np.ndarray | None = None) -> np.ndarray:
    """d(dx)/dx (N_X, N_X) at x0 (default: rest), u = 0, road and torque 0, by central differences."""
    p = np.ascontiguousarray(p, dtype=np.float64)
    x0 = np.zeros(model.N_X) if x0 is None else np.ascontiguousarray(x0, dtype=np.float64)
    jac = np.zeros((model.N_X, model.N_X))
    jacobian_kernel(p, np.int64(mode), x0, _EPS, jac)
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
def _analyse(p_bytes: bytes, mode: int, h_s: float, rest_only: bool = False) -> tuple[float, float, str] | None:
    p = np.frombuffer(p_bytes, dtype=np.float64)
    points = [np.zeros(model.N_X)]
    if mode == model.ACT_HYDRAULIC and not rest_only:
        relief = np.zeros(model.N_X)
        relief[model.X_PL:model.X_PL + 4] = p[model.P_PSUP] + 2.0 * p[model.P_RELIEF_BAND]
        points.append(relief)
    worst = None
    for x0 in points:
        jac = jacobian(p, mode, x0)
        lam = np.linalg.eigvals(jac)
        amp = rk4_amplification(lam * h_s)
        # modes with Re lambda > 0 are the vehicle's own instability: not the integrator's business
        bad = (amp > 1.0 + AMPLIFICATION_TOL) & ~(lam.real > 1e-9 * np.abs(lam) + 1e-9)
        if not bad.any():
            continue  # the common case: eigenvalues only (the vectors cost 3x more)
        lam, vec = np.linalg.eig(jac)
        amp = rk4_amplification(lam * h_s)
        bad = (amp > 1.0 + AMPLIFICATION_TOL) & ~(lam.real > 1e-9 * np.abs(lam) + 1e-9)
        if not bad.any():
            continue  # eig's eigenvalues may differ from eigvals' in the last bits
        k = int(np.argmax(np.where(bad, amp, -1.0)))
        if worst is None or amp[k] > worst[0]:
            # the state the mode lives in: its largest eigenvector component, each state scaled
            # by its difference step (a proxy of its scale) so metres and pascals compare
            state = model.STATE_NAMES[int(np.argmax(np.abs(vec[:, k]) / _EPS))].removesuffix("_dot")
            worst = (float(amp[k]), float(abs(lam[k])), _step_limit(lam[k], h_s), state)
    if worst is None:
        return None
    _, mag, h_max, state = worst
    return mag, h_max, state


def unstable_mode(p: np.ndarray, mode: int, h_s: float, *, rest_only: bool = False) -> tuple[float, float, str] | None:
    """None if RK4 at step h_s integrates every non-growing mode of the plant (mode: an ACT_*
    code) without growth; else (|lambda| in 1/s, the largest stable step in s, the state the
    fastest offending mode lives in). `rest_only`: the rest point only, without the relief
    valves' linear part (what the paired step of plant.model sees: it is never taken with a
    load pressure near supply)."""
    p = np.ascontiguousarray(p, dtype=np.float64)
    return _analyse(p.tobytes(), int(mode), float(h_s), bool(rest_only))
