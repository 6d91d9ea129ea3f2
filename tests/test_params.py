"""Vehicle parameters: the paper's Tables I-II, the packed vector, TOML loading, bad input."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from plant import params as P
from plant.params import ConfigError, VehicleParams, load_vehicle

# Typed from MODEL.md section 1 (Tables I and II of the paper), not from the code.
TABLES = {
    "sprung_mass_kg": 1460.0,
    "roll_inertia_kgm2": 460.0,
    "pitch_inertia_kgm2": 2460.0,
    "track_width_m": 1.51,
    "cg_to_front_m": 1.011,
    "cg_to_rear_m": 1.803,
    "spring_front_n_per_m": 19960.0,
    "spring_rear_n_per_m": 17500.0,
    "damper_front_ns_per_m": 1290.0,
    "damper_rear_ns_per_m": 1620.0,
    "unsprung_front_kg": 40.0,
    "unsprung_rear_kg": 35.5,
    "tyre_stiffness_n_per_m": 175500.0,
    "tyre_damping_ns_per_m": 14.6,
    "friction_n": 0.1,
    "nonlinearity": 0.1,
    "friction_smoothing_mps": 0.01,  # eq. 10's 0.01 m/s
    "oil_sigma": 4.515e13,
    "leak_beta_per_s": 1.0,
    "flow_gamma": 1.545e9,
    "supply_pressure_pa": 10342500.0,
    "piston_area_m2": 3.35e-4,
    "valve_gain_m_per_v": 0.001,
    "valve_tau_s": 1.0 / 30.0,
}


# Not in the paper: the pressure limit of the bounded actuator (issue 12, docs/model.md).
# g h = 1 at the 0.1 ms sub-step; the onset band is 1 % of Psup.
BOUNDED = {"relief_rate_per_s": 1.0e4, "relief_band_pa": 1.0e5}
# Not in the paper either: bump stops 0.10 m either side of static (issue 14, docs/model.md).
LIMITS = {"bump_stop_jounce_m": 0.10, "bump_stop_rebound_m": 0.10, "bump_stop_stiffness_n_per_m": 1.0e5,
          "bump_stop_cubic_n_per_m3": 5.0e8, "bump_stop_damping_ns_per_m2": 5.0e4}


def test_defaults_are_tables_i_and_ii():
    v = VehicleParams()
    assert {f.name for f in dataclasses.fields(v)} == set(TABLES) | set(BOUNDED) | set(LIMITS)
    for name, want in {**BOUNDED, **LIMITS}.items():
        assert getattr(v, name) == want, name
    for name, want in TABLES.items():
        assert getattr(v, name) == want, name
    assert v.wheelbase_m == pytest.approx(2.814)
    assert v.peak_actuator_force_n == pytest.approx(3464.7375)  # MODEL.md: about 3465 N


def test_packed_vector_layout():
    v = VehicleParams().replace(spring_front_n_per_m=1.0, spring_rear_n_per_m=2.0, unsprung_rear_kg=3.0)
    p = v.to_array()
    assert p.shape == (P.N_P,) and p.dtype == np.float64
    scalars = {
        P.P_MS: "sprung_mass_kg", P.P_JX: "roll_inertia_kgm2", P.P_JY: "pitch_inertia_kgm2",
        P.P_D: "track_width_m", P.P_A: "cg_to_front_m", P.P_B: "cg_to_rear_m", P.P_PSI: "friction_n",
        P.P_THETA: "nonlinearity", P.P_SIGMA: "oil_sigma", P.P_BETA: "leak_beta_per_s",
        P.P_HGAMMA: "flow_gamma", P.P_PSUP: "supply_pressure_pa", P.P_AP: "piston_area_m2",
        P.P_KC: "valve_gain_m_per_v", P.P_TAU: "valve_tau_s", P.P_FRIC_V: "friction_smoothing_mps",
        P.P_RELIEF: "relief_rate_per_s", P.P_RELIEF_BAND: "relief_band_pa",
        P.P_STOP_JOUNCE: "bump_stop_jounce_m", P.P_STOP_REBOUND: "bump_stop_rebound_m",
        P.P_STOP_K: "bump_stop_stiffness_n_per_m", P.P_STOP_K3: "bump_stop_cubic_n_per_m3",
        P.P_STOP_C: "bump_stop_damping_ns_per_m2",
    }  # fmt: skip
    for i, name in scalars.items():
        assert p[i] == getattr(v, name), name
    # corner order FL, FR, RR, RL: front values first
    np.testing.assert_array_equal(p[P.P_KS : P.P_KS + 4], [1.0, 1.0, 2.0, 2.0])
    np.testing.assert_array_equal(p[P.P_MU : P.P_MU + 4], [40.0, 40.0, 3.0, 3.0])
    np.testing.assert_array_equal(p[P.P_CS : P.P_CS + 4], [1290.0, 1290.0, 1620.0, 1620.0])
    np.testing.assert_array_equal(p[P.P_KT : P.P_KT + 4], [175500.0] * 4)
    np.testing.assert_array_equal(p[P.P_CT : P.P_CT + 4], [14.6] * 4)
    np.testing.assert_array_equal(p[P.P_LOAD : P.P_LOAD + 4], v.static_tyre_loads_n())
    # every slot is written exactly once
    covered = sorted(list(scalars) + [P.P_KS + j for j in range(4)] + [P.P_CS + j for j in range(4)]
                     + [P.P_MU + j for j in range(4)] + [P.P_KT + j for j in range(4)] + [P.P_CT + j for j in range(4)]
                     + [P.P_LOAD + j for j in range(4)])  # fmt: skip
    assert covered == list(range(P.N_P))


def test_corner_transform_is_model_md():
    h = 1.51 / 2
    np.testing.assert_array_equal(
        VehicleParams().corner_transform(), [[1, -h, 1.011], [1, h, 1.011], [1, h, -1.803], [1, -h, -1.803]]
    )


def test_ints_become_floats_and_zero_is_allowed_where_documented():
    v = VehicleParams(sprung_mass_kg=1500, friction_n=0, nonlinearity=0, damper_front_ns_per_m=0)
    assert type(v.sprung_mass_kg) is float and v.sprung_mass_kg == 1500.0
    assert v.friction_n == 0.0


# ---------------------------------------------------------------- TOML
def test_load_flat_toml(tmp_path):
    f = tmp_path / "car.toml"
    f.write_text("sprung_mass_kg = 1500.0\nspring_front_n_per_m = 21000\n")
    v = load_vehicle(f)
    assert v.sprung_mass_kg == 1500.0 and v.spring_front_n_per_m == 21000.0
    assert v.roll_inertia_kgm2 == TABLES["roll_inertia_kgm2"]  # the rest keeps the defaults


def test_load_vehicle_table(tmp_path):
    f = tmp_path / "car.toml"
    f.write_text("[vehicle]\nunsprung_rear_kg = 30.0\nfriction_n = 0.0\n")
    v = load_vehicle(str(f))
    assert v.unsprung_rear_kg == 30.0 and v.friction_n == 0.0


def test_empty_file_gives_defaults(tmp_path):
    f = tmp_path / "car.toml"
    f.write_text("# nothing\n")
    assert load_vehicle(f) == VehicleParams()


BAD_TOML = [
    # (file text, words the one-line message must contain)
    ("sprung_mass = 1500.0\n", ["sprung_mass", "allowed", "sprung_mass_kg"]),
    ('sprung_mass_kg = "heavy"\n', ["sprung_mass_kg", "number", "> 0", "str"]),
    ("sprung_mass_kg = true\n", ["sprung_mass_kg", "number", "> 0", "bool"]),
    ("sprung_mass_kg = [1.0]\n", ["sprung_mass_kg", "number", "> 0"]),
    ("sprung_mass_kg = 0.0\n", ["sprung_mass_kg", "> 0"]),
    ("sprung_mass_kg = -1460\n", ["sprung_mass_kg", "> 0"]),
    ("spring_rear_n_per_m = 0\n", ["spring_rear_n_per_m", "> 0"]),
    ("tyre_stiffness_n_per_m = -5.0\n", ["tyre_stiffness_n_per_m", "> 0"]),
    ("damper_front_ns_per_m = -1.0\n", ["damper_front_ns_per_m", ">= 0"]),
    ("pitch_inertia_kgm2 = nan\n", ["pitch_inertia_kgm2", "finite", "> 0"]),
    ("valve_tau_s = inf\n", ["valve_tau_s", "finite", "> 0"]),
    ("friction_n = -inf\n", ["friction_n", "finite", ">= 0"]),
    ("[vehicle]\nsprung_mass_kg = 1.0\n[other]\nx = 1\n", ["other", "unexpected"]),
    ("[vehicle]\nbogus = 1.0\n", ["bogus", "allowed"]),
    ("[vehicle.sub]\nx = 1\n", ["sub", "allowed"]),
    ("[vehicle.sprung_mass_kg]\nx = 1\n", ["sprung_mass_kg", "number", "> 0", "table"]),
    ("sprung_mass_kg = \n", ["not valid TOML"]),
    ("sprung_mass_kg 1500\n", ["not valid TOML"]),
]


@pytest.mark.parametrize("text, words", BAD_TOML, ids=[f"bad{i}" for i in range(len(BAD_TOML))])
def test_bad_toml_gives_config_error(tmp_path, text, words):
    f = tmp_path / "car.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_vehicle(f)
    msg = str(err.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, (w, msg)


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="does not exist") as err:
        load_vehicle(tmp_path / "nope.toml")
    assert "nope.toml" in str(err.value)


def test_config_error_is_a_value_error():
    assert issubclass(ConfigError, ValueError)


@pytest.mark.parametrize(
    "changes, words",
    [
        ({"sprung_mas_kg": 1.0}, ["sprung_mas_kg", "allowed"]),
        ({"unsprung_front_kg": 0.0}, ["unsprung_front_kg", "> 0"]),
        ({"roll_inertia_kgm2": math.nan}, ["roll_inertia_kgm2", "finite"]),
        ({"leak_beta_per_s": -1.0}, ["leak_beta_per_s", ">= 0"]),
        ({"piston_area_m2": None}, ["piston_area_m2", "number", "NoneType"]),
        ({"friction_smoothing_mps": 0.0}, ["friction_smoothing_mps", "> 0"]),
    ],
)
def test_replace_validates(changes, words):
    with pytest.raises(ConfigError) as err:
        VehicleParams().replace(**changes)
    for w in words:
        assert w in str(err.value)


def test_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        VehicleParams().sprung_mass_kg = 1.0  # type: ignore[misc]


def test_static_tyre_loads_balance_the_weight_and_the_pitch_moment():
    # Closed forms, not the formula again: the four loads carry the whole weight, and the sprung
    # share balances about the CG (front share x a = rear share x b); metrics' copy agrees bit for bit.
    from plant import metrics

    v = VehicleParams()
    g = 9.80665
    load = v.static_tyre_loads_n()
    assert load.sum() == pytest.approx((1460.0 + 2 * 40.0 + 2 * 35.5) * g, rel=1e-14)
    front_sprung = 2 * load[0] - 2 * 40.0 * g
    rear_sprung = 2 * load[2] - 2 * 35.5 * g
    assert front_sprung * 1.011 == pytest.approx(rear_sprung * 1.803, rel=1e-13)
    assert load[0] == load[1] and load[2] == load[3]
    np.testing.assert_array_equal(load, metrics.static_tyre_loads_n(v))
    assert 4979.0 < load[0] < 4980.0 and 2920.0 < load[2] < 2921.0
