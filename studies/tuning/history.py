"""Convergence plots: best-so-far cost against objective evaluations, log y."""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np

from .abc import AbcHistory


def _curve(h) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(h, AbcHistory):
        return np.asarray(h.evals, dtype=float), np.asarray(h.best, dtype=float)
    # Peers (mealpy, CMA-ES, DE in bench/abc_peers.py) hand over plain mappings.
    return np.asarray(h["evals"], dtype=float), np.asarray(h["best"], dtype=float)


def plot_history(
    histories: Mapping[str, AbcHistory | Mapping], path: str | Path, *, title: str | None = None
) -> Path:
    """Plot each named history (an `AbcHistory` or a mapping with "evals" and "best") to `path`.

    The y axis is logarithmic, so costs <= 0 (a test function hitting its minimum exactly)
    cannot be shown; they are drawn at the smallest positive cost of all curves and the legend
    entry says so.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves = {name: _curve(h) for name, h in histories.items()}
    positive = [y[y > 0] for _, y in curves.values()]
    positive = [p for p in positive if p.size]
    floor = min(float(p.min()) for p in positive) if positive else 1.0
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for name, (x, y) in curves.items():
        label = name
        if np.any(y <= 0):
            label += f" (costs <= 0 drawn at {floor:.1e})"
        ax.step(x, np.where(y > 0, y, floor), where="post", label=label)
    ax.set_yscale("log")
    ax.set_xlabel("objective evaluations")
    ax.set_ylabel("best cost so far")
    if title:
        ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize="small")
    fig.tight_layout()
    from plant.plots import save_figure

    try:
        return save_figure(fig, path, dpi=120)
    finally:
        plt.close(fig)
