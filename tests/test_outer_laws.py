"""Baseline outer laws (firmware_model/outer_laws.py), their LQR design
(studies/design/lqr_design.py) and the ideal force actuator (plant.model.advance with ACT_FORCE,
closedloop with actuator="ideal"), against independent computations: scipy's Riccati solver, a
finite-difference linearisation of the nonlinear plant, closed-form statics, scipy's DOP853 and
hand-built modal forces."""

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg

from afsmc_common import ConfigError as LawConfigError
from closedloop.evaluate import evaluate_batch
from closedloop.force import run_force_loop
from closedloop.loop import run_closed_loop
from firmware_model import outer_laws as ol
from plant import comfort, model
from plant.params import ConfigError, VehicleParams
from plant.sensors import read_sensors
from plant.sim import make_excitation, simulate
from studies.design import lqr_design as L

V = VehicleParams()
OTHER = V.replace(sprung_mass_kg=1700.0, pitch_inertia_kgm2=2900.0, spring_front_n_per_m=26000.0, cg_to_front_m=1.2)


@pytest.mark.parametrize("v", [V, OTHER], ids=["paper car", "other car"])
def test_linear_model_matches_plant_finite_differences(v):
    lm = L.linear_model(v)
    ea = np.sort_complex(np.linalg.eigvals(lm.A))
    ej = np.sort_complex(np.linalg.eigvals(L.plant_jacobian(v)))
    np.testing.assert_allclose(ea, ej, rtol=1e-6)


def test_passive_eigenfrequencies_are_the_cars():
    """Body modes near 1-1.5 Hz, wheel hop near sqrt((ks + kt) / mu) / 2 pi (11.1 / 11.6 Hz)."""
    w = np.abs(np.linalg.eigvals(L.linear_model(V).A)) / (2 * np.pi)
    w = np.unique(np.round(w, 6))
    assert np.all((w[:3] > 0.9) & (w[:3] < 1.6))
    hop = np.sqrt((np.array([19960.0, 17500.0]) + 175500.0) / np.array([40.0, 35.5])) / (2 * np.pi)
    assert w[3:].min() == pytest.approx(min(hop), rel=0.02) and w[3:].max() == pytest.approx(max(hop), rel=0.02)


@pytest.mark.parametrize("v", [V, OTHER], ids=["paper car", "other car"])
def test_lqr_gain_equals_scipy_riccati_and_is_stabilising(v):
    w = L.LqrWeights(rho_travel=2.0, rho_tyre=0.5, rho_force=0.05, pitch=3.0)
    lm = L.linear_model(v)
    doc = L.design(v, w)
    a, b, q, r, n = L.cost_matrices(v, lm, w)
    p = scipy.linalg.solve_continuous_are(a, b, q, r, s=n)
    k = np.linalg.solve(r, b.T @ p + n.T)
    np.testing.assert_allclose(np.array(doc["K_reduced"]), k, rtol=1e-7, atol=1e-9 * np.abs(k).max())
    eig = np.linalg.eigvals(a - b @ k)
    assert np.max(eig.real) < -0.1 and doc["closed_loop_max_real_per_s"] == pytest.approx(np.max(eig.real), rel=1e-6)
    # K acting on the runtime coordinates equals K on a warp-free road's design state
    z = np.random.default_rng(1).normal(size=L.N_Z + ol.N_LQR_F)
    np.testing.assert_allclose(np.array(doc["K"]) @ (L.measured_maps(lm)[1] @ z), k @ z, rtol=1e-9, atol=1e-9)


def test_comfort_filters_are_the_weightings():
    """The LQR's filter realisation has the frequency response of Wk / We without band limits."""
    from plant.comfort import analog_sections

    af, bf, cf = L.comfort_filters()
    for ch, name in enumerate(("Wk", "We", "We")):
        for f in (0.5, 1.0, 4.0, 12.0):
            s = 2j * np.pi * f
            h = (cf @ np.linalg.solve(s * np.eye(af.shape[0]) - af, bf))[ch, ch]
            want = np.prod([np.polyval(b, s) / np.polyval(a, s) for b, a, _ in analog_sections(name)[2:]])
            assert h == pytest.approx(want, rel=1e-9)
        assert np.all(np.delete((cf @ np.linalg.solve(2j * np.eye(af.shape[0]) - af, bf))[ch], ch) == 0)


def test_lqr_state_estimate_from_sensors():
    """x_hat from two consecutive sensor frames of a passive run: d, q', W' exact; the tyre
    deflection from the wheel's equation within the one-sample difference of W'."""
    ex = make_excitation("iso8608:C", None, duration_s=2.0, speed_mps=20.0, seed=4, vehicle=V)
    res = simulate(V, ex)
    p = V.to_array()
    params = ol.lqr_params_from_dict(L.design(V, L.LqrWeights()))  # no low pass on the estimate
    state, x_hat = ol.new_law_state()
    sens = np.zeros((4, 5))
    err, ref = [], []
    for k in range(1500, 1700):
        read_sensors(res.x[k], p, model.ACT_NONE, sens)
        ol.lqr_state(sens, params, state, x_hat)
        if k == 1500:
            continue
        np.testing.assert_allclose(x_hat[0:4], res.Z[k] - res.W[k], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(x_hat[8:11], res.x[k, 7:10], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(x_hat[11:15], res.x[k, 10:14], rtol=0, atol=0)
        err.append(x_hat[4:8] - (res.W[k] - res.road_m[k]))
        ref.append(res.W[k] - res.road_m[k])
    assert np.sqrt(np.mean(np.square(err))) < 0.05 * np.sqrt(np.mean(np.square(ref)))


def test_skyhook_modal_forces():
    ch, cr, cp = 3000.0, 1500.0, 8000.0
    prm = ol.skyhook_params(c_heave_ns_per_m=ch, c_roll_nms_per_rad=cr, c_pitch_nms_per_rad=cp,
                            c_rel_ns_per_m=500.0, c_ground_ns_per_m=700.0, f_max_n=1e9)  # fmt: skip
    t = V.corner_transform()
    q_dot = np.array([0.1, -0.2, 0.05])
    sens = np.zeros((4, 5))
    sens[:, 1] = t @ q_dot
    sens[:, 3] = np.array([0.3, -0.1, 0.2, 0.4])
    f = np.zeros(4)
    state, _ = ol.new_law_state()
    ol.skyhook_groundhook(sens, prm, state, f)
    extra = 500.0 * (sens[:, 1] - sens[:, 3]) + 700.0 * sens[:, 3]
    # the skyhook part's generalised force is -diag(c) q', with the minimum-norm distribution
    np.testing.assert_allclose(t.T @ (f - extra), -np.array([ch, cr, cp]) * q_dot, rtol=1e-12)
    sky = f - extra
    assert abs(sky @ np.array([1, -1, 1, -1])) < 1e-9  # no warp force (minimum norm)
    clipped = ol.skyhook_params(c_heave_ns_per_m=1e5, c_roll_nms_per_rad=0.0, c_pitch_nms_per_rad=0.0, f_max_n=100.0)
    ol.skyhook_groundhook(sens, clipped, ol.new_law_state()[0], f)
    np.testing.assert_array_equal(np.abs(f), 100.0)


def test_bad_law_parameters_are_named():
    with pytest.raises(LawConfigError, match="c_heave_ns_per_m"):
        ol.skyhook_params(c_heave_ns_per_m=-1.0, c_roll_nms_per_rad=0.0, c_pitch_nms_per_rad=0.0)
    with pytest.raises(LawConfigError, match="schema must be 'afsmc-lqr/1'"):
        ol.lqr_params_from_dict({"schema": "x"})
    ex = make_excitation("zero", None, duration_s=0.01, vehicle=V)
    with pytest.raises(ConfigError, match="outer law 'sky' must be one of"):
        run_force_loop(V, ex, "sky", actuator="ideal")


def test_ideal_force_statics():
    """A constant force f on every corner, flat road: W -> 0 and ks (d + theta d^3) = f."""
    ex = make_excitation("zero", None, duration_s=8.0, vehicle=V)
    f = np.array([600.0, 600.0, 400.0, 400.0])
    x = np.zeros(model.N_X)
    work = model.new_work()
    for k in range(8000):
        model.advance(x, f, ex.road_m, ex.road_rate_mps, ex.torque_nm, 20 * k, 10, V.to_array(), model.ACT_FORCE, 1e-4, work)
    ks = V.corner_values(V.spring_front_n_per_m, V.spring_rear_n_per_m)
    d = np.array([model.corner_kinematics(x, V.to_array(), j)[2] for j in range(4)])
    np.testing.assert_allclose(ks * (d + V.nonlinearity * d**3), f, rtol=2e-3)
    np.testing.assert_allclose(x[3:7], 0.0, atol=1e-6)


def test_ideal_force_dynamics_match_dop853():
    """A sinusoidal corner force pattern (held per ms) vs DOP853 on the passive rhs + force term
    written out here (body: T^T f, wheels: -f / mu)."""
    ex = make_excitation("zero", None, duration_s=0.5, vehicle=V)
    p = V.to_array()
    t_s = np.arange(500) * 1e-3
    fs = np.stack([800 * np.sin(2 * np.pi * 3 * t_s), 500 * np.cos(2 * np.pi * 5 * t_s),
                   -300 * np.sin(2 * np.pi * 2 * t_s), 200 * np.ones_like(t_s)], axis=1)  # fmt: skip
    x = np.zeros(model.N_X)
    work = model.new_work()
    for k in range(500):
        model.advance(x, fs[k], ex.road_m, ex.road_rate_mps, ex.torque_nm, 20 * k, 10, p, model.ACT_FORCE, 1e-4, work)
    t = V.corner_transform()
    minv = 1.0 / np.array([V.sprung_mass_kg, V.roll_inertia_kgm2, V.pitch_inertia_kgm2])
    mu = V.corner_values(V.unsprung_front_kg, V.unsprung_rear_kg)
    z4, dx = np.zeros(4), np.zeros(model.N_X)

    def rhs(tt, y):
        f = fs[min(int(tt / 1e-3), 499)]
        model.rhs(y, z4, z4, z4, np.zeros(2), p, False, dx)
        out = dx.copy()
        out[7:10] += minv * (t.T @ f)
        out[10:14] -= f / mu
        return out

    y = np.zeros(model.N_X)
    for k in range(500):  # integrate sample by sample so the held force's steps are respected
        y = scipy.integrate.solve_ivp(rhs, (k * 1e-3, (k + 1) * 1e-3 - 1e-12), y, method="DOP853", rtol=1e-11, atol=1e-13).y[:, -1]
    np.testing.assert_allclose(x[:14], y[:14], rtol=1e-5, atol=1e-9 * np.abs(y[:14]).max())


def test_ideal_actuator_zero_demand_is_the_passive_plant_and_laws_beat_it():
    """Through closedloop: Fd = 0 on the ideal actuator is exactly the passive car (plant.sim, no
    controller); the batch evaluator's comfort columns of a skyhook on the ideal actuator equal the
    offline metrics of the fused loop's run, and the skyhook beats passive's Wk heave."""
    ex = make_excitation("iso8608:C", None, duration_s=4.0, speed_mps=20.0, seed=11, vehicle=V)
    zero = run_force_loop(V, ex, "zero", actuator="ideal")
    np.testing.assert_array_equal(zero.x[:, :14], simulate(V, ex).x[:, :14])
    sky = ol.skyhook_params(c_heave_ns_per_m=4000.0, c_roll_nms_per_rad=1500.0, c_pitch_nms_per_rad=6000.0)
    tab = evaluate_batch(V, [ex], "skyhook", sky[None], actuator="ideal")
    off = comfort.comfort_metrics(run_closed_loop(V, ex, "skyhook", gains=sky, actuator="ideal"), V)
    for k in ("heave_wk_rms", "roll_w_rms", "pitch_w_rms", "tyre_load_rms_n", "travel_max_m"):
        assert tab.comfort(k)[0, 0] == pytest.approx(off[k], rel=1e-9), k
    passive = comfort.comfort_metrics(simulate(V, ex), V)
    assert tab.comfort("heave_wk_rms")[0, 0] < 0.97 * passive["heave_wk_rms"]


def test_skyhook_high_pass_forgets_a_constant_rate():
    """With f_hp the skyhook force of a constant body rate decays as alpha^k (backward-Euler HP),
    while a rate well above f_hp passes nearly unchanged."""
    prm = ol.skyhook_params(c_heave_ns_per_m=1000.0, c_roll_nms_per_rad=0.0, c_pitch_nms_per_rad=0.0, f_hp_hz=1.0, f_max_n=1e9)
    alpha = 1.0 / (1.0 + 2 * np.pi * 1e-3)
    state, _ = ol.new_law_state()
    sens = np.zeros((4, 5))
    f = np.zeros(4)
    forces = []
    for k in range(400):
        sens[:, 1] = 0.2 if k > 0 else 0.0
        ol.skyhook_groundhook(sens, prm, state, f)
        forces.append(f[0])
    # a pure heave force with no pitch moment: front corners carry b / (2 (a + b)) of it
    share = V.cg_to_rear_m / (2 * V.wheelbase_m)
    want = -share * 1000.0 * 0.2 * alpha ** (np.arange(1, 400))
    np.testing.assert_allclose(forces[1:], want, rtol=1e-9)


def test_zoh_discretisation_is_scipy_signals_bit_for_bit():
    """outer_laws.zoh_discretise (the LQR filter's discretisation without importing scipy.signal)
    against scipy.signal.cont2discrete "zoh": the shipped filter and random systems, the same
    bits."""
    import json

    import scipy.signal

    from firmware_model.gains import GAINS_DIR

    doc = json.loads((GAINS_DIR / "lqr.json").read_text())
    cases = [(np.asarray(doc["filter"]["A"], dtype=np.float64), np.asarray(doc["filter"]["B"], dtype=np.float64))]
    rng = np.random.default_rng(7)
    cases += [(rng.normal(size=(n, n)) * 30.0, rng.normal(size=(n, m))) for n, m in ((3, 1), (6, 3), (8, 2))]
    for a, b in cases:
        for h_s in (1e-3, 2.5e-4):
            want = scipy.signal.cont2discrete((a, b, np.zeros((1, a.shape[0])), np.zeros((1, b.shape[1]))), h_s,
                                              method="zoh")
            ad, bd = ol.zoh_discretise(a, b, h_s)
            assert np.array_equal(ad, want[0]) and np.array_equal(bd, want[1])
