"""Set afsmc-eq's soft end stop (EquivalentGains d_end_m, k_end_n_per_m) per axle in a gain file,
re-score the file on the protocol it was tuned on, and record the change in its provenance
(`amendments`), as scripts/set_inner_gain.py does for an inner gain.

    python scripts/set_end_stop.py gains/afsmc_eq.json --front 0.05,120000 --rear 0.06,60000 --why "..."
"""

from __future__ import annotations

import argparse
import datetime
import json
from pathlib import Path

from afsmc_common import code_version
from firmware_model.config import ControllerConfig
from firmware_model.gains import CORNER_NAMES, EquivalentGains, GainSet, load_gains, save_gains
from plant.params import VehicleParams
from studies.tuning.problem import RoadSet, get_protocol, score_arm


def _pair(text: str) -> tuple[float, float]:
    d, k = (float(x) for x in text.split(","))
    return d, k


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("path", type=Path)
    ap.add_argument("--front", type=_pair, required=True, help="d_end_m,k_end_n_per_m of FL and FR")
    ap.add_argument("--rear", type=_pair, required=True, help="d_end_m,k_end_n_per_m of RR and RL")
    ap.add_argument("--why", required=True)
    args = ap.parse_args(argv)
    gs = load_gains(args.path)
    if gs.equivalent is None:
        raise SystemExit(f"{args.path}: no equivalent block")
    prov = dict(gs.provenance)
    label = "tuned (afsmc-eq)"
    old = [g.to_dict() for g in gs.equivalent]
    new = tuple(EquivalentGains.from_dict({**d, "d_end_m": (args.front if n in ("FL", "FR") else args.rear)[0],
                                           "k_end_n_per_m": (args.front if n in ("FL", "FR") else args.rear)[1]}, n)
                for n, d in zip(CORNER_NAMES, old))
    amended = gs.with_equivalent(new)
    proto = get_protocol(prov["protocol"])
    vehicle, config = VehicleParams(), ControllerConfig()
    scores = {"training": score_arm(RoadSet(proto.training, vehicle, config), "afsmc-eq", amended, proto.objective),
              "validation": score_arm(RoadSet(proto.validation, vehicle, config), "afsmc-eq", amended,
                                      proto.report_objective)}
    before = {(d.get("d_end_m", 0.1), d.get("k_end_n_per_m", 0.0)) for d in old}
    record = {
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "change": f"equivalent end stop (d_end_m, k_end_n_per_m): {sorted(before)} -> front {args.front}, rear {args.rear}",
        "why": args.why,
        "command": "python scripts/set_end_stop.py " + " ".join([str(args.path), "--front", ",".join(map(repr, args.front)),
                                                               "--rear", ",".join(map(repr, args.rear)), "--why", "..."]),
        "code_version": code_version(),
        "before": {"cost": prov.get("cost"), "cost_validation": prov.get("cost_validation"),
                   "scores": prov["scores"].get(label)},
    }
    prov["scores"] = {**prov["scores"], label: scores}
    prov["cost"] = scores["training"]["cost"]
    prov["cost_validation"] = scores["validation"]["cost"]
    prov["amendments"] = list(prov.get("amendments", [])) + [record]
    save_gains(GainSet(amended.controller, amended.corners, prov, amended.inner, amended.equivalent), args.path)
    print(json.dumps({k: {m: scores[k][m] for m in ("cost", "comfort", "travel_max_m", "tyre_n_max", "saturation_max")}
                      for k in scores}, indent=1))


if __name__ == "__main__":
    main()
