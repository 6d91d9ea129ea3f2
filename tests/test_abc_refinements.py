"""The ABC refinements (options of studies.tuning.abc.abc_minimize): modification rate (Akay &
Karaboga 2012) and the gbest-guided move (Zhu & Kwong 2010), checked on the batches the colony
sends: which coordinates move, and the move's bounds from the published formulas."""

import numpy as np
import pytest

from afsmc_common import ConfigError
from studies.tuning import abc_minimize


class Recorder:
    def __init__(self):
        self.batches = []

    def __call__(self, X):
        self.batches.append(np.array(X))
        return np.sum(np.square(X), axis=1)


def _employed(**kw):
    """Initial colony and the first employed batch (SN = 2, so partner k is the other source)."""
    f = Recorder()
    abc_minimize(f, -np.ones(8) * 5, np.ones(8) * 5, n_food=2, cycles=1, seed=3, progress=False, **kw)
    return f.batches[0], f.batches[1]


@pytest.mark.parametrize("mr, lo, hi", [(None, 1, 1), (1e-12, 1, 1), (1.0, 8, 8)])
def test_modification_rate_sets_how_many_coordinates_move(mr, lo, hi):
    foods, cand = _employed(modification_rate=mr)
    moved = np.sum(cand != foods, axis=1)
    assert np.all((moved >= lo) & (moved <= hi)), moved


def test_modification_rate_half_moves_about_half():
    f = Recorder()
    abc_minimize(f, -np.ones(40) * 5, np.ones(40) * 5, n_food=2, cycles=1, seed=1, progress=False, modification_rate=0.5)
    moved = np.sum(f.batches[1] != f.batches[0], axis=1)
    assert np.all((moved > 10) & (moved < 30)), moved  # binomial(40, 0.5) (+1 forced): 5-sigma band


def test_gbest_move_is_the_published_formula():
    """v_ij - x_ij = phi (x_ij - x_kj) + psi (best_j - x_ij), phi in [-1, 1), psi in [0, C): with the
    best being source b, the employed move of b itself is the plain ABC move, and every move stays
    inside the box spanned by the formula's extremes."""
    c = 1.5
    foods, cand = _employed(modification_rate=1.0, gbest_c=c)
    costs = np.sum(np.square(foods), axis=1)
    b = int(np.argmin(costs))
    for i in range(2):
        x, xk = foods[i], foods[1 - i]
        d = cand[i] - x
        bound = np.abs(x - xk) + c * np.abs(foods[b] - x) + 1e-12
        assert np.all(np.abs(d) <= bound)
    # the best source's own move has no gbest term: |d| <= |x - xk|
    assert np.all(np.abs(cand[b] - foods[b]) <= np.abs(foods[b] - foods[1 - b]) + 1e-12)
    # the other source's partner is the best: d = (phi - psi) (x - best), phi - psi in [-1 - C, 1)
    o = 1 - b
    ratio = (cand[o] - foods[o]) / (foods[o] - foods[b])
    unclipped = np.abs(cand[o]) < 5.0
    assert np.all((ratio[unclipped] >= -1.0 - c - 1e-9) & (ratio[unclipped] < 1.0 + 1e-9)), ratio


@pytest.mark.parametrize("kw, field", [({"modification_rate": 0.0}, "modification_rate"),
                                       ({"modification_rate": 1.5}, "modification_rate"),
                                       ({"gbest_c": -1.0}, "gbest_c")])
def test_bad_refinement_settings_are_named(kw, field):
    with pytest.raises(ConfigError, match=field):
        abc_minimize(Recorder(), -np.ones(2), np.ones(2), n_food=2, cycles=1, progress=False, **kw)


def test_refined_runs_reach_the_sphere_optimum():
    f = lambda X: np.sum(np.square(X), axis=1)  # noqa: E731
    for kw in ({"modification_rate": 0.4}, {"gbest_c": 1.5}, {"modification_rate": 0.4, "gbest_c": 1.5}):
        r = abc_minimize(f, -np.ones(5) * 5, np.ones(5) * 5, n_food=10, cycles=150, seed=0, progress=False, **kw)
        assert r.f_best < 1e-6, kw
