"""The plant kernels (plant/model.py) against checks that do not use them.

The reference right-hand side below is written from /work/shared/spec/MODEL.md section 1 with
numpy and math only: the corner transform T as a hand-typed matrix, libm's sin for the friction,
the parameters read by name from VehicleParams (not through the packed vector the kernels use).
Trajectories are checked against SciPy's DOP853 on that reference, linear modes against mass and
stiffness matrices assembled by hand, and energy conservation against closed-form energies.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import eig, eigh

from plant import limits, model, sim
from plant.params import P_CT, P_KT, P_LOAD, P_STOP_JOUNCE, P_STOP_REBOUND, VehicleParams
from plant.sim import Excitation, make_excitation, simulate

N_X = 22
DEFAULT = VehicleParams()
UNBOUNDED = DEFAULT.replace(relief_rate_per_s=0.0)  # the paper's actuator: no pressure limit


# ---------------------------------------------------------------- independent reference model
class Ref:
    """MODEL.md section 1, literally. Corner order FL, FR, RR, RL."""

    def __init__(self, v: VehicleParams):
        h = 0.5 * v.track_width_m
        a, b = v.cg_to_front_m, v.cg_to_rear_m
        self.T = np.array([[1.0, -h, a], [1.0, h, a], [1.0, h, -b], [1.0, -h, -b]])
        self.Minv = 1.0 / np.array([v.sprung_mass_kg, v.roll_inertia_kgm2, v.pitch_inertia_kgm2])
        f, r = "front", "rear"
        self.ks = np.array([getattr(v, f"spring_{s}_n_per_m") for s in (f, f, r, r)])
        self.cs = np.array([getattr(v, f"damper_{s}_ns_per_m") for s in (f, f, r, r)])
        self.mu = np.array([getattr(v, f"unsprung_{s}_kg") for s in (f, f, r, r)])
        self.kt = np.full(4, v.tyre_stiffness_n_per_m)
        self.ct = np.full(4, v.tyre_damping_ns_per_m)
        # Static tyre loads from the mass distribution (typed here, not VehicleParams'): each front
        # tyre carries half of Ms g b / (a + b), each rear half of Ms g a / (a + b), plus its wheel.
        g = 9.80665
        axle = v.sprung_mass_kg * g * np.array([b, b, a, a]) / (a + b)
        self.load = 0.5 * axle + self.mu * g
        self.v = v

    def stop(self, dl, dv):
        """Bump/rebound stop force per corner (Fk's sign): past the contact travel, penetration e,
        k e + k3 e^3 + c e e' and never pulling (docs/model.md, "Bump stops and tyre lift-off")."""
        v = self.v
        out = np.zeros(4)
        for j in range(4):
            if dl[j] > v.bump_stop_rebound_m:
                e, e_dot, sign = dl[j] - v.bump_stop_rebound_m, dv[j], 1.0
            elif dl[j] < -v.bump_stop_jounce_m:
                e, e_dot, sign = -v.bump_stop_jounce_m - dl[j], -dv[j], -1.0
            else:
                continue
            f = v.bump_stop_stiffness_n_per_m * e + v.bump_stop_cubic_n_per_m3 * e**3 + v.bump_stop_damping_ns_per_m2 * e * e_dot
            out[j] = sign * max(f, 0.0)
        return out

    def rhs(self, x, u, r, rd, tq, actuated):
        v = self.v
        q, w, qd, wd = x[0:3], x[3:7], x[7:10], x[10:14]
        pl, xv = x[14:18], x[18:22]
        dl = self.T @ q - w
        dv = self.T @ qd - wd
        fk = self.ks * dl + v.nonlinearity * self.ks * dl**3 + self.stop(dl, dv)
        fc = self.cs * dv + v.nonlinearity * self.cs * dv**2 * np.sign(dv)
        dx = np.zeros(N_X)
        if actuated == 2:  # ideal force actuator: F = u, PL and xv frozen
            F = np.asarray(u, dtype=float)
        elif actuated:
            ffr = np.array(
                [
                    v.friction_n * math.copysign(1.0, d) if abs(d) >= 0.01 else v.friction_n * math.sin(math.pi * d / 0.02)
                    for d in dv
                ]
            )
            F = v.piston_area_m2 * pl - ffr
            rad = np.maximum(v.supply_pressure_pa - np.sign(xv) * pl, 0.0)
            dx[14:18] = (
                -v.oil_sigma * v.piston_area_m2 * dv - v.leak_beta_per_s * pl + v.flow_gamma * xv * np.sqrt(rad)
            )
            # relief past |PL| = Psup (docs/model.md "Bounded actuator"): g sgn(PL) H(|PL| - Psup),
            # H(s) = s^2 / (2 band) on [0, band], s - band / 2 above
            over = np.abs(pl) - v.supply_pressure_pa
            band = v.relief_band_pa
            hinge = np.where(over <= 0.0, 0.0, np.where(over < band, over**2 / (2.0 * band), over - band / 2.0))
            dx[14:18] -= v.relief_rate_per_s * np.sign(pl) * hinge
            dx[18:22] = (v.valve_gain_m_per_v * np.asarray(u) - xv) / v.valve_tau_s
        else:
            F = np.zeros(4)
        fs = -fk - fc + F
        dx[0:3] = qd
        dx[3:7] = wd
        dx[7:10] = self.Minv * (self.T.T @ fs + np.array([0.0, tq[0], tq[1]]))
        # the ground pushes with static load + dynamic term, and cannot pull (lift-off)
        ground = np.maximum(self.load - self.kt * (w - r) - self.ct * (wd - rd), 0.0)
        dx[10:14] = (ground - self.load + fk + fc - F) / self.mu
        return dx

    def outputs(self, x, u, r, rd, tq, actuated):
        """[Zc'', roll'', pitch'', Z1..4, Z1''..4'', F1..4] (F from the same formula as rhs)."""
        dx = self.rhs(x, u, r, rd, tq, actuated)
        v = self.v
        dv = self.T @ x[7:10] - x[10:14]
        if actuated == 2:
            F = np.asarray(u, dtype=float)
        elif actuated:
            ffr = [v.friction_n * math.sin(math.pi * min(max(d, -0.01), 0.01) / 0.02) for d in dv]
            F = v.piston_area_m2 * x[14:18] - np.array(ffr)
        else:
            F = np.zeros(4)
        return np.concatenate([dx[7:10], self.T @ x[0:3], self.T @ dx[7:10], F])


def random_states(rng, n):
    scale = np.r_[[0.05, 0.02, 0.02], [0.03] * 4, [0.5, 0.2, 0.2], [1.0] * 4, [5e6] * 4, [1e-3] * 4]
    xs = rng.normal(size=(n, N_X)) * scale
    xs[::3, 7:14] *= 0.005  # a third of them inside the friction's sine region
    xs[1::7, 14:18] = rng.choice([-3.0, 3.0], size=(len(xs[1::7]), 4)) * 1.0e7  # past supply pressure
    return xs


# ---------------------------------------------------------------- the rhs itself
@pytest.mark.parametrize("actuated", [True, False, model.ACT_FORCE])
def test_rhs_equals_reference_to_round_off(actuated):
    rng = np.random.default_rng(11)
    ref = Ref(DEFAULT)
    p = DEFAULT.to_array()
    got, want, lifted, in_stop = [], [], [], []
    for x in random_states(rng, 1500):
        u = rng.normal(size=4) * 5.0
        r, rd, tq = rng.normal(size=4) * 0.05, rng.normal(size=4), rng.normal(size=2) * 300.0
        dx = np.full(N_X, np.nan)
        model.rhs(x, u, r, rd, tq, p, actuated, dx)
        got.append(dx)
        want.append(ref.rhs(x, u, r, rd, tq, actuated))
        lifted.append(ref.load - ref.kt * (x[3:7] - r) - ref.ct * (x[10:14] - rd) < 0.0)
        dl = ref.T @ x[0:3] - x[3:7]
        in_stop.append(np.sign(dl) * (np.abs(dl) > 0.1))  # +1 rebound, -1 jounce (both 0.10 m)
    got, want = np.array(got), np.array(want)
    scale = np.abs(want).max(axis=0)  # each component's size over the batch
    scale[scale == 0.0] = 1.0
    err = np.abs(got - want) / scale
    assert err.max() < 1e-14, f"worst component {STATE(err.max(axis=0).argmax())}: {err.max():.2e}"
    if actuated is not True:
        assert np.all(got[:, 14:] == 0.0)  # passive and ideal force: PL and xv frozen
    # the batch covers the travel limits: stops either way and lifted tyres, and states with neither
    lifted, in_stop = np.array(lifted), np.array(in_stop)
    assert 0.05 < lifted.mean() < 0.5
    assert 0.02 < (in_stop > 0).mean() < 0.3 and 0.02 < (in_stop < 0).mean() < 0.3


def STATE(i):
    return model.STATE_NAMES[i]


@pytest.mark.parametrize("actuated", [True, False, model.ACT_FORCE])
def test_sample_outputs_equal_reference(actuated):
    rng = np.random.default_rng(5)
    ref = Ref(DEFAULT)
    p = DEFAULT.to_array()
    got, want = [], []
    for x in random_states(rng, 400):
        u, r, rd, tq = rng.normal(size=4), rng.normal(size=4) * 0.05, rng.normal(size=4), rng.normal(size=2) * 300
        out, dx = np.full(model.N_SAMPLE_OUT, np.nan), np.zeros(N_X)
        model.sample_outputs(x, u, r, rd, tq, p, actuated, dx, out)
        got.append(out)
        want.append(ref.outputs(x, u, r, rd, tq, actuated))
    got, want = np.array(got), np.array(want)
    scale = np.abs(want).max(axis=0)
    scale[scale == 0.0] = 1.0
    assert (np.abs(got - want) / scale).max() < 1e-14


def test_friction_sine_polynomial_is_accurate():
    # The kernel evaluates eq. 10's sine by a polynomial; the reference is numpy's sine in x87
    # extended precision (64-bit mantissa), so its own error (~1e-19) does not count.
    s = np.linspace(-1.0, 1.0, 200001)[1:-1]
    got = np.array([model._sin_half_pi(v) for v in s])
    pi_ld = np.longdouble("3.14159265358979323846264338327950288")
    want = np.sin(pi_ld / 2 * s.astype(np.longdouble))
    assert np.finfo(np.longdouble).nmant >= 63, "needs x87 extended precision"
    err = np.abs(got.astype(np.longdouble) - want)
    eps = np.finfo(float).eps
    nonzero = want != 0
    assert float(err.max()) <= 1.25 * eps
    assert float((err[nonzero] / np.abs(want[nonzero])).max()) <= 2.0 * eps
    assert got[s == 0.0] == 0.0


def test_friction_force_is_eq10():
    p = DEFAULT.to_array()
    psi = DEFAULT.friction_n
    # outside the band: exactly psi sgn(dv)
    for dv in (0.01, 0.0100001, 0.3, 7.0):
        assert model.friction_force(dv, p) == psi
        assert model.friction_force(-dv, p) == -psi
    # inside: psi sin(pi dv / 0.02) to round-off (polynomial, libm, two products: < 4 ulp of psi)
    dv = np.linspace(-0.01, 0.01, 20001)[1:-1]
    got = np.array([model.friction_force(d, p) for d in dv])
    want = psi * np.sin(np.pi * dv / 0.02)
    assert np.abs(got - want).max() <= 4 * np.spacing(psi)
    assert model.friction_force(0.0, p) == 0.0
    np.testing.assert_array_equal(got, -np.array([model.friction_force(-d, p) for d in dv]))  # odd


def test_corner_kinematics_and_actuator_force():
    rng = np.random.default_rng(2)
    ref = Ref(DEFAULT)
    p = DEFAULT.to_array()
    for x in random_states(rng, 50):
        for j in range(4):
            z, zd, dl, dv, cr, cp = model.corner_kinematics(x, p, j)
            np.testing.assert_allclose([cr, cp], ref.T[j, 1:], rtol=0, atol=0)
            np.testing.assert_allclose(z, ref.T[j] @ x[0:3], rtol=1e-14, atol=1e-17)
            np.testing.assert_allclose(zd, ref.T[j] @ x[7:10], rtol=1e-14, atol=1e-17)
            np.testing.assert_allclose(dl, ref.T[j] @ x[0:3] - x[3 + j], rtol=1e-13, atol=1e-16)
            np.testing.assert_allclose(dv, ref.T[j] @ x[7:10] - x[10 + j], rtol=1e-13, atol=1e-16)
            fr = DEFAULT.friction_n * math.sin(math.pi * min(max(dv, -0.01), 0.01) / 0.02)
            want = DEFAULT.piston_area_m2 * x[14 + j] - fr
            assert abs(model.actuator_force(x, p, j, dv) - want) <= 1e-15 * max(abs(want), 1.0)


@pytest.mark.parametrize("xv_sign", [1.0, -1.0])
def test_radicand_clamp_past_supply_pressure(xv_sign):
    # PL beyond supply on the side the spool opens: no flow (sqrt of a clamped radicand), no NaN.
    # (The paper's unbounded model: with the relief on PL would also be bled back, tested below.)
    v = UNBOUNDED
    p = v.to_array()
    x = np.zeros(N_X)
    x[14:18] = xv_sign * 2.5 * v.supply_pressure_pa
    x[18:22] = xv_sign * 1e-3
    x[10] = 0.02  # wheel 1 moving: dv = -0.02
    dx = np.zeros(N_X)
    model.rhs(x, np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(2), p, True, dx)
    assert np.all(np.isfinite(dx))
    dv = np.array([-0.02, 0.0, 0.0, 0.0])
    want = -v.oil_sigma * v.piston_area_m2 * dv - v.leak_beta_per_s * x[14:18]  # flow term is 0
    np.testing.assert_allclose(dx[14:18], want, rtol=1e-15)
    # the other side of the spool still flows: radicand Psup + |PL| > 0
    x[18:22] = -xv_sign * 1e-3
    model.rhs(x, np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(2), p, True, dx)
    flow = -xv_sign * 1e-3 * v.flow_gamma * math.sqrt(3.5 * v.supply_pressure_pa)
    np.testing.assert_allclose(dx[15], -v.leak_beta_per_s * x[15] + flow, rtol=1e-14)


# ---------------------------------------------------------------- trajectories against SciPy
def road_fns(amp=0.02):
    """Smooth, different under each wheel: r_j(t) and r_j'(t), vectorised over t."""
    f = np.array([1.3, 1.9, 2.6, 3.1])
    ph = np.array([0.0, 0.7, 1.9, 2.8])

    def r(t):
        t = np.asarray(t, dtype=float)[..., None]
        return amp * (np.sin(2 * np.pi * f * t + ph) - np.sin(ph)) + 0.3 * amp * np.sin(2 * np.pi * 7.0 * t) ** 3

    def rd(t):
        t = np.asarray(t, dtype=float)[..., None]
        s = np.sin(2 * np.pi * 7.0 * t)
        return amp * 2 * np.pi * f * np.cos(2 * np.pi * f * t + ph) + 0.3 * amp * 3 * s**2 * np.cos(2 * np.pi * 7.0 * t) * 2 * np.pi * 7.0

    return r, rd


def torque_fn(t):
    t = np.asarray(t, dtype=float)[..., None]
    return np.concatenate([400.0 * np.sin(2 * np.pi * 0.8 * t), 900.0 * (1 - np.cos(2 * np.pi * 0.5 * t))], axis=-1)


def make_exc(duration, dt_sub, r, rd, tq=torque_fn):
    t = Excitation.grid(duration, dt_sub)
    return Excitation(dt_sub, np.ascontiguousarray(r(t)), np.ascontiguousarray(rd(t)), np.ascontiguousarray(tq(t)))


def scipy_reference(ref, duration, r, rd, u_samples, actuated, dt_s=1e-3, x0=None):
    """DOP853 on the reference rhs, restarted at every sample so u is piecewise constant."""
    x = np.zeros(N_X) if x0 is None else np.array(x0, dtype=float)
    atol = 1e-13 * np.r_[[1e-2] * 14, [1e6] * 4, [1e-3] * 4]
    n = int(round(duration / dt_s))
    out = np.zeros((n + 1, N_X))
    out[0] = x
    for k in range(n):
        uk = u_samples[k]

        def f(t, y):
            return ref.rhs(y, uk, r(t), rd(t), torque_fn(t), actuated)

        sol = solve_ivp(f, (k * dt_s, (k + 1) * dt_s), x, method="DOP853", rtol=1e-10, atol=atol)
        assert sol.success
        x = sol.y[:, -1]
        out[k + 1] = x
    return out


def relative_error_per_state(got, want):
    peak = np.abs(want).max(axis=0)
    live = peak > 0
    return np.abs(got - want)[:, live].max(axis=0) / peak[live], np.flatnonzero(live)


def valve_command(n, amp, seed=3):
    """Changes every 1 ms sample (piecewise constant): a 3 Hz sine per corner plus noise, V."""
    k = np.arange(n + 1)[:, None] * 1e-3
    return amp * np.sin(2 * np.pi * 3.0 * k + np.arange(4)) + 0.25 * amp * np.random.default_rng(seed).normal(size=(n + 1, 4))


def radicand_over_supply(v, x):
    return (v.supply_pressure_pa - np.sign(x[:, 18:22]) * x[:, 14:18]) / v.supply_pressure_pa


# The actuated runs: eq. 8's flow term has a square-root singularity where the radicand
# Psup - sgn(xv) PL reaches 0 (and is clamped there). Where it stays positive the model is
# smooth and RK4 at 0.1 ms meets 1e-6; through the clamp no fixed-step method keeps 4th order,
# so that case is checked separately (and measured in docs/model.md).
@pytest.mark.parametrize(
    "actuated, road_amp, u_amp",
    [(False, 0.02, 0.0), (True, 0.002, 0.3)],
    ids=["passive", "actuated-smooth"],
)
def test_trajectory_matches_dop853(actuated, road_amp, u_amp):
    duration = 0.6
    r, rd = road_fns(road_amp)
    n = int(round(duration / 1e-3))
    u = valve_command(n, u_amp)
    ref = Ref(DEFAULT)
    want = scipy_reference(ref, duration, r, rd, u, actuated)
    if actuated:
        assert radicand_over_supply(DEFAULT, want).min() > 0.05  # stays in the smooth regime
    res = simulate(DEFAULT, make_exc(duration + 1e-3, 1e-4, r, rd), u_v=u, actuated=actuated)
    assert res.x.shape == (n + 1, N_X)
    err, live = relative_error_per_state(res.x, want)
    assert len(live) == (22 if actuated else 14)
    assert err.max() < 1e-6, f"{model.STATE_NAMES[live[err.argmax()]]}: {err.max():.2e} of its peak"


def test_trajectory_through_the_radicand_clamp_converges():
    duration = 0.4
    r, rd = road_fns(0.005)
    n = int(round(duration / 1e-3))
    u = valve_command(n, 1.0)
    want = scipy_reference(Ref(UNBOUNDED), duration, r, rd, u, True)
    assert radicand_over_supply(UNBOUNDED, want).min() < -0.2  # PL past supply: the clamp acts
    errs = []
    for dt_sub in (1e-4, 1.25e-5):
        res = simulate(UNBOUNDED, make_exc(duration + 1e-3, dt_sub, r, rd), u_v=u, actuated=True)
        assert np.all(np.isfinite(res.x))
        errs.append(relative_error_per_state(res.x, want)[0].max())
    assert errs[0] < 1e-4
    # crossing the singularity costs the order: measured about first order (x7 for an 8x step)
    assert errs[1] < errs[0] / 5


def test_bounded_actuator_matches_dop853_and_stays_near_supply():
    # 2 cm road, 1 V valve: the paper's actuator pumps PL to ~2.5 Psup; with the relief PL stays
    # within the override set by g (|PL| - Psup ~ sigma Ap |dv| / g), and RK4 at 0.1 ms still
    # follows DOP853 on the independent reference (which includes the relief term).
    duration = 0.5
    r, rd = road_fns(0.02)
    n = int(round(duration / 1e-3))
    u = valve_command(n, 1.0)
    psup = DEFAULT.supply_pressure_pa
    free = simulate(UNBOUNDED, make_exc(duration + 1e-3, 1e-4, r, rd), u_v=u, actuated=True)
    assert np.abs(free.x[:, 14:18]).max() > 2.0 * psup
    want = scipy_reference(Ref(DEFAULT), duration, r, rd, u, True)
    over = np.abs(want[:, 14:18]).max() / psup
    assert 1.0 < over < 1.3  # the relief acts, and holds the pressure near supply
    errs = []
    for dt_sub in (1e-4, 1.25e-5):
        res = simulate(DEFAULT, make_exc(duration + 1e-3, dt_sub, r, rd), u_v=u, actuated=True)
        errs.append(relative_error_per_state(res.x, want)[0].max())
    # measured 5.5e-5 at 0.1 ms (the paper's unbounded model on this input: 6.8e-5, docs/model.md);
    # the error is the step's (it shrinks with the step), not a model difference
    assert errs[0] < 1e-4
    assert errs[1] < errs[0] / 5


def test_ideal_force_actuator_matches_dop853():
    # model.ACT_FORCE: u is the force in N, applied as is; PL and xv stay 0.
    duration = 0.4
    r, rd = road_fns(0.01)
    n = int(round(duration / 1e-3))
    u = 300.0 * valve_command(n, 1.0)
    want = scipy_reference(Ref(DEFAULT), duration, r, rd, u, model.ACT_FORCE)
    res = simulate(DEFAULT, make_exc(duration + 1e-3, 1e-4, r, rd), u_v=u, actuated=model.ACT_FORCE)
    assert np.all(res.x[:, 14:] == 0.0)
    err, _ = relative_error_per_state(res.x[:, :14], want[:, :14])
    assert err.max() < 1e-6
    np.testing.assert_array_equal(res.F, u[:n + 1])  # the recorded force is the command


# ---------------------------------------------------------------- travel limits (issue 14)
def limits_off(v):
    """v's packed vector with both limits out of reach: the kernel as it was before them. (1e300,
    not inf: an implementation that computed the contact force as (load + tyre) - load would
    then show as different bits, not as inf - inf = NaN.)"""
    p = v.to_array()
    p[P_STOP_JOUNCE] = p[P_STOP_REBOUND] = 1e300
    p[P_LOAD : P_LOAD + 4] = 1e300
    return p


def kernel_run(p, exc, u, mode, x0=None):
    """plant.sim's own loop on a packed vector p (simulate takes a VehicleParams), 1 ms samples."""
    n_sub = int(round(1e-3 / exc.dt_sub_s))
    n = exc.n_sub_steps // n_sub
    u = np.zeros((n, 4)) if u is None else np.ascontiguousarray(u, dtype=float)
    x = np.zeros(N_X) if x0 is None else np.array(x0, dtype=float)
    x_out, y_out = np.zeros((n, N_X)), np.zeros((n, model.N_SAMPLE_OUT))
    status, _ = sim._simulate(x, u, exc.road_m, exc.road_rate_mps, exc.torque_nm,
                              p, mode, n_sub, exc.dt_sub_s, x_out, y_out, model.new_work(), np.zeros(N_X))
    assert status == model.STATUS_OK
    return x_out, y_out


@pytest.mark.parametrize("side", [1.0, -1.0], ids=["rebound", "jounce"])
def test_stop_force_closed_form(side):
    # Heave only, wheels on a flat road: every corner's dl = Zc, the tyre force is its damping
    # share alone, so mu W'' - tyre - (spring + damper) is the stop's force. Hand numbers for
    # k e + k3 e^3 (k = 1e5 N/m, k3 = 5e8 N/m^3), then the damping share c e e' (c = 5e4 N s/m^2).
    v = DEFAULT
    p, p_off, ref = v.to_array(), limits_off(v), Ref(v)
    dx = np.zeros(N_X)

    def stop_force(zc, wd=0.0):
        x = np.zeros(N_X)
        x[0] = zc
        x[10:14] = wd
        model.rhs(x, np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(2), p, False, dx)
        dl, dv = zc, -wd
        passive = ref.ks * (dl + v.nonlinearity * dl**3) + ref.cs * (dv + v.nonlinearity * dv * abs(dv))
        return ref.mu * dx[10:14] + ref.ct * wd - passive

    for e, want in ((1e-3, 100.5), (0.01, 1500.0), (0.02, 6000.0), (0.03, 16500.0), (0.04, 36000.0)):
        np.testing.assert_allclose(stop_force(side * (0.10 + e)), side * want, rtol=1e-9)
    # penetrating at 0.5 m/s: + c e e' = 5e4 * 0.02 * 0.5 = 500 N
    np.testing.assert_allclose(stop_force(side * 0.12, wd=-side * 0.5), side * 6500.0, rtol=1e-9)
    # leaving at 10 m/s: k e + k3 e^3 + c e e' = 0.02 (1e5 + 2e5 - 5e5) < 0: the stop never pulls
    np.testing.assert_allclose(stop_force(side * 0.12, wd=side * 10.0), 0.0, atol=1e-11 * 3e4)  # damper 2.6e4 N
    # just inside the travel: no force at all, the right-hand side bit for bit the stop-less one
    for zc in (side * (0.10 - 1e-12), side * 0.10):
        x = np.zeros(N_X)
        x[0] = zc
        x[10:14] = 0.3
        a, b = np.zeros(N_X), np.zeros(N_X)
        model.rhs(x, np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(2), p, False, a)
        model.rhs(x, np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(2), p_off, False, b)
        np.testing.assert_array_equal(a, b)


def free_wheel_car():
    """Suspension spring next to nothing and no damping: each wheel alone on its tyre, an
    oscillator of omega^2 = (Kt + Ks) / mu while in contact, a ballistic flight at -load / mu off
    the ground (gravity and the spring's static preload; the states are about equilibrium)."""
    return DEFAULT.replace(spring_front_n_per_m=1e-6, spring_rear_n_per_m=1e-6, damper_front_ns_per_m=0.0,
                           damper_rear_ns_per_m=0.0, tyre_damping_ns_per_m=0.0, nonlinearity=0.0)


@pytest.mark.parametrize("corner, how", [(0, "lifted"), (2, "dropped")])
def test_wheel_leaves_and_meets_the_ground_when_the_closed_form_says(corner, how):
    v = free_wheel_car()
    ref = Ref(v)
    mu, load = ref.mu[corner], ref.load[corner]
    kt = v.tyre_stiffness_n_per_m
    omega = math.sqrt((kt + ref.ks[corner]) / mu)
    y0 = load / kt  # the tyre's static deflection: above it the total tyre force would be tensile
    g_eff = load / mu  # about 124 m/s^2 front, 82 m/s^2 rear
    x0 = np.zeros(N_X)
    if how == "lifted":  # kicked up from equilibrium at 2.5 m/s: leaves the ground at W = y0
        v0 = 2.5
        t1 = math.asin(y0 * omega / v0) / omega
        v1 = v0 * math.cos(omega * t1)
        x0[10 + corner] = v0
    else:  # held 2 cm above its contact height and let go: in the air from t = 0
        height = 0.02
        t1, v1 = 0.0, 0.0
        x0[3 + corner] = y0 + height
    # back at W = y0: after 2 v1 / g_eff of flight (lifted), after falling the height (dropped)
    t2 = t1 + 2 * v1 / g_eff if how == "lifted" else math.sqrt(2 * height / g_eff)
    v_land = v1 if how == "lifted" else g_eff * t2  # meets the ground moving down at this speed

    def closed_form(t):
        if how == "lifted" and t <= t1:
            return (v0 / omega) * math.sin(omega * t)
        if t <= t2:
            tau = t - t1
            w_start = y0 if how == "lifted" else y0 + height
            return w_start + v1 * tau - 0.5 * g_eff * tau * tau
        s = t - t2
        return y0 * math.cos(omega * s) - (v_land / omega) * math.sin(omega * s)

    duration = t2 + 0.01
    zeros = lambda t: np.zeros((np.size(t), 4))  # noqa: E731
    exc = make_exc(round(duration, 3), 1e-4, zeros, zeros, tq=lambda t: np.zeros((np.size(t), 2)))
    res = simulate(v, exc, x0=x0)
    want = np.array([closed_form(t) for t in res.t])
    err = np.abs(res.W[:, corner] - want).max()
    # measured 4.0e-8 m (lifted) and 2.7e-8 m (dropped): lift-off and touchdown are kinks in the
    # tyre force (its slope jumps by Kt), where an RK4 step makes an O(h^2) local error
    assert err < 2e-7, f"{err:.2e} m"
    others = [j for j in range(4) if j != corner]
    assert np.abs(res.W[:, others]).max() < 1e-12
    # counted: the samples strictly inside the flight, one event, at that corner only
    ev = limits.limit_events(res, v)
    k = np.arange(res.x.shape[0]) * res.dt_s
    in_air = ((k > t1) | (how == "dropped")) & (k < t2)
    assert np.abs(k - t2).min() > 1e-5 and (how == "dropped" or np.abs(k - t1).min() > 1e-5)  # none on a transition
    assert ev.liftoff_samples[corner] == int(in_air.sum()) > 10
    assert ev.liftoff_events[corner] == 1 and sum(ev.liftoff_samples) == ev.liftoff_samples[corner]
    assert sum(ev.stop_samples) == 0


def test_runs_inside_the_limits_are_bit_identical_to_the_kernel_without_them():
    # (The open-loop hydraulic car, valve nearly closed, is a stiff strut: on iso8608:C its rear
    # tyres lift off even at 0.02 V, so its case runs on a smoother road. The steps' pairing
    # (plant.model.pair_is_smooth) reads the limits too: within its margins of a stop or of
    # lift-off it takes two sub-steps where a car without limits takes one paired step, so every
    # case keeps off those margins -- the force case at 150 N, where 300 N brought a rear tyre
    # within 2 % of lift-off.)
    n = 1500
    exc_c = make_excitation("iso8608:C", "braking", duration_s=1.5, speed_mps=20.0, seed=3)
    exc_a = make_excitation("iso8608:A", "braking", duration_s=1.5, speed_mps=20.0, seed=3)
    cases = ((model.ACT_NONE, np.zeros((n, 4)), exc_c), (model.ACT_HYDRAULIC, valve_command(n, 0.5)[:n], exc_a),
             (model.ACT_FORCE, 150.0 * valve_command(n, 1.0)[:n], exc_c))
    for mode, u, exc in cases:
        res = simulate(DEFAULT, exc, u_v=u, actuated=mode)
        x_off, y_off = kernel_run(limits_off(DEFAULT), exc, u, mode)
        np.testing.assert_array_equal(res.x, x_off)
        np.testing.assert_array_equal(res.y, y_off)
        assert not limits.limit_events(res, DEFAULT).any
        assert 0.015 < np.abs(res.Z - res.W).max() < 0.1  # a run that moves, inside the stops
        p = DEFAULT.to_array()
        rows = np.arange(res.x.shape[0]) * 20
        tyre = -p[P_KT] * (res.x[:, 3:7] - exc.road_m[rows]) - p[P_CT] * (res.x[:, 10:14] - exc.road_rate_mps[rows])
        assert ((p[P_LOAD:P_LOAD + 4] + tyre) / p[P_LOAD:P_LOAD + 4]).min() > model.PAIR_TYRE_MARGIN  # off the margin
    # the same comparison sees a run that reaches the limits
    exc = make_excitation("iso8608:H", None, duration_s=0.5, speed_mps=100.0, seed=3)
    res = simulate(DEFAULT, exc)
    x_off, _ = kernel_run(limits_off(DEFAULT), exc, np.zeros((500, 4)), model.ACT_NONE)
    assert limits.limit_events(res, DEFAULT).any and not np.array_equal(res.x, x_off)


@pytest.mark.parametrize(
    "actuated", [False, pytest.param(model.ACT_FORCE, marks=pytest.mark.slow)], ids=["passive", "force"])
def test_trajectory_through_stops_and_liftoff_matches_dop853(actuated):
    # 8 cm roads (and the torques): the rear corners reach their stops, every tyre leaves the
    # ground. DOP853 on the independent reference (its own stop and contact terms) steps through
    # the kinks adaptively; RK4 at a fixed step makes an O(h^2) local error at each one (the force
    # is C0, its slope jumps by k = 1e5 N/m at a stop, by Kt at a tyre: a step across one
    # integrates an acceleration whose slope jumps, exact only to O(h^2)), so the error is the
    # step's and halves twice per halving of h. Measured: 4.8e-7 of each state's peak at 0.1 ms,
    # 1.2e-7 at 50 us (x3.99), against 5.7e-9 for the smooth model on 2 cm roads (above).
    duration = 0.5
    r, rd = road_fns(0.08)
    n = int(round(duration / 1e-3))
    u = np.zeros((n + 1, 4)) if actuated is False else 300.0 * valve_command(n, 1.0)
    ref = Ref(DEFAULT)
    want = scipy_reference(ref, duration, r, rd, u, actuated)
    dl = want[:, 0:3] @ ref.T.T - want[:, 3:7]
    assert (dl > 0.1).any() or (dl < -0.1).any()
    t = np.arange(n + 1) * 1e-3
    ground = ref.load - ref.kt * (want[:, 3:7] - r(t)) - ref.ct * (want[:, 10:14] - rd(t))
    assert (ground < 0.0).any(axis=0).sum() >= (4 if actuated is False else 3)  # tyres off the ground
    errs = []
    for dt_sub in (1e-4, 5e-5):
        res = simulate(DEFAULT, make_exc(duration + 1e-3, dt_sub, r, rd), u_v=u[:n + 1] if actuated else None,
                       actuated=actuated)
        errs.append(relative_error_per_state(res.x[:, :14], want[:, :14])[0].max())
    # measured 4.8e-7 / 1.2e-7 passive, 1.4e-6 / 1.8e-7 with the force commands (more contacts)
    bound = 1e-6 if actuated is False else 3e-6
    assert errs[0] < bound and errs[0] / errs[1] > 3.0, errs  # order 2: x4 (order 1 would be x2)


# ---------------------------------------------------------------- convergence order
def final_state(v, duration, dt_sub, r, rd, u, actuated):
    res = simulate(v, make_exc(duration, dt_sub, r, rd), u_v=u, actuated=actuated)
    return res.x


@pytest.mark.parametrize("actuated", [False, True], ids=["passive", "actuated"])
def test_rk4_is_fourth_order(actuated):
    # Smooth inputs only: the valve held open one way (xv never crosses 0, where sgn(xv) in
    # eq. 8 puts a kink) and PL well below supply. A noisy command does cross, and each
    # crossing costs order (measured in docs/model.md).
    # The damper's theta Cs dv^2 sgn(dv) is not twice differentiable at dv = 0 either; the
    # passive car crosses dv = 0 often, so its order is checked with theta = 0 (measured with
    # theta: x17.9 then x6.2, an error floor near 2e-11 of the peak).
    duration = 0.3
    r, rd = road_fns(0.002 if actuated else 0.03)
    n = int(round(duration / 1e-3))
    u = np.full((n, 4), 0.3) if actuated else None
    # (actuated: a slower relief valve, 1e3 instead of 1e4 1/s, so that its linear part passes the
    # RK4 step check at 0.5 ms (plant.stability); PL stays below supply, the relief term is
    # exactly 0 and the trajectory is the default car's bit for bit)
    v = DEFAULT.replace(relief_rate_per_s=1e3) if actuated else DEFAULT.replace(nonlinearity=0.0)
    # the fine reference: the same integrator at 1/128 of the sample
    fine = final_state(v, duration, 1e-3 / 128, r, rd, u, actuated)
    if actuated:
        assert radicand_over_supply(DEFAULT, fine).min() > 0.5
    scale = np.abs(fine).max(axis=0)
    live = scale > 0
    errs = []
    for m in (2, 4, 8) if actuated else (4, 8, 16):
        x = final_state(v, duration, 1e-3 / m, r, rd, u, actuated)
        errs.append((np.abs(x - fine)[:, live] / scale[live]).max())
    ratios = [errs[0] / errs[1], errs[1] / errs[2]]
    for q in ratios:
        assert 14.0 < q < 18.0, f"errors {errs}, ratios {ratios}"


# ---------------------------------------------------------------- linear modes
def no_damping(**extra):
    changes = dict(
        nonlinearity=0.0, friction_n=0.0, damper_front_ns_per_m=0.0, damper_rear_ns_per_m=0.0,
        tyre_damping_ns_per_m=0.0,
    )  # fmt: skip
    return DEFAULT.replace(**{**changes, **extra})


def hand_matrices(v):
    h = 0.5 * v.track_width_m
    a, b = v.cg_to_front_m, v.cg_to_rear_m
    T = np.array([[1.0, -h, a], [1.0, h, a], [1.0, h, -b], [1.0, -h, -b]])
    ks = np.diag([v.spring_front_n_per_m] * 2 + [v.spring_rear_n_per_m] * 2)
    cs = np.diag([v.damper_front_ns_per_m] * 2 + [v.damper_rear_ns_per_m] * 2)
    kt = np.eye(4) * v.tyre_stiffness_n_per_m
    ct = np.eye(4) * v.tyre_damping_ns_per_m
    M = np.diag([v.sprung_mass_kg, v.roll_inertia_kgm2, v.pitch_inertia_kgm2] + [v.unsprung_front_kg] * 2 + [v.unsprung_rear_kg] * 2)

    def assemble(s, t):
        return np.block([[T.T @ s @ T, -T.T @ s], [-s @ T, s + t]])

    return M, assemble(ks, kt), assemble(cs, ct)


def numerical_jacobian(v, actuated=False):
    p = v.to_array()
    z4, z2 = np.zeros(4), np.zeros(2)
    J = np.zeros((N_X, N_X))
    fp, fm = np.zeros(N_X), np.zeros(N_X)
    for i in range(N_X):
        e = np.zeros(N_X)
        e[i] = 1e-6
        model.rhs(e, z4, z4, z4, z2, p, actuated, fp)
        model.rhs(-e, z4, z4, z4, z2, p, actuated, fm)
        J[:, i] = (fp - fm) / 2e-6
    return J


def test_linear_passive_modes_match_hand_built_matrices():
    v = no_damping()
    J = numerical_jacobian(v)[:14, :14]  # PL, xv are frozen in the passive car
    M, K, _ = hand_matrices(v)
    A = np.block([[np.zeros((7, 7)), np.eye(7)], [-np.linalg.solve(M, K), np.zeros((7, 7))]])
    np.testing.assert_allclose(J, A, rtol=1e-7, atol=1e-7 * np.abs(A).max())
    f_hand = np.sqrt(eigh(K, M, eigvals_only=True)) / (2 * np.pi)
    lam = np.linalg.eigvals(J)
    assert np.abs(lam.real).max() < 1e-6 * np.abs(lam).max()  # undamped: a pure imaginary spectrum
    f_num = np.sort(np.abs(lam.imag[lam.imag > 0])) / (2 * np.pi)
    np.testing.assert_allclose(f_num, f_hand, rtol=1e-8)
    # MODEL.md's reference facts: body modes near 1.0, 1.3, 1.5 Hz
    np.testing.assert_allclose(f_hand[:3], [1.0, 1.3, 1.5], atol=0.05)
    # wheel hop: the front pair is sqrt((Ks + Kt) / mu) = 11.13 Hz as MODEL.md says (11.0-11.5); the
    # rear pair comes out at 11.74 Hz (Ks 17500, mu 35.5), slightly above MODEL.md's range.
    assert np.all((f_hand[3:5] > 11.0) & (f_hand[3:5] < 11.5))
    assert np.all((f_hand[5:] > 11.5) & (f_hand[5:] < 12.0))


def test_linear_damped_spectrum_matches_hand_built_matrices():
    v = DEFAULT.replace(nonlinearity=0.0, friction_n=0.0)
    J = numerical_jacobian(v)[:14, :14]
    M, K, C = hand_matrices(v)
    A = np.block([[np.zeros((7, 7)), np.eye(7)], [-np.linalg.solve(M, K), -np.linalg.solve(M, C)]])
    np.testing.assert_allclose(J, A, rtol=1e-7, atol=1e-7 * np.abs(A).max())
    lam_num = np.sort_complex(eig(J, right=False))
    lam_hand = np.sort_complex(eig(A, right=False))
    np.testing.assert_allclose(lam_num, lam_hand, rtol=1e-7)
    assert np.all(lam_hand.real < 0)  # the passive car is stable


# ---------------------------------------------------------------- energy, symmetry
def energy(v, x, with_limits=True):
    M, _, _ = hand_matrices(v)
    h = 0.5 * v.track_width_m
    a, b = v.cg_to_front_m, v.cg_to_rear_m
    T = np.array([[1.0, -h, a], [1.0, h, a], [1.0, h, -b], [1.0, -h, -b]])
    ks = np.array([v.spring_front_n_per_m] * 2 + [v.spring_rear_n_per_m] * 2)
    vel = x[:, 7:14]
    kinetic = 0.5 * np.einsum("ni,ij,nj->n", vel, M, vel)
    dl = x[:, 0:3] @ T.T - x[:, 3:7]
    spring = (0.5 * ks * dl**2 + v.nonlinearity * ks * dl**4 / 4).sum(axis=1)
    # the stops' elastic part: k e^2 / 2 + k3 e^4 / 4 of the penetration past either limit
    e = np.maximum(dl - v.bump_stop_rebound_m, 0.0) + np.maximum(-v.bump_stop_jounce_m - dl, 0.0)
    stop = (0.5 * v.bump_stop_stiffness_n_per_m * e**2 + 0.25 * v.bump_stop_cubic_n_per_m3 * e**4).sum(axis=1)
    # the tyre on a flat road, W above equilibrium: Kt W^2 / 2 in contact; off the ground (W above
    # its static deflection y0 = load / Kt) the force is the constant -load: potential load (W - y0)
    kt, load, w = v.tyre_stiffness_n_per_m, Ref(v).load, x[:, 3:7]
    y0 = load / kt
    tyre = np.where(w <= y0, 0.5 * kt * w**2, 0.5 * kt * y0**2 + load * (w - y0)).sum(axis=1)
    if not with_limits:
        return kinetic + spring + (0.5 * kt * w**2).sum(axis=1)
    return kinetic + spring + stop + tyre


ENERGY_X0 = np.zeros(N_X)
ENERGY_X0[0], ENERGY_X0[1], ENERGY_X0[2] = 0.05, 0.02, -0.015
ENERGY_X0[3], ENERGY_X0[5] = 0.01, -0.02
ENERGY_X0[7], ENERGY_X0[12] = 0.1, -0.3


def energy_exc(duration, dt_sub):
    zeros = lambda t: np.zeros((np.size(t), 4))  # noqa: E731
    return make_exc(duration, dt_sub, zeros, zeros, tq=lambda t: np.zeros((np.size(t), 2)))


def test_energy_is_conserved_without_damping():
    # The paper's model (the travel limits out of reach: this state starts 12 mm into RR's rebound
    # stop and lifts the rear tyres, covered by the next test). The cubic spring stays: its energy
    # is theta Ks dl^4 / 4.
    v = no_damping(nonlinearity=0.1)
    x, _ = kernel_run(limits_off(v), energy_exc(10.0, 1e-4), None, model.ACT_NONE, x0=ENERGY_X0)
    e = energy(v, x, with_limits=False)
    drift = np.abs(e - e[0]).max() / e[0]
    assert drift < 1e-6
    # it is a real test: the energy does move between the forms
    assert np.ptp(0.5 * v.sprung_mass_kg * x[:, 7] ** 2) > 0.1 * e[0]


def test_energy_is_conserved_through_stops_and_flights():
    # The stops' elastic part and the lift-off are conservative (off the ground the tyre is the
    # constant force -load): with the stop's damping off the energy, their potentials included, is
    # conserved. Each contact or flight is a kink in the force (C0, its slope jumps by k or Kt), and
    # RK4 stepping across a kink makes an O(h^2) local error instead of O(h^5): 113 contacts and
    # flights in 10 s leave 5.8e-6 at 0.1 ms (the smooth model: 9e-11), falling about as h^2 with
    # the step (3.4e-6, 5.7e-7, 1.2e-7 at 1/2, 1/4, 1/8 of it), the mark of the integrator, not of
    # a missing energy term (a wrong potential would not shrink with h).
    v = no_damping(nonlinearity=0.1, bump_stop_damping_ns_per_m2=0.0)
    drifts = []
    for dt_sub in (1e-4, 1.25e-5):
        res = simulate(v, energy_exc(10.0, dt_sub), x0=ENERGY_X0)
        e = energy(v, res.x)
        drifts.append(np.abs(e - e[0]).max() / e[0])
    ev = limits.limit_events(res, v)
    assert ev.stop_events[2] > 10 and ev.liftoff_events[2] > 50  # RR: on its stop and in the air, often
    assert drifts[0] < 1e-5 and drifts[1] < drifts[0] / 20, drifts
    e_paper = energy(v, res.x, with_limits=False)  # without the limits' potentials it is not conserved
    assert np.abs(e_paper - e_paper[0]).max() / e_paper[0] > 1e-2


@pytest.mark.parametrize("actuated", [False, True], ids=["passive", "actuated"])
def test_symmetric_input_gives_no_roll(actuated):
    duration = 1.0
    r0, rd0 = road_fns(0.03)

    def r(t):
        v = r0(t)
        return np.stack([v[..., 0], v[..., 0], v[..., 3], v[..., 3]], axis=-1)

    def rd(t):
        v = rd0(t)
        return np.stack([v[..., 0], v[..., 0], v[..., 3], v[..., 3]], axis=-1)

    def tq(t):
        return torque_fn(t) * np.array([0.0, 1.0])  # pitch torque only

    n = int(round(duration / 1e-3))
    u = np.tile([1.5, 1.5, -0.7, -0.7], (n, 1)) if actuated else None
    res = simulate(DEFAULT, make_exc(duration, 1e-4, r, rd, tq), u_v=u, actuated=actuated)
    pitch = np.abs(res.x[:, 2]).max()
    assert pitch > 1e-3
    assert np.abs(res.x[:, [1, 8]]).max() <= 1e-12 * pitch
    np.testing.assert_array_equal(res.x[:, 3], res.x[:, 4])  # the two wheels of an axle agree
    np.testing.assert_array_equal(res.x[:, 5], res.x[:, 6])


# ---------------------------------------------------------------- kernel-level guard
def test_advance_stops_at_the_first_non_finite_sub_step():
    # A tyre so stiff that RK4 at 0.1 ms is unstable (omega h > 3): the state grows at least
    # 1.5x per sub-step, and the cubic spring makes it overflow after a few dozen.
    # Without the travel limits: with them the instability saturates (a lifted tyre cannot pull,
    # so the unstable tyre's tensile half-swing is cut off) and the guard is not reached.
    # (The mode as an int, ACT_NONE, not False: the int specialisation of `advance` is the one
    # the other tests compile too; a bool one cost this test a minute of compiling.)
    v = DEFAULT.replace(tyre_stiffness_n_per_m=DEFAULT.unsprung_front_kg * (3.0 / 1e-4) ** 2)
    p = limits_off(v)
    K = 2 * 4000 + 1
    road = np.zeros((K, 4))
    road[:, 0] = 1e-3
    zeros4, zeros2 = np.zeros((K, 4)), np.zeros((K, 2))
    x = np.zeros(N_X)
    work = model.new_work()
    u = np.zeros(4)
    for i in range(4000):
        before = x.copy()
        status = model.advance(x, u, road, zeros4, zeros2, 2 * i, 1, p, model.ACT_NONE, 1e-4, work)
        if status != model.STATUS_OK:
            assert status == model.STATUS_NONFINITE
            assert np.all(np.isfinite(before)) and not np.all(np.isfinite(x))
            assert i > 5  # it really grew, it did not start broken
            break
        assert np.all(np.isfinite(x))
    else:
        pytest.fail("the unstable car never diverged")


# ---------------------------------------------------------------- paired sub-steps (issue 15)
H_SUB = 1e-4


def pair_inputs(v=DEFAULT, n_rows=5):
    """A flat road, no torque: the exo tables for one pair (rows 0..4, h/2 apart)."""
    z = np.zeros((n_rows, 4))
    return z, z.copy(), np.zeros((n_rows, 2)), model.constants(v.to_array())


def smooth(x, dx, u, mode=model.ACT_HYDRAULIC, v=DEFAULT):
    road, rate, _, c = pair_inputs(v)
    e2 = math.exp(-2 * H_SUB / v.valve_tau_s)
    return model.pair_is_smooth(x, dx, (u[0], u[1], u[2], u[3]), road, rate, 4, c, mode, 2 * H_SUB, e2)


def test_pair_decision_matches_the_closed_forms():
    """Each reason to split a pair, at its boundary, from closed forms written here."""
    v = DEFAULT
    x, dx, u = np.zeros(N_X), np.zeros(N_X), np.zeros(4)
    assert smooth(x, dx, u)  # at rest: smooth
    # spool crossing: xv = Kc u + (xv0 - Kc u) e^(-t / tau) reaches 0 at t* = tau ln(1 - xv0 / (Kc u))
    xv0 = 2e-5
    for t_star, want in ((1.9e-4, False), (2.1e-4, True)):
        u_c = -xv0 / (v.valve_gain_m_per_v * (math.exp(t_star / v.valve_tau_s) - 1.0))
        xs = x.copy()
        xs[18] = xv0
        assert smooth(xs, dx, np.array([u_c, 0, 0, 0])) is want, t_star
        assert smooth(-xs, dx, np.array([0, 0, 0, 0]) - np.array([u_c, 0, 0, 0])) is want, t_star
    xs = x.copy()
    assert not smooth(xs, dx, np.array([0, 0, 0.1, 0]))  # xv leaves 0: sgn(xv) switches
    # load pressure near supply: |PL| and its extrapolation PL + 2h PL' below 0.95 Psup
    psup = v.supply_pressure_pa
    for pl, pld, want in ((0.949, 0.0, True), (0.951, 0.0, False), (-0.951, 0.0, False), (0.9, 0.06 / 2e-4, False),
                          (0.9, 0.04 / 2e-4, True)):
        xs = x.copy()
        xs[15] = pl * psup
        d = dx.copy()
        d[15] = pld * psup
        assert smooth(xs, d, u) is want, (pl, pld)
    # the flow term's rate gamma |xv| / (2 sqrt(Psup - sgn(xv) PL)) times 2h at most 0.5
    xv = 5e-3
    for z, want in ((0.49, True), (0.51, False)):
        rad = (v.flow_gamma * xv * 2 * H_SUB / (2 * z)) ** 2
        xs = x.copy()
        xs[20], xs[16] = xv, psup - rad  # corner 3, its spool held (u = xv / Kc)
        assert abs(xs[16]) < 0.95 * psup
        assert smooth(xs, dx, np.array([0.0, 0.0, xv / v.valve_gain_m_per_v, 0.0])) is want, z
    # stops: the travel Zj - Wj (here the body's heave Zc at every corner) and its extrapolation
    # Zc + 2h Zc' 1 mm off the contact point
    reb, jou = v.bump_stop_rebound_m, v.bump_stop_jounce_m
    for zc, zcd, want in ((reb - 1.1e-3, 0.0, True), (reb - 0.9e-3, 0.0, False), (-(jou - 1.1e-3), 0.0, True),
                          (-(jou - 0.9e-3), 0.0, False), (reb - 1.5e-3, 1.0, True), (reb - 1.5e-3, 4.0, False),
                          (-(jou - 1.5e-3), -4.0, False)):
        xs = x.copy()
        xs[0], xs[7] = zc, zcd
        assert smooth(xs, dx, u, model.ACT_NONE) is want, (zc, zcd)
    # tyre: static load + dynamic force (-Kt (W - r)) at least 5 % of the load, now and in 2h
    p = v.to_array()
    load = p[P_LOAD]
    for frac, want in ((0.06, True), (0.04, False)):
        xs = x.copy()
        xs[3] = (1 - frac) * load / v.tyre_stiffness_n_per_m  # the wheel above the road: the tyre unloads
        xs[7:10] = 0.0
        xs[0] = xs[3]  # the body with it: no travel
        assert smooth(xs, dx, u, model.ACT_NONE) is want, frac
    # ... and in 2h: a wheel rising at W1' unloads the tyre by Kt 2h W1' (dx = 0: no acceleration)
    kt, ct = v.tyre_stiffness_n_per_m, p[P_CT]
    for drop, want in ((0.05, False), (0.01, True)):
        wd = drop * load / (kt * 2 * H_SUB)
        xs = x.copy()
        xs[3] = (0.92 * load - ct * wd) / kt  # load + tyre = 8 % of the load now
        xs[10] = wd
        xs[0], xs[7] = xs[3], wd  # the body with the wheel: no travel at corner 1
        assert smooth(xs, dx, u, model.ACT_NONE) is want, drop


def test_a_smooth_pair_is_one_rk4_step_of_twice_the_length():
    """advance over 2 sub-steps == rk4_step once at 2h on the tables' even rows, bit for bit, when
    the pair is smooth; == rk4_step twice at h when it is not."""
    duration = 0.2
    r, rd = road_fns(0.01)
    exc = make_exc(duration, H_SUB, r, rd)
    p = DEFAULT.to_array()
    res = simulate(DEFAULT, exc, u_v=np.full((200, 4), 0.2), actuated=True)
    x0 = res.x[100].copy()
    k = 100 * 20
    for u, paired in ((np.full(4, 0.2), True), (np.array([0.2, 0.2, -1.0, 0.2]), False)):
        if not paired:
            x0 = x0.copy()
            x0[20] = 1e-7  # corner 3's spool just open, driven the other way: it crosses 0 at once
        work = model.new_work()
        assert smooth_at(x0, work[3], u, exc, k) is paired
        xa = x0.copy()
        assert model.advance(xa, u, exc.road_m, exc.road_rate_mps, exc.torque_nm, k, 2, p, model.ACT_HYDRAULIC, H_SUB, work) == 0
        xb = x0.copy()
        w2 = model.new_work()
        if paired:
            even = (exc.road_m[::2].copy(), exc.road_rate_mps[::2].copy(), exc.torque_nm[::2].copy())
            model.rk4_step(xb, u, *even, k // 2, p, model.ACT_HYDRAULIC, 2 * H_SUB, w2)
        else:
            for i in range(2):
                model.rk4_step(xb, u, exc.road_m, exc.road_rate_mps, exc.torque_nm, k + 2 * i, p, model.ACT_HYDRAULIC, H_SUB, w2)
        np.testing.assert_array_equal(xa, xb)


def smooth_at(x, dx, u, exc, k):
    c = model.constants(DEFAULT.to_array())
    e2 = math.exp(-2 * H_SUB / DEFAULT.valve_tau_s)
    return model.pair_is_smooth(x, dx, (u[0], u[1], u[2], u[3]), exc.road_m, exc.road_rate_mps, k + 4, c,
                                model.ACT_HYDRAULIC, 2 * H_SUB, e2)


def test_validation_runs_take_paired_steps():
    """The DOP853 cases above hold the 1e-6 bound with the pairs, not around them: the smooth actuated
    run differs from sub-steps of h throughout (rk4_step from Python, unpaired), and both are
    within the bound."""
    duration = 0.3
    r, rd = road_fns(0.002)
    n = int(round(duration / 1e-3))
    u = valve_command(n, 0.3)
    exc = make_exc(duration + 1e-3, H_SUB, r, rd)
    res = simulate(DEFAULT, exc, u_v=u, actuated=True)
    p = DEFAULT.to_array()
    x = np.zeros(N_X)
    work = model.new_work()
    fine = [x.copy()]
    for s in range(n):
        for i in range(10):
            model.rk4_step(x, u[s], exc.road_m, exc.road_rate_mps, exc.torque_nm, 20 * s + 2 * i, p, model.ACT_HYDRAULIC, H_SUB, work)
        fine.append(x.copy())
    fine = np.array(fine)
    want = scipy_reference(Ref(DEFAULT), duration, r, rd, u, True)
    e_pair, _ = relative_error_per_state(res.x, want)
    e_fine, _ = relative_error_per_state(fine, want)
    assert e_pair.max() < 1e-6 and e_fine.max() < 1e-6
    differs = np.abs(res.x - fine).max(axis=1) > 0
    assert differs[n // 10:].all()  # paired from the first pairs on (not identical anywhere later)
