"""Ride metrics: ISO 2631-1 Wk against the standard's table, the paper's costs by hand, corner
quantities on constructed runs, and the run figure."""

import math

import numpy as np
import pytest
import scipy.integrate
import scipy.signal

from plant import metrics
from plant.metrics import (
    ACC_COST1,
    ACC_COST2,
    ACC_TABLEV,
    METRIC_KEYS,
    N_ACC,
    accumulate_costs,
    costs,
    ride_metrics,
    wk_analog_response,
    wk_filter,
    wk_sos,
)
from plant.model import N_SAMPLE_OUT, N_X
from plant.params import ConfigError, VehicleParams
from plant.sim import SimResult, make_excitation, simulate

V = VehicleParams()
G = 9.80665
# REFERENCES.md: |Wk| at these frequencies (ISO 2631-1).
WK_TABLE = {0.5: 0.418, 1.0: 0.482, 2.0: 0.531, 4.0: 0.967, 8.0: 1.036, 16.0: 0.769, 31.5: 0.405}


def test_wk_analog_definition_matches_table():
    f = np.array(list(WK_TABLE))
    np.testing.assert_allclose(np.abs(wk_analog_response(f)), list(WK_TABLE.values()), rtol=0.01)


@pytest.mark.parametrize("fs_hz", [1000.0, 2000.0])
def test_wk_digital_filter_matches_table(fs_hz):
    f = np.array(list(WK_TABLE))
    _, h = scipy.signal.sosfreqz(wk_sos(fs_hz), worN=f, fs=fs_hz)
    np.testing.assert_allclose(np.abs(h), list(WK_TABLE.values()), rtol=0.01)


@pytest.mark.parametrize("f_hz", [4.0, 16.0])
def test_wk_weighted_rms_of_a_sine(f_hz):
    fs = 1000.0
    amp = 0.8
    t = np.arange(int(30 * fs)) / fs
    y = wk_filter(amp * np.sin(2 * np.pi * f_hz * t), fs)
    settled = y[int(10 * fs) :]  # the 0.4 Hz high-pass settles within a few seconds
    assert metrics.rms(settled) == pytest.approx(amp / math.sqrt(2) * WK_TABLE[f_hz], rel=0.01)


def test_wk_rejects_low_sample_rate():
    with pytest.raises(ConfigError, match="sample rate 150.0 Hz must be > 200 Hz"):
        wk_sos(150.0)


# Small arrays with costs worked out by hand (see the comments).
Z = np.array([[0.01, -0.02, 0.0, 0.03], [0.001, 0.002, -0.003, 0.004]])
Z_DD = np.array([[1.0, 0.0, -2.0, 0.5], [0.0, 0.0, 0.0, 3.0]])
W = np.array([[0.0, 0.01, 0.01, 0.0], [0.001, 0.0, 0.0, 0.0]])
SUM_Z2 = 1.4e-3 + 3.0e-5  # 1e-4 + 4e-4 + 9e-4 ; 1e-6 + 4e-6 + 9e-6 + 16e-6
SUM_ZDD2 = 1.0 + 4.0 + 0.25 + 9.0
SUM_DL2 = 2.0e-3 + 2.9e-5  # (0.01, -0.03, -0.01, 0.03) ; (0, 0.002, -0.003, 0.004)


def test_costs_by_hand():
    c = costs(Z, Z_DD, W)
    assert c["cost1"] == pytest.approx(SUM_Z2 + SUM_ZDD2, rel=1e-12)
    assert c["cost2"] == pytest.approx(SUM_DL2, rel=1e-12)
    assert c["cost_tableV"] == pytest.approx(SUM_Z2, rel=1e-12)


def test_accumulator_kernel_sample_by_sample():
    acc = np.zeros(N_ACC)
    acc[:] = [1.0, 2.0, 3.0]  # it adds to what is there
    for i in range(Z.shape[0]):
        accumulate_costs(Z[i], Z_DD[i], W[i], acc)
    assert acc[ACC_COST1] == pytest.approx(1.0 + SUM_Z2 + SUM_ZDD2, rel=1e-12)
    assert acc[ACC_COST2] == pytest.approx(2.0 + SUM_DL2, rel=1e-12)
    assert acc[ACC_TABLEV] == pytest.approx(3.0 + SUM_Z2, rel=1e-12)


def test_costs_reject_bad_shapes():
    with pytest.raises(ConfigError, match="'Z_dd' must have shape \\(2, 4\\)"):
        costs(Z, Z_DD[:1], W)
    with pytest.raises(ConfigError, match="'Z' must have shape"):
        costs(Z[:, :3], Z_DD, W)


def _constructed_run(n=1000, dt_s=1e-3):
    x = np.zeros((n, N_X))
    y = np.zeros((n, N_SAMPLE_OUT))
    return SimResult(dt_s, x, y, np.zeros((n, 4)), np.zeros((n, 4)), np.zeros((n, 4)))


def test_static_tyre_loads_closed_form():
    loads = metrics.static_tyre_loads_n(V)
    front = 1460.0 * G * 1.803 / (2 * 2.814) + 40.0 * G
    rear = 1460.0 * G * 1.011 / (2 * 2.814) + 35.5 * G
    np.testing.assert_allclose(loads, [front, front, rear, rear], rtol=1e-12)
    assert loads.sum() == pytest.approx((1460.0 + 80.0 + 71.0) * G, rel=1e-12)


def test_tyre_load_travel_and_energy_on_a_constructed_run():
    n, dt = 1000, 1e-3
    res = _constructed_run(n, dt)
    t = np.arange(n) * dt
    # Corner 2 (RR): tyre deflection W - r = 2 mm sin(10 Hz): RMS load Kt * 2e-3 / sqrt2 (+ a
    # tiny damping part Ct * 0.126 m/s / sqrt 2, included exactly).
    res.x[:, 3 + 2] = 0.002 * np.sin(2 * np.pi * 10 * t)
    res.x[:, 10 + 2] = 0.002 * 2 * np.pi * 10 * np.cos(2 * np.pi * 10 * t)
    # Corner 0 (FL): actuator pushes 100 N while the wheel moves down at 0.1 m/s (dv = +0.1).
    res.x[:, 10 + 0] = -0.1
    res.y[:, 11 + 0] = -100.0
    # Body heave 5 mm: every corner Z = 5 mm.
    res.x[:, 0] = 0.005
    res.y[:, 3:7] = 0.005
    m = ride_metrics(res, V)
    kt, ct = 175500.0, 14.6
    rms_load = math.sqrt((kt * 0.002) ** 2 / 2 + (ct * 0.002 * 2 * np.pi * 10) ** 2 / 2)
    rear_static = 1460.0 * G * 1.011 / (2 * 2.814) + 35.5 * G
    assert m["tyre_load_rms_ratio"] == pytest.approx(rms_load / rear_static, rel=1e-3)
    assert m["actuator_energy_j"] == pytest.approx(100.0 * 0.1 * n * dt, rel=1e-12)  # 10 J
    # Travel Z - W: corner 2 is 5 mm - 2 mm sin, peak 7 mm; RMS sqrt(5^2 + 2^2/2) mm.
    assert m["susp_travel_max"] == pytest.approx(0.007, rel=1e-4)
    assert m["susp_travel_rms"] == pytest.approx(math.sqrt(0.005**2 + 0.002**2 / 2), rel=1e-3)
    assert m["cost_tableV"] == pytest.approx(4 * n * 0.005**2, rel=1e-12)
    assert m["duration_s"] == pytest.approx(1.0)


def test_ride_metrics_of_a_simulated_run():
    ex = make_excitation("iso8608:C", "braking", duration_s=3.0, vehicle=V, seed=1)
    res = simulate(V, ex)
    m = ride_metrics(res, V)
    assert set(METRIC_KEYS) <= set(m)
    assert all(type(m[k]) is float and math.isfinite(m[k]) for k in m)
    assert m["cost_tableV"] == pytest.approx(float(np.sum(res.Z**2)), rel=1e-12)
    assert m["cost1"] == pytest.approx(float(np.sum(res.Z**2 + res.Z_dd**2)), rel=1e-12)
    assert m["cost2"] == pytest.approx(float(np.sum((res.Z - res.W) ** 2)), rel=1e-12)
    assert m["heave_acc_rms"] == pytest.approx(float(np.sqrt(np.mean(res.Zc_dd**2))), rel=1e-12)
    assert m["pitch_acc_rms"] == pytest.approx(float(np.sqrt(np.mean(res.pitch_dd**2))), rel=1e-12)
    assert m["actuator_energy_j"] == 0.0  # passive: actuator removed
    # Wk passes 4-8 Hz at ~1 and halves below 2 Hz: the weighted RMS lies below the raw one.
    assert 0.2 * m["heave_acc_rms"] < m["heave_acc_wk_rms"] < m["heave_acc_rms"]
    assert 0.01 < m["tyre_load_rms_ratio"] < 1.0


def test_actuated_run_spends_energy():
    ex = make_excitation("zero", None, duration_s=1.0, vehicle=V)
    t = np.arange(1000) * 1e-3
    u = np.repeat((2.0 * np.sin(2 * np.pi * 3 * t))[:, None], 4, axis=1)
    res = simulate(V, ex, u_v=u)
    # Independent of the metric's code: power from the state's corner velocities via T.
    z_dot = res.x[:, 7:10] @ V.corner_transform().T
    power = np.abs(res.F * (z_dot - res.x[:, 10:14]))
    e = ride_metrics(res, V)["actuator_energy_j"]
    assert e > 0.0
    assert e == pytest.approx(scipy.integrate.trapezoid(power.sum(axis=1), dx=1e-3), rel=0.02)


def test_run_figure_with_overlays(tmp_path):
    from plant.plots import figure_run, plot_run

    ex = make_excitation("bump:0.05", None, duration_s=1.0, vehicle=V)
    a = simulate(V, ex)
    b = simulate(V.replace(damper_front_ns_per_m=2500.0), ex)
    fig = figure_run(a, "bump", overlays={"stiffer": b, "again": a}, label="passive")
    axes = fig.axes
    assert len(axes) == 8
    corner_axes = [ax for ax in axes if ax.get_ylabel().startswith("Z")]
    assert len(corner_axes) == 4 and all(len(ax.lines) == 3 for ax in corner_axes)
    np.testing.assert_allclose(corner_axes[0].lines[1].get_ydata(), 1e3 * b.Z[:, 0])
    path = plot_run(a, tmp_path / "run.png", title="t", overlays=[("stiffer", b)])
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ConfigError, match="overlay"):
        figure_run(a, overlays=[("x", 3)])
    # A missing folder is made, as for every output (afsmc_common.outputs.writable_file); a file in
    # the way and a format matplotlib does not write are refused by name, and leave no temporary.
    assert plot_run(a, tmp_path / "missing_dir" / "run.png").stat().st_size > 1000
    (tmp_path / "afile").write_text("x")
    with pytest.raises(ConfigError, match=r"^plot '[^']*afile/run\.png': '[^']*afile' is a file, not a folder$"):
        plot_run(a, tmp_path / "afile" / "run.png")  # named once, not wrapped again
    with pytest.raises(ConfigError, match="cannot write plot"):
        plot_run(a, tmp_path / "run.xyz")
    assert sorted(q.name for q in tmp_path.iterdir()) == ["afile", "missing_dir", "run.png"]
