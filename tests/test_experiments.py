"""`afsmc experiment paper`: the folder it writes, its numbers against independent runs, bad options."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from afsmc_cli.main import main
from studies.experiments import paper

# Short runs, so the module stays fast; seed 3 so the numbers are not the default seed's.
DURATION_S = 1.5
SEED = 3
QUICK = ["experiment", "paper", "--quick", "--duration", f"{DURATION_S:g}", "--seed", str(SEED), "--extra-seeds", "1"]

PNGS = (
    "fig07_random_displacements.png",
    "fig08_random_accelerations.png",
    "fig09_cornering_displacements.png",
    "fig09_cornering_accelerations.png",
    "fig10_braking_displacements.png",
    "fig10_braking_accelerations.png",
    "tableV_cost.png",
    "tableV_comfort_travel.png",
)

# Typed in from the paper's Table V (not imported from the module, so a typo there fails here).
PAPER_ROWS = {
    "0.01": ("0.00085", "0.0011", "1.875e-04"),
    "0.02": ("0.0394", "0.0054", "7.6328e-04"),
    "0.03": ("0.0998", "0.0128", "0.00018"),
    "0.04": ("0.1967", "0.0241", "0.0039"),
    "0.05": ("0.3462", "0.0403", "0.0117"),
    "0.06": ("0.5882", "0.0631", "0.0321"),
    "0.07": ("1.0235", "0.0956", "0.0816"),
}


def md_table(text: str, first_header: str) -> list[dict[str, str]]:
    """Rows of the markdown table whose header line starts with `| first_header |`."""
    lines = text.splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith(f"| {first_header} |"))
    header = [c.strip() for c in lines[start].strip("|").split("|")]
    rows = []
    for ln in lines[start + 2:]:
        if not ln.startswith("|"):
            break
        rows.append(dict(zip(header, (c.strip() for c in ln.strip("|").split("|")))))
    return rows


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper") / "out"
    rc = main(QUICK + ["--out", str(out)])
    return rc, out, (out / "report.md").read_text() if rc == 0 else ""


def test_quick_run_writes_report_json_and_pngs(quick_run):
    rc, out, report = quick_run
    assert rc == 0
    for name in PNGS:
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000, name
        assert f"]({name})" in report, f"report does not show {name}"
    data = json.loads((out / "results.json").read_text())
    assert data["quick"] is True and data["n_samples"] == round(DURATION_S / 1e-3) and data["seed"] == SEED
    assert set(data["table_v"]) == {"passive", "SMC", "AFSMC"}
    assert set(data["table_v"]["AFSMC"]) == {"0.01", "0.07"}
    for heading in ("## Section V", "## Section VI", "## Comparison with the paper", "**Diverged runs.**"):
        assert heading in report


def test_report_table_v_equals_independent_runs(quick_run):
    from firmware_model.gains import default_gains
    from closedloop.loop import run_closed_loop
    from plant.metrics import ride_metrics
    from plant.params import VehicleParams
    from plant.sim import make_excitation

    rc, _, report = quick_run
    assert rc == 0
    cost = {r["A (m)"]: r for r in md_table(report, "A (m)")}  # the first such table is Table V
    v = VehicleParams()
    # The default AFSMC arm runs the project's default gains (the tuned file).
    for amp, controller, label, gains in (("0.07", "afsmc", "AFSMC", default_gains("afsmc")),
                                          ("0.01", "smc", "SMC", default_gains("smc")),
                                          ("0.01", "passive", "passive", None)):
        exc = make_excitation(f"random:{amp}", None, duration_s=DURATION_S, speed_mps=20.0, seed=SEED, vehicle=v)
        m = ride_metrics(run_closed_loop(v, exc, controller, gains=gains), v)
        # The report prints 6 significant digits; the runs are the same kernels, so equal to the digit.
        assert cost[amp][label] == f"{m['cost_tableV']:.6g}", (amp, label)
        wk_rows = [r for r in _all_tables(report) if f"Wk {label}" in r and r["A (m)"] == amp]
        assert len(wk_rows) == 1
        assert wk_rows[0][f"Wk {label}"] == f"{m['heave_acc_wk_rms']:.6g}"
        assert wk_rows[0][f"travel {label}"] == f"{m['susp_travel_max']:.6g}"
    # The seed sweep's second road (seed + 1) is an independent road too.
    data = json.loads((quick_run[1] / "results.json").read_text())
    assert data["seed_costs"]["seeds"] == [SEED, SEED + 1]
    exc = make_excitation("random:0.07", None, duration_s=DURATION_S, speed_mps=20.0, seed=SEED + 1, vehicle=v)
    m = ride_metrics(run_closed_loop(v, exc, "afsmc", gains=default_gains("afsmc")), v)
    assert data["seed_costs"]["AFSMC"][1][1] == m["cost_tableV"]
    assert data["seed_costs"]["AFSMC"][0][1] == data["table_v"]["AFSMC"]["0.07"]["cost"]  # row 0 = main seed
    # Rows the quick run skipped say so instead of showing a number.
    assert cost["0.04"]["AFSMC"] == "not run"


def _all_tables(text: str) -> list[dict[str, str]]:
    rows, lines = [], text.splitlines()
    for i, ln in enumerate(lines):
        if ln.startswith("| A (m) |"):
            rows += md_table("\n".join(lines[i:]), "A (m)")
    return rows


def test_paper_numbers_appear_verbatim(quick_run):
    rc, _, report = quick_run
    assert rc == 0
    rows = {r["A (m)"]: r for r in md_table(report, "A (m)")}
    for amp, (p, s, a) in PAPER_ROWS.items():
        assert (rows[amp]["paper passive"], rows[amp]["paper SMC"], rows[amp]["paper AFSMC"]) == (p, s, a)


def test_comparison_states_measured_scaling(quick_run):
    rc, out, report = quick_run
    assert rc == 0
    data = json.loads((out / "results.json").read_text())
    p = data["table_v"]["passive"]
    ratio = p["0.07"]["cost"] / p["0.01"]["cost"]
    assert f"Ours grows x{ratio:.4g} from 0.01 to 0.07 m (A^2 predicts x49)" in report
    # The paper's printed passive column, 0.01 -> 0.07 m.
    assert "The paper's grows x1204 from 0.01 to 0.07 m" in report


def test_loglog_slope_of_a_power_law():
    amps = [0.01, 0.03, 0.07]
    assert paper.loglog_slope(amps, [5.0 * a**2 for a in amps]) == pytest.approx(2.0, abs=1e-12)
    assert paper.loglog_slope(amps, [1.0, math.inf, 7.0**3]) == pytest.approx(3.0, abs=1e-12)
    assert math.isnan(paper.loglog_slope(amps, [1.0, math.inf, math.nan]))


def test_comparison_names_diverged_cells_and_losses():
    cfg = paper.PaperConfig(out_dir=Path("unused"), amplitudes_m=(0.01, 0.02))
    labels = [a.label for a in cfg.arms]

    def cell(cost, diverged=False):
        return paper.Cell(cost, 0.01, 0.0, 0.5, diverged, 0.1, cost, 0.01)

    table = {
        "passive": {0.01: cell(1.0), 0.02: cell(4.0)},
        "SMC": {0.01: cell(0.5), 0.02: cell(2.0)},
        "AFSMC": {0.01: cell(3.0), 0.02: cell(math.inf, diverged=True)},
    }
    assert list(table) == labels
    text = "\n".join(paper.comparison(paper.PaperResults(cfg, "today", {}, table, [])))
    assert "**Diverged runs.** AFSMC at 0.02 m" in text
    assert "log-log slope 2 (2 for a linear system)" in text
    assert "better than passive at 0 of 2 amplitudes" in text  # AFSMC: 3x, then diverged


@pytest.mark.slow
def test_compare_with_adds_a_second_afsmc_column(tmp_path):
    gains = Path(paper.__file__).resolve().parents[2] / "gains" / "paper_table_iv.json"
    out = tmp_path / "cmp"
    # the default AFSMC gains are the tuned file, so name the primary gains explicitly
    rc = main(QUICK + ["--duration", "0.5", "--out", str(out), "--gains-afsmc", str(gains),
                       "--compare-with", str(gains)])
    assert rc == 0
    rows = md_table((out / "report.md").read_text(), "A (m)")
    a, b = "AFSMC[paper_table_iv#1]", "AFSMC[paper_table_iv#2]"
    # The same gains twice must give the same cost in both columns.
    assert rows[0][a] == rows[0][b] and float(rows[0][a]) > 0


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--duration", "0"], "--duration 0.0 s is out of range [0.1, 3600]"),
        (["--speed", "-1"], "--speed -1.0 m/s is out of range (0, 100]"),
        (["--seed", "-2"], "--seed -2 must be an integer >= 0"),
        (["--extra-seeds", "-1"], "--extra-seeds -1 is out of range [0, 50]"),
        (["--road", "random:5"], "random"),
        (["--gains-afsmc", "no/such/file.json"], "does not exist"),
        (["--gains-afsmc", "GAINS/smc_default.json"], "must be a 'afsmc' gain file"),
        (["--compare-with", "GAINS/smc_default.json"], "--compare-with"),
        (["--gains-smc", "GAINS/paper_table_iv.json"], "--gains-smc"),
    ],
)
def test_bad_options_exit_2_with_one_line(extra, needle, tmp_path, capsys):
    gains_dir = str(Path(paper.__file__).resolve().parents[2] / "gains")
    extra = [e.replace("GAINS", gains_dir) for e in extra]
    out = tmp_path / "never"
    rc = main(["experiment", "paper", "--out", str(out)] + extra)
    err = capsys.readouterr().err
    assert rc == 2
    assert needle in err and err.startswith("afsmc experiment: error:") and err.count("\n") == 1
    assert not out.exists(), "a rejected command must not start writing"


def test_out_that_is_a_file_exits_2(tmp_path, capsys):
    f = tmp_path / "file.txt"
    f.write_text("x")
    assert main(["experiment", "paper", "--out", str(f)]) == 2
    assert "is not a directory" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["experiment"], ["experiment", "paper", "--seed", "abc"]])
def test_argparse_errors_exit_2(argv, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    assert "usage:" in capsys.readouterr().err


def test_comfort_table_next_to_table_v_equals_independent_runs(quick_run):
    """The comfort section: every paper arm, the redesign and its ideal-actuator bound, as ratios
    to passive; each number equals plant.comfort / plant.metrics of an independent run of the
    same controller, actuator and road."""
    from closedloop.loop import run_closed_loop
    from plant.comfort import comfort_metrics
    from plant.metrics import ride_metrics
    from plant.params import VehicleParams
    from plant.sim import make_excitation

    rc, out, report = quick_run
    assert rc == 0
    assert "### ISO 2631-1 comfort next to Table V" in report
    rows = {r["controller"]: r for r in md_table(report, "controller")}
    assert list(rows) == ["passive (absolute)", "SMC", "AFSMC", "AFSMC-force", "AFSMC-eq", "SMC-force", "skyhook", "LQR",
                          "AFSMC-force ideal", "AFSMC-eq ideal", "skyhook ideal", "LQR ideal"]
    assert rows["AFSMC-force ideal"]["loop"] == "ideal force actuator"
    assert rows["AFSMC"]["loop"] == "FOPID to valve" and rows["LQR"]["loop"] == "inner force loop"
    v = VehicleParams()
    exc = make_excitation("random:0.01", None, duration_s=DURATION_S, speed_mps=20.0, seed=SEED, vehicle=v)  # nearest 0.04

    def measured(name, actuator="hydraulic"):
        res = run_closed_loop(v, exc, name, actuator=actuator)
        return {**ride_metrics(res, v), **comfort_metrics(res, v)}

    base = measured("passive")
    wk, cost = "heave acc Wk RMS (ISO 2631-1)", "Table V cost sum(Z^2)"
    assert rows["passive (absolute)"][wk] == f"{base['heave_wk_rms']:.4g}"
    for label, name, actuator in (("AFSMC-force ideal", "afsmc-force", "ideal"), ("skyhook", "skyhook", "hydraulic"),
                                  ("LQR ideal", "lqr", "ideal"), ("AFSMC-eq", "afsmc-eq", "hydraulic")):
        m = measured(name, actuator)
        assert rows[label][wk] == f"{m['heave_wk_rms'] / base['heave_wk_rms']:.3g}", label
        assert rows[label][cost] == f"{m['cost_tableV'] / base['cost_tableV']:.3g}", label
    data = json.loads((out / "results.json").read_text())["comfort"]
    from closedloop.registry import get

    assert data["amplitude_m"] == 0.01 and data["arms"]["skyhook ideal"] == {
        "controller": "skyhook", "actuator": "ideal", "gains": f"gains/{get('skyhook').default_gains} (default)"}
    m = measured("afsmc-force", "ideal")
    assert data["metrics"]["AFSMC-force ideal"]["0.01"]["pitch_w_rms"] == m["pitch_w_rms"]
