"""The paper experiments' figures: Fig. 7-10 acceleration overlays and the Table V cost and comfort plots."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from plant import metrics
from plant.params import CORNERS
from .scenarios import AMPLITUDES_M, COMFORT_PNG, COST_PNG, PAPER_LABELS, PAPER_TABLE_V, ProgressFn, SCENARIOS
from .runs import PaperResults



def figure_accelerations(runs: list[tuple[str, object]], title: str | None = None):
    """Corner accelerations Z1''..Z4'' (laid out as seen from above), heave (raw and Wk), roll
    and pitch accelerations, runs overlaid."""
    from matplotlib.figure import Figure

    panel = {0: (0, 0), 1: (0, 1), 3: (1, 0), 2: (1, 1)}
    fig = Figure(figsize=(11.0, 11.0), layout="constrained")
    axes = fig.subplots(4, 2, sharex=True)
    for i, (name, run) in enumerate(runs):
        t = run.t
        # Earlier runs on top: the actuated ones chatter and would hide the smooth passive trace.
        kw = dict(lw=0.8, label=name, zorder=len(runs) - i)
        for j, (r, c) in panel.items():
            axes[r, c].plot(t, run.Z_dd[:, j], **kw)
        axes[2, 0].plot(t, run.Zc_dd, **kw)
        axes[2, 1].plot(t, metrics.wk_filter(run.Zc_dd, 1.0 / run.dt_s), **kw)
        axes[3, 0].plot(t, run.roll_dd, **kw)
        axes[3, 1].plot(t, run.pitch_dd, **kw)
    for j, (r, c) in panel.items():
        axes[r, c].set_ylabel(f"Z{j + 1}'' {CORNERS[j]} [m/s^2]")
    axes[2, 0].set_ylabel("heave Zc'' [m/s^2]")
    axes[2, 1].set_ylabel("heave Zc'', ISO 2631 Wk [m/s^2]")
    axes[3, 0].set_ylabel("roll'' [rad/s^2]")
    axes[3, 1].set_ylabel("pitch'' [rad/s^2]")
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
    for ax in axes[3]:
        ax.set_xlabel("t [s]")
    axes[0, 0].legend(loc="upper right", fontsize="small")
    if title:
        fig.suptitle(title)
    return fig


def _save(fig, path: Path) -> Path:
    from plant.plots import save_figure

    return save_figure(fig, path, dpi=110)


def _arm_color(i: int) -> str:
    # Same colour per arm in every figure: plot_run draws its runs in colour-cycle order.
    return f"C{i}"


def write_figures(res: PaperResults, step: ProgressFn) -> None:
    from plant.plots import figure_run

    cfg = res.config
    for sc in SCENARIOS:
        ok = [(r.label, r.result) for r in res.scenarios[sc.name] if r.result is not None]
        title = f"{sc.paper}: road {cfg.road}, {sc.caption} ({cfg.speed_mps:g} m/s, seed {cfg.seed})"
        for png, kind in ((sc.displacement_png, "disp"), (sc.acceleration_png, "acc")):
            if ok:
                if kind == "disp":
                    fig = figure_run(ok[0][1], title, overlays=ok[1:], label=ok[0][0])
                else:
                    fig = figure_accelerations(ok, title)
                res.files.append(_save(fig, cfg.out_dir / png))
            step(f"figure {png}")
    res.files.append(_save(_figure_cost(res), cfg.out_dir / COST_PNG))
    step(f"figure {COST_PNG}")
    res.files.append(_save(_figure_comfort(res), cfg.out_dir / COMFORT_PNG))
    step(f"figure {COMFORT_PNG}")


def _figure_cost(res: PaperResults):
    from matplotlib.figure import Figure

    cfg = res.config
    fig = Figure(figsize=(8.0, 5.5), layout="constrained")
    ax = fig.subplots()
    amps = np.array(cfg.amplitudes_m)
    for i, arm in enumerate(cfg.arms):
        c = np.array([res.table_v[arm.label][a].cost for a in cfg.amplitudes_m])
        ok = np.isfinite(c) & (c > 0)
        ax.semilogy(amps[ok] * 1e3, c[ok], "o-", color=_arm_color(i), label=f"{arm.label} (this implementation)")
    primary = {"passive": 0, "smc": 1, "afsmc": 2}
    pa = np.array(AMPLITUDES_M) * 1e3
    for key, idx in primary.items():
        vals = [float(s) for s in PAPER_TABLE_V[key]]
        ax.semilogy(pa, vals, "x--", color=_arm_color(idx), alpha=0.8, label=f"{PAPER_LABELS[key]} (paper Table V)")
    base = res.table_v[cfg.arms[0].label][cfg.amplitudes_m[0]].cost
    if math.isfinite(base) and base > 0:
        # What a linear plant on a road scaled by A gives, anchored at our first passive point.
        ax.semilogy(pa, base * (pa / pa[0]) ** 2, ":", color="0.5", label="passive x (A/A0)^2")
    ax.set_xlabel("road amplitude A [mm]  (random:A)")
    ax.set_ylabel("Table V cost  sum_i sum_j Zij^2  [m^2]")
    ax.set_title(f"Table V: {cfg.n_samples} samples per run here; the paper's N is unknown")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize="small")
    return fig


def _figure_comfort(res: PaperResults):
    from matplotlib.figure import Figure

    cfg = res.config
    fig = Figure(figsize=(11.0, 4.5), layout="constrained")
    ax_wk, ax_tr = fig.subplots(1, 2)
    amps = np.array(cfg.amplitudes_m) * 1e3
    for i, arm in enumerate(cfg.arms):
        row = res.table_v[arm.label]
        wk = np.array([row[a].wk_rms for a in cfg.amplitudes_m])
        tr = np.array([row[a].travel_max_m for a in cfg.amplitudes_m]) * 1e3
        ax_wk.plot(amps, wk, "o-", color=_arm_color(i), label=arm.label)
        ax_tr.plot(amps, tr, "o-", color=_arm_color(i), label=arm.label)
    ax_wk.set_ylabel("heave acceleration, ISO 2631 Wk RMS [m/s^2]")
    ax_tr.set_ylabel("suspension travel peak max|Z - W| [mm]")
    for ax in (ax_wk, ax_tr):
        ax.set_xlabel("road amplitude A [mm]")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize="small")
    fig.suptitle("Table V roads: comfort and suspension travel (not in the paper)")
    return fig
