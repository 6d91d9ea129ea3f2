"""`afsmc tune`: ABC tuning of the AFSMC or SMC gains on the suspension problem (docs/tuning.md).

`afsmc_cli.main` calls `register(subparsers)`. Heavy imports happen inside the handler.

Outputs (studies.tuning.run): the gain file, its ABC history JSON and a convergence plot.
Checkpoint: `--checkpoint FILE` (kept), else `<out stem>.checkpoint.json` (removed after success).
"""

from __future__ import annotations

import shlex
from pathlib import Path

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from studies.tuning.run import TuneOutcome

# Literal copies of studies.tuning.problem.PROTOCOLS / TUNABLE and studies.tuning.run.OPTIMISERS
# (importing those modules would load numpy and the numba evaluator on every `afsmc` start, --help
# included); tests/test_tuning_problem.py and tests/test_cli.py hold them equal.
PROTOCOL_NAMES = ("paper", "comfort", "comfort-quick", "quick")
TUNABLE = ("smc", "afsmc", "afsmc-force", "afsmc-eq", "skyhook", "lqr")
MODE_NAMES = ("per-corner", "shared")
OPTIMISER_NAMES = ("abc", "cma")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "tune",
        help="tune AFSMC or SMC gains with the artificial bee colony (docs/tuning.md)",
        description="ABC on the suspension problem; writes a gain file, its convergence history and a plot.",
    )
    p.add_argument("--controller", choices=TUNABLE, default="afsmc",
                   help="default afsmc; the force family (afsmc-force, skyhook, lqr) with --protocol comfort")
    p.add_argument("--protocol", choices=PROTOCOL_NAMES, default="paper",
                   help="paper: SN 50, 50 cycles, the documented roads; comfort: ISO 2631-1 comfort (issue 12); "
                        "quick: a tiny budget (tests)")
    p.add_argument("--optimiser", choices=OPTIMISER_NAMES, default="abc", help="abc (default) or cma (CMA-ES)")
    p.add_argument("--max-evals", type=int, default=None, help="evaluation budget (cma: default the ABC budget)")
    p.add_argument("--n-food", type=int, default=None, help="ABC SN (default: the protocol's)")
    p.add_argument("--cycles", type=int, default=None, help="ABC cycles (default: the protocol's)")
    p.add_argument("--abc-mr", type=float, default=None, metavar="MR",
                   help="ABC option: modification rate (Akay & Karaboga 2012), each coordinate moves with prob. MR")
    p.add_argument("--abc-gbest", type=float, default=None, metavar="C",
                   help="ABC option: gbest-guided move (Zhu & Kwong 2010), psi ~ U[0, C] (C = 1.5 there)")
    p.add_argument("--margin", type=float, default=None,
                   help="comfort protocols: training margin on every constraint (default the protocol's 0.15)")
    p.add_argument("--actuator", choices=("hydraulic", "ideal"), default="hydraulic",
                   help="force family: through the hydraulic inner loop (default) or an ideal actuator")
    p.add_argument("--out", required=True, help="gain file to write (.json)")
    p.add_argument("--seed", type=int, default=0, help="ABC seed (default 0)")
    p.add_argument("--mode", choices=MODE_NAMES, default="per-corner",
                   help="per-corner: 32 parameters; shared: one set of 8 for all corners")
    p.add_argument("--checkpoint", default=None, metavar="FILE",
                   help="ABC checkpoint (default <out stem>.checkpoint.json, removed after success)")
    p.add_argument("--resume", action="store_true", help="continue the run in the checkpoint")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--force", action="store_true", help="replace an existing result at --out")
    p.set_defaults(func=cmd_tune)


def summary_table(outcome: TuneOutcome):
    from rich.table import Table

    t = Table(title=f"afsmc tune {outcome.controller}: protocol {outcome.protocol.name}, seed {outcome.seed}, "
                    f"{outcome.result.n_evals} evaluations. Costs / passive's on each road (passive = 1)")
    for col in ("arm", "train J", "c1", "c2", "valid J", "c1", "c2", "pen", "div"):
        t.add_column(col, justify="left" if col == "arm" else "right")
    for label, a in outcome.arms.items():
        tr, va = a["training"], a["validation"]
        t.add_row(label, f"{tr['cost']:.4g}", f"{tr['cost1_n']:.3f}", f"{tr['cost2_n']:.3f}", f"{va['cost']:.4g}",
                  f"{va['cost1_n']:.3f}", f"{va['cost2_n']:.3f}", f"{va['penalty']:.3g}", str(va["diverged_roads"]))
    t.caption = ("J = objective (docs/tuning.md), c1/c2 = mean normalised cost1/cost2, "
                 "pen = mean validation penalty, div = diverged validation roads")
    return t


def cmd_tune(args) -> int:
    from rich.console import Console

    from afsmc_common import ConfigError
    from studies.tuning.run import check_outputs, run_tuning, write_outputs

    out = Path(args.out)
    if out.suffix != ".json":
        raise ConfigError(f"--out {args.out!r} must be a .json file")
    if args.seed < 0:
        raise ConfigError(f"--seed {args.seed} must be >= 0")
    paths = check_outputs(out, args.force)  # before the run: refusing afterwards would waste it
    explicit = args.checkpoint is not None
    ckpt = Path(args.checkpoint) if explicit else paths["checkpoint"]
    if args.resume and not ckpt.exists():
        raise ConfigError(f"--resume: checkpoint {ckpt} does not exist")
    if not args.resume and ckpt.exists():
        raise ConfigError(f"checkpoint {ckpt} exists; pass --resume to continue it or remove it")
    if args.resume:
        import json

        try:
            json.loads(ckpt.read_text())
        except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
            raise ConfigError(f"--resume: checkpoint {ckpt} is damaged (not JSON: {exc}); remove it to start afresh") from None
    ckpt.parent.mkdir(parents=True, exist_ok=True)
    cmd = (f"afsmc tune --controller {args.controller} --protocol {args.protocol} --seed {args.seed} "
           f"--mode {args.mode} --optimiser {args.optimiser} --actuator {args.actuator} --out {shlex.quote(args.out)}"
           + (f" --max-evals {args.max_evals}" if args.max_evals is not None else "")
           + (f" --n-food {args.n_food}" if args.n_food is not None else "") + (f" --cycles {args.cycles}" if args.cycles is not None else "")
           + (f" --margin {args.margin}" if args.margin is not None else "")
           + (f" --abc-mr {args.abc_mr}" if args.abc_mr is not None else "") + (f" --abc-gbest {args.abc_gbest}" if args.abc_gbest is not None else ""))
    outcome = run_tuning(
        args.controller, args.protocol, seed=args.seed, mode=args.mode, checkpoint=ckpt, resume=args.resume,
        progress=not args.no_progress, command=cmd, optimiser=args.optimiser, max_evals=args.max_evals,
        n_food=args.n_food, cycles=args.cycles, actuator=args.actuator, modification_rate=args.abc_mr,
        gbest_c=args.abc_gbest, margin=args.margin,
    )
    written = write_outputs(outcome, out, force=args.force)
    if not explicit:
        ckpt.unlink(missing_ok=True)
    console = Console()
    console.print(summary_table(outcome))
    tm = outcome.timing
    console.print(f"wall {tm['wall_s']:.1f} s, {tm['evaluations_per_s']:.1f} evaluations/s, "
                  f"{100 * tm['outside_sim_share_of_optimise']:.1f} % of the optimisation outside the simulations")
    for key in ("gains", "history", "plot"):
        console.print(f"wrote {written[key]}")
    return 0
