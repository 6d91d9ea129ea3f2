"""What the corner sensors measure: the plant side of the sensor frame.

Per corner `[Zj m, Zj' m/s, Wj m, Wj' m/s, Fj N]` (columns S_*): body corner height and
velocity, wheel height and velocity, actuator force (0 without an actuator). This is everything
a controller ever sees of the plant (in the HIL after the DBC's quantisation).
"""

from __future__ import annotations

from numba import njit

from .model import X_W, X_WD, actuator_force, corner_kinematics

S_Z = 0
S_ZD = 1
S_W = 2
S_WD = 3
S_F = 4
N_SENSORS = 5
SENSOR_NAMES = ("Z", "Zd", "W", "Wd", "F")


@njit(cache=True)
def read_sensors(x, p, actuated, out):
    """Fill out (4, N_SENSORS) with the sensor values of state x (no allocation)."""
    for j in range(4):
        z, zd, _, dv, _, _ = corner_kinematics(x, p, j)
        out[j, S_Z] = z
        out[j, S_ZD] = zd
        out[j, S_W] = x[X_W + j]
        out[j, S_WD] = x[X_WD + j]
        out[j, S_F] = actuator_force(x, p, j, dv) if actuated else 0.0
