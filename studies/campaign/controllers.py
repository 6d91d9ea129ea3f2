"""The one place the campaign engine learns which controllers exist and how each one runs.

All names come from the closed loop's registry (closedloop.registry), so a controller added
there (skyhook, lqr, ...) is accepted by a spec at once: the ones the batch evaluator knows run
there, every other one through the fused loop `run_closed_loop` (one run per call).
"""

from __future__ import annotations

from closedloop import registry


def controller_kinds() -> tuple[str, ...]:
    """Every controller a spec may name."""
    return registry.CONTROLLER_NAMES


def batch_kinds() -> tuple[str, ...]:
    """Controllers the numba batch evaluator runs (the rest go through the fused loop)."""
    return tuple(c for c in controller_kinds() if registry.get(c).batchable)


def gain_family(controller: str) -> str | None:
    """The gain family a controller reads (None: it takes no gains)."""
    return registry.get(controller).gain_kind
