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
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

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

    @property
    def gains_tuner(self) -> str:
        return "CMA-ES" if self.result.config.get("optimiser") == "cma" else "ABC"


OPTIMISERS = ("abc", "cma")


def cma_minimize(f_batch, lower, upper, *, max_evals: int, seed: int = 0, sigma0: float = 0.3, popsize=None):
    """CMA-ES (the `cma` package) in the unit cube of [lower, upper], cut at exactly `max_evals`
    evaluations (rows beyond it in the last generation are not evaluated), IPOP restarts (double
    the population) when its own stop criteria fire. Returns an AbcResult-shaped record (history
    rows per generation) so the outputs and plots are the same as ABC's."""
    import cma

    from .abc import AbcHistory, AbcResult

    lower, upper = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
    dim, span = lower.size, upper - lower
    rng = np.random.default_rng(seed)
    hist, n, best_f, best_x, gen, restart = AbcHistory(), 0, np.inf, None, 0, 0
    t0 = time.perf_counter()
    while n < max_evals:
        opts = {"bounds": [[0.0] * dim, [1.0] * dim], "seed": 1 + seed + 100_003 * restart, "verbose": -9}
        if popsize is not None:
            opts["popsize"] = int(popsize)
        es = cma.CMAEvolutionStrategy(rng.random(dim) if restart else np.full(dim, 0.5), sigma0, opts)
        while not es.stop() and n < max_evals:
            U = np.array(es.ask())
            m = min(U.shape[0], max_evals - n)
            y = np.full(U.shape[0], np.inf)
            y[:m] = f_batch(lower + U[:m] * span)
            y = np.where(np.isfinite(y), y, 1e12)
            n += m
            i = int(np.argmin(y[:m]))
            if y[i] < best_f:
                best_f, best_x = float(y[i]), lower + U[i] * span
            hist.append(gen, best_f, float(np.mean(y[:m])), n)
            gen += 1
            if m < U.shape[0]:
                break
            es.tell(list(U), y.tolist())
        popsize, restart = 2 * es.popsize, restart + 1
    config = {"optimiser": "cma", "dim": dim, "lower": lower.tolist(), "upper": upper.tolist(), "seed": seed,
              "sigma0_unit": sigma0, "max_evals": max_evals, "restarts": restart - 1}  # fmt: skip
    return AbcResult(best_x, best_f, hist, n, gen, restart - 1, "max_evals", best_x[None], np.array([best_f]),
                     np.zeros(1, dtype=np.int64), config, time.perf_counter() - t0)  # fmt: skip


def baseline_arms(controller: str) -> list[tuple[str, str, object]]:
    """(label, controller, gains) of the comparison rows besides the tuned one."""
    from firmware_model.gains import default_gains, paper_table_iv

    from .problem import FORCE_CONTROLLERS

    if controller in FORCE_CONTROLLERS:  # the force family: passive and the shipped default file
        arms = [("passive", "passive", None), (f"default file ({controller})", controller, None)]
        if controller == "afsmc-eq":  # and the law without its equivalent control
            arms.append(("default file (afsmc-force)", "afsmc-force", None))
        return arms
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
    optimiser: str = "abc",
    max_evals: int | None = None,
    n_food: int | None = None,
    cycles: int | None = None,
    actuator: str = "hydraulic",
    modification_rate: float | None = None,
    gbest_c: float | None = None,
    margin: float | None = None,
) -> TuneOutcome:
    """One tuning run. `optimiser` "abc" (the protocol's SN and cycles, or `n_food` / `cycles` /
    `max_evals` when given) or "cma" (CMA-ES cut at `max_evals`, default the ABC protocol's
    budget 2 SN cycles + SN). `actuator` (force family): "hydraulic" (the inner loop) or "ideal".
    Validation and the reports use the protocol's objective without its training margin."""
    from firmware_model.config import ControllerConfig
    from afsmc_common import ConfigError
    from plant.params import VehicleParams

    from .abc import abc_minimize
    from .problem import FORCE_CONTROLLERS, RoadSet, SuspensionProblem, get_protocol, score_arm

    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"seed must be an integer >= 0, got {seed!r}")
    if optimiser not in OPTIMISERS:
        raise ConfigError(f"optimiser '{optimiser}' must be one of {', '.join(OPTIMISERS)}")
    proto = get_protocol(protocol)
    if margin is not None:  # the comfort objective's training margin, overridden
        from dataclasses import replace

        from .comfort_objective import ComfortObjective

        if not isinstance(proto.objective, ComfortObjective):
            raise ConfigError(f"margin applies to the comfort protocols only, not '{protocol}'")
        proto = replace(proto, objective=replace(proto.objective, margin=margin))
    sn = proto.n_food if n_food is None else n_food
    n_cycles = proto.cycles if cycles is None else cycles
    t_start = time.perf_counter()
    vehicle, config = VehicleParams(), ControllerConfig()
    train = RoadSet(proto.training, vehicle, config)
    problem = SuspensionProblem(controller, train, mode=mode, objective=proto.objective, vehicle=vehicle, config=config,
                                actuator=actuator)  # fmt: skip
    t_setup = time.perf_counter() - t_start
    if optimiser == "abc":
        res = abc_minimize(
            problem, problem.lower, problem.upper, n_food=sn, cycles=n_cycles, seed=seed, max_evals=max_evals,
            checkpoint=checkpoint, resume=resume, progress=progress, callback=callback,
            modification_rate=modification_rate, gbest_c=gbest_c,
        )
        opt_desc = (f"studies.tuning.abc.abc_minimize(n_food={sn}, cycles={n_cycles}, limit=SN x D, max_evals={max_evals}, "
                    f"modification_rate={modification_rate}, gbest_c={gbest_c})")
    else:
        budget = max_evals if max_evals is not None else sn * (2 * n_cycles + 1)
        res = cma_minimize(problem, problem.lower, problem.upper, max_evals=budget, seed=seed)
        opt_desc = f"studies.tuning.run.cma_minimize(max_evals={budget}, sigma0=0.3 of the box, IPOP)"
    t_opt = time.perf_counter() - t_start - t_setup
    valid = RoadSet(proto.validation, vehicle, config)
    tuned = problem.gain_set(res.x_best)
    arms = {}
    akw = {"actuator": actuator} if controller in FORCE_CONTROLLERS else {}
    for label, ctrl, g in baseline_arms(controller) + [(f"tuned ({controller})", controller, tuned)]:
        kw = akw if ctrl != "passive" else {}
        arms[label] = {
            "training": score_arm(train, ctrl, g, proto.objective, **kw),
            "validation": score_arm(valid, ctrl, g, proto.report_objective, **kw),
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
        "source": "afsmc tune (afsmc_cli/tune_cmd.py, studies/tuning/run.py): ABC on the suspension problem, docs/tuning.md",
        "command": command or f"afsmc tune --controller {controller} --protocol {protocol} --seed {seed} --mode {mode}",
        "protocol": protocol,
        "seed": seed,
        "mode": mode,
        "optimiser": opt_desc,
        "tuner": optimiser,
        "actuator": actuator if controller in FORCE_CONTROLLERS else "hydraulic (paper FOPID loop)",
        "parameters": (problem.params.decode(res.x_best) if controller in FORCE_CONTROLLERS else None),
        "carried": (problem.params.carried() if controller in FORCE_CONTROLLERS else None),
        "scores": {k: {"training": v["training"], "validation": v["validation"]} for k, v in arms.items()},
        "cost": float(res.f_best),
        "cost_validation": t_arm["validation"]["cost"],
        "evaluations": int(res.n_evals),
        "cycles": int(res.n_cycles),
        "roads": [r.label() for r in proto.training],
        "validation_roads": [r.label() for r in proto.validation],
        "objective": proto.describe()["objective"],
        "validation_objective": asdict(proto.report_objective),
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

    from .force_params import save_document
    from .history import plot_history

    paths = check_outputs(out, force)
    tmps = {k: paths[k].with_name(f".{paths[k].stem}.tmp-{os.getpid()}{paths[k].suffix}") for k in ("gains", "history", "plot")}
    try:
        save_document(outcome.gains, tmps["gains"])
        outcome.result.save(tmps["history"])
        plot_history(
            {f"{outcome.gains_tuner} {outcome.controller} ({outcome.mode})": outcome.result.history}, tmps["plot"],
            title=f"afsmc tune: {outcome.controller}, protocol {outcome.protocol.name}, seed {outcome.seed}",
        )
        for k, tmp in tmps.items():
            os.replace(tmp, paths[k])
    finally:
        for tmp in tmps.values():
            tmp.unlink(missing_ok=True)
    return paths
