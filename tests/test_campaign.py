"""Campaign spec, sampling, the chunk adapter and the result store (no Dask here: see
tests/test_campaign_dask.py)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

pytest.importorskip("pyarrow")

from plant.params import ConfigError, VehicleParams
from studies.campaign import chunk as ch
from studies.campaign import engine, report
from studies.campaign.spec import parse_spec, road_string, sample_inputs, unit_coordinates

BASE = """
[campaign]
seed = 11
samples = 10
chunk_samples = 4
duration_s = 0.5
controllers = {controllers}
[vehicle]
sprung_mass_kg = {{ uniform = [1300.0, 1700.0] }}
tyre_stiffness_n_per_m = {{ scale = [0.9, 1.1] }}
damper_rear_ns_per_m = {{ normal = [1620.0, 100.0] }}
[road]
kind = {{ choice = ["random", "iso8608"] }}
amplitude_m = {{ uniform = [0.01, 0.07] }}
iso_class = {{ choice = ["B", "C"] }}
speed_mps = {{ uniform = [10.0, 30.0] }}
"""


def make_spec(controllers='["passive", "afsmc"]', extra="", **fmt):
    return parse_spec(BASE.format(controllers=controllers) + extra)


# ---------------------------------------------------------------------------------------------
# Spec errors: one line, naming the field and the allowed range


@pytest.mark.parametrize(
    "extra, needle",
    [
        ("[sensors]\nnoise_std = 0.01\n", "sensors.noise_std: must be 0 or a table of channels"),
        ("[sensors]\nnoise_std = { Q = 0.01 }\n", "unknown channel 'Q'"),
        ("[sensors]\nnoise_std = { Z = 5.0 }\n", "sensors.noise_Z: 5.0 is out of range (allowed 0 <= value <= 0.1)"),
        ("[sensors]\ndelay_samples = 2\n", "sensors.delay_samples: 2.0 is out of range"),
        ("[sensors]\ndelay_samples = { uniform = [0.0, 1.0] }\n", "use 0, 1 or {choice = [0, 1]}"),
        ("[can]\nfaults = ['drop:0.1']\n", "can.faults: faults hit CAN frames, and the frames quantise"),
        ("[can]\nquantization = true\nfaults = ['drop:1.5']\n", "can.faults[0]: fault 'drop:1.5': probability 1.5 must be in 0..1"),
        ("[can]\nquantization = true\nfaults = ['kill-ecu:1']\n", "kill-ecu needs a HIL session"),
        ("[can]\nquantization = true\nfaults = [{ fault = 'delay@plant', p = 0.1 }]\n", "takes no probability"),
        ("[can]\nquantization = true\nfaults = [{ fault = 'drop@moon', p = 0.1 }]\n", "side '@moon'"),
        ("[can]\nquantization = true\nfaults = [{ fault = 'drop', p = { uniform = [0.0, 2.0] } }]\n", "can.fault0.p: uniform reaches 2"),
        ("[torque]\nlevel_g = 3.0\n", "allowed 0 < value <= 1.5"),
        ("[bogus]\nx = 1\n", "unknown section [bogus]"),
        ("[constraints]\ntravel_limit_m = -1.0\n", "constraints.travel_limit_m"),
    ],
)
def test_spec_errors_name_the_field(extra, needle):
    with pytest.raises(ConfigError) as e:
        make_spec(extra=extra)
    msg = str(e.value)
    assert needle in msg and "\n" not in msg


@pytest.mark.parametrize(
    "old, new, needle",
    [
        ('controllers = ["passive", "afsmc"]', 'controllers = ["passive", "lqr9"]', "'lqr9' is not one of passive, smc, afsmc, afsmc-fixed"),
        ("sprung_mass_kg = { uniform = [1300.0, 1700.0] }", "sprung_mass_kg = { uniform = [-5.0, 1700.0] }", "outside the allowed 0 < value"),
        ("sprung_mass_kg = { uniform = [1300.0, 1700.0] }", "sprung_mas_kg = 1400.0", "unknown vehicle parameter 'sprung_mas_kg'"),
        ("damper_rear_ns_per_m = { normal = [1620.0, 100.0] }", "damper_rear_ns_per_m = { normal = [100.0, 50.0] }", "truncated at +-3 sigma"),
        ("amplitude_m = { uniform = [0.01, 0.07] }", "amplitude_m = { uniform = [0.01, 0.7] }", "road.amplitude_m: uniform reaches 0.7"),
        ('iso_class = { choice = ["B", "C"] }', 'iso_class = { choice = ["B", "Q"] }', "'Q' is not one of A, B"),
        ("samples = 10", "samples = 0", "campaign.samples: 0 must be an integer in [1,"),
        ("seed = 11", "seed = 11\nsampler = 'halton'", "'halton' is not one of sobol, lhs, mc"),
        ("speed_mps = { uniform = [10.0, 30.0] }", "speed_mps = { gamma = [1.0, 2.0] }", "a distribution is one of"),
    ],
)
def test_spec_value_errors(old, new, needle):
    text = BASE.format(controllers='["passive", "afsmc"]')
    assert old in text
    with pytest.raises(ConfigError) as e:
        parse_spec(text.replace(old, new))
    assert needle in str(e.value) and "\n" not in str(e.value)


def test_controllers_come_from_the_loop_registry(monkeypatch):
    """A controller added to the closed loop's registry is accepted without touching the engine;
    one the batch evaluator cannot run goes through the fused loop."""
    from closedloop import registry

    new = registry.ControllerSpec("future-law", registry.FAMILY_FIXED, 2, "afsmc", "a registry newcomer")
    monkeypatch.setattr(registry, "CONTROLLERS", {**registry.CONTROLLERS, new.name: new})
    monkeypatch.setattr(registry, "CONTROLLER_NAMES", registry.CONTROLLER_NAMES + (new.name,))
    spec = make_spec(controllers='["future-law", "afsmc"]')
    assert spec.controllers == ("passive", "future-law", "afsmc")  # passive always runs, first
    from studies.campaign.spec import controller_lists

    assert controller_lists(spec) == (("passive", "afsmc"), ("future-law",))


# ---------------------------------------------------------------------------------------------
# Sampling: inputs depend on (seed, index) only


@pytest.mark.parametrize("sampler", ["sobol", "lhs", "mc"])
def test_inputs_do_not_depend_on_chunking(sampler):
    spec = make_spec(extra="")
    spec = parse_spec(BASE.format(controllers='["passive"]').replace("seed = 11", f"seed = 11\nsampler = '{sampler}'"))
    whole = sample_inputs(spec, 0, 10)
    parts = sample_inputs(spec, 0, 3) + sample_inputs(spec, 3, 4) + sample_inputs(spec, 4, 10)
    assert whole == parts
    other_seed = parse_spec(BASE.format(controllers='["passive"]').replace("seed = 11", f"seed = 12\nsampler = '{sampler}'"))
    assert sample_inputs(other_seed, 0, 10) != whole


def test_sobol_points_are_scipys_sequence_and_lhs_is_stratified():
    from scipy.stats import qmc

    spec = make_spec()
    d = len(spec.sampled)
    ref = qmc.Sobol(d, scramble=True, seed=11).random(16)
    np.testing.assert_array_equal(unit_coordinates(spec, 5, 13), ref[5:13])
    lhs = parse_spec(BASE.format(controllers='["passive"]').replace("seed = 11", "seed = 11\nsampler = 'lhs'"))
    u = unit_coordinates(lhs, 0, 10)
    for col in u.T:  # one point in each of the 10 strata per dimension (Latin hypercube)
        assert sorted(np.floor(col * 10).astype(int)) == list(range(10))


def test_distributions_map_to_their_ranges():
    spec = make_spec()
    rows = sample_inputs(spec, 0, 64 if spec.samples >= 64 else spec.samples)
    nominal = VehicleParams()
    for r in rows:
        assert 1300.0 <= r["vehicle.sprung_mass_kg"] <= 1700.0
        assert 0.9 * nominal.tyre_stiffness_n_per_m <= r["vehicle.tyre_stiffness_n_per_m"] <= 1.1 * nominal.tyre_stiffness_n_per_m
        assert abs(r["vehicle.damper_rear_ns_per_m"] - 1620.0) <= 300.0
        assert r["vehicle.pitch_inertia_kgm2"] == nominal.pitch_inertia_kgm2  # not sampled: nominal
        assert r["road.kind"] in ("random", "iso8608")
        s = road_string(r)
        assert s == (f"random:{r['road.amplitude_m']!r}" if r["road.kind"] == "random" else f"iso8608:{r['road.iso_class']}")
    # the normal's inverse CDF: the median coordinate is the mean
    d = spec.input("vehicle.damper_rear_ns_per_m")
    assert d.value(0.5) == pytest.approx(1620.0, abs=1e-9)
    from scipy.stats import norm

    lo = norm.cdf(-3.0)
    assert d.value(0.0) == pytest.approx(1620.0 - 300.0)
    assert d.value(0.25) == pytest.approx(1620.0 + 100.0 * norm.ppf(lo + 0.25 * (1 - 2 * lo)))


# ---------------------------------------------------------------------------------------------
# The chunk adapter


@pytest.fixture(scope="module")
def afsmc_chunk():
    spec = parse_spec(BASE.format(controllers='["passive", "afsmc"]'))
    return spec, ch.evaluate_chunk(spec, 2, 5)


def test_chunk_rows_and_ratios(afsmc_chunk):
    spec, t = afsmc_chunk
    c = t.to_pydict()
    assert c["sample"] == [2, 2, 3, 3, 4, 4] and c["controller"] == ["passive", "afsmc"] * 3
    for i in range(0, 6, 2):
        for k in ch.RATIO_METRICS:
            assert c[f"ratio_{k}"][i] == 1.0
            assert c[f"ratio_{k}"][i + 1] == c[k][i + 1] / c[k][i]
    # the inputs in the row rebuild the sample: same metrics from the fused loop, independently
    from closedloop.loop import run_closed_loop
    from studies.campaign.spec import vehicle_of

    row = {k: c[k][3] for k in c}
    v = vehicle_of(row)
    exc = ch.excitation_of(spec, row, v)
    res = run_closed_loop(v, exc, "afsmc", gains=spec.gains["afsmc"])
    lm = ch.loop_metrics(res, v)
    for k in ch.METRICS:
        assert lm[k] == pytest.approx(c[k][3], rel=1e-9, abs=1e-12), k


def test_heave_and_tyre_columns_match_ride_metrics(afsmc_chunk):
    """The batch evaluator's new columns against plant.metrics on the stored trajectory."""
    from plant import metrics
    from plant.sim import simulate
    from studies.campaign.spec import vehicle_of

    spec, t = afsmc_chunk
    c = t.to_pydict()
    row = {k: c[k][0] for k in c}  # passive: the open-loop plant with the actuator removed
    v = vehicle_of(row)
    res = simulate(v, ch.excitation_of(spec, row, v))
    m = metrics.ride_metrics(res, v)
    assert c["heave_acc_rms"][0] == pytest.approx(m["heave_acc_rms"], rel=1e-9)
    z_dot, w_dot = res.x[:, 7:10] @ v.corner_transform().T, res.x[:, 10:14]
    dyn = metrics.dynamic_tyre_loads_n(res.W, w_dot, res.road_m, res.road_rate_mps, v)
    assert c["tyre_load_ratio_max"][0] == pytest.approx(np.max(np.abs(dyn) / metrics.static_tyre_loads_n(v)), rel=1e-9)
    assert c["travel_max_m"][0] == pytest.approx(m["susp_travel_max"], rel=1e-12)


DIVERGE = """
[campaign]
seed = 1
samples = 4
chunk_samples = 4
duration_s = 0.3
controllers = {controllers}
[vehicle]
spring_front_n_per_m = {{ choice = [19960.0, 1.0e11] }}
"""


@pytest.mark.parametrize("controllers", ['["passive", "afsmc"]', '["passive", "afsmc-fixed"]'])
def test_diverged_runs_are_recorded_with_their_inputs(controllers):
    """An RK4 step of 0.1 ms is unstable for a 1e11 N/m suspension spring (omega dt ~ 5): those runs
    diverge, on both the batch and the fused-loop path, and keep their rows. (A 1e11 N/m tyre no
    longer does: since the tyre cannot pull (issue 14) its unstable swing is cut off on the lift
    side and the wheel chatters, bounded; the lift-off counts and warning show it instead.)"""
    spec = parse_spec(DIVERGE.format(controllers=controllers))
    c = ch.evaluate_chunk(spec, 0, 4).to_pydict()
    assert len(c["sample"]) == 8
    stiff = np.array(c["vehicle.spring_front_n_per_m"]) > 1e10
    assert stiff.any() and (~stiff).any()
    np.testing.assert_array_equal(np.array(c["diverged"]), stiff)
    assert all(np.isinf(c["cost1"][i]) and np.isnan(c["ratio_cost1"][i]) for i in np.flatnonzero(stiff))
    assert all(np.isfinite(c["cost1"][i]) for i in np.flatnonzero(~stiff))


# ---------------------------------------------------------------------------------------------
# Store: atomic chunk files, resume check


def test_chunk_files_are_checked_before_being_skipped(tmp_path, afsmc_chunk):
    spec, t = afsmc_chunk
    engine.prepare_dir(spec, tmp_path)
    chunks = engine.plan(spec)
    assert [(c.first, c.stop) for c in chunks] == [(0, 4), (4, 8), (8, 10)]
    assert [(c.first, c.stop) for c in engine.plan(spec, limit=5)] == [(0, 4), (4, 5)]
    c1 = engine.Chunk(1, 2, 5)  # what afsmc_chunk holds
    assert not engine.chunk_done(tmp_path, c1, 2)
    path = engine.write_chunk(tmp_path, c1, t, {"elapsed_s": 1.0})
    assert engine.chunk_done(tmp_path, c1, 2)
    assert not list((tmp_path / "chunks").glob(".*tmp*"))  # the temporary name is gone
    assert not engine.chunk_done(tmp_path, engine.Chunk(1, 2, 6), 2)  # a --limit run's short chunk
    assert not engine.chunk_done(tmp_path, c1, 3)  # wrong row count
    assert not engine.chunk_done(tmp_path, engine.Chunk(1, 3, 6), 2)  # same row count, other samples
    path.write_bytes(path.read_bytes()[:100])  # a torn file (no atomic rename) is recomputed
    assert not engine.chunk_done(tmp_path, c1, 2)


def test_a_write_that_dies_midway_leaves_no_chunk_file(tmp_path, afsmc_chunk, monkeypatch):
    spec, t = afsmc_chunk
    engine.prepare_dir(spec, tmp_path)

    def torn_write(table, where, **kw):
        Path(where).write_bytes(b"PAR1 partial")
        raise OSError("disk full")

    monkeypatch.setattr(engine.pq, "write_table", torn_write)
    with pytest.raises(OSError):
        engine.write_chunk(tmp_path, engine.Chunk(1, 2, 5), t)
    assert not (tmp_path / "chunks" / "chunk-000001.parquet").exists()


def test_output_folder_of_another_spec_is_refused(tmp_path):
    engine.prepare_dir(make_spec(), tmp_path)
    other = parse_spec(BASE.format(controllers='["passive", "afsmc"]').replace("seed = 11", "seed = 12"))
    with pytest.raises(ConfigError, match="different digest"):
        engine.prepare_dir(other, tmp_path)
    # more samples of the same campaign is the same campaign (Sobol/MC points do not move)
    more = parse_spec(BASE.format(controllers='["passive", "afsmc"]').replace("samples = 10", "samples = 20"))
    engine.prepare_dir(more, tmp_path)


# ---------------------------------------------------------------------------------------------
# Report


def test_report_numbers_on_constructed_ratios(tmp_path, afsmc_chunk):
    """Ratios set to a known monotone function of one input: Spearman must find it (rho = 1),
    the worse-than-passive share and the worst case follow from the constructed values."""
    import pyarrow as pa

    spec, t = afsmc_chunk
    engine.prepare_dir(spec, tmp_path)
    c = t.to_pydict()
    mass = np.array(c["vehicle.sprung_mass_kg"])
    is_a = np.array(c["controller"]) == "afsmc"
    # 0.5 .. 1.5, increasing in mass but not linearly (a Pearson coefficient would be < 1)
    constructed = np.where(is_a, 0.5 + ((mass - 1300.0) / 400.0) ** 5, 1.0)
    t2 = t.set_column(t.schema.get_field_index("ratio_cost_tableV"), "ratio_cost_tableV", pa.array(constructed))
    engine.write_chunk(tmp_path, engine.Chunk(1, 2, 5), t2)
    res = report.summarise(tmp_path)
    a = res["controllers"]["afsmc"]
    assert a["cost_tableV"]["drivers"][0] == ("vehicle.sprung_mass_kg", pytest.approx(1.0))
    assert a["cost_tableV"]["worse_than_passive"] == pytest.approx(np.mean(constructed[is_a] > 1.0))
    assert a["worst"][0]["sample"] == int(np.array(c["sample"])[is_a][np.argmax(constructed[is_a])])
    assert sum(res["by_amplitude"]["controllers"]["afsmc"]["n"]) == int(is_a.sum())  # every run in one bin
    md, png = report.write_report(tmp_path)
    assert "| afsmc | 3 | 0 | cost_tableV |" in md.read_text() and png.stat().st_size > 1000


@pytest.mark.parametrize("kind", ["random", "iso8608", "bump", "pothole", "sine", "zero"])
def test_every_road_kind_and_torque_builds_a_plant_excitation(kind):
    """The spec's road and torque strings are what plant.roads / plant.torques parse, with the
    sampled numbers in them."""
    from plant.roads import parse_road
    from plant.torques import parse_torque

    text = BASE.format(controllers='["passive"]').replace('kind = { choice = ["random", "iso8608"] }', f'kind = "{kind}"')
    text += '[torque]\nkind = { choice = ["braking", "cornering"] }\nlevel_g = { uniform = [0.2, 0.6] }\n'
    spec = parse_spec(text)
    for row in sample_inputs(spec, 0, 4):
        road = parse_road(road_string(row))
        assert road.kind == kind
        if kind in ("random", "sine", "bump", "pothole"):
            assert road.height_m == row["road.amplitude_m"]
        from studies.campaign.spec import torque_string

        tq = parse_torque(torque_string(row))
        assert tq.events[0].kind == row["torque.kind"] and tq.events[0].level_g == row["torque.level_g"]
    c = ch.evaluate_chunk(spec, 0, 1).to_pydict()
    assert c["road"][0] == road_string(sample_inputs(spec, 0, 1)[0]) and not c["diverged"][0]


def test_can_quantization_is_wired():
    base = BASE.format(controllers='["passive", "afsmc"]')
    plain = ch.evaluate_chunk(parse_spec(base), 0, 1).to_pydict()
    quant = ch.evaluate_chunk(parse_spec(base + "[can]\nquantization = true\n"), 0, 1).to_pydict()
    assert plain["cost1"][0] == quant["cost1"][0]  # passive: no controller, nothing quantised
    assert plain["cost1"][1] != quant["cost1"][1]
    # and it is the DBC scaling of the fused loop: the same run through run_closed_loop
    from closedloop.loop import run_closed_loop
    from studies.campaign.spec import vehicle_of

    spec = parse_spec(base)
    row = sample_inputs(spec, 0, 1)[0]
    v = vehicle_of(row)
    res = run_closed_loop(v, ch.excitation_of(spec, row, v), "afsmc", gains=spec.gains["afsmc"],
                          can_quantization=True)
    assert ch.loop_metrics(res, v)["cost1"] == pytest.approx(quant["cost1"][1], rel=1e-9)


def test_report_compares_each_fixed_point_firmware_with_its_own_float_design():
    """Synthetic rows: every (firmware, float design) pair is differenced sample by sample on its
    own rows (afsmc-force-fixed against afsmc-force, not against the paper's afsmc)."""
    from studies.campaign.chunk import COMFORT_METRICS
    from studies.campaign.report import _fixed_vs_float

    ctrl = np.array(["afsmc", "afsmc-fixed", "afsmc-force", "afsmc-force-fixed"] * 3)
    sample = np.repeat(np.arange(3), 4)
    base = {"afsmc": 1.0, "afsmc-fixed": 1.5, "afsmc-force": 0.8, "afsmc-force-fixed": 0.8 + 1e-4}
    cols = {"controller": ctrl, "sample": sample, "diverged": np.zeros(12, dtype=bool),
            "saturation_fraction": np.zeros(12)}
    for k in COMFORT_METRICS:
        cols[f"ratio_{k}"] = np.array([base[c] for c in ctrl]) * (1.0 + 0.1 * sample)
    f = _fixed_vs_float(cols, "afsmc-force-fixed", "afsmc-force")
    assert f["samples"] == 3 and f["float"] == "afsmc-force"
    assert f["ratio_cost1"]["max_abs"] == pytest.approx(1e-4 * 1.2)
    assert f["ratio_cost1"]["median"] == pytest.approx(1e-4 * 1.1)
    assert _fixed_vs_float(cols, "afsmc-fixed", "afsmc")["ratio_cost1"]["max_abs"] == pytest.approx(0.5 * 1.2)
