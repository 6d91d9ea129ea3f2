"""Body torques: shapes, magnitudes, the sign convention against the simulated car, parsing."""

import numpy as np
import pytest

from plant import torques
from plant.params import ConfigError, VehicleParams
from plant.sim import Excitation, make_excitation, simulate
from plant.torques import TorqueEvent, TorqueSpec, parse_torque, torque_table

V = VehicleParams()
G = 9.80665


def test_default_braking_trapezoid_by_hand():
    t = np.array([0.0, 0.99, 1.0, 1.1, 1.2, 1.7, 2.2, 2.3, 2.4, 3.0])
    tq = torque_table("braking", t, vehicle=V)
    peak = 1460.0 * 0.5 * G * 0.55  # Ms * 0.5 g * h_cg = 3937.37 N m
    expected_shape = np.array([0, 0, 0, 0.5, 1, 1, 1, 0.5, 0, 0])
    np.testing.assert_allclose(tq[:, 1], -peak * expected_shape, rtol=1e-12, atol=1e-9)
    assert np.all(tq[:, 0] == 0.0)


def test_cornering_and_parameterised_forms():
    t = np.linspace(0.0, 5.0, 5001)
    tq = torque_table("cornering:0.3:0.5:0.1:2", t, vehicle=V)
    assert np.min(tq[:, 0]) == pytest.approx(-1460.0 * 0.3 * G * 0.55)
    assert np.all(tq[:, 1] == 0.0)
    on = np.nonzero(tq[:, 0])[0]
    assert t[on[0]] == pytest.approx(0.501, abs=1e-9)  # first sample after the start
    assert t[on[-1]] == pytest.approx(2.699, abs=1e-9)  # 0.5 + 0.1 + 2 + 0.1 = 2.7 s
    right = torque_table("cornering:-0.3:0.5:0.1:2", t, vehicle=V)
    np.testing.assert_allclose(right, -tq)
    step = torque_table("step:100:-200:0.5", t, vehicle=V)
    np.testing.assert_array_equal(step[:, 0], np.where(t >= 0.5, 100.0, 0.0))
    np.testing.assert_array_equal(step[:, 1], np.where(t >= 0.5, -200.0, 0.0))
    box = torque_table("trapezoid:10:20:1:0:0.5", t, vehicle=V)  # zero ramp: a rectangle
    np.testing.assert_array_equal(box[:, 1], np.where((t >= 1.0) & (t < 1.5), 20.0, 0.0))
    both = torque_table("braking+cornering", t, vehicle=V)
    np.testing.assert_allclose(both, torque_table("braking", t, vehicle=V) + torque_table("cornering", t, vehicle=V))
    for none in (None, "none", "", " NONE "):
        assert not torque_table(none, t, vehicle=V).any()


def test_torque_scales_with_mass_and_cg_height():
    t = np.array([1.5])
    heavy = V.replace(sprung_mass_kg=2000.0)
    assert torque_table("braking", t, vehicle=heavy)[0, 1] == pytest.approx(-2000.0 * 0.5 * G * 0.55)
    assert torque_table("braking", t, vehicle=V, cg_height_m=0.4)[0, 1] == pytest.approx(-1460.0 * 0.5 * G * 0.4)


def _steady(torque_spec):
    ex = make_excitation("zero", torque_spec, duration_s=2.4, vehicle=V)
    return simulate(V, ex)


def test_braking_pitches_the_nose_down():
    res = _steady("braking")
    k = int(2.1 / res.dt_s)  # late in the 1 s hold
    z = res.Z[k]
    assert z[0] < -0.01 and z[1] < -0.01  # front corners go down by centimetres
    assert z[2] > 0.01 and z[3] > 0.01  # rear corners rise
    assert res.x[k, 2] < 0.0  # pitch negative: nose down


def test_static_body_attitude_under_constant_torques():
    # Steady state of a constant torque against the linear corner stiffnesses (suspension spring in
    # series with the tyre): K [Zc, roll, pitch] = [0, Tx, Ty] with K = T^T diag(k) T. The cubic
    # spring term changes this by theta dl^2 ~ 1e-4.
    tx, ty = 1500.0, -3937.37
    res = simulate(V, make_excitation("zero", f"step:{tx}:{ty}:0.5", duration_s=8.0, vehicle=V))
    kf = 1.0 / (1.0 / 19960.0 + 1.0 / 175500.0)
    kr = 1.0 / (1.0 / 17500.0 + 1.0 / 175500.0)
    h, a, b = 1.51 / 2, 1.011, 1.803
    T = np.array([[1, -h, a], [1, h, a], [1, h, -b], [1, -h, -b]])
    K = T.T @ np.diag([kf, kf, kr, kr]) @ T
    expected = np.linalg.solve(K, [0.0, tx, ty])
    settled = res.x[-1000:, :3].mean(axis=0)
    np.testing.assert_allclose(settled, expected, rtol=2e-3)
    assert expected[1] > 0 and expected[2] < 0


def test_left_turn_rolls_the_body_right_side_down():
    res = _steady("cornering")
    k = int(2.1 / res.dt_s)
    z = res.Z[k]
    assert z[1] < -0.01 and z[2] < -0.01  # FR and RR down (outside of a left turn)
    assert z[0] > 0.01 and z[3] > 0.01  # FL and RL up
    assert res.x[k, 1] < 0.0


def test_make_excitation_uses_these_torques():
    ex = make_excitation("zero", "braking:0.3", duration_s=3.0, vehicle=V)
    np.testing.assert_array_equal(ex.torque_nm, torque_table("braking:0.3", ex.time_s(), vehicle=V))
    assert ex.torque_nm.shape == (Excitation.grid(3.0, 1e-4).size, 2)


def test_parse_round_trip():
    for text in ("braking", "cornering:-0.2:0.5", "step:10:0", "trapezoid:1:2:3:0.5:1", "braking:0.3+step:5:5:2"):
        spec = parse_torque(text)
        assert isinstance(spec, TorqueSpec)
        assert parse_torque(str(spec)) == spec
    assert parse_torque("braking").events == (TorqueEvent("braking", level_g=0.5, start_s=1.0, ramp_s=0.2, hold_s=1.0),)
    assert str(parse_torque(None)) == "none"


@pytest.mark.parametrize(
    "spec, words",
    [
        ("brake", ["unknown kind 'brake'", "braking"]),
        ("braking:x", ["g 'x' is not a number"]),
        ("braking:0", ["deceleration 0.0 g", "0 < g <= 1.5"]),
        ("braking:2", ["deceleration 2.0 g"]),
        ("braking:-0.5", ["deceleration -0.5 g"]),
        ("braking:0.5:-1", ["start_s = -1.0 s", "0 <= value"]),
        ("braking:0.5:1:-0.2", ["ramp_s = -0.2 s"]),
        ("braking:0.5:1:0.2:inf", ["hold 'inf' must be finite"]),
        ("braking:0.5:1:0.2:1:9", ["braking takes", "5 field"]),
        ("cornering:0", ["lateral acceleration 0.0 g", "left turn"]),
        ("cornering:-3", ["lateral acceleration -3.0 g"]),
        ("step", ["step takes", "TX_NM"]),
        ("step:1", ["step takes", "TY_NM"]),
        ("step:1:2:3:4", ["step takes"]),
        ("step:1e6:0", ["tx_nm = 1000000.0 N m", "|T| <= 50000"]),
        ("trapezoid:0:-9e5", ["ty_nm = -900000.0 N m"]),
        ("trapezoid:1::3", ["empty field"]),
        ("braking+", ["empty term around '+'"]),
        ("braking++cornering", ["empty term"]),
    ],
)
def test_bad_torque_spec_names_the_problem(spec, words):
    with pytest.raises(ConfigError) as info:
        torque_table(spec, np.zeros(3), vehicle=V)
    message = str(info.value)
    assert "\n" not in message
    for w in words:
        assert w in message, (spec, message)


def test_bad_torque_arguments():
    with pytest.raises(ConfigError, match="CG height 0.0 m"):
        torque_table("braking", np.zeros(3), vehicle=V, cg_height_m=0.0)
    with pytest.raises(ConfigError, match="t_s"):
        torque_table("braking", np.zeros((2, 2)), vehicle=V)
    with pytest.raises(ConfigError, match="must be a string"):
        parse_torque(3)
    with pytest.raises(ConfigError, match="unknown"):
        TorqueEvent("roll")
    assert torques.CG_HEIGHT_M == 0.55


def test_a_sum_of_events_is_bounded_as_each_event_is():
    # Issue 14: 200 stacked 0.5 g braking events made a 787 kN m pitch torque and 6.7 m of travel.
    # Each braking/cornering event is at most 1.5 g (Ms 1.5 g h_cg = 11.82 kN m for this car);
    # the sum is held to the same bound at every instant, and refused past it (not clipped).
    t = np.linspace(0.0, 4.0, 4001)
    bound = 1460.0 * 1.5 * G * 0.55
    with pytest.raises(ConfigError) as info:
        torque_table("+".join(["braking"] * 200), t, vehicle=V)
    message = str(info.value)
    assert "\n" not in message and "(200 events)" in message and len(message) < 300
    assert "pitch torque Ty of 787" in message and f"|sum| <= {bound / 1e3:.4g} kN m" in message
    with pytest.raises(ConfigError, match="roll torque Tx"):
        torque_table("cornering:1+cornering:0.6", t, vehicle=V)
    # up to the bound is fine: three 0.5 g events make 1.5 g (to rounding)
    three = torque_table("braking+braking+braking", t, vehicle=V)
    assert np.abs(three[:, 1]).max() == pytest.approx(bound, rel=1e-12)
    # events that do not overlap in time may each reach the bound; braking and cornering are two axes
    torque_table("braking:1.5:0.5:0.1:0.5+braking:1.5:2:0.1:0.5", t, vehicle=V)
    torque_table("braking:1.5+cornering:1.5", t, vehicle=V)
    # with a trapezoid term the bound is its own (|T| <= 5e4 N m)
    torque_table("braking:1.5+trapezoid:0:-30000", t, vehicle=V)
    with pytest.raises(ConfigError, match="50 kN m"):
        torque_table("trapezoid:0:-30000+trapezoid:0:-30000", t, vehicle=V)
    # and through the CLI: one line, exit 2
    from afsmc_cli.main import main

    assert main(["simulate", "--duration", "1.5", "--torque", "+".join(["braking"] * 200)]) == 2  # refused before any run
