"""PROTOTYPE (apply equivalent_force_end_stop.patch to a scratch checkout first): end stop (d_end, k_end, c_end) vs none on the robustness corners (class D
held-out), single events, and unseen seeds/speeds. Ratios to passive on the same plant and road.

    python robustness.py d_end,k_end,c_end[,k2] [corners,unseen,events] [first seed]"""
import sys, numpy as np
from closedloop.force import robustness_corners
from closedloop.loop import run_closed_loop
from closedloop.registry import resolve_gains
from plant.comfort import comfort_metrics
from plant.params import VehicleParams
from plant.sim import make_excitation
from studies.tuning.problem import COMFORT_VALIDATION
import os
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from end_stop_law import SET  # noqa: E402 (patches GainSet.equivalent_array)
gs = resolve_gains("afsmc-eq")
K = ("heave_wk_rms", "pitch_w_rms", "roll_w_rms", "tyre_load_rms_n")
setting = tuple(map(float, sys.argv[1].split(",")))
parts = sys.argv[2].split(",") if len(sys.argv) > 2 else ["corners", "unseen", "events"]
seed0 = int(sys.argv[3]) if len(sys.argv) > 3 else 7000
v0 = VehicleParams(); plants = {"nominal": v0, **dict(robustness_corners(v0))}
def row(v, exc):
    p = comfort_metrics(run_closed_loop(v, exc, "passive"), v)
    out = []
    for s in (None, setting):
        SET["v"] = s
        r = run_closed_loop(v, exc, "afsmc-eq", gains=gs); c = comfort_metrics(r, v)
        out.append([c[k] / p[k] if p[k] > 0 else 1.0 for k in K] + [c["travel_max_m"], np.mean(np.abs(r.u) >= 10 - 1e-9)])
    return np.array(out), p["travel_max_m"]
def summary(tag, rows, ptr):
    a = np.array(rows)  # (n, 2, 6)
    for i, name in enumerate(("none", "stop")):
        r = a[:, i]
        print(f"{tag:28s} {name}: travel {r[:,4].max():.4f} (passive {max(ptr):.4f}) Wk {r[:,0].mean():.3f}/{r[:,0].max():.3f} "
              f"pitch {r[:,1].mean():.3f}/{r[:,1].max():.3f} roll {r[:,2].mean():.3f}/{r[:,2].max():.3f} tyre max {r[:,3].max():.3f} "
              f"sat max {r[:,5].max():.3f}  worse-than-passive runs {int(np.sum(r[:, :3].max(axis=1) > 1.0))}/{len(r)}", flush=True)
D = [c for c in COMFORT_VALIDATION if c.road == "iso8608:D"]
for tag, v in (plants.items() if "corners" in parts else ()):
    if tag == "nominal":
        continue
    rows, ptr = zip(*[row(v, c.excitation(v)) for c in D])
    summary(tag + " D", rows, ptr)
# unseen: other seeds and speeds on B-D, nominal car, with and without torque
from studies.tuning.problem import COMFORT_HELD_OUT_TORQUE
if "unseen" in parts:
    rows, ptr = [], []
    for i, (road, sp) in enumerate([(r, s) for r in ("iso8608:B", "iso8608:C", "iso8608:D") for s in (12.0, 17.0, 25.0, 28.0)]):
        for tq in (None, COMFORT_HELD_OUT_TORQUE):
            exc = make_excitation(road, tq, duration_s=8.0, speed_mps=sp, seed=seed0 + 13 * i + (tq is not None), vehicle=v0)
            a, b = row(v0, exc); rows.append(a); ptr.append(b)
    summary(f"unseen seeds {seed0}+ B-D", rows, ptr)
if "events" in parts:
    for road, sp in (("pothole:0.06:0.4", 8.0), ("pothole:0.06:0.4", 15.0), ("step:0.04", 8.0), ("step:0.04", 25.0), ("bump:0.08:0.5", 8.0), ("bump:0.08:0.5", 25.0), ("bump:0.05:1.0", 15.0)):
        exc = make_excitation(road, None, duration_s=4.0, speed_mps=sp, seed=0, vehicle=v0)
        a, b = row(v0, exc)
        print(f"event {road}@{sp:.0f}: none Wk {a[0,0]:.3f} pitch {a[0,1]:.3f} travel {a[0,4]:.4f} | stop Wk {a[1,0]:.3f} pitch {a[1,1]:.3f} travel {a[1,4]:.4f} (passive {b:.4f})", flush=True)
