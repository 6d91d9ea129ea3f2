"""Gates of the inner force loop (issue 12; docs/controller.md, "Inner force loop").

Every ratio is against the passive car (plant.sim.simulate, actuator removed) on the same road;
tracking is measured against the demand the loop was given, with filters and DFTs from
numpy/scipy, not from the code under test. The roads, speeds and seeds here are not the ones
the gains were picked on (iso8608:C, 20 m/s, seed 1, 3 s).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from firmware_model import force_loop as fl
from firmware_model.gains import ConfigError, GainSet, InnerGains, default_gains, load_gains, save_gains
from closedloop.force import DEFAULT_INNER_GAINS, robustness_corners, run_force_loop
from closedloop.loop import run_closed_loop
from plant.metrics import ride_metrics
from plant.params import VehicleParams
from plant.sim import make_excitation, simulate

V = VehicleParams()
COMFORT = ("heave_acc_wk_rms", "heave_acc_rms", "pitch_acc_rms", "roll_acc_rms", "tyre_load_rms_ratio")


def ratios(v, res, passive):
    a, b = ride_metrics(res, v), ride_metrics(passive, v)
    return {k: a[k] / b[k] for k in COMFORT}


def hf_share(u, dt_s=1e-3, f_hz=50.0):
    spec = np.abs(np.fft.rfft(u - u.mean(axis=0), axis=0)) ** 2
    f = np.fft.rfftfreq(u.shape[0], dt_s)
    return float(spec[f > f_hz].sum() / spec.sum())


def _gains(**inner):
    g = np.array(DEFAULT_INNER_GAINS, dtype=float)
    for k, v in inner.items():
        g[InnerGains.keys().index(k)] = v
    return g


# ---------------------------------------------------------------- (a) transparency
@pytest.mark.parametrize("road, speed, torque", [("iso8608:C", 15.0, None), ("iso8608:B", 25.0, "braking")])
def test_zero_demand_is_transparent(road, speed, torque):
    ex = make_excitation(road, torque, duration_s=4.0, speed_mps=speed, seed=7, vehicle=V)
    passive = simulate(V, ex)
    res = run_force_loop(V, ex, "zero")
    r = ratios(V, res, passive)
    assert all(abs(x - 1.0) <= 0.03 for x in r.values()), r


def test_transparency_catches_a_late_feedforward():
    # mutation: no one-sample prediction of dv (what the valve needs by the time it acts)
    ex = make_excitation("iso8608:C", duration_s=4.0, speed_mps=15.0, seed=7, vehicle=V)
    passive = simulate(V, ex)
    res = run_force_loop(V, ex, "zero", inner_config=fl.InnerLoopConfig(predict_samples=0.0),
                         inner_gains=_gains(kF=100.0, ga=0.0))
    r = ratios(V, res, passive)
    assert max(abs(x - 1.0) for x in r.values()) > 0.03, r


# ---------------------------------------------------------------- (b) force tracking
def band_rms(x, lo_hz=0.5, hi_hz=10.0, fs_hz=1000.0):
    sos = scipy.signal.butter(4, [lo_hz, hi_hz], btype="bandpass", fs=fs_hz, output="sos")
    y = scipy.signal.sosfiltfilt(sos, x, axis=0)
    return np.sqrt(np.mean(y[500:-500] ** 2, axis=0))


def tracking_error_share(res):
    fd = res.diag[:, :, fl.FD_FD]
    return band_rms(fd - res.F) / band_rms(fd)


@pytest.mark.parametrize("outer, kw", [("sky-simple", {"c_sky_ns_per_m": 2500.0}), ("afsmc", {})])
def test_force_tracking_on_a_road(outer, kw):
    ex = make_excitation("iso8608:D", "braking", duration_s=4.0, speed_mps=20.0, seed=11, vehicle=V)
    res = run_force_loop(V, ex, outer, **kw)
    share = tracking_error_share(res)
    assert np.all(share <= 0.25), share


def test_force_tracking_catches_a_weak_loop():
    ex = make_excitation("iso8608:D", "braking", duration_s=4.0, speed_mps=20.0, seed=11, vehicle=V)
    res = run_force_loop(V, ex, "sky-simple", c_sky_ns_per_m=2500.0, inner_gains=_gains(kF=100.0, ga=0.0),
                         inner_config=fl.InnerLoopConfig(predict_samples=0.0))
    assert np.any(tracking_error_share(res) > 0.25)


def sine_response(f_hz, amp_n=800.0, inner_gains=None, vehicle=V):
    """(gain, phase lag deg) per corner of F against a sine demand on a flat road (single-bin DFT
    over whole periods after 1 s)."""
    dur = 1.0 + max(4.0 / f_hz, 2.0)
    ex = make_excitation("zero", duration_s=dur, vehicle=vehicle)
    res = run_force_loop(vehicle, ex, "sine", sine_amp_n=amp_n, sine_freq_hz=f_hz, inner_gains=inner_gains)
    n0 = 1000
    n_per = 1000.0 / f_hz
    n1 = n0 + int(np.floor((res.F.shape[0] - n0) / n_per) * n_per)
    t = np.arange(n0, n1) * 1e-3
    ph = np.exp(-2j * np.pi * f_hz * t)[:, None]
    fd = res.diag[n0:n1, :, fl.FD_FD]
    g = (res.F[n0:n1] * ph).sum(axis=0) / (fd * ph).sum(axis=0)
    return np.abs(g), -np.degrees(np.angle(g))


@pytest.mark.parametrize("f_hz", [0.5, 1.0, 2.0, 3.5, 5.0])
def test_stepped_sine_gain_and_phase(f_hz):
    gain, lag = sine_response(f_hz)
    assert np.all((gain >= 0.8) & (gain <= 1.25)), gain
    assert np.all(lag <= 45.0), lag


def test_stepped_sine_catches_a_slow_loop():
    gain, lag = sine_response(5.0, inner_gains=_gains(kF=5.0, ks=0.0, lead=0.0, ga=0.0))
    assert np.any(lag > 45.0) or np.any((gain < 0.8) | (gain > 1.25))


# ---------------------------------------------------------------- (c) no limit cycle
@pytest.mark.parametrize("road, speed", [("iso8608:B", 30.0), ("iso8608:C", 20.0), ("iso8608:D", 10.0), ("iso8608:D", 25.0)])
@pytest.mark.parametrize("outer", ["afsmc", "sky-simple"])
def test_no_limit_cycle(road, speed, outer):
    ex = make_excitation(road, duration_s=4.0, speed_mps=speed, seed=13, vehicle=V)
    res = run_force_loop(V, ex, outer, c_sky_ns_per_m=2500.0)
    assert hf_share(res.u) < 0.05
    assert np.mean(np.abs(res.u) >= 10.0 - 1e-9) < 0.05


def test_limit_cycle_gate_catches_the_legacy_loop():
    # mutation: the FOPID straight onto the valve (the legacy path this loop replaces; its
    # oil-column loop is unstable and saturates into a ~140 Hz limit cycle)
    ex = make_excitation("iso8608:C", duration_s=4.0, speed_mps=20.0, seed=13, vehicle=V)
    res = run_closed_loop(V, ex, "afsmc")
    assert hf_share(res.u) >= 0.05 or np.mean(np.abs(res.u) >= 10.0 - 1e-9) >= 0.05


# ---------------------------------------------------------------- robustness
@pytest.mark.slow
def test_robust_over_the_parameter_corners():
    ex = make_excitation("iso8608:C", "braking", duration_s=4.0, speed_mps=20.0, seed=17, vehicle=V)
    bad = []
    for name, v in robustness_corners(V):
        passive = simulate(v, ex)
        for outer in ("sky-simple", "afsmc"):
            r = ratios(v, run_force_loop(v, ex, outer, c_sky_ns_per_m=2500.0), passive)
            t = ratios(v, run_force_loop(v, ex, "zero"), passive)
            ok = all(r[k] < 1.0 for k in COMFORT[:4]) and r["tyre_load_rms_ratio"] <= 1.2
            ok &= all(abs(x - 1.0) <= 0.05 for x in t.values())
            if not ok:
                bad.append((name, outer, r, t))
    assert not bad, bad


def test_robustness_needs_the_adaptation():
    # mutation: adaptation off; a 10 % flow-gain error then leaves ~1000 N s/m of damping
    ex = make_excitation("iso8608:C", "braking", duration_s=4.0, speed_mps=20.0, seed=17, vehicle=V)
    v = dict(robustness_corners(V))["oil_sigma+10%"]
    t = ratios(v, run_force_loop(v, ex, "zero", inner_gains=_gains(ga=0.0)), simulate(v, ex))
    assert max(abs(x - 1.0) for x in t.values()) > 0.05


# ---------------------------------------------------------------- selection and gain files
def test_legacy_path_is_unchanged_without_an_inner_block():
    ex = make_excitation("iso8608:C", duration_s=0.3, speed_mps=20.0, seed=3, vehicle=V)
    a = run_closed_loop(V, ex, "afsmc")
    assert a.controller == "afsmc" and "u_p_v" in a.arrays()  # the legacy FOPID loop
    b = run_closed_loop(V, ex, "afsmc-force", gains=default_gains("afsmc").with_inner())
    assert b.controller == "afsmc-force" and "kff" in b.arrays()
    # a gain set with an inner block is not silently run by the legacy loop
    with pytest.raises(ConfigError, match="afsmc-force"):
        run_closed_loop(V, ex, "afsmc", gains=default_gains("afsmc").with_inner())


def test_gain_file_with_inner_block_round_trips(tmp_path):
    gs = default_gains("afsmc").with_inner({**dict(zip(InnerGains.keys(), DEFAULT_INNER_GAINS)), "kF": 400.0})
    p = save_gains(gs, tmp_path / "g.json")
    back = load_gains(p)
    assert back == gs and back.inner is not None
    np.testing.assert_array_equal(back.inner_array()[:, fl.IG_KF], 400.0)
    assert '"afsmc-gains/2"' in p.read_text()
    # column order of the file's keys is the kernel's IG_* order
    assert InnerGains.keys().index("kF") == fl.IG_KF and InnerGains.keys().index("eta") == fl.IG_ETA
    assert len(InnerGains.keys()) == fl.N_INNER_GAINS
    # an old file (schema 1, no inner block) still loads, and saves as schema 1
    old = default_gains("afsmc")
    assert old.inner is None and save_gains(old, tmp_path / "o.json").read_text().count("afsmc-gains/1") == 1


def test_inner_gain_bounds_are_the_loop_analysis():
    d = dict(zip(InnerGains.keys(), DEFAULT_INNER_GAINS))
    with pytest.raises(ConfigError, match=r"kF \+ Kp = 1000 must be <= 900"):
        GainSet.uniform("afsmc", default_gains("afsmc").corners[0].to_dict()).with_inner({**d, "kF": 600.0, "Kp": 400.0})
    with pytest.raises(ConfigError, match="corner FL: gain 'ks'"):
        run_force_loop(V, make_excitation("zero", duration_s=0.01, vehicle=V), "zero", inner_gains=_gains(ks=50.0))


def test_shipped_inner_loop_gain_file_is_the_defaults():
    from firmware_model.gains import GAINS_DIR, default_inner_gains

    gs = load_gains(GAINS_DIR / "afsmc_inner_loop.json")
    assert gs.inner == default_inner_gains()
    assert gs.corners == default_gains("afsmc").corners  # outer gains: the legacy tuned set
    ex = make_excitation("iso8608:C", duration_s=0.2, speed_mps=20.0, seed=3, vehicle=V)
    arrays = run_closed_loop(V, ex, "afsmc-force", gains=gs).arrays()
    assert {"kff", "xv_ref_m", "u_trim"} <= set(arrays) and "u_p_v" not in arrays


def test_export_records_the_inner_block_and_says_the_tables_lack_it():
    from firmware_model import export

    plain, _ = export.build_document(default_gains("afsmc"))
    doc, _ = export.build_document(default_gains("afsmc").with_inner())
    src = doc["payload"]["source"]
    assert src["inner_loop_in_tables"] is False
    assert src["inner"]["FL"]["kF"] == DEFAULT_INNER_GAINS[fl.IG_KF]
    assert "inner" not in plain["payload"]["source"]
    # the integer tables are the legacy loop's either way (issue 13 ports the inner loop)
    assert doc["payload"]["tables"] == plain["payload"]["tables"]
    assert export.check_document(doc, rebuild=True) == []
