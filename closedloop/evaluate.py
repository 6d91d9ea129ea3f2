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
from firmware_model import force_loop as fl
from firmware_model import reference as ref
from firmware_model.config import ControllerConfig
from firmware_model.gains import GainSet
from firmware_model.outer_laws import N_LAW_STATE, N_LQR_X
from plant import comfort, metrics
from plant.model import ACT_FORCE, ACT_HYDRAULIC, ACT_NONE, N_SAMPLE_OUT, N_WORK, N_X, STATUS_OK, X_PL, X_W, X_WD
from plant.params import P_CT, P_KT, P_LOAD, P_PSUP, P_STOP_JOUNCE, P_STOP_REBOUND, VehicleParams
from plant.sensors import N_ACT_SENSORS, N_SENSORS
from plant.sim import Excitation, StepUnstable, check_sub_step, substeps_per_sample

from . import registry
from .registry import FAMILY_FORCE
from .step import (N_FULL, ControllerFloatOrForce, Exo, FloatCtrl, ForceCtrl, Io, Plant, Record, SensorModel, can_quant,
                   sample_step, sense)

# Columns of the per-run result row.
EV_COST1 = 0
EV_COST2 = 1
EV_TABLEV = 2
EV_TRAVEL_MAX = 3  # max |Zj - Wj| over corners and samples, m
EV_SAT_FRAC = 4  # share of corner-samples at the command limit (legacy: |u_unsat| > u_max; force loop: |u| at it)
EV_PRESSURE_MAX = 5  # max |PL| / Psup
EV_DIVERGED = 6  # 1.0 when the run went non-finite (costs are then inf)
EV_TYRE_LOAD_MAX = 7  # max over corners and samples of |Kt (W - r) + Ct (W' - r')| / static load, the
#                       dynamic load capped at the static load as the plant applies it (lift-off: 1)
EV_HEAVE_RMS = 8  # RMS of the heave acceleration Zc'', m/s^2
EV_COMFORT = 9  # plant.comfort.COMFORT_KEYS, in that order (N_COMFORT columns)
# Travel and contact limits (plant.limits defines them on a recorded run; same expressions here):
EV_BUMPSTOP = EV_COMFORT + comfort.N_COMFORT  # samples with a bump-stop contact at any corner
EV_LIFTOFF = EV_BUMPSTOP + 1  # samples with a tyre off the ground at any corner
N_EV = EV_LIFTOFF + 1
#: Column of each named value.
EV_INDEX = {"cost1": EV_COST1, "cost2": EV_COST2, "cost_tableV": EV_TABLEV, "travel_max_m": EV_TRAVEL_MAX,
            "saturation_fraction": EV_SAT_FRAC, "pressure_ratio_max": EV_PRESSURE_MAX, "diverged": EV_DIVERGED,
            "tyre_load_ratio_max": EV_TYRE_LOAD_MAX, "heave_acc_rms": EV_HEAVE_RMS}
EV_INDEX.update({k: EV_COMFORT + i for i, k in enumerate(comfort.COMFORT_KEYS)})
EV_INDEX.update({"bumpstop_samples": EV_BUMPSTOP, "liftoff_samples": EV_LIFTOFF})


@njit(cache=True)
def run_costs(p, static_load_n, road, rate, torque, n_sub, h_sub, n, family, kind, mode, gains, cfg, gl_w,
              law, ig, icfg, gl_trim, quant, coef, out):
    """One closed-loop run that keeps only the costs: the one sample step recording into a
    single row, accumulated after each sample (allocates its own state once). family: the
    legacy float step (FAMILY_FLOAT) or an outer law through the inner force loop (FAMILY_FORCE,
    onto the ideal actuator when mode is ACT_FORCE)."""
    plant = Plant(np.zeros(N_X), p, mode, np.zeros((N_WORK, N_X)), np.zeros(N_X))
    sensors_flat = np.zeros(4 * N_SENSORS)
    io = Io(sensors_flat, sensors_flat.reshape((4, N_SENSORS)), np.zeros((4, N_FULL)), np.zeros((4, N_ACT_SENSORS)),
            np.zeros((4, N_FULL)), np.zeros(4))
    n_mem = gl_w.shape[2]
    flt = FloatCtrl(np.int64(kind), gains, cfg, gl_w, np.zeros((4, ref.N_STATE)), np.zeros((4, n_mem)),
                    np.zeros(1, dtype=np.int64))
    frc = ForceCtrl(np.int64(kind), mode == ACT_FORCE, gains, cfg, np.zeros((4, ref.N_STATE)), np.zeros(4), law,
                    np.zeros(N_LAW_STATE), np.zeros(N_LQR_X), np.zeros(4), ig, icfg, gl_trim,
                    np.zeros((4, fl.N_ISTATE)), np.zeros((4, gl_trim.shape[2])), np.zeros(1, dtype=np.int64),
                    np.zeros(4))
    ctrl = ControllerFloatOrForce(np.int64(family), flt, None, frc)  # the two families, chosen per run
    rec = Record(np.zeros((1, N_X)), np.zeros((1, N_SAMPLE_OUT)), np.zeros((1, 4)), np.zeros((1, 4, ref.N_DIAG)),
                 np.zeros((1, 4, N_SENSORS)))
    exo = Exo(road, rate, torque, n_sub, h_sub)
    smodel = SensorModel(np.zeros((0, 4, N_FULL)), False)  # the tuner's runs: exact sensors
    acc = np.zeros(metrics.N_ACC)
    cacc = np.zeros(comfort.N_ACC_COMFORT)
    force = family == FAMILY_FORCE
    u_max = icfg[fl.IC_UMAX] if force else cfg[ref.C_UMAX]
    travel = 0.0
    sat = 0
    pressure = 0.0
    tyre = 0.0
    heave_sq = 0.0
    n_stop = 0
    n_lift = 0
    x0, y, diag = rec.x[0], rec.y[0], rec.diag[0]
    sense(0, plant, quant, smodel, io)
    for k in range(n):
        ke = 2 * n_sub * k
        status = sample_step(k, 0, ctrl, plant, exo, quant, smodel, io, rec)
        # Row 0 now holds sample k as it was before the sub-steps (state, outputs, diagnostics).
        metrics.accumulate_costs(y[3:7], y[7:11], x0[X_W : X_W + 4], acc)
        comfort.accumulate_sample(coef, cacc, x0, y, road[ke], rate[ke], p, io.u)
        stop_hit = False
        lift_hit = False
        for j in range(4):
            dl = y[3 + j] - x0[X_W + j]
            d = abs(dl)
            if d > travel:
                travel = d
            if dl > p[P_STOP_REBOUND] or dl < -p[P_STOP_JOUNCE]:  # the kernel's contact test
                stop_hit = True
            if force:
                if mode == ACT_HYDRAULIC and abs(io.u[j]) >= u_max:
                    sat += 1
            elif abs(diag[j, ref.D_U_UNSAT]) > u_max:
                sat += 1
            pr = abs(x0[X_PL + j]) / p[P_PSUP]
            if pr > pressure:
                pressure = pr
            dyn = p[P_KT + j] * (x0[X_W + j] - road[ke, j]) + p[P_CT + j] * (x0[X_WD + j] - rate[ke, j])
            if dyn > p[P_LOAD + j]:  # the tyre would pull: off the ground, the plant applies -load
                lift_hit = True
                dyn = p[P_LOAD + j]
            tl = abs(dyn) / static_load_n[j]
            if tl > tyre:
                tyre = tl
        if stop_hit:
            n_stop += 1
        if lift_hit:
            n_lift += 1
        heave_sq += y[0] * y[0]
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
    comfort.acc_values_into(cacc, out[EV_COMFORT:EV_BUMPSTOP])
    out[EV_BUMPSTOP] = n_stop
    out[EV_LIFTOFF] = n_lift


# nogil: a campaign task spends ~1 s in here; holding the GIL that long stalls the Dask worker's
# event loop (heartbeats, transfers) for the whole task.
@njit(cache=True, parallel=True, nogil=True)
def evaluate_kernel(p, static_load_n, road, rate, torque, n_sub, h_sub, n, family, kind, mode, gains, cfg, gl_w,
                    laws, ig, icfg, gl_trim, quant, coef, out):
    """All (gain set i, excitation r) runs, spread over the cores; p (M, N_P) and static_load_n
    (M, 4) are the vehicle of excitation r. Each run writes only out[i, r]."""
    n_gain = gains.shape[0]
    n_road = road.shape[0]
    for idx in prange(n_gain * n_road):
        i = idx // n_road
        r = idx - i * n_road
        run_costs(p[r], static_load_n[r], road[r], rate[r], torque[r], n_sub, h_sub, n, family, kind, mode, gains[i],
                  cfg, gl_w[i], laws[i], ig, icfg, gl_trim, quant, coef, out[i, r])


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

    @property
    def tyre_load_ratio_max(self) -> np.ndarray:
        return self.column(EV_TYRE_LOAD_MAX)

    @property
    def heave_acc_rms(self) -> np.ndarray:
        return self.column(EV_HEAVE_RMS)

    @property
    def bumpstop_samples(self) -> np.ndarray:
        return self.column(EV_BUMPSTOP)

    @property
    def liftoff_samples(self) -> np.ndarray:
        return self.column(EV_LIFTOFF)

    def value(self, key: str) -> np.ndarray:
        """(N, M) values of one named column (EV_INDEX: the costs, constraints, comfort values)."""
        if key not in EV_INDEX:
            raise ConfigError(f"batch value '{key}' must be one of {', '.join(EV_INDEX)}")
        return self.column(EV_INDEX[key])

    def comfort(self, key: str) -> np.ndarray:
        """(N, M) values of one plant.comfort.COMFORT_KEYS entry."""
        if key not in comfort.COMFORT_KEYS:
            raise ConfigError(f"comfort value '{key}' must be one of {', '.join(comfort.COMFORT_KEYS)}")
        return self.column(EV_COMFORT + comfort.COMFORT_KEYS.index(key))


@dataclass(frozen=True, eq=False)  # identity equality: the default compared (and hashed) the arrays
class ExcitationBatch:
    """M excitations of one length and sub-step, stacked once into the (M, K, .) tables the kernel
    reads. A tuner evaluates thousands of gain sets on the same roads: stacking them for every
    call copied ~30 MB a run-second and was the serial part of each parallel call. `self[i]` is
    run i as an Excitation whose tables are views of these (writing to one writes to the batch).
    """

    road_m: np.ndarray  # (M, K, 4)
    road_rate_mps: np.ndarray  # (M, K, 4)
    torque_nm: np.ndarray  # (M, K, 2)
    dt_sub_s: float

    def __len__(self) -> int:
        return self.road_m.shape[0]

    def __getitem__(self, i: int) -> Excitation:
        return Excitation(self.dt_sub_s, self.road_m[i], self.road_rate_mps[i], self.torque_nm[i])

    @property
    def n_sub_steps(self) -> int:
        return self[0].n_sub_steps  # one rule for the table's length: Excitation's

    def runs(self) -> list[Excitation]:
        return [self[i] for i in range(len(self))]


def stack_excitations(excitations) -> ExcitationBatch:
    """The batch of a list of Excitations (copied once); an ExcitationBatch is returned as it is."""
    if isinstance(excitations, ExcitationBatch):
        return excitations
    excitations = list(excitations)
    if not excitations:
        raise ConfigError("need at least one excitation")
    if not all(isinstance(e, Excitation) for e in excitations):
        raise ConfigError("excitations must be plant.sim.Excitation objects or an ExcitationBatch")
    if len({e.road_m.shape for e in excitations}) != 1 or len({e.dt_sub_s for e in excitations}) != 1:
        raise ConfigError("all excitations of a batch must have the same length and sub-step")
    return ExcitationBatch(np.ascontiguousarray(np.stack([e.road_m for e in excitations])),
                           np.ascontiguousarray(np.stack([e.road_rate_mps for e in excitations])),
                           np.ascontiguousarray(np.stack([e.torque_nm for e in excitations])),
                           excitations[0].dt_sub_s)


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
    excitations: list[Excitation] | ExcitationBatch,
    controller: str,
    gains,
    *,
    config: ControllerConfig | None = None,
    can_quantization: bool = False,
    dt_s: float = SAMPLE_PERIOD_S,
    validate: bool = True,
    actuator: str = "hydraulic",
    inner_gains=None,
    law=None,
) -> BatchCosts:
    """Run every gain set on every excitation (closed loop, float controller) in parallel.

    `vehicle`: a VehicleParams, or a list with one per excitation (campaigns vary the car).
    `excitations`: a list of Excitations, or an ExcitationBatch (`stack_excitations`) when the same
    roads are evaluated many times (the tuner's RoadSet): a list is stacked at every call.
    `gains`: for the AFSMC / SMC laws GainSets or an (N, 4, 8) array (rows as GainSet.to_array());
    for skyhook / LQR an (N, P) array of law parameter vectors (or a list of them). With
    validate=False an array is not checked against the bounds (the tuner clips to them itself).
    Force family: `actuator` "hydraulic" (through the inner force loop) or "ideal", and
    `inner_gains` (4, N_INNER_GAINS) shared by all gain sets (None: the first GainSet's inner
    block, else the defaults). `law`: afsmc-eq's equivalent-control vectors (N, N_EQ) or one
    (N_EQ,) for every gain set (outer_laws.EQ_*); None: the GainSets' `equivalent` blocks.
    """
    from firmware_model.gains import default_inner_gains

    spec = registry.get(controller)
    if not spec.batchable:
        names = [n for n, s in registry.CONTROLLERS.items() if s.batchable]
        raise ConfigError(f"the batch evaluator runs {', '.join(names)}; got '{controller}'")
    if actuator not in registry.ACTUATORS:
        raise ConfigError(f"actuator '{actuator}' must be one of {', '.join(registry.ACTUATORS)}")
    force = spec.family == FAMILY_FORCE
    if actuator != "hydraulic" and not force:
        raise ConfigError(f"controller '{controller}' drives the valve itself; only the force family takes an ideal actuator")
    check_sample_period(dt_s)
    config = config or ControllerConfig()
    check_sample_period(config.h_s, "controller config h_s")
    modal = spec.gain_kind in ("skyhook", "lqr")
    if modal:
        laws = np.ascontiguousarray(np.atleast_2d(np.asarray(gains, dtype=np.float64)))
        g = np.zeros((laws.shape[0], 4, 8))
    else:
        gain_kind = spec.gain_kind or "passive"
        g = gains_batch(gain_kind, gains)
        if validate and gain_kind != "passive" and not isinstance(gains, (list, tuple, GainSet)):
            for row in g:
                GainSet.from_array(gain_kind, row)
        laws = np.zeros((g.shape[0], 0))
        if spec.law == "afsmc-eq":
            from firmware_model.outer_laws import N_EQ

            if law is None:  # from the gain sets' equivalent blocks
                sets = [gains] if isinstance(gains, GainSet) else list(gains) if isinstance(gains, (list, tuple)) else []
                if not sets or any(not isinstance(x, GainSet) or x.equivalent is None for x in sets):
                    raise ConfigError(f"controller '{controller}' needs gain sets with an 'equivalent' block, or `law`")
                law = np.stack([x.equivalent_array() for x in sets])
            lw = np.atleast_2d(np.asarray(law, dtype=np.float64))
            if lw.shape[1] != N_EQ or lw.shape[0] not in (1, g.shape[0]):
                raise ConfigError(f"law must have shape ({g.shape[0]}, {N_EQ}) or ({N_EQ},), got {np.shape(law)}")
            laws = np.ascontiguousarray(np.broadcast_to(lw, (g.shape[0], N_EQ)))
    if law is not None and spec.law != "afsmc-eq":
        raise ConfigError(f"controller '{controller}' takes no equivalent-control vector (law)")
    if inner_gains is None:
        first = gains if isinstance(gains, GainSet) else (gains[0] if isinstance(gains, (list, tuple)) and gains else None)
        if isinstance(first, GainSet) and first.inner is not None:
            inner_gains = first.inner_array()
        else:
            inner_gains = np.array([gi.to_tuple() for gi in default_inner_gains()])
    ctrl0 = fl.ForceLoopController(fl.KIND_ZERO_FD, config=config, inner_gains=inner_gains)
    k0 = ctrl0.kernel_args()  # the inner gains validated, icfg and the trim's GL weights
    ig, icfg, gl_trim = k0[10], k0[11], k0[12]
    batch = stack_excitations(excitations)
    road, rate, torque, dt_sub = batch.road_m, batch.road_rate_mps, batch.torque_nm, batch.dt_sub_s
    p = vehicle_table(vehicle, road.shape[0])
    vehicles = [vehicle] * road.shape[0] if isinstance(vehicle, VehicleParams) else list(vehicle)
    static = np.ascontiguousarray(np.stack([metrics.static_tyre_loads_n(v) for v in vehicles]))
    n_sub = substeps_per_sample(dt_s, dt_sub)
    n = batch.n_sub_steps // n_sub
    gl_w = np.ascontiguousarray(np.stack([ref.gl_weight_table(row, config.memory_len, config.h_s) for row in g]))
    mode = ACT_NONE if not spec.actuated else (ACT_FORCE if actuator == "ideal" else ACT_HYDRAULIC)
    out = np.zeros((g.shape[0], road.shape[0], N_EV))
    evaluate_kernel(p, static, road, rate, torque, n_sub, dt_sub, n, spec.family, spec.kind, mode, g,
                    config.to_array(), gl_w, laws, ig, icfg, gl_trim, can_quant(can_quantization),
                    comfort.accumulator_coefficients(1.0 / dt_s), out)
    # A run whose sub-step RK4 cannot integrate (plant.stability) chattered instead of diverging:
    # recorded as diverged, as the kernel records a run that went non-finite.
    for r in range(road.shape[0]):
        try:
            check_sub_step(p[r], dt_sub, mode)
        except StepUnstable:
            out[:, r, :] = np.inf
            out[:, r, EV_DIVERGED] = 1.0
    return BatchCosts(out)
