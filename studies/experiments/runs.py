"""Running the paper experiments: Table V through the batch evaluator, the scenarios through the
fused loop, the seed sweep; `run_paper` then writes the figures, the report and results.json."""

from __future__ import annotations

import datetime
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from firmware_model import reference as ref
from firmware_model.config import ControllerConfig
from plant import metrics
from plant.params import ConfigError, VehicleParams
from plant.sim import SimulationDiverged, make_excitation
from afsmc_common.version import code_version, describe

from .scenarios import COMFORT_REDESIGN, Arm, PaperConfig, ProgressFn, SCENARIOS, TABLE_V_ROAD



@dataclass
class Run:
    """One closed-loop run of a scenario (result kept for the figures; None if it diverged)."""

    label: str
    metrics: dict[str, float] | None
    saturation_fraction: float
    diverged: str | None
    result: object | None = None


@dataclass
class Cell:
    """One Table V cell: evaluator costs + the same run's ride metrics."""

    cost: float  # Table V cost from the batch evaluator, m^2 (sum over samples)
    travel_max_m: float
    saturation_fraction: float
    pressure_ratio_max: float
    diverged: bool
    wk_rms: float  # heave acceleration, ISO 2631 Wk, m/s^2 (NaN if the full run diverged)
    cost_check: float  # cost_tableV from ride_metrics on run_closed_loop (cross-check)
    travel_check: float


@dataclass
class PaperResults:
    config: PaperConfig
    date: str
    scenarios: dict[str, list[Run]]
    table_v: dict[str, dict[float, Cell]]
    files: list[Path]
    report: Path | None = None
    code: str = ""
    # label -> (seeds, amplitudes) Table V costs; row 0 is cfg.seed (the main table).
    seed_costs: dict[str, np.ndarray] = field(default_factory=dict)
    # Comfort next to Table V: label -> {amplitude: ride + ISO 2631-1 metrics, or None if diverged}
    comfort: dict[str, dict[float, dict | None]] = field(default_factory=dict)
    # label -> (registry name, actuator, gains source) of the comfort table's rows
    comfort_arms: dict[str, tuple[str, str, str]] = field(default_factory=dict)


def count_steps(cfg: PaperConfig) -> int:
    """Progress steps `run_paper` reports: runs, batch calls, figures, report."""
    n_arm = len(cfg.arms)
    return (len(SCENARIOS) * n_arm + n_arm * (1 + len(cfg.amplitudes_m)) + cfg.extra_seeds
            + n_arm + len(COMFORT_REDESIGN) + 2 * len(SCENARIOS) + 2 + 1)


def _saturation(res, u_max: float) -> float:
    return float(np.mean(np.abs(res.diag[:, :, ref.D_U_UNSAT]) > u_max))


def _run(vehicle, exc, arm: Arm, u_max: float, keep: bool) -> Run:
    from closedloop.loop import run_closed_loop

    try:
        res = run_closed_loop(vehicle, exc, arm.controller, gains=arm.gains)
    except SimulationDiverged as e:
        return Run(arm.label, None, math.nan, str(e))
    return Run(arm.label, metrics.ride_metrics(res, vehicle), _saturation(res, u_max), None, res if keep else None)


def _table_v(cfg, vehicle, u_max, step) -> dict[str, dict[float, Cell]]:
    from closedloop.evaluate import evaluate_batch

    excs = [
        make_excitation(TABLE_V_ROAD.format(a=a), None, duration_s=cfg.duration_s, speed_mps=cfg.speed_mps,
                        seed=cfg.seed, vehicle=vehicle)
        for a in cfg.amplitudes_m
    ]
    out: dict[str, dict[float, Cell]] = {}
    for arm in cfg.arms:
        # Passive ignores its gains; the evaluator still wants a (1, 4, 8) array.
        gains = [arm.gains] if arm.gains is not None else np.zeros((1, 4, 8))
        b = evaluate_batch(vehicle, excs, arm.controller, gains)
        step(f"Table V batch: {arm.label}")
        row = {}
        for i, (a, exc) in enumerate(zip(cfg.amplitudes_m, excs)):
            r = _run(vehicle, exc, arm, u_max, keep=False)
            m = r.metrics or {}
            row[a] = Cell(
                cost=float(b.cost_tableV[0, i]),
                travel_max_m=float(b.travel_max_m[0, i]),
                saturation_fraction=float(b.saturation_fraction[0, i]),
                pressure_ratio_max=float(b.pressure_ratio_max[0, i]),
                diverged=bool(b.diverged[0, i]) or r.diverged is not None,
                wk_rms=m.get("heave_acc_wk_rms", math.nan),
                cost_check=m.get("cost_tableV", math.nan),
                travel_check=m.get("susp_travel_max", math.nan),
            )
            step(f"Table V A={a:g} m: {arm.label}")
        out[arm.label] = row
    return out


def _seed_sweep(cfg, vehicle, table_v, step) -> dict[str, np.ndarray]:
    from closedloop.evaluate import evaluate_batch

    out = {arm.label: [[table_v[arm.label][a].cost for a in cfg.amplitudes_m]] for arm in cfg.arms}
    for seed in range(cfg.seed + 1, cfg.seed + 1 + cfg.extra_seeds):
        # One seed at a time: a 10 s excitation table is ~16 MB.
        excs = [make_excitation(TABLE_V_ROAD.format(a=a), None, duration_s=cfg.duration_s,
                                speed_mps=cfg.speed_mps, seed=seed, vehicle=vehicle) for a in cfg.amplitudes_m]
        for arm in cfg.arms:
            gains = [arm.gains] if arm.gains is not None else np.zeros((1, 4, 8))
            out[arm.label].append(list(evaluate_batch(vehicle, excs, arm.controller, gains).cost_tableV[0]))
        step(f"Table V seed {seed}")
    return {k: np.array(v) for k, v in out.items()}


def comfort_arms(cfg: PaperConfig) -> dict[str, tuple[str, str, object, str]]:
    """label -> (registry name, actuator, gains, source) of the comfort table: the paper's arms
    with their gains, then the redesign with its default gain files."""
    from closedloop.registry import CONTROLLERS
    from firmware_model.gains import DEFAULT_FILES

    out = {a.label: (a.controller, "hydraulic", a.gains, a.source) for a in cfg.arms}
    for label, name, actuator in COMFORT_REDESIGN:
        spec = CONTROLLERS[name]
        out[label] = (name, actuator, None, f"gains/{spec.default_gains or DEFAULT_FILES[spec.gain_kind]} (default)")
    return out


def _comfort_sweep(cfg, vehicle, step) -> tuple[dict, dict]:
    """Every comfort arm on every Table V road (seed cfg.seed): ride metrics (the paper's costs)
    and the ISO 2631-1 comfort metrics of one fused run each."""
    from closedloop.loop import run_closed_loop
    from plant.comfort import comfort_metrics

    arms = comfort_arms(cfg)
    out: dict[str, dict[float, dict | None]] = {label: {} for label in arms}
    for i, a in enumerate(cfg.amplitudes_m):
        exc = make_excitation(TABLE_V_ROAD.format(a=a), None, duration_s=cfg.duration_s, speed_mps=cfg.speed_mps,
                              seed=cfg.seed, vehicle=vehicle)
        for label, (name, actuator, gains, _) in arms.items():
            try:
                res = run_closed_loop(vehicle, exc, name, gains=gains, actuator=actuator)
                out[label][a] = {**metrics.ride_metrics(res, vehicle), **comfort_metrics(res, vehicle)}
            except SimulationDiverged:
                out[label][a] = None
    for label in arms:
        step(f"comfort: {label}")
    return out, {label: (n, act, src) for label, (n, act, _, src) in arms.items()}


def simulate_paper(cfg: PaperConfig, step: ProgressFn) -> PaperResults:
    """Every run of the experiments (no files but the output folder); `step(description)` is
    called after each run."""
    try:
        cfg.out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"--out '{cfg.out_dir}' cannot be created: {e.strerror}") from None
    vehicle = VehicleParams()
    u_max = ControllerConfig().u_max_v
    date = datetime.date.today().isoformat()
    scenarios: dict[str, list[Run]] = {}
    for sc in SCENARIOS:
        exc = make_excitation(cfg.road, sc.torque, duration_s=cfg.duration_s, speed_mps=cfg.speed_mps,
                              seed=cfg.seed, vehicle=vehicle)
        runs = []
        for arm in cfg.arms:
            runs.append(_run(vehicle, exc, arm, u_max, keep=True))
            step(f"{sc.name}: {arm.label}")
        scenarios[sc.name] = runs
    table_v = _table_v(cfg, vehicle, u_max, step)
    seed_costs = _seed_sweep(cfg, vehicle, table_v, step)
    comfort, arms = _comfort_sweep(cfg, vehicle, step)
    return PaperResults(cfg, date, scenarios, table_v, [], code=describe(code_version()), seed_costs=seed_costs,
                        comfort=comfort, comfort_arms=arms)
