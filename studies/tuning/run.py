"""One ABC tuning run of the AFSMC or SMC gains on the suspension problem, with its baselines
and outputs (docs/tuning.md); `afsmc tune` (afsmc_cli.tune_cmd) parses and prints around it.

Outputs for `out = gains/tuned.json`:
  gains/tuned.json           the gain file (afsmc-gains/1, provenance: protocol, seed, cost, ...)
  gains/tuned.history.json   the ABC result (afsmc.abc-result/1: convergence history, final colony)
  gains/tuned.history.png    best cost vs evaluations
"""

from __future__ import annotations

import datetime as _dt
import time
from dataclasses import dataclass
from pathlib import Path

from afsmc_common import code_version


def output_paths(out: str | Path) -> dict[str, Path]:
    out = Path(out)
    stem = out.with_suffix("")
    return {
        "gains": out,
        "history": stem.with_name(stem.name + ".history.json"),
        "plot": stem.with_name(stem.name + ".history.png"),
        "checkpoint": stem.with_name(stem.name + ".checkpoint.json"),
    }


@dataclass
class TuneOutcome:
    controller: str
    protocol: object
    mode: str
    seed: int
    result: object  # AbcResult
    gains: object  # GainSet (with provenance)
    arms: dict  # label -> {"training": score_arm dict, "validation": ...}
    timing: dict


def baseline_arms(controller: str) -> list[tuple[str, str, object]]:
    """(label, controller, gains) of the comparison rows besides the tuned one."""
    from firmware_model.gains import default_gains, paper_table_iv

    arms = [("passive", "passive", None), ("Table IV (afsmc)", "afsmc", paper_table_iv())]
    if controller == "smc":
        arms.append(("smc_default (smc)", "smc", default_gains("smc")))
    return arms


def run_tuning(
    controller: str,
    protocol: str = "paper",
    *,
    seed: int = 0,
    mode: str = "per-corner",
    checkpoint=None,
    resume: bool = False,
    progress: bool = False,
    callback=None,
    command: str | None = None,
) -> TuneOutcome:
    from firmware_model.config import ControllerConfig
    from afsmc_common import ConfigError
    from plant.params import VehicleParams

    from .abc import abc_minimize
    from .problem import RoadSet, SuspensionProblem, get_protocol, score_arm

    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"seed must be an integer >= 0, got {seed!r}")
    proto = get_protocol(protocol)
    t_start = time.perf_counter()
    vehicle, config = VehicleParams(), ControllerConfig()
    train = RoadSet(proto.training, vehicle, config)
    problem = SuspensionProblem(controller, train, mode=mode, objective=proto.objective, vehicle=vehicle, config=config)
    t_setup = time.perf_counter() - t_start
    res = abc_minimize(
        problem, problem.lower, problem.upper, n_food=proto.n_food, cycles=proto.cycles, seed=seed,
        checkpoint=checkpoint, resume=resume, progress=progress, callback=callback,
    )
    t_opt = time.perf_counter() - t_start - t_setup
    valid = RoadSet(proto.validation, vehicle, config)
    tuned = problem.gain_set(res.x_best)
    arms = {}
    for label, ctrl, g in baseline_arms(controller) + [(f"tuned ({controller})", controller, tuned)]:
        arms[label] = {
            "training": score_arm(train, ctrl, g, proto.objective),
            "validation": score_arm(valid, ctrl, g, proto.objective),
        }
    t_total = time.perf_counter() - t_start
    timing = {
        "wall_s": t_total,
        "setup_s": t_setup,
        "optimise_s": t_opt,
        "report_s": t_total - t_setup - t_opt,
        "sim_s_in_optimise": problem.sim_s,
        "evaluations_this_process": problem.n_evals,
        "evaluations_per_s": problem.n_evals / t_opt if t_opt > 0 else float("nan"),
        "outside_sim_share_of_optimise": 1.0 - problem.sim_s / t_opt if t_opt > 0 else float("nan"),
    }
    t_arm = arms[f"tuned ({controller})"]
    prov = {
        "source": "afsmc tune (hil/tuning/cli.py): ABC on the suspension problem, docs/tuning.md",
        "command": command or f"afsmc tune --controller {controller} --protocol {protocol} --seed {seed} --mode {mode}",
        "protocol": protocol,
        "seed": seed,
        "mode": mode,
        "optimiser": f"studies.tuning.abc.abc_minimize(n_food={proto.n_food}, cycles={proto.cycles}, limit=SN x D)",
        "cost": float(res.f_best),
        "cost_validation": t_arm["validation"]["cost"],
        "evaluations": int(res.n_evals),
        "cycles": int(res.n_cycles),
        "roads": [r.label() for r in proto.training],
        "validation_roads": [r.label() for r in proto.validation],
        "objective": proto.describe()["objective"],
        "code_version": code_version(),
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "elapsed_s": round(t_total, 3),
        "resumed": bool(resume),
    }
    prov["timing"] = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in timing.items()}
    tuned = problem.gain_set(res.x_best, prov)
    if abs(t_arm["training"]["cost"] - res.f_best) > 1e-9 * max(1.0, abs(res.f_best)):
        raise RuntimeError(f"tuned gains rescore {t_arm['training']['cost']!r} != ABC best {res.f_best!r}")
    return TuneOutcome(controller, proto, mode, seed, res, tuned, arms, timing)


def check_outputs(out, force: bool = False) -> dict[str, Path]:
    """The output paths of a run to `out`, checked before the run: an existing result (gain file,
    history or plot) is refused unless `force`, and no path may be a folder."""
    from afsmc_common import ConfigError
    from afsmc_common.outputs import writable_file

    paths = output_paths(out)
    for key in ("gains", "history", "plot"):
        writable_file(paths[key], "--out" if key == "gains" else f"--out ({key})")
    existing = [str(paths[k]) for k in ("gains", "history", "plot") if paths[k].exists()]
    if existing and not force:
        raise ConfigError(f"--out: {', '.join(existing)} already exist; pass --force to replace "
                          "the earlier result (or choose another --out)")
    return paths


def write_outputs(outcome: TuneOutcome, out, force: bool = False) -> dict[str, Path]:
    """The gain file, history and plot, written as one step: each into a temporary sibling first,
    then all moved into place (os.replace), so an error or interrupt leaves the earlier result."""
    import os

    from firmware_model.gains import save_gains

    from .history import plot_history

    paths = check_outputs(out, force)
    tmps = {k: paths[k].with_name(f".{paths[k].stem}.tmp-{os.getpid()}{paths[k].suffix}") for k in ("gains", "history", "plot")}
    try:
        save_gains(outcome.gains, tmps["gains"])
        outcome.result.save(tmps["history"])
        plot_history(
            {f"ABC {outcome.controller} ({outcome.mode})": outcome.result.history}, tmps["plot"],
            title=f"afsmc tune: {outcome.controller}, protocol {outcome.protocol.name}, seed {outcome.seed}",
        )
        for k, tmp in tmps.items():
            os.replace(tmp, paths[k])
    finally:
        for tmp in tmps.values():
            tmp.unlink(missing_ok=True)
    return paths
