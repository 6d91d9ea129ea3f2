"""Set one inner-loop gain of a force-family gain file on every corner, re-score the file on the
protocol it was tuned on, and record the change in its provenance (`amendments`).

    python scripts/set_inner_gain.py gains/afsmc_eq.json ks 20 --why "..."

The tuner's own record (command, parameters, its scores) stays as it was, under the amendment's
`before`; `cost`, `cost_validation` and the tuned arm's `scores` become the amended file's, scored
exactly as `afsmc tune` scores its result (studies.tuning.problem.score_arm, training objective
with its margin, validation without). Used once so far: afsmc-eq's spool-loop gain ks 15 -> 20
(docs/controller.md, "Spool-loop gain raised after tuning").
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from firmware_model.gains import CORNER_NAMES, InnerGains, load_gains
from studies.tuning.amend import amend_gain_file


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("path", type=Path)
    ap.add_argument("name", choices=InnerGains.keys())
    ap.add_argument("value", type=float)
    ap.add_argument("--why", required=True)
    args = ap.parse_args(argv)
    gs = load_gains(args.path)
    if gs.inner is None:
        raise SystemExit(f"{args.path}: no inner block")
    controller = "afsmc-eq" if gs.equivalent is not None else "afsmc-force"
    old = [dict(g.to_dict()) for g in gs.inner]
    new = [InnerGains.from_dict({**d, args.name: args.value}, n) for n, d in zip(CORNER_NAMES, old)]
    amended = gs.with_inner(tuple(new))
    scores, record = amend_gain_file(
        args.path, gs, amended, controller,
        change=f"inner {args.name}: {sorted({d[args.name] for d in old})} -> {args.value} on every corner",
        why=args.why,
        command="python scripts/set_inner_gain.py " + " ".join([str(args.path), args.name, repr(args.value), "--why", "..."]))
    print(json.dumps({"training": {k: scores["training"][k] for k in ("cost", "comfort", "tyre_n_max", "saturation_max")},
                      "validation": {k: scores["validation"][k] for k in ("cost", "comfort", "tyre_n_max", "saturation_max")},
                      "before": {"cost": record["before"]["cost"], "cost_validation": record["before"]["cost_validation"]}},
                     indent=1))


if __name__ == "__main__":
    main()
