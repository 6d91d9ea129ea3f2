"""The comfort objective (studies/tuning/comfort_objective.py) on constructed values worked by
hand, and the evaluator's comfort columns against the offline metrics of the same run."""

import numpy as np
import pytest

from firmware_model.gains import default_gains
from closedloop.evaluate import EV_COMFORT, EV_INDEX, N_EV, evaluate_batch
from closedloop.loop import run_closed_loop
from studies.tuning.comfort_objective import ComfortObjective, columns, comfort_scores
from studies.tuning.problem import PROTOCOLS, road_scores
from plant import comfort
from plant.params import ConfigError, VehicleParams
from plant.sim import make_excitation

OB = ComfortObjective()
PASSIVE = {
    "heave_wk_rms": np.array([0.4, 0.8]),
    "roll_w_rms": np.array([0.2, 0.1]),
    "pitch_w_rms": np.array([0.1, 0.05]),
    "tyre_load_rms_n": np.array([500.0, 900.0]),
    "travel_max_m": np.array([0.03, 0.09]),  # road 2: passive itself needs more than 0.08 m
    "cost1": np.array([10.0, 20.0]),
    "cost2": np.array([1.0, 2.0]),
}


def _active(**over):
    a = {k: v[None, :].copy() for k, v in PASSIVE.items()}
    a["saturation_fraction"] = np.zeros((1, 2))
    a["command_hf_fraction"] = np.zeros((1, 2))
    a["diverged"] = np.zeros((1, 2))
    for k, v in over.items():
        a[k] = np.array(v, dtype=np.float64)[None, :]
    return a


def test_passive_scores_one():
    br = comfort_scores(_active(), PASSIVE, OB)
    np.testing.assert_array_equal(br.score, 1.0)
    assert br.feasible.all() and not br.diverged.any()


def test_vibration_total_value_ratio_by_hand():
    """The default combination: ISO 2631-1's vibration total value, sqrt of the sum of squares
    of the three weighted axes (the roll / pitch metrics carry their 0.63 / 0.40 m/rad), active
    over passive. Road 1: sqrt(0.2^2 + 0.1^2 + 0.1^2) / sqrt(0.4^2 + 0.2^2 + 0.1^2) = sqrt(0.06 /
    0.21); road 2: sqrt(0.64 + 0.0025 + 0.01) / sqrt(0.64 + 0.01 + 0.0025) = 1 (roll and pitch
    swap their values: the total value does not care which axis carries the vibration)."""
    assert OB.combine == "total"
    br = comfort_scores(_active(heave_wk_rms=[0.2, 0.8], roll_w_rms=[0.1, 0.05], pitch_w_rms=[0.1, 0.1]), PASSIVE, OB)
    np.testing.assert_allclose(br.score[0], [(0.06 / 0.21) ** 0.5, 1.0], rtol=1e-14)
    assert PROTOCOLS["comfort"].objective.combine == "total"
    with pytest.raises(ConfigError, match="combine = 'mean' must be one of total, weighted"):
        ComfortObjective(combine="mean")


def test_weighted_ratios_by_hand():
    ob = ComfortObjective(combine="weighted")
    br = comfort_scores(_active(heave_wk_rms=[0.2, 0.8], roll_w_rms=[0.1, 0.05], pitch_w_rms=[0.1, 0.1]), PASSIVE, ob)
    np.testing.assert_allclose(br.score[0], [0.5 * 0.5 + 0.25 * 0.5 + 0.25 * 1.0, 0.5 * 1.0 + 0.25 * 0.5 + 0.25 * 2.0])
    np.testing.assert_allclose(br.cost1_n, 1.0)


@pytest.mark.parametrize(
    "key,ok,bad,excess",
    [
        ("travel_max_m", [0.08, 0.09], [0.088, 0.099], [0.1, 0.1]),  # limit 0.08 m, or passive's 0.09 m
        ("tyre_load_rms_n", [600.0, 1080.0], [660.0, 1188.0], [0.1 / 1.0, 0.1]),  # 1.2 x passive
        ("saturation_fraction", [0.05, 0.0], [0.06, 0.0], [0.2, 0.0]),
        ("command_hf_fraction", [0.05, 0.05], [0.055, 0.0], [0.1, 0.0]),
    ],
)
def test_each_constraint_bites_at_its_limit(key, ok, bad, excess):
    good = comfort_scores(_active(**{key: ok}), PASSIVE, OB)
    assert good.feasible.all() and np.all(good.penalty == 0.0)
    br = comfort_scores(_active(**{key: bad}), PASSIVE, OB)
    np.testing.assert_allclose(br.penalty[0], excess, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(br.score[0], 1.0 + OB.penalty_weight * np.array(excess), rtol=1e-9)


def test_diverged_and_tiny_passive_modes():
    br = comfort_scores(_active(diverged=[1.0, 0.0], heave_wk_rms=[np.inf, 0.8]), PASSIVE, OB)
    assert br.score[0, 0] == OB.diverged_cost and br.diverged[0, 0] and not br.feasible[0, 0]
    quiet = dict(PASSIVE, roll_w_rms=np.array([0.0, 0.1]))
    br = comfort_scores(_active(roll_w_rms=[5e-4, 0.1]), quiet, OB)  # floored at 1e-3 m/s^2
    assert br.roll_n[0, 0] == pytest.approx(0.5)


def test_bad_objective_settings_are_named():
    with pytest.raises(ConfigError, match="tyre_ratio_limit = 0.0 is out of range"):
        ComfortObjective(tyre_ratio_limit=0.0)
    with pytest.raises(ConfigError, match="needs 'travel_max_m'"):
        comfort_scores({k: v[None] for k, v in PASSIVE.items() if k != "travel_max_m"}, PASSIVE, OB)


def test_evaluator_comfort_columns_equal_offline_metrics_and_problem_uses_them():
    v = VehicleParams()
    ex = [make_excitation("iso8608:C", tq, duration_s=1.5, speed_mps=20.0, seed=s, vehicle=v) for s, tq in ((3, None), (4, "braking"))]
    batch = evaluate_batch(v, ex, "afsmc", [default_gains("afsmc")]).table[0]
    passive = evaluate_batch(v, ex, "passive", np.zeros((1, 4, 8))).table[0]
    assert batch.shape[-1] == N_EV
    for r, e in enumerate(ex):
        for ctrl, row in (("afsmc", batch[r]), ("passive", passive[r])):
            off = comfort.comfort_metrics(run_closed_loop(v, e, ctrl), v)  # command = the valve command
            for i, k in enumerate(comfort.COMFORT_KEYS):
                assert row[EV_COMFORT + i] == pytest.approx(off[k], rel=1e-9, abs=1e-15), (ctrl, k)
    assert batch[0, EV_COMFORT + comfort.COMFORT_KEYS.index("command_hf_fraction")] > 0.0
    br = road_scores(passive[None], passive, PROTOCOLS["comfort"].report_objective)
    np.testing.assert_array_equal(br.score, 1.0)
    assert set(columns(passive, EV_INDEX)) >= {"heave_wk_rms", "tyre_load_rms_n", "command_hf_fraction"}


def test_margin_tightens_every_limit():
    """With margin m each limit is limit x (1 - m): a value at the plain limit is a violation of
    1 / (1 - m) - 1 (relative), and a value at the tightened limit is feasible."""
    m = 0.15
    ob = ComfortObjective(margin=m)
    for key, at_limit in (("travel_max_m", [0.08, 0.09]), ("tyre_load_rms_n", [600.0, 1080.0]),
                          ("saturation_fraction", [0.05, 0.05]), ("command_hf_fraction", [0.05, 0.05])):  # fmt: skip
        low_travel = {} if key == "travel_max_m" else {"travel_max_m": [0.03, 0.05]}  # passive's 0.09 is over 0.85 x 0.09
        br = comfort_scores(_active(**low_travel, **{key: at_limit}), PASSIVE, ob)
        np.testing.assert_allclose(br.penalty[0], 1.0 / (1.0 - m) - 1.0, rtol=1e-12, err_msg=key)
        inside = comfort_scores(_active(**low_travel, **{key: list(np.array(at_limit) * (1.0 - m))}), PASSIVE, ob)
        assert inside.feasible.all(), key
    with pytest.raises(ConfigError, match="margin = 0.6 is out of range"):
        ComfortObjective(margin=0.6)


def test_the_tyre_limit_takes_its_own_margin_and_reports_drop_both():
    """Training: peaks x (1 - margin), the tyre RMS ratio x (1 - rms_margin); the reports and
    validation use neither. A tyre ratio of 1.10: inside 1.2 x 0.95 = 1.14 but outside the peaks'
    1.2 x 0.85 = 1.02, by hand."""
    # 1.10 x passive on both roads; travel inside the peaks' margin on both (passive's own 0.09 m
    # on road 2 is over 0.85 x 0.09)
    a = _active(tyre_load_rms_n=[550.0, 990.0], travel_max_m=[0.03, 0.07])
    both = ComfortObjective(margin=0.15, rms_margin=0.05)
    assert comfort_scores(a, PASSIVE, both).feasible.all()
    old = ComfortObjective(margin=0.15)  # rms_margin None: the peaks' margin, as before
    np.testing.assert_allclose(comfort_scores(a, PASSIVE, old).penalty[0], 1.10 / 1.02 - 1.0, rtol=1e-12)
    tight = ComfortObjective(margin=0.0, rms_margin=0.1)  # 1.08: the rms margin alone bites
    np.testing.assert_allclose(comfort_scores(a, PASSIVE, tight).penalty[0], 1.10 / 1.08 - 1.0, rtol=1e-12)
    proto = PROTOCOLS["comfort"]
    assert (proto.objective.margin, proto.objective.rms_margin) == (0.15, 0.05)
    rep = proto.report_objective
    assert comfort_scores(_active(tyre_load_rms_n=[599.0, 1079.0]), PASSIVE, rep).feasible.all()  # 1.198 < 1.2
    with pytest.raises(ConfigError, match="rms_margin = 0.7 is out of range"):
        ComfortObjective(rms_margin=0.7)
