"""What the actuator's own transducers measure: load pressure and spool position per corner.

The corner sensors (Z, Z', W, W', F) are read elsewhere (hil.loop today, plant/sensors.py after
the restructure); these two are the extra channels a real valve-controlled cylinder has (a
pressure transducer across the ports, the valve's LVDT). Zero without a hydraulic actuator.
"""

from __future__ import annotations

from numba import njit

from . import model

AS_PL = 0  # load pressure PL, Pa
AS_XV = 1  # spool position xv, m
N_ACT_SENSORS = 2


@njit(cache=True)
def read_actuator_sensors(x, mode, out):
    """out (4, N_ACT_SENSORS) <- [PL_j, xv_j] from the state (0 unless mode is hydraulic)."""
    hyd = mode != model.ACT_NONE and mode != model.ACT_FORCE
    for j in range(4):
        out[j, AS_PL] = x[model.X_PL + j] if hyd else 0.0
        out[j, AS_XV] = x[model.X_XV + j] if hyd else 0.0
