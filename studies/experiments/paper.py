"""Regenerate the paper's results (section V Fig. 7-10, section VI Table V) with this implementation.

`run_paper(PaperConfig(...))` simulates passive, SMC and one or more AFSMC gain sets, writes PNGs,
`report.md` (tables next to the paper's printed numbers, and a written comparison) and
`results.json` into `out_dir`. What the runs are and why: docs/experiments.md.

Table V costs come from the batch evaluator (`closedloop.evaluate.evaluate_batch`, both cores); every
cell is also run once through `run_closed_loop` for ISO 2631 Wk comfort, and the two costs are
cross-checked in the report (they run the same kernels, so a difference would be a bug).

One responsibility per module: `scenarios` (what is run), `runs` (running it), `figures`, `report`.
This module is their public face.
"""

from .figures import figure_accelerations, write_figures  # noqa: F401
from .report import comfort_amplitude, comfort_ratios, comparison, fmt, loglog_slope, primary_arms, render_report, write_json, write_report  # noqa: F401
from .runs import Cell, PaperResults, Run, count_steps, simulate_paper  # noqa: F401
from .scenarios import *  # noqa: F401,F403
from .scenarios import Arm, PaperConfig, ProgressFn, Scenario, make_arms  # noqa: F401


def run_paper(cfg: PaperConfig, progress: ProgressFn | None = None) -> PaperResults:
    """Run everything and write the folder; `progress(description)` is called after each step."""
    step = progress or (lambda _d: None)
    results = simulate_paper(cfg, step)
    write_figures(results, step)
    results.report = write_report(results)
    results.files.append(write_json(results))
    step("report")
    # The trajectories are only needed for the figures; do not hold ~MBs per run afterwards.
    for runs in results.scenarios.values():
        for r in runs:
            r.result = None
    return results
