"""The prototype's end-stop parameters appended to the installed gains' equivalent block (read by
the patched outer_laws.equivalent_force): `SET["v"]` = (d_end, k_end, c_end[, k2]) or None."""
import numpy as np

from firmware_model import gains as G

SET = {"v": None}
_orig = G.GainSet.equivalent_array


def _patched(self):
    a = _orig(self)
    if a is None or SET["v"] is None:
        return a
    return np.concatenate([a, np.tile(list(SET["v"]) + [0.0] * (4 - len(SET["v"])), 4)])


G.GainSet.equivalent_array = _patched
