"""plant.sim: the time grid, sample/command timing, validation, the divergence guard, batches.

Excitations are built here from analytic functions on Excitation.grid (no dependence on
plant.roads / plant.torques).
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from plant import model
from plant.params import ConfigError, VehicleParams
from plant.sim import (Excitation, SimResult, SimulationDiverged, StepUnstable, simulate, simulate_batch,
                       substeps_per_sample)

N_X = model.N_X
V = VehicleParams()
H = 0.5 * V.track_width_m
T = np.array([[1.0, -H, V.cg_to_front_m], [1.0, H, V.cg_to_front_m], [1.0, H, -V.cg_to_rear_m], [1.0, -H, -V.cg_to_rear_m]])


def sine_exc(duration, amp=0.01, freq=(1.1, 1.7, 2.3, 2.9), dt_sub=1e-4, torque=(0.0, 0.0)):
    t = Excitation.grid(duration, dt_sub)
    f = np.asarray(freq)
    w = 2 * np.pi * f
    road = amp * np.sin(w * t[:, None])
    rate = amp * w * np.cos(w * t[:, None])
    tq = np.tile(np.asarray(torque, dtype=float), (t.size, 1))
    return Excitation(dt_sub, road, rate, tq)


def bump_exc(duration, height=0.03, t0=0.1, width=0.2, dt_sub=1e-4, delay=0.0):
    """A raised-cosine bump under the front wheels, the rear ones `delay` later."""
    t = Excitation.grid(duration, dt_sub)

    def one(tt):
        s = np.clip((tt - t0) / width, 0.0, 1.0)
        return 0.5 * height * (1 - np.cos(2 * np.pi * s)), np.where((s > 0) & (s < 1), 0.5 * height * 2 * np.pi / width * np.sin(2 * np.pi * s), 0.0)

    (rf, rdf), (rr, rdr) = one(t), one(t - delay)
    return Excitation(dt_sub, np.stack([rf, rf, rr, rr], 1), np.stack([rdf, rdf, rdr, rdr], 1), np.zeros((t.size, 2)))


# ---------------------------------------------------------------- grid and validation
def test_grid_is_half_sub_steps():
    t = Excitation.grid(0.01, 1e-4)
    assert t.size == 2 * 100 + 1
    np.testing.assert_allclose(np.diff(t), 0.5e-4, rtol=1e-12)
    exc = sine_exc(0.01)
    assert exc.n_sub_steps == 100 and exc.duration_s == pytest.approx(0.01)
    np.testing.assert_array_equal(exc.time_s(), t)


@pytest.mark.parametrize(
    "shapes, words",
    [
        (((5, 3), (5, 4), (5, 2)), "road tables"),
        (((5, 4), (7, 4), (5, 2)), "road tables"),
        (((5, 4), (5, 4), (5, 1)), "torque"),
        (((4, 4), (4, 4), (4, 2)), "odd number"),
        (((1, 4), (1, 4), (1, 2)), "odd number"),
    ],
)
def test_excitation_rejects_bad_tables(shapes, words):
    with pytest.raises(ConfigError, match=words):
        Excitation(1e-4, *(np.zeros(s) for s in shapes))


@pytest.mark.parametrize("dt_sub", [3e-4, 2e-3, 0.0, -1e-4])
def test_sub_step_must_divide_the_sample(dt_sub):
    with pytest.raises(ConfigError, match="sub-step .* divide"):
        substeps_per_sample(1e-3, dt_sub)


def test_substeps_per_sample():
    assert substeps_per_sample(1e-3, 1e-4) == 10
    assert substeps_per_sample(1e-3, 1e-3 / 64) == 64


def test_simulate_validates_its_inputs():
    exc = sine_exc(0.05)
    with pytest.raises(ConfigError, match=r"shape \(50, 4\)"):
        simulate(V, exc, u_v=np.zeros((49, 4)))
    with pytest.raises(ConfigError, match="NaN or inf"):
        simulate(V, exc, u_v=np.full((50, 4), np.inf))
    with pytest.raises(ConfigError, match="22 entries"):
        simulate(V, exc, x0=np.zeros(21))
    with pytest.raises(ConfigError, match="shorter than one sample"):
        simulate(V, sine_exc(5e-4))
    with pytest.raises(ConfigError, match="must divide"):
        simulate(V, sine_exc(0.05, dt_sub=3e-4))


# ---------------------------------------------------------------- timing semantics
def test_sample_k_is_the_state_at_k_dt_and_u_k_is_held_after_it():
    exc = bump_exc(0.1)
    n = 100
    u = np.zeros((n, 4))
    u[40:, 1] = 2.0  # a valve step at sample 40 on corner FR only
    x0 = np.zeros(N_X)
    x0[0] = 1e-3
    base = simulate(V, exc, u_v=np.zeros((n, 4)), x0=x0)
    step = simulate(V, exc, u_v=u, x0=x0)
    np.testing.assert_array_equal(base.x[0], x0)  # sample 0 is the initial state
    np.testing.assert_array_equal(step.x[:41], base.x[:41])  # u[40] acts only after t = 40 ms
    assert step.x[41, model.X_XV + 1] > 0.0
    # the valve's first-order lag over one sample: xv = Kc u (1 - exp(-dt/tau)), RK4-accurate
    want = V.valve_gain_m_per_v * 2.0 * (1 - np.exp(-1e-3 / V.valve_tau_s))
    assert step.x[41, model.X_XV + 1] == pytest.approx(want, rel=1e-9)
    np.testing.assert_array_equal(step.u, u)
    assert step.t[40] == pytest.approx(0.040)


def test_recorded_road_is_the_table_at_the_sample_time():
    exc = sine_exc(0.05)
    res = simulate(V, exc)
    np.testing.assert_array_equal(res.road_m, exc.road_m[::20][:50])
    np.testing.assert_array_equal(res.road_rate_mps, exc.road_rate_mps[::20][:50])


def test_outputs_are_consistent_with_the_states():
    exc = sine_exc(0.5, amp=0.02, torque=(150.0, -300.0))
    n = 500
    k = np.arange(n)[:, None]
    for actuated in (False, True):
        u = 0.5 * np.sin(2 * np.pi * 2.0 * k * 1e-3 + np.arange(4)) if actuated else None
        res = simulate(V, exc, u_v=u, actuated=actuated)
        np.testing.assert_allclose(res.Z, res.x[:, 0:3] @ T.T, rtol=0, atol=1e-15)
        acc = res.y[:, 0:3]
        np.testing.assert_allclose(res.Z_dd, acc @ T.T, rtol=0, atol=1e-12 * np.abs(acc).max())
        # the recorded accelerations integrate to the recorded velocities: the trapezoid rule's
        # error is dt^3/12 |a''| ~ (w dt)^2 / 12 * dt |a| for the fastest mode w present (wheel
        # hop 11.7 Hz passive, the oil column near 57 Hz actuated)
        dv = res.x[1:, 7:10] - res.x[:-1, 7:10]
        trap = 0.5e-3 * (acc[1:] + acc[:-1])
        w = 2 * np.pi * (58.0 if actuated else 11.8)
        tol = (w * 1e-3) ** 2 / 12 * 1e-3 * np.abs(acc).max(axis=0)
        assert np.all(np.abs(dv - trap) <= tol)
        if actuated:
            dv = res.x[:, 7:10] @ T.T - res.x[:, 10:14]
            fr = V.friction_n * np.sin(np.pi * np.clip(dv, -0.01, 0.01) / 0.02)
            np.testing.assert_allclose(res.F, V.piston_area_m2 * res.x[:, 14:18] - fr, rtol=1e-13, atol=1e-13)
        else:
            assert np.all(res.F == 0.0)
            assert np.all(res.x[:, 14:] == 0.0)


def test_arrays_payload():
    res = simulate(V, sine_exc(0.02))
    a = res.arrays()
    assert set(a) == {"t", "x", "Z", "W", "r", "r_rate", "Zc_dd", "roll_dd", "pitch_dd", "Z_dd", "F", "u", "state_names"}
    assert a["x"].shape == (20, N_X) and a["Z_dd"].shape == (20, 4) and a["Zc_dd"].shape == (20,)
    assert list(a["state_names"]) == model.STATE_NAMES
    np.testing.assert_array_equal(a["W"], res.x[:, 3:7])


# ---------------------------------------------------------------- divergence guard
def _t_in_message(msg):
    m = re.search(r"t = ([0-9.]+) s", msg)
    assert m, msg
    return float(m.group(1))


def test_unstable_step_is_refused_before_the_run():
    # omega h = 3 for the front wheels on their springs: RK4 at 0.1 ms would amplify that mode.
    # Since the tyre cannot pull (issue 14) such runs can chatter, bounded, instead of overflowing,
    # so plant.stability refuses them up front (tests/test_stability.py checks the analysis).
    v = V.replace(spring_front_n_per_m=V.unsprung_front_kg * (3.0 / 1e-4) ** 2)
    with pytest.raises(StepUnstable, match=r"in W[12] .*spring_\*"):
        simulate(v, sine_exc(1.0, amp=1e-4))


def test_divergence_at_run_time_names_time_and_state():
    n = 200
    u = np.zeros((n, 4))
    u[50:] = 1e200  # finite until sample 50, then the flow term overflows
    with pytest.raises(SimulationDiverged) as err:
        simulate(V, sine_exc(0.2), u_v=u)
    msg = str(err.value)
    assert _t_in_message(msg) == pytest.approx(0.05)
    names = re.search(r"non-finite state ([\w, ]+) \(status", msg).group(1).split(", ")
    assert names and set(names) <= set(model.STATE_NAMES)


def test_absurd_valve_command_raises():
    n = 200
    u = np.full((n, 4), 1e200)
    with pytest.raises(SimulationDiverged, match="non-finite state"):
        simulate(V, sine_exc(0.2), u_v=u)


def test_nan_initial_state_raises_at_the_first_sample():
    x0 = np.zeros(N_X)
    x0[model.X_PL + 2] = np.nan
    with pytest.raises(SimulationDiverged) as err:
        simulate(V, sine_exc(0.05), x0=x0, actuated=True)
    assert _t_in_message(str(err.value)) == 0.0
    assert "PL3" in str(err.value)


def test_supply_pressure_overshoot_stays_finite():
    # start with every PL 3x past supply on the side the valve opens: the radicand clamp holds
    x0 = np.zeros(N_X)
    x0[model.X_PL : model.X_PL + 4] = 3.0 * V.supply_pressure_pa
    u = np.full((300, 4), 10.0)
    res = simulate(V, sine_exc(0.3, amp=0.03), u_v=u, x0=x0)
    assert np.all(np.isfinite(res.x)) and np.all(np.isfinite(res.y))


def test_batch_divergence_names_the_run():
    exc = sine_exc(0.3, amp=1e-4)
    n = exc.n_sub_steps // substeps_per_sample(1e-3, exc.dt_sub_s)
    u = np.zeros((3, n, 4))
    u[1, 20:] = 1e200
    with pytest.raises(SimulationDiverged, match=r"batch run 1: .*non-finite state"):
        simulate_batch([V, V, V], [exc, exc, exc], u_v=u, actuated=True)
    bad = V.replace(spring_front_n_per_m=V.unsprung_front_kg * (3.0 / 1e-4) ** 2)  # omega h = 3
    with pytest.raises(StepUnstable, match=r"batch run 2: .*RK4"):
        simulate_batch([V, V, bad], [exc, exc, exc])


# ---------------------------------------------------------------- batches
@pytest.mark.parametrize("actuated", [False, True], ids=["passive", "actuated"])
def test_batch_is_bit_identical_to_single_runs(actuated):
    duration = 0.4
    n = 400
    vehicles = [V, V.replace(sprung_mass_kg=1600.0, nonlinearity=0.0), V.replace(spring_rear_n_per_m=21000.0)]
    excs = [sine_exc(duration, amp=a, freq=f, torque=tq) for a, f, tq in
            [(0.01, (1.1, 1.7, 2.3, 2.9), (0, 0)), (0.03, (0.7, 0.9, 3.1, 1.3), (200, -500)), (0.02, (2.0,) * 4, (0, 800))]]  # fmt: skip
    excs.append(bump_exc(duration, delay=0.14))
    vehicles.append(V)
    rng = np.random.default_rng(7)
    u = rng.normal(size=(len(vehicles), n, 4)) if actuated else None
    batch = simulate_batch(vehicles, excs, u_v=u, actuated=actuated)
    assert len(batch) == len(vehicles)
    for i, (v, e) in enumerate(zip(vehicles, excs)):
        single = simulate(v, e, u_v=None if u is None else u[i], actuated=actuated)
        assert isinstance(batch[i], SimResult)
        np.testing.assert_array_equal(batch[i].x, single.x)
        np.testing.assert_array_equal(batch[i].y, single.y)
        np.testing.assert_array_equal(batch[i].road_m, single.road_m)
    # and the runs really differ from each other
    assert not np.array_equal(batch[0].x, batch[1].x)


def test_batch_validates():
    exc = sine_exc(0.05)
    with pytest.raises(ConfigError, match="one vehicle per excitation"):
        simulate_batch([V], [exc, exc])
    with pytest.raises(ConfigError, match="one vehicle per excitation"):
        simulate_batch([], [])
    with pytest.raises(ConfigError, match="same length"):
        simulate_batch([V, V], [exc, sine_exc(0.06)])
    with pytest.raises(ConfigError, match=r"shape \(2, 50, 4\)"):
        simulate_batch([V, V], [exc, exc], u_v=np.zeros((2, 49, 4)))
    with pytest.raises(ConfigError, match="NaN or inf"):
        simulate_batch([V, V], [exc, exc], u_v=np.full((2, 50, 4), np.nan))
