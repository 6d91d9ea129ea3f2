"""Ride metrics of a run: the paper's costs, ISO 2631-1 weighted comfort, travel, tyre load, energy.

Inputs are the samples of a `plant.sim.SimResult` (1 kHz by default). The paper's costs are sums
over samples with no dt (section IV-B, eq. 30), so they scale with the sample rate and duration:
compare them only between runs of the same length and rate. Definitions and their reasons are in
docs/inputs_and_metrics.md.

The costs are accumulated by one numba kernel, `accumulate_costs`, which a fused closed loop
calls sample by sample; `costs()` and `ride_metrics()` run the same kernel over stored arrays.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from . import comfort
from .params import ConfigError, VehicleParams

# Slots of the cost accumulator `acc` (float64, N_ACC).
ACC_COST1 = 0  # sum_j sum_i Zji^2 + Zji''^2   (paper section IV-B)
ACC_COST2 = 1  # sum_j sum_i (Zji - Wji)^2
ACC_TABLEV = 2  # sum_i sum_j Zji^2             (paper eq. 30, Table V)
N_ACC = 3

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
# ISO 2631-1 frequency weighting Wk: defined once, in plant.comfort (with We and the
# multiplying factors); these names stay for the callers of ride_metrics.


def wk_analog_response(f_hz: np.ndarray) -> np.ndarray:
    """Complex Wk(j 2 pi f) of the standard's analog definition."""
    return comfort.analog_response("Wk", f_hz)


def wk_sos(fs_hz: float) -> np.ndarray:
    """Digital Wk at sample rate fs_hz (plant.comfort.weighting_sos)."""
    return comfort.weighting_sos("Wk", fs_hz)


def wk_filter(acc_mps2: np.ndarray, fs_hz: float) -> np.ndarray:
    """Wk-weighted acceleration (filter from rest, as a measurement starting at t = 0 would)."""
    return comfort.weighted(acc_mps2, "Wk", fs_hz)


rms = comfort.rms


# ---------------------------------------------------------------------------------------------
# Corner quantities


def static_tyre_loads_n(vehicle: VehicleParams) -> np.ndarray:
    """Static vertical load on each tyre (corner order FL, FR, RR, RL), N: the one definition,
    `VehicleParams.static_tyre_loads_n`, which the plant's lift-off also uses (p[P_LOAD])."""
    return vehicle.static_tyre_loads_n()


dynamic_tyre_loads_n = comfort.dynamic_tyre_loads_n  # defined with the comfort values it feeds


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
