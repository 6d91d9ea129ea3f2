"""`afsmc experiment paper`: the paper's Fig. 7-10 and Table V regenerated into a folder.

`afsmc_cli.main` calls `register(subparsers)`. The heavy modules are imported inside the handler so that
building the parser (every `afsmc` invocation) stays cheap.
"""

from __future__ import annotations

import shlex
import sys

DEFAULT_OUT = "out/paper"


def register(subparsers) -> None:
    p = subparsers.add_parser("experiment", help="regenerate published results with this implementation")
    sub = p.add_subparsers(dest="experiment", required=True, metavar="{paper}")
    q = sub.add_parser(
        "paper",
        help="the paper's Fig. 7-10 and Table V: PNGs + report.md + results.json",
        description="Passive vs SMC vs AFSMC on the paper's scenarios; see docs/experiments.md.",
    )
    q.add_argument("--out", default=DEFAULT_OUT, help=f"output folder (default {DEFAULT_OUT})")
    q.add_argument("--gains-afsmc", default=None, metavar="FILE",
                   help="AFSMC gain file (default: the project's default AFSMC gains, gains/tuned_afsmc.json; "
                        "add --compare-with gains/paper_table_iv.json for the paper's Table IV beside it)")
    q.add_argument("--gains-smc", default=None, metavar="FILE", help="SMC gain file (default gains/smc_default.json)")
    q.add_argument("--compare-with", default=None, metavar="FILE",
                   help="a second AFSMC gain file, run side by side with --gains-afsmc in every table and figure")
    q.add_argument("--duration", type=float, default=None, help="seconds per run (default 10; 3 with --quick)")
    q.add_argument("--seed", type=int, default=0, help="road seed (default 0)")
    q.add_argument("--speed", type=float, default=None, help="vehicle speed, m/s (default 20)")
    q.add_argument("--road", default=None, help="road of Fig. 7-10 (default random:0.04, the middle of Table V's range)")
    q.add_argument("--extra-seeds", type=int, default=None, metavar="K",
                   help="also rerun Table V's costs on seeds seed+1 .. seed+K for the seed spread (default 4; 0 with --quick)")
    q.add_argument("--quick", action="store_true", help="short runs and two amplitudes (0.01, 0.07 m): a smoke test")
    q.set_defaults(func=cmd_paper)


def _command_line(args) -> str:
    parts = ["afsmc", "experiment", "paper"]
    for opt in ("out", "gains_afsmc", "gains_smc", "compare_with", "duration", "seed", "speed", "road", "extra_seeds"):
        v = getattr(args, opt)
        if v is not None and not (opt == "out" and v == DEFAULT_OUT) and not (opt == "seed" and v == 0):
            parts += [f"--{opt.replace('_', '-')}", f"{v:g}" if isinstance(v, float) else str(v)]
    if args.quick:
        parts.append("--quick")
    return shlex.join(parts)


def cmd_paper(args) -> int:
    from pathlib import Path

    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
    from rich.table import Table

    from studies.experiments import paper

    duration = args.duration if args.duration is not None else (
        paper.QUICK_DURATION_S if args.quick else paper.DEFAULT_DURATION_S)
    cfg = paper.PaperConfig(
        out_dir=Path(args.out),
        duration_s=duration,
        speed_mps=args.speed if args.speed is not None else paper.DEFAULT_SPEED_MPS,
        seed=args.seed,
        road=args.road if args.road is not None else paper.DEFAULT_ROAD,
        amplitudes_m=paper.QUICK_AMPLITUDES_M if args.quick else paper.AMPLITUDES_M,
        arms=paper.make_arms(args.gains_afsmc, args.gains_smc, args.compare_with),
        quick=args.quick,
        command=_command_line(args),
        extra_seeds=args.extra_seeds if args.extra_seeds is not None else (0 if args.quick else paper.DEFAULT_EXTRA_SEEDS),
    )
    console = Console(stderr=True)
    with Progress(
        TextColumn("{task.description:<34}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
        console=console, transient=False,
    ) as bar:
        task = bar.add_task("paper experiment", total=paper.count_steps(cfg))

        def step(desc: str) -> None:
            bar.update(task, advance=1, description=desc[:34])

        res = paper.run_paper(cfg, progress=step)

    table = Table(title=f"Table V cost (m^2), N = {cfg.n_samples} samples per run")
    table.add_column("A (m)")
    for arm in cfg.arms:
        table.add_column(arm.label, justify="right")
        table.add_column(f"paper {paper.PAPER_LABELS[arm.controller]}" if arm is paper.primary_arms(cfg)[arm.controller]
                         else "", justify="right")
    for a in cfg.amplitudes_m:
        i = paper.AMPLITUDES_M.index(a) if a in paper.AMPLITUDES_M else None
        cells = []
        for arm in cfg.arms:
            cells.append(paper.fmt(res.table_v[arm.label][a].cost, 4))
            primary = arm is paper.primary_arms(cfg)[arm.controller]
            cells.append(paper.PAPER_TABLE_V[arm.controller][i] if primary and i is not None else "")
        table.add_row(f"{a:g}", *cells)
    Console().print(table)
    a = paper.comfort_amplitude(cfg)
    ratios = paper.comfort_ratios(res, a)
    comfort = Table(title=f"ISO 2631-1 comfort on random:{a:g}, ratios to passive (< 1: better); report.md has all")
    cols = (("heave_wk_rms", "heave Wk"), ("roll_w_rms", "roll We"), ("pitch_w_rms", "pitch We"),
            ("tyre_load_rms_n", "tyre load"), ("travel_max_m", "travel peak"), ("cost_tableV", "Table V cost"),
            ("cost1", "cost1"))
    comfort.add_column("controller", no_wrap=True)
    for _, name in cols:
        comfort.add_column(name, justify="right")
    for label, r in list(ratios.items())[1:]:
        comfort.add_row(label, *(paper.fmt(r[k], 3) for k, _ in cols))
    Console().print(comfort)
    print(f"wrote {res.report} and {len(res.files) - 1} other files in {cfg.out_dir}", file=sys.stdout)
    return 0
