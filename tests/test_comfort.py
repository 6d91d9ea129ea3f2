"""ISO 2631-1 comfort (plant/comfort.py) against the standard's tables and closed forms.

Anchors: ISO 8041-1:2017 Annex B design-goal factors of We (Table B.4) and Wk (Table B.8) at
the one-third-octave band centres 10^(n/10) Hz (4 significant figures; transcribed in the
public test data of jmrplens/phonometry, tests/reference_data/vibration.py); the multiplying
factors of ISO 2631-1 8.2.2.2; a sine through the per-sample accumulator against
A / sqrt(2) |W(j w)| of the analog definition; scipy's sosfilt on stored arrays.
"""

import math

import numpy as np
import pytest
import scipy.signal

from plant import comfort, metrics
from plant.comfort import (
    A_CMD2,
    A_CMD_HF2,
    A_HEAVE_WK2,
    A_N,
    A_PITCH_WE2,
    A_ROLL_WE2,
    accumulate_signals,
    accumulator_coefficients,
    acc_summary,
    analog_response,
    comfort_from_signals,
    comfort_metrics,
    hf_power_fraction,
    new_accumulator,
    weighting_sos,
)
from plant.params import ConfigError, VehicleParams
from plant.sim import make_excitation, simulate

FS = 1000.0
# ISO 8041-1:2017 Table B.4 (We) and Table B.8 (Wk): band number n -> factor.
WE_TABLE = {
    -10: 0.06252, -9: 0.09893, -8: 0.156, -7: 0.2435, -6: 0.3715, -5: 0.5394, -4: 0.7198,
    -3: 0.8635, -2: 0.9389, -1: 0.9423, 0: 0.8798, 1: 0.7683, 2: 0.6372, 3: 0.5127, 4: 0.407,
    5: 0.3218, 6: 0.2543, 7: 0.2012, 8: 0.1594, 9: 0.1263, 10: 0.1002, 11: 0.07954, 12: 0.06314,
    13: 0.05011, 14: 0.03975, 15: 0.03147, 16: 0.02481, 17: 0.01935, 18: 0.01473, 19: 0.01065,
    20: 0.007071,
}  # fmt: skip
WK_TABLE = {
    -10: 0.03121, -5: 0.2644, 0: 0.4825, 2: 0.4935, 4: 0.6335, 6: 0.9648, 7: 1.039, 8: 1.054,
    9: 1.037, 10: 0.9884, 12: 0.7743, 14: 0.5103, 15: 0.4031, 17: 0.2451, 20: 0.08873,
}  # fmt: skip


def _bands(table, n_max=99):
    n = np.array([k for k in table if k <= n_max])
    return 10.0 ** (n / 10.0), np.array([table[k] for k in n])


@pytest.mark.parametrize("name,table", [("We", WE_TABLE), ("Wk", WK_TABLE)])
def test_analog_weighting_matches_iso8041_tables(name, table):
    f, w = _bands(table)
    # the tables print 4 significant figures: 6e-4 covers their rounding, nothing more
    np.testing.assert_allclose(np.abs(analog_response(name, f)), w, rtol=6e-4)


@pytest.mark.parametrize("name,table", [("We", WE_TABLE), ("Wk", WK_TABLE)])
def test_digital_weighting_at_1khz_matches_tables_to_50hz(name, table):
    f, w = _bands(table, n_max=17)  # bilinear warping grows towards the 100 Hz band limit
    _, h = scipy.signal.sosfreqz(weighting_sos(name, FS), worN=f, fs=FS)
    np.testing.assert_allclose(np.abs(h), w, rtol=0.01)


def test_multiplying_factors_are_the_standards():
    # ISO 2631-1:1997 8.2.2.2, comfort, seated, rotational on the supporting seat surface
    assert comfort.ROLL_FACTOR_M_PER_RAD == 0.63 and comfort.PITCH_FACTOR_M_PER_RAD == 0.40


def _feed(acc, coef, n, heave=None, roll=None, pitch=None, cmd=None):
    z4 = np.zeros(4)
    for k in range(n):
        c = z4 if cmd is None else cmd[k]
        accumulate_signals(coef, acc, heave[k] if heave is not None else 0.0, roll[k] if roll is not None else 0.0,
                           pitch[k] if pitch is not None else 0.0, z4, z4, c)  # fmt: skip


@pytest.mark.parametrize("f_hz", [0.8, 4.0, 12.5])
def test_sine_through_accumulator_gives_closed_form(f_hz):
    """Steady-state weighted mean square of A sin(w t) is A^2 |W(jw)|^2 / 2 (x factor^2)."""
    amp_h, amp_r, amp_p = 0.9, 2.0, 1.3
    t = np.arange(int(14 * FS)) / FS
    s = np.sin(2 * np.pi * f_hz * t)
    coef = accumulator_coefficients(FS)
    acc = new_accumulator()
    settle = int(6 * FS)  # the 0.4 Hz band limit decays within a few seconds
    _feed(acc, coef, settle, amp_h * s, amp_r * s, amp_p * s)
    before = acc.copy()
    # a whole number of periods after settling
    n = int(round(int(8 * f_hz) / f_hz * FS))
    k = np.arange(settle, settle + n)
    for i in k:
        accumulate_signals(coef, acc, amp_h * s[i], amp_r * s[i], amp_p * s[i], np.zeros(4), np.zeros(4), np.zeros(4))
    ms = (acc - before) / n
    wk = abs(complex(analog_response("Wk", f_hz)))
    we = abs(complex(analog_response("We", f_hz)))
    assert math.sqrt(ms[A_HEAVE_WK2]) == pytest.approx(amp_h * wk / math.sqrt(2), rel=2e-3)
    assert 0.63 * math.sqrt(ms[A_ROLL_WE2]) == pytest.approx(0.63 * amp_r * we / math.sqrt(2), rel=2e-3)
    assert 0.40 * math.sqrt(ms[A_PITCH_WE2]) == pytest.approx(0.40 * amp_p * we / math.sqrt(2), rel=2e-3)


def test_accumulator_equals_offline_filtering():
    rng = np.random.default_rng(5)
    n = 3000
    heave, roll, pitch = rng.normal(size=(3, n))
    travel, tyre, cmd = rng.normal(size=(3, n, 4))
    coef = accumulator_coefficients(FS)
    acc = new_accumulator()
    for k in range(n):
        accumulate_signals(coef, acc, heave[k], roll[k], pitch[k], travel[k], tyre[k], cmd[k])
    got = acc_summary(acc)
    want = comfort_from_signals(heave, roll, pitch, travel, tyre, FS, cmd)
    for key in comfort.COMFORT_KEYS:
        assert got[key] == pytest.approx(want[key], rel=1e-12), key
    # and the offline values by hand with scipy on the standard's sections
    assert want["roll_w_rms"] == pytest.approx(0.63 * metrics.rms(scipy.signal.sosfilt(weighting_sos("We", FS), roll)), rel=1e-12)
    assert want["tyre_load_rms_n"] == pytest.approx(np.max(np.sqrt(np.mean(tyre**2, axis=0))), rel=1e-12)
    assert want["travel_max_m"] == np.max(np.abs(travel))


@pytest.mark.parametrize("f_hz,want", [(10.0, 0.0), (200.0, 1.0)])
def test_command_hf_share_of_sines(f_hz, want):
    t = np.arange(4000) / FS
    cmd = np.tile(np.sin(2 * np.pi * f_hz * t)[:, None], (1, 4))
    coef = accumulator_coefficients(FS)
    acc = new_accumulator()
    _feed(acc, coef, t.size, cmd=cmd)
    assert acc[A_CMD_HF2] / acc[A_CMD2] == pytest.approx(want, abs=0.01)
    assert hf_power_fraction(cmd, FS) == pytest.approx(want, abs=1e-3)


def test_command_hf_share_of_a_mixture_matches_fft_definition():
    t = np.arange(8000) / FS
    cmd = (np.sin(2 * np.pi * 7.0 * t) + 0.5 * np.sin(2 * np.pi * 140.0 * t))[:, None] * np.ones(4)
    coef = accumulator_coefficients(FS)
    acc = new_accumulator()
    _feed(acc, coef, t.size, cmd=cmd)
    exact = 0.25 / 1.25  # power of each sine is amp^2 / 2
    assert hf_power_fraction(cmd, FS) == pytest.approx(exact, rel=1e-3)
    assert acc[A_CMD_HF2] / acc[A_CMD2] == pytest.approx(exact, rel=0.02)


def test_comfort_metrics_of_a_passive_run_use_the_plant_quantities():
    v = VehicleParams()
    ex = make_excitation("iso8608:C", "cornering", duration_s=2.0, speed_mps=20.0, seed=3, vehicle=v)
    res = simulate(v, ex)
    m = comfort_metrics(res, v)
    tyre = metrics.dynamic_tyre_loads_n(res.W, res.x[:, 10:14], res.road_m, res.road_rate_mps, v)
    assert m["tyre_load_rms_n"] == pytest.approx(np.max(np.sqrt(np.mean(tyre**2, axis=0))), rel=1e-12)
    assert m["travel_max_m"] == pytest.approx(metrics.ride_metrics(res, v)["susp_travel_max"], rel=1e-15)
    assert m["heave_wk_rms"] == pytest.approx(metrics.ride_metrics(res, v)["heave_acc_wk_rms"], rel=1e-12)
    assert m["command_hf_fraction"] == 0.0 and acc_summary(new_accumulator())["heave_wk_rms"] == 0.0
    assert new_accumulator()[A_N] == 0.0


def test_bad_inputs_are_named():
    with pytest.raises(ConfigError, match="weighting 'Wx' must be one of Wk, We"):
        weighting_sos("Wx", FS)
    with pytest.raises(ConfigError, match="sample rate 100.0 Hz must be > 200 Hz"):
        accumulator_coefficients(100.0)


# The closed-form sections and the numba filter against scipy.signal (imported here only: the
# package never imports it for the metrics).

def _scipy_weighting_sos(name, fs_hz):
    """The former construction: scipy.signal.bilinear of each analog section at the prewarped rate."""
    out = []
    for b, a, f in comfort.analog_sections(name):
        wp = 2.0 * math.pi * f
        bz, az = scipy.signal.bilinear(b, a, fs=wp / (2.0 * math.tan(wp / (2.0 * fs_hz))))
        out.append(np.concatenate([bz / az[0], az / az[0]]))
    return np.array(out)


def _scipy_command_hf_sos(fs_hz, f_hz=comfort.COMMAND_HF_HZ):
    wc = 2.0 * math.tan(math.pi * f_hz / fs_hz) * fs_hz
    z, p, k = scipy.signal.butter(4, wc, btype="highpass", analog=True, output="zpk")
    return scipy.signal.zpk2sos(*scipy.signal.bilinear_zpk(z, p, k, fs_hz))


def _ulps(got, want):
    return np.max(np.abs(got - want) / np.spacing(np.abs(want)))


@pytest.mark.parametrize("fs_hz", [FS, 2000.0, 512.0])
@pytest.mark.parametrize("name", ["Wk", "We"])
def test_closed_form_sections_equal_scipy_bilinear(name, fs_hz):
    # Ours are the exact transform rounded once; scipy evaluates it through numpy polynomial
    # products (several roundings per coefficient), within a few ulp of it (<= 2 seen here).
    assert _ulps(weighting_sos(name, fs_hz), _scipy_weighting_sos(name, fs_hz)) <= 4


@pytest.mark.parametrize("fs_hz", [FS, 2000.0, 512.0])
def test_command_high_pass_equals_scipy_butterworth(fs_hz):
    ours, ref = comfort.command_hf_sos(fs_hz), _scipy_command_hf_sos(fs_hz)
    # scipy puts the whole gain in the first section; the poles (denominators, through scipy's
    # complex zpk arithmetic: <= 3 ulp seen), their order and the overall response are the same
    assert _ulps(ours[:, 3:], ref[:, 3:]) <= 8
    f = np.linspace(0.0, 0.5 * fs_hz, 201)
    _, h_ours = scipy.signal.sosfreqz(ours, worN=f, fs=fs_hz)
    _, h_ref = scipy.signal.sosfreqz(ref, worN=f, fs=fs_hz)
    np.testing.assert_allclose(h_ours, h_ref, rtol=0.0, atol=1e-13)


def test_offline_filter_is_scipy_sosfilt_bit_for_bit():
    rng = np.random.default_rng(11)
    x = rng.normal(size=(5000, 4))
    for sos in (weighting_sos("Wk", FS), weighting_sos("We", FS), comfort.command_hf_sos(FS)):
        assert np.array_equal(comfort.sos_filter(sos, x[:, 0]), scipy.signal.sosfilt(sos, x[:, 0]))
        assert np.array_equal(comfort.sos_filter(sos, x), scipy.signal.sosfilt(sos, x, axis=0))
    assert comfort.sos_filter(weighting_sos("Wk", FS), np.zeros(0)).shape == (0,)


@pytest.mark.parametrize("name", ["Wk", "We"])
def test_weighted_rms_equals_the_scipy_pipeline(name):
    """The offline weighting against scipy's (bilinear + sosfilt) on 20 s of noise, as the RMS the
    metrics report. The sections differ by the few ulp above, which the poles near z = 1 (the
    0.4 Hz band limit, We's 1 Hz a-v transition) amplify: 8e-13 of the RMS seen at 1 kHz."""
    for seed in range(3):
        x = np.random.default_rng(seed).normal(size=20000)
        want = metrics.rms(scipy.signal.sosfilt(_scipy_weighting_sos(name, FS), x))
        assert metrics.rms(comfort.weighted(x, name, FS)) == pytest.approx(want, rel=1e-11, abs=0.0)


def test_kept_coefficients_are_a_copy_per_caller():
    """The table is computed once per rate; a caller that writes into its copy changes no other."""
    first = accumulator_coefficients(FS)
    expected = first.copy()
    first[:] = 0.0
    again = accumulator_coefficients(FS)
    assert np.array_equal(again, expected) and not np.shares_memory(again, first)
    assert not np.array_equal(accumulator_coefficients(FS / 2), expected)  # kept per rate
