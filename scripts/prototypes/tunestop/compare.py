"""Should a retune of afsmc-eq tune the soft end stop or carry it? (ninth session, tunestop).

    PYTHONPATH=. python scripts/prototypes/tunestop/compare.py grid        # the objective along the stop
    PYTHONPATH=. python scripts/prototypes/tunestop/compare.py cma 300 0   # short CMA-ES runs, both options

Option "tuned": two more coordinates shared by the corners, d_end in [0.03, 0.075] m (inside the
travel to the 0.10 m stops and before the 0.08 m limit) and the stop's force at the 0.08 m limit
as a share of Ap Psup in [0, 1.25], k_end = share Ap Psup / (0.08 - d_end), at most the gain
file's 200 kN/m (share 0: no stop). Option "carried": studies/tuning/force_params.py as landed
(the installed file's stop in every candidate). Scored with the comfort protocol's objective on
its training roads (with the margin) and on the held-out roads (without).
"""

from __future__ import annotations

import sys
import time

import numpy as np

from closedloop import registry
from firmware_model.config import ControllerConfig
from plant.params import VehicleParams
from studies.tuning.force_params import Coord, ForceParams
from studies.tuning.problem import RoadSet, SuspensionProblem, get_protocol, score_arm
from studies.tuning.run import cma_minimize

LIMIT_M = 0.08
K_END_MAX = 200000.0
STOP = (Coord("d_end_m", 0.03, 0.075, False), Coord("f_end_share", 0.0, 1.25, False))


class TunedStop(ForceParams):
    def __init__(self, vehicle):
        super().__init__("afsmc-eq", vehicle)
        self.coords = self.coords + STOP
        self.log = np.array([c.log for c in self.coords])
        self.phys_lo = np.array([c.lo for c in self.coords])
        self.phys_hi = np.array([c.hi for c in self.coords])
        self.lower, self.upper = self.phys_lo.copy(), self.phys_hi.copy()
        self.lower[self.log] = np.log10(self.phys_lo[self.log])
        self.upper[self.log] = np.log10(self.phys_hi[self.log])
        self.dim = len(self.coords)
        self.f_peak = vehicle.peak_actuator_force_n

    def k_end(self, d_end, share):
        return min(share * self.f_peak / (LIMIT_M - d_end), K_END_MAX)

    def equivalent_dicts(self, row):
        prm = dict(zip([c.name for c in self.coords], row))
        k = self.k_end(prm["d_end_m"], prm["f_end_share"])
        return [{**d, "d_end_m": prm["d_end_m"], "k_end_n_per_m": k} for d in super().equivalent_dicts(row)]


def problem(option, train, proto, v, cfg):
    p = SuspensionProblem("afsmc-eq", train, objective=proto.objective, vehicle=v, config=cfg)
    if option == "tuned":
        p.params = TunedStop(v)
        p.lower, p.upper, p.dim = p.params.lower.copy(), p.params.upper.copy(), p.params.dim
    return p


def report(tag, gs, train, valid, proto):
    t = score_arm(train, "afsmc-eq", gs, proto.objective)
    va = score_arm(valid, "afsmc-eq", gs, proto.report_objective)
    st = sorted({(round(g.d_end, 4), round(g.k_end)) for g in gs.equivalent})
    print(f"{tag}: stop {st} | training J {t['cost']:.4f} comfort {t['comfort']:.4f} travel {t['travel_max_m']:.4f} "
          f"feasible {t['feasible_roads']}/{t['roads']} | held-out J {va['cost']:.4f} comfort {va['comfort']:.4f} "
          f"Wk {va['heave_n']:.4f} travel {va['travel_max_m']:.4f} tyre {va['tyre_n_max']:.3f} sat {va['saturation_max']:.3f} "
          f"feasible {va['feasible_roads']}/{va['roads']}", flush=True)


def main():
    mode = sys.argv[1]
    v, cfg = VehicleParams(), ControllerConfig()
    proto = get_protocol("comfort")
    t0 = time.time()
    train = RoadSet(proto.training, v, cfg)
    valid = RoadSet(proto.validation, v, cfg)
    print(f"# roads ready {time.time() - t0:.0f} s", flush=True)
    if mode == "grid":  # the installed law, the stop varied: what the objective asks of the stop
        p = problem("tuned", train, proto, v, cfg)
        prm = registry.resolve_gains("afsmc-eq").provenance["parameters"]
        base = [prm[c.name] for c in p.params.coords[:-2]]
        pts = [(0.05, 0.0)] + [(d, s) for d in (0.04, 0.05, 0.06, 0.07) for s in (0.5, 1.04, 1.25)]
        X = np.stack([p.params.from_physical(base + [d, s]) for d, s in pts])
        br = p.evaluate(X)
        for (d, s), sc, cf, fe in zip(pts, br.score.mean(axis=1), br.comfort.mean(axis=1), br.feasible.sum(axis=1)):
            print(f"d_end {d:.3f} share {s:.2f} k_end {p.params.k_end(d, s):7.0f}: training J {sc:.4f} comfort {cf:.4f} "
                  f"feasible {fe}/10", flush=True)
        for (d, s) in ((0.05, 0.0), (0.05, 1.04)):
            report(f"installed law, d_end {d} share {s}", p.params.document(p.params.from_physical(base + [d, s]), {}),
                   train, valid, proto)
    else:
        n, seed = int(sys.argv[2]), int(sys.argv[3])
        for option in sys.argv[4:] or ("tuned", "carried"):
            p = problem(option, train, proto, v, cfg)
            t1 = time.time()
            res = cma_minimize(p, p.lower, p.upper, max_evals=n, seed=seed)
            gs = p.gain_set(res.x_best, {})
            print(f"# {option}: {n} evaluations in {time.time() - t1:.0f} s, best training J {res.f_best:.4f}", flush=True)
            if option == "tuned":
                d = p.params.decode(res.x_best)
                print(f"  chosen d_end {d['d_end_m']:.4f} m, share {d['f_end_share']:.3f}, "
                      f"k_end {p.params.k_end(d['d_end_m'], d['f_end_share']):.0f} N/m", flush=True)
            report(f"{option} (seed {seed}, {n} evals)", gs, train, valid, proto)
    print(f"# total {time.time() - t0:.0f} s", flush=True)


if __name__ == "__main__":
    main()
