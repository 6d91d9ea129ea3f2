"""Set afsmc-eq's soft end stop (EquivalentGains d_end_m, k_end_n_per_m) per axle in a gain file,
re-score the file on the protocol it was tuned on, and record the change in its provenance
(`amendments`), as scripts/set_inner_gain.py does for an inner gain.

    python scripts/set_end_stop.py gains/afsmc_eq.json --front 0.05,120000 --rear 0.06,60000 --why "..."
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from firmware_model.gains import CORNER_NAMES, EquivalentGains, load_gains
from studies.tuning.amend import amend_gain_file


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
    old = [g.to_dict() for g in gs.equivalent]
    new = tuple(EquivalentGains.from_dict({**d, "d_end_m": (args.front if n in ("FL", "FR") else args.rear)[0],
                                           "k_end_n_per_m": (args.front if n in ("FL", "FR") else args.rear)[1]}, n)
                for n, d in zip(CORNER_NAMES, old))
    amended = gs.with_equivalent(new)
    before = {(d.get("d_end_m", 0.1), d.get("k_end_n_per_m", 0.0)) for d in old}
    scores, _ = amend_gain_file(
        args.path, gs, amended, "afsmc-eq",
        change=f"equivalent end stop (d_end_m, k_end_n_per_m): {sorted(before)} -> front {args.front}, rear {args.rear}",
        why=args.why,
        command="python scripts/set_end_stop.py " + " ".join([str(args.path), "--front", ",".join(map(repr, args.front)),
                                                             "--rear", ",".join(map(repr, args.rear)), "--why", "..."]))
    print(json.dumps({k: {m: scores[k][m] for m in ("cost", "comfort", "travel_max_m", "tyre_n_max", "saturation_max")}
                      for k in scores}, indent=1))


if __name__ == "__main__":
    main()
