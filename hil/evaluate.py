"""Batch evaluator: N gain sets x M excitations in one call, on all cores.

This is what the tuner calls thousands of times, so it keeps no trajectories: each run
accumulates the paper's costs (the same kernel `plant.metrics._accumulate_costs` that
`plant.metrics.ride_metrics` uses) and the constraint measures sample by sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from firmware_model import reference as ref
from firmware_model.config import ControllerConfig
from firmware_model.gains import GainSet
from plant import metrics, model
from plant.model import N_SAMPLE_OUT, N_WORK, N_X, STATUS_OK, X_PL, X_W, X_WD
from plant.params import P_CT, P_KT, P_PSUP, ConfigError, VehicleParams
from plant.sim import Excitation, substeps_per_sample

from hil.frames._kernels import quantize_into

from .loop import _FLOAT_KIND, CanQuantization, _read_sensors

# Columns of the per-run result row.
EV_COST1 = 0
EV_COST2 = 1
EV_TABLEV = 2
EV_TRAVEL_MAX = 3  # max |Zj - Wj| over corners and samples, m
EV_SAT_FRAC = 4  # share of corner-samples with |u_unsat| > u_max
EV_PRESSURE_MAX = 5  # max |PL| / Psup
EV_DIVERGED = 6  # 1.0 when the run went non-finite (costs are then inf)
EV_TYRE_LOAD_MAX = 7  # max over corners and samples of |Kt (W - r) + Ct (W' - r')| / static load
EV_HEAVE_RMS = 8  # RMS of the heave acceleration Zc'', m/s^2
N_EV = 9


@njit(cache=True)
def _run_costs(
    p, static_load_n, road, rate, torque, n_sub, h_sub, n, kind, gains, cfg, gl_w,
    quantize, qs_scale, qs_offset, qs_min, qs_max, qc_scale, qc_offset, qc_min, qc_max, out,
):
    """One closed-loop run that keeps only the costs (allocates its own state once)."""
    actuated = kind != ref.KIND_PASSIVE
    n_mem = gl_w.shape[2]
    x = np.zeros(N_X)
    work = np.zeros((N_WORK, N_X))
    dx = np.zeros(N_X)
    y = np.zeros(N_SAMPLE_OUT)
    sensors_flat = np.zeros(20)
    sensors = sensors_flat.reshape((4, 5))
    u = np.zeros(4)
    state = np.zeros((4, ref.N_STATE))
    hist = np.zeros((4, n_mem))
    pos = np.zeros(1, dtype=np.int64)
    diag = np.zeros((4, ref.N_DIAG))
    acc = np.zeros(metrics.N_ACC)
    u_max = cfg[ref.C_UMAX]
    travel = 0.0
    sat = 0
    pressure = 0.0
    tyre = 0.0
    heave_sq = 0.0
    for k in range(n):
        ke = 2 * n_sub * k
        _read_sensors(x, p, actuated, sensors)
        if quantize:
            quantize_into(sensors_flat, qs_scale, qs_offset, qs_min, qs_max, sensors_flat)
        ref._step(kind, sensors, gains, cfg, gl_w, state, hist, pos, u, diag)
        if quantize:
            quantize_into(u, qc_scale, qc_offset, qc_min, qc_max, u)
        model._sample_outputs(x, u, road[ke], rate[ke], torque[ke], p, actuated, dx, y)
        metrics._accumulate_costs(y[3:7], y[7:11], x[X_W : X_W + 4], acc)
        for j in range(4):
            d = abs(y[3 + j] - x[X_W + j])
            if d > travel:
                travel = d
            if abs(diag[j, ref.D_U_UNSAT]) > u_max:
                sat += 1
            pr = abs(x[X_PL + j]) / p[P_PSUP]
            if pr > pressure:
                pressure = pr
            dyn = p[P_KT + j] * (x[X_W + j] - road[ke, j]) + p[P_CT + j] * (x[X_WD + j] - rate[ke, j])
            tl = abs(dyn) / static_load_n[j]
            if tl > tyre:
                tyre = tl
        heave_sq += y[0] * y[0]
        status = model._advance(x, u, road, rate, torque, ke, n_sub, p, actuated, h_sub, work)
        if status != STATUS_OK:
            for i in range(N_EV):
                out[i] = np.inf
            out[EV_DIVERGED] = 1.0
            return
    out[EV_COST1] = acc[metrics.ACC_COST1]
    out[EV_COST2] = acc[metrics.ACC_COST2]
    out[EV_TABLEV] = acc[metrics.ACC_TABLEV]
    out[EV_TRAVEL_MAX] = travel
    out[EV_SAT_FRAC] = sat / (4.0 * n)
    out[EV_PRESSURE_MAX] = pressure
    out[EV_DIVERGED] = 0.0
    out[EV_TYRE_LOAD_MAX] = tyre
    out[EV_HEAVE_RMS] = np.sqrt(heave_sq / n)


@njit(cache=True, parallel=True)
def _evaluate(
    p, static_load_n, road, rate, torque, n_sub, h_sub, n, kind, gains, cfg, gl_w,
    quantize, qs_scale, qs_offset, qs_min, qs_max, qc_scale, qc_offset, qc_min, qc_max, out,
):
    n_gain = gains.shape[0]
    n_road = road.shape[0]
    for idx in prange(n_gain * n_road):
        i = idx // n_road
        r = idx - i * n_road
        _run_costs(
            p, static_load_n, road[r], rate[r], torque[r], n_sub, h_sub, n, kind, gains[i], cfg, gl_w[i],
            quantize, qs_scale, qs_offset, qs_min, qs_max, qc_scale, qc_offset, qc_min, qc_max, out[i, r],
        )


@dataclass(frozen=True)
class BatchCosts:
    """(N gain sets, M excitations, N_EV) results; named views below."""

    table: np.ndarray

    def column(self, col: int) -> np.ndarray:
        return self.table[:, :, col]

    @property
    def cost1(self) -> np.ndarray:
        return self.column(EV_COST1)

    @property
    def cost2(self) -> np.ndarray:
        return self.column(EV_COST2)

    @property
    def cost_tableV(self) -> np.ndarray:
        return self.column(EV_TABLEV)

    @property
    def travel_max_m(self) -> np.ndarray:
        return self.column(EV_TRAVEL_MAX)

    @property
    def saturation_fraction(self) -> np.ndarray:
        return self.column(EV_SAT_FRAC)

    @property
    def pressure_ratio_max(self) -> np.ndarray:
        return self.column(EV_PRESSURE_MAX)

    @property
    def tyre_load_ratio_max(self) -> np.ndarray:
        return self.column(EV_TYRE_LOAD_MAX)

    @property
    def heave_acc_rms(self) -> np.ndarray:
        return self.column(EV_HEAVE_RMS)

    @property
    def diverged(self) -> np.ndarray:
        return self.column(EV_DIVERGED) > 0.5


def stack_excitations(excitations: list[Excitation]) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    if not excitations:
        raise ConfigError("need at least one excitation")
    if len({e.road_m.shape for e in excitations}) != 1 or len({e.dt_sub_s for e in excitations}) != 1:
        raise ConfigError("all excitations of a batch must have the same length and sub-step")
    road = np.ascontiguousarray(np.stack([e.road_m for e in excitations]))
    rate = np.ascontiguousarray(np.stack([e.road_rate_mps for e in excitations]))
    torque = np.ascontiguousarray(np.stack([e.torque_nm for e in excitations]))
    return road, rate, torque, excitations[0].dt_sub_s


def gains_batch(controller: str, gains) -> np.ndarray:
    """Accept a list of GainSets or an (N, 4, 8) array; returns the validated array."""
    if isinstance(gains, GainSet):
        gains = [gains]
    if isinstance(gains, (list, tuple)):
        for g in gains:
            if not isinstance(g, GainSet):
                raise ConfigError(f"gains must be GainSets, got {type(g).__name__}")
            if controller != "passive" and g.controller != controller:
                raise ConfigError(f"gain set is for '{g.controller}', but the controller is '{controller}'")
        return np.ascontiguousarray(np.stack([g.to_array() for g in gains]))
    arr = np.ascontiguousarray(gains, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] != (4, 8):
        raise ConfigError(f"gain array must have shape (N, 4, 8), got {arr.shape}")
    return arr


def evaluate_batch(
    vehicle: VehicleParams,
    excitations: list[Excitation],
    controller: str,
    gains,
    *,
    config: ControllerConfig | None = None,
    can_quantization: bool = False,
    dt_s: float = 1e-3,
    validate: bool = True,
) -> BatchCosts:
    """Run every gain set on every excitation (closed loop, float controller) in parallel.

    `gains`: GainSets or an (N, 4, 8) array (rows as GainSet.to_array()). With validate=False an
    array is not checked against the paper's bounds (the tuner clips to them itself).
    """
    if controller not in _FLOAT_KIND:
        raise ConfigError(f"the batch evaluator runs {', '.join(_FLOAT_KIND)}; got '{controller}'")
    config = config or ControllerConfig()
    g = gains_batch(controller, gains)
    if validate and controller != "passive" and not isinstance(gains, (list, tuple, GainSet)):
        for row in g:
            GainSet.from_array(controller, row)
    road, rate, torque, dt_sub = stack_excitations(excitations)
    n_sub = substeps_per_sample(dt_s, dt_sub)
    n = excitations[0].n_sub_steps // n_sub
    gl_w = np.ascontiguousarray(np.stack([ref.gl_weight_table(row, config.memory_len, config.h_s) for row in g]))
    out = np.zeros((g.shape[0], road.shape[0], N_EV))
    _evaluate(
        vehicle.to_array(), metrics.static_tyre_loads_n(vehicle), road, rate, torque, n_sub, dt_sub, n, _FLOAT_KIND[controller], g,
        config.to_array(), gl_w, *CanQuantization.tables(can_quantization), out,
    )
    return BatchCosts(out)
