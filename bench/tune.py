"""Benchmark of the suspension tuning (docs/tuning.md, "The suspension problem"). Prints JSON.

  python -m bench.tune protocol [--controller afsmc]       wall time of the paper protocol,
                                                            evaluations/s, share outside the sims
  python -m bench.tune compare [--budget 550 --seeds 0 1 2] ABC vs CMA-ES vs SciPy DE at equal
                                                            evaluation budgets, validation costs
  python -m bench.tune protocol --from-gains gains/tuned_afsmc.json   timing recorded by `afsmc tune`
  python -m bench.tune comfort [--controller afsmc-force --n 10]   evaluations/s of the comfort
                                                            protocol (issue 12): n candidates on
                                                            its training roads, both actuators

All optimisers work in the unit cube (x = lower + u (upper - lower)), so CMA-ES's single sigma0
= 0.3 means the same on every gain; each one is cut at exactly `budget` evaluations (the rows
beyond it in the last batch are ignored), and the best point it saw is scored on the validation
roads it never saw.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

OUT_JSON = Path(__file__).with_name("tune.json")


class BudgetExhausted(Exception):
    pass


class XBudget:
    """Counts rows; keeps the best (f, x) among the first `budget` rows."""

    def __init__(self, f, budget: int):
        self.f, self.budget = f, int(budget)
        self.n, self.best, self.x_best = 0, math.inf, None
        self.trace: list[tuple[int, float]] = []

    def __call__(self, U):
        if self.n >= self.budget:
            raise BudgetExhausted
        U = np.atleast_2d(np.asarray(U, dtype=np.float64))
        m = min(U.shape[0], self.budget - self.n)
        y = np.full(U.shape[0], np.inf)
        y[:m] = self.f(U[:m])
        i = int(np.argmin(y[:m]))
        if y[i] < self.best:
            self.best, self.x_best = float(y[i]), U[i].copy()
        self.n += m
        self.trace.append((self.n, self.best))
        if m < U.shape[0]:
            raise BudgetExhausted
        return y


def run_abc(f, dim, budget, seed):
    from studies.tuning import abc_minimize

    b = XBudget(f, budget)
    try:
        abc_minimize(b, np.zeros(dim), np.ones(dim), n_food=50, cycles=None, max_evals=budget, seed=seed, progress=False)
    except BudgetExhausted:
        pass
    return b


def run_cma(f, dim, budget, seed):
    import cma

    b = XBudget(f, budget)
    rng = np.random.default_rng(seed)
    popsize, restart = None, 0
    try:
        while True:  # IPOP restarts when its own stop criteria fire
            opts = {"bounds": [[0.0] * dim, [1.0] * dim], "seed": 1 + seed + 100_003 * restart, "verbose": -9}
            if popsize is not None:
                opts["popsize"] = popsize
            es = cma.CMAEvolutionStrategy(rng.random(dim), 0.3, opts)
            while not es.stop():
                X = es.ask()
                es.tell(X, b(np.array(X)).tolist())
            popsize, restart = 2 * es.popsize, restart + 1
    except BudgetExhausted:
        pass
    return b


def run_de(f, dim, budget, seed, popsize=2):
    from scipy.optimize import differential_evolution

    b = XBudget(f, budget)
    try:
        differential_evolution(
            lambda UT: b(UT.T), [(0.0, 1.0)] * dim, maxiter=math.ceil(budget / (popsize * dim)) + 1,
            popsize=popsize, seed=seed, tol=0.0, atol=0.0, polish=False, vectorized=True, updating="deferred",
        )
    except BudgetExhausted:
        pass
    return b


RUNNERS = {"ABC": run_abc, "CMA-ES": run_cma, "DE": run_de}


def _problem(controller: str, mode: str):
    from firmware_model.config import ControllerConfig
    from studies.tuning.problem import RoadSet, SuspensionProblem, get_protocol
    from plant.params import VehicleParams

    proto = get_protocol("paper")
    v, c = VehicleParams(), ControllerConfig()
    prob = SuspensionProblem(controller, RoadSet(proto.training, v, c), mode=mode, objective=proto.objective, vehicle=v, config=c)
    return proto, prob, RoadSet(proto.validation, v, c)


def compare(controller: str, mode: str, budget: int, seeds) -> dict:
    from studies.tuning.problem import score_arm

    proto, prob, valid = _problem(controller, mode)
    span = prob.upper - prob.lower

    def f_unit(U):
        return prob(prob.lower + U * span)

    rows = {}
    for name, run in RUNNERS.items():
        cells = []
        for seed in seeds:
            t0 = time.perf_counter()
            b = run(f_unit, prob.dim, budget, seed)
            g = prob.gain_set(prob.lower + b.x_best * span)
            v = score_arm(valid, controller, g, proto.objective)
            cells.append({"seed": seed, "evals": b.n, "train": b.best, "valid": v["cost"], "wall_s": time.perf_counter() - t0})
            print(f"{name} seed {seed}: train {b.best:.4f} valid {v['cost']:.4f}", file=sys.stderr)
        tr = np.array([c["train"] for c in cells])
        va = np.array([c["valid"] for c in cells])
        rows[name] = {"runs": cells, "train_best": float(tr.min()), "train_median": float(np.median(tr)),
                      "valid_best": float(va.min()), "valid_median": float(np.median(va))}
    return {"controller": controller, "mode": mode, "budget": budget, "seeds": list(seeds), "results": rows,
            "de_popsize": 2 * prob.dim, "cma_sigma0_unit": 0.3}


def protocol(controller: str, mode: str, seed: int) -> dict:
    import closedloop.evaluate as ev
    from studies.tuning.run import run_tuning

    kernel = {"s": 0.0, "calls": 0}
    inner = ev.evaluate_kernel

    def timed(*a):
        t0 = time.perf_counter()
        inner(*a)
        kernel["s"] += time.perf_counter() - t0
        kernel["calls"] += 1

    ev.evaluate_kernel = timed
    try:
        out = run_tuning(controller, "paper", seed=seed, mode=mode)
    finally:
        ev.evaluate_kernel = inner
    t = dict(out.timing)
    t["kernel_s_total"] = kernel["s"]
    t["outside_kernel_share_of_wall"] = 1.0 - kernel["s"] / t["wall_s"]
    t["cost"] = out.result.f_best
    t["evaluations"] = out.result.n_evals
    return {"controller": controller, "mode": mode, "seed": seed, "timing": t}


def comfort(controller: str, n: int, seed: int) -> dict:
    """Evaluations/s of the comfort protocol's objective (one SuspensionProblem call of n random
    candidates on the training roads), through the hydraulic inner loop and the ideal actuator."""
    from firmware_model.config import ControllerConfig
    from plant.params import VehicleParams
    from studies.tuning.problem import RoadSet, SuspensionProblem, get_protocol

    proto = get_protocol("comfort")
    v, c = VehicleParams(), ControllerConfig()
    t0 = time.perf_counter()
    roads = RoadSet(proto.training, v, c)
    setup = time.perf_counter() - t0
    run_s = sum(r.duration_s for r in proto.training)
    out = {"controller": controller, "n": n, "roads": len(proto.training), "run_s_per_evaluation": run_s,
           "setup_s": setup}
    rng = np.random.default_rng(seed)
    for act in ("hydraulic", "ideal"):
        prob = SuspensionProblem(controller, roads, objective=proto.objective, vehicle=v, config=c, actuator=act)
        X = prob.lower + rng.random((n, prob.dim)) * (prob.upper - prob.lower)
        prob(X[:1])  # compile / warm
        t0 = time.perf_counter()
        prob(X)
        dt = time.perf_counter() - t0
        out[act] = {"wall_s": dt, "evaluations_per_s": n / dt, "run_s_per_s": n * run_s / dt}
    return out


def from_gains(path: str) -> dict:
    from firmware_model.gains import load_gains

    prov = load_gains(path).provenance
    return {"file": path, "controller": load_gains(path).controller, "timing": prov.get("timing"),
            "evaluations": prov.get("evaluations"), "elapsed_s": prov.get("elapsed_s")}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m bench.tune", description=__doc__.splitlines()[0])
    ap.add_argument("section", choices=("protocol", "compare", "comfort"))
    ap.add_argument("--controller", choices=("afsmc", "smc", "afsmc-force", "skyhook", "lqr"), default=None,
                    help="default afsmc (comfort: afsmc-force)")
    ap.add_argument("--n", type=int, default=10, help="comfort: candidates per timed call")
    ap.add_argument("--mode", choices=("per-corner", "shared"), default="per-corner")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--budget", type=int, default=550, help="evaluations per optimiser run (compare)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--from-gains", nargs="+", default=None, help="protocol: read the timing `afsmc tune` recorded")
    ap.add_argument("--json", default=None, help=f"also write the JSON here (e.g. {OUT_JSON.name})")
    a = ap.parse_args(argv)
    if a.section == "comfort":
        a.controller = a.controller or "afsmc-force"
    a.controller = a.controller or "afsmc"
    if a.section == "comfort":
        res = {"comfort": comfort(a.controller, a.n, a.seed)}
    elif a.section == "protocol":
        res = {"protocol": [from_gains(p) for p in a.from_gains]} if a.from_gains else {"protocol": protocol(a.controller, a.mode, a.seed)}
    else:
        res = {"compare": compare(a.controller, a.mode, a.budget, a.seeds)}
    text = json.dumps(res, indent=2)
    print(text)
    if a.json:
        Path(a.json).write_text(text + "\n")


if __name__ == "__main__":
    main()
