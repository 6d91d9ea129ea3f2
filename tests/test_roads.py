"""Road inputs: ISO 8608 spectra, track geometry, rates, event shapes and spec parsing.

Anchors: ISO 8608 Gd(n0) = 16e-6 * 4^k m^3 with waviness 2 (REFERENCES.md), scipy.signal.welch
and coherence, closed forms of the event shapes and finite differences of the heights.
"""

import numpy as np
import pytest
import scipy.signal

from plant import roads
from plant.params import ConfigError, VehicleParams
from plant.roads import RoadSpec, parse_road, road_tables
from plant.sim import Excitation, make_excitation

WHEELBASE_M = VehicleParams().wheelbase_m
GD0_M3 = {"A": 16e-6, "B": 64e-6, "C": 256e-6, "D": 1024e-6, "E": 4096e-6, "F": 16384e-6, "G": 65536e-6, "H": 262144e-6}
N0_CPM = 0.1
DX_M = 0.05  # spatial sample spacing of the long tracks (Nyquist 10 cycle/m, above the band)
SPEED = 20.0


def _long_track(spec, seed=0, length_m=8192.0):
    """Heights of both front tracks over `length_m` past the fade-in, sampled every DX_M."""
    x = 10.0 + np.arange(int(length_m / DX_M)) * DX_M
    r, rate = road_tables(spec, x / SPEED, speed_mps=SPEED, wheelbase_m=WHEELBASE_M, seed=seed)
    return x, r, rate


@pytest.mark.parametrize("cls", ["A", "C", "E"])
def test_iso8608_psd_matches_class(cls):
    _, r, _ = _long_track(f"iso8608:{cls}")
    for col in (0, 1):  # left and right tracks
        f, psd = scipy.signal.welch(r[:, col], fs=1.0 / DX_M, nperseg=4096)
        band = (f >= 0.05) & (f <= 2.0)
        gd = GD0_M3[cls] * (f[band] / N0_CPM) ** -2.0
        ratio = psd[band] / gd
        assert np.all(np.abs(ratio - 1.0) <= 0.15), (cls, col, ratio.min(), ratio.max())


def test_iso8608_variance_matches_integral_of_gd():
    # Over one whole period the mean square is exactly the sum of line powers; it must equal
    # the integral of Gd over the ISO band, Gd0 n0^2 (1/n_lo - 1/n_hi).
    _, r, _ = _long_track("iso8608:C", length_m=roads.ISO_PERIOD_M)
    lo, hi = 0.011, 2.83
    expected = GD0_M3["C"] * N0_CPM**2 * (1.0 / lo - 1.0 / hi)
    assert np.var(r[:, 0]) == pytest.approx(expected, rel=0.02)
    assert np.var(r[:, 1]) == pytest.approx(expected, rel=0.02)


def test_left_and_right_tracks_are_independent():
    _, r, _ = _long_track("iso8608:C")
    f, coh = scipy.signal.coherence(r[:, 0], r[:, 1], fs=1.0 / DX_M, nperseg=4096)
    band = (f >= 0.05) & (f <= 2.0)
    assert coh[band].mean() < 0.05
    assert coh[band].max() < 0.2
    # The same statistic sees a shared component: half of the left track mixed into the right.
    f, coh_mixed = scipy.signal.coherence(r[:, 0], r[:, 1] + r[:, 0], fs=1.0 / DX_M, nperseg=4096)
    assert coh_mixed[band].mean() > 0.3


SPECS = ["iso8608:C", "random:0.03", "bump:0.05", "pothole:0.03:0.5", "step:0.02", "sine:0.01:4"]


@pytest.mark.parametrize("spec", SPECS)
def test_rear_wheels_see_front_track_delayed_by_wheelbase(spec):
    t = np.linspace(0.0, 3.0, 6001)
    delay_s = WHEELBASE_M / SPEED
    r, rate = road_tables(spec, t, speed_mps=SPEED, wheelbase_m=WHEELBASE_M, seed=3)
    r_early, rate_early = road_tables(spec, t - delay_s, speed_mps=SPEED, wheelbase_m=WHEELBASE_M, seed=3)
    if spec.startswith("sine"):
        # In-phase sine: all four wheels see the same time signal, no delay.
        for j in range(4):
            np.testing.assert_array_equal(r[:, j], r[:, 0])
        return
    # Rear left (3) follows front left (0), rear right (2) follows front right (1).
    np.testing.assert_allclose(r[:, 3], r_early[:, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(r[:, 2], r_early[:, 1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(rate[:, 3], rate_early[:, 0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(rate[:, 2], rate_early[:, 1], rtol=0, atol=1e-9)
    assert np.any(r[:, 0] != 0.0)


def test_rear_delay_in_whole_rows():
    # Speed chosen so the delay is exactly 2000 rows of the 0.05 ms grid.
    speed = WHEELBASE_M / 0.1
    t = Excitation.grid(2.0, 1e-4)
    r, _ = road_tables("iso8608:D", t, speed_mps=speed, wheelbase_m=WHEELBASE_M, seed=1)
    np.testing.assert_allclose(r[2000:, 3], r[:-2000, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(r[2000:, 2], r[:-2000, 1], rtol=0, atol=1e-12)
    assert np.all(r[:2000, 2:] == 0.0)  # the rear axle stands on the flat approach


@pytest.mark.parametrize("spec", ["iso8608:C", "random:0.05"])
def test_stochastic_road_starts_flat_and_smooth(spec):
    t = Excitation.grid(1.0, 1e-4)
    r, rate = road_tables(spec, t, speed_mps=SPEED, wheelbase_m=WHEELBASE_M, seed=0)
    assert np.all(r[0] == 0.0) and np.all(rate[0] == 0.0)
    # No jump anywhere: consecutive rows differ by at most max|rate| * dt (plus rounding).
    dt = t[1] - t[0]
    assert np.max(np.abs(np.diff(r, axis=0))) <= np.max(np.abs(rate)) * dt * 1.001
    assert np.max(np.abs(r)) > 1e-3


@pytest.mark.parametrize("spec", ["iso8608:C", "random:0.03", "sine:0.01:4"])
def test_rates_match_finite_difference_smooth(spec):
    t = Excitation.grid(4.0, 1e-4)
    h = t[1] - t[0]
    r, rate = road_tables(spec, t, speed_mps=SPEED, wheelbase_m=WHEELBASE_M, seed=2)
    fd = (r[2:] - r[:-2]) / (2.0 * h)
    assert np.max(np.abs(fd - rate[1:-1])) <= 1e-4 * np.max(np.abs(rate))


@pytest.mark.parametrize("spec, depth_sign", [("bump:0.05:2:3", 1.0), ("pothole:0.04:0.6:3", -1.0)])
def test_cosine_event_closed_form_and_rate(spec, depth_sign):
    height, length, start = (float(v) for v in spec.split(":")[1:])
    t = Excitation.grid(1.0, 1e-4)
    h = t[1] - t[0]
    r, rate = road_tables(spec, t, speed_mps=SPEED, wheelbase_m=WHEELBASE_M, seed=0)
    x = SPEED * t
    xi = (x - start) / length
    on = (xi > 0) & (xi < 1)
    expected = np.where(on, depth_sign * height * np.sin(np.pi * xi) ** 2, 0.0)  # = H/2 (1 - cos 2 pi xi)
    np.testing.assert_allclose(r[:, 0], expected, rtol=0, atol=1e-15)
    np.testing.assert_allclose(r[:, 1], expected, rtol=0, atol=1e-15)
    assert np.max(depth_sign * r[:, 0]) == pytest.approx(height, rel=1e-6)
    # Central differences straddling the edges' curvature jump are off by <= h max|y''|.
    max_curv = height * (2 * np.pi / length) ** 2 / 2 * SPEED**2
    fd = (r[2:, 0] - r[:-2, 0]) / (2 * h)
    assert np.max(np.abs(fd - rate[1:-1, 0])) <= h * max_curv
    assert np.max(np.abs(rate[:, 0])) == pytest.approx(np.pi * height / length * SPEED, rel=1e-6)


def test_step_and_sine_values():
    t = np.array([0.0, 0.2, 0.2499, 0.25, 0.3, 1.0])
    r, rate = road_tables("step:-0.02:5", t, speed_mps=SPEED, wheelbase_m=WHEELBASE_M)
    np.testing.assert_array_equal(r[:, 0], [0, 0, 0, -0.02, -0.02, -0.02])
    assert np.all(rate == 0.0)
    r, rate = road_tables("sine:0.01:4", t, speed_mps=SPEED, wheelbase_m=WHEELBASE_M)
    np.testing.assert_allclose(r[:, 2], 0.01 * np.sin(8 * np.pi * t), atol=1e-16)
    np.testing.assert_allclose(rate[:, 2], 0.01 * 8 * np.pi * np.cos(8 * np.pi * t), atol=1e-14)
    r, rate = road_tables("zero", t, speed_mps=SPEED, wheelbase_m=WHEELBASE_M)
    assert not r.any() and not rate.any()


def test_random_road_peak_is_its_amplitude_and_scales_linearly():
    # Over one whole period (plus the fade) the peak is the amplitude, never above it.
    x = np.arange(0.0, roads.RANDOM_PERIOD_M + 10.0, 0.01)
    r1, _ = road_tables("random:0.01", x / SPEED, speed_mps=SPEED, wheelbase_m=WHEELBASE_M, seed=4)
    r7, rate7 = road_tables("random:0.07", x / SPEED, speed_mps=SPEED, wheelbase_m=WHEELBASE_M, seed=4)
    peak = np.max(np.abs(r1[:, :2]))
    assert 0.0099 <= peak <= 0.01 * (1 + 1e-9)
    np.testing.assert_allclose(r7, 7.0 * r1, rtol=1e-12, atol=1e-16)
    # Its spectrum is band-limited to the documented band: nothing above 2 cycle/m.
    f, psd = scipy.signal.welch(r7[1000:, 0], fs=100.0, nperseg=8192)
    inside = psd[(f > 0.1) & (f < 1.9)].mean()
    assert psd[(f > 3.0) & (f < 20.0)].max() < 1e-6 * inside


def test_same_seed_same_road_whatever_the_duration():
    t_short, t_long = Excitation.grid(2.0, 1e-4), Excitation.grid(5.0, 1e-4)
    for spec in ("iso8608:B", "random:0.02"):
        a, _ = road_tables(spec, t_short, speed_mps=SPEED, wheelbase_m=WHEELBASE_M, seed=7)
        b, _ = road_tables(spec, t_long, speed_mps=SPEED, wheelbase_m=WHEELBASE_M, seed=7)
        c, _ = road_tables(spec, t_short, speed_mps=SPEED, wheelbase_m=WHEELBASE_M, seed=8)
        np.testing.assert_array_equal(a, b[: a.shape[0]])
        assert np.max(np.abs(a - c)) > 1e-3


def test_make_excitation_uses_these_roads():
    v = VehicleParams()
    ex = make_excitation("bump:0.05", None, duration_s=1.0, speed_mps=SPEED, vehicle=v)
    r, rate = road_tables("bump:0.05", ex.time_s(), speed_mps=SPEED, wheelbase_m=v.wheelbase_m)
    np.testing.assert_array_equal(ex.road_m, r)
    np.testing.assert_array_equal(ex.road_rate_mps, rate)


@pytest.mark.parametrize(
    "spec, expected",
    [
        ("zero", RoadSpec("zero")),
        ("ISO8608:c", RoadSpec("iso8608", iso_class="C")),
        ("bump:0.05", RoadSpec("bump", height_m=0.05, length_m=roads.BUMP_LENGTH_M, start_m=roads.EVENT_START_M)),
        ("bump:0.05:2:7", RoadSpec("bump", height_m=0.05, length_m=2.0, start_m=7.0)),
        ("pothole:0.03", RoadSpec("pothole", height_m=0.03, length_m=roads.POTHOLE_LENGTH_M)),
        ("step:-0.02:1", RoadSpec("step", height_m=-0.02, start_m=1.0)),
        ("sine:0.01:4", RoadSpec("sine", height_m=0.01, freq_hz=4.0)),
        ("random:0.03", RoadSpec("random", height_m=0.03, band_lo_cpm=0.05, band_hi_cpm=2.0)),
        ("random:0.03:0.1:1", RoadSpec("random", height_m=0.03, band_lo_cpm=0.1, band_hi_cpm=1.0)),
    ],
)
def test_parse_road(spec, expected):
    parsed = parse_road(spec)
    assert parsed == expected
    assert parse_road(str(parsed)) == parsed


@pytest.mark.parametrize(
    "spec, words",
    [
        ("gravel", ["unknown kind 'gravel'", "iso8608"]),
        ("iso8608", ["iso8608 takes", "CLASS"]),
        ("iso8608:Z", ["class 'Z'", "A-H"]),
        ("iso8608:CC", ["class 'CC'", "A-H"]),
        ("iso8608:C:1", ["iso8608 takes"]),
        ("bump", ["bump takes", "HEIGHT"]),
        ("bump:abc", ["height 'abc' is not a number"]),
        ("bump:5", ["height 5.0 m", "0.3"]),
        ("bump:-0.05", ["height", "0 < value"]),
        ("bump:0.05:0", ["length 0.0 m", "0.05 <= value"]),
        ("bump:0.05:1:-2", ["start -2.0 m", "0 <= value"]),
        ("bump:0.05:1:2:3", ["bump takes", "4 field"]),
        ("bump::1", ["empty field"]),
        ("pothole:0.5", ["depth 0.5 m", "0.3"]),
        ("pothole:nan", ["depth 'nan' must be finite"]),
        ("step:0", ["step: height 0.0 m must be nonzero"]),
        ("step:0.4", ["|height| <= 0.3"]),
        ("sine:0.01", ["sine takes", "FREQUENCY"]),
        ("sine:0.01:0", ["frequency 0.0 Hz", "0 < value <= 100"]),
        ("sine:0.01:500", ["frequency 500.0 Hz"]),
        ("sine:1:4", ["amplitude 1.0 m", "0.2"]),
        ("random:0", ["amplitude 0.0 m"]),
        ("random:0.03:0.1", ["random takes amplitude or amplitude:LO_CPM:HI_CPM"]),
        ("random:0.03:1:0.5", ["band 1.0..0.5", "LO < HI"]),
        ("random:0.03:0.001:1", ["band", "0.005 <= LO"]),
        ("random:0.03:0.1:1:5", ["random takes"]),
    ],
)
def test_bad_road_spec_names_the_problem(spec, words):
    with pytest.raises(ConfigError) as info:
        road_tables(spec, np.zeros(3), speed_mps=SPEED, wheelbase_m=WHEELBASE_M)
    message = str(info.value)
    assert "\n" not in message
    for w in words:
        assert w in message, (spec, message)


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"speed_mps": 0.0}, ["speed 0.0 m/s", "0 < speed"]),
        ({"speed_mps": -5.0}, ["speed -5.0 m/s"]),
        ({"wheelbase_m": 0.0}, ["wheelbase 0.0 m"]),
        ({"seed": -1}, ["seed -1", ">= 0"]),
        ({"seed": 1.5}, ["seed 1.5"]),
    ],
)
def test_bad_road_arguments(kwargs, words):
    args = {"speed_mps": SPEED, "wheelbase_m": WHEELBASE_M, "seed": 0} | kwargs
    with pytest.raises(ConfigError) as info:
        road_tables("iso8608:C", np.zeros(3), **args)
    for w in words:
        assert w in str(info.value)


def test_bad_time_grid_and_spec_type():
    with pytest.raises(ConfigError, match="t_s"):
        road_tables("zero", np.zeros((3, 2)), speed_mps=SPEED, wheelbase_m=WHEELBASE_M)
    with pytest.raises(ConfigError, match="t_s"):
        road_tables("zero", np.array([0.0, np.nan]), speed_mps=SPEED, wheelbase_m=WHEELBASE_M)
    with pytest.raises(ConfigError, match="must be a string"):
        parse_road(0.05)
    with pytest.raises(ConfigError, match="class 'K' must be one of A-H"):
        RoadSpec("iso8608", iso_class="K")


def _four_pass_reference(spec, t, speed, wheelbase, seed):
    """The road tables the way road_tables built them before the fused kernel: per axle and track
    `_eval_stochastic` into temporaries, then column copies and `speed * slope` in numpy."""
    road = parse_road(spec)
    parts = roads._stochastic(road, seed)
    road_m = np.zeros((t.size, 4))
    rate = np.zeros((t.size, 4))
    x_front = speed * t
    for x, (left, right) in ((x_front, (0, 1)), (x_front - float(wheelbase), (3, 2))):
        h, slope = roads._track(road, x, parts)
        road_m[:, left], road_m[:, right] = h[0], h[1]
        rate[:, left], rate[:, right] = speed * slope[0], speed * slope[1]
    return road_m, rate


@pytest.mark.parametrize(
    "spec, speed, wheelbase, seed, t_end",
    [
        ("iso8608:C", 20.0, WHEELBASE_M, 0, 3.0),  # x <= 0 at the rear, fade-in, plain
        ("iso8608:H", 97.0, 3.3, 5, 200.0),  # 19 km: past the 8192 m period (the index wraps)
        ("random:0.02", 13.7, 2.1, 2, 120.0),  # random band, 1024 m period wraps
        ("random:0.01:0.3:4.0", 0.7, 1.2, 9, 30.0),  # slow: long x <= 0 and fade spans at the rear
    ],
)
def test_fused_tables_are_bit_identical_to_the_four_pass_form(spec, speed, wheelbase, seed, t_end):
    # Irregular times (not the half-sub-step grid) so every position in a Hermite cell occurs.
    t = np.sort(np.random.default_rng(seed).uniform(0.0, t_end, 40_000))
    t[:3] = (0.0, 1e-9, t_end)
    r, rd = road_tables(spec, t, speed_mps=speed, wheelbase_m=wheelbase, seed=seed)
    r_ref, rd_ref = _four_pass_reference(spec, t, speed, wheelbase, seed)
    assert np.array_equal(r, r_ref) and np.array_equal(rd, rd_ref)
    assert np.array_equal(np.signbit(rd), np.signbit(rd_ref))


def test_node_count_is_scipys_fast_real_length():
    """The synthesis grid's size (hence every stochastic road) is what scipy.fft chose before."""
    import scipy.fft

    from plant.roads import next_fast_len_real

    ns = list(range(1, 3000)) + [741_868, 746_496, 746_497, 32_768 * 3 + 1, 65_537, 10**6 + 1]
    assert [next_fast_len_real(n) for n in ns] == [scipy.fft.next_fast_len(n, real=True) for n in ns]
