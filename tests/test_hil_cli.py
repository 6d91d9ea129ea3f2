"""`afsmc hil ...` and `afsmc demo` through afsmc_cli.main.main; the vcan0 session where vcan0 exists."""

import json

import numpy as np
import pytest

from hil.bus import vcan_exists
from afsmc_cli.main import main
from closedloop.loop import run_closed_loop
from plant.params import VehicleParams
from plant.sim import make_excitation


def test_session_command_writes_logs_npz_and_a_json_summary(tmp_path, capsys):
    out = tmp_path / "s"
    rc = main(["hil", "session", "--controller", "smc", "--duration", "0.2", "--bus", "virtual:cli", "--out", str(out),
               "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["samples"] == 200 and summary["transport"] == "virtual:cli"
    assert summary == json.loads((out / "summary.json").read_text())
    for name in ("plant.asc", "plant.blf", "plant.log", "plant.npz"):
        assert (out / name).stat().st_size > 0
    rc = main(["hil", "replay", str(out / "plant.blf"), "--plot", str(tmp_path / "r.png"), "--json"])
    assert rc == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["sensor_samples"] == [0, 199] and rep["commands_ok"] == 200
    assert (tmp_path / "r.png").stat().st_size > 10_000


def test_session_command_runs_the_force_family_over_both_frames(tmp_path, capsys):
    """`afsmc hil session --controller lqr`: the ECU reads both sensor frames; its gain file is the
    session's record and what an ECU process would load."""
    out = tmp_path / "lqr"
    assert main(["hil", "session", "--controller", "lqr", "--duration", "0.1", "--bus", "virtual:cli-lqr",
                 "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["ecu_report"]["kind"] == "lqr" and summary["ecu_report"]["act_sensor_rx"]["ok"] == 100
    from closedloop.registry import resolve_gains

    assert np.array_equal(resolve_gains("lqr", out / "gains.json"), resolve_gains("lqr"))
    v = VehicleParams()
    exc = make_excitation("iso8608:C", None, duration_s=0.1, speed_mps=20.0, seed=0, vehicle=v)
    npz = np.load(out / "plant.npz")
    assert np.array_equal(npz["u"], run_closed_loop(v, exc, "lqr", can_quantization=True).u)


def test_realtime_summary_table_prints_latency_percentiles(tmp_path, capsys):
    rc = main(["hil", "session", "--duration", "0.1", "--mode", "realtime", "--bus", "virtual:cli-rt",
               "--out", str(tmp_path), "--fault", "duplicate:0.1"])
    assert rc == 0
    text = capsys.readouterr().out
    for label in ("round trip p50 / p99 / p99.9", "tick lateness", "deadline misses", "injected @plant",
                  "failsafe entries", "Table V cost", "Wk RMS"):
        assert label in text


@pytest.mark.parametrize("argv, message", [
    (["hil", "session", "--bus", "can9"], "--bus must be one of"),
    (["hil", "session", "--fault", "drop:2"], "probability 2 must be in 0..1"),
    (["hil", "session", "--timeout-ms", "0"], "--timeout-ms"),
    (["hil", "ecu", "--bus", "virtual"], "in-process"),
    (["hil", "plant", "--bus", "virtual"], "in-process"),
    (["hil", "replay", "/nonexistent/plant.blf"], "does not exist"),
])
def test_user_mistakes_are_one_line_errors(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1


def test_demo_compares_firmware_float_and_passive(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--duration", "0.3", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "ratios vs passive" in text
    assert text.count("vs offline loop with CAN quantisation: bit-identical") == len(json.loads(
        (out / "demo.json").read_text())["runs"])
    assert "fixed vs float (afsmc-fixed vs afsmc): max |u_fixed - u_float|" in text
    assert (out / "demo_overlay.png").stat().st_size > 10_000
    assert (out / "demo_ride.png").stat().st_size > 30_000
    for name in ("passive", "afsmc", "afsmc-eq"):
        assert (out / name / "plant.blf").exists()
    # afsmc-eq is a HIL session (both sensor frames); the rest of the redesign runs offline
    # beside them, labelled as such, with the comfort rows.
    assert "HIL afsmc-eq vs offline loop with CAN quantisation: bit-identical" in text
    assert "offline (the fused loop, no frames)" in text
    assert "heave acc Wk RMS (ISO 2631-1)" in text and "command power above 50 Hz" in text
    demo = json.loads((out / "demo.json").read_text())
    assert set(demo["runs"]) == {"passive", "afsmc", "afsmc-fixed", "afsmc-eq", "afsmc-eq-fixed"}
    # the redesign's fixed-point firmware over the bus too, against its float design
    assert "HIL afsmc-eq-fixed vs offline loop with CAN quantisation: bit-identical" in text
    assert "fixed vs float, inner force loop (afsmc-eq-fixed vs afsmc-eq): max |u_fixed - u_float|" in text
    assert demo["runs"]["afsmc-eq-fixed"]["ecu_report"]["act_sensor_rx"]["ok"] == 300
    # The firmware ran its generic integer step (a 300-sample session does not need the generated
    # step's speed, and the generic one compiles in a third of the time); bit for bit the same
    # integers (the lockstep line above compares it with the offline loop, run alike), and this
    # process is left as it was.
    from firmware_model.fixed.controller import prefer_generated_step

    assert {demo["runs"][n]["ecu_report"].get("firmware_step") for n in ("afsmc-fixed", "afsmc-eq-fixed")} == {"generic"}
    assert "firmware_step" not in demo["runs"]["afsmc-eq"]["ecu_report"]
    assert prefer_generated_step(None) is None  # (the setting left as the demo found it)
    assert demo["runs"]["afsmc-eq"]["ecu_report"]["act_sensor_rx"]["ok"] == 300
    assert "afsmc-eq (HIL)" in demo["table"] and "afsmc-eq (offline)" not in demo["table"]
    assert [(o["controller"], o["actuator"]) for o in demo["offline"].values()] == [
        ("afsmc-eq", "ideal"), ("afsmc-force", "hydraulic"), ("skyhook", "hydraulic"), ("lqr", "hydraulic")]
    # Its numbers are those of independent offline runs on the same road (the demo's defaults:
    # iso8608:C, 20 m/s, seed 0), and the HIL passive column is plant.comfort of the session's NPZ.
    from closedloop.loop import run_closed_loop
    from plant.comfort import comfort_metrics
    from plant.params import VehicleParams
    from plant.sim import make_excitation

    v = VehicleParams()
    exc = make_excitation("iso8608:C", None, duration_s=0.3, speed_mps=20.0, seed=0, vehicle=v)
    for o in demo["offline"].values():
        ref = comfort_metrics(run_closed_loop(v, exc, o["controller"], actuator=o["actuator"]), v)
        for key in ("heave_wk_rms", "pitch_w_rms", "tyre_load_rms_n", "command_hf_fraction"):
            assert o["metrics"][key] == pytest.approx(ref[key], rel=1e-12, abs=1e-15), (o["controller"], key)
    npz = np.load(out / "passive" / "plant.npz")
    assert demo["table"]["passive"]["travel_max_m"] == pytest.approx(float(np.abs(npz["Z"] - npz["W"]).max()), rel=1e-12)


def test_demo_without_the_fixed_model_falls_back_with_a_note(tmp_path, capsys, monkeypatch):
    import hil.nodes

    monkeypatch.setattr(hil.nodes, "fixed_model_error", lambda controller="afsmc-fixed": "pretend it is missing")
    assert main(["demo", "--duration", "0.1", "--out", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    assert "note: pretend it is missing; running the float reference 'afsmc' in its place" in text
    assert "fixed vs float: not compared" in text
    assert "fixed vs float, inner force loop: not compared" in text
    assert sorted(p.name for p in tmp_path.iterdir() if p.is_dir()) == ["afsmc", "afsmc-eq", "passive"]


@pytest.mark.vcan
@pytest.mark.skipif(not vcan_exists("vcan0"), reason="needs a SocketCAN vcan0 interface (this kernel has no CAN)")
def test_lockstep_over_vcan0_between_processes_is_bit_identical(tmp_path):
    assert main(["hil", "session", "--bus", "socketcan:vcan0", "--duration", "0.3", "--out", str(tmp_path)]) == 0
    npz = np.load(tmp_path / "plant.npz")
    v = VehicleParams()
    exc = make_excitation("iso8608:C", None, duration_s=0.3, speed_mps=20.0, seed=0, vehicle=v)
    off = run_closed_loop(v, exc, "afsmc", can_quantization=True)
    assert np.array_equal(npz["x"], off.x) and np.array_equal(npz["u"], off.u)


def test_the_demo_offline_warm_up_process_runs_the_loop():
    """The second process `afsmc demo` starts to load or compile the offline loop's kernel while
    its HIL sessions run: it must run the loop for the runs it is given and exit cleanly (a
    process that dies at once would leave the compile to the demo, unnoticed)."""
    from afsmc_cli.hil_cmds import DEMO_OFFLINE, start_offline_warm_up

    proc = start_offline_warm_up([(name, act, False) for _, name, act in DEMO_OFFLINE[:1]] + [("passive", "hydraulic", True)])
    assert proc is not None
    assert proc.wait(timeout=900) == 0
