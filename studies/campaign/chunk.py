"""One task of a campaign: evaluate samples first..stop-1 on every controller, as table rows.

A thin adapter over the batch evaluator: `closedloop.evaluate.evaluate_batch` takes one vehicle per
call, and every sample has its own vehicle, so each (sample, batch controller) is one call; the
controllers it does not know (afsmc-fixed, later baselines) run through the fused loop
`closedloop.loop.run_closed_loop` and their rows are computed from the trajectory with the same
definitions (tests/test_campaign.py checks both paths agree on the float AFSMC).

Which path a run takes (one rule per spec, so a row never depends on the chunking):
- CAN frame faults in the spec: every actuated controller through
  `closedloop.frame_faults.run_with_frame_faults` (a lockstep HIL session's semantics; the
  protocol is played out once per sample and set of frame streams, shared by its controllers:
  one for the sensor and command frames, one with the force family's actuator-sensor frames);
- else sensor noise or delay possible in the spec: `run_closed_loop` with the sample's noise
  (the batch evaluator has exact sensors only);
- else the batch evaluator where it runs the controller, the fused loop otherwise.
Passive has no actuator: it reads no sensor and commands nothing, so it always takes the batch
path (its run is the same with or without noise and faults).

Rows: one per (sample, controller): the sample index, every input, every metric, `diverged`,
the CAN protocol's counts (`can_*`: of the sample's protocol the row's controller ran, zero
without faults) and `ratio_<metric>` = metric / passive's metric on the same road and vehicle.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from afsmc_common import ConfigError
from closedloop import registry
from plant.params import VehicleParams

from .spec import (CampaignSpec, controller_lists, fault_texts, road_string, sample_inputs, sensor_options,
                   torque_string, vehicle_of)

#: Metric columns, in order (all float64; inf when the run diverged).
#: ISO 2631-1 ride comfort (plant.comfort.COMFORT_KEYS): Wk-weighted heave, We-weighted roll and
#: pitch with the standard's multiplying factors, m/s^2 (the tuning objective's terms).
ISO_METRICS = ("heave_wk_rms", "roll_w_rms", "pitch_w_rms")
METRICS = (
    "cost1", "cost2", "cost_tableV", "heave_acc_rms", "travel_max_m", "saturation_fraction",
    "pressure_ratio_max", "tyre_load_ratio_max", *ISO_METRICS,
)
#: Metrics divided by passive's (saturation is 0 for passive: no ratio).
RATIO_METRICS = ("cost1", "cost2", "cost_tableV", "heave_acc_rms", "travel_max_m", "tyre_load_ratio_max",
                 *ISO_METRICS)
#: The comfort ratios the report ranks controllers by: ISO 2631 first, then the paper's costs.
COMFORT_METRICS = (*ISO_METRICS, "cost1", "cost_tableV", "heave_acc_rms")
#: Counts of a sample's CAN protocol (closedloop.frame_faults), as the HIL nodes report them.
CAN_COUNTS = ("can_plant_misses", "can_ecu_stale_cycles", "can_plant_failsafe_samples", "can_plant_failsafe_entries",
              "can_ecu_failsafe_entries")


def _batch_columns():
    from closedloop import evaluate as ev

    return {
        "cost1": ev.EV_COST1, "cost2": ev.EV_COST2, "cost_tableV": ev.EV_TABLEV,
        "heave_acc_rms": ev.EV_HEAVE_RMS, "travel_max_m": ev.EV_TRAVEL_MAX,
        "saturation_fraction": ev.EV_SAT_FRAC, "pressure_ratio_max": ev.EV_PRESSURE_MAX,
        "tyre_load_ratio_max": ev.EV_TYRE_LOAD_MAX,
        **{k: ev.EV_INDEX[k] for k in ISO_METRICS},
    }


def excitation_of(spec: CampaignSpec, inputs: dict, vehicle: VehicleParams):
    from plant.sim import make_excitation

    return make_excitation(
        road_string(inputs), torque_string(inputs), duration_s=spec.duration_s,
        speed_mps=inputs["road.speed_mps"], seed=inputs["road_seed"], vehicle=vehicle,
    )


def batch_metrics(vehicle, exc, controller, gains, can_quantization) -> dict:
    from closedloop.evaluate import evaluate_batch

    if gains is None:
        g = np.zeros((1, 4, 8))  # passive ignores its gain row
    elif hasattr(gains, "to_array"):
        g = [gains]  # a GainSet (its inner force-loop block, if any, goes with it)
    else:
        g = np.asarray(gains)[None]  # a law parameter vector (skyhook, LQR)
    row = evaluate_batch(
        vehicle, [exc], controller, g, can_quantization=can_quantization, validate=False,
    ).table[0, 0]
    cols = _batch_columns()
    from closedloop.evaluate import EV_DIVERGED

    out = {m: float(row[c]) for m, c in cols.items()}
    out["diverged"] = bool(row[EV_DIVERGED] > 0.5)
    return out


def loop_metrics(result, vehicle: VehicleParams, config=None) -> dict:
    """The batch evaluator's metrics computed from a LoopResult trajectory (same definitions)."""
    from firmware_model import reference as ref
    from firmware_model.config import ControllerConfig
    from firmware_model.force_loop import InnerLoopConfig
    from plant import limits, metrics
    from plant.model import X_PL, X_W, X_WD

    from plant.comfort import comfort_metrics

    config = config or ControllerConfig()
    c = metrics.costs(result.Z, result.Z_dd, result.W)
    iso = comfort_metrics(result, vehicle)
    W = result.x[:, X_W : X_W + 4]
    W_dot = result.x[:, X_WD : X_WD + 4]
    # as the evaluator: the load the plant applies (a lifted tyre has lost its static load, no more)
    dyn = limits.applied_dynamic_tyre_loads_n(W, W_dot, result.road_m, result.road_rate_mps, vehicle)
    u_max = config.to_array()[ref.C_UMAX]
    name = result.controller.split(" (")[0]
    if name in registry.CONTROLLERS and registry.get(name).inner_loop:
        # the force loop's saturation, as the batch evaluator counts it: the command at its limit
        sat = float(np.count_nonzero(np.abs(result.u) >= InnerLoopConfig().u_max_v) / result.u.size)
    else:
        sat = float(np.count_nonzero(np.abs(result.diag[:, :, ref.D_U_UNSAT]) > u_max) / result.diag[:, :, 0].size)
    return {
        "cost1": float(c["cost1"]),
        "cost2": float(c["cost2"]),
        "cost_tableV": float(c["cost_tableV"]),
        "heave_acc_rms": float(np.sqrt(np.sum(result.Zc_dd * result.Zc_dd) / result.Zc_dd.shape[0])),
        "travel_max_m": float(np.max(np.abs(result.Z - result.W))),
        "saturation_fraction": sat,
        "pressure_ratio_max": float(np.max(np.abs(result.x[:, X_PL : X_PL + 4])) / vehicle.supply_pressure_pa),
        "tyre_load_ratio_max": float(np.max(np.abs(dyn) / metrics.static_tyre_loads_n(vehicle))),
        **{k: float(iso[k]) for k in ISO_METRICS},
        "diverged": False,
    }


def _loop_row(vehicle, exc, controller, gains, can_quantization, noise=None, delay=False, noise_seed=0,
              protocol=None) -> dict:
    from closedloop.loop import run_closed_loop
    from plant.sim import SimulationDiverged

    try:
        if protocol is not None:
            from closedloop.frame_faults import run_with_frame_faults

            res = run_with_frame_faults(vehicle, exc, controller, protocol, gains=gains, sensor_noise=noise,
                                        sensor_delay=delay, noise_seed=noise_seed)
        else:
            res = run_closed_loop(vehicle, exc, controller, gains=gains, can_quantization=can_quantization,
                                  sensor_noise=noise, sensor_delay=delay, noise_seed=noise_seed)
    except SimulationDiverged:
        out = {m: float("inf") for m in METRICS}
        out["diverged"] = True
        return out
    return loop_metrics(res, vehicle)


def protocol_of(spec: CampaignSpec, inputs: dict, n_samples: int, act_stream: bool = False):
    """The sample's CAN protocol (closedloop.frame_faults.lockstep_protocol), None without faults.
    act_stream: for a controller that reads the actuator-sensor frame too (the force family)."""
    if not spec.frame_faults:
        return None
    from closedloop.frame_faults import lockstep_protocol

    return lockstep_protocol(n_samples, fault_texts(spec, inputs), inputs["fault_seed"], act_stream=act_stream)


def can_counts(protocol) -> dict:
    if protocol is None:
        return {k: 0 for k in CAN_COUNTS}
    r = protocol.report
    return {"can_plant_misses": r["plant"]["misses"], "can_ecu_stale_cycles": r["ecu"]["stale_cycles"],
            "can_plant_failsafe_samples": r["plant"]["failsafe"]["failsafe_cycles"],
            "can_plant_failsafe_entries": r["plant"]["failsafe"]["entries"],
            "can_ecu_failsafe_entries": r["ecu"]["failsafe"]["entries"]}


def evaluate_chunk(spec: CampaignSpec, first: int, stop: int) -> pa.Table:
    """Rows of samples first..stop-1 (every controller of the spec; passive first)."""
    if not (0 <= first < stop):
        raise ConfigError(f"chunk [{first}, {stop}) is empty or negative")
    from afsmc_common import SAMPLE_PERIOD_S
    from plant.sim import substeps_per_sample

    batch, _ = controller_lists(spec)
    plain = not (spec.frame_faults or spec.noisy_sensors)
    rows = []
    for inputs in sample_inputs(spec, first, stop):
        vehicle = vehicle_of(inputs)
        exc = excitation_of(spec, inputs, vehicle)
        n_samples = exc.n_sub_steps // substeps_per_sample(SAMPLE_PERIOD_S, exc.dt_sub_s)
        # one protocol per set of streams (the force family's ECU reads the actuator-sensor frames
        # too: more frames to lose), played out once per sample and shared by its controllers
        protocols = {}
        noise, delay = sensor_options(inputs)
        per = {}
        counts = {}
        for ctrl in spec.controllers:
            act = registry.get(ctrl).reads_actuator_sensors
            if act not in protocols:
                protocols[act] = protocol_of(spec, inputs, n_samples, act)
            counts[ctrl] = can_counts(protocols[act])
            g = spec.gains.get(ctrl)
            if ctrl == "passive" or (plain and ctrl in batch):
                per[ctrl] = batch_metrics(vehicle, exc, ctrl, g, spec.can_quantization)
            else:
                per[ctrl] = _loop_row(vehicle, exc, ctrl, g, spec.can_quantization, noise, delay,
                                      inputs["noise_seed"], protocols[act])
        base = per["passive"]
        for ctrl in spec.controllers:
            m = per[ctrl]
            row = dict(inputs)
            row["road"] = road_string(inputs)
            row["can.faults"] = " ".join(fault_texts(spec, inputs))
            row["controller"] = ctrl
            row.update(m)
            row.update(counts[ctrl])
            for k in RATIO_METRICS:
                ok = not (m["diverged"] or base["diverged"]) and base[k] > 0.0
                row[f"ratio_{k}"] = m[k] / base[k] if ok else float("nan")
            rows.append(row)
    return rows_to_table(spec, rows)


def schema(spec: CampaignSpec) -> pa.Schema:
    cols = [pa.field("sample", pa.int64()), pa.field("controller", pa.string()), pa.field("road_seed", pa.int64()),
            pa.field("noise_seed", pa.int64()), pa.field("fault_seed", pa.int64())]
    for d in spec.inputs:
        text = d.name in ("road.kind", "road.iso_class", "torque.kind")
        cols.append(pa.field(d.name, pa.string() if text else pa.float64()))
    cols.append(pa.field("road", pa.string()))
    cols.append(pa.field("can.faults", pa.string()))
    cols += [pa.field(m, pa.float64()) for m in METRICS]
    cols.append(pa.field("diverged", pa.bool_()))
    cols += [pa.field(k, pa.int64()) for k in CAN_COUNTS]
    cols += [pa.field(f"ratio_{m}", pa.float64()) for m in RATIO_METRICS]
    return pa.schema(cols)


def rows_to_table(spec: CampaignSpec, rows: list[dict]) -> pa.Table:
    sch = schema(spec)
    return pa.Table.from_pydict({f.name: [r[f.name] for r in rows] for f in sch}, schema=sch)


def warm_up(spec: CampaignSpec) -> None:
    """Load (or compile) every kernel the spec's controllers use, on a 20 ms run."""
    import dataclasses

    short = dataclasses.replace(spec, duration_s=0.02)
    evaluate_chunk(short, 0, 1)
