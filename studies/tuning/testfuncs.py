"""Standard benchmark functions for checking the optimiser, vectorised over a batch.

Each function takes `X (n, D)` and returns `(n,)`, the same contract as the objective that
`studies.tuning.abc.abc_minimize` calls, so a benchmark run exercises the exact code path a
suspension tuning run does. Bounds are the ones Karaboga & Akay (2009) used, so numbers are
comparable with the ABC literature; every function has its global minimum 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np


def _as_batch(X) -> np.ndarray:
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2:
        raise ValueError(f"expected a batch X of shape (n, D), got shape {X.shape}")
    return X


def sphere(X) -> np.ndarray:
    X = _as_batch(X)
    return np.einsum("ij,ij->i", X, X)


def rosenbrock(X) -> np.ndarray:
    X = _as_batch(X)
    a = X[:, 1:] - X[:, :-1] ** 2
    b = 1.0 - X[:, :-1]
    return np.sum(100.0 * a * a + b * b, axis=1)


def rastrigin(X) -> np.ndarray:
    X = _as_batch(X)
    return 10.0 * X.shape[1] + np.sum(X * X - 10.0 * np.cos(2.0 * np.pi * X), axis=1)


def griewank(X) -> np.ndarray:
    X = _as_batch(X)
    i = np.arange(1, X.shape[1] + 1, dtype=np.float64)
    return 1.0 + np.sum(X * X, axis=1) / 4000.0 - np.prod(np.cos(X / np.sqrt(i)), axis=1)


def ackley(X) -> np.ndarray:
    X = _as_batch(X)
    d = X.shape[1]
    r = np.sqrt(np.sum(X * X, axis=1) / d)
    c = np.sum(np.cos(2.0 * np.pi * X), axis=1) / d
    # Grouped as 20 (1 - e^{-0.2 r}) + (e - e^c) rather than the textbook -20 e^{..} - e^c + 20 + e,
    # whose terms cancel only to rounding (4e-16) at the optimum; here both vanish exactly.
    return 20.0 * (1.0 - np.exp(-0.2 * r)) + (np.e - np.exp(c))


@dataclass(frozen=True)
class TestFunction:
    """A benchmark problem: batch objective, symmetric box bound, and where its minimum lies."""

    __test__ = False  # not a pytest test class despite the name

    name: str
    f: Callable[[np.ndarray], np.ndarray]
    bound: float  # the box is [-bound, bound]^D
    x_min_value: float  # every coordinate of the global minimiser has this value
    f_min: float = 0.0

    def bounds(self, dim: int) -> tuple[np.ndarray, np.ndarray]:
        return np.full(dim, -self.bound), np.full(dim, self.bound)

    def x_min(self, dim: int) -> np.ndarray:
        return np.full(dim, self.x_min_value)


TEST_FUNCTIONS: dict[str, TestFunction] = {
    t.name: t
    for t in (
        TestFunction("sphere", sphere, 100.0, 0.0),
        TestFunction("rosenbrock", rosenbrock, 30.0, 1.0),
        TestFunction("rastrigin", rastrigin, 5.12, 0.0),
        TestFunction("griewank", griewank, 600.0, 0.0),
        TestFunction("ackley", ackley, 32.0, 0.0),
    )
}
