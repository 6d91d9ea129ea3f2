"""`afsmc campaign run SPEC.toml --out DIR [--scheduler ADDRESS] [--workers N] [--limit N]` and
`afsmc campaign report DIR`.

Registered by the afsmc CLI through `add_parser(subparsers)` (alias `register`).
"""

from __future__ import annotations

import argparse


def cmd_run(args) -> int:
    from .engine import run_campaign
    from .spec import load_spec

    spec = load_spec(args.spec)
    s = run_campaign(
        spec, args.out, scheduler=args.scheduler, workers=args.workers, limit=args.limit,
        progress=not args.no_progress,
    )
    done = s["chunks"] - s["chunks_skipped"]
    print(f"campaign '{spec.name}': {s['runs']} runs in {s['chunks']} chunks ({s['chunks_skipped']} already done, "
          f"{done} run now in {s['elapsed_s']:.1f} s); results in {args.out}")
    return 0


def cmd_report(args) -> int:
    from .report import write_report

    md, png = write_report(args.dir)
    print(f"wrote {md}")
    print(f"wrote {png}")
    return 0


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("campaign", help="robustness campaigns on Dask (run, report)")
    sub = p.add_subparsers(dest="campaign_command", required=True)
    r = sub.add_parser("run", help="run or resume a campaign spec into DIR")
    r.add_argument("spec", help="campaign spec (TOML), e.g. campaigns/robustness.toml")
    r.add_argument("--out", required=True, help="results folder (rerunning the same command resumes)")
    r.add_argument("--scheduler", default=None, help="address of a running `dask scheduler`, e.g. tcp://127.0.0.1:8786 (default: a LocalCluster here)")
    r.add_argument("--workers", type=int, default=None, help="LocalCluster worker processes (default 2)")
    r.add_argument("--limit", type=int, default=None, help="only the first N samples of the spec (smoke runs)")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.set_defaults(func=cmd_run)
    q = sub.add_parser("report", help="write DIR/report.md and DIR/report_cdf.png")
    q.add_argument("dir", help="results folder of `afsmc campaign run`")
    q.set_defaults(func=cmd_report)
    return p


register = add_parser


def main(argv=None) -> int:
    """Stand-alone entry (python -m studies.campaign.cli ...), same one-line errors as afsmc."""
    import sys

    from plant.params import ConfigError

    parser = argparse.ArgumentParser(prog="afsmc")
    add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ConfigError, FileNotFoundError) as exc:
        print(f"afsmc {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
