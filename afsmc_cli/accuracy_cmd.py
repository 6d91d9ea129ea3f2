"""`afsmc accuracy [--out DIR] [--quick]`: fixed-point vs float report (docs/accuracy.md).

Writes DIR/accuracy.md, DIR/accuracy.json and PNGs (budget, closed-loop trajectories, sweep).
`afsmc_cli.main` calls `register(subparsers)`; the handler returns 0 when every check passes, 1 when a
range, budget or closed-loop check fails (the report says which).
"""

from __future__ import annotations

from pathlib import Path

DEFAULT_OUT = "out/accuracy"
EXIT_FAIL = 1


def register(subparsers) -> None:
    p = subparsers.add_parser("accuracy", help="fixed-point firmware model vs float reference: ranges, error "
                                               "budget, closed loop, word-length sweep")
    p.add_argument("--out", default=DEFAULT_OUT, metavar="DIR", help=f"output folder (default {DEFAULT_OUT})")
    p.add_argument("--quick", action="store_true", help="short runs (0.5 s) and a 3-point sweep")
    p.set_defaults(func=cmd_accuracy)


def cmd_accuracy(args) -> int:
    from studies.accuracy_report import run_report

    res = run_report(args.out, quick=args.quick)
    print(f"wrote {Path(args.out) / 'accuracy.md'}" + ("" if not res["fails"] else f"; {len(res['fails'])} checks failed"))
    return EXIT_FAIL if res["fails"] else 0
