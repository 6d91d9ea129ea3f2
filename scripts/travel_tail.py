"""How often afsmc-eq's peak suspension travel passes the comfort objective's 0.08 m limit on the
roughest ISO 8608 class (docs/controller.md, "Peak travel: a soft end stop"): the installed gains
on iso8608:D at 18 / 22 / 25 / 28 / 32 m/s, 8 seeds each (12000 + 31 s + speed), 8 s, against
passive on the same road.

    python scripts/travel_tail.py [none|braking|held]

`held`: the tuning protocol's held-out braking + cornering sequence (the default); `braking`: the
CLI's named sequence; `none`: no body torques. Prints the peak-travel max / p90 / median, the runs
above 0.08 m, passive's maximum and the heave Wk ratio, then the same per speed.
"""

from __future__ import annotations

import sys

import numpy as np

from closedloop.loop import run_closed_loop
from closedloop.registry import resolve_gains
from plant.comfort import comfort_metrics
from plant.params import VehicleParams
from plant.sim import make_excitation
from studies.tuning.problem import COMFORT_HELD_OUT_TORQUE

SPEEDS_MPS = (18.0, 22.0, 25.0, 28.0, 32.0)
TRAVEL_LIMIT_M = 0.08


def main(which: str = "held") -> None:
    torques = {"held": COMFORT_HELD_OUT_TORQUE, "braking": "braking", "none": None}
    if which not in torques:
        sys.exit(f"travel_tail.py: torque case '{which}' must be one of {', '.join(torques)}")
    v = VehicleParams()
    gains = resolve_gains("afsmc-eq")
    rows = []
    for speed in SPEEDS_MPS:
        for s in range(8):
            e = make_excitation("iso8608:D", torques[which], duration_s=8.0, speed_mps=speed,
                                seed=12000 + 31 * s + int(speed), vehicle=v)
            p = comfort_metrics(run_closed_loop(v, e, "passive"), v)
            c = comfort_metrics(run_closed_loop(v, e, "afsmc-eq", gains=gains), v)
            rows.append((speed, c["travel_max_m"], p["travel_max_m"], c["heave_wk_rms"] / p["heave_wk_rms"]))
    a = np.array(rows)
    print(f"torques {torques[which]}: afsmc-eq peak travel max {a[:, 1].max():.4f} p90 {np.percentile(a[:, 1], 90):.4f} "
          f"median {np.median(a[:, 1]):.4f} m; above {TRAVEL_LIMIT_M} m: {int((a[:, 1] > TRAVEL_LIMIT_M).sum())} of {len(a)}; "
          f"passive max {a[:, 2].max():.4f} m; heave Wk / passive mean {a[:, 3].mean():.3f} max {a[:, 3].max():.3f}")
    for speed in SPEEDS_MPS:
        m = a[a[:, 0] == speed]
        print(f"  {speed:g} m/s: travel max {m[:, 1].max():.4f} mean {m[:, 1].mean():.4f}, passive mean {m[:, 2].mean():.4f}")


if __name__ == "__main__":
    main(*sys.argv[1:2])
