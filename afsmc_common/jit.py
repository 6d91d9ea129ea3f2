"""Calling a compiled kernel from Python without numba's per-call typing.

numba's dispatcher types every argument on each call to pick the compiled overload; for a named
tuple of 20-60 arrays (a controller, a plant) that costs 5-17 us, more than a small kernel's work.
A caller whose argument types never change (the HIL nodes' per-frame calls, the plant stepper's
sample step) resolves the overload's compiled entry point once and calls it directly: it only
unboxes (~1-2 us). The caller must keep every argument's numba type as it was at the resolution
(the same arrays, ints as ints); `compiled_entry_point` returns the dispatcher itself when it
cannot find the overload, so a mismatch costs speed, never correctness, at the resolution call.
"""

from __future__ import annotations


def compiled_entry_point(dispatcher, args):
    """The compiled entry point of `dispatcher` for these arguments' types (call the dispatcher
    with them once first: that compiles or loads it), or the dispatcher itself when numba keys
    the overload otherwise."""
    import numba

    sig = tuple(numba.typeof(a) for a in args)
    cres = dispatcher.overloads.get(sig)
    return dispatcher if cres is None else cres.entry_point
