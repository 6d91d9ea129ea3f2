"""Bad input as a careless or hostile user gives it (issue 14): each case through the `afsmc`
command line, asserting the exit code, ONE line on stderr naming the file or field, no traceback,
and that nothing written earlier was changed.

Also the session-folder rules (transactional folders, --force, interrupted sessions marked), the
lockstep handling of rejected commands, replay of truncated logs and strict JSON outputs.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from afsmc_cli.main import main

ROOT = Path(__file__).resolve().parents[1]
GAINS = ROOT / "gains" / "tuned_afsmc.json"


def run(argv, capsys):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def one_line_error(err: str, *words) -> None:
    assert err.count("\n") == 1 and err.endswith("\n"), err
    assert "Traceback" not in err, err
    assert ": error: " in err, err
    for w in words:
        assert str(w) in err, (w, err)


def snapshot(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def strict_json(text: str):
    def bad(name):
        raise AssertionError(f"non-strict JSON constant {name}")
    return json.loads(text, parse_constant=bad)


def env():
    e = dict(os.environ)
    e["PYTHONPATH"] = os.pathsep.join([str(ROOT), e.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return e


@pytest.fixture(scope="module")
def session_dir(tmp_path_factory):
    """A finished lockstep session (virtual bus, 0.3 s)."""
    d = tmp_path_factory.mktemp("sess") / "run"
    assert main(["hil", "session", "--bus", "virtual:errs", "--duration", "0.3", "--out", str(d), "--json"]) == 0
    return d


# ------------------------------------------------------------------------- output paths (OSError)


def test_simulate_out_under_a_file(tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("keep")
    code, _, err = run(["simulate", "--duration", "0.05", "--out", f / "run.npz"], capsys)
    assert code == 2
    one_line_error(err, "afsmc simulate", str(f), "is a file")
    assert f.read_text() == "keep"


def test_simulate_out_is_an_existing_folder(tmp_path, capsys):
    d = tmp_path / "d"
    d.mkdir()
    code, _, err = run(["simulate", "--duration", "0.05", "--out", d], capsys)
    assert code == 2
    one_line_error(err, str(d), "is a folder")
    assert list(d.iterdir()) == []


def test_simulate_out_with_another_suffix_is_refused_not_renamed(tmp_path, capsys):
    out = tmp_path / "run.dat"
    code, _, err = run(["simulate", "--duration", "0.05", "--out", out], capsys)
    assert code == 2
    one_line_error(err, str(out), ".npz")
    assert list(tmp_path.iterdir()) == []  # neither run.dat nor run.dat.npz


def test_simulate_writes_exactly_the_file_it_prints(tmp_path, capsys):
    out = tmp_path / "run.npz"
    code, stdout, _ = run(["simulate", "--duration", "0.05", "--out", out], capsys)
    assert code == 0 and f"wrote {out}" in stdout
    assert [p.name for p in tmp_path.iterdir()] == ["run.npz"]
    assert np.load(out)["x"].shape[0] == 50


def test_simulate_plot_is_a_folder(tmp_path, capsys):
    d = tmp_path / "p.png"
    d.mkdir()
    code, _, err = run(["simulate", "--duration", "0.05", "--plot", d], capsys)
    assert code == 2
    one_line_error(err, str(d), "is a folder")


def test_session_out_is_an_existing_file(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("keep")
    code, _, err = run(["hil", "session", "--bus", "virtual:e1", "--duration", "0.05", "--out", f], capsys)
    assert code == 2
    one_line_error(err, "afsmc hil", str(f), "is a file")
    assert f.read_text() == "keep"


def test_replay_plot_under_a_file(session_dir, tmp_path, capsys):
    f = tmp_path / "f"
    f.write_text("x")
    code, _, err = run(["hil", "replay", session_dir / "plant.blf", "--plot", f / "r.png"], capsys)
    assert code == 2
    one_line_error(err, str(f), "is a file")


def test_gains_export_out_is_an_existing_file(tmp_path, capsys):
    f = tmp_path / "f"
    f.write_text("keep")
    code, _, err = run(["gains", "export", "--gains", GAINS, "--out", f], capsys)
    assert code == 2
    one_line_error(err, str(f), "is a file")
    assert f.read_text() == "keep"


# --------------------------------------------------------------------- unreadable input files


@pytest.fixture
def binary(tmp_path):
    p = tmp_path / "blob.json"
    p.write_bytes(bytes(range(256)) * 4)
    return p


@pytest.mark.parametrize("argv", [
    ["simulate", "--controller", "afsmc", "--duration", "0.05", "--gains", "{bin}"],
    ["simulate", "--duration", "0.05", "--vehicle", "{bin}"],
    ["gains", "export", "--gains", "{bin}", "--out", "{tmp}/o"],
    ["gains", "export", "--gains", str(GAINS), "--formats", "{bin}", "--out", "{tmp}/o"],
    ["gains", "check", "{bin}"],
    ["hil", "session", "--bus", "virtual:e2", "--duration", "0.05", "--gains", "{bin}", "--out", "{tmp}/s"],
    ["hil", "replay", "{binlog}"],
], ids=["simulate-gains", "simulate-vehicle", "export-gains", "export-formats", "check", "session-gains", "replay-asc"])
def test_binary_file_given_as_text(argv, binary, tmp_path, capsys):
    binlog = tmp_path / "blob.asc"
    binlog.write_bytes(binary.read_bytes())
    argv = [a.format(bin=binary, tmp=tmp_path, binlog=binlog) for a in argv]
    code, _, err = run(argv, capsys)
    assert code == 2, err
    one_line_error(err)
    assert "blob" in err, err  # names the file
    assert not (tmp_path / "o").exists() and not (tmp_path / "s").exists()


def test_deeply_nested_json_gain_file(tmp_path, capsys):
    p = tmp_path / "deep.json"
    p.write_text("[" * 200_000 + "]" * 200_000)
    code, _, err = run(["simulate", "--controller", "afsmc", "--duration", "0.05", "--gains", p], capsys)
    assert code == 2
    one_line_error(err, str(p))


@pytest.mark.parametrize("content", ["", "   \n"], ids=["empty", "blank"])
def test_empty_gain_file_is_a_usage_error_like_garbage(tmp_path, capsys, content):
    p = tmp_path / "g.json"
    p.write_text(content)
    for argv in (["gains", "check", p], ["gains", "export", "--gains", p, "--out", tmp_path / "o"]):
        code, _, err = run(argv, capsys)
        assert code == 2, (argv, err)
        one_line_error(err, str(p))
    assert not (tmp_path / "o").exists()


def test_truncated_tune_checkpoint(tmp_path, capsys):
    ck = tmp_path / "t.checkpoint.json"
    ck.write_text('{"format": "afsmc.abc-state/1", "colony": [1, 2')
    code, _, err = run(["tune", "--protocol", "quick", "--out", tmp_path / "t.json", "--resume",
                        "--checkpoint", ck, "--no-progress"], capsys)
    assert code == 2
    one_line_error(err, str(ck), "damaged")
    assert not (tmp_path / "t.json").exists()


@pytest.mark.parametrize("damage", ["zlib-stream", "object-signature", "file-signature"])
def test_damaged_blf(session_dir, tmp_path, capsys, damage):
    data = bytearray((session_dir / "plant.blf").read_bytes())
    if damage == "zlib-stream":  # bytes inside the first container's compressed data: zlib.error
        for i in range(200, 260):
            data[i] ^= 0xA5
    elif damage == "object-signature":  # the first object's 'LOBJ': BLFParseError
        data[144:148] = b"XOBJ"
    else:  # the file's 'LOGG': BLFParseError("Unexpected file format")
        data[0:4] = b"XOGG"
    p = tmp_path / "bad.blf"
    p.write_bytes(bytes(data))
    code, _, err = run(["hil", "replay", p], capsys)
    assert code == 2
    one_line_error(err, str(p))


def test_unstable_step_is_one_line(tmp_path, capsys):
    # omega h = 3 for the front wheels on their springs: RK4 at 0.1 ms would amplify that mode, so
    # the run is refused before it starts (plant.stability; a run-time divergence prints the same
    # way: both are SimulationDiverged).
    from plant.params import VehicleParams

    v = tmp_path / "stiff.toml"
    v.write_text(f"spring_front_n_per_m = {VehicleParams().unsprung_front_kg * (3.0 / 1e-4) ** 2!r}\n")
    code, _, err = run(["simulate", "--duration", "0.5", "--vehicle", v, "--out", tmp_path / "r.npz"], capsys)
    assert code == 2
    one_line_error(err, "RK4")
    assert not (tmp_path / "r.npz").exists()


# ----------------------------------------------------------------------- silent wrong results


@pytest.mark.parametrize("argv", [
    ["simulate", "--controller", "passive", "--duration", "0.05", "--gains", str(GAINS)],
    ["hil", "session", "--controller", "passive", "--bus", "virtual:e3", "--duration", "0.05", "--gains", str(GAINS),
     "--out", "{tmp}/s"],
], ids=["simulate", "session"])
def test_gains_for_passive_are_refused(argv, tmp_path, capsys):
    code, _, err = run([a.format(tmp=tmp_path) for a in argv], capsys)
    assert code == 2
    one_line_error(err, "passive", "takes no gains")
    assert not (tmp_path / "s").exists()


@pytest.fixture(scope="module")
def export_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("exp") / "fw"
    assert main(["gains", "export", "--gains", str(GAINS), "--out", str(d)]) == 0
    return d


@pytest.mark.parametrize("version", [True, 1.0, "1"], ids=["true", "1.0", "string"])
def test_gains_check_refuses_a_schema_version_that_only_equals_1(export_dir, tmp_path, capsys, version):
    from firmware_model.export import document_crc
    from firmware_model.export.crc import crc_hex

    doc = json.loads((export_dir / "afsmc_tables.json").read_text())
    doc["schema_version"] = version
    doc["crc32"] = crc_hex(document_crc(doc))  # re-signed: only the version is wrong
    p = tmp_path / "afsmc_tables.json"
    p.write_text(json.dumps(doc))
    code, _, err = run(["gains", "check", p], capsys)
    assert code == 1
    assert err.count("\n") == 1 and "schema_version" in err and str(p) in err, err


# ------------------------------------------------------------------------ transactional folders


@pytest.mark.parametrize("bus", ["virtul", "socketcan:nosuch0"], ids=["unparsable", "does-not-open"])
def test_bus_typo_leaves_a_finished_session_as_it_was(session_dir, capsys, bus):
    # Even with --force: the old folder goes only when a new one is complete ("does-not-open"
    # fails when the bus is opened, after the temporary folder exists).
    before = snapshot(session_dir)
    code, _, err = run(["hil", "session", "--bus", bus, "--duration", "0.05", "--out", session_dir, "--force"],
                       capsys)
    assert code == 2
    one_line_error(err, "--bus")
    assert snapshot(session_dir) == before
    assert not [p for p in session_dir.parent.iterdir() if p.name.startswith(".")]  # no temporary left


def test_existing_session_folder_is_refused_without_force(session_dir, capsys):
    before = snapshot(session_dir)
    code, _, err = run(["hil", "session", "--bus", "virtual:e4", "--duration", "0.05", "--out", session_dir], capsys)
    assert code == 2
    one_line_error(err, str(session_dir), "--force")
    assert snapshot(session_dir) == before


def test_force_replaces_a_session_whole(tmp_path, capsys):
    d = tmp_path / "s"
    assert run(["hil", "session", "--bus", "virtual:e5", "--duration", "0.05", "--out", d], capsys)[0] == 0
    (d / "extra.txt").write_text("old run's file")
    assert run(["hil", "session", "--bus", "virtual:e5", "--duration", "0.1", "--out", d, "--force"], capsys)[0] == 0
    assert not (d / "extra.txt").exists()  # replaced, not mixed
    s = strict_json((d / "summary.json").read_text())
    assert s["samples"] == 100 and s["interrupted"] is False


def test_gains_export_refuses_and_keeps_an_earlier_export(export_dir, tmp_path, capsys):
    before = snapshot(export_dir)
    code, _, err = run(["gains", "export", "--gains", GAINS, "--out", export_dir], capsys)
    assert code == 2
    one_line_error(err, str(export_dir), "--force")
    bad = tmp_path / "bad.json"
    data = json.loads(GAINS.read_text())
    data["corners"]["RR"]["Kp"] = 600.0
    bad.write_text(json.dumps(data))
    code, _, err = run(["gains", "export", "--gains", bad, "--out", export_dir, "--force"], capsys)
    assert code == 2
    one_line_error(err, "RR")
    assert snapshot(export_dir) == before


def test_tune_refuses_to_overwrite_a_result(tmp_path, capsys):
    out = tmp_path / "t.json"
    out.write_text('{"earlier": "result"}')
    code, _, err = run(["tune", "--protocol", "quick", "--out", out, "--no-progress"], capsys)
    assert code == 2
    one_line_error(err, str(out), "--force")
    assert out.read_text() == '{"earlier": "result"}'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.json"]


def _wait_for(path: Path, timeout_s: float) -> None:
    t_end = time.monotonic() + timeout_s
    while not path.exists():
        if time.monotonic() > t_end:
            raise AssertionError(f"{path} did not appear in {timeout_s} s")
        time.sleep(0.1)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_interrupted_session_keeps_its_records_marked_interrupted(tmp_path, sig):
    d = tmp_path / "s"
    p = subprocess.Popen([sys.executable, "-m", "afsmc_cli.main", "hil", "session", "--bus", "virtual:e6",
                          "--duration", "600", "--out", str(d)], cwd=ROOT, env=env(),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # The plant's BLF appears in the temporary folder when the bus is open; wait for frames
        # (more than its 144-byte file header, which its log thread writes at once).
        t_end = time.monotonic() + 240
        while True:
            tmp = [q for q in tmp_path.iterdir() if q.name.startswith(".s.tmp-")]
            if tmp and (tmp[0] / "plant.blf").exists() and (tmp[0] / "plant.blf").stat().st_size > 144:
                break
            assert p.poll() is None, p.communicate()
            assert time.monotonic() < t_end, "session did not start"
            time.sleep(0.2)
        time.sleep(1.5)
        p.send_signal(sig)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, err
    assert "Traceback" not in err, err
    s = strict_json((d / "summary.json").read_text())
    assert s["interrupted"] is True and s["samples"] > 0
    assert {"plant.blf", "plant.asc", "plant.log", "plant.npz", "summary.json"} <= set(s["holds"])
    assert set(s["holds"]) == {q.name for q in d.iterdir()}
    npz = np.load(d / "plant.npz")
    assert npz["x"].shape[0] == s["samples"]
    from hil.replay import read_log

    dec = read_log(d / "plant.blf")
    assert dec.sensor_sample.size >= s["samples"] - 1  # the log holds the run up to the interrupt


def test_ecu_node_closes_its_logs_on_sigterm(tmp_path):
    from hil.bus import netns_available, netns_command

    ok, why = netns_available()
    if not ok:
        pytest.skip(why)
    d = tmp_path / "ecu"
    argv = netns_command([sys.executable, "-m", "afsmc_cli.main", "hil", "ecu", "--bus", "udp:239.74.163.2",
                          "--out", str(d)])
    p = subprocess.Popen(argv, cwd=ROOT, env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = p.stdout.readline()  # "afsmc ecu: afsmc on udp:..., ready"
        assert "ready" in line, (line, p.stderr.read() if p.poll() is not None else "")
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode in (0, 130), err
    assert {"ecu.blf", "ecu.asc", "ecu.log", "summary.json"} <= {q.name for q in d.iterdir()}, err
    s = strict_json((d / "summary.json").read_text())
    assert s["interrupted"] is False and s["sessions_completed"] == 0


# ------------------------------------------------------------------ lockstep, replay, strict JSON


def _runs(samples) -> list[int]:
    """Lengths of the runs of consecutive sample indices."""
    runs, prev = [], None
    for k in sorted(samples):
        if prev is not None and k == prev + 1:
            runs[-1] += 1
        else:
            runs.append(1)
        prev = k
    return runs


@pytest.mark.parametrize("max_delta", [None, 16], ids=["dbc-delta-1", "delta-16"])
def test_lockstep_with_corrupted_commands_does_not_wait_out_timeouts(tmp_path, capsys, max_delta):
    argv = ["hil", "session", "--bus", "virtual:e7", "--duration", "2", "--fault", "corrupt:0.05",
            "--out", tmp_path / "s", "--json"] + (["--max-delta-counter", max_delta] if max_delta else [])
    t0 = time.perf_counter()
    code, out, err = run(argv, capsys)
    wall = time.perf_counter() - t0
    assert code == 0, err
    s = strict_json(out)
    inj = s["ecu_report"]["faults"]
    corrupted = [k for kind, k in inj["events"] if kind == "corrupt"]  # command frames, one per sample
    assert len(corrupted) == inj["counts"]["corrupt"] > 50  # ~5 % of 2000 command frames
    assert s["plant"]["command_rx"]["bad_crc"] == len(corrupted)
    # Each corrupted command is a miss at once. The frame after a run of L corrupted ones has a
    # counter gap L + 1: JUMPED (one more miss) when that exceeds the accepted gap (the DBC's 1),
    # else OK_SOME_LOST. A corrupted *sensor* frame is answered by a stale command: no miss.
    d = max_delta or 1
    expected = sum(L + (L + 1 > d) for L in _runs(corrupted))
    assert s["plant"]["misses"] == expected
    if max_delta == 16:
        assert s["plant"]["misses"] == len(corrupted)  # the brief's "misses == injected corruptions"
    assert s["plant"]["rejected_commands"] == s["plant"]["misses"]
    assert wall < 60, wall  # before: every rejected command waited out the 1 s timeout (> 100 s)


@pytest.mark.parametrize("fmt", ["blf", "asc", "log"])
def test_replay_of_a_truncated_log_reports_the_missing_stop(session_dir, tmp_path, capsys, fmt):
    src = session_dir / f"plant.{fmt}"
    p = tmp_path / f"cut.{fmt}"
    if fmt == "blf":
        # A BLF cut after its first container of frames, with the header kept (a writer killed
        # mid-run leaves this): the frames up to there decode, the STOP is gone.
        data = src.read_bytes()
        p.write_bytes(data[: len(data) // 2])
    else:
        lines = src.read_text().splitlines(keepends=True)
        p.write_text("".join(lines[: len(lines) // 2]))
    code, out, err = run(["hil", "replay", p, "--json"], capsys)
    assert code == 1, err
    s = strict_json(out)
    c = s["completeness"]
    assert c["starts"] == 1 and c["stops"] == 0 and c["announced_samples"] == 300
    assert 0 < c["sensor_samples_found"] < 300
    assert err.count("\n") == 1 and "no STOP" in err and f"found {c['sensor_samples_found']} of the 300" in err, err


def test_replay_of_a_whole_log_is_complete(session_dir, capsys):
    code, out, err = run(["hil", "replay", session_dir / "plant.blf", "--json"], capsys)
    assert code == 0, err
    c = strict_json(out)["completeness"]
    assert c == {"starts": 1, "stops": 1, "announced_samples": 300, "sensor_samples_found": 300,
                 "complete": True, "problem": None, "torn_tail_bytes": 0}


def test_summary_and_json_outputs_are_strict_json_with_null_for_nan(session_dir, capsys):
    s = strict_json((session_dir / "summary.json").read_text())
    # A lockstep run has no tick lateness: its percentiles are NaN in memory, null on disk.
    assert s["plant"]["lateness_us"]["p50"] is None and s["plant"]["lateness_us"]["n"] == 0
    code, out, _ = run(["hil", "replay", session_dir / "plant.log", "--json"], capsys)
    assert code == 0
    strict_json(out)


# ------------------------------------------------------------------------- a closed output pipe

@pytest.mark.parametrize("argv", [["simulate", "--duration", "0.1", "--json"],  # print(): the CLI's own handler
                                  ["simulate", "--duration", "0.1"]])  # the rich table: rich's handler
def test_closed_output_pipe_ends_quietly(argv):
    """`afsmc ... | head`: the reader closes the pipe before the command writes. The command ends
    with exit 1 (EXIT_PIPE) and nothing on stderr: no traceback, no 'Exception ignored'."""
    from afsmc_cli.main import EXIT_PIPE

    p = subprocess.Popen([sys.executable, "-m", "afsmc_cli.main", *argv], cwd=ROOT, env=env(),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.close()  # closed before the child has imported anything, so its first write fails
    err = p.stderr.read().decode()
    assert p.wait(timeout=120) == EXIT_PIPE, err
    assert err == "", err


@pytest.mark.parametrize("command", [["demo"], ["hil", "session"], ["simulate"]], ids=["demo", "hil-session", "simulate"])
@pytest.mark.parametrize("spec, fragment", [(["--road", "iso8608:Q"], "iso8608:Q"), (["--road", "bumpy:0.1"], "bumpy"),
                                            (["--torque", "braking:x"], "braking:x")], ids=["road-class", "road-kind", "torque"])
def test_a_bad_road_or_torque_spec_stops_before_anything_starts(command, spec, fragment, tmp_path, capsys):
    # The demo printed its "HIL sessions ..." line and started its workers before the road was
    # parsed: the spec is checked with the other scenario options, before any work.
    code, out, err = run([*command, *spec, "--out", tmp_path / "o"] if command != ["simulate"] else [*command, *spec],
                         capsys)
    assert code == 2
    one_line_error(err, fragment)
    assert out == "", out
    assert not (tmp_path / "o").exists()


def test_a_demo_session_folder_in_the_way_is_refused_before_anything_runs(tmp_path, capsys):
    # Each worker refused its own folder when its session came up, after the others had run.
    (tmp_path / "afsmc-eq").mkdir()
    (tmp_path / "afsmc-eq" / "keep.txt").write_text("mine")
    before = snapshot(tmp_path)
    code, out, err = run(["demo", "--duration", "0.2", "--out", tmp_path], capsys)
    assert code == 2
    one_line_error(err, "afsmc-eq", "--force")
    assert "HIL session" not in out, out
    assert snapshot(tmp_path) == before and sorted(q.name for q in tmp_path.iterdir()) == ["afsmc-eq"]


def test_a_session_error_in_a_demo_worker_reaches_the_user_as_its_own_line(tmp_path, capsys, monkeypatch):
    # A session that fails after START carried its live nodes on the exception, which the demo's
    # worker could not pickle back ("cannot pickle '_thread.lock'", a traceback). The workers are
    # forked: they inherit this patch.
    from afsmc_common import ConfigError
    from hil.nodes.plant_node import PlantNode

    def fail(self, *args, **kwargs):
        raise ConfigError("the simulation diverged at 0.01 s (test)")

    monkeypatch.setattr(PlantNode, "run", fail)
    code, out, err = run(["demo", "--duration", "0.2", "--out", tmp_path / "d"], capsys)
    assert code == 2, err
    lines = [ln for ln in err.splitlines() if ln.startswith("afsmc demo:")]
    assert lines == ["afsmc demo: error: the simulation diverged at 0.01 s (test)"], err
    assert "Traceback" not in err and "pickle" not in err, err


def test_a_figure_that_cannot_be_written_is_one_line_not_two_tracebacks(tmp_path, capsys):
    # The figures are drawn in forked children: a ConfigError there printed the child's traceback
    # and then the parent's RuntimeError (exit 1).
    from afsmc_cli.hil_cmds import DEMO_RIDE_PNG

    (tmp_path / DEMO_RIDE_PNG).mkdir()
    code, out, err = run(["demo", "--duration", "0.2", "--out", tmp_path], capsys)
    assert code == 2, err
    one_line_error(err, DEMO_RIDE_PNG, "is a folder")


def test_ctrl_c_in_the_demo_ends_it_without_tracebacks(tmp_path):
    # Ctrl-C reaches the whole process group: the demo's pool workers (idle or in a session) and
    # its figure children printed multiprocessing's tracebacks beside the command's one line.
    p = subprocess.Popen([sys.executable, "-m", "afsmc_cli.main", "demo", "--duration", "30", "--out", str(tmp_path)],
                         cwd=ROOT, env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)
    try:
        t_end = time.monotonic() + 300
        # Once a session is finished the kernels are compiled and the others are mid-run.
        while not any((q / "summary.json").exists() for q in tmp_path.iterdir() if not q.name.startswith(".")):
            assert p.poll() is None, p.communicate()
            assert time.monotonic() < t_end, "no session started"
            time.sleep(0.2)
        time.sleep(0.5)
        os.killpg(p.pid, signal.SIGINT)  # what the terminal does
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert err.splitlines()[-1] == "afsmc demo: interrupted", err
    # Each session folder is whole: finished, or (a session mid-run) what it recorded, marked
    # interrupted; one that had not started leaves none. Which of them a run meets is timing.
    summaries = [strict_json((q / "summary.json").read_text()) for q in tmp_path.iterdir() if q.is_dir()]
    assert any(not s["interrupted"] for s in summaries), summaries
    assert all(s["samples"] > 0 for s in summaries if s["interrupted"]), summaries
    assert not [q for q in tmp_path.iterdir() if ".tmp-" in q.name]
