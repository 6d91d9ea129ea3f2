"""PROTOTYPE (after equivalent_force_end_stop.patch): where the worst unseen run's peak travel happens, and what the actuator delivers there."""
import sys, numpy as np
sys.argv = [sys.argv[0], "0.05,100000,0", "none"]
exec(open(__file__.replace("worst_run.py", "robustness.py")).read().split("# unseen: other seeds")[0])
from studies.tuning.problem import COMFORT_HELD_OUT_TORQUE
from plant.model import X_PL
worst = None
for i, (road, sp) in enumerate([(r, s) for r in ("iso8608:D",) for s in (12.0, 17.0, 25.0, 28.0)]):
    i += 8
    for tq in (None, COMFORT_HELD_OUT_TORQUE):
        exc = make_excitation(road, tq, duration_s=8.0, speed_mps=sp, seed=7000 + 13 * i + (tq is not None), vehicle=v0)
        for s in (None, setting):
            SET["v"] = s
            r = run_closed_loop(v0, exc, "afsmc-eq", gains=gs)
            d = r.x[:, 0:0]
            trav = np.abs(r.y[:, 3:7] - r.x[:, 8:12]) if False else None
            c = comfort_metrics(r, v0)
            print(road, sp, tq is not None, "stop" if s else "none", f"travel {c['travel_max_m']:.4f}", flush=True)
            if s is not None and (worst is None or c["travel_max_m"] > worst[0]):
                worst = (c["travel_max_m"], exc, r)
t, exc, r = worst
print("worst", t)
S_Z, S_ZD, S_W, S_WD, S_F = 0, 1, 2, 3, 4
d = r.sensors[:, :, S_Z] - r.sensors[:, :, S_W]
k, j = np.unravel_index(np.argmax(np.abs(d)), d.shape)
from plant.params import P_PSUP
psup = v0.to_array()[P_PSUP]
print(f"peak |d| {abs(d[k,j]):.4f} at sample {k} corner {j}; dd {r.sensors[k,j,S_ZD]-r.sensors[k,j,S_WD]:.3f} m/s")
fd = r.diag[:, j, 0]
for kk in range(max(0, k - 60), k + 5, 5):
    print(kk, f"d {d[kk,j]:+.4f} dd {r.sensors[kk,j,S_ZD]-r.sensors[kk,j,S_WD]:+.3f} fd {fd[kk]:+8.0f} F {r.sensors[kk,j,S_F]:+8.0f} PL/Psup {r.x[kk, X_PL + j]/psup:+.3f} u {r.u[kk,j]:+.2f}")
