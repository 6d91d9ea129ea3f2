"""The suspension tuning problem (studies/tuning/problem.py) and `afsmc tune` (afsmc_cli/tune_cmd.py, studies/tuning/run.py)."""

from __future__ import annotations

import json
import math

from dataclasses import replace

import numpy as np
import pytest

from firmware_model import reference as ref
from firmware_model.config import ControllerConfig
from firmware_model.gains import default_gains, gain_bounds, load_gains, paper_table_iv
from afsmc_cli.main import main
from closedloop.evaluate import EV_COST1, EV_COST2, EV_DIVERGED, EV_PRESSURE_MAX, EV_SAT_FRAC, EV_TRAVEL_MAX, N_EV
from closedloop.loop import run_closed_loop
from studies.tuning.run import run_tuning
from studies.tuning.problem import PROTOCOLS, Objective, RoadSet, SuspensionProblem, road_scores
from plant import metrics
from plant.model import X_PL
from plant.params import ConfigError, VehicleParams

QUICK = PROTOCOLS["quick"]
VEHICLE = VehicleParams()
CONFIG = ControllerConfig()
PROVENANCE_KEYS = ("protocol", "seed", "mode", "cost", "cost_validation", "evaluations", "roads",
                   "validation_roads", "objective", "code_version", "date", "command")


@pytest.fixture(scope="module")
def roads():
    return RoadSet(QUICK.training, VEHICLE, CONFIG)


def _independent_score(controller, gains, cases, ob: Objective) -> float:
    """The documented formula, recomputed from full closed-loop runs and plant.metrics."""
    scores = []
    for case in cases:
        exc = case.excitation(VEHICLE)
        mp = metrics.ride_metrics(run_closed_loop(VEHICLE, exc, "passive"), VEHICLE)
        res = run_closed_loop(VEHICLE, exc, controller, gains=gains)
        m = metrics.ride_metrics(res, VEHICLE)
        sat = float(np.mean(np.abs(res.diag[:, :, ref.D_U_UNSAT]) > CONFIG.u_max_v))
        pressure = float(np.max(np.abs(res.x[:, X_PL:X_PL + 4]))) / VEHICLE.supply_pressure_pa
        travel_lim = max(ob.travel_limit_m, mp["susp_travel_max"])
        pen = (max(0.0, m["susp_travel_max"] / travel_lim - 1.0)
               + max(0.0, sat - ob.saturation_limit) / ob.saturation_limit
               + max(0.0, pressure - ob.pressure_limit))
        c = (m["cost1"] / mp["cost1"] + ob.cost2_weight * m["cost2"] / mp["cost2"]) / (1.0 + ob.cost2_weight)
        scores.append(c + ob.penalty_weight * pen)
    return float(np.mean(scores))


@pytest.mark.parametrize("controller, gains", [("smc", default_gains("smc")), ("afsmc", paper_table_iv())])
def test_objective_equals_independent_recomputation(roads, controller, gains):
    prob = SuspensionProblem(controller, roads, objective=QUICK.objective)
    got = prob(prob.from_gains(gains)[None])[0]
    want = _independent_score(controller, gains, QUICK.training, QUICK.objective)
    assert got == pytest.approx(want, rel=1e-9)
    assert prob.n_evals == 1


def test_passive_scores_one_and_modes_agree(roads):
    # Normalisation: passive's own rows give exactly 1 per road.
    assert np.all(road_scores(roads.passive[None], roads.passive, Objective()).score == 1.0)
    shared = SuspensionProblem("smc", roads, mode="shared")
    corner = SuspensionProblem("smc", roads, mode="per-corner")
    assert shared.dim == 8 and corner.dim == 32
    rng = np.random.default_rng(3)
    x = shared.lower + rng.random(8) * (shared.upper - shared.lower)
    assert shared(x[None])[0] == corner(np.tile(x, 4)[None])[0]
    # One row per candidate, rows independent of the batch they are in.
    X = corner.lower + rng.random((3, 32)) * (corner.upper - corner.lower)
    batch = corner(X)
    assert batch.shape == (3,)
    assert batch[1] == corner(X[1:2])[0]


def _table(cols=None):
    t = np.zeros((1, 1, N_EV))
    base = {EV_COST1: 100.0, EV_COST2: 2.0, EV_TRAVEL_MAX: 0.02, EV_SAT_FRAC: 0.0, EV_PRESSURE_MAX: 0.5}
    base.update(cols or {})
    for k, v in base.items():
        t[0, 0, k] = v
    return t


def test_penalties_fire_with_documented_size():
    ob = Objective()
    passive = _table()[0]
    ok = road_scores(_table({EV_COST1: 50.0, EV_COST2: 4.0}), passive, ob)
    assert ok.score[0, 0] == pytest.approx((0.5 + 0.5 * 2.0) / 1.5) and ok.penalty[0, 0] == 0.0
    travel = road_scores(_table({EV_TRAVEL_MAX: 0.1}), passive, ob)
    assert travel.penalty[0, 0] == pytest.approx(0.1 / 0.08 - 1.0)
    assert travel.score[0, 0] == pytest.approx(1.0 + 10.0 * 0.25)
    # On a road where passive itself uses 0.12 m, the limit is passive's travel.
    rough = _table({EV_TRAVEL_MAX: 0.12})[0]
    assert road_scores(_table({EV_TRAVEL_MAX: 0.12}), rough, ob).penalty[0, 0] == 0.0
    assert road_scores(_table({EV_TRAVEL_MAX: 0.15}), rough, ob).penalty[0, 0] == pytest.approx(0.25)
    sat = road_scores(_table({EV_SAT_FRAC: 0.15}), passive, ob)
    assert sat.penalty[0, 0] == pytest.approx((0.15 - 0.05) / 0.05)
    assert road_scores(_table({EV_SAT_FRAC: 0.05}), passive, ob).penalty[0, 0] == 0.0
    press = road_scores(_table({EV_PRESSURE_MAX: 1.2}), passive, ob)
    assert press.penalty[0, 0] == pytest.approx(0.2)
    div = _table({EV_DIVERGED: 1.0})
    div[0, 0, :EV_DIVERGED] = np.inf
    d = road_scores(div, passive, ob)
    assert d.diverged[0, 0] and d.score[0, 0] == ob.diverged_cost and np.isfinite(d.score[0, 0])


def test_saturating_candidate_is_penalised(roads):
    # Every gain at its upper bound saturates the valves most of the time.
    prob = SuspensionProblem("afsmc", roads)
    x = prob.upper[None]
    br = prob.evaluate(x)
    table, _ = roads.evaluate("afsmc", prob.to_gains(x), prob.objective)
    sat = table[0, :, EV_SAT_FRAC]
    assert np.all(sat > 0.5)
    assert np.all(br.penalty[0] >= (sat - 0.05) / 0.05)
    assert prob(x)[0] > 10.0 * np.min((sat - 0.05) / 0.05)
    passive_like = SuspensionProblem("smc", roads)(SuspensionProblem("smc", roads).from_gains(default_gains("smc"))[None])[0]
    assert prob(x)[0] > 10 * passive_like


def test_diverged_run_gets_large_finite_cost():
    rs = RoadSet(QUICK.training, VEHICLE, CONFIG)
    # Poison the road under FL from 0.05 s on: the plant state goes non-finite in that run only.
    rs.excitations[1].road_m[1000:, 0] = np.nan
    prob = SuspensionProblem("smc", rs)
    x = prob.from_gains(default_gains("smc"))[None]
    br = prob.evaluate(x)
    assert list(br.diverged[0]) == [False, True]
    assert br.score[0, 1] == prob.objective.diverged_cost
    f = prob(x)[0]
    assert np.isfinite(f) and f == pytest.approx((br.score[0, 0] + 1e3) / 2)


def test_bad_problem_settings_raise():
    with pytest.raises(ConfigError, match="mode"):
        SuspensionProblem("smc", RoadSet(QUICK.training, VEHICLE, CONFIG), mode="diagonal")
    with pytest.raises(ConfigError, match="controller"):
        SuspensionProblem("passive", RoadSet(QUICK.training, VEHICLE, CONFIG))
    with pytest.raises(ConfigError, match="cost2_weight"):
        Objective(cost2_weight=-1.0)


def _tune(tmp_path, name, *extra):
    out = tmp_path / f"{name}.json"
    rc = main(["tune", "--controller", "smc", "--protocol", "quick", "--out", str(out), "--no-progress", *extra])
    assert rc == 0
    return out


def test_quick_protocol_writes_reproducible_gain_file(tmp_path, roads):
    out = _tune(tmp_path, "a", "--seed", "3")
    g = load_gains(out)
    assert g.controller == "smc"
    prov = g.provenance
    for key in PROVENANCE_KEYS:
        assert key in prov, key
    assert prov["protocol"] == "quick" and prov["seed"] == 3 and prov["mode"] == "per-corner"
    assert prov["evaluations"] == 3 + 2 * (3 + 3)  # SN + cycles x (employed + onlookers), no scout
    assert prov["roads"] == [r.label() for r in QUICK.training]
    assert "source_digest" in prov["code_version"]
    hist = json.loads((tmp_path / "a.history.json").read_text())
    assert hist["n_evals"] == prov["evaluations"] and len(hist["history"]["best"]) == 3
    assert (tmp_path / "a.history.png").stat().st_size > 1000
    assert not (tmp_path / "a.checkpoint.json").exists()
    # The recorded cost is the loaded gains' objective on the training roads...
    prob = SuspensionProblem("smc", roads, objective=QUICK.objective)
    assert prob(prob.from_gains(g)[None])[0] == prov["cost"]
    # ... and the same seed reproduces it; another seed gives other gains.
    again = load_gains(_tune(tmp_path, "b", "--seed", "3"))
    assert again.to_array().tolist() == g.to_array().tolist() and again.provenance["cost"] == prov["cost"]
    other = load_gains(_tune(tmp_path, "c", "--seed", "4"))
    assert other.to_array().tolist() != g.to_array().tolist()


def test_resume_gives_the_same_result(tmp_path):
    straight = load_gains(_tune(tmp_path, "straight", "--seed", "5"))
    ckpt = tmp_path / "run.ckpt.json"
    # Interrupted after cycle 1 of 2 (the checkpoint then holds cycle 1).
    part = run_tuning("smc", "quick", seed=5, checkpoint=ckpt, callback=lambda info: info.cycle >= 1)
    assert part.result.n_cycles == 1
    resumed = load_gains(_tune(tmp_path, "resumed", "--seed", "5", "--checkpoint", str(ckpt), "--resume"))
    assert resumed.to_array().tolist() == straight.to_array().tolist()
    assert resumed.provenance["cost"] == straight.provenance["cost"]
    assert resumed.provenance["evaluations"] == straight.provenance["evaluations"]
    assert resumed.provenance["resumed"] is True
    assert ckpt.exists()  # an explicit checkpoint is kept


@pytest.mark.parametrize("args, message", [
    (["--seed", "-1"], "--seed -1 must be >= 0"),
    (["--out", "gains.txt"], "must be a .json file"),
    (["--resume", "--checkpoint", "missing.json"], "does not exist"),
])
def test_bad_options_exit_2(tmp_path, capsys, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    argv = ["tune", "--protocol", "quick", "--out", "g.json", "--no-progress", *args]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("afsmc tune: error:") and message in err[0]
    assert not (tmp_path / "g.json").exists()


def test_existing_checkpoint_is_not_overwritten(tmp_path, capsys):
    ckpt = tmp_path / "c.json"
    ckpt.write_text("{}")
    assert main(["tune", "--protocol", "quick", "--out", str(tmp_path / "g.json"), "--checkpoint", str(ckpt)]) == 2
    assert "pass --resume" in capsys.readouterr().err
    assert ckpt.read_text() == "{}"


@pytest.mark.parametrize("args", [["--controller", "passive"], ["--protocol", "long"], ["--mode", "diagonal"], []])
def test_bad_choices_are_usage_errors(capsys, args):
    argv = ["tune", *args] if args else ["tune", "--protocol", "quick"]  # [] : --out missing
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert "error:" in capsys.readouterr().err


def test_bounds_are_the_gain_bounds():
    for c in ("afsmc", "smc"):
        prob = SuspensionProblem(c, RoadSet(QUICK.training, VEHICLE, CONFIG))
        b = gain_bounds(c)
        assert np.array_equal(prob.to_gains(prob.lower[None])[0], np.tile(b[:, 0], (4, 1)))
        assert np.array_equal(prob.to_gains(prob.upper[None])[0], np.tile(b[:, 1], (4, 1)))
        # Kp, Ki, Kd are searched in log10: the middle of the box is the geometric mean.
        mid = prob.to_gains(((prob.lower + prob.upper) / 2)[None])[0]
        assert mid[0, 0] == pytest.approx(np.sqrt(500.0)) and mid[0, 5] == pytest.approx(5.5)
        # Out-of-box points are clipped to the box before simulation.
        g = prob.to_gains((prob.upper + 1.0)[None])[0]
        assert np.array_equal(g, np.tile(b[:, 1], (4, 1)))


# ------------------------------------------------------------------------- comfort protocol (issue 12)
from afsmc_cli import tune_cmd  # noqa: E402
from closedloop import registry  # noqa: E402
from firmware_model import outer_laws as ol  # noqa: E402
from plant import comfort  # noqa: E402
from studies.design import lqr_design  # noqa: E402
from studies.tuning.comfort_objective import ComfortObjective  # noqa: E402
from studies.tuning.force_params import ForceParams  # noqa: E402
from studies.tuning.problem import TUNABLE  # noqa: E402

CQUICK = PROTOCOLS["comfort-quick"]


def test_cli_choices_are_the_problems():
    assert tune_cmd.PROTOCOL_NAMES == tuple(PROTOCOLS)
    assert tune_cmd.TUNABLE == TUNABLE


def test_force_parameterisation_maps_faces_to_bounds_and_axles():
    fp = ForceParams("afsmc-force", VEHICLE)
    g, inner, _ = fp.candidates(np.stack([fp.upper, fp.lower, fp.from_physical([2.0, 5.0, 3.0, 7.0, 0.25, 450.0])]))
    # columns G_C 5, G_GAMMA 6, G_MU 7; corners FL, FR front, RR, RL rear; kF is inner column 0
    np.testing.assert_array_equal(g[0, :, 5:8], [[10.0, 1.0, 10.0]] * 4)
    np.testing.assert_array_equal(inner[:2, :, 0], [[900.0] * 4, [300.0] * 4])
    np.testing.assert_array_equal(g[1, :, 5:8], [[1.0, 0.0, 1.0]] * 4)
    np.testing.assert_allclose(g[2, :, 5], [2.0, 2.0, 5.0, 5.0], rtol=1e-14)
    np.testing.assert_allclose(g[2, :, 7], [3.0, 3.0, 7.0, 7.0], rtol=1e-14)
    np.testing.assert_allclose(inner[2, :, 0], 450.0, rtol=1e-14)
    base = registry.resolve_gains("afsmc-force")
    np.testing.assert_array_equal(inner[2, :, 1:], base.inner_array()[:, 1:])  # other inner gains kept
    np.testing.assert_array_equal(g[2, :, :5], base.to_array()[:, :5])
    sky = ForceParams("skyhook", VEHICLE)
    x = sky.from_physical([3000.0, 800.0, 9000.0, -200.0, 1500.0])
    want = ol.skyhook_params(c_heave_ns_per_m=3000.0, c_roll_nms_per_rad=800.0, c_pitch_nms_per_rad=9000.0,
                             c_rel_ns_per_m=-200.0, c_ground_ns_per_m=1500.0, f_max_n=VEHICLE.peak_actuator_force_n)
    np.testing.assert_allclose(sky.candidates(x[None])[0][0], want, rtol=1e-12)
    lq = ForceParams("lqr", VEHICLE)
    x = lq.from_physical([2.0, 0.5, 0.05, 1.0, 3.0, 20.0])
    phys = lq.physical(x)[0]  # 10 ** log10(v) may miss v by an ulp, which the Riccati solve amplifies
    np.testing.assert_allclose(phys, [2.0, 0.5, 0.05, 1.0, 3.0, 20.0], rtol=1e-14)
    w = lqr_design.LqrWeights(rho_travel=phys[0], rho_tyre=phys[1], rho_force=phys[2], roll=phys[3], pitch=phys[4])
    doc = lqr_design.design(VEHICLE, w, phys[5])
    np.testing.assert_allclose(lq.candidates(x[None])[0][0], ol.lqr_params_from_dict(doc), rtol=1e-12)


def _independent_comfort_score(controller, gains, actuator, cases, ob: ComfortObjective) -> float:
    """The documented comfort score, from full fused-loop runs and plant.comfort, written out."""
    keep = 1.0 - ob.margin
    keep_rms = 1.0 - (ob.margin if ob.rms_margin is None else ob.rms_margin)
    scores = []
    for case in cases:
        exc = case.excitation(VEHICLE)
        p = comfort.comfort_metrics(run_closed_loop(VEHICLE, exc, "passive"), VEHICLE)
        res = run_closed_loop(VEHICLE, exc, controller, gains=gains, actuator=actuator)
        a = comfort.comfort_metrics(res, VEHICLE)
        sat = float(np.mean(np.abs(res.u) >= 10.0)) if actuator == "hydraulic" else 0.0
        if ob.combine == "total":  # ISO 2631-1 vibration total value, active / passive
            c = math.hypot(a["heave_wk_rms"], a["roll_w_rms"], a["pitch_w_rms"]) / math.hypot(
                p["heave_wk_rms"], p["roll_w_rms"], p["pitch_w_rms"])
        else:
            c = (0.5 * a["heave_wk_rms"] / p["heave_wk_rms"] + 0.25 * a["roll_w_rms"] / p["roll_w_rms"]
                 + 0.25 * a["pitch_w_rms"] / p["pitch_w_rms"])
        pen = (max(0.0, a["travel_max_m"] / (keep * max(0.08, p["travel_max_m"])) - 1.0)
               + max(0.0, a["tyre_load_rms_n"] / p["tyre_load_rms_n"] / (1.2 * keep_rms) - 1.0)
               + max(0.0, sat - 0.05 * keep) / (0.05 * keep)
               + max(0.0, a["command_hf_fraction"] - 0.05 * keep) / (0.05 * keep))
        scores.append(c + 10.0 * pen)
    return float(np.mean(scores))


@pytest.fixture(scope="module")
def comfort_roads():
    return RoadSet(CQUICK.training, VEHICLE, CONFIG)


#: An RMS margin that makes the tyre limit bind (1.2 x 0.6 = 0.72 of passive) where the peaks'
#: 15 % would not, so the score depends on which margin the tyre constraint takes.
_RMS_OB = replace(CQUICK.objective, rms_margin=0.4)


@pytest.mark.parametrize("controller, actuator, phys, ob", [
    ("afsmc-force", "hydraulic", [[2.0, 5.0, 3.0, 7.0, 0.5, 450.0], [8.0, 1.5, 9.0, 1.0, 0.0, 800.0]], CQUICK.objective),
    ("skyhook", "ideal", [[16000.0, 2800.0, 70000.0, 1100.0, 600.0], [3000.0, 500.0, 9000.0, -800.0, 3000.0]],
     replace(CQUICK.objective, combine="weighted")),
    ("afsmc-eq", "hydraulic", [[2.0, 5.0, 3.0, 7.0, 0.5, 450.0, 0.2, -0.1, 0.5, 0.3, 800.0, 200.0, 0.01, 0.01, 0.1, 0.2],
                               [8.0, 1.5, 9.0, 1.0, 0.0, 800.0, -0.2, 0.4, -0.3, 0.8, 0.0, 3000.0, 0.05, 0.02, 1.0, 0.5]],
     _RMS_OB),
])
def test_comfort_objective_equals_independent_recomputation(comfort_roads, controller, actuator, phys, ob):
    prob = SuspensionProblem(controller, comfort_roads, objective=ob, actuator=actuator)
    X = np.stack([prob.params.from_physical(v) for v in phys])
    got = prob(X)
    for i in range(2):
        doc = prob.gain_set(X[i])
        gains = doc if controller in ("afsmc-force", "afsmc-eq") else ol.skyhook_params_from_dict(doc)
        want = _independent_comfort_score(controller, gains, actuator, CQUICK.training, ob)
        assert got[i] == pytest.approx(want, rel=1e-9), i
    assert got[0] != got[1] and prob.n_evals == 2


def test_comfort_quick_tune_writes_force_gain_files(tmp_path, comfort_roads):
    out = tmp_path / "af.json"
    assert main(["tune", "--controller", "afsmc-force", "--protocol", "comfort-quick", "--optimiser", "cma",
                 "--max-evals", "5", "--no-progress", "--out", str(out)]) == 0
    g = registry.resolve_gains("afsmc-force", out)
    prov = g.provenance
    assert g.inner is not None and 300.0 <= g.inner_array()[0, 0] <= 900.0
    assert prov["tuner"] == "cma" and prov["evaluations"] == 5 and prov["actuator"] == "hydraulic"
    assert "source_digest" in prov["code_version"] and prov["validation_roads"] == [r.label() for r in CQUICK.validation]
    # training cost is the objective with its margin; validation is scored without it (passive = 1)
    assert prov["scores"]["passive"]["validation"]["cost"] == 1.0
    assert prov["validation_objective"]["margin"] == 0.0 and prov["objective"]["margin"] == CQUICK.objective.margin
    prob = SuspensionProblem("afsmc-force", comfort_roads, objective=CQUICK.objective)
    x = prob.params.from_physical([prov["parameters"][c.name] for c in prob.params.coords])
    assert prob(x[None])[0] == pytest.approx(prov["cost"], rel=1e-12)
    sky = tmp_path / "sky.json"
    assert main(["tune", "--controller", "skyhook", "--protocol", "comfort-quick", "--n-food", "2", "--cycles", "1",
                 "--actuator", "ideal", "--no-progress", "--out", str(sky)]) == 0
    doc = json.loads(sky.read_text())
    assert doc["schema"] == ol.SKYHOOK_SCHEMA and doc["provenance"]["tuner"] == "abc"
    assert doc["provenance"]["evaluations"] == 2 + 1 * (2 + 2)
    registry.resolve_gains("skyhook", sky)


def _installed_eq_file() -> dict:
    """gains/afsmc_eq.json as plain JSON (not through GainSet)."""
    from firmware_model.gains import GAINS_DIR

    return json.loads((GAINS_DIR / "afsmc_eq.json").read_text())


def test_afsmc_eq_candidates_and_files_carry_the_end_stop():
    from firmware_model.gains import CORNER_NAMES, EquivalentGains, InnerGains

    raw = _installed_eq_file()
    want = {n: (raw["equivalent"][n]["d_end_m"], raw["equivalent"][n]["k_end_n_per_m"]) for n in CORNER_NAMES}
    assert all(k > 0.0 for _, k in want.values())  # the premise: the installed file has a stop
    fp = ForceParams("afsmc-eq", VEHICLE)
    X = np.stack([fp.lower, fp.upper, 0.5 * (fp.lower + fp.upper)])
    _, inner, eq = fp.candidates(X)
    for i in range(3):
        doc = fp.document(X[i], {})
        assert {n: (g.d_end, g.k_end) for n, g in zip(CORNER_NAMES, doc.equivalent)} == want, i
        np.testing.assert_array_equal(eq[i], doc.equivalent_array())  # what is scored is what is written
        for c, n in enumerate(CORNER_NAMES):  # the inner gains but kF (e.g. ks 20) are the file's too
            assert dict(zip(InnerGains.keys()[1:], inner[i, c, 1:])) == {k: v for k, v in raw["inner"][n].items() if k != "kF"}
    assert fp.carried()["end stop"]["corners"] == {n: {"d_end_m": d, "k_end_n_per_m": k} for n, (d, k) in want.items()}
    # from another base, corner by corner (front and rear differ here)
    base = registry.resolve_gains("afsmc-eq")
    stop = {"FL": (0.06, 90000.0), "FR": (0.06, 90000.0), "RR": (0.045, 150000.0), "RL": (0.045, 150000.0)}
    other = base.with_equivalent(tuple(EquivalentGains.from_dict({**g.to_dict(), "d_end_m": stop[n][0],
                                                                  "k_end_n_per_m": stop[n][1]}, n)
                                       for n, g in zip(CORNER_NAMES, base.equivalent)))
    doc = ForceParams("afsmc-eq", VEHICLE, other).document(X[2], {})
    assert {n: (g.d_end, g.k_end) for n, g in zip(CORNER_NAMES, doc.equivalent)} == stop
    # a base without a stop gives none, and says so
    bare = base.with_equivalent(tuple(EquivalentGains.from_dict({k: v for k, v in g.to_dict().items()
                                                                 if k not in ("d_end_m", "k_end_n_per_m")}, n)
                                      for n, g in zip(CORNER_NAMES, base.equivalent)))
    assert ForceParams("afsmc-eq", VEHICLE, bare).carried()["end stop"]["state"].startswith("none")


def test_comfort_quick_afsmc_eq_tune_keeps_the_end_stop(tmp_path):
    from firmware_model.gains import CORNER_NAMES

    raw = _installed_eq_file()
    out = tmp_path / "eq.json"
    assert main(["tune", "--controller", "afsmc-eq", "--protocol", "comfort-quick", "--optimiser", "cma",
                 "--max-evals", "3", "--no-progress", "--out", str(out)]) == 0
    written = json.loads(out.read_text())
    for n in CORNER_NAMES:
        for k in ("d_end_m", "k_end_n_per_m"):
            assert written["equivalent"][n][k] == raw["equivalent"][n][k], (n, k)
        assert written["inner"][n]["ks"] == raw["inner"][n]["ks"]
    stop = written["provenance"]["carried"]["end stop"]
    assert stop["state"].startswith("carried") and stop["corners"]["FL"]["k_end_n_per_m"] == raw["equivalent"]["FL"]["k_end_n_per_m"]
    assert written["provenance"]["carried"]["from"].startswith("gains/afsmc_eq.json")


def test_recorded_command_reproduces_a_zero_cycle_run(tmp_path):
    # `--cycles 0` (the initial colony only) is a run of its own; the provenance's command once
    # dropped it (a falsy check), so re-running the recorded command tuned the protocol's cycles.
    import shlex

    from afsmc_cli.main import build_parser

    g = load_gains(_tune(tmp_path, "zero cycles", "--seed", "2", "--cycles", "0"))  # and a space in --out
    assert g.provenance["evaluations"] == 3  # SN: the initialisation only
    argv = shlex.split(g.provenance["command"])
    assert argv[0] == "afsmc"
    again = build_parser().parse_args(argv[1:])
    assert again.cycles == 0 and again.seed == 2 and again.protocol == "quick" and again.controller == "smc"
    assert again.out == str(tmp_path / "zero cycles.json")
