"""PROTOTYPE (apply equivalent_force_end_stop.patch to a scratch checkout first): a soft end stop in afsmc-eq's equivalent control, beyond d_end:
-k_end (|d| - d_end) sgn d - c_end d'. Ratios to passive on a road set; travel max.

    python road_sets.py train|val [d_end,k_end,c_end[,k2] ...]"""
import sys, itertools, numpy as np
from closedloop.loop import run_closed_loop
from closedloop.registry import resolve_gains
from plant.comfort import comfort_metrics
from plant.params import VehicleParams
from studies.tuning.problem import COMFORT_VALIDATION, COMFORT_TRAINING
import os
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from end_stop_law import SET  # noqa: E402 (patches GainSet.equivalent_array)
gs = resolve_gains("afsmc-eq")
K = ("heave_wk_rms", "pitch_w_rms", "roll_w_rms", "tyre_load_rms_n")
which = sys.argv[1] if len(sys.argv) > 1 else "val"
cases = COMFORT_VALIDATION if which == "val" else COMFORT_TRAINING
v = VehicleParams()
pas = []
excs = []
for case in cases:
    exc = case.excitation(v); excs.append((case, exc))
    pas.append(comfort_metrics(run_closed_loop(v, exc, "passive"), v))
print("passive travel max", max(p["travel_max_m"] for p in pas), "roads", len(cases), flush=True)
grid = [None] + ([tuple(map(float, g.split(","))) for g in sys.argv[2:]] if len(sys.argv) > 2 else list(itertools.product((0.05, 0.06, 0.07), (0.0, 2e4, 6e4), (0.0, 1500.0, 3000.0))))
for setting in grid:
    if setting is not None and setting[1] == 0 and setting[2] == 0:
        continue
    SET["v"] = setting
    rows = []
    for (case, exc), p in zip(excs, pas):
        r = run_closed_loop(v, exc, "afsmc-eq", gains=gs)
        c = comfort_metrics(r, v)
        rows.append([c[k] / p[k] for k in K] + [c["travel_max_m"], np.mean(np.abs(r.u) >= 10 - 1e-9)])
    r = np.array(rows)
    print(f"{setting}: travel {r[:,4].max():.4f}  Wk {r[:,0].mean():.3f}/{r[:,0].max():.3f} pitch {r[:,1].mean():.3f}/{r[:,1].max():.3f} "
          f"roll {r[:,2].mean():.3f}/{r[:,2].max():.3f} tyre max {r[:,3].max():.3f} sat max {r[:,5].max():.3f}", flush=True)
