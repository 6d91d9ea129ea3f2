"""Karaboga's artificial bee colony (ABC) minimiser with batch evaluation and exact resume.

The algorithm and every choice made where the papers leave room are described in
docs/tuning.md ("The optimiser"). In short:

- SN food sources, uniform initialisation in the box; an employed phase (one candidate per
  source), an onlooker phase (SN candidates on fitness-proportionally chosen sources) and a
  scout phase (at most one source per cycle, the one with the most trials if >= limit).
- Move `v_ij = x_ij + phi (x_ij - x_kj)`, phi ~ U[-1, 1], one random j, k != i, clipped to the
  box; greedy selection on the cost with trial counters.
- Every candidate of a phase goes to the objective in ONE call `f_batch(X (n, D)) -> (n,)`, so
  a parallel batch simulator can spread them over the cores. The candidates of a phase are
  therefore all generated from the colony as it was at the start of that phase.
- Everything random comes from one `numpy.random.Generator` (PCG64) seeded by `seed`, whose
  state is checkpointed each cycle: an interrupted run resumed from its checkpoint ends with
  bit-identical results to an uninterrupted one.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from afsmc_common import ConfigError

from .checkpoint import (
    CHECKPOINT_FORMAT,
    RESULT_FORMAT,
    decode_cost,
    decode_costs,
    encode_cost,
    encode_costs,
    read_json,
    write_json_atomic,
)

ONLOOKER_RULES = ("paper", "homepage")

BatchObjective = Callable[[np.ndarray], Any]


# ----------------------------------------------------------------------------------------------
# Result containers


@dataclass
class AbcHistory:
    """One row per cycle (row 0 is the initial colony): best-so-far cost, mean food cost, and the
    cumulative number of objective evaluations at the end of that cycle. A run stopped by
    `max_evals` in the middle of a cycle ends with a row for that partial cycle."""

    cycle: list[int] = field(default_factory=list)
    best: list[float] = field(default_factory=list)
    mean: list[float] = field(default_factory=list)
    evals: list[int] = field(default_factory=list)

    def append(self, cycle: int, best: float, mean: float, evals: int) -> None:
        self.cycle.append(int(cycle))
        self.best.append(float(best))
        self.mean.append(float(mean))
        self.evals.append(int(evals))

    def __len__(self) -> int:
        return len(self.cycle)

    def to_dict(self) -> dict:
        return {
            "cycle": list(self.cycle),
            "best": encode_costs(self.best),
            "mean": encode_costs(self.mean),
            "evals": list(self.evals),
        }

    @classmethod
    def from_dict(cls, d: dict) -> AbcHistory:
        return cls(
            cycle=[int(c) for c in d["cycle"]],
            best=decode_costs(d["best"]).tolist(),
            mean=decode_costs(d["mean"]).tolist(),
            evals=[int(e) for e in d["evals"]],
        )

    def copy(self) -> AbcHistory:
        return AbcHistory(list(self.cycle), list(self.best), list(self.mean), list(self.evals))


@dataclass
class AbcResult:
    x_best: np.ndarray  # best position ever evaluated
    f_best: float  # its cost
    history: AbcHistory
    n_evals: int  # objective evaluations (rows), including the initial colony
    n_cycles: int  # completed cycles
    n_scouts: int  # sources abandoned and re-initialised
    stop_reason: str  # "cycles", "max_evals" or "callback"
    foods: np.ndarray  # (SN, D) final colony
    costs: np.ndarray  # (SN,)
    trials: np.ndarray  # (SN,)
    config: dict  # the settings that determine the run (see _config)
    elapsed_s: float = 0.0

    def to_dict(self) -> dict:
        return {
            "format": RESULT_FORMAT,
            "x_best": [float(v) for v in self.x_best],
            "f_best": encode_cost(self.f_best),
            "n_evals": self.n_evals,
            "n_cycles": self.n_cycles,
            "n_scouts": self.n_scouts,
            "stop_reason": self.stop_reason,
            "elapsed_s": self.elapsed_s,
            "config": self.config,
            "history": self.history.to_dict(),
            "foods": self.foods.tolist(),
            "costs": encode_costs(self.costs),
            "trials": [int(t) for t in self.trials],
        }

    def save(self, path: str | Path) -> None:
        write_json_atomic(path, self.to_dict())


def load_result(path: str | Path) -> AbcResult:
    d = read_json(path)
    if d.get("format") != RESULT_FORMAT:
        raise ConfigError(f"result: {path} is not an ABC result file (format must be {RESULT_FORMAT!r})")
    return AbcResult(
        x_best=np.array(d["x_best"], dtype=np.float64),
        f_best=decode_cost(d["f_best"]),
        history=AbcHistory.from_dict(d["history"]),
        n_evals=int(d["n_evals"]),
        n_cycles=int(d["n_cycles"]),
        n_scouts=int(d["n_scouts"]),
        stop_reason=str(d["stop_reason"]),
        foods=np.array(d["foods"], dtype=np.float64),
        costs=decode_costs(d["costs"]),
        trials=np.array(d["trials"], dtype=np.int64),
        config=d["config"],
        elapsed_s=float(d.get("elapsed_s", 0.0)),
    )


@dataclass(frozen=True)
class CycleInfo:
    """What `callback` receives after every completed cycle (cycle 0 = initial colony)."""

    cycle: int
    n_evals: int
    f_best: float
    x_best: np.ndarray
    f_mean: float


# ----------------------------------------------------------------------------------------------
# Onlooker selection


def fitness(costs) -> np.ndarray:
    """Karaboga's fitness: 1/(1+f) for f >= 0, 1+|f| otherwise (larger is better, > 0)."""
    c = np.asarray(costs, dtype=np.float64)
    with np.errstate(divide="ignore", over="ignore"):
        return np.where(c >= 0.0, 1.0 / (1.0 + np.abs(c)), 1.0 + np.abs(c))


def onlooker_probabilities(costs, rule: str = "paper") -> np.ndarray:
    """Per-source onlooker probabilities.

    "paper" (Karaboga 2005, Karaboga & Basturk 2007): p_i = fit_i / sum fit, a distribution that
    the onlookers sample by roulette wheel.
    "homepage" (the ABC homepage C code): p_i = 0.9 fit_i / max fit + 0.1, an acceptance
    probability in a cyclic sweep over the sources; these do not sum to 1.
    """
    fit = fitness(costs)
    if rule == "paper":
        total = float(fit.sum())
        if not (total > 0.0 and math.isfinite(total)):
            # Every source diverged (cost inf): no information, so choose uniformly.
            return np.full(fit.shape, 1.0 / fit.size)
        return fit / total
    if rule == "homepage":
        top = float(fit.max())
        if not top > 0.0:
            return np.full(fit.shape, 1.0)
        return 0.9 * fit / top + 0.1
    raise ConfigError(f"onlooker: must be one of {ONLOOKER_RULES}, got {rule!r}")


def select_onlookers(rng: np.random.Generator, prob: np.ndarray, n: int, rule: str) -> np.ndarray:
    """Indices of the sources the `n` onlookers visit, in onlooker order."""
    if rule == "paper":
        return rng.choice(prob.size, size=n, p=prob)
    # Homepage sweep: i = 0, 1, ..., SN-1, 0, ...; source i takes an onlooker if rand < p_i,
    # until n onlookers are placed. Drawing one uniform per source per sweep and keeping the
    # first n acceptances in sweep order is the same process, vectorised.
    chosen: list[np.ndarray] = []
    placed = 0
    while placed < n:
        acc = np.flatnonzero(rng.random(prob.size) < prob)
        chosen.append(acc)
        placed += acc.size
    return np.concatenate(chosen)[:n]


# ----------------------------------------------------------------------------------------------
# The colony


def _evaluate(f_batch: BatchObjective, X: np.ndarray) -> np.ndarray:
    # The objective gets its own copy: a simulator that scribbles on its input must not be able
    # to move the food sources behind the optimiser's back.
    y = np.asarray(f_batch(X.copy()), dtype=np.float64)
    if y.shape != (X.shape[0],):
        raise ValueError(
            f"objective must return shape ({X.shape[0]},) for a batch of shape {X.shape}, got {y.shape}"
        )
    if np.any(y == -np.inf):
        raise ValueError("objective returned -inf; costs must be finite, +inf or nan")
    # A diverged simulation (nan) is the worst possible cost, not a comparison that is always False.
    return np.where(np.isnan(y), np.inf, y)


class _Colony:
    def __init__(self, lower, upper, n_food, limit, seed, onlooker, batch_size, modification_rate=None, gbest_c=None):
        self.mr = modification_rate
        self.gbest_c = gbest_c
        self.lower = lower
        self.upper = upper
        self.span = upper - lower
        self.sn = n_food
        self.dim = lower.size
        self.limit = limit
        self.onlooker = onlooker
        self.batch_size = batch_size
        self.rng = np.random.default_rng(seed)
        self.foods = np.empty((n_food, self.dim))
        self.costs = np.full(n_food, np.inf)
        self.trials = np.zeros(n_food, dtype=np.int64)
        self.best_x = np.empty(self.dim)
        self.best_f = math.inf
        self.n_evals = 0
        self.n_scouts = 0
        self.cycle = 0  # completed cycles
        self.history = AbcHistory()

    # -- state (checkpoint) ------------------------------------------------------------------

    def state(self, config: dict) -> dict:
        return {
            "format": CHECKPOINT_FORMAT,
            "config": config,
            "cycle": self.cycle,
            "n_evals": self.n_evals,
            "n_scouts": self.n_scouts,
            "foods": self.foods.tolist(),
            "costs": encode_costs(self.costs),
            "trials": [int(t) for t in self.trials],
            "best_x": [float(v) for v in self.best_x],
            "best_f": encode_cost(self.best_f),
            "history": self.history.to_dict(),
            "rng": self.rng.bit_generator.state,
        }

    def restore(self, s: dict) -> None:
        self.cycle = int(s["cycle"])
        self.n_evals = int(s["n_evals"])
        self.n_scouts = int(s["n_scouts"])
        self.foods = np.array(s["foods"], dtype=np.float64).reshape(self.sn, self.dim)
        self.costs = decode_costs(s["costs"])
        self.trials = np.array(s["trials"], dtype=np.int64)
        self.best_x = np.array(s["best_x"], dtype=np.float64)
        self.best_f = decode_cost(s["best_f"])
        self.history = AbcHistory.from_dict(s["history"])
        self.rng.bit_generator.state = s["rng"]

    # -- bookkeeping ---------------------------------------------------------------------------

    def _eval(self, f_batch, X):
        y = _evaluate(f_batch, X)
        self.n_evals += X.shape[0]
        i = int(np.argmin(y))
        if y[i] < self.best_f:
            self.best_f = float(y[i])
            self.best_x = X[i].copy()
        return y

    def record(self) -> None:
        self.history.append(self.cycle, self.best_f, float(np.mean(self.costs)), self.n_evals)

    def info(self) -> CycleInfo:
        return CycleInfo(self.cycle, self.n_evals, self.best_f, self.best_x.copy(), float(np.mean(self.costs)))

    # -- phases --------------------------------------------------------------------------------

    def initialise(self, f_batch) -> None:
        self.foods = self.lower + self.rng.random((self.sn, self.dim)) * self.span
        self.best_x = self.foods[0].copy()
        self.costs = self._eval(f_batch, self.foods)
        self.trials[:] = 0
        self.record()

    def candidates(self, src: np.ndarray) -> np.ndarray:
        """One neighbour candidate per entry of `src`, from the current food positions."""
        if self.mr is not None or self.gbest_c is not None:
            return self._candidates_refined(src)
        m = src.size
        # One draw for all three choices keeps the per-call cost flat for small chunks;
        # floor(u n) is uniform on 0..n-1 up to 2^-53 resolution.
        u = self.rng.random((3, m))
        j = (u[0] * self.dim).astype(np.int64)
        # k uniform on {0..SN-1} minus the source itself: draw from SN-1 values, skip over src.
        k = (u[1] * (self.sn - 1)).astype(np.int64)
        k += k >= src
        phi = 2.0 * u[2] - 1.0  # U[-1, 1)
        V = self.foods[src]  # fancy indexing copies
        rows = np.arange(m)
        x_ij = V[rows, j]
        v = x_ij + phi * (x_ij - self.foods[k, j])
        V[rows, j] = np.minimum(np.maximum(v, self.lower[j]), self.upper[j])
        return V

    def _candidates_refined(self, src: np.ndarray) -> np.ndarray:
        """The refinements (options, off by default): modification rate MR (Akay & Karaboga 2012:
        each coordinate moves with probability MR, at least one), and the gbest-guided move (Zhu &
        Kwong 2010: v_ij = x_ij + phi (x_ij - x_kj) + psi (best_j - x_ij), psi ~ U[0, C])."""
        m = src.size
        u = self.rng.random((2, m))
        j = (u[0] * self.dim).astype(np.int64)
        k = (u[1] * (self.sn - 1)).astype(np.int64)
        k += k >= src
        rows = np.arange(m)
        if self.mr is None:
            move = np.zeros((m, self.dim), dtype=bool)
        else:
            move = self.rng.random((m, self.dim)) < self.mr
        move[rows, j] = True
        phi = 2.0 * self.rng.random((m, self.dim)) - 1.0
        X = self.foods[src]
        step = phi * (X - self.foods[k])
        if self.gbest_c is not None:
            step += self.gbest_c * self.rng.random((m, self.dim)) * (self.best_x[None, :] - X)
        V = np.where(move, X + step, X)
        return np.minimum(np.maximum(V, self.lower), self.upper)

    def greedy(self, src: np.ndarray, V: np.ndarray, y: np.ndarray) -> None:
        """Greedy selection in candidate order (a source may appear several times)."""
        if src.size == 1:
            s = src[0]
            if y[0] < self.costs[s]:
                self.foods[s] = V[0]
                self.costs[s] = y[0]
                self.trials[s] = 0
            else:
                self.trials[s] += 1
            return
        if np.unique(src).size == src.size:
            better = y < self.costs[src]
            s_ok = src[better]
            self.foods[s_ok] = V[better]
            self.costs[s_ok] = y[better]
            self.trials[s_ok] = 0
            self.trials[src[~better]] += 1
            return
        foods, costs, trials = self.foods, self.costs, self.trials
        for t in range(src.size):
            s = src[t]
            if y[t] < costs[s]:
                foods[s] = V[t]
                costs[s] = y[t]
                trials[s] = 0
            else:
                trials[s] += 1

    def run_phase(self, f_batch, src: np.ndarray, budget: int | None) -> bool:
        """Generate, evaluate and select for `src`; False if the budget cut the phase short.

        Candidates go to the objective in chunks of `batch_size` (the whole phase by default);
        each chunk is generated from the colony as left by the previous chunk, so chunks of 1
        are the sequential semantics of the homepage code.
        """
        cut = budget is not None and budget < src.size
        if cut:
            src = src[:budget]
        step = max(src.size, 1) if self.batch_size is None else self.batch_size
        for a in range(0, src.size, step):
            s = src[a : a + step]
            V = self.candidates(s)
            self.greedy(s, V, self._eval(f_batch, V))
        return not cut

    def scout(self, f_batch, budget: int | None) -> bool:
        i = int(np.argmax(self.trials))  # ties: lowest index, as the homepage loop does
        if self.trials[i] < self.limit:
            return True
        if budget is not None and budget < 1:
            return False
        x = self.lower + self.rng.random(self.dim) * self.span
        self.foods[i] = x
        self.costs[i] = self._eval(f_batch, x[None, :])[0]
        self.trials[i] = 0
        self.n_scouts += 1
        return True

    def step(self, f_batch, max_evals: int | None) -> bool:
        """One cycle; returns False if `max_evals` stopped it before the end."""

        def left():
            return None if max_evals is None else max_evals - self.n_evals

        if not self.run_phase(f_batch, np.arange(self.sn), left()):
            return False
        # Probabilities from the colony after the employed phase, fixed for the whole onlooker
        # phase (the homepage code computes them once too).
        prob = onlooker_probabilities(self.costs, self.onlooker)
        src = select_onlookers(self.rng, prob, self.sn, self.onlooker)
        if not self.run_phase(f_batch, src, left()):
            return False
        return self.scout(f_batch, left())


# ----------------------------------------------------------------------------------------------
# Public entry point


def _validate_int(name: str, value, lo: int, what: str = "") -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo:
        raise ConfigError(f"{name}: must be an integer >= {lo}{what}, got {value!r}")
    return int(value)


def _validate_bounds(lower, upper) -> tuple[np.ndarray, np.ndarray]:
    try:
        lo = np.array(lower, dtype=np.float64).ravel()
        hi = np.array(upper, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise ConfigError("lower/upper: must be sequences of finite numbers") from None
    if lo.size == 0:
        raise ConfigError("lower: must have at least 1 element (one per parameter), got 0")
    if hi.size != lo.size:
        raise ConfigError(f"upper: must have the same length as lower ({lo.size}), got {hi.size}")
    for name, arr in (("lower", lo), ("upper", hi)):
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            raise ConfigError(f"{name}[{bad[0]}]: must be finite, got {arr[bad[0]]}")
    bad = np.flatnonzero(~(hi > lo))
    if bad.size:
        i = bad[0]
        raise ConfigError(f"upper[{i}]: must be > lower[{i}] = {lo[i]}, got {hi[i]}")
    return lo, hi


def _config(lo, hi, n_food, limit, seed, onlooker, batch_size, modification_rate=None, gbest_c=None) -> dict:
    # Exactly the settings that shape the trajectory; stop criteria are deliberately absent so a
    # finished run can be resumed with a larger `cycles` or `max_evals`.
    return {
        "dim": int(lo.size),
        "lower": [float(v) for v in lo],
        "upper": [float(v) for v in hi],
        "n_food": n_food,
        "limit": limit,
        "seed": seed,
        "onlooker": onlooker,
        "batch_size": batch_size,
        "modification_rate": modification_rate,
        "gbest_c": gbest_c,
    }


def abc_minimize(
    f_batch: BatchObjective,
    lower,
    upper,
    *,
    n_food: int = 50,
    cycles: int | None = 50,
    limit: int | None = None,
    seed: int = 0,
    max_evals: int | None = None,
    onlooker: str = "paper",
    batch_size: int | None = None,
    checkpoint: str | Path | None = None,
    resume: bool = False,
    progress: bool = True,
    callback: Callable[[CycleInfo], Any] | None = None,
    modification_rate: float | None = None,
    gbest_c: float | None = None,
) -> AbcResult:
    """Minimise `f_batch` over the box [lower, upper] with the artificial bee colony.

    f_batch: `f(X (n, D)) -> (n,)` costs; nan counts as +inf; it must be deterministic for
        seeded runs and resumes to be reproducible.
    n_food: SN food sources (= employed bees = onlooker bees; colony size 2 SN), >= 2.
    cycles: stop after this many cycles (None: no cycle limit). Cycle 0 is the initialisation.
    limit: trials before a source is abandoned; default SN x D.
    max_evals: hard cap on objective evaluations, the last phase is truncated to fit
        (None: no cap). At least one of cycles / max_evals must be given.
    onlooker: "paper" (fit/sum fit, roulette) or "homepage" (0.9 fit/max + 0.1, cyclic sweep).
    batch_size: None evaluates every phase in one call (candidates generated from the colony at
        the start of the phase); n splits phases into calls of at most n candidates, each
        generated after the previous call's updates; 1 is the sequential reference semantics.
    checkpoint: JSON file rewritten atomically after every cycle. It must not exist unless
        resume=True, which then continues the run it holds (same settings required).
    callback: called with a `CycleInfo` after every cycle; a truthy return stops the run.
    modification_rate: None (Karaboga: one coordinate per move) or MR in (0, 1] (Akay & Karaboga
        2012: each coordinate moves with probability MR, at least one).
    gbest_c: None or C > 0: the gbest-guided move of Zhu & Kwong 2010 (psi ~ U[0, C], C = 1.5 there).
    """
    t0 = time.perf_counter()
    lo, hi = _validate_bounds(lower, upper)
    dim = lo.size
    n_food = _validate_int("n_food", n_food, 2)
    if cycles is not None:
        cycles = _validate_int("cycles", cycles, 0)
    if max_evals is not None:
        max_evals = _validate_int("max_evals", max_evals, n_food, " (n_food, the initial colony)")
    if cycles is None and max_evals is None:
        raise ConfigError("cycles: give cycles and/or max_evals (both are None)")
    limit = n_food * dim if limit is None else _validate_int("limit", limit, 1)
    seed = _validate_int("seed", seed, 0)
    if onlooker not in ONLOOKER_RULES:
        raise ConfigError(f"onlooker: must be one of {ONLOOKER_RULES}, got {onlooker!r}")
    if not callable(f_batch):
        raise ConfigError("f_batch: must be callable as f(X (n, D)) -> (n,)")
    if batch_size is not None:
        batch_size = _validate_int("batch_size", batch_size, 1, " or None (whole phase)")
    if modification_rate is not None and not (isinstance(modification_rate, (int, float)) and 0.0 < modification_rate <= 1.0):
        raise ConfigError(f"modification_rate: must be in (0, 1] or None, got {modification_rate!r}")
    if gbest_c is not None and not (isinstance(gbest_c, (int, float)) and 0.0 < gbest_c <= 10.0):
        raise ConfigError(f"gbest_c: must be in (0, 10] or None, got {gbest_c!r}")
    config = _config(lo, hi, n_food, limit, seed, onlooker, batch_size, modification_rate, gbest_c)

    ckpt = None if checkpoint is None else Path(checkpoint)
    colony = _Colony(lo, hi, n_food, limit, seed, onlooker, batch_size, modification_rate, gbest_c)
    resumed = False
    if resume:
        if ckpt is None:
            raise ConfigError("resume: needs a checkpoint path (checkpoint=None)")
        if not ckpt.exists():
            raise ConfigError(f"resume: checkpoint file {ckpt} does not exist")
        state = read_json(ckpt)
        if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
            raise ConfigError(f"checkpoint: {ckpt} is not an ABC checkpoint (format {CHECKPOINT_FORMAT!r})")
        for key, value in config.items():
            if state["config"].get(key) != value:
                raise ConfigError(
                    f"{key}: must match the checkpoint being resumed ({state['config'].get(key)!r}), got {value!r}"
                )
        colony.restore(state)
        resumed = True
    elif ckpt is not None and ckpt.exists():
        # Silently overwriting would throw away a possibly hours-long run.
        raise ConfigError(f"checkpoint: {ckpt} already exists; pass resume=True to continue it or remove it")

    def save():
        if ckpt is not None:
            write_json_atomic(ckpt, colony.state(config))

    stop_reason = None
    with _Progress(progress, cycles, max_evals) as bar:
        if not resumed:
            colony.initialise(f_batch)
            save()
            if callback is not None and callback(colony.info()):
                stop_reason = "callback"
        bar.update(colony)
        while stop_reason is None:
            if cycles is not None and colony.cycle >= cycles:
                stop_reason = "cycles"
                break
            if max_evals is not None and colony.n_evals >= max_evals:
                stop_reason = "max_evals"
                break
            complete = colony.step(f_batch, max_evals)
            if not complete:
                # The checkpoint keeps the last complete cycle; resuming with a larger budget
                # redoes this cycle from there and so matches an uninterrupted run.
                colony.history.append(colony.cycle + 1, colony.best_f, float(np.mean(colony.costs)), colony.n_evals)
                stop_reason = "max_evals"
                break
            colony.cycle += 1
            colony.record()
            save()
            bar.update(colony)
            if callback is not None and callback(colony.info()):
                stop_reason = "callback"
        bar.update(colony)

    return AbcResult(
        x_best=colony.best_x.copy(),
        f_best=colony.best_f,
        history=colony.history.copy(),
        n_evals=colony.n_evals,
        n_cycles=colony.cycle,
        n_scouts=colony.n_scouts,
        stop_reason=stop_reason,
        foods=colony.foods.copy(),
        costs=colony.costs.copy(),
        trials=colony.trials.copy(),
        config=config,
        elapsed_s=time.perf_counter() - t0,
    )


class _Progress:
    """A rich progress bar over cycles (or evaluations) showing the best cost; a no-op if off."""

    def __init__(self, enabled: bool, cycles: int | None, max_evals: int | None):
        self.enabled = bool(enabled)
        self.by_cycles = cycles is not None
        self.total = cycles if cycles is not None else max_evals
        self._p = None

    def __enter__(self):
        if self.enabled:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            self._p = Progress(
                TextColumn("ABC"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[unit]}  best {task.fields[best]}  evals {task.fields[evals]}"),
                TimeElapsedColumn(),
                console=Console(stderr=True),
            )
            self._p.__enter__()
            self._task = self._p.add_task(
                "abc", total=self.total, unit="cycles" if self.by_cycles else "evals", best="-", evals=0
            )
        return self

    def update(self, colony: _Colony) -> None:
        if self._p is not None:
            done = colony.cycle if self.by_cycles else colony.n_evals
            self._p.update(self._task, completed=done, best=f"{colony.best_f:.6g}", evals=colony.n_evals)

    def __exit__(self, *exc):
        if self._p is not None:
            self._p.__exit__(*exc)
        return False
