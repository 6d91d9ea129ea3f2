"""HIL sessions over python-can's udp_multicast between two processes, inside a private network
namespace (loopback only: `unshare -n`, multicast routed to lo). The ECU is a separate process."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from firmware_model.gains import load_gains
from hil.bus import netns_available, netns_command
from closedloop.loop import run_closed_loop
from hil.nodes import fixed_model_error
from hil.replay import read_log
from plant.params import VehicleParams
from plant.sim import make_excitation

pytestmark = pytest.mark.netns
ROOT = Path(__file__).resolve().parents[1]
VEHICLE = VehicleParams()
BUS = "udp:239.74.163.2"

# One namespace, one plant process, the sessions one after the other (each its own ECU process).
SCRIPT = r"""
import sys
from pathlib import Path
from hil.session import SessionConfig, run_session
out = Path(sys.argv[1])
runs = {"smc": {}, "afsmc": {}, "kill": dict(controller="afsmc", faults=("kill-ecu:0.1",), timeout_s=0.2, duration_s=0.3)}
if sys.argv[2] == "1":
    runs["afsmc-fixed"] = dict(duration_s=0.2)
for name, kw in runs.items():
    cfg = dict(controller=name, bus=sys.argv[3], duration_s=0.4, out_dir=out / name)
    cfg.update(kw)
    run_session(SessionConfig(**cfg))

# The two nodes as separate commands, as against a real board: `afsmc hil ecu` + `afsmc hil plant`.
import subprocess
from afsmc_cli.main import main
d = out / "standalone"
ecu = subprocess.Popen([sys.executable, "-m", "afsmc_cli.main", "hil", "ecu", "--bus", sys.argv[3], "--controller", "smc",
                        "--sessions", "1", "--out", str(d / "ecu")])
rc = main(["hil", "plant", "--bus", sys.argv[3], "--controller", "smc", "--duration", "0.2", "--out", str(d / "plant")])
assert rc == 0 and ecu.wait(60) == 0
"""


@pytest.fixture(scope="module")
def udp_runs(tmp_path_factory):
    ok, why = netns_available()
    if not ok:
        pytest.skip(f"needs a private network namespace: {why}")
    out = tmp_path_factory.mktemp("udp")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    fixed = "0" if fixed_model_error() else "1"
    r = subprocess.run(netns_command([sys.executable, "-c", SCRIPT, str(out), fixed, BUS]), cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    return out


def _offline(controller, duration_s, gains_file=None):
    # The gains the ECU process was given (the session saves them): a default gain file edited
    # between the session and this comparison must not count as a difference.
    gains = load_gains(gains_file) if gains_file is not None else None
    exc = make_excitation("iso8608:C", None, duration_s=duration_s, speed_mps=20.0, seed=0, vehicle=VEHICLE)
    return run_closed_loop(VEHICLE, exc, controller, gains=gains, can_quantization=True)


@pytest.mark.parametrize("controller, duration_s", [("smc", 0.4), ("afsmc", 0.4), ("afsmc-fixed", 0.2)])
def test_lockstep_over_udp_between_processes_is_bit_identical(udp_runs, controller, duration_s):
    if controller == "afsmc-fixed" and fixed_model_error():
        pytest.skip(fixed_model_error())
    npz = np.load(udp_runs / controller / "plant.npz")
    off = _offline(controller, duration_s, udp_runs / controller / "gains.json").arrays()
    # The fixed model's fused offline loop differs from the plant stepper by an ulp in the
    # outputs (hil/fixed_loop.py, reported); its state, commands and sensors must still agree.
    keys = ("x", "u", "sensors") if controller == "afsmc-fixed" else ("x", "u", "sensors", "F", "Z_dd", "Zc_dd")
    for key in keys:
        assert np.array_equal(npz[key], off[key]), key
    assert (udp_runs / controller / "ecu.json").exists()  # written by the ECU process, not by us


def test_killed_ecu_process_leaves_a_complete_plant_log_and_a_failsafe_plant(udp_runs):
    d = udp_runs / "kill"
    npz = np.load(d / "plant.npz")
    assert not (d / "ecu.json").exists()  # SIGKILL: the ECU never got to write its report
    u = npz["u"]
    fs = npz["hil_failsafe"]
    assert not fs[:102].any() and fs[102:].all()  # the third missing command trips it
    assert np.all(u[100:102] == u[99]) and np.all(u[102:] == 0.0)
    for fmt in ("blf", "asc", "log"):
        dec = read_log(d / f"plant.{fmt}")
        assert np.array_equal(dec.sensor_sample, np.arange(300)), fmt
        assert np.array_equal(dec.command_sample, np.arange(100)), fmt
        assert dec.sessions[-1]["command"] == 2, fmt  # STOP is the last frame: nothing cut off


def test_plant_and_ecu_commands_on_their_own_close_the_loop(udp_runs):
    d = udp_runs / "standalone"
    npz = np.load(d / "plant" / "plant.npz")
    off = _offline("smc", 0.2).arrays()
    for key in ("x", "u", "sensors"):
        assert np.array_equal(npz[key], off[key]), key
    ecu = json.loads((d / "ecu" / "ecu.json").read_text())
    assert ecu["valid_cycles"] == 200 and ecu["ended_by"] == "stop"
    dec = read_log(d / "ecu" / "ecu.blf")  # the ECU's own view: sensors in, commands out
    assert dec.frames["AFSMC_Sensor"] == {"tx": 0, "rx": 200} and dec.frames["AFSMC_Command"]["tx"] == 200
    assert np.array_equal(dec.sensors, npz["sensors"]) and np.array_equal(dec.volts, npz["u"])


@pytest.mark.slow
def test_session_command_with_netns_runs_udp_in_a_namespace_of_its_own(tmp_path):
    ok, why = netns_available()
    if not ok:
        pytest.skip(f"needs a private network namespace: {why}")
    from afsmc_cli.main import main

    out = tmp_path / "s"
    assert main(["hil", "session", "--bus", BUS, "--netns", "--controller", "smc", "--duration", "0.1",
                 "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["transport"] == "udp:239.74.163.2:43113" and summary["ecu"] == "process"
    assert summary["plant"]["misses"] == 0 and summary["samples"] == 100


FORCE_SCRIPT = r"""
import sys
from pathlib import Path
from hil.session import SessionConfig, run_session
out = Path(sys.argv[1])
for name in ("afsmc-force", "skyhook"):
    run_session(SessionConfig(controller=name, bus=sys.argv[2], duration_s=0.4, out_dir=out / name))
"""


@pytest.mark.slow
def test_force_family_ecu_process_over_udp_is_bit_identical(tmp_path):
    """The force family with the ECU a separate process: it loads the session's gains.json (a GainSet
    with an inner block; skyhook's gain file copied) and reads both sensor frames off the wire."""
    ok, why = netns_available()
    if not ok:
        pytest.skip(f"needs a private network namespace: {why}")
    from closedloop.registry import resolve_gains

    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run(netns_command([sys.executable, "-c", FORCE_SCRIPT, str(tmp_path), BUS]), cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    exc = make_excitation("iso8608:C", None, duration_s=0.4, speed_mps=20.0, seed=0, vehicle=VEHICLE)
    for name in ("afsmc-force", "skyhook"):
        d = tmp_path / name
        npz = np.load(d / "plant.npz")
        off = run_closed_loop(VEHICLE, exc, name, gains=resolve_gains(name, d / "gains.json"),
                              can_quantization=True).arrays()
        for key in ("x", "u", "sensors"):
            assert np.array_equal(npz[key], off[key]), (name, key)
        ecu = json.loads((d / "ecu.json").read_text())  # the ECU process's own report
        assert ecu["act_sensor_rx"]["ok"] == 400 and ecu["stale_cycles"] == 0, name
        dec = read_log(d / "ecu.blf")  # the ECU's view: both sensor frames in
        assert dec.frames["AFSMC_ActSensor"] == {"tx": 0, "rx": 400}
        assert np.array_equal(dec.act_sensors, npz["hil_act_sensors"])


RT_SCRIPT = r"""
import json, sys
from pathlib import Path
from hil.session import SessionConfig, run_session
out = Path(sys.argv[1])
res = {}
for spin in (True, False):
    r = run_session(SessionConfig(controller="smc", mode="realtime", bus=sys.argv[2], duration_s=0.5, rt_priority=1,
                                  cpus=(0, 1), spin=spin, out_dir=out / str(spin)))
    res[str(spin)] = {"plant": r.summary["plant"]["busy_polled"], "ecu": r.ecu_report["busy_polled"],
                      "answered": r.summary["plant"]["samples"] - r.summary["plant"]["misses"]}
print(json.dumps(res))
"""


def test_fifo_nodes_over_udp_busy_poll_unless_told_not_to(tmp_path):
    """Real time under SCHED_FIFO between processes: both nodes busy-poll for the frames they
    expect (hil.nodes.may_spin), and `spin=False` (`--no-spin`) turns it off in both; either way
    the run closes its loop (commands answer the samples; the timing itself is bench.hil's)."""
    ok, why = netns_available()
    if not ok:
        pytest.skip(f"needs a private network namespace: {why}")
    if (os.cpu_count() or 1) < 2:
        pytest.skip("needs two CPUs to pin the nodes to")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run(netns_command([sys.executable, "-c", RT_SCRIPT, str(tmp_path), BUS]), cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=600)
    if r.returncode != 0 and "SCHED_FIFO" in r.stderr:
        pytest.skip("SCHED_FIFO not permitted here")
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert (res["True"]["plant"], res["True"]["ecu"]) == (True, True)
    assert (res["False"]["plant"], res["False"]["ecu"]) == (False, False)
    assert res["True"]["answered"] >= 450 and res["False"]["answered"] >= 450  # of 500
