"""The `afsmc` command line: outputs a user relies on, and one-line errors for user mistakes."""

import json

import numpy as np
import pytest

from afsmc_cli.main import main

REQUIRED_JSON_KEYS = {
    "cost1", "cost2", "cost_tableV", "heave_acc_rms", "heave_acc_wk_rms",
    "pitch_acc_rms", "roll_acc_rms", "susp_travel_max", "tyre_load_rms_ratio",
}


def test_simulate_json_npz_and_plot(tmp_path, capsys):
    npz = tmp_path / "run.npz"
    png = tmp_path / "run.png"
    rc = main([
        "simulate", "--controller", "afsmc", "--road", "bump:0.05", "--speed", "10", "--duration", "1.5",
        "--torque", "braking", "--out", str(npz), "--plot", str(png), "--json",
    ])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert REQUIRED_JSON_KEYS <= set(out)
    data = np.load(npz)
    n = 1500
    assert data["t"].shape == (n,) and data["x"].shape == (n, 22)
    for key in ("Z", "W", "r", "F", "u", "fd_n", "s_mps", "phi_hat"):
        assert data[key].shape == (n, 4), key
    assert data["Zc_dd"].shape == (n,)
    # The JSON's Table V cost is the NPZ's own sum of Z^2 (an independent recomputation).
    assert out["cost_tableV"] == pytest.approx(float(np.sum(data["Z"] ** 2)), rel=1e-12)
    assert png.stat().st_size > 10_000


def test_simulate_prints_a_table(capsys):
    assert main(["simulate", "--road", "zero", "--duration", "0.2"]) == 0
    out = capsys.readouterr().out
    assert "Table V cost" in out and "Wk" in out


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["--road", "iso8608:Q"], "ISO 8608 class"),
        (["--road", "bump:abc"], "bump"),
        (["--speed", "-3"], "--speed"),
        (["--duration", "0"], "--duration"),
        (["--seed", "-1"], "--seed"),
        (["--torque", "sideways"], "torque"),
        (["--vehicle", "/nonexistent/car.toml"], "does not exist"),
        (["--controller", "afsmc", "--gains", "/nonexistent/g.json"], "g.json"),
    ],
)
def test_simulate_bad_input_is_one_line_exit_2(argv, fragment, capsys):
    rc = main(["simulate", "--duration", "0.1", *argv])
    err = capsys.readouterr().err
    assert rc == 2
    assert fragment in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_bad_vehicle_key_names_the_key(tmp_path, capsys):
    car = tmp_path / "car.toml"
    car.write_text("sprung_mass_kg = -5\n")
    assert main(["simulate", "--duration", "0.1", "--vehicle", str(car)]) == 2
    assert "sprung_mass_kg" in capsys.readouterr().err
