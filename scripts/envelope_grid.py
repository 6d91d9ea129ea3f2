"""afsmc-eq against passive over a grid of roads no tuning or validation set used
(docs/controller.md, "Inside and outside the ISO envelope"): each ISO 8608 class given, at 6 / 11 /
17 / 24 / 35 m/s, without body torques and with the CLI's `braking` and `cornering`, seeds 4242 and
777, 6 s, the installed gains.

    python scripts/envelope_grid.py [iso8608:A,iso8608:B,...]

Prints the mean and max of the heave Wk / pitch We / roll We / tyre-load RMS ratios, the runs with
a comfort ratio above 1, then the worst runs (ratios, afsmc-eq's and passive's peak travel, m).
"""

from __future__ import annotations

import itertools
import sys

import numpy as np

from closedloop.loop import run_closed_loop
from closedloop.registry import resolve_gains
from plant.comfort import comfort_metrics
from plant.params import VehicleParams
from plant.sim import make_excitation

KEYS = ("heave_wk_rms", "pitch_w_rms", "roll_w_rms", "tyre_load_rms_n")
SPEEDS_MPS = (6.0, 11.0, 17.0, 24.0, 35.0)


def main(roads: str = "iso8608:A,iso8608:B,iso8608:C,iso8608:D,iso8608:E") -> None:
    v = VehicleParams()
    gains = resolve_gains("afsmc-eq")
    rows = []
    for road, speed, torque, seed in itertools.product(roads.split(","), SPEEDS_MPS, (None, "braking", "cornering"),
                                                       (4242, 777)):
        e = make_excitation(road, torque, duration_s=6.0, speed_mps=speed, seed=seed, vehicle=v)
        p = comfort_metrics(run_closed_loop(v, e, "passive"), v)
        c = comfort_metrics(run_closed_loop(v, e, "afsmc-eq", gains=gains), v)
        ratios = [c[k] / p[k] for k in KEYS]
        rows.append((max(ratios[:3]), road, speed, torque, seed, ratios, c["travel_max_m"], p["travel_max_m"]))
    rows.sort(key=lambda r: -r[0])
    a = np.array([r[5] for r in rows])
    print(f"{len(rows)} runs; heave / pitch / roll / tyre ratio mean {np.round(a.mean(axis=0), 3).tolist()}, "
          f"max {np.round(a.max(axis=0), 3).tolist()}; runs with a comfort ratio > 1: {sum(r[0] > 1 for r in rows)}")
    for r in rows[:8]:
        print(f"  {r[1]} {r[2]:g} m/s {r[3] or 'no torque'} seed {r[4]}: {np.round(r[5], 3).tolist()}, "
              f"travel {r[6]:.4f} m (passive {r[7]:.4f})")


if __name__ == "__main__":
    main(*sys.argv[1:2])
