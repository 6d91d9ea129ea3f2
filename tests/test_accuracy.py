"""Fixed-point firmware model vs float reference: ranges, per-stage error budget, closed loop, sweep."""

import numpy as np
import pytest

from firmware_model.fixed.ops import FLAGS_ERROR
from studies import accuracy as A

DUR = 0.5


@pytest.fixture(scope="module")
def traces():
    out = {}
    for gname, g in A.gain_sets().items():
        road, torque = A.SCENARIOS[1] if gname == "table_iv" else A.SCENARIOS[0]
        out[gname] = A.drive(A.sensor_trace(road, torque, g, DUR), g)
    return out


@pytest.mark.parametrize("gname", ["moderate", "table_iv"])
def test_no_format_overflows(traces, gname):
    tr = traces[gname]
    assert tr.status[0] & FLAGS_ERROR == 0
    for row in A.range_rows([tr]):
        assert row["observed_max"] <= row["format_max"], row
    # the float reference's values fit the formats the firmware holds them in (fd, e, s unsaturated)
    assert tr.status[1 + 1] == tr.status[1 + 2] == tr.status[1 + 3] == 0


@pytest.mark.parametrize("gname", ["moderate", "table_iv"])
def test_measured_error_inside_budget_at_every_stage(traces, gname):
    b = A.budget(traces[gname])
    for st in A.STAGES_CHECKED:
        bound, meas = b[st]
        k = np.argwhere(meas > bound)
        assert k.size == 0, f"stage {st}: sample {k[0]} measured {meas[tuple(k[0])]:.3g} > bound {bound[tuple(k[0])]:.3g}"
    # the budget is not vacuous: at the stages dominated by one rounding it is reached within 2x
    rows = {r["stage"]: r for r in A.budget_rows(b)}
    assert rows["x"]["ratio_max"] > 0.5 and rows["e"]["ratio_max"] > 0.5


def test_budget_catches_a_perturbed_model(traces):
    tr = traces["moderate"]
    bad = A.Trace(tr.sensors, tr.diag, tr.internals.copy(), tr.fixed_diag, tr.status, tr.tables)
    bad.internals[:, :, A.T.I_E] += 2  # two LSBs of e: beyond its LSB/2 rounding
    bound, meas = A.budget(bad)["e"]
    assert np.any(meas > bound)


def test_closed_loop_metrics_within_one_percent():
    rows = A.closed_loop(A.MODERATE, duration_s=DUR)
    assert len(rows) == 3
    for r in rows:
        for m in A.CL_METRICS:
            assert abs(r[m + "_rel"]) < 0.01, (r["road"], m, r[m + "_rel"])
        # trajectory: body displacement within 1 % of its peak (same tolerance as the metrics)
        assert r["dZ_max"] < 0.01 * r["Z_max"]


def test_sweep_degrades_monotonically_from_the_default():
    rows = A.wordlength_sweep(A.MODERATE, ks=(0, 8), scenarios=A.SCENARIOS[:1], duration_s=DUR)
    assert rows[0]["e_fmt"] == "s1.14" and rows[1]["e_fmt"] == "s1.6"
    assert rows[1]["du_max"] > 10 * rows[0]["du_max"]


def test_reduced_table_rejects_bad_k():
    with pytest.raises(ValueError):
        A.reduced_table(-1)


@pytest.mark.slow
def test_cli_quick(tmp_path):
    from afsmc_cli.main import main

    assert main(["accuracy", "--quick", "--out", str(tmp_path)]) == 0
    text = (tmp_path / "accuracy.md").read_text()
    assert "## 2. Error budget" in text and "all checks pass" in text
    for png in ("budget.png", "closed_loop.png", "sweep.png"):
        assert (tmp_path / png).stat().st_size > 1000
