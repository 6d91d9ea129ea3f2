"""The fixed-point vs float report (docs/accuracy.md): DIR/accuracy.md, DIR/accuracy.json and PNGs
(budget, closed-loop trajectories, sweep) from the analyses in studies.accuracy.
`res["fails"]` lists every range, budget or closed-loop check that failed (empty: all pass).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

CL_TOL = 0.01  # closed-loop metrics within 1 % of the float reference


def _f(v, fmt=".3g"):
    return "inf" if isinstance(v, float) and math.isinf(v) else format(v, fmt)


def run_report(out_dir, quick: bool = False) -> dict:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from studies import accuracy as A

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    dur = 0.5 if quick else 2.0
    ks = (0, 4, 8) if quick else tuple(range(0, 9)) + (10, 12)
    t0 = time.perf_counter()
    res = {"quick": quick, "duration_s": dur}
    md = ["# Fixed-point firmware model vs float reference", "",
          f"Runs of {dur:g} s per scenario ({', '.join(f'{r}+{t}' for r, t in A.SCENARIOS)}), sensors through "
          "the CAN frames. Method: docs/accuracy.md.", ""]
    fails = []

    # 1. ranges
    ra = A.range_analysis(duration_s=dur)
    res["ranges"] = {g: rows for g, rows in ra["rows"].items()}
    res["range_runs"] = ra["runs"]
    md += ["## 1. Range analysis", "", "| run | error flags | saturations |", "|---|---|---|"]
    for r in ra["runs"]:
        sats = ", ".join(f"{k} {v}" for k, v in r["saturations"].items() if v) or "none"
        md.append(f"| {r['gains']} {r['road']}+{r['torque']} | {', '.join(r['flags']) or 'none'} | {sats} |")
        if r["flags"]:
            fails.append(f"error flags in {r['gains']} {r['road']}: {r['flags']}")
    for g, rows in ra["rows"].items():
        md += ["", f"### gains: {g}", "", "| signal | format | observed max | format max | margin bits | headroom |",
               "|---|---|---|---|---|---|"]
        for row in rows:
            sat = f" [SAT {row['saturating']}]" if row["saturating"] else ""
            md.append(f"| {row['signal']}{sat} | {row['format']} | {_f(row['observed_max'])} | {_f(row['format_max'])} "
                      f"| {_f(row['margin_bits'], '.2f')} | {row['headroom']:.4f} |")
            if row["observed_max"] > row["format_max"] or (row["margin_bits"] < 0):
                fails.append(f"range: {g} {row['signal']} exceeds {row['format']}")

    # 2. error budget
    md += ["", "## 2. Error budget (same sensors, per stage)", "",
           "Bound: per-sample propagation of the documented block errors; measured: max |fixed - float|.", ""]
    res["budget"] = {}
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, (gname, tr) in zip(axes, [("moderate", ra["traces"][0]), ("table_iv", ra["traces"][len(A.SCENARIOS)])]):
        b = A.budget(tr)
        rows = A.budget_rows(b)
        res["budget"][gname] = rows
        md += [f"### gains: {gname} ({A.SCENARIOS[0][0]}+{A.SCENARIOS[0][1]})", "",
               "| stage | bound max | bound median | measured max | max measured/bound | ok |", "|---|---|---|---|---|---|"]
        for r in rows:
            md.append(f"| {r['stage']} | {r['bound_max']:.3g} | {r['bound_median']:.3g} | {r['measured_max']:.3g} "
                      f"| {r['ratio_max']:.3f} | {'yes' if r['ok'] else 'NO'} |")
            if not r["ok"]:
                fails.append(f"budget: {gname} stage {r['stage']} measured above its bound")
        md.append("")
        xs = np.arange(len(rows))
        ax.bar(xs - 0.2, [r["bound_max"] for r in rows], 0.4, label="bound (max)")
        ax.bar(xs + 0.2, [r["measured_max"] for r in rows], 0.4, label="measured (max)")
        ax.set_xticks(xs, [r["stage"] for r in rows], rotation=45)
        ax.set_yscale("log")
        ax.set_title(f"error budget, {gname}")
        ax.legend()
    md += ["Block terms: " + "; ".join(f"{k} = {v if isinstance(v, tuple) else format(v, '.3g')}"
                                       for k, v in b["terms"].items()), ""]
    fig.tight_layout()
    fig.savefig(out / "budget.png", dpi=110)
    plt.close(fig)
    md += ["![budget](budget.png)", ""]

    # 3. closed loop
    md += ["## 3. Closed loop (fixed vs float, both through the CAN frames)", "",
           "| gains | scenario | cost1 rel | Table V rel | Wk RMS rel | max abs du V | max abs dZ m | max abs Z m | u saturated |",
           "|---|---|---|---|---|---|---|---|---|"]
    res["closed_loop"] = {}
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for gname, g in A.gain_sets().items():
        rows = A.closed_loop(g, duration_s=dur)
        for r in rows:
            md.append(f"| {gname} | {r['road']}+{r['torque']} | {r['cost1_rel']:+.2e} | {r['cost_tableV_rel']:+.2e} "
                      f"| {r['heave_acc_wk_rms_rel']:+.2e} | {r['du_max']:.3g} | {r['dZ_max']:.3g} | {r['Z_max']:.3g} "
                      f"| {r['u_sat_frac']:.0%} |")
            if gname == "moderate" and max(abs(r[m + "_rel"]) for m in A.CL_METRICS) > CL_TOL:
                fails.append(f"closed loop: {gname} {r['road']} metric beyond 1 %")
        rf, rx = rows[0].pop("_runs")
        for r in rows:
            r.pop("_runs", None)
        res["closed_loop"][gname] = rows
        t = np.arange(rf.u.shape[0]) * rf.dt_s
        axes[0].plot(t, rx.u[:, 0] - rf.u[:, 0], label=f"{gname}: u fixed - float, FL")
        axes[1].plot(t, rx.Z[:, 0] - rf.Z[:, 0], label=f"{gname}: Z fixed - float, FL")
    for ax in axes:
        ax.legend()
        ax.grid(True)
    axes[1].set_xlabel("t, s")
    fig.tight_layout()
    fig.savefig(out / "closed_loop.png", dpi=110)
    plt.close(fig)
    md += ["", "![closed loop](closed_loop.png)", ""]

    # 4. sweep
    sw = A.wordlength_sweep(A.MODERATE, ks=ks, duration_s=dur)
    res["sweep"] = sw
    md += ["## 4. Word-length sweep (moderate gains; k fraction bits removed from every main-chain signal)", "",
           "| k | e | Fd | u | cost1 worst rel | Table V worst rel | Wk worst rel | max abs du V |", "|---|---|---|---|---|---|---|---|"]
    for r in sw:
        tag = " (default)" if r["k"] == 0 else ""
        md.append(f"| {r['k']}{tag} | {r['e_fmt']} | {r['fd_fmt']} | {r['u_fmt']} | {r['cost1_worst_rel']:+.2e} "
                  f"| {r['cost_tableV_worst_rel']:+.2e} | {r['heave_acc_wk_rms_worst_rel']:+.2e} | {r['du_max']:.3g} |")
    fig, ax = plt.subplots(figsize=(7, 4))
    kk = [r["k"] for r in sw]
    for m, lab in (("cost1", "cost1"), ("cost_tableV", "Table V"), ("heave_acc_wk_rms", "Wk RMS")):
        ax.semilogy(kk, [max(abs(r[m + "_worst_rel"]), 1e-9) for r in sw], "o-", label=lab)
    ax.axvline(0, color="k", ls="--", label="default formats")
    ax.axhline(CL_TOL, color="r", ls=":", label="1 %")
    ax.set_xlabel("fraction bits removed from the main chain, k")
    ax.set_ylabel("worst |relative metric change| vs float")
    ax.legend()
    ax.grid(True, which="both")
    fig.tight_layout()
    fig.savefig(out / "sweep.png", dpi=110)
    plt.close(fig)
    md += ["", "![sweep](sweep.png)", ""]

    res["fails"] = fails
    res["elapsed_s"] = time.perf_counter() - t0
    md += ["## Verdict", "", ("all checks pass" if not fails else "FAILED: " + "; ".join(fails)),
           "", f"elapsed {res['elapsed_s']:.1f} s"]
    (out / "accuracy.md").write_text("\n".join(md) + "\n")
    (out / "accuracy.json").write_text(json.dumps(res, indent=1, default=float))
    return res
