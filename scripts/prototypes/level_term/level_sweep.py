"""The level-term prototype's sweep (README.md here): ratios to passive on one road set for each
(k_lvl N/m, tau s[, d_end m, k_end N/m]) setting, on the installed afsmc-eq gains, with the patch
level_term.patch applied.

    python scripts/prototypes/level_term/level_sweep.py train|val|fresh|tail K,TAU[,D_END,K_END] ...

Sets as scripts/end_stop_sweep.py's, plus `tail`: scripts/travel_tail.py's 40 class D runs with the
held-out braking + cornering sequence."""
import json, sys, time, dataclasses
import numpy as np
from pathlib import Path
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # scripts/
import end_stop_sweep as ess
from closedloop import registry
from closedloop.loop import run_controller, run_closed_loop
from closedloop.registry import resolve_gains
from firmware_model import force_loop as fl
from firmware_model.gains import EquivalentGains, CORNER_NAMES
from plant.comfort import comfort_metrics
from plant.params import VehicleParams
K = ("heave_wk_rms", "pitch_w_rms", "roll_w_rms", "tyre_load_rms_n")
which = sys.argv[1]
v0 = VehicleParams()
E = ess.excitations(which, v0) if which != "tail" else None
if which == "tail":
    from plant.sim import make_excitation
    from studies.tuning.problem import COMFORT_HELD_OUT_TORQUE
    E = [make_excitation("iso8608:D", COMFORT_HELD_OUT_TORQUE, duration_s=8.0, speed_mps=sp, seed=12000 + 31 * s + int(sp), vehicle=v0)
         for sp in (18.0, 22.0, 25.0, 28.0, 32.0) for s in range(8)]
base = resolve_gains("afsmc-eq")
pas = [comfort_metrics(run_closed_loop(v0, e, "passive"), v0) for e in E]
print(f"# {which} {len(E)} roads passive travel max {max(p['travel_max_m'] for p in pas):.4f}", flush=True)
for arg in sys.argv[2:]:
    vals = [float(x) for x in arg.split(",")]
    k, tau = vals[0], vals[1]
    gs = base
    if len(vals) > 2:
        eq = [EquivalentGains.from_dict({**g.to_dict(), "d_end_m": vals[2], "k_end_n_per_m": vals[3]}, n) for n, g in zip(CORNER_NAMES, gs.equivalent)]
        gs = gs.with_equivalent(tuple(eq))
    rows = []
    for e, p in zip(E, pas):
        ctrl = registry.make_controller("afsmc-eq", gs, None)
        for arr in (ctrl._args[5], ctrl._initial[5]):
            arr[fl.X_LVL_K] = k
            arr[fl.X_LVL_A] = 1e-3 / tau
        r = run_controller(v0, e, ctrl, "afsmc-eq")
        c = comfort_metrics(r, v0)
        rows.append([c[kk] / p[kk] for kk in K] + [c["travel_max_m"], np.mean(np.abs(r.u) >= 10 - 1e-9)])
    a = np.array(rows)
    print(json.dumps({"k": k, "tau": tau, "stop": vals[2:], "travel": round(a[:, 4].max(), 4), "wk": [round(a[:, 0].mean(), 4), round(a[:, 0].max(), 4)],
                      "pitch": round(a[:, 1].mean(), 4), "roll": round(a[:, 2].mean(), 4), "tyre_max": round(a[:, 3].max(), 4),
                      "sat": round(a[:, 5].max(), 4), "n>0.08": int((a[:, 4] > 0.08).sum())}), flush=True)
