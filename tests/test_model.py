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

from plant import model
from plant.params import VehicleParams
from plant.sim import Excitation, simulate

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
        self.v = v

    def rhs(self, x, u, r, rd, tq, actuated):
        v = self.v
        q, w, qd, wd = x[0:3], x[3:7], x[7:10], x[10:14]
        pl, xv = x[14:18], x[18:22]
        dl = self.T @ q - w
        dv = self.T @ qd - wd
        fk = self.ks * dl + v.nonlinearity * self.ks * dl**3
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
        dx[10:14] = (-self.kt * (w - r) - self.ct * (wd - rd) + fk + fc - F) / self.mu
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
    got, want = [], []
    for x in random_states(rng, 1500):
        u = rng.normal(size=4) * 5.0
        r, rd, tq = rng.normal(size=4) * 0.05, rng.normal(size=4), rng.normal(size=2) * 300.0
        dx = np.full(N_X, np.nan)
        model._rhs(x, u, r, rd, tq, p, actuated, dx)
        got.append(dx)
        want.append(ref.rhs(x, u, r, rd, tq, actuated))
    got, want = np.array(got), np.array(want)
    scale = np.abs(want).max(axis=0)  # each component's size over the batch
    scale[scale == 0.0] = 1.0
    err = np.abs(got - want) / scale
    assert err.max() < 1e-14, f"worst component {STATE(err.max(axis=0).argmax())}: {err.max():.2e}"
    if actuated is not True:
        assert np.all(got[:, 14:] == 0.0)  # passive and ideal force: PL and xv frozen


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
    model._rhs(x, np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(2), p, True, dx)
    assert np.all(np.isfinite(dx))
    dv = np.array([-0.02, 0.0, 0.0, 0.0])
    want = -v.oil_sigma * v.piston_area_m2 * dv - v.leak_beta_per_s * x[14:18]  # flow term is 0
    np.testing.assert_allclose(dx[14:18], want, rtol=1e-15)
    # the other side of the spool still flows: radicand Psup + |PL| > 0
    x[18:22] = -xv_sign * 1e-3
    model._rhs(x, np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(2), p, True, dx)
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
    v = DEFAULT if actuated else DEFAULT.replace(nonlinearity=0.0)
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
        model._rhs(e, z4, z4, z4, z2, p, actuated, fp)
        model._rhs(-e, z4, z4, z4, z2, p, actuated, fm)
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
def energy(v, x):
    M, _, _ = hand_matrices(v)
    h = 0.5 * v.track_width_m
    a, b = v.cg_to_front_m, v.cg_to_rear_m
    T = np.array([[1.0, -h, a], [1.0, h, a], [1.0, h, -b], [1.0, -h, -b]])
    ks = np.array([v.spring_front_n_per_m] * 2 + [v.spring_rear_n_per_m] * 2)
    vel = x[:, 7:14]
    kinetic = 0.5 * np.einsum("ni,ij,nj->n", vel, M, vel)
    dl = x[:, 0:3] @ T.T - x[:, 3:7]
    spring = (0.5 * ks * dl**2 + v.nonlinearity * ks * dl**4 / 4).sum(axis=1)
    tyre = (0.5 * v.tyre_stiffness_n_per_m * x[:, 3:7] ** 2).sum(axis=1)
    return kinetic + spring + tyre


def test_energy_is_conserved_without_damping():
    v = no_damping(nonlinearity=0.1)  # the cubic spring stays: its energy is theta Ks dl^4 / 4
    duration = 10.0
    exc = make_exc(duration, 1e-4, lambda t: np.zeros((np.size(t), 4)), lambda t: np.zeros((np.size(t), 4)),
                   tq=lambda t: np.zeros((np.size(t), 2)))  # fmt: skip
    x0 = np.zeros(N_X)
    x0[0], x0[1], x0[2] = 0.05, 0.02, -0.015
    x0[3], x0[5] = 0.01, -0.02
    x0[7], x0[12] = 0.1, -0.3
    res = simulate(v, exc, x0=x0)
    e = energy(v, res.x)
    drift = np.abs(e - e[0]).max() / e[0]
    assert drift < 1e-6
    # it is a real test: the energy does move between the forms
    assert np.ptp(0.5 * v.sprung_mass_kg * res.x[:, 7] ** 2) > 0.1 * e[0]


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
    v = DEFAULT.replace(tyre_stiffness_n_per_m=DEFAULT.unsprung_front_kg * (3.0 / 1e-4) ** 2)
    p = v.to_array()
    K = 2 * 4000 + 1
    road = np.zeros((K, 4))
    road[:, 0] = 1e-3
    zeros4, zeros2 = np.zeros((K, 4)), np.zeros((K, 2))
    x = np.zeros(N_X)
    work = model.new_work()
    u = np.zeros(4)
    for i in range(4000):
        before = x.copy()
        status = model.advance(x, u, road, zeros4, zeros2, 2 * i, 1, p, False, 1e-4, work)
        if status != model.STATUS_OK:
            assert status == model.STATUS_NONFINITE
            assert np.all(np.isfinite(before)) and not np.all(np.isfinite(x))
            assert i > 5  # it really grew, it did not start broken
            break
        assert np.all(np.isfinite(x))
    else:
        pytest.fail("the unstable car never diverged")
