"""Gain tuning: Karaboga's artificial bee colony with batch evaluation and exact resume."""

from .abc import (
    ONLOOKER_RULES,
    AbcHistory,
    AbcResult,
    CycleInfo,
    abc_minimize,
    fitness,
    load_result,
    onlooker_probabilities,
)
from .history import plot_history

__all__ = [
    "ONLOOKER_RULES",
    "AbcHistory",
    "AbcResult",
    "CycleInfo",
    "abc_minimize",
    "fitness",
    "load_result",
    "onlooker_probabilities",
    "plot_history",
]
