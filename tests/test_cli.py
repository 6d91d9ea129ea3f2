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


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["--controller", "afsmc", "--actuator", "ideal"], "--actuator ideal applies to the force-loop controllers"),
        (["--controller", "passive", "--actuator", "ideal"], "--actuator ideal applies to the force-loop controllers"),
        (["--controller", "lqr", "--actuator", "magic"], "--actuator 'magic' must be one of hydraulic, ideal"),
        (["--sensor-noise", "Q=1"], "--sensor-noise channel 'Q' must be one of Z (m)"),
        (["--sensor-noise", "Z"], "--sensor-noise item 'Z' must be CH=SD"),
        (["--sensor-noise", "Z=-1e-3"], "finite number >= 0 (m)"),
        (["--sensor-noise", "F=nan"], "finite number >= 0 (N)"),
        (["--sensor-noise", "F=abc"], "finite number >= 0 (N)"),
        (["--sensor-noise", "Wd=inf"], "finite number >= 0 (m/s)"),
        (["--sensor-noise", "Z=1e-4,Z=2e-4"], "given twice"),
        (["--noise-seed", "-2"], "--noise-seed -2 must be >= 0"),
    ],
)
def test_simulate_bad_actuator_and_sensor_options_are_one_line_exit_2(argv, fragment, capsys):
    rc = main(["simulate", "--duration", "0.1", *argv])
    err = capsys.readouterr().err
    assert rc == 2
    assert fragment in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


def _simulate_json(capsys, *argv) -> dict:
    assert main(["simulate", "--road", "iso8608:C", "--speed", "15", "--duration", "0.4", "--seed", "5", "--json",
                 *argv]) == 0
    return json.loads(capsys.readouterr().out)


def test_simulate_runs_the_force_family_with_ideal_actuator_noise_and_delay(capsys):
    """Each option reaches the loop: the CLI's numbers equal a direct run_closed_loop with the same
    settings (computed here through plant.comfort and plant.metrics), and differ from the run
    without the option."""
    from closedloop.loop import run_closed_loop
    from plant.comfort import comfort_metrics
    from plant.params import VehicleParams
    from plant.sim import make_excitation

    v = VehicleParams()
    exc = make_excitation("iso8608:C", None, duration_s=0.4, speed_mps=15.0, seed=5, vehicle=v)
    noise = {"Z": 2e-3, "Wd": 0.05, "F": 50.0}
    cases = [
        (["--controller", "skyhook", "--actuator", "ideal"], dict(actuator="ideal")),
        (["--controller", "afsmc-force", "--sensor-noise", "Z=2e-3,Wd=0.05,F=50", "--noise-seed", "7"],
         dict(sensor_noise=noise, noise_seed=7)),
        (["--controller", "afsmc-force", "--sensor-delay"], dict(sensor_delay=True)),
    ]
    plain = {c: comfort_metrics(run_closed_loop(v, exc, c), v)["heave_wk_rms"] for c in ("skyhook", "afsmc-force")}
    for argv, kw in cases:
        out = _simulate_json(capsys, *argv)
        direct = comfort_metrics(run_closed_loop(v, exc, argv[1], **kw), v)
        assert out["heave_wk_rms"] == pytest.approx(direct["heave_wk_rms"], rel=1e-12), argv
        assert out["tyre_load_rms_n"] == pytest.approx(direct["tyre_load_rms_n"], rel=1e-12), argv
        assert abs(out["heave_wk_rms"] / plain[argv[1]] - 1.0) > 1e-4, argv  # the option changed the run


def test_simulate_table_names_the_actuator_and_sensor_model(capsys):
    assert main(["simulate", "--controller", "lqr", "--actuator", "ideal", "--sensor-noise", "PL=1e4",
                 "--sensor-delay", "--road", "zero", "--duration", "0.1"]) == 0
    out = capsys.readouterr().out
    assert "ideal actuator" in out and "sensor noise PL=10000 Pa" in out and "one sample late" in out
    assert "heave acc Wk RMS (ISO 2631-1)" in out and "Table V cost" in out


def test_building_the_parser_loads_no_heavy_module():
    """`afsmc --help` (and every command's start) builds the whole parser: the registry's table,
    the ECU's arguments and every command module, without numba, scipy, the CAN stack or numpy."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    code = ("import sys; from afsmc_cli.main import build_parser; build_parser(); "
            "print(' '.join(sorted(m for m in ('numba', 'scipy', 'cantools', 'can', 'numpy', 'rich') if m in sys.modules)))")
    r = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == ""


def test_tune_choices_are_the_tuners():
    from afsmc_cli import tune_cmd
    from studies.tuning.run import OPTIMISERS

    assert tune_cmd.OPTIMISER_NAMES == OPTIMISERS


def test_printing_the_simulate_table_loads_no_plotting_library():
    """The metric table's labels live with the metrics: a run without --plot imports no matplotlib."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    code = ("import sys; from afsmc_cli.main import main; rc = main(['simulate', '--road', 'zero', '--duration', '0.05']); "
            "print('matplotlib' in sys.modules, rc)")
    r = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "False 0"
