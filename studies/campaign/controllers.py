"""The one place the campaign engine learns which controllers exist and how each one runs.

All names come from the closed loop's registry (`hil.loop.CONTROLLERS`; closedloop/ after the
restructure), so a baseline added there (skyhook, lqr, ...) is accepted by a spec at once: the
ones the batch evaluator knows run there, every other one through the fused loop
`run_closed_loop` (one run per call).
"""

from __future__ import annotations


def controller_kinds() -> tuple[str, ...]:
    """Every controller a spec may name."""
    from hil.loop import CONTROLLERS

    return tuple(CONTROLLERS)


def batch_kinds() -> tuple[str, ...]:
    """Controllers the numba batch evaluator runs (the rest go through the fused loop)."""
    from hil.loop import _FLOAT_KIND

    return tuple(c for c in controller_kinds() if c in _FLOAT_KIND)


def gain_family(controller: str) -> str | None:
    """The GainSet family a controller reads (None: it takes no gains)."""
    from firmware_model.gains import CONTROLLER_KINDS

    if controller == "passive":
        return None
    if controller in CONTROLLER_KINDS:
        return controller
    if controller.startswith("afsmc"):  # afsmc-fixed: the firmware runs the float design's gains
        return "afsmc"
    return None
