"""Ride metrics of a run: the paper's costs, ISO 2631-1 weighted comfort, travel, tyre load, energy.

Inputs are the samples of a `plant.sim.SimResult` (1 kHz by default). The paper's costs are sums
over samples with no dt (section IV-B, eq. 30), so they scale with the sample rate and duration:
compare them only between runs of the same length and rate. Definitions and their reasons are in
docs/inputs_and_metrics.md.

The costs are accumulated by one numba kernel, `accumulate_costs`, which a fused closed loop
calls sample by sample; `costs()` and `ride_metrics()` run the same kernel over stored arrays.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.signal
from numba import njit

from .params import ConfigError, VehicleParams
from .torques import GRAVITY_MPS2

# Slots of the cost accumulator `acc` (float64, N_ACC).
ACC_COST1 = 0  # sum_j sum_i Zji^2 + Zji''^2   (paper section IV-B)
ACC_COST2 = 1  # sum_j sum_i (Zji - Wji)^2
ACC_TABLEV = 2  # sum_i sum_j Zji^2             (paper eq. 30, Table V)
N_ACC = 3

# ISO 2631-1 Wk (vertical, seated) frequencies, Hz, and quality factors (REFERENCES.md).
WK_F1_HZ = 0.4
WK_F2_HZ = 100.0
WK_Q1 = WK_Q2 = 1.0 / math.sqrt(2.0)
WK_F3_HZ = 12.5
WK_F4_HZ = 12.5
WK_Q4 = 0.63
WK_F5_HZ = 2.37
WK_Q5 = 0.91
WK_F6_HZ = 3.35
WK_Q6 = 0.91

#: The one table of metric names: key -> (label, short label for reports, unit), in print order.
METRIC_LABELS = {
    "cost1": ("paper cost1  sum(Z^2 + Z''^2)", "cost1 sum(Z^2 + Z''^2)", ""),
    "cost2": ("paper cost2  sum((Z - W)^2)", "cost2 sum((Z - W)^2)", "m^2"),
    "cost_tableV": ("Table V cost  sum(Z^2)", "Table V cost sum(Z^2)", "m^2"),
    "heave_acc_rms": ("heave acceleration RMS", "heave acc. RMS", "m/s^2"),
    "heave_acc_wk_rms": ("heave acceleration Wk RMS (ISO 2631)", "heave acc. Wk RMS", "m/s^2"),
    "pitch_acc_rms": ("pitch acceleration RMS", "pitch acc. RMS", "rad/s^2"),
    "roll_acc_rms": ("roll acceleration RMS", "roll acc. RMS", "rad/s^2"),
    "susp_travel_max": ("suspension travel peak", "travel peak", "m"),
    "susp_travel_rms": ("suspension travel RMS", "travel RMS", "m"),
    "tyre_load_rms_ratio": ("dynamic tyre load RMS / static", "dyn. tyre load RMS / static", ""),
    "actuator_energy_j": ("actuator energy", "actuator energy", "J"),
}
METRIC_KEYS = tuple(METRIC_LABELS)


@njit(cache=True)
def accumulate_costs(Z, Z_dd, W, acc):
    """Add one sample's four corners to acc[ACC_COST1, ACC_COST2, ACC_TABLEV] (no allocation)."""
    for j in range(4):
        z = Z[j]
        zdd = Z_dd[j]
        dl = z - W[j]
        acc[ACC_COST1] += z * z + zdd * zdd
        acc[ACC_COST2] += dl * dl
        acc[ACC_TABLEV] += z * z


@njit(cache=True)
def _costs_over(Z, Z_dd, W, acc):
    for i in range(Z.shape[0]):
        accumulate_costs(Z[i], Z_dd[i], W[i], acc)


def _corner_array(name: str, a: np.ndarray, n: int | None = None) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 4 or (n is not None and a.shape[0] != n):
        want = f"({n}, 4)" if n is not None else "(N, 4)"
        raise ConfigError(f"metric input '{name}' must have shape {want}, got {a.shape}")
    return a


def costs(Z: np.ndarray, Z_dd: np.ndarray, W: np.ndarray) -> dict[str, float]:
    """The paper's cost1, cost2 and Table V cost from (N, 4) corner arrays (sums, no dt)."""
    Z = _corner_array("Z", Z)
    n = Z.shape[0]
    acc = np.zeros(N_ACC)
    _costs_over(Z, _corner_array("Z_dd", Z_dd, n), _corner_array("W", W, n), acc)
    return {"cost1": float(acc[ACC_COST1]), "cost2": float(acc[ACC_COST2]), "cost_tableV": float(acc[ACC_TABLEV])}


# ---------------------------------------------------------------------------------------------
# ISO 2631-1 frequency weighting Wk


def _wk_sections() -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Analog Wk as four (b, a, prewarp_hz) sections, polynomials in s (highest power first)."""
    w1, w2 = 2 * math.pi * WK_F1_HZ, 2 * math.pi * WK_F2_HZ
    w3, w4 = 2 * math.pi * WK_F3_HZ, 2 * math.pi * WK_F4_HZ
    w5, w6 = 2 * math.pi * WK_F5_HZ, 2 * math.pi * WK_F6_HZ
    high_pass = (np.array([1.0, 0.0, 0.0]), np.array([1.0, w1 / WK_Q1, w1 * w1]), WK_F1_HZ)
    low_pass = (np.array([0.0, 0.0, w2 * w2]), np.array([1.0, w2 / WK_Q2, w2 * w2]), WK_F2_HZ)
    # a-v transition (1 + s/w3) / (1 + s/(Q4 w4) + s^2/w4^2), scaled by w4^2.
    transition = (np.array([0.0, w4 * w4 / w3, w4 * w4]), np.array([1.0, w4 / WK_Q4, w4 * w4]), WK_F4_HZ)
    # Upward step (w5/w6)^2 (1 + s/(Q5 w5) + s^2/w5^2) / (1 + s/(Q6 w6) + s^2/w6^2).
    step = (
        np.array([1.0, w5 / WK_Q5, w5 * w5]),
        np.array([1.0, w6 / WK_Q6, w6 * w6]),
        math.sqrt(WK_F5_HZ * WK_F6_HZ),
    )
    return [high_pass, low_pass, transition, step]


def wk_analog_response(f_hz: np.ndarray) -> np.ndarray:
    """Complex Wk(j 2 pi f) of the standard's analog definition."""
    s = 2j * np.pi * np.asarray(f_hz, dtype=np.float64)
    h = np.ones_like(s)
    for b, a, _ in _wk_sections():
        h = h * np.polyval(b, s) / np.polyval(a, s)
    return h


def wk_sos(fs_hz: float) -> np.ndarray:
    """Digital Wk at sample rate fs_hz: second-order sections, each section bilinear-transformed
    with prewarping at its own characteristic frequency (its corner stays exact; the 100 Hz
    band limit is the only one near Nyquist at 1 kHz)."""
    if isinstance(fs_hz, bool) or not isinstance(fs_hz, (int, float)) or not (fs_hz > 2.0 * WK_F2_HZ):
        raise ConfigError(f"Wk weighting sample rate {fs_hz!r} Hz must be > {2 * WK_F2_HZ:g} Hz")
    rows = []
    for b, a, f_warp in _wk_sections():
        wp = 2.0 * math.pi * f_warp
        # scipy's bilinear maps s = 2 fs (z - 1)/(z + 1); choosing fs' = wp / (2 tan(wp / 2 fs))
        # makes analog and digital responses coincide at wp.
        fs_warp = wp / (2.0 * math.tan(wp / (2.0 * fs_hz)))
        bz, az = scipy.signal.bilinear(b, a, fs=fs_warp)
        rows.append(np.concatenate([bz / az[0], az / az[0]]))
    return np.array(rows)


def wk_filter(acc_mps2: np.ndarray, fs_hz: float) -> np.ndarray:
    """Wk-weighted acceleration (filter from rest, as a measurement starting at t = 0 would)."""
    return scipy.signal.sosfilt(wk_sos(fs_hz), np.asarray(acc_mps2, dtype=np.float64))


def rms(a: np.ndarray) -> float:
    a = np.asarray(a, dtype=np.float64)
    return float(np.sqrt(np.mean(a * a))) if a.size else 0.0


# ---------------------------------------------------------------------------------------------
# Corner quantities


def static_tyre_loads_n(vehicle: VehicleParams) -> np.ndarray:
    """Static vertical load on each tyre (corner order FL, FR, RR, RL), N."""
    a, b = vehicle.cg_to_front_m, vehicle.cg_to_rear_m
    ms_g = vehicle.sprung_mass_kg * GRAVITY_MPS2
    front = ms_g * b / (2.0 * (a + b)) + vehicle.unsprung_front_kg * GRAVITY_MPS2
    rear = ms_g * a / (2.0 * (a + b)) + vehicle.unsprung_rear_kg * GRAVITY_MPS2
    return vehicle.corner_values(front, rear)


def dynamic_tyre_loads_n(W, W_dot, road_m, road_rate_mps, vehicle: VehicleParams) -> np.ndarray:
    """Dynamic tyre load Kt (W - r) + Ct (W' - r') per corner, (N, 4), N."""
    return vehicle.tyre_stiffness_n_per_m * (W - road_m) + vehicle.tyre_damping_ns_per_m * (W_dot - road_rate_mps)


def actuator_energy_j(force_n: np.ndarray, dv_mps: np.ndarray, dt_s: float) -> float:
    """Sum over corners of the integral of |F (Zj' - Wj')| dt (rectangle rule on the samples), J."""
    return float(np.sum(np.abs(force_n * dv_mps)) * dt_s)


def _corner_rates(result, vehicle: VehicleParams) -> tuple[np.ndarray, np.ndarray]:
    """(Zj', Wj') per corner from the state: Z' = T q'."""
    q_dot = result.x[:, 7:10]
    return q_dot @ vehicle.corner_transform().T, result.x[:, 10:14]


def ride_metrics(result, vehicle: VehicleParams) -> dict[str, float]:
    """All ride metrics of a SimResult as plain floats (keys `METRIC_KEYS`, plus duration_s).

    Per-corner metrics are reported for the worst corner: susp_travel_max is max |Z - W| over
    corners and samples, susp_travel_rms and tyre_load_rms_ratio the largest corner RMS.
    """
    n = result.x.shape[0]
    if n < 1:
        raise ConfigError("ride metrics need a run with at least one sample")
    fs_hz = 1.0 / result.dt_s
    Z, W = result.Z, result.W
    out = costs(Z, result.Z_dd, W)
    out["heave_acc_rms"] = rms(result.Zc_dd)
    out["heave_acc_wk_rms"] = rms(wk_filter(result.Zc_dd, fs_hz))
    out["pitch_acc_rms"] = rms(result.pitch_dd)
    out["roll_acc_rms"] = rms(result.roll_dd)
    travel = Z - W
    out["susp_travel_max"] = float(np.max(np.abs(travel)))
    out["susp_travel_rms"] = float(np.max(np.sqrt(np.mean(travel * travel, axis=0))))
    z_dot, w_dot = _corner_rates(result, vehicle)
    dyn = dynamic_tyre_loads_n(W, w_dot, result.road_m, result.road_rate_mps, vehicle)
    ratio = np.sqrt(np.mean(dyn * dyn, axis=0)) / static_tyre_loads_n(vehicle)
    out["tyre_load_rms_ratio"] = float(np.max(ratio))
    out["actuator_energy_j"] = actuator_energy_j(result.F, z_dot - w_dot, result.dt_s)
    out["duration_s"] = float(n * result.dt_s)
    return out
