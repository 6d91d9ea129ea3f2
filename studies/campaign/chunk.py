"""One task of a campaign: evaluate samples first..stop-1 on every controller, as table rows.

A thin adapter over the batch evaluator: `closedloop.evaluate.evaluate_batch` takes one vehicle per
call, and every sample has its own vehicle, so each (sample, batch controller) is one call; the
controllers it does not know (afsmc-fixed, later baselines) run through the fused loop
`closedloop.loop.run_closed_loop` and their rows are computed from the trajectory with the same
definitions (tests/test_campaign.py checks both paths agree on the float AFSMC).

Rows: one per (sample, controller): the sample index, every input, every metric, `diverged`,
and `ratio_<metric>` = metric / passive's metric on the same road and vehicle.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from afsmc_common import ConfigError
from plant.params import VehicleParams

from .spec import CampaignSpec, controller_lists, road_string, sample_inputs, torque_string, vehicle_of

#: Metric columns, in order (all float64; inf when the run diverged).
METRICS = (
    "cost1", "cost2", "cost_tableV", "heave_acc_rms", "travel_max_m", "saturation_fraction",
    "pressure_ratio_max", "tyre_load_ratio_max",
)
#: Metrics divided by passive's (saturation is 0 for passive: no ratio).
RATIO_METRICS = ("cost1", "cost2", "cost_tableV", "heave_acc_rms", "travel_max_m", "tyre_load_ratio_max")
#: The comfort ratios the report ranks controllers by.
COMFORT_METRICS = ("cost1", "cost_tableV", "heave_acc_rms")


def _batch_columns():
    from closedloop import evaluate as ev

    return {
        "cost1": ev.EV_COST1, "cost2": ev.EV_COST2, "cost_tableV": ev.EV_TABLEV,
        "heave_acc_rms": ev.EV_HEAVE_RMS, "travel_max_m": ev.EV_TRAVEL_MAX,
        "saturation_fraction": ev.EV_SAT_FRAC, "pressure_ratio_max": ev.EV_PRESSURE_MAX,
        "tyre_load_ratio_max": ev.EV_TYRE_LOAD_MAX,
    }


def excitation_of(spec: CampaignSpec, inputs: dict, vehicle: VehicleParams):
    from plant.sim import make_excitation

    return make_excitation(
        road_string(inputs), torque_string(inputs), duration_s=spec.duration_s,
        speed_mps=inputs["road.speed_mps"], seed=inputs["road_seed"], vehicle=vehicle,
    )


def _batch_metrics(vehicle, exc, controller, gains, can_quantization) -> dict:
    from closedloop.evaluate import evaluate_batch

    g = gains if gains is not None else np.zeros((1, 4, 8))  # passive ignores its gain row
    row = evaluate_batch(
        vehicle, [exc], controller, g[None] if g.ndim == 2 else g,
        can_quantization=can_quantization, validate=False,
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
    from plant import limits, metrics
    from plant.model import X_PL, X_W, X_WD

    config = config or ControllerConfig()
    c = metrics.costs(result.Z, result.Z_dd, result.W)
    W = result.x[:, X_W : X_W + 4]
    W_dot = result.x[:, X_WD : X_WD + 4]
    # as the evaluator: the load the plant applies (a lifted tyre has lost its static load, no more)
    dyn = limits.applied_dynamic_tyre_loads_n(W, W_dot, result.road_m, result.road_rate_mps, vehicle)
    u_max = config.to_array()[ref.C_UMAX]
    return {
        "cost1": float(c["cost1"]),
        "cost2": float(c["cost2"]),
        "cost_tableV": float(c["cost_tableV"]),
        "heave_acc_rms": float(np.sqrt(np.sum(result.Zc_dd * result.Zc_dd) / result.Zc_dd.shape[0])),
        "travel_max_m": float(np.max(np.abs(result.Z - result.W))),
        "saturation_fraction": float(np.count_nonzero(np.abs(result.diag[:, :, ref.D_U_UNSAT]) > u_max) / result.diag[:, :, 0].size),
        "pressure_ratio_max": float(np.max(np.abs(result.x[:, X_PL : X_PL + 4])) / vehicle.supply_pressure_pa),
        "tyre_load_ratio_max": float(np.max(np.abs(dyn) / metrics.static_tyre_loads_n(vehicle))),
        "diverged": False,
    }


def _loop_row(vehicle, exc, controller, gains, can_quantization) -> dict:
    from firmware_model.gains import GainSet
    from closedloop.loop import run_closed_loop
    from plant.sim import SimulationDiverged

    from .controllers import gain_family

    family = gain_family(controller)
    gs = GainSet.from_array(family, gains) if family is not None else None
    try:
        res = run_closed_loop(vehicle, exc, controller, gains=gs, can_quantization=can_quantization)
    except SimulationDiverged:
        out = {m: float("inf") for m in METRICS}
        out["diverged"] = True
        return out
    return loop_metrics(res, vehicle)


def evaluate_chunk(spec: CampaignSpec, first: int, stop: int) -> pa.Table:
    """Rows of samples first..stop-1 (every controller of the spec; passive first)."""
    if not (0 <= first < stop):
        raise ConfigError(f"chunk [{first}, {stop}) is empty or negative")
    batch, looped = controller_lists(spec)
    rows = []
    for inputs in sample_inputs(spec, first, stop):
        vehicle = vehicle_of(inputs)
        exc = excitation_of(spec, inputs, vehicle)
        per = {}
        for ctrl in spec.controllers:
            fn = _batch_metrics if ctrl in batch else _loop_row
            per[ctrl] = fn(vehicle, exc, ctrl, spec.gains.get(ctrl), spec.can_quantization)
        base = per["passive"]
        for ctrl in spec.controllers:
            m = per[ctrl]
            row = dict(inputs)
            row["road"] = road_string(inputs)
            row["controller"] = ctrl
            row.update(m)
            for k in RATIO_METRICS:
                ok = not (m["diverged"] or base["diverged"]) and base[k] > 0.0
                row[f"ratio_{k}"] = m[k] / base[k] if ok else float("nan")
            rows.append(row)
    return rows_to_table(spec, rows)


def schema(spec: CampaignSpec) -> pa.Schema:
    cols = [pa.field("sample", pa.int64()), pa.field("controller", pa.string()), pa.field("road_seed", pa.int64())]
    for d in spec.inputs:
        text = d.name in ("road.kind", "road.iso_class", "torque.kind")
        cols.append(pa.field(d.name, pa.string() if text else pa.float64()))
    cols.append(pa.field("road", pa.string()))
    cols += [pa.field(m, pa.float64()) for m in METRICS]
    cols.append(pa.field("diverged", pa.bool_()))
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
