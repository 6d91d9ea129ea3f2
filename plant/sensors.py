"""What the corner sensors measure: the plant side of the sensor frame.

Per corner `[Zj m, Zj' m/s, Wj m, Wj' m/s, Fj N]` (columns S_*): body corner height and
velocity, wheel height and velocity, actuator force (0 without an actuator). This is everything
a controller ever sees of the plant (in the HIL after the DBC's quantisation), plus the two
channels a real valve-controlled cylinder has besides (`read_actuator_sensors`): the load
pressure across the ports (a pressure transducer) and the spool position (the valve's LVDT).
"""

from __future__ import annotations

from numba import njit

from .model import ACT_BYPASS, ACT_HYDRAULIC, X_PL, X_W, X_WD, X_XV, actuator_force, corner_kinematics

S_Z = 0
S_ZD = 1
S_W = 2
S_WD = 3
S_F = 4
N_SENSORS = 5
SENSOR_NAMES = ("Z", "Zd", "W", "Wd", "F")
AS_PL = 0  # load pressure PL, Pa
AS_XV = 1  # spool position xv, m
N_ACT_SENSORS = 2


@njit(cache=True)
def read_sensors(x, p, mode, out):
    """Fill out (4, N_SENSORS) with the sensor values of state x (no allocation). mode: the
    plant's actuator mode (model.ACT_*, or a bool); F is the hydraulic actuator's force, else 0
    (the ideal actuator's force sensor is the command held, which the caller knows)."""
    for j in range(4):
        z, zd, _, dv, _, _ = corner_kinematics(x, p, j)
        out[j, S_Z] = z
        out[j, S_ZD] = zd
        out[j, S_W] = x[X_W + j]
        out[j, S_WD] = x[X_WD + j]
        out[j, S_F] = actuator_force(x, p, j, dv) if (mode == ACT_HYDRAULIC or mode == ACT_BYPASS) else 0.0


@njit(cache=True)
def read_actuator_sensors(x, mode, out):
    """out (4, N_ACT_SENSORS) <- [PL_j, xv_j] from the state (0 unless the actuator is hydraulic)."""
    hyd = mode == ACT_HYDRAULIC or mode == ACT_BYPASS
    for j in range(4):
        out[j, AS_PL] = x[X_PL + j] if hyd else 0.0
        out[j, AS_XV] = x[X_XV + j] if hyd else 0.0
