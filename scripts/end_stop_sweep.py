"""afsmc-eq's soft end stop (outer_laws.equivalent_force, EquivalentGains d_end_m / k_end_n_per_m):
peak travel and ratios to passive for stop settings on one road set (docs/controller.md, "Peak
travel: a soft end stop").

    python scripts/end_stop_sweep.py train|val|fresh|corners SETTING ...

SETTING: `none` (k_end 0), `d_end,k_end` (m, N/m, all corners) or `dF,kF,dR,kR` (front, rear), on
the installed afsmc-eq gains otherwise. Sets: `train` = the comfort protocol's training roads plus
class D at 25 and 30 m/s with the held-out torque sequence (10 s, seeds 111 / 112: the roads where
the peak travel happens, which the protocol's training set holds only at 26 m/s for 5 s and at 33 m/s
without torque); `val` = the protocol's held-out roads (the target table's); `fresh` = 24 roads never
used for a choice (B-D at 12/17/25/28 m/s, with and without torques, 8 s, seeds 7000 + 13 i (+1));
`corners` = the held-out class D roads on each plant of closedloop.force.robustness_corners (ratios
to passive on the same plant).
One JSON line per setting: peak travel (all, front, rear corners), heave Wk, pitch / roll We (mean,
max), tyre-load RMS ratio max, valve saturation share max, the unweighted heave / pitch / roll
acceleration ratios (mean), per-road peak travel.
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np

from closedloop.loop import run_closed_loop
from closedloop.registry import resolve_gains
from firmware_model.gains import CORNER_NAMES, EquivalentGains
from plant.comfort import comfort_metrics
from plant.params import VehicleParams
from plant.sim import make_excitation
from studies.tuning.problem import COMFORT_HELD_OUT_TORQUE, COMFORT_TRAINING, COMFORT_VALIDATION, RoadCase

#: the training set's additions: class D at 25-30 m/s with torques (10 s, unseen seeds)
EXTRA_TRAINING = (RoadCase("iso8608:D", COMFORT_HELD_OUT_TORQUE, 10.0, 111, 25.0),
                  RoadCase("iso8608:D", COMFORT_HELD_OUT_TORQUE, 10.0, 112, 30.0))
TRAINING = tuple(COMFORT_TRAINING) + EXTRA_TRAINING
KEYS = ("heave_wk_rms", "pitch_w_rms", "roll_w_rms", "tyre_load_rms_n", "heave_rms", "pitch_rms", "roll_rms")


def excitations(which: str, vehicle: VehicleParams) -> list:
    if which in ("train", "val"):
        return [c.excitation(vehicle) for c in (TRAINING if which == "train" else COMFORT_VALIDATION)]
    out = []
    for i, (road, sp) in enumerate([(r, s) for r in ("iso8608:B", "iso8608:C", "iso8608:D") for s in (12.0, 17.0, 25.0, 28.0)]):
        for tq in (None, COMFORT_HELD_OUT_TORQUE):
            out.append(make_excitation(road, tq, duration_s=8.0, speed_mps=sp, seed=7000 + 13 * i + (tq is not None),
                                       vehicle=vehicle))
    return out


def with_stop(gs, setting):
    """The gain set with the end stop `setting` (None: off) on the front (FL, FR) and rear (RR, RL)."""
    if setting is None:
        setting = (0.1, 0.0)
    front = setting[:2]
    rear = setting[2:4] if len(setting) > 2 else front
    eq = []
    for n, g in zip(CORNER_NAMES, gs.equivalent):
        d, k = front if n in ("FL", "FR") else rear
        eq.append(EquivalentGains.from_dict({**g.to_dict(), "d_end_m": d, "k_end_n_per_m": k}, n))
    return gs.with_equivalent(tuple(eq))


def main(argv) -> None:
    which = argv[0]
    settings = [None if s == "none" else tuple(map(float, s.split(","))) for s in argv[1:]]
    v0 = VehicleParams()
    if which == "corners":  # the held-out class D roads on each robustness corner (closedloop.force)
        from closedloop.force import robustness_corners

        for tag, v in robustness_corners(v0):
            run_set(f"corner {tag}", v, [c.excitation(v) for c in COMFORT_VALIDATION if c.road == "iso8608:D"],
                    settings)
        return
    run_set(which, v0, excitations(which, v0), settings)


def run_set(which: str, v0, excs: list, settings: list) -> None:
    base = resolve_gains("afsmc-eq")
    t0 = time.time()
    pas = [comfort_metrics(run_closed_loop(v0, e, "passive"), v0) for e in excs]
    print(f"# {which}: {len(excs)} roads, passive travel max {max(p['travel_max_m'] for p in pas):.4f}", flush=True)
    for s in settings:
        gs = with_stop(base, s)
        rows = []
        for e, p in zip(excs, pas):
            r = run_closed_loop(v0, e, "afsmc-eq", gains=gs)
            c = comfort_metrics(r, v0)
            d = np.abs(r.sensors[:, :, 0] - r.sensors[:, :, 2]).max(axis=0)
            rows.append([c[k] / p[k] if p[k] > 0 else 1.0 for k in KEYS[:4]]
                        + [c["travel_max_m"], np.mean(np.abs(r.u) >= 10 - 1e-9), max(d[0], d[1]), max(d[2], d[3])]
                        + [c[k] / p[k] if p[k] > 0 else 1.0 for k in KEYS[4:]])
        a = np.array(rows)
        r4 = lambda x: round(float(x), 4)  # noqa: E731
        print(json.dumps({"set": which, "stop": s, "travel": r4(a[:, 4].max()), "travel_front": r4(a[:, 6].max()),
                          "travel_rear": r4(a[:, 7].max()), "wk": [r4(a[:, 0].mean()), r4(a[:, 0].max())],
                          "pitch": [r4(a[:, 1].mean()), r4(a[:, 1].max())], "roll": [r4(a[:, 2].mean()), r4(a[:, 2].max())],
                          "tyre_max": r4(a[:, 3].max()), "sat_max": r4(a[:, 5].max()),
                          "acc_heave_pitch_roll": [r4(a[:, 8].mean()), r4(a[:, 9].mean()), r4(a[:, 10].mean())],
                          "worse_than_passive": int(np.sum(a[:, :3].max(axis=1) > 1.0)),
                          "per_road_travel": [r4(x) for x in a[:, 4]], "elapsed_s": round(time.time() - t0)}), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
