"""Study (docs/controller.md, "Why the flow-need+ corners are lost"): can afsmc-eq keep its nominal
ride and stop losing to passive at the flow-need+ corners by a retune alone?

`python scripts/robust_retune_study.py [MAX_EVALS=480] [OUT=robust_eq.json]` (about 7 min): CMA-ES
from the installed gains on J = 0.5 J_nominal + 0.5 J_flow-need+ (body -15 %), both on the comfort
protocol's training roads. The corner's objective allows saturation (the valve saturates there for
any law: LQR 13.6 %) but keeps the travel limit and the tyre limit +0.05 (1.25). Prints the best J
per generation and writes the best point as a gain file (not installed anywhere)."""
import json, sys, time
import numpy as np, cma
from closedloop.force import robustness_corners
from closedloop.registry import resolve_gains
from plant.params import VehicleParams
from studies.tuning.problem import SuspensionProblem, COMFORT_TRAINING, PROTOCOLS
from studies.tuning.comfort_objective import ComfortObjective
max_evals = int(sys.argv[1]) if len(sys.argv) > 1 else 480
v0 = VehicleParams(); corner = dict(robustness_corners(v0))["flow-need+ body-15%"]
obj = PROTOCOLS["comfort"].objective
obj_rob = ComfortObjective(margin=obj.margin, rms_margin=obj.rms_margin, saturation_limit=0.5, tyre_ratio_limit=1.25)
g0 = resolve_gains("afsmc-eq")
pn = SuspensionProblem("afsmc-eq", COMFORT_TRAINING, objective=obj, vehicle=v0)
pr = SuspensionProblem("afsmc-eq", COMFORT_TRAINING, objective=obj_rob, vehicle=corner)
prm = g0.provenance["parameters"]
x0 = pn.params.from_physical([prm[c.name] for c in pn.params.coords])
lo, hi = pn.lower, pn.upper; span = hi - lo
def f(X):
    return 0.5 * pn(X) + 0.5 * pr(X)
u0 = (x0 - lo) / span
t0 = time.time()
j0n, j0r = pn(x0[None])[0], pr(x0[None])[0]
print(f"installed: J_nom {j0n:.4f} J_rob {j0r:.4f} J {0.5*j0n+0.5*j0r:.4f}  ({time.time()-t0:.1f} s)", flush=True)
es = cma.CMAEvolutionStrategy(np.clip(u0, 0.01, 0.99), 0.08, {"bounds": [[0.0]*len(u0), [1.0]*len(u0)], "seed": 7, "verbose": -9})
n, best = 0, (np.inf, None)
while n < max_evals and not es.stop():
    U = np.array(es.ask()); X = lo + U * span
    jn, jr = pn(X), pr(X); y = 0.5 * jn + 0.5 * jr
    es.tell(list(U), list(np.where(np.isfinite(y), y, 1e12)))
    n += len(U); i = int(np.argmin(y))
    if y[i] < best[0]: best = (y[i], X[i].copy(), jn[i], jr[i])
    print(f"{n:4d} evals {time.time()-t0:6.0f} s  best J {best[0]:.4f} (nom {best[2]:.4f} rob {best[3]:.4f})", flush=True)
doc = pn.gain_set(best[1], {"source": "scripts/robust_retune_study.py", "parameters": pn.params.decode(best[1][None])})
from studies.tuning.force_params import save_document
save_document(doc, sys.argv[2] if len(sys.argv) > 2 else "robust_eq.json")
print(json.dumps(pn.params.decode(best[1][None]), indent=None))
