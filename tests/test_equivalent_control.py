"""afsmc-eq: the AFSMC with a nominal-model equivalent control (issue 12).

The law's extra term (firmware_model.outer_laws.equivalent_force) against an independent
numpy expression of the documented formula, the gain file's block and its errors, the law with a
zero block against afsmc-force (bit for bit), and the shipped gains against the comfort they were
tuned for on a road no tuning run used.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from numba import njit

from afsmc_common import ConfigError
from closedloop import registry
from closedloop.evaluate import EV_INDEX, evaluate_batch
from closedloop.loop import run_closed_loop
from firmware_model import outer_laws as ol
from firmware_model.gains import GAINS_DIR, EquivalentGains, GainSet, load_gains
from plant.params import VehicleParams
from plant.sim import make_excitation

VEHICLE = VehicleParams()


@njit(cache=True)
def _eq_all(sensors, params, out):
    for c in range(4):
        out[c] = ol.equivalent_force(c, sensors, params)


def _expected(sensors, eq):
    """fade_d(|d|) fade_v(|d'|) (k_rel d + c_rel d') + c_gnd W' - end stop, fades linear from 1 at
    *_on to 0 at *_off (np.interp: another implementation of the same piecewise line), the end stop
    k_end (d - d_end) beyond +d_end and k_end (d + d_end) beyond -d_end (a dead band between)."""
    out = np.zeros(4)
    for c in range(4):
        k, cr, cg, d_on, d_off, v_on, v_off, d_end, k_end = eq[c]
        z, zd, w, wd = sensors[c, :4]
        d, dd = z - w, zd - wd
        fade = np.interp(abs(d), [d_on, d_off], [1.0, 0.0]) * np.interp(abs(dd), [v_on, v_off], [1.0, 0.0])
        stop = k_end * (d - d_end) if d > d_end else (k_end * (d + d_end) if d < -d_end else 0.0)
        out[c] = fade * (k * d + cr * dd) + cg * wd - stop
    return out


def test_equivalent_force_is_the_documented_formula():
    rng = np.random.default_rng(5)
    for _ in range(400):
        eq = np.column_stack([rng.uniform(-2e4, 2e4, 4), rng.uniform(-2e3, 2e3, 4), rng.uniform(0, 6e3, 4),
                              rng.uniform(0, 0.05, 4)])
        eq = np.column_stack([eq, eq[:, 3] + rng.uniform(1e-3, 0.05, 4), rng.uniform(0, 1.0, 4)])
        eq = np.column_stack([eq, eq[:, 5] + rng.uniform(1e-2, 1.0, 4), rng.uniform(0, 0.1, 4), rng.uniform(0, 2e5, 4)])
        sensors = np.zeros((4, 7))
        # travel and relative speed across the three regions of both fades
        sensors[:, 0] = rng.uniform(-0.12, 0.12, 4)
        sensors[:, 2] = rng.uniform(-0.02, 0.02, 4)
        sensors[:, 1] = rng.uniform(-2.5, 2.5, 4)
        sensors[:, 3] = rng.uniform(-1.0, 1.0, 4)
        params = np.ascontiguousarray(eq.reshape(-1))
        got = np.zeros(4)
        _eq_all(sensors, params, got)
        np.testing.assert_allclose(got, _expected(sensors, eq), rtol=1e-12, atol=1e-9)
    # the layout the gain file maps to
    assert (ol.EQ_K_REL, ol.EQ_C_REL, ol.EQ_C_GND, ol.EQ_D_ON, ol.EQ_D_OFF, ol.EQ_V_ON, ol.EQ_V_OFF, ol.EQ_D_END,
            ol.EQ_K_END) == tuple(range(9))
    assert ol.N_EQ == 4 * ol.N_EQ_CORNER == 4 * len(EquivalentGains.keys())


def test_end_stop_in_closed_form():
    """The end stop alone (cancellation and groundhook zero) on sensor rows beyond and within
    d_end, by hand: d_end 0.05 m, k_end 100 kN/m; |d| = 0.07 m pushes 2000 N back towards static
    in either direction, |d| = 0.04 m and |d| = d_end none; with the cancellation on as well (inside
    its travel fade) the two add."""
    row = [0.0, 0.0, 0.0, 0.03, 0.06, 0.8, 1.6, 0.05, 1e5]
    params = np.array(row * 4)
    sensors = np.zeros((4, 7))
    sensors[:, 0] = [0.07, -0.07, 0.04, 0.05]  # Z
    sensors[:, 2] = [0.0, 0.0, 0.0, 0.0]  # W
    got = np.zeros(4)
    _eq_all(sensors, params, got)
    np.testing.assert_allclose(got, [-2000.0, 2000.0, 0.0, 0.0], rtol=1e-12, atol=1e-9)
    # with W moving: d = Z - W is what counts (Z 0.03, W -0.05: d = 0.08, 3000 N)
    sensors[0, 0], sensors[0, 2] = 0.03, -0.05
    # the cancellation inside its fades adds to the stop: k_rel 2000 N/m at d = -0.055 (fade
    # (0.06 - 0.055) / 0.03 = 1/6 at zero relative speed): -110 / 6 N, the stop +500 N
    row2 = [2000.0, 0.0, 0.0, 0.03, 0.06, 0.8, 1.6, 0.05, 1e5]
    params[9:18] = row2
    sensors[1, 0], sensors[1, 2] = -0.045, 0.01
    _eq_all(sensors, params, got)
    np.testing.assert_allclose(got[:2], [-3000.0, 500.0 - 2000.0 * 0.055 / 6.0], rtol=1e-12, atol=1e-9)


def _eq_block(**over):
    d = {"k_rel_n_per_m": -2000.0, "c_rel_ns_per_m": 400.0, "c_gnd_ns_per_m": 100.0, "d_on_m": 0.03,
         "d_off_m": 0.06, "v_on_mps": 0.8, "v_off_mps": 1.6}
    d.update(over)
    return d


def test_gain_file_block_round_trips_and_refuses_bad_values(tmp_path):
    base = load_gains(GAINS_DIR / "afsmc_force.json")
    gs = base.with_equivalent(_eq_block())
    p = tmp_path / "eq.json"
    p.write_text(json.dumps(gs.to_dict()))
    back = load_gains(p)
    assert back.equivalent == gs.equivalent and back.inner == gs.inner
    np.testing.assert_array_equal(back.equivalent_array()[:7], [-2000.0, 400.0, 100.0, 0.03, 0.06, 0.8, 1.6])
    doc = gs.to_dict()
    for corner, field, value, msg in [
        ("RR", "d_off_m", 0.02, "corner RR: equivalent control d_off_m = 0.02 must be > d_on_m = 0.03"),
        ("FL", "v_off_mps", 0.8, "corner FL: equivalent control v_off_mps = 0.8 must be > v_on_mps = 0.8"),
        ("FR", "c_gnd_ns_per_m", -1.0, "corner FR: gain 'c_gnd_ns_per_m' = -1.0 is out of range [0, 6000]"),
        ("RL", "k_rel_n_per_m", 3e4, "corner RL: gain 'k_rel_n_per_m' = 30000.0 is out of range [-20000, 20000]"),
        ("FL", "k_end_n_per_m", -1.0, "corner FL: gain 'k_end_n_per_m' = -1.0 is out of range [0, 200000]"),
        ("RR", "d_end_m", 0.25, "corner RR: gain 'd_end_m' = 0.25 is out of range [0, 0.2]"),
        ("FR", "k_end_n_per_m", "hard", "corner FR: gain 'k_end_n_per_m' must be a number in [0, 200000], got str 'hard'"),
    ]:
        bad = json.loads(json.dumps(doc))
        bad["equivalent"][corner][field] = value
        p.write_text(json.dumps(bad))
        with pytest.raises(ConfigError) as e:
            load_gains(p)
        assert str(e.value) == f"gain file '{p}': {msg}"
    # a block written before the end stop existed (no d_end_m / k_end_n_per_m) has none: k_end 0
    old = json.loads(json.dumps(doc))
    for corner in old["equivalent"].values():
        corner.pop("d_end_m", None), corner.pop("k_end_n_per_m", None)
    p.write_text(json.dumps(old))
    assert [(g.d_end, g.k_end) for g in load_gains(p).equivalent] == [(0.1, 0.0)] * 4
    assert "k_end_n_per_m" in gs.to_dict()["equivalent"]["FL"]  # and every file written since carries them
    legacy = load_gains(GAINS_DIR / "tuned_afsmc.json")  # no inner block: the paper's FOPID loop
    with pytest.raises(ConfigError, match="needs an AFSMC gain set with an 'inner' block"):
        GainSet(legacy.controller, legacy.corners, {}, None, gs.equivalent)


def test_registry_pairs_the_block_with_its_controller():
    gs = load_gains(GAINS_DIR / "afsmc_force.json").with_equivalent(_eq_block())
    with pytest.raises(ConfigError, match="'equivalent' block, which controller 'afsmc-force' would ignore; run it with 'afsmc-eq'"):
        registry.resolve_gains("afsmc-force", gs)
    with pytest.raises(ConfigError, match="controller 'afsmc-eq' needs a gain set with an 'equivalent' block"):
        registry.resolve_gains("afsmc-eq", load_gains(GAINS_DIR / "afsmc_force.json"))
    ctrl = registry.make_controller("afsmc-eq", gs)
    np.testing.assert_array_equal(ctrl.kernel_args()[6], gs.equivalent_array())


def test_zero_equivalent_control_is_afsmc_force_bit_for_bit():
    exc = make_excitation("iso8608:D", "braking:0.5:0.2:0.1:0.3", duration_s=0.6, speed_mps=25.0, seed=8, vehicle=VEHICLE)
    base = registry.resolve_gains("afsmc-force")
    zero = base.with_equivalent(_eq_block(k_rel_n_per_m=0.0, c_rel_ns_per_m=0.0, c_gnd_ns_per_m=0.0))
    a = run_closed_loop(VEHICLE, exc, "afsmc-force", gains=base)
    b = run_closed_loop(VEHICLE, exc, "afsmc-eq", gains=zero)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.u, b.u)
    # and the block is not ignored: a damper cancellation changes the run
    c = run_closed_loop(VEHICLE, exc, "afsmc-eq", gains=base.with_equivalent(_eq_block()))
    assert not np.array_equal(a.u, c.u)


def test_shipped_gains_ride_better_than_afsmc_force_on_an_unseen_road():
    """iso8608:C at 17 m/s, seed 4711, 8 s: no training or validation run uses it. Ratios to
    passive: the equivalent control's point is the Wk heave the AFSMC law alone cannot lower
    (0.955 there); the valve stays out of saturation and the command free of chatter."""
    gs = registry.resolve_gains("afsmc-eq")
    assert gs.provenance.get("protocol") == "comfort", "the shipped file is the comfort protocol's winner"
    exc = [make_excitation("iso8608:C", None, duration_s=8.0, speed_mps=17.0, seed=4711, vehicle=VEHICLE)]
    p = evaluate_batch(VEHICLE, exc, "passive", np.zeros((1, 4, 8))).table[0, 0]
    f = evaluate_batch(VEHICLE, exc, "afsmc-force", [registry.resolve_gains("afsmc-force")]).table[0, 0]
    e = evaluate_batch(VEHICLE, exc, "afsmc-eq", [gs]).table[0, 0]
    wk = EV_INDEX["heave_wk_rms"]
    assert e[wk] / p[wk] < 0.90 and e[wk] / p[wk] < f[wk] / p[wk] - 0.05
    for k in ("roll_w_rms", "pitch_w_rms"):
        assert e[EV_INDEX[k]] / p[EV_INDEX[k]] < 0.85
    assert e[EV_INDEX["tyre_load_rms_n"]] / p[EV_INDEX["tyre_load_rms_n"]] <= 1.2
    assert e[EV_INDEX["saturation_fraction"]] < 0.05 and e[EV_INDEX["command_hf_fraction"]] < 0.05
