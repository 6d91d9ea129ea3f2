"""Artificial bee colony: test functions, the algorithm's rules, reproducibility, checkpoint and
resume, and results against an independent ABC (mealpy's OriginalABC) at equal budgets."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import scipy.optimize

from studies.tuning import AbcHistory, abc_minimize, fitness, load_result, onlooker_probabilities, plot_history
from studies.tuning.abc import _Colony, select_onlookers
from studies.tuning.testfuncs import TEST_FUNCTIONS, ackley, griewank, rastrigin, rosenbrock, sphere
from afsmc_common import ConfigError


class Recorder:
    """Batch objective that keeps a copy of every call's X and y."""

    def __init__(self, f):
        self.f = f
        self.X: list[np.ndarray] = []
        self.y: list[np.ndarray] = []

    def __call__(self, X):
        y = np.asarray(self.f(X), dtype=float)
        self.X.append(np.array(X))
        self.y.append(y.copy())
        return y

    @property
    def sizes(self):
        return [x.shape[0] for x in self.X]


def box(dim, b=5.0):
    return np.full(dim, -b), np.full(dim, b)


# ----------------------------------------------------------------------------------------------
# Test functions


@pytest.mark.parametrize("name", list(TEST_FUNCTIONS))
@pytest.mark.parametrize("dim", [2, 10, 30])
def test_testfunction_minimum_is_zero_at_documented_point(name, dim):
    t = TEST_FUNCTIONS[name]
    lo, hi = t.bounds(dim)
    x = t.x_min(dim)
    assert np.all(lo <= x) and np.all(x <= hi)
    assert t.f(x[None, :])[0] == t.f_min == 0.0


@pytest.mark.parametrize("name", list(TEST_FUNCTIONS))
def test_testfunction_random_points_are_worse_than_minimum(name):
    t = TEST_FUNCTIONS[name]
    lo, hi = t.bounds(10)
    rng = np.random.default_rng(1)
    X = lo + rng.random((20_000, 10)) * (hi - lo)
    # Also points close to the minimiser, where a wrong sign or offset would show first.
    X = np.vstack([X, t.x_min(10) + rng.normal(0, 1e-3, (2000, 10))])
    assert np.all(t.f(X) > 0.0)


def test_testfunctions_against_independent_values():
    rng = np.random.default_rng(2)
    X = rng.uniform(-3, 3, (50, 7))
    np.testing.assert_allclose(rosenbrock(X), [scipy.optimize.rosen(x) for x in X], rtol=1e-13)
    np.testing.assert_allclose(sphere(X), np.sum(X**2, axis=1), rtol=1e-13)
    # cos(2 pi n) = 1 at integers, so Rastrigin reduces to sum x^2 there.
    N = rng.integers(-5, 6, (20, 9)).astype(float)
    np.testing.assert_allclose(rastrigin(N), np.sum(N**2, axis=1), atol=1e-9)
    # Griewank at (pi, 0, ...): 1 + pi^2/4000 - cos(pi) = 2 + pi^2/4000.
    x = np.zeros((1, 6))
    x[0, 0] = np.pi
    assert griewank(x)[0] == pytest.approx(2.0 + np.pi**2 / 4000.0, rel=1e-14)
    # Ackley at (1, ..., 1): 20 - 20 exp(-0.2), independent of D.
    for d in (1, 5, 30):
        assert ackley(np.ones((1, d)))[0] == pytest.approx(20.0 - 20.0 * math.exp(-0.2), rel=1e-13)


@pytest.mark.parametrize("name", list(TEST_FUNCTIONS))
def test_testfunction_batch_equals_row_by_row(name):
    f = TEST_FUNCTIONS[name].f
    X = np.random.default_rng(3).uniform(-2, 2, (13, 4))
    np.testing.assert_array_equal(f(X), np.concatenate([f(x[None]) for x in X]))


# ----------------------------------------------------------------------------------------------
# Onlooker selection


def test_fitness_and_onlooker_probabilities_by_hand():
    c = np.array([0.0, 1.0, 3.0, -2.0])
    np.testing.assert_allclose(fitness(c), [1.0, 0.5, 0.25, 3.0])
    np.testing.assert_allclose(onlooker_probabilities(c, "paper"), np.array([1.0, 0.5, 0.25, 3.0]) / 4.75)
    np.testing.assert_allclose(onlooker_probabilities(c, "homepage"), [0.4, 0.25, 0.175, 1.0])
    p = onlooker_probabilities(np.array([np.inf, 1.0, np.inf]), "paper")
    np.testing.assert_array_equal(p, [0.0, 1.0, 0.0])
    np.testing.assert_array_equal(onlooker_probabilities(np.full(4, np.inf), "paper"), np.full(4, 0.25))


@pytest.mark.parametrize("rule", ["paper", "homepage"])
def test_onlooker_selection_frequencies(rule):
    costs = np.array([0.0, 1.0, 3.0, 9.0, 0.5])
    p = onlooker_probabilities(costs, rule)
    # Paper: roulette with p. Homepage: each sweep accepts source i with p_i, so in the long run
    # source i gets the share p_i / sum p.
    share = p / p.sum()
    n = 200_000
    sel = select_onlookers(np.random.default_rng(4), p, n, rule)
    assert sel.shape == (n,)
    freq = np.bincount(sel, minlength=costs.size) / n
    sigma = np.sqrt(share * (1 - share) / n)
    assert np.all(np.abs(freq - share) < 5 * sigma), (freq, share)


# ----------------------------------------------------------------------------------------------
# The algorithm's rules, checked on the recorded objective calls


def test_same_seed_same_result_other_seed_differs():
    lo, hi = box(6)
    runs = [abc_minimize(rastrigin, lo, hi, n_food=10, cycles=30, seed=s, progress=False) for s in (7, 7, 8)]
    a, b, c = runs
    np.testing.assert_array_equal(a.x_best, b.x_best)
    assert a.history == b.history and a.f_best == b.f_best
    np.testing.assert_array_equal(a.foods, b.foods)
    assert not np.array_equal(a.x_best, c.x_best)


def test_every_phase_is_one_call():
    sn, cycles = 12, 9
    rec = Recorder(sphere)
    r = abc_minimize(rec, *box(4), n_food=sn, cycles=cycles, limit=10_000, progress=False)
    assert rec.sizes == [sn] * (1 + 2 * cycles)
    assert r.n_evals == sum(rec.sizes) and r.n_cycles == cycles and r.stop_reason == "cycles"
    assert [h for h in r.history.evals] == [sn * (1 + 2 * c) for c in range(cycles + 1)]


def test_batch_size_splits_phases():
    rec = Recorder(sphere)
    abc_minimize(rec, *box(3), n_food=5, cycles=2, limit=10_000, batch_size=2, progress=False)
    assert rec.sizes == [5] + [2, 2, 1] * 4


def _neighbour_move_ok(v_row, x_row, others):
    """v differs from x in at most one coordinate j, by phi (x_j - x_kj), |phi| <= 1, k != i."""
    d = np.flatnonzero(v_row != x_row)
    if d.size == 0:
        return True
    if d.size > 1:
        return False
    j = d[0]
    return bool(np.any(np.abs(v_row[j] - x_row[j]) <= np.abs(x_row[j] - others[:, j]) * (1 + 1e-12)))


def test_employed_and_onlooker_candidates_follow_the_move_rule():
    sn, dim = 8, 5
    rec = Recorder(rastrigin)
    abc_minimize(rec, *box(dim), n_food=sn, cycles=30, limit=10_000, progress=False)
    foods, costs = rec.X[0].copy(), rec.y[0].copy()
    changed_dims = set()
    for c in range(30):
        V, y = rec.X[1 + 2 * c], rec.y[1 + 2 * c]
        # Employed: row i is a move of source i, with a neighbour k != i.
        for i in range(sn):
            others = np.delete(foods, i, axis=0)
            assert _neighbour_move_ok(V[i], foods[i], others), (c, i)
            changed_dims.update(np.flatnonzero(V[i] != foods[i]).tolist())
        # Greedy (strict): the source moves iff the candidate is better.
        better = y < costs
        foods[better], costs[better] = V[better], y[better]
        # Onlookers: every candidate is a move of some source of the colony as it stood at the
        # start of the onlooker phase (the batch semantics).
        O, yo = rec.X[2 + 2 * c], rec.y[2 + 2 * c]
        for t in range(sn):
            ok = [_neighbour_move_ok(O[t], foods[s], np.delete(foods, s, axis=0)) for s in range(sn)]
            assert any(ok), (c, t)
        src = [next(s for s in range(sn) if np.count_nonzero(O[t] != foods[s]) <= 1) for t in range(sn)]
        for t, s in enumerate(src):
            if yo[t] < costs[s]:
                foods[s], costs[s] = O[t], yo[t]
    assert changed_dims == set(range(dim))


def test_move_distribution_with_two_sources():
    # With SN = 2 the neighbour k is forced and, on a flat objective, the sources never move, so
    # every candidate reveals its j and phi exactly: phi must be U[-1, 1], j uniform.
    from scipy.stats import chisquare, kstest

    dim, cycles = 8, 4000
    rec = Recorder(lambda X: np.ones(X.shape[0]))
    lo, hi = box(dim)
    abc_minimize(rec, lo, hi, n_food=2, cycles=cycles, limit=10**9, seed=11, progress=False)
    foods = rec.X[0]
    # Only (source, dimension) pairs whose whole move range x +- |x - x_k| lies inside the box:
    # dropping clipped moves instead would bias the phi sample.
    reach = np.abs(foods - foods[::-1])
    free = (foods - reach > lo) & (foods + reach < hi)
    assert free.sum() >= 4
    phis, js = [], []
    for V in rec.X[1:]:
        for v in V:
            d = [s for s in (0, 1) if np.count_nonzero(v != foods[s]) <= 1]
            assert len(d) == 1
            i, k = d[0], 1 - d[0]
            j = np.flatnonzero(v != foods[i])
            if j.size:  # phi == 0 exactly leaves v == x_i
                j = j[0]
                js.append(j)
                if free[i, j]:
                    phis.append((v[j] - foods[i, j]) / (foods[i, j] - foods[k, j]))
    assert len(js) == 4 * cycles and len(phis) > 3000
    # alpha 1e-3 at this sample size still rejects phi ~ U[-0.9, 0.9] (KS distance 0.05) or a
    # dimension never chosen with p < 1e-9.
    assert kstest(phis, "uniform", args=(-1.0, 2.0)).pvalue > 1e-3
    assert chisquare(np.bincount(js, minlength=dim)).pvalue > 1e-3


def test_onlookers_follow_the_fitness_probabilities():
    lo, hi = box(3)
    col = _Colony(lo, hi, 4, 10**9, 3, "paper", None)
    col.initialise(sphere)
    col.costs[:] = [0.0, 1e6, 1e6, 1e6]  # p = [1, 1e-6, 1e-6, 1e-6] / sum
    rec = Recorder(lambda X: np.full(X.shape[0], 1e9))  # nothing is accepted
    col.step(rec, None)
    employed, onlookers = rec.X[0], rec.X[1]
    assert [np.count_nonzero(employed[i] != col.foods[i]) <= 1 for i in range(4)] == [True] * 4
    assert all(np.count_nonzero(o != col.foods[0]) <= 1 for o in onlookers)
    assert col.trials.tolist() == [1 + 4, 1, 1, 1]


def test_best_is_best_ever_evaluated_and_history_monotone():
    rec = Recorder(griewank)
    r = abc_minimize(rec, *TEST_FUNCTIONS["griewank"].bounds(5), n_food=10, cycles=40, limit=20, progress=False)
    X, y = np.vstack(rec.X), np.concatenate(rec.y)
    assert r.f_best == y.min()
    np.testing.assert_array_equal(r.x_best, X[np.argmin(y)])
    assert griewank(r.x_best[None])[0] == r.f_best
    assert np.all(np.diff(r.history.best) <= 0)
    assert r.n_scouts > 0  # limit 20 with 40 cycles: the scout path was exercised too


def test_clipping_to_the_box():
    lo, hi = box(4, 1.0)
    # Minimum outside the box at 3: the best feasible point is the upper corner.
    rec = Recorder(lambda X: np.sum((X - 3.0) ** 2, axis=1))
    r = abc_minimize(rec, lo, hi, n_food=10, cycles=60, progress=False)
    X = np.vstack(rec.X)
    assert np.all(X >= lo) and np.all(X <= hi)
    # Clipping lands exactly on the bound (reflection or resampling would not).
    np.testing.assert_array_equal(r.x_best, hi)


def test_scout_at_most_one_per_cycle_on_a_flat_objective():
    sn, limit, cycles = 6, 2, 12
    rec = Recorder(lambda X: np.ones(X.shape[0]))
    r = abc_minimize(rec, *box(3), n_food=sn, cycles=cycles, limit=limit, progress=False)
    # No candidate is ever strictly better, so trials only grow: after cycle 1 they sum to 2 SN,
    # so some source has >= 2 = limit, and from then on nearly all do. Each cycle still replaces
    # exactly one source: a single 1-row call at the end of the cycle.
    sizes = rec.sizes
    assert sizes[0] == sn
    per_cycle, i = [], 1
    for _ in range(cycles):
        assert sizes[i : i + 2] == [sn, sn]
        i += 2
        n = 0
        while i < len(sizes) and sizes[i] == 1:
            n += 1
            i += 1
        per_cycle.append(n)
    assert i == len(sizes)
    assert per_cycle == [1] * cycles and r.n_scouts == cycles


def test_scout_picks_the_most_tried_source_only_at_limit():
    lo, hi = box(2)
    col = _Colony(lo, hi, 5, 6, 0, "paper", None)
    col.initialise(sphere)
    before = col.foods.copy()
    col.trials[:] = [0, 5, 7, 7, 1]
    col.scout(sphere, None)
    changed = np.flatnonzero(np.any(col.foods != before, axis=1)).tolist()
    assert changed == [2] and col.trials.tolist() == [0, 5, 0, 7, 1] and col.n_scouts == 1
    col.limit = 8
    before = col.foods.copy()
    col.scout(sphere, None)
    np.testing.assert_array_equal(col.foods, before)


def test_max_evals_is_a_hard_cap():
    rec = Recorder(sphere)
    r = abc_minimize(rec, *box(3), n_food=10, cycles=None, max_evals=137, progress=False)
    assert sum(rec.sizes) == r.n_evals == 137 and r.stop_reason == "max_evals"
    assert r.history.evals[-1] == 137
    # Both criteria: whichever comes first.
    r2 = abc_minimize(sphere, *box(3), n_food=10, cycles=3, max_evals=10_000, progress=False)
    assert r2.n_cycles == 3 and r2.stop_reason == "cycles"


def test_callback_sees_each_cycle_and_can_stop():
    seen = []
    def cb(info):
        seen.append(info.cycle)
        return info.cycle == 3

    r = abc_minimize(sphere, *box(3), n_food=5, cycles=20, progress=False, callback=cb)
    assert seen == [0, 1, 2, 3] and r.n_cycles == 3 and r.stop_reason == "callback"


def test_nan_costs_count_as_worst():
    def f(X):
        y = sphere(X)
        y[X[:, 0] > 0] = np.nan
        return y

    r = abc_minimize(f, *box(3), n_food=10, cycles=30, progress=False)
    assert np.isfinite(r.f_best) and r.x_best[0] <= 0


def test_objective_with_wrong_shape_is_rejected():
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        abc_minimize(lambda X: np.zeros((X.shape[0], 1)), *box(2), n_food=4, cycles=1, progress=False)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"lower": [0, 0], "upper": [1, 0]}, "upper[1]"),
        ({"lower": [0, 0], "upper": [1, 1, 1]}, "upper"),
        ({"lower": [0, -np.inf], "upper": [1, 1]}, "lower[1]"),
        ({"lower": [], "upper": []}, "lower"),
        ({"n_food": 1}, "n_food"),
        ({"n_food": 2.5}, "n_food"),
        ({"cycles": -1}, "cycles"),
        ({"cycles": None, "max_evals": None}, "cycles"),
        ({"max_evals": 3}, "max_evals"),
        ({"limit": 0}, "limit"),
        ({"seed": -1}, "seed"),
        ({"onlooker": "roulette"}, "onlooker"),
        ({"batch_size": 0}, "batch_size"),
        ({"resume": True}, "resume"),
    ],
)
def test_config_errors_name_the_field(kwargs, field):
    args = {"lower": [0.0, 0.0], "upper": [1.0, 1.0], "n_food": 5, "cycles": 2, "progress": False}
    args.update(kwargs)
    lower, upper = args.pop("lower"), args.pop("upper")
    with pytest.raises(ConfigError) as e:
        abc_minimize(sphere, lower, upper, **args)
    msg = str(e.value)
    assert msg.startswith(field + ":") and "\n" not in msg


def test_progress_bar_shows_best_cost(capsys):
    abc_minimize(sphere, *box(2), n_food=4, cycles=3, progress=True)
    err = capsys.readouterr().err
    assert "ABC" in err and "best" in err and "3/3" in err
    abc_minimize(sphere, *box(2), n_food=4, cycles=3, progress=False)
    assert capsys.readouterr().err == ""


# ----------------------------------------------------------------------------------------------
# Checkpoint and resume


def _run(path=None, resume=False, **kw):
    args = dict(n_food=8, cycles=10, limit=4, seed=5, progress=False)
    args.update(kw)
    return abc_minimize(rastrigin, *box(4), checkpoint=path, resume=resume, **args)


def _same(a, b):
    np.testing.assert_array_equal(a.x_best, b.x_best)
    np.testing.assert_array_equal(a.foods, b.foods)
    np.testing.assert_array_equal(a.trials, b.trials)
    assert (a.f_best, a.n_evals, a.n_cycles, a.n_scouts) == (b.f_best, b.n_evals, b.n_cycles, b.n_scouts)
    assert a.history == b.history


def test_resume_gives_the_uninterrupted_result(tmp_path):
    straight = _run()
    assert straight.n_scouts > 0  # limit 4: trial counters and scouts are part of the state
    ck = tmp_path / "abc.json"
    part = _run(ck, cycles=4)
    assert part.n_cycles == 4 and json.loads(ck.read_text())["cycle"] == 4
    _same(_run(ck, resume=True), straight)


def test_resume_after_a_crash_in_the_middle_of_a_cycle(tmp_path):
    straight = _run()
    ck = tmp_path / "abc.json"
    calls = [0]

    def crashing(X):
        calls[0] += 1
        if calls[0] == 12:  # somewhere inside cycle 5 or 6
            raise KeyboardInterrupt
        return rastrigin(X)

    with pytest.raises(KeyboardInterrupt):
        abc_minimize(crashing, *box(4), n_food=8, cycles=10, limit=4, seed=5, progress=False, checkpoint=ck)
    assert 0 < json.loads(ck.read_text())["cycle"] < 10
    assert [p.name for p in tmp_path.iterdir()] == ["abc.json"]  # no temp files left
    _same(_run(ck, resume=True), straight)


def test_resume_with_a_larger_evaluation_budget(tmp_path):
    straight = _run(cycles=None, max_evals=500)
    ck = tmp_path / "abc.json"
    cut = _run(ck, cycles=None, max_evals=203)  # stops inside a cycle
    assert cut.n_evals == 203
    _same(_run(ck, resume=True, cycles=None, max_evals=500), straight)


def test_checkpoint_is_strict_json_rewritten_every_cycle(tmp_path):
    ck = tmp_path / "abc.json"
    seen = []

    def cb(info):
        d = json.loads(ck.read_text(), parse_constant=lambda s: pytest.fail(f"non-JSON constant {s}"))
        seen.append((d["cycle"], d["n_evals"]) == (info.cycle, info.n_evals))

    def half_diverged(X):
        return np.where(X[:, 0] > 0, np.inf, sphere(X))

    abc_minimize(half_diverged, *box(3), n_food=6, cycles=5, progress=False, checkpoint=ck, callback=cb)
    assert seen == [True] * 6
    d = json.loads(ck.read_text())
    assert d["format"] == "afsmc.abc-checkpoint/1" and d["rng"]["bit_generator"] == "PCG64"
    assert set(d) >= {"config", "foods", "costs", "trials", "best_x", "best_f", "history"}


def test_checkpoint_protection(tmp_path):
    ck = tmp_path / "abc.json"
    _run(ck, cycles=2)
    with pytest.raises(ConfigError, match=r"^checkpoint: .* already exists"):
        _run(ck, cycles=3)
    with pytest.raises(ConfigError, match=r"^n_food: must match the checkpoint"):
        _run(ck, resume=True, n_food=9)
    with pytest.raises(ConfigError, match=r"^resume: checkpoint file"):
        _run(tmp_path / "missing.json", resume=True)


def test_result_roundtrip_and_plot(tmp_path):
    r = abc_minimize(sphere, *box(3), n_food=6, cycles=8, progress=False)
    r.save(tmp_path / "result.json")
    back = load_result(tmp_path / "result.json")
    _same(back, r)
    assert isinstance(back.history, AbcHistory)
    exact_zero = {"evals": [1, 2, 3], "best": [1.0, 1e-3, 0.0]}
    p = plot_history({"abc": r.history, "peer": exact_zero}, tmp_path / "h.png", title="t")
    assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# ----------------------------------------------------------------------------------------------
# Against an independent ABC, CMA-ES and DE at equal evaluation budgets


def _acceptance(ours, peer):
    from bench.abc_peers import no_worse

    return no_worse(ours, peer)


# The suspension tuning's own budget (MODEL.md section 3: SN = 50, 50 cycles): 50 + 50 x 100.
TUNING_BUDGET = 5050

# Measured (bench/abc_peers.py, docs/tuning.md): at D = 10 mealpy's all-coordinate move beats
# Karaboga's one-coordinate move on sphere and Ackley, at 5,050 and at 20,000 evaluations. The
# sequential variant (batch_size=1) loses there too, so it is the published algorithm, not the
# batching. strict: if this changes, the docs must change with it.
MEALPY_WINS = pytest.mark.xfail(
    strict=True,
    reason="measured: mealpy's all-coordinate move wins on this D = 10 problem (docs/tuning.md)",
)


@pytest.mark.parametrize(
    "fname", ["rastrigin", "rosenbrock", "griewank", pytest.param("ackley", marks=MEALPY_WINS)]
)
def test_not_worse_than_mealpy_abc_at_the_tuning_budget(fname):
    pytest.importorskip("mealpy")
    from bench.abc_peers import compare

    res = compare(fname, 10, TUNING_BUDGET, range(7), optimisers=("ours", "mealpy"))
    verdict = _acceptance(res["ours"]["values"], res["mealpy"]["values"])
    assert verdict["ok"], (fname, verdict, res["ours"]["values"], res["mealpy"]["values"])


def _full_cases():
    for dim, budget in ((10, 20_000), (30, 50_000)):
        for fname in TEST_FUNCTIONS:
            marks = [MEALPY_WINS] if dim == 10 and fname in ("sphere", "ackley") else []
            yield pytest.param(fname, dim, budget, marks=marks, id=f"{fname}-{dim}")


@pytest.mark.slow
@pytest.mark.parametrize("fname, dim, budget", list(_full_cases()))
def test_not_worse_than_mealpy_abc_full(fname, dim, budget):
    pytest.importorskip("mealpy")
    from bench.abc_peers import compare

    res = compare(fname, dim, budget, range(10), optimisers=("ours", "mealpy"))
    verdict = _acceptance(res["ours"]["values"], res["mealpy"]["values"])
    assert verdict["ok"], (fname, dim, verdict)


@pytest.mark.slow
def test_peer_harness_reproduces_the_reference_mealpy_numbers():
    pytest.importorskip("mealpy")
    from bench.abc_peers import run_mealpy_epochs

    # REFERENCES.md quotes the medians to 3 and 2 significant digits.
    for fname, digits, quoted in (("rastrigin", 3, "248"), ("rosenbrock", 2, "6.3e+05")):
        t = TEST_FUNCTIONS[fname]
        lo, hi = t.bounds(30)
        vals = [run_mealpy_epochs(t.f, lo, hi, 250, s, pop_size=100, n_limits=100)[0] for s in range(5)]
        assert f"{np.median(vals):.{digits}g}" == quoted, (fname, vals)
