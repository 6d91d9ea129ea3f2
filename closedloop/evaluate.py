"""Batch evaluator: N gain sets x M excitations in one call, on all cores.

This is what the tuner calls thousands of times, so it keeps no trajectories: each run
accumulates the paper's costs (the same kernel `plant.metrics.accumulate_costs` that
`plant.metrics.ride_metrics` uses) and the constraint measures sample by sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from afsmc_common import SAMPLE_PERIOD_S, ConfigError, check_sample_period
from firmware_model import reference as ref
from firmware_model.config import ControllerConfig
from firmware_model.gains import GainSet
from plant import metrics
from plant.model import N_SAMPLE_OUT, N_WORK, N_X, STATUS_OK, X_PL, X_W
from plant.params import P_PSUP, VehicleParams
from plant.sensors import N_SENSORS
from plant.sim import Excitation, substeps_per_sample

from . import registry
from .registry import FAMILY_FLOAT
from .step import (Controller, Exo, FloatCtrl, Io, Plant, Record, can_quant, held_controller, sample_step,
                   sense)

# Columns of the per-run result row.
EV_COST1 = 0
EV_COST2 = 1
EV_TABLEV = 2
EV_TRAVEL_MAX = 3  # max |Zj - Wj| over corners and samples, m
EV_SAT_FRAC = 4  # share of corner-samples with |u_unsat| > u_max
EV_PRESSURE_MAX = 5  # max |PL| / Psup
EV_DIVERGED = 6  # 1.0 when the run went non-finite (costs are then inf)
N_EV = 7


@njit(cache=True)
def run_costs(p, road, rate, torque, n_sub, h_sub, n, kind, gains, cfg, gl_w, quant, fix_empty, out):
    """One closed-loop run that keeps only the costs: the one sample step recording into a
    single row, accumulated after each sample (allocates its own state once)."""
    actuated = kind != ref.KIND_PASSIVE
    n_mem = gl_w.shape[2]
    plant = Plant(np.zeros(N_X), p, actuated, np.zeros((N_WORK, N_X)), np.zeros(N_X))
    sensors_flat = np.zeros(4 * N_SENSORS)
    io = Io(sensors_flat, sensors_flat.reshape((4, N_SENSORS)), np.zeros(4))
    flt = FloatCtrl(np.int64(kind), gains, cfg, gl_w, np.zeros((4, ref.N_STATE)), np.zeros((4, n_mem)),
                    np.zeros(1, dtype=np.int64))
    ctrl = Controller(np.int64(FAMILY_FLOAT), flt, fix_empty)
    rec = Record(np.zeros((1, N_X)), np.zeros((1, N_SAMPLE_OUT)), np.zeros((1, 4)), np.zeros((1, 4, ref.N_DIAG)),
                 np.zeros((1, 4, N_SENSORS)))
    exo = Exo(road, rate, torque, n_sub, h_sub)
    acc = np.zeros(metrics.N_ACC)
    u_max = cfg[ref.C_UMAX]
    travel = 0.0
    sat = 0
    pressure = 0.0
    x0, y, diag = rec.x[0], rec.y[0], rec.diag[0]
    sense(plant, quant, io)
    for k in range(n):
        status = sample_step(k, 0, ctrl, plant, exo, quant, io, rec)
        # Row 0 now holds sample k as it was before the sub-steps (state, outputs, diagnostics).
        metrics.accumulate_costs(y[3:7], y[7:11], x0[X_W : X_W + 4], acc)
        for j in range(4):
            d = abs(y[3 + j] - x0[X_W + j])
            if d > travel:
                travel = d
            if abs(diag[j, ref.D_U_UNSAT]) > u_max:
                sat += 1
            pr = abs(x0[X_PL + j]) / p[P_PSUP]
            if pr > pressure:
                pressure = pr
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


@njit(cache=True, parallel=True)
def evaluate_kernel(p, road, rate, torque, n_sub, h_sub, n, kind, gains, cfg, gl_w, quant, fix_empty, out):
    """All (gain set i, excitation r) runs, spread over the cores; p (M, N_P) is the vehicle of
    excitation r. Each run writes only out[i, r]."""
    n_gain = gains.shape[0]
    n_road = road.shape[0]
    for idx in prange(n_gain * n_road):
        i = idx // n_road
        r = idx - i * n_road
        run_costs(p[r], road[r], rate[r], torque[r], n_sub, h_sub, n, kind, gains[i], cfg, gl_w[i], quant,
                  fix_empty, out[i, r])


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


def vehicle_table(vehicle, n_excitations: int) -> np.ndarray:
    """(M, N_P) parameter rows: one VehicleParams for all excitations, or one per excitation."""
    if isinstance(vehicle, VehicleParams):
        return np.ascontiguousarray(np.repeat(vehicle.to_array()[None, :], n_excitations, axis=0))
    vehicles = list(vehicle)
    if len(vehicles) != n_excitations or not all(isinstance(v, VehicleParams) for v in vehicles):
        raise ConfigError(f"vehicle must be a VehicleParams or a list of {n_excitations} (one per excitation), "
                          f"got {type(vehicle).__name__} of {len(vehicles)}")
    return np.ascontiguousarray(np.stack([v.to_array() for v in vehicles]))


def evaluate_batch(
    vehicle,
    excitations: list[Excitation],
    controller: str,
    gains,
    *,
    config: ControllerConfig | None = None,
    can_quantization: bool = False,
    dt_s: float = SAMPLE_PERIOD_S,
    validate: bool = True,
) -> BatchCosts:
    """Run every gain set on every excitation (closed loop, float controller) in parallel.

    `vehicle`: a VehicleParams, or a list with one per excitation (campaigns vary the car).
    `gains`: GainSets or an (N, 4, 8) array (rows as GainSet.to_array()). With validate=False an
    array is not checked against the paper's bounds (the tuner clips to them itself).
    """
    spec = registry.get(controller)
    if not spec.batchable:
        names = [n for n, s in registry.CONTROLLERS.items() if s.batchable]
        raise ConfigError(f"the batch evaluator runs {', '.join(names)}; got '{controller}'")
    check_sample_period(dt_s)
    config = config or ControllerConfig()
    check_sample_period(config.h_s, "controller config h_s")
    g = gains_batch(controller, gains)
    if validate and controller != "passive" and not isinstance(gains, (list, tuple, GainSet)):
        for row in g:
            GainSet.from_array(controller, row)
    road, rate, torque, dt_sub = stack_excitations(excitations)
    p = vehicle_table(vehicle, road.shape[0])
    n_sub = substeps_per_sample(dt_s, dt_sub)
    n = excitations[0].n_sub_steps // n_sub
    gl_w = np.ascontiguousarray(np.stack([ref.gl_weight_table(row, config.memory_len, config.h_s) for row in g]))
    out = np.zeros((g.shape[0], road.shape[0], N_EV))
    evaluate_kernel(p, road, rate, torque, n_sub, dt_sub, n, spec.kind, g, config.to_array(), gl_w,
                    can_quant(can_quantization), held_controller().fix, out)
    return BatchCosts(out)
