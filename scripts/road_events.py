"""Single road events (bumps, steps, a pothole): afsmc-eq against the same law on the ideal actuator,
a zero demand through the same inner loop, skyhook and LQR through it (docs/controller.md, "Single
road events"). None of these roads is in a tuning or validation set.

`python scripts/road_events.py` (about 1 min with a warm cache): nominal car, 4 s runs, seven
events at 8, 15 and 25 m/s; heave Wk and pitch We as ratios to passive on the same road, and the
share of corner-samples with afsmc-eq's command at the 10 V limit, and the peak travel |Zj - Wj| of
afsmc-eq and of passive (m).
"""

from __future__ import annotations

import numpy as np

from closedloop.force import run_force_loop
from closedloop.loop import run_closed_loop
from closedloop.registry import resolve_gains
from plant.comfort import comfort_metrics
from plant.params import VehicleParams
from plant.sim import make_excitation

EVENTS = ("bump:0.08:0.5", "bump:0.05:1.0", "bump:0.03:0.3", "step:0.04", "step:0.02", "step:-0.04", "pothole:0.06:0.4")
SPEEDS_MPS = (8.0, 15.0, 25.0)
U_MAX_V = 10.0


def ratio(c: dict, p: dict, key: str) -> float:
    return c[key] / p[key]


def main() -> None:
    v = VehicleParams()
    gains = resolve_gains("afsmc-eq")
    print("road | speed m/s | heave Wk: afsmc-eq | Fd = 0 | afsmc-eq ideal | skyhook | lqr | pitch We: afsmc-eq | Fd = 0 | lqr"
          " | afsmc-eq at 10 V | peak travel m: afsmc-eq | passive")
    for road in EVENTS:
        for speed in SPEEDS_MPS:
            exc = make_excitation(road, None, duration_s=4.0, speed_mps=speed, seed=0, vehicle=v)
            pas = comfort_metrics(run_closed_loop(v, exc, "passive"), v)
            act = run_closed_loop(v, exc, "afsmc-eq")
            runs = {
                "eq": comfort_metrics(act, v),
                "zero": comfort_metrics(run_force_loop(v, exc, "zero", gains=gains), v),
                "ideal": comfort_metrics(run_closed_loop(v, exc, "afsmc-eq", actuator="ideal"), v),
                "sky": comfort_metrics(run_closed_loop(v, exc, "skyhook"), v),
                "lqr": comfort_metrics(run_closed_loop(v, exc, "lqr"), v),
            }
            wk = " | ".join(f"{ratio(runs[k], pas, 'heave_wk_rms'):.3f}" for k in ("eq", "zero", "ideal", "sky", "lqr"))
            pitch = " | ".join(f"{ratio(runs[k], pas, 'pitch_w_rms'):.3f}" for k in ("eq", "zero", "lqr"))
            sat = np.mean(np.abs(act.u) >= U_MAX_V * (1 - 1e-9))
            travel = f"{runs['eq']['travel_max_m']:.4f} | {pas['travel_max_m']:.4f}"
            print(f"{road} | {speed:.0f} | {wk} | {pitch} | {sat:.3f} | {travel}", flush=True)


if __name__ == "__main__":
    main()
