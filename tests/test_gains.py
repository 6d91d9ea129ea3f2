"""Gain records and files: the paper's Table IV, bounds, round trips, and every way a file is bad."""

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_model import gains as g
from afsmc_common import ConfigError

# Table IV of the paper, typed from the paper (C1..C4), columns Kp Ki Kd lambda eta c gamma mu.
TABLE_IV = np.array([
    [339.0463, 327.3944, 137.7384, 0.88, 0.97, 7.23, 0.04, 2.68],
    [378.6278, 84.7645, 22.1319, 0.47, 0.8, 3.85, 0.03, 5.47],
    [371.3094, 352.7291, 47.663, 0.87, 0.75, 9.55, 0.07, 5.01],
    [195.5057, 14.9483, 411.5524, 0.47, 0.77, 1.31, 0.09, 6.81],
])
# The paper's section V ranges: Kp, Ki, Kd in [1, 500]; c, mu in [1, 10]; gamma, lambda, eta in [0, 1].
PAPER_BOUNDS = {"Kp": (1, 500), "Ki": (1, 500), "Kd": (1, 500), "lambda": (0, 1), "eta": (0, 1),
                "c": (1, 10), "gamma": (0, 1), "mu": (1, 10)}
GOOD = {"Kp": 10.0, "Ki": 2.0, "Kd": 3.0, "lambda": 0.5, "eta": 0.6, "c": 3.0, "gamma": 0.1, "mu": 4.0}


def _file(tmp_path, data, name="g.json"):
    p = tmp_path / name
    p.write_text(data if isinstance(data, str) else json.dumps(data))
    return p


def _good_dict():
    return g.GainSet.uniform("afsmc", GOOD).to_dict()


def test_table_iv_file_is_the_paper():
    gs = g.paper_table_iv()
    assert gs.controller == "afsmc"
    np.testing.assert_array_equal(gs.to_array(), TABLE_IV)
    assert "Table IV" in gs.provenance["source"]
    assert "C1 -> FL" in gs.provenance["mapping"] and "C4 -> RL" in gs.provenance["mapping"]



def test_default_afsmc_gains_are_the_tuned_file():
    tuned = g.default_gains("afsmc")
    assert tuned == g.load_gains(g.GAINS_DIR / "tuned_afsmc.json")
    assert tuned != g.paper_table_iv()
    assert tuned.provenance["protocol"] == "paper" and tuned.provenance["evaluations"] == 5050


def test_columns_follow_the_kernel_indices():
    a = g.paper_table_iv().to_array()
    assert a.shape == (4, g.N_GAINS) and a.dtype == np.float64
    fl = g.paper_table_iv().corners[0]
    assert (a[0, g.G_KP], a[0, g.G_KI], a[0, g.G_KD]) == (fl.kp, fl.ki, fl.kd)
    assert (a[0, g.G_LAMBDA], a[0, g.G_ETA], a[0, g.G_C], a[0, g.G_GAMMA], a[0, g.G_MU]) == (0.88, 0.97, 7.23, 0.04, 2.68)
    smc = g.default_gains("smc")
    s = smc.corners[2]
    assert smc.to_array()[2, g.G_K] == s.k_mps2 and smc.to_array()[2, g.G_PHI] == s.phi_mps


def test_bounds_are_the_papers():
    b = g.gain_bounds("afsmc")
    for col, key in enumerate(g.AfsmcGains.keys()):
        assert tuple(b[col]) == PAPER_BOUNDS[key]
    sb = g.gain_bounds("smc")
    np.testing.assert_array_equal(sb[:6], b[:6])  # same FOPID and c bounds
    assert tuple(sb[g.G_K]) == (0.0, 20.0) and tuple(sb[g.G_PHI]) == (1e-3, 1.0)


def test_smc_default_file_is_valid_and_documented():
    gs = g.default_gains("smc")
    assert gs.controller == "smc"
    assert "hand-picked" in gs.provenance["source"]
    b = g.gain_bounds("smc")
    assert np.all((gs.to_array() >= b[:, 0]) & (gs.to_array() <= b[:, 1]))


def test_save_load_round_trip_is_exact(tmp_path):
    for gs in (g.paper_table_iv(), g.default_gains("smc")):
        p = g.save_gains(gs, tmp_path / f"{gs.controller}.json")
        back = g.load_gains(p)
        assert back == gs and back.provenance == gs.provenance
        np.testing.assert_array_equal(back.to_array(), gs.to_array())
        assert json.loads(p.read_text())["schema"] == "afsmc-gains/1"


@settings(max_examples=50, deadline=None)
@given(data=st.data())
def test_random_in_bound_arrays_round_trip(data, tmp_path_factory):
    kind = data.draw(st.sampled_from(["afsmc", "smc"]))
    b = g.gain_bounds(kind)
    vals = [[data.draw(st.floats(lo, hi)) for lo, hi in b] for _ in range(4)]
    gs = g.GainSet.from_array(kind, vals, {"seed": 1})
    p = g.save_gains(gs, tmp_path_factory.mktemp("g") / "x.json")
    np.testing.assert_array_equal(g.load_gains(p).to_array(), np.array(vals))


@pytest.mark.parametrize("key", list(PAPER_BOUNDS))
@pytest.mark.parametrize("side", ["low", "high"])
def test_out_of_range_names_gain_corner_and_range(tmp_path, key, side):
    lo, hi = PAPER_BOUNDS[key]
    d = _good_dict()
    d["corners"]["RR"][key] = lo - 0.01 if side == "low" else hi + 0.01
    with pytest.raises(ConfigError) as exc:
        g.load_gains(_file(tmp_path, d))
    msg = str(exc.value)
    assert f"'{key}'" in msg and "corner RR" in msg and f"[{lo:g}, {hi:g}]" in msg and "\n" not in msg
    # the boundary itself is allowed
    d["corners"]["RR"][key] = lo if side == "low" else hi
    assert g.load_gains(_file(tmp_path, d)).to_array()[2, g.AfsmcGains.keys().index(key)] == d["corners"]["RR"][key]


@pytest.mark.parametrize("bad", ["3", None, True, [1.0], {"v": 1}, math.nan])
def test_non_numeric_gain(tmp_path, bad):
    d = _good_dict()
    d["corners"]["FR"]["Kd"] = bad
    p = tmp_path / "g.json"
    p.write_text(json.dumps(d))  # NaN is written as the non-standard token NaN, which json reads back
    with pytest.raises(ConfigError, match=r"corner FR: gain 'Kd' .*\[1, 500\]"):
        g.load_gains(p)


def _mut_missing_gain(d):
    del d["corners"]["FL"]["mu"]
    return "corner FL: gain 'mu' is missing"


def _mut_unknown_gain(d):
    d["corners"]["RL"]["K"] = 1.0
    return "corner RL: unknown gain 'K'"


def _mut_missing_corner(d):
    del d["corners"]["RR"]
    return "corner 'RR' is missing"


def _mut_unknown_corner(d):
    d["corners"]["XX"] = dict(GOOD)
    return "unknown corner 'XX'"


def _mut_schema(d):
    d["schema"] = "afsmc-gains/3"
    return "schema is 'afsmc-gains/3', expected 'afsmc-gains/1' or 'afsmc-gains/2'"


def _mut_no_schema(d):
    del d["schema"]
    return "schema is None"


def _mut_controller(d):
    d["controller"] = "lqr"
    return "controller 'lqr' must be one of afsmc, smc"


def _mut_controller_mismatch(d):
    d["controller"] = "smc"
    return "unknown gain 'gamma' for controller 'smc'"


def _mut_top_key(d):
    d["extra"] = 1
    return "unknown top-level key 'extra'"


def _mut_provenance(d):
    d["provenance"] = "me"
    return "'provenance' must be an object"


@pytest.mark.parametrize("mutate", [_mut_missing_gain, _mut_unknown_gain, _mut_missing_corner, _mut_unknown_corner,
                                    _mut_schema, _mut_no_schema, _mut_controller, _mut_controller_mismatch,
                                    _mut_top_key, _mut_provenance])
def test_bad_files(tmp_path, mutate):
    d = _good_dict()
    expect = mutate(d)
    p = _file(tmp_path, d)
    with pytest.raises(ConfigError) as exc:
        g.load_gains(p)
    assert expect in str(exc.value) and str(p) in str(exc.value) and "\n" not in str(exc.value)


def test_unreadable_files(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        g.load_gains(tmp_path / "nope.json")
    with pytest.raises(ConfigError, match="not valid JSON"):
        g.load_gains(_file(tmp_path, "{not json"))
    with pytest.raises(ConfigError, match="JSON object"):
        g.load_gains(_file(tmp_path, "[1, 2]"))


def test_dataclasses_validate_and_are_frozen():
    with pytest.raises(ConfigError, match=r"gain 'c' = 0.5 is out of range \[1, 10\]"):
        g.AfsmcGains(10, 1, 1, 0.5, 0.5, 0.5, 0.1, 2)
    with pytest.raises(ConfigError, match=r"gain 'Phi' = 0 is out of range \[0.001, 1\]"):
        g.SmcGains(10, 1, 1, 0.5, 0.5, 3, 3, 0)
    a = g.AfsmcGains(10, 1, 1, 0.5, 0.5, 3, 0.1, 2)
    with pytest.raises(AttributeError):
        a.kp = 3.0
    with pytest.raises(ConfigError, match="corner FR: expected AfsmcGains"):
        g.GainSet("afsmc", (a, g.SmcGains(10, 1, 1, 0.5, 0.5, 3, 3, 0.1), a, a))
    with pytest.raises(ConfigError, match="4 corners"):
        g.GainSet("afsmc", (a, a, a))
    with pytest.raises(ConfigError, match=r"corner RL: gain 'eta' = 1.5"):
        arr = np.tile(a.to_tuple(), (4, 1))
        arr[3, g.G_ETA] = 1.5
        g.GainSet.from_array("afsmc", arr)
