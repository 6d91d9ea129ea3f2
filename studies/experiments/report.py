"""The paper experiments' report: Table V and the scenarios next to the paper's numbers, the written
comparison (report.md) and the machine-readable results.json."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from plant import metrics
from plant.params import ConfigError
from .scenarios import (AMPLITUDES_M, COMFORT_COLUMNS, COMFORT_COST_COLUMNS, COMFORT_PNG, COST_PNG, PAPER_LABELS,
                        PAPER_TABLE_V, SCENARIOS, Arm)
from .runs import PaperResults



def fmt(v: float, digits: int = 6) -> str:
    """Numbers in the report: 6 significant digits, so the tables can be checked against runs."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "n/a"
    if math.isinf(v):
        return "diverged"
    return f"{v:.{digits}g}"


def loglog_slope(amps, costs) -> float:
    """Least-squares slope of log(cost) against log(A) over the finite positive points
    (2 for a linear system driven by a road scaled by A)."""
    a = np.asarray(amps, dtype=float)
    c = np.asarray(costs, dtype=float)
    ok = np.isfinite(c) & (c > 0)
    if ok.sum() < 2:
        return math.nan
    return float(np.polyfit(np.log(a[ok]), np.log(c[ok]), 1)[0])


def _paper_values(key: str) -> dict[float, float]:
    return dict(zip(AMPLITUDES_M, (float(s) for s in PAPER_TABLE_V[key])))


def _costs(res: PaperResults, label: str) -> list[float]:
    return [res.table_v[label][a].cost for a in res.config.amplitudes_m]


def _ratio(a: float, b: float) -> float:
    return a / b if b and math.isfinite(a) and math.isfinite(b) else math.nan


def _range(vals) -> str:
    v = [x for x in vals if math.isfinite(x)]
    if not v:
        return "n/a"
    return fmt(min(v), 3) if len(v) == 1 else f"{fmt(min(v), 3)} to {fmt(max(v), 3)}"


def _md_table(header: list[str], rows: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out


def primary_arms(cfg) -> dict[str, Arm]:
    return {"passive": cfg.arms[0], "smc": next(a for a in cfg.arms if a.controller == "smc"),
            "afsmc": next(a for a in cfg.arms if a.controller == "afsmc")}


def _rank_string(values: dict[str, float]) -> str:
    order = sorted(values, key=lambda k: values[k])
    return " < ".join(PAPER_LABELS[k] for k in order)


EXPLANATION = """\
**Why the numbers cannot match, and what can be compared.** The paper leaves the Table V
experiment open: its road is "random ... with different amplitudes and fixed frequency (0.1 Hz)"
(a literal 0.1 Hz is one cycle per 10 s and would barely move a suspension), and it gives neither
the run length nor the sample rate, i.e. N in eq. 30, nor the units its gains were tuned in. Here
the road is `random:A` (docs/inputs_and_metrics.md): one seeded random profile over 0.05-2
cycle/m whose peak is exactly A, so the amplitude sweep is a pure scaling of one road; N is the
number of 1 ms samples of the run. The absolute cost levels therefore depend on our choice of N
and road and are not comparable with the paper's; the ratios to passive at one amplitude, the
ranking of the three controllers and the growth with amplitude are. The Table IV gains were found
by the paper's ABC in its unstated units: in ours (FOPID on the force error normalised by
Ap Psup, docs/controller.md) they drive the valve into saturation almost all of the time, so
AFSMC with Table IV gains is expected to be worse than passive here; that is a statement about the
gains in these units, not about the control law, and retuning (`afsmc tune`, then
`--gains-afsmc`) is the test of the law. Finally, the paper's own numbers are not consistent with
a nearly linear plant: a road scaled by A scales the displacements by about A and the cost by
about A^2, yet the printed passive cost grows 46-fold from 0.01 to 0.02 m and 1204-fold from 0.01
to 0.07 m (A^2 gives 4 and 49), and the printed AFSMC cost falls from 0.02 to 0.03 m. Either its
road changes shape with amplitude, or its runs differ in length, or the table has typos; we
cannot tell which, so we compare trends and rankings and report our absolute numbers as measured.
Table V's cost measures body displacement only: a controller can lower it while raising the
accelerations the occupants feel or using more suspension travel, which is why the Wk comfort
and travel columns stand next to it.
"""


def comparison(res: PaperResults) -> list[str]:
    cfg = res.config
    kinds = primary_arms(cfg)
    amps = cfg.amplitudes_m
    lines: list[str] = []
    ours = {k: _costs(res, arm.label) for k, arm in kinds.items()}
    paper = {k: _paper_values(k) for k in PAPER_TABLE_V}
    lo, hi = amps[0], amps[-1]

    # Scaling with amplitude.
    if len(amps) >= 2:
        sq = (hi / lo) ** 2
        p_ours = _ratio(ours["passive"][-1], ours["passive"][0])
        s_ours = loglog_slope(amps, ours["passive"])
        pp = paper["passive"]
        p_pap = _ratio(pp[max(AMPLITUDES_M)], pp[min(AMPLITUDES_M)])
        s_pap = loglog_slope(AMPLITUDES_M, [pp[a] for a in AMPLITUDES_M])
        pap_jump = _ratio(pp[0.02], pp[0.01])
        lines.append(
            f"- **Cost scaling (passive).** Ours grows x{fmt(p_ours, 4)} from {lo:g} to {hi:g} m "
            f"(A^2 predicts x{fmt(sq, 4)}); log-log slope {fmt(s_ours, 3)} (2 for a linear system). "
            f"The paper's grows x{fmt(p_pap, 4)} from 0.01 to 0.07 m (A^2: x49), slope {fmt(s_pap, 3)}, "
            f"and x{fmt(pap_jump, 3)} from 0.01 to 0.02 m alone (A^2: x4)."
        )
        for k in ("smc", "afsmc"):
            s_o = loglog_slope(amps, ours[k])
            s_p = loglog_slope(AMPLITUDES_M, [paper[k][a] for a in AMPLITUDES_M])
            lines.append(
                f"- **Cost scaling ({PAPER_LABELS[k]}).** Log-log slope: ours {fmt(s_o, 3)} "
                f"({kinds[k].label}), paper {fmt(s_p, 3)}."
            )
    # Monotonicity: a cost that falls as the road grows needs an explanation.
    for k in ("passive", "smc", "afsmc"):
        pv = [paper[k][a] for a in AMPLITUDES_M]
        drops = [f"{AMPLITUDES_M[i]:g}->{AMPLITUDES_M[i + 1]:g} m ({PAPER_TABLE_V[k][i]} -> {PAPER_TABLE_V[k][i + 1]})"
                 for i in range(len(pv) - 1) if pv[i + 1] <= pv[i]]
        ov = ours[k]
        our_drops = [f"{amps[i]:g}->{amps[i + 1]:g} m ({fmt(ov[i], 4)} -> {fmt(ov[i + 1], 4)})"
                     for i in range(len(ov) - 1) if not ov[i + 1] > ov[i]]
        if drops or our_drops:
            lines.append(
                f"- **Monotone in A ({PAPER_LABELS[k]}).** Paper: "
                + ("no, falls at " + ", ".join(drops) if drops else "yes")
                + "; ours: " + ("no, falls at " + ", ".join(our_drops) if our_drops else "yes") + "."
            )
    for arm in cfg.arms[1:]:
        sat = [res.table_v[arm.label][a].saturation_fraction for a in amps]
        if sat and min(sat) > 0.9:
            lines.append(
                f"- **{arm.label} runs saturated.** The valve command is at its limit in {_range([100 * x for x in sat])} % "
                f"of corner-samples at every amplitude: the loop behaves as a relay, not as a linear system, so its "
                f"cost need not scale as A^2 nor even grow monotonically with A (log-log slope "
                f"{fmt(loglog_slope(amps, _costs(res, arm.label)), 3)})."
            )
    # Against passive, per amplitude.
    for k in ("smc", "afsmc"):
        r_o = [_ratio(c, p) for c, p in zip(ours[k], ours["passive"])]
        r_p = [_ratio(paper[k][a], paper["passive"][a]) for a in amps if a in paper[k]]
        better = sum(1 for r in r_o if r < 1.0)
        lines.append(
            f"- **{PAPER_LABELS[k]} / passive, Table V cost.** Ours ({kinds[k].label}): {_range(r_o)}, "
            f"better than passive at {better} of {len(r_o)} amplitudes; paper at the same amplitudes: {_range(r_p)}."
        )
    for arm in cfg.arms[3:]:
        r_o = [_ratio(c, p) for c, p in zip(_costs(res, arm.label), ours["passive"])]
        lines.append(f"- **{arm.label} / passive, Table V cost.** {_range(r_o)} "
                     f"(better than passive at {sum(1 for r in r_o if r < 1.0)} of {len(r_o)} amplitudes).")
    # Seeds.
    if res.seed_costs and res.seed_costs[kinds["passive"].label].shape[0] >= 2:
        n = res.seed_costs[kinds["passive"].label].shape[0]
        slopes = [loglog_slope(amps, row) for row in res.seed_costs[kinds["passive"].label]]
        lines.append(f"- **Seeds {cfg.seed}..{cfg.seed + n - 1}.** Passive log-log slope {_range(slopes)} on every road.")
        for arm in cfg.arms[1:]:
            r = _seed_ratios(res, arm.label)
            ok = r[np.isfinite(r)]
            lines.append(
                f"- **{arm.label} / passive over {n} seeds x {len(amps)} amplitudes.** {_range(list(ok))}, "
                f"median {fmt(float(np.median(ok)), 3) if ok.size else 'n/a'}; below passive in "
                f"{int(np.sum(ok < 1.0))} of {r.size} cells."
            )
    # Ranking.
    agree = 0
    common = [a for a in amps if a in paper["passive"]]
    for a in common:
        i = amps.index(a)
        ro = _rank_string({k: ours[k][i] for k in ours})
        rp = _rank_string({k: paper[k][a] for k in paper})
        agree += ro == rp
    if common:
        i_hi = amps.index(common[-1])
        lines.append(
            f"- **Ranking (lowest cost first).** Same order as the paper at {agree} of {len(common)} amplitudes. "
            f"At {common[-1]:g} m: ours {_rank_string({k: ours[k][i_hi] for k in ours})}, "
            f"paper {_rank_string({k: paper[k][common[-1]] for k in paper})}."
        )
    # Comfort and travel (not in the paper).
    for arm in cfg.arms[1:]:
        row, prow = res.table_v[arm.label], res.table_v[kinds["passive"].label]
        wk = [_ratio(row[a].wk_rms, prow[a].wk_rms) for a in amps]
        tr = [_ratio(row[a].travel_max_m, prow[a].travel_max_m) for a in amps]
        sat = [row[a].saturation_fraction for a in amps]
        lines.append(
            f"- **{arm.label} comfort and travel vs passive.** Wk RMS ratio {_range(wk)}, peak travel ratio "
            f"{_range(tr)}; valve command saturated in {_range([100 * s for s in sat])} % of corner-samples."
        )
    # Physical limits the model does not enforce.
    for arm in cfg.arms[1:]:
        pr = max(res.table_v[arm.label][a].pressure_ratio_max for a in amps)
        if pr > 1.0:
            worst = max(amps, key=lambda a: res.table_v[arm.label][a].pressure_ratio_max)
            lines.append(
                f"- **{arm.label} load pressure.** Peak |PL| reaches {fmt(pr, 3)} Psup (at {worst:g} m). The model "
                f"clamps only the valve-flow radicand at supply pressure (MODEL.md), not the pressure itself, so "
                f"this arm uses forces that a real actuator with a relief valve could not deliver."
            )
    # Divergence.
    bad = [f"{lab} at {a:g} m" for lab, row in res.table_v.items() for a, c in row.items() if c.diverged]
    bad += [f"{r.label} on {sc}" for sc, runs in res.scenarios.items() for r in runs if r.diverged]
    lines.append("- **Diverged runs.** " + (", ".join(bad) if bad else "none."))
    return lines


def render_report(res: PaperResults) -> str:
    cfg = res.config
    kinds = primary_arms(cfg)
    labels = [a.label for a in cfg.arms]
    L: list[str] = []
    L.append("# Paper results regenerated with this implementation")
    L.append("")
    L.append(f"Date {res.date}. Command: `{cfg.command or 'studies.experiments.paper.run_paper'}`"
             + (" (**--quick**: short runs, two amplitudes; not the reference numbers)" if cfg.quick else ""))
    L.append("")
    L.append(f"- code: {res.code}")
    L.append(f"- runs: {cfg.duration_s:g} s at {cfg.speed_mps:g} m/s, road seed {cfg.seed}, controller sample 1 ms, "
             f"so N = {cfg.n_samples} samples per run (the sums of eq. 30 run over N samples x 4 corners)")
    L.append(f"- figures' road: `{cfg.road}`; Table V roads: `random:A`, A in {', '.join(f'{a:g}' for a in cfg.amplitudes_m)} m")
    L.append("- torques: `cornering` (0.4 g left turn, Tx -3150 N m, 1.0-2.4 s) and `braking` (0.5 g, Ty -3937 N m, 1.0-2.4 s)")
    for arm in cfg.arms[1:]:
        L.append(f"- {arm.label} gains: `{arm.source}`")
    L.append("")

    # Figures and their metrics.
    L.append("## Section V: Fig. 7-10")
    L.append("")
    for sc in SCENARIOS:
        L.append(f"### {sc.paper}: road `{cfg.road}`, {sc.caption}")
        L.append("")
        L.append(f"![{sc.paper} displacements]({sc.displacement_png})")
        L.append(f"![{sc.paper} accelerations]({sc.acceleration_png})")
        L.append("")
        runs = res.scenarios[sc.name]
        base = runs[0].metrics
        header = ["metric", "unit"] + [r.label for r in runs] + [f"{r.label}/passive" for r in runs[1:]]
        rows = []
        for key in ("cost_tableV", "cost1", "cost2", "heave_acc_wk_rms", "heave_acc_rms", "roll_acc_rms",
                    "pitch_acc_rms", "susp_travel_max", "tyre_load_rms_ratio", "actuator_energy_j"):
            _, label, unit = metrics.METRIC_LABELS[key]
            unit = unit or "-"
            vals = [r.metrics[key] if r.metrics else math.nan for r in runs]
            ratios = [fmt(_ratio(v, base[key]) if base else math.nan, 3) for v in vals[1:]]
            rows.append([label, unit] + [fmt(v) for v in vals] + ratios)
        sat = [fmt(100 * r.saturation_fraction, 3) for r in runs]
        rows.append(["valve saturated", "% corner-samples"] + sat + [""] * (len(runs) - 1))
        L += _md_table(header, rows)
        for r in runs:
            if r.diverged:
                L.append(f"\n{r.label} diverged: {r.diverged}")
        L.append("")

    # Table V.
    L.append("## Section VI: Table V (robustness cost, eq. 30)")
    L.append("")
    L.append(f"![Table V cost vs amplitude]({COST_PNG})")
    L.append("")
    L.append("Cost = sum over samples and corners of Zij^2, m^2. Paper columns are quoted verbatim; ours are "
             f"N = {cfg.n_samples} sample sums from the batch evaluator.")
    L.append("")
    header = ["A (m)", "paper passive", "paper SMC", "paper AFSMC"] + labels
    rows = []
    all_amps = sorted(set(AMPLITUDES_M) | set(cfg.amplitudes_m))
    for a in all_amps:
        if a in AMPLITUDES_M:
            i = AMPLITUDES_M.index(a)
            pap = [PAPER_TABLE_V[k][i] for k in ("passive", "smc", "afsmc")]
        else:
            pap = ["-"] * 3
        ours = [fmt(res.table_v[lab][a].cost) if a in cfg.amplitudes_m else "not run" for lab in labels]
        rows.append([f"{a:g}"] + pap + ours)
    L += _md_table(header, rows)
    L.append("")

    L.append("Ratios to passive at the same amplitude (independent of N and, for a linear system, of the road's scale):")
    L.append("")
    header = ["A (m)", "paper SMC/passive", "paper AFSMC/passive"] + [f"{lab}/passive" for lab in labels[1:]]
    rows = []
    for a in cfg.amplitudes_m:
        if a in AMPLITUDES_M:
            pv = {k: _paper_values(k)[a] for k in PAPER_TABLE_V}
            pap = [fmt(pv["smc"] / pv["passive"], 3), fmt(pv["afsmc"] / pv["passive"], 3)]
        else:
            pap = ["-", "-"]
        base = res.table_v[labels[0]][a].cost
        rows.append([f"{a:g}"] + pap + [fmt(_ratio(res.table_v[lab][a].cost, base), 3) for lab in labels[1:]])
    L += _md_table(header, rows)
    L.append("")

    L.append(f"![Table V comfort and travel]({COMFORT_PNG})")
    L.append("")
    L.append("Comfort and suspension travel on the same runs (the paper shows only displacement): heave "
             "acceleration ISO 2631-1 Wk RMS (m/s^2), peak suspension travel max|Z - W| (m), share of "
             "corner-samples with the valve command saturated (%), peak |PL| / Psup.")
    L.append("")
    header = (["A (m)"] + [f"Wk {lab}" for lab in labels] + [f"travel {lab}" for lab in labels]
              + [f"sat % {lab}" for lab in labels[1:]] + [f"PL/Psup {lab}" for lab in labels[1:]])
    rows = []
    for a in cfg.amplitudes_m:
        cells = [res.table_v[lab][a] for lab in labels]
        rows.append([f"{a:g}"] + [fmt(c.wk_rms) for c in cells] + [fmt(c.travel_max_m) for c in cells]
                    + [fmt(100 * c.saturation_fraction, 3) for c in cells[1:]]
                    + [fmt(c.pressure_ratio_max, 3) for c in cells[1:]])
    L += _md_table(header, rows)
    L.append("")
    L += _seed_section(res)
    L += comfort_section(res)
    dev = _cross_check(res)
    L.append(f"Cross-check: the batch evaluator's cost and travel equal `ride_metrics` of `run_closed_loop` on "
             f"the same excitation to a largest relative difference of {dev:.1e}.")
    L.append("")

    L.append("## Comparison with the paper")
    L.append("")
    L += comparison(res)
    L.append("")
    L.append(EXPLANATION)
    return "\n".join(L) + "\n"




def comfort_amplitude(cfg) -> float:
    """The Table V amplitude the comfort table shows: the one nearest the figures' 0.04 m."""
    return min(cfg.amplitudes_m, key=lambda a: abs(a - 0.04))


def comfort_ratios(res: PaperResults, amplitude: float) -> dict[str, dict[str, float]]:
    """label -> {metric: ratio to passive on the same road} at `amplitude` (NaN: diverged)."""
    base = res.comfort[res.config.arms[0].label][amplitude]
    out = {}
    for label, row in res.comfort.items():
        m = row[amplitude]
        out[label] = {k: (_ratio(m[k], base[k]) if m and base else math.nan)
                      for k in COMFORT_COLUMNS + COMFORT_COST_COLUMNS}
    return out


def comfort_section(res: PaperResults) -> list[str]:
    """ISO 2631-1 comfort next to Table V: every arm (the paper's and the redesign's, with the
    ideal-actuator bound) as ratios to passive on the same road, and the paper's costs beside."""
    from plant.plots import COMFORT_LABELS

    cfg = res.config
    if not res.comfort:
        return []
    a = comfort_amplitude(cfg)
    base = res.comfort[cfg.arms[0].label][a]
    L = ["### ISO 2631-1 comfort next to Table V", "",
         f"The same Table V road (`random:{a:g}`, seed {cfg.seed}, {cfg.duration_s:g} s at {cfg.speed_mps:g} m/s), "
         "every controller as a ratio to passive (< 1: better than passive): heave acceleration Wk-weighted, roll and "
         "pitch acceleration We-weighted with the seated-comfort factors (0.63, 0.40 m/rad), unweighted heave, the "
         "worst corner's dynamic tyre load RMS, peak suspension travel, and the paper's costs on the same runs. "
         "The redesign (issue 12) runs its outer laws through the inner force loop on the hydraulic actuator; "
         "'ideal' is the same law on an ideal force actuator, the bound. The paper-structure rows (SMC, AFSMC) "
         "drive the valve with the FOPID directly.", ""]
    cols = COMFORT_COLUMNS + COMFORT_COST_COLUMNS
    names = {**{k: COMFORT_LABELS[k][0] for k in COMFORT_COLUMNS},
             **{k: metrics.METRIC_LABELS[k][1] for k in COMFORT_COST_COLUMNS}}
    header = ["controller", "loop", "command > 50 Hz"] + [names[k] for k in cols]
    rows = [["passive (absolute)", "-", "-"] + [fmt(base[k], 4) if base else "n/a" for k in cols]]
    ratios = comfort_ratios(res, a)
    for label, r in ratios.items():
        if label == cfg.arms[0].label:
            continue
        name, actuator, _ = res.comfort_arms[label]
        m = res.comfort[label][a]
        loop = ("ideal force actuator" if actuator == "ideal"
                else "inner force loop" if name in ("afsmc-force", "afsmc-eq", "smc-force", "skyhook", "lqr") else "FOPID to valve")
        hf = f"{100 * m['command_hf_fraction']:.3g} %" if m else "diverged"
        rows.append([label, loop, hf] + [fmt(r[k], 3) for k in cols])
    L += _md_table(header, rows)
    L.append("")
    L.append("Heave Wk RMS ratio to passive on every Table V road:")
    L.append("")
    header = ["road A (m)"] + list(ratios)[1:]
    rows = []
    for amp in cfg.amplitudes_m:
        b = res.comfort[cfg.arms[0].label][amp]
        cells = []
        for label in list(ratios)[1:]:
            m = res.comfort[label][amp]
            cells.append(fmt(_ratio(m["heave_wk_rms"], b["heave_wk_rms"]), 3) if m and b else "diverged")
        rows.append([f"{amp:g}"] + cells)
    L += _md_table(header, rows)
    L.append("")
    L.append("Gains: " + "; ".join(f"{lab} `{src}`" for lab, (_, _, src) in res.comfort_arms.items()
                                  if lab != cfg.arms[0].label) + ".")
    L.append("")
    return L


def _seed_ratios(res: PaperResults, label: str) -> np.ndarray:
    """(seeds, amplitudes) cost ratios of arm `label` to passive on the same road."""
    base = res.seed_costs[res.config.arms[0].label]
    with np.errstate(divide="ignore", invalid="ignore"):
        return res.seed_costs[label] / base


def _seed_section(res: PaperResults) -> list[str]:
    cfg = res.config
    if not res.seed_costs or res.seed_costs[cfg.arms[0].label].shape[0] < 2:
        return []
    n = res.seed_costs[cfg.arms[0].label].shape[0]
    seeds = f"{cfg.seed}..{cfg.seed + n - 1}"
    L = [f"Seed sensitivity: the Table V cost ratio to passive on roads of seeds {seeds} (same amplitude, "
         "same road for all controllers; min / median / max over seeds, and on how many seeds the "
         "controller's cost is below passive):", ""]
    labels = [a.label for a in cfg.arms[1:]]
    header = ["A (m)"] + [f"{lab}/passive" for lab in labels] + [f"{lab} < passive" for lab in labels]
    rows = []
    ratios = {lab: _seed_ratios(res, lab) for lab in labels}
    for i, a in enumerate(cfg.amplitudes_m):
        cells = []
        for lab in labels:
            r = ratios[lab][:, i]
            cells.append(f"{fmt(np.nanmin(r), 3)} / {fmt(float(np.nanmedian(r)), 3)} / {fmt(np.nanmax(r), 3)}")
        cells += [f"{int(np.sum(ratios[lab][:, i] < 1.0))} of {n}" for lab in labels]
        rows.append([f"{a:g}"] + cells)
    L += _md_table(header, rows)
    L.append("")
    return L


def _cross_check(res: PaperResults) -> float:
    dev = 0.0
    for row in res.table_v.values():
        for c in row.values():
            if c.diverged:
                continue
            for a, b in ((c.cost, c.cost_check), (c.travel_max_m, c.travel_check)):
                dev = max(dev, abs(a - b) / max(abs(b), 1e-300))
    return dev


def write_report(res: PaperResults) -> Path:
    path = res.config.out_dir / "report.md"
    try:
        path.write_text(render_report(res))
    except OSError as e:
        raise ConfigError(f"cannot write report '{path}': {e.strerror}") from None
    res.files.append(path)
    return path


def _num(v):
    return v if isinstance(v, float) and math.isfinite(v) else None


def write_json(res: PaperResults) -> Path:
    cfg = res.config
    data = {
        "date": res.date,
        "code": res.code,
        "command": cfg.command,
        "quick": cfg.quick,
        "duration_s": cfg.duration_s,
        "speed_mps": cfg.speed_mps,
        "seed": cfg.seed,
        "n_samples": cfg.n_samples,
        "road": cfg.road,
        "arms": [{"label": a.label, "controller": a.controller, "gains": a.source} for a in cfg.arms],
        "paper_table_v": {k: dict(zip((f"{a:g}" for a in AMPLITUDES_M), v)) for k, v in PAPER_TABLE_V.items()},
        "table_v": {
            lab: {f"{a:g}": {k: (_num(v) if not isinstance(v, bool) else v) for k, v in vars(c).items()}
                  for a, c in row.items()}
            for lab, row in res.table_v.items()
        },
        "seed_costs": {"seeds": list(range(cfg.seed, cfg.seed + 1 + cfg.extra_seeds)),
                       **{lab: [[_num(float(v)) for v in row] for row in arr] for lab, arr in res.seed_costs.items()}},
        "comfort": {
            "amplitude_m": comfort_amplitude(cfg),
            "arms": {lab: {"controller": n, "actuator": act, "gains": src} for lab, (n, act, src) in res.comfort_arms.items()},
            "metrics": {lab: {f"{a:g}": (None if m is None else {k: _num(v) for k, v in m.items()})
                              for a, m in row.items()} for lab, row in res.comfort.items()},
        },
        "scenarios": {
            sc: {r.label: {"metrics": {k: _num(v) for k, v in (r.metrics or {}).items()},
                           "saturation_fraction": _num(r.saturation_fraction), "diverged": r.diverged}
                 for r in runs}
            for sc, runs in res.scenarios.items()
        },
    }
    path = cfg.out_dir / "results.json"
    path.write_text(json.dumps(data, indent=1) + "\n")
    return path
