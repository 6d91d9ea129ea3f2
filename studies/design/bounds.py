"""What bounds the outer laws (issue 12), with the ideal force actuator (the outer law alone).

    python -m studies.design.bounds [sensitivity] [bands] [afsmc]

1. sensitivity: the shipped skyhook and LQR on the comfort training roads, each parameter x0.5 and
   x2 (c_rel, c_ground -500 / +1000 N s/m), with the objective's parts and the binding constraint.
2. bands: the wheel-hop invariant point. For a force acting between body and wheel, the body's
   acceleration response to the road at w = sqrt(kt / mu) (10.5 Hz front, 11.2 Hz rear) does not
   depend on the force (Hedrick & Butsuen 1990, quarter car). Wk-weighted heave PSD ratios active /
   passive per band on a held-out road show how much of Wk is out of any law's reach.
3. afsmc: the AFSMC law's structure. Fd = Msj (-(c + mu) Z' - c mu Z - a): its skyhook damping
   Msj (c + mu) comes with a spring to absolute height Msj c mu >= Msj (c + mu - 1) (c, mu >= 1).
   The scan runs the AFSMC (gamma = 0 and 1) and a heave skyhook of the same damping per corner
   without the spring, on the training roads: what the spring costs.
"""

from __future__ import annotations

import json
import sys

import numpy as np
import scipy.signal

from closedloop.evaluate import EV_INDEX, evaluate_batch
from closedloop.loop import run_closed_loop
from firmware_model import outer_laws as ol
from firmware_model.gains import G_C, G_GAMMA, G_MU, GAINS_DIR, load_gains
from plant import comfort
from plant.params import VehicleParams
from plant.sim import make_excitation, simulate
from studies.tuning.force_params import ForceParams
from studies.tuning.problem import COMFORT_TRAINING, RoadSet, get_protocol, road_scores
from firmware_model.config import ControllerConfig

OBJ = get_protocol("comfort").report_objective


def _scores(rs: RoadSet, controller: str, gains, **kw):
    tab = evaluate_batch(rs.vehicle, rs.batch, controller, gains, actuator="ideal", **kw).table
    return tab, road_scores(tab, rs.passive, OBJ)


def sensitivity(v: VehicleParams, rs: RoadSet) -> None:
    fp = ForceParams("skyhook", v)
    sky = json.loads((GAINS_DIR / "skyhook.json").read_text())["params"]
    base = {c.name: sky[c.name] for c in fp.coords}
    variants = [("tuned", base)]
    for k, val in base.items():
        for fac in (0.5, 2.0):
            if k in ("c_rel_ns_per_m", "c_ground_ns_per_m"):
                new = max(val + (fac - 1.0) * 1000.0, 0.0 if k == "c_ground_ns_per_m" else -1e5)
                tag = "-500" if fac < 1 else "+1000"
            else:
                new, tag = val * fac, "x0.5" if fac < 1 else "x2"
            variants.append((f"{k} {tag}", {**base, k: new}))
    laws = np.stack([ol.skyhook_params(**fp.sky_dict(p)) for _, p in variants])
    tab, br = _scores(rs, "skyhook", laws)
    lim = np.maximum(OBJ.travel_limit_m, rs.passive[:, EV_INDEX["travel_max_m"]])
    print("| skyhook variant | J | comfort | Wk | roll | pitch | tyre max | travel/limit max | feasible |")
    print("|" + "---|" * 9)
    for i, (name, _) in enumerate(variants):
        print(f"| {name} | {br.score[i].mean():.3f} | {br.comfort[i].mean():.3f} | {br.heave_n[i].mean():.3f} | "
              f"{br.roll_n[i].mean():.3f} | {br.pitch_n[i].mean():.3f} | {br.tyre_n[i].max():.3f} | "
              f"{np.max(tab[i, :, EV_INDEX['travel_max_m']] / lim):.3f} | {int(br.feasible[i].sum())}/{len(rs.cases)} |")


def invariant_bands(v: VehicleParams) -> None:
    ex = make_excitation("iso8608:C", None, duration_s=20.0, speed_mps=20.0, seed=777, vehicle=v)
    fs = 1000.0

    def psd(res):
        w = comfort.weighted(res.Zc_dd, "Wk", fs)
        return scipy.signal.welch(w[2000:], fs=fs, nperseg=4096)

    f, pp = psd(simulate(v, ex))
    bands = ((0.5, 2.0), (2.0, 5.0), (5.0, 8.0), (8.0, 13.0), (13.0, 30.0))
    share = [np.sum(pp[(f >= lo) & (f < hi)]) / np.sum(pp[(f >= 0.5) & (f < 30)]) for lo, hi in bands]
    print("\nWk heave power, iso8608:C 20 m/s 20 s (seed 777): passive share per band, active/passive RMS per band")
    print("| band Hz | " + " | ".join(f"{lo:g}-{hi:g}" for lo, hi in bands) + " | total |")
    print("|" + "---|" * (len(bands) + 2))
    print("| passive share of Wk power | " + " | ".join(f"{s:.2f}" for s in share) + " | 1 |")
    for name in ("afsmc-force", "skyhook", "lqr"):
        _, pa = psd(run_closed_loop(v, ex, name, actuator="ideal"))
        rat = [np.sqrt(np.sum(pa[(f >= lo) & (f < hi)]) / np.sum(pp[(f >= lo) & (f < hi)])) for lo, hi in bands]
        tot = np.sqrt(np.sum(pa[(f >= 0.5) & (f < 30)]) / np.sum(pp[(f >= 0.5) & (f < 30)]))
        print(f"| {name} | " + " | ".join(f"{x:.2f}" for x in rat) + f" | {tot:.3f} |")
    hop = np.sqrt(v.tyre_stiffness_n_per_m / np.array([v.unsprung_front_kg, v.unsprung_rear_kg])) / (2 * np.pi)
    print(f"invariant points sqrt(kt/mu): front {hop[0]:.1f} Hz, rear {hop[1]:.1f} Hz")


def afsmc_structure(v: VehicleParams, rs: RoadSet) -> None:
    """AFSMC at damping D = c + mu (c = 1, the least spring the bounds allow, and c = mu) against a
    pure heave skyhook of the same per-corner damping Msj D (no spring), ideal actuator."""
    base = load_gains(GAINS_DIR / "afsmc_inner_loop.json").to_array()
    msj = v.sprung_mass_kg / 4.0
    rows = []
    for d in (2.0, 4.0, 8.0, 14.0, 20.0):
        for label, c, mu, gam in (("c=1", 1.0, d - 1.0, 0.0), ("c=mu", d / 2, d / 2, 0.0), ("c=1 gamma=1", 1.0, d - 1.0, 1.0)):
            if not (1.0 <= c <= 10.0 and 1.0 <= mu <= 10.0):
                continue
            g = base.copy()
            g[:, G_C], g[:, G_MU], g[:, G_GAMMA] = c, mu, gam
            rows.append((f"AFSMC D={d:g} {label}", "afsmc-force", g[None], f"{msj * c * mu:.0f}"))
        sky = ol.skyhook_params(c_heave_ns_per_m=4 * msj * d, c_roll_nms_per_rad=0.0, c_pitch_nms_per_rad=0.0,
                                f_max_n=v.peak_actuator_force_n)  # fmt: skip
        rows.append((f"heave skyhook 4 Msj D, D={d:g}", "skyhook", sky[None], "0"))
    print("\n| law (ideal actuator, training roads) | spring to height N/m | J | Wk | roll | pitch | tyre max | feasible |")
    print("|" + "---|" * 8)
    for label, ctrl, g, spring in rows:
        _, br = _scores(rs, ctrl, g)
        print(f"| {label} | {spring} | {br.score[0].mean():.3f} | {br.heave_n[0].mean():.3f} | {br.roll_n[0].mean():.3f} | "
              f"{br.pitch_n[0].mean():.3f} | {br.tyre_n[0].max():.3f} | {int(br.feasible[0].sum())}/{len(rs.cases)} |")


def main(argv=None) -> int:
    which = set(argv if argv is not None else sys.argv[1:]) or {"sensitivity", "bands", "afsmc"}
    v = VehicleParams()
    rs = RoadSet(COMFORT_TRAINING, v, ControllerConfig()) if which & {"sensitivity", "afsmc"} else None
    if "sensitivity" in which:
        sensitivity(v, rs)
    if "bands" in which:
        invariant_bands(v)
    if "afsmc" in which:
        afsmc_structure(v, rs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
