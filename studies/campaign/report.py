"""Campaign report (Markdown + PNG) from a results folder.

Per controller: the CDF of each comfort ratio (metric / passive's on the same road and vehicle),
its quantiles, the share of runs worse than passive, the worst cases with their inputs, which
inputs drive the spread (Spearman rank correlation of each sampled input with the ratio), the
fixed-point vs float differences sample by sample, and constraint violations.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .chunk import COMFORT_METRICS
from .engine import load_results
from .spec import CampaignSpec, parse_spec

QUANTILES = (0.05, 0.5, 0.95)
N_WORST = 5


def _columns(table) -> dict[str, np.ndarray]:
    return {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names}


def _fmt(v: float) -> str:
    if isinstance(v, str):
        return v
    if not np.isfinite(v):
        return "nan" if np.isnan(v) else "inf"
    return f"{v:.4g}"


def summarise(out: str | Path) -> dict:
    """The report's numbers as a dict (the Markdown renders this)."""
    out = Path(out)
    spec = parse_spec((out / "spec.toml").read_text(), load_gains=False)
    cols = _columns(load_results(out))
    ctrl = cols["controller"]
    sample = cols["sample"]
    res: dict = {"name": spec.name, "samples": int(len(np.unique(sample))), "controllers": {}}
    sampled = [d.name for d in spec.sampled if d.kind != "choice" or all(isinstance(a, float) for a in d.args)]
    lim = spec.constraints
    for c in spec.controllers:
        m = ctrl == c
        r = {"runs": int(m.sum()), "diverged": int(cols["diverged"][m].sum())}
        ok = m & ~cols["diverged"]
        for k in COMFORT_METRICS:
            ratio = cols[f"ratio_{k}"][ok]
            ratio = ratio[np.isfinite(ratio)]
            r[k] = {
                "quantiles": [float(np.quantile(ratio, q)) for q in QUANTILES] if ratio.size else [],
                "worse_than_passive": float(np.mean(ratio > 1.0)) if ratio.size else float("nan"),
                "max": float(ratio.max()) if ratio.size else float("nan"),
            }
            if c != "passive" and ratio.size > 2:
                drivers = []
                rr = cols[f"ratio_{k}"]
                good = ok & np.isfinite(rr)
                for name in sampled:
                    x = cols[name][good].astype(float)
                    if np.ptp(x) == 0.0:
                        continue
                    from scipy.stats import spearmanr

                    rho = float(spearmanr(x, rr[good]).statistic)
                    drivers.append((name, rho))
                drivers.sort(key=lambda t: -abs(t[1]) if np.isfinite(t[1]) else 0.0)
                r[k]["drivers"] = drivers
        r["violations"] = {
            f"travel > {lim['travel_limit_m']:g} m": float(np.mean(cols["travel_max_m"][m] > lim["travel_limit_m"])),
            f"peak tyre load / static >= {lim['tyre_load_limit']:g}": float(np.mean(cols["tyre_load_ratio_max"][m] >= lim["tyre_load_limit"])),
            f"saturated share > {lim['saturation_limit']:g}": float(np.mean(cols["saturation_fraction"][m] > lim["saturation_limit"])),
            f"pressure / Psup > {lim['pressure_limit']:g}": float(np.mean(cols["pressure_ratio_max"][m] > lim["pressure_limit"])),
        }
        if c != "passive":
            key = cols["ratio_cost_tableV"].copy()
            key[~m] = -np.inf
            key[m & cols["diverged"]] = np.inf  # diverged runs are the worst of all
            key = np.where(np.isnan(key), np.inf, key)
            idx = np.argsort(-key, kind="stable")[: min(N_WORST, int(m.sum()))]
            r["worst"] = [
                {"sample": int(sample[i]), "diverged": bool(cols["diverged"][i]),
                 **{f"ratio_{k}": float(cols[f"ratio_{k}"][i]) for k in COMFORT_METRICS},
                 "road": str(cols["road"][i]),
                 # the seed a HIL session replays this run's faults with (`afsmc hil session --seed`)
                 **({"fault_seed": int(cols["fault_seed"][i]), "can.faults": str(cols["can.faults"][i])}
                    if spec.frame_faults else {}),
                 **{name: cols[name][i] for name in [d.name for d in spec.sampled]}}
                for i in idx
            ]
        res["controllers"][c] = r
    pairs = [(fx, fl) for fx, fl in FIXED_PAIRS if fx in spec.controllers and fl in spec.controllers]
    if pairs:
        res["fixed_vs_float"] = {fx: _fixed_vs_float(cols, fx, fl) for fx, fl in pairs}
    amp = spec.input("road.amplitude_m")
    if amp.kind in ("uniform", "scale", "normal"):
        res["by_amplitude"] = _by_amplitude(cols, spec, amp.bounds())
    if spec.frame_faults:
        res["can"] = _can_summary(cols, spec)
    return res


def _can_summary(cols, spec: CampaignSpec) -> dict:
    """The bus side of a faulted campaign (counts per sample, from passive's rows: every
    controller's row of a sample carries the same counts), and each controller's median comfort
    ratios on samples where the plant went to failsafe vs where it did not."""
    base = cols["controller"] == "passive"
    fs = cols["can_plant_failsafe_entries"] > 0
    out = {"samples": int(base.sum()),
           "plant_misses_median": float(np.median(cols["can_plant_misses"][base])),
           "plant_misses_max": int(cols["can_plant_misses"][base].max()),
           "ecu_stale_median": float(np.median(cols["can_ecu_stale_cycles"][base])),
           "plant_failsafe_share": float(np.mean(fs[base])),
           "ecu_failsafe_share": float(np.mean(cols["can_ecu_failsafe_entries"][base] > 0)),
           "controllers": {}}
    for c in spec.controllers:
        if c == "passive":
            continue
        m = (cols["controller"] == c) & ~cols["diverged"]
        r = {}
        for k in ("heave_acc_rms", "cost_tableV"):
            v = cols[f"ratio_{k}"]
            for tag, sel in (("failsafe", m & fs), ("no_failsafe", m & ~fs)):
                x = v[sel]
                x = x[np.isfinite(x)]
                r[f"{k}_{tag}"] = (float(np.median(x)) if x.size else float("nan"), int(x.size))
        out["controllers"][c] = r
    return out


AMPLITUDE_BINS = 6


def _by_amplitude(cols, spec: CampaignSpec, bounds) -> dict:
    """Median Table V ratio per controller in equal-width bins of the road amplitude (the
    paper's Table V is this table at 7 single amplitudes, one car, one road)."""
    edges = np.linspace(bounds[0], bounds[1], AMPLITUDE_BINS + 1)
    a = cols["road.amplitude_m"]
    out = {"edges": edges.tolist(), "controllers": {}}
    for c in spec.controllers:
        if c == "passive":
            continue
        m = (cols["controller"] == c) & ~cols["diverged"]
        med, n = [], []
        for lo, hi in zip(edges[:-1], edges[1:]):
            sel = m & (a >= lo) & (a <= hi)
            r = cols["ratio_cost_tableV"][sel]
            r = r[np.isfinite(r)]
            med.append(float(np.median(r)) if r.size else float("nan"))
            n.append(int(r.size))
        out["controllers"][c] = {"median_ratio_cost_tableV": med, "n": n}
    return out


#: (fixed-point firmware, its float design): the pairs the report compares sample by sample.
FIXED_PAIRS = (("afsmc-fixed", "afsmc"), ("afsmc-force-fixed", "afsmc-force"), ("afsmc-eq-fixed", "afsmc-eq"))


def _fixed_vs_float(cols, fixed: str, float_: str) -> dict:
    """Per sample: fixed-point ratio minus float ratio, for every comfort metric."""
    out = {"float": float_}
    fl = cols["controller"] == float_
    fx = cols["controller"] == fixed
    s_fl, s_fx = cols["sample"][fl], cols["sample"][fx]
    common, i_fl, i_fx = np.intersect1d(s_fl, s_fx, return_indices=True)
    for k in COMFORT_METRICS + ("saturation_fraction",):
        name = k if k == "saturation_fraction" else f"ratio_{k}"
        d = cols[name][fx][i_fx] - cols[name][fl][i_fl]
        d = d[np.isfinite(d)]
        if not d.size:
            continue
        j = int(np.argmax(np.abs(d)))
        out[name] = {"median": float(np.median(d)), "p95_abs": float(np.quantile(np.abs(d), 0.95)),
                     "max_abs": float(np.abs(d[j])), "n": int(d.size)}
    div_fl = cols["diverged"][fl][i_fl]
    div_fx = cols["diverged"][fx][i_fx]
    out["diverged_only_fixed"] = int(np.sum(div_fx & ~div_fl))
    out["diverged_only_float"] = int(np.sum(div_fl & ~div_fx))
    out["samples"] = int(common.size)
    return out


def plot_cdfs(out: str | Path, path: str | Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    spec = parse_spec((out / "spec.toml").read_text(), load_gains=False)
    cols = _columns(load_results(out))
    n_col = min(3, len(COMFORT_METRICS))
    n_row = -(-len(COMFORT_METRICS) // n_col)
    fig, axes = plt.subplots(n_row, n_col, figsize=(5 * n_col, 4 * n_row), squeeze=False)
    for ax in axes.ravel()[len(COMFORT_METRICS):]:
        ax.set_visible(False)
    for ax, k in zip(axes.ravel(), COMFORT_METRICS):
        for c in spec.controllers:
            if c == "passive":
                continue
            r = cols[f"ratio_{k}"][(cols["controller"] == c) & ~cols["diverged"]]
            r = np.sort(r[np.isfinite(r)])
            if r.size:
                ax.step(r, np.arange(1, r.size + 1) / r.size, where="post", label=c)
        ax.axvline(1.0, color="k", lw=0.8, ls="--")
        ax.set_xscale("log")  # ratios: 0.2 and 5 are the same distance from 1
        ax.set_xlabel(f"{k} / passive")
        ax.set_ylabel("share of runs <= x")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.suptitle(f"campaign {spec.name}: comfort ratios vs passive (same road and vehicle)")
    fig.tight_layout()
    from plant.plots import save_figure

    try:
        return save_figure(fig, path, dpi=110)
    finally:
        plt.close(fig)


def render_markdown(res: dict, png_name: str | None = None) -> str:
    lines = [f"# Campaign `{res['name']}`: {res['samples']} samples", ""]
    if png_name:
        lines += [f"![CDFs of the comfort ratios]({png_name})", ""]
    lines += ["## Comfort ratios (controller / passive, same road and vehicle)", "",
              "| controller | runs | diverged | metric | p5 | median | p95 | max | worse than passive |",
              "|---|---:|---:|---|---:|---:|---:|---:|---:|"]
    for c, r in res["controllers"].items():
        if c == "passive":
            continue
        for k in COMFORT_METRICS:
            q = r[k]["quantiles"] or [float("nan")] * 3
            lines.append(f"| {c} | {r['runs']} | {r['diverged']} | {k} | " + " | ".join(_fmt(v) for v in q)
                         + f" | {_fmt(r[k]['max'])} | {100 * r[k]['worse_than_passive']:.1f} % |")
    lines += ["", "## Drivers of the spread (Spearman rank correlation with the ratio)", "",
              "| controller | metric | strongest inputs (rho) |", "|---|---|---|"]
    for c, r in res["controllers"].items():
        for k in COMFORT_METRICS:
            d = r[k].get("drivers")
            if d:
                lines.append(f"| {c} | {k} | " + ", ".join(f"{n} ({rho:+.2f})" for n, rho in d[:4]) + " |")
    lines += ["", "## Worst cases (by cost_tableV ratio; diverged runs first)", ""]
    for c, r in res["controllers"].items():
        if "worst" not in r:
            continue
        lines.append(f"**{c}**")
        lines.append("")
        keys = list(r["worst"][0]) if r["worst"] else []
        lines.append("| " + " | ".join(keys) + " |")
        lines.append("|" + "---|" * len(keys))
        for w in r["worst"]:
            lines.append("| " + " | ".join(_fmt(w[k]) if not isinstance(w[k], (bool, np.bool_, int, np.integer)) else str(w[k]) for k in keys) + " |")
        lines.append("")
    lines += ["## Constraint violations (share of runs)", ""]
    names = list(next(iter(res["controllers"].values()))["violations"])
    lines.append("| controller | " + " | ".join(names) + " |")
    lines.append("|---|" + "---:|" * len(names))
    for c, r in res["controllers"].items():
        lines.append(f"| {c} | " + " | ".join(f"{100 * r['violations'][n]:.1f} %" for n in names) + " |")
    if "by_amplitude" in res:
        b = res["by_amplitude"]
        e = b["edges"]
        lines += ["", "## Table V ratio (cost_tableV / passive) by road amplitude: median (runs)", "",
                  "| controller | " + " | ".join(f"{lo:.3g}-{hi:.3g} m" for lo, hi in zip(e[:-1], e[1:])) + " |",
                  "|---|" + "---:|" * (len(e) - 1)]
        for c, v in b["controllers"].items():
            lines.append(f"| {c} | " + " | ".join(f"{_fmt(x)} ({k})" for x, k in zip(v["median_ratio_cost_tableV"], v["n"])) + " |")
    if "can" in res:
        b = res["can"]
        lines += ["", f"## CAN faults ({b['samples']} samples, lockstep semantics)", "",
                  f"Plant misses per run: median {_fmt(b['plant_misses_median'])}, max {b['plant_misses_max']}; "
                  f"ECU stale cycles per run: median {_fmt(b['ecu_stale_median'])}; runs with a plant failsafe "
                  f"{100 * b['plant_failsafe_share']:.1f} %, with an ECU failsafe {100 * b['ecu_failsafe_share']:.1f} %.", "",
                  "| controller | heave ratio, failsafe runs: median (n) | no failsafe | Table V ratio, failsafe | no failsafe |",
                  "|---|---:|---:|---:|---:|"]
        for c, r in b["controllers"].items():
            cells = [f"{_fmt(r[k][0])} ({r[k][1]})" for k in ("heave_acc_rms_failsafe", "heave_acc_rms_no_failsafe",
                                                            "cost_tableV_failsafe", "cost_tableV_no_failsafe")]
            lines.append(f"| {c} | " + " | ".join(cells) + " |")
    for fixed, f in res.get("fixed_vs_float", {}).items():
        lines += ["", f"## Fixed-point vs float: {fixed} ({f['samples']} samples; {fixed} minus {f['float']})", "",
                  "| quantity | median | p95 of abs | max abs |", "|---|---:|---:|---:|"]
        for k, v in f.items():
            if isinstance(v, dict):
                lines.append(f"| {k} | {_fmt(v['median'])} | {_fmt(v['p95_abs'])} | {_fmt(v['max_abs'])} |")
        lines.append("")
        lines.append(f"Diverged only in fixed point: {f['diverged_only_fixed']}; only in float: {f['diverged_only_float']}.")
    return "\n".join(lines) + "\n"


def write_report(out: str | Path) -> tuple[Path, Path]:
    out = Path(out)
    png = plot_cdfs(out, out / "report_cdf.png")
    md = out / "report.md"
    md.write_text(render_markdown(summarise(out), png.name))
    return md, png
