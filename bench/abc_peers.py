"""ABC against peers at an equal evaluation budget, and optimiser overhead per evaluation.

    python -m bench.abc_peers [--seeds 10] [--dims 10 30] [--functions ...] [--out bench/abc_peers.json]
                              [--docs docs/tuning.md] [--plot conv.png] [--from-json bench/abc_peers.json]
    python -m bench.abc_peers --batch-study bench/abc_batch_study.json

Every optimiser sees the objective through `Budget`, which counts the rows it evaluates and
remembers the best cost among the first `budget` of them; when the budget is spent it raises
`BudgetExhausted` out of the optimiser. So "best at budget B" means the same thing for all of
them however they batch or stop, and no optimiser gets its overshoot of a final generation.

Peers:
- ours: `studies.tuning.abc_minimize`, SN = 50, limit = SN x D, paper onlooker rule, batch phases.
- ours-b10: the same with batch_size=10 (5 calls per phase, each generated after the previous
  call's updates).
- ours-seq: the same with batch_size=1 (each candidate sees all earlier updates, as in the
  homepage code): the reference for what batching the phases costs.
- mealpy: `mealpy.swarm_based.ABC.OriginalABC(pop_size=SN, n_limits=min(SN x D, 1000))`;
  mealpy's pop_size is the number of food sources (employed = onlookers = pop_size), and its
  validator caps n_limits at 1000. Its evaluations are counted by the wrapper, not taken from
  `epoch`: about pop_size + epoch x (2 pop_size + scouts).
- cma: `cma.CMAEvolutionStrategy` from a uniform random x0 with sigma0 = 0.3 x range, default
  population, IPOP restarts (population doubles) whenever its own stop criteria fire first.
- de: `scipy.optimize.differential_evolution`, default best1bin, popsize 15 (15 D per
  generation), maxiter = ceil(budget / (15 D)), tol = atol = 0 (no early stop), no polish,
  vectorised with deferred updating.

Overhead: wall time per evaluation with a trivial objective (sphere), ours vs mealpy, in the
same process and run, and their ratio.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import time
from pathlib import Path

import numpy as np

from studies.tuning import abc_minimize, plot_history
from studies.tuning.testfuncs import TEST_FUNCTIONS

SN = 50
BUDGETS = {10: 20_000, 30: 50_000}
OPTIMISERS = ("ours", "ours-b10", "ours-seq", "mealpy", "cma", "de")
DOCS_BEGIN = "<!-- abc_peers:begin -->"
DOCS_END = "<!-- abc_peers:end -->"


class BudgetExhausted(Exception):
    pass


class Budget:
    """Batch objective wrapper: counts rows, keeps the best of the first `budget` rows."""

    def __init__(self, f, budget: int):
        self.f = f
        self.budget = int(budget)
        self.n = 0
        self.best = math.inf
        self.evals: list[int] = []
        self.trace: list[float] = []

    def __call__(self, X: np.ndarray) -> np.ndarray:
        if self.n >= self.budget:
            raise BudgetExhausted
        X = np.asarray(X, dtype=np.float64)
        y = np.asarray(self.f(X), dtype=np.float64)
        m = min(X.shape[0], self.budget - self.n)
        if m:
            self.best = min(self.best, float(np.min(y[:m])))
        self.n += m
        self.evals.append(self.n)
        self.trace.append(self.best)
        if m < X.shape[0]:
            raise BudgetExhausted
        return y

    def history(self) -> dict:
        return {"evals": list(self.evals), "best": list(self.trace)}


def run_ours(f, lo, hi, budget, seed, *, batch_size=None) -> Budget:
    b = Budget(f, budget)
    r = abc_minimize(
        b, lo, hi, n_food=SN, cycles=None, max_evals=budget, seed=seed, batch_size=batch_size, progress=False
    )
    # The wrapper and the optimiser count independently; disagreement would be a bookkeeping bug.
    assert b.n == r.n_evals == budget and b.best == r.f_best, (b.n, r.n_evals, b.best, r.f_best)
    return b


def run_mealpy(f, lo, hi, budget, seed, *, pop_size=SN, n_limits=None) -> Budget:
    from mealpy import FloatVar
    from mealpy.swarm_based.ABC import OriginalABC

    b = Budget(f, budget)
    n_limits = min(pop_size * lo.size, 1000) if n_limits is None else n_limits
    model = OriginalABC(epoch=100_000, pop_size=pop_size, n_limits=n_limits)
    problem = {
        "bounds": FloatVar(lb=lo.tolist(), ub=hi.tolist()),
        "minmax": "min",
        "obj_func": lambda x: float(b(x[None, :])[0]),
        "log_to": None,
    }
    try:
        model.solve(problem, seed=seed)
    except BudgetExhausted:
        pass
    return b


def run_mealpy_epochs(f, lo, hi, epoch, seed, *, pop_size, n_limits) -> tuple[float, int]:
    """mealpy exactly as REFERENCES.md measured it (epoch-limited); returns (best, evaluations)."""
    from mealpy import FloatVar
    from mealpy.swarm_based.ABC import OriginalABC

    b = Budget(f, 10**12)
    model = OriginalABC(epoch=epoch, pop_size=pop_size, n_limits=n_limits)
    problem = {
        "bounds": FloatVar(lb=lo.tolist(), ub=hi.tolist()),
        "minmax": "min",
        "obj_func": lambda x: float(b(x[None, :])[0]),
        "log_to": None,
    }
    g = model.solve(problem, seed=seed)
    assert g.target.fitness == b.best
    return b.best, b.n


def run_cma(f, lo, hi, budget, seed) -> Budget:
    import cma

    b = Budget(f, budget)
    rng = np.random.default_rng(seed)
    sigma0 = 0.3 * float(np.mean(hi - lo))
    popsize = None
    restart = 0
    try:
        while True:
            x0 = lo + rng.random(lo.size) * (hi - lo)
            # cma treats seed 0 as "seed from the clock", hence the offset.
            opts = {"bounds": [lo.tolist(), hi.tolist()], "seed": 1 + seed + 100_003 * restart, "verbose": -9}
            if popsize is not None:
                opts["popsize"] = popsize
            es = cma.CMAEvolutionStrategy(x0, sigma0, opts)
            while not es.stop():
                X = es.ask()
                es.tell(X, b(np.array(X)).tolist())
            popsize = 2 * es.popsize
            restart += 1
    except BudgetExhausted:
        pass
    return b


def run_de(f, lo, hi, budget, seed) -> Budget:
    from scipy.optimize import differential_evolution

    b = Budget(f, budget)
    popsize = 15
    try:
        differential_evolution(
            lambda XT: b(XT.T),  # scipy's vectorised objective gets (D, S)
            list(zip(lo, hi)),
            maxiter=math.ceil(budget / (popsize * lo.size)),
            popsize=popsize,
            seed=seed,
            tol=0.0,
            atol=0.0,
            polish=False,
            vectorized=True,
            updating="deferred",
        )
    except BudgetExhausted:
        pass
    return b


RUNNERS = {
    "ours": run_ours,
    "ours-b10": lambda *a: run_ours(*a, batch_size=10),
    "ours-seq": lambda *a: run_ours(*a, batch_size=1),
    "mealpy": run_mealpy,
    "cma": run_cma,
    "de": run_de,
}


def compare(fname: str, dim: int, budget: int, seeds, optimisers=OPTIMISERS) -> dict[str, dict]:
    """{optimiser: {"values": [best per seed], "histories": [...], "time_s": ...}}."""
    t = TEST_FUNCTIONS[fname]
    lo, hi = t.bounds(dim)
    out = {}
    for name in optimisers:
        vals, hists = [], []
        t0 = time.perf_counter()
        for s in seeds:
            b = RUNNERS[name](t.f, lo, hi, budget, s)
            assert b.n == budget, (name, b.n, budget)  # every peer spent the whole budget
            vals.append(b.best)
            hists.append(b.history())
        out[name] = {"values": vals, "histories": hists, "time_s": time.perf_counter() - t0}
    return out


def summary(values) -> dict:
    v = np.asarray(values, dtype=float)
    q25, q50, q75 = np.percentile(v, [25, 50, 75])
    return {"best": float(v.min()), "median": float(q50), "worst": float(v.max()), "iqr": float(q75 - q25)}


def no_worse(ours, peer) -> dict:
    """The acceptance rule the tests use (docs/tuning.md): median(ours) <= median(peer) +
    IQR(peer), and a one-sided Mann-Whitney U test does not reject "ours no worse" at 5 %."""
    from scipy.stats import mannwhitneyu

    s_o, s_p = summary(ours), summary(peer)
    p = float(mannwhitneyu(ours, peer, alternative="greater").pvalue)
    return {
        "median_rule": s_o["median"] <= s_p["median"] + s_p["iqr"],
        "p_greater": p,
        "ok": s_o["median"] <= s_p["median"] + s_p["iqr"] and p >= 0.05,
    }


def overhead(dim: int = 10, evals: int = 20_000, repeats: int = 3) -> dict:
    """Optimiser time per evaluation (µs) with a near-free objective, ours vs mealpy."""
    f = TEST_FUNCTIONS["sphere"].f
    lo, hi = TEST_FUNCTIONS["sphere"].bounds(dim)

    def timed(run):
        best = math.inf
        for r in range(repeats):
            t0 = time.perf_counter()
            b = run(f, lo, hi, evals, r)
            best = min(best, (time.perf_counter() - t0) / b.n)
        return best * 1e6

    ours = timed(run_ours)
    peer = timed(run_mealpy)
    # The objective's own share, for reference: the same rows one at a time and in one batch.
    X = lo + np.random.default_rng(0).random((evals, dim)) * (hi - lo)
    t0 = time.perf_counter()
    for i in range(0, evals, SN):
        f(X[i : i + SN])
    f_batch_us = (time.perf_counter() - t0) / evals * 1e6
    return {
        "dim": dim,
        "evals": evals,
        "ours_us_per_eval": ours,
        "mealpy_us_per_eval": peer,
        "ratio_mealpy_over_ours": peer / ours,
        "objective_us_per_eval_in_batches_of_SN": f_batch_us,
    }


def batch_study(seeds=range(10), sizes=(None, 10, 2, 1)) -> dict:
    """Median evaluations to reach a target vs batch_size (D = 10): what batching costs."""
    cases = {"sphere": (12_000, 1e-3), "ackley": (20_000, 1e-1)}
    out = {}
    for fname, (budget, target) in cases.items():
        t = TEST_FUNCTIONS[fname]
        lo, hi = t.bounds(10)
        row = {}
        for bs in sizes:
            hits = []
            for s in seeds:
                r = abc_minimize(
                    t.f, lo, hi, n_food=SN, cycles=None, max_evals=budget, seed=s, batch_size=bs, progress=False
                )
                reached = np.flatnonzero(np.asarray(r.history.best) < target)
                hits.append(float(r.history.evals[reached[0]]) if reached.size else math.inf)
            q25, q50, q75 = np.percentile(hits, [25, 50, 75])
            row["whole phase" if bs is None else f"batch_size={bs}"] = {"median": q50, "q25": q25, "q75": q75}
        out[f"{fname} < {target:g}"] = row
    return out


def markdown(table: dict, over: dict, anchor: dict, seeds) -> str:
    lines = [
        f"Best cost at an equal evaluation budget, {len(seeds)} seeds ({seeds[0]}..{seeds[-1]}), "
        "each cell best / median / worst. Budgets: "
        + ", ".join(f"D = {d}: {b:,}" for d, b in BUDGETS.items() if any(k.endswith(f"/{d}") for k in table))
        + ". `ok` is the acceptance rule against mealpy and against ours-seq (see above).",
        "",
        "| function | D | ours | ours-b10 | ours-seq | mealpy ABC | CMA-ES (IPOP) | DE | ok vs mealpy / seq |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for key, row in table.items():
        fname, dim = key.split("/")
        cells = []
        for name in OPTIMISERS:
            s = row["summary"][name]
            cells.append(f"{s['best']:.3g} / **{s['median']:.3g}** / {s['worst']:.3g}")
        ok = f"{'yes' if row['vs_mealpy']['ok'] else 'NO'} / {'yes' if row['vs_seq']['ok'] else 'NO'}"
        lines.append(f"| {fname} | {dim} | " + " | ".join(cells) + f" | {ok} |")
    lines += [
        "",
        f"Optimiser overhead with a trivial objective (sphere, D = {over['dim']}, {over['evals']:,} "
        f"evaluations, best of 3): ours {over['ours_us_per_eval']:.2f} µs/eval, mealpy "
        f"{over['mealpy_us_per_eval']:.1f} µs/eval, ratio {over['ratio_mealpy_over_ours']:.0f}x "
        f"(the objective itself: {over['objective_us_per_eval_in_batches_of_SN']:.2f} µs/eval).",
    ]
    if anchor:
        lines += [
            "",
            "Harness check against REFERENCES.md (mealpy `OriginalABC(epoch=250, pop_size=100, "
            "n_limits=100)`, D = 30, seeds 0..4; reference medians: Rastrigin 248, Rosenbrock 6.3e5): "
            + ", ".join(f"{k} median {v['median']:.4g} ({v['evals_mean']:.0f} evaluations)" for k, v in anchor.items())
            + ".",
        ]
    return "\n".join(lines)


def write_docs(path: Path, text: str) -> None:
    doc = path.read_text(encoding="utf-8")
    block = f"{DOCS_BEGIN}\n{text}\n{DOCS_END}"
    pattern = re.compile(re.escape(DOCS_BEGIN) + ".*?" + re.escape(DOCS_END), re.S)
    if not pattern.search(doc):
        raise SystemExit(f"{path} has no {DOCS_BEGIN} ... {DOCS_END} block to fill")
    path.write_text(pattern.sub(lambda _: block, doc), encoding="utf-8")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--dims", type=int, nargs="+", default=[10, 30])
    ap.add_argument("--functions", nargs="+", default=list(TEST_FUNCTIONS))
    ap.add_argument("--out", type=Path, default=Path("bench/abc_peers.json"))
    ap.add_argument("--docs", type=Path, default=None, help="fill the table block in this markdown file")
    ap.add_argument("--plot", type=Path, default=None, help="convergence plot (median seed) for D = max(dims)")
    ap.add_argument("--no-anchor", action="store_true", help="skip the REFERENCES.md mealpy reproduction")
    ap.add_argument("--from-json", type=Path, default=None, help="only re-render the table of a previous run")
    ap.add_argument("--batch-study", type=Path, default=None, metavar="JSON",
                    help="only measure evaluations-to-target against batch_size, into this file")
    args = ap.parse_args(argv)

    if args.batch_study is not None:
        study = batch_study()
        args.batch_study.write_text(json.dumps(study, indent=1) + "\n", encoding="utf-8")
        print(json.dumps(study, indent=1))
        return

    if args.from_json is not None:
        rep = json.loads(args.from_json.read_text(encoding="utf-8"))
        md = markdown(rep["table"], rep["overhead"], rep["mealpy_reference_anchor"], rep["seeds"])
        if args.docs is not None:
            write_docs(args.docs, md)
        print(md)
        return

    seeds = list(range(args.seeds))
    table = {}
    t_start = time.perf_counter()
    for dim in args.dims:
        budget = BUDGETS.get(dim, 2000 * dim)
        for fname in args.functions:
            res = compare(fname, dim, budget, seeds)
            row = {
                "budget": budget,
                "values": {k: v["values"] for k, v in res.items()},
                "time_s": {k: v["time_s"] for k, v in res.items()},
                "summary": {k: summary(v["values"]) for k, v in res.items()},
                "vs_mealpy": no_worse(res["ours"]["values"], res["mealpy"]["values"]),
                "vs_seq": no_worse(res["ours"]["values"], res["ours-seq"]["values"]),
            }
            table[f"{fname}/{dim}"] = row
            medians = {k: v["median"] for k, v in row["summary"].items()}
            print(json.dumps({f"{fname}/{dim}": medians, "time_s": row["time_s"]}), flush=True)
            if args.plot is not None and dim == max(args.dims):
                # The seed whose result is the median for ours, so the picture is typical.
                i = int(np.argsort(res["ours"]["values"])[len(seeds) // 2])
                p = args.plot.with_name(f"{args.plot.stem}_{fname}_d{dim}{args.plot.suffix}")
                curves = {k: v["histories"][i] for k, v in res.items()}
                plot_history(curves, p, title=f"{fname}, D = {dim}, seed {seeds[i]}")

    anchor = {}
    if not args.no_anchor:
        for fname in ("rastrigin", "rosenbrock"):
            t = TEST_FUNCTIONS[fname]
            lo, hi = t.bounds(30)
            runs = [run_mealpy_epochs(t.f, lo, hi, 250, s, pop_size=100, n_limits=100) for s in range(5)]
            anchor[fname] = {
                "values": [r[0] for r in runs],
                "median": float(np.median([r[0] for r in runs])),
                "evals_mean": float(np.mean([r[1] for r in runs])),
            }

    over = overhead()
    report = {
        "seeds": seeds,
        "sn": SN,
        "table": table,
        "overhead": over,
        "mealpy_reference_anchor": anchor,
        "wall_s": time.perf_counter() - t_start,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1) + "\n", encoding="utf-8")
    md = markdown(table, over, anchor, seeds)
    if args.docs is not None:
        write_docs(args.docs, md)
    print(json.dumps({"overhead": over, "anchor": {k: v["median"] for k, v in anchor.items()}}))
    print(md)


if __name__ == "__main__":
    main()
