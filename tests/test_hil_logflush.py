"""What a SIGKILL can lose of a HIL node's logs (issue 14, "sessions never lose records").

Every node's NodeLog hands its frames to the kernel every `--log-flush-ms` (default 100 ms) from a
log thread; a process killed with SIGKILL keeps what the kernel has. Checked here by killing real
processes and reading their files back with python-can's own readers (not our writer's code):

- a process that only logs, at 3 frames a millisecond, killed mid-run: each of the BLF, ASC and
  candump files holds an unbroken prefix of the frames, reaching to within one flush period plus
  one sample plus the write in flight of the kill (the BLF header is consistent at each flush);
- a real-time session (udp multicast in a private network namespace) whose ECU process is
  SIGKILLed mid-session: the ECU's three logs hold every frame it exchanged with the plant up to
  that bound, and `afsmc hil replay` reports them as truncated (no STOP, the samples found);
- a kill inside a write: `hil.replay` leaves out a BLF container cut inside its headers and a
  cut text line, and reads a container cut inside its compressed data as far as it goes;
- `--log-flush-ms` out of range is a one-line error.

Mutations checked: the log thread not writing (`_write_recorded` skipped) fails the first two;
`flush_writer` without the BLF container loop fails the first (BLF far behind the text logs);
`_intact_reader` not trimming fails the torn-tail test.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest

from afsmc_cli.main import main
from afsmc_common import ConfigError
from afsmc_common.outputs import log_flush_period_s
from hil.bus import netns_available, netns_command
from hil.replay import read_log

ROOT = Path(__file__).resolve().parents[1]
DT_S = 1e-3
PERIOD_S = 0.1
#: The frames of the write in flight at the kill are lost as well: one period's batch (300
#: frames here, 9 ms to format in all three writers, measured) with a 2x margin for this loaded
#: machine. The bound checked is PERIOD_S + DT_S + this.
WRITE_IN_FLIGHT_S = 0.02
BOUND_S = PERIOD_S + DT_S + WRITE_IN_FLIGHT_S

# A node's logging alone: frame j of sample k carries k in its first 4 bytes, 3 frames a sample.
LOGGER = r"""
import sys, time
import can
from hil.bus import NodeLog
log = NodeLog(sys.argv[1], "n", flush_period_s=float(sys.argv[2]), buffered=True)
print("ready", flush=True)
t0 = time.perf_counter()
k = 0
while True:
    for j in range(3):
        log.write(can.Message(timestamp=time.time(), arbitration_id=0x100 + j, is_fd=True, bitrate_switch=True,
                              data=k.to_bytes(4, "little") + bytes(60), is_rx=bool(j)))
    k += 1
    wait = t0 + k * 1e-3 - time.perf_counter()
    if wait > 0:
        time.sleep(wait)
"""


class _AscAbsolute:
    """An ASC log's frames with absolute times.

    ASC stores offsets from its triggerblock's date. python-can 4.6.1's ASCWriter writes that
    date's milliseconds without zero padding ("00:59:23.12" for 23.012 s), and its ASCReader with
    relative_timestamp=False parses them as a fraction (0.12 s). Absolute times then come out up
    to 0.1 s late whenever the first frame falls in the first 100 ms of a second: seen once in CI.
    So this reads the offsets, which are exact, and adds the date with its milliseconds taken as
    the integer that was written."""

    def __init__(self, path: Path):
        import datetime
        import re

        text = path.read_text(errors="replace")
        m = re.search(r"^Begin Triggerblock \w+ (\w+) (\d+) (\d+):(\d+):(\d+)\.(\d+) (\d+)", text, re.M)
        month = ["Jan", "Feb", "Mar", "Apr", "May", "Jun", "Jul", "Aug", "Sep", "Oct", "Nov", "Dec"].index(m[1]) + 1
        start = datetime.datetime(int(m[7]), month, int(m[2]), int(m[3]), int(m[4]), int(m[5]))
        self.start_s = start.timestamp() + int(m[6]) * 1e-3
        self.reader = can.ASCReader(str(path), relative_timestamp=True)

    def __iter__(self):
        for msg in self.reader:
            msg.timestamp += self.start_s
            yield msg

    def stop(self):
        self.reader.stop()


def _readers(folder: Path, stem: str):
    """python-can's readers, with absolute times (ASC's through _AscAbsolute)."""
    return {"blf": can.BLFReader(str(folder / f"{stem}.blf")), "asc": _AscAbsolute(folder / f"{stem}.asc"),
            "log": can.CanutilsLogReader(str(folder / f"{stem}.log"))}


def _kill_logger(tmp_path: Path, period_s: float, run_s: float) -> float:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    p = subprocess.Popen([sys.executable, "-c", LOGGER, str(tmp_path), repr(period_s)], stdout=subprocess.PIPE,
                         text=True, env=env, cwd=ROOT)
    try:
        assert p.stdout.readline().strip() == "ready"
        time.sleep(run_s)
        t_kill = time.time()
        p.send_signal(signal.SIGKILL)
    finally:
        p.wait(10)
    assert p.returncode == -signal.SIGKILL
    return t_kill


def test_sigkilled_node_log_loses_at_most_one_flush_period(tmp_path):
    t_kill = _kill_logger(tmp_path, PERIOD_S, 0.75)
    last = {}
    for fmt, reader in _readers(tmp_path, "n").items():
        msgs = list(reader)
        reader.stop()
        assert msgs, fmt
        ks = [int.from_bytes(bytes(m.data[:4]), "little") for m in msgs]
        # An unbroken prefix: every frame, in order, nothing from the middle missing.
        assert ks == [i // 3 for i in range(len(ks))], fmt
        assert [m.arbitration_id for m in msgs] == [0x100 + i % 3 for i in range(len(msgs))], fmt
        lost_s = t_kill - msgs[-1].timestamp
        assert 0.0 <= lost_s <= BOUND_S, (fmt, lost_s)
        last[fmt] = ks[-1]
    assert len(set(last.values())) == 1, last  # the three files flushed together
    header = can.BLFReader(str(tmp_path / "n.blf"))  # rewritten at each flush, as stop() would
    assert header.object_count == 3 * (last["blf"] + 1)
    assert header.file_size == (tmp_path / "n.blf").stat().st_size
    header.stop()


def test_log_thread_off_loses_everything_on_sigkill(tmp_path):
    # --log-flush-ms 0 (the behaviour before): a buffered log is written at exit only.
    _kill_logger(tmp_path, 0.0, 0.3)
    assert not any((tmp_path / f"n.{f}").exists() for f in ("blf", "asc", "log"))


def test_replay_leaves_out_a_torn_last_object_or_line(tmp_path):
    _kill_logger(tmp_path, PERIOD_S, 0.35)
    whole = {f: read_log(tmp_path / f"n.{f}") for f in ("blf", "asc", "log")}
    assert all(d.torn_tail_bytes == 0 and d.n_frames > 0 for d in whole.values())
    n_last_container = None
    for fmt, cut in (("blf", 9), ("asc", 10), ("log", 10)):  # 9 bytes: inside the next object's base header
        data = (tmp_path / f"n.{fmt}").read_bytes()
        torn = tmp_path / f"t.{fmt}"
        if fmt == "blf":
            # A kill inside a write: the whole file and the start of one more container object.
            torn.write_bytes(data + b"LOBJ\x10\x00\x01\x00\x00"[:cut])
        else:
            torn.write_bytes(data + data[-cut * 8:-cut * 4])  # half a line more, no newline
        dec = read_log(torn)
        assert dec.torn_tail_bytes > 0, fmt
        assert dec.n_frames == whole[fmt].n_frames, fmt
    # A container cut inside its compressed data: read as far as it goes, no error.
    data = (tmp_path / "n.blf").read_bytes()
    (tmp_path / "c.blf").write_bytes(data[:-20])
    dec = read_log(tmp_path / "c.blf")
    assert 0 < dec.n_frames < whole["blf"].n_frames and dec.torn_tail_bytes > 20


@pytest.mark.parametrize("ms", [5, -1, 20000, float("nan"), True])
def test_log_flush_period_out_of_range_is_a_one_line_error(ms):
    with pytest.raises(ConfigError, match=r"--log-flush-ms .* must be 0 .* or 10\.\.10000 ms") as e:
        log_flush_period_s(ms)
    assert "\n" not in str(e.value)


def test_log_flush_option_errors_through_the_cli(tmp_path, capsys):
    code = main(["hil", "ecu", "--bus", "udp:239.74.163.2", "--log-flush-ms", "5", "--out", str(tmp_path / "e")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "--log-flush-ms 5.0 must be 0" in err, err
    assert not (tmp_path / "e").exists()
    code = main(["hil", "session", "--bus", "virtual", "--log-flush-ms", "20001", "--duration", "0.01",
                 "--out", str(tmp_path / "s")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "--log-flush-ms 20001.0 must be 0" in err, err
    assert not (tmp_path / "s").exists()


# ---------------------------------------------------------------- a real-time session, ECU killed

BUS = "udp:239.74.163.2"
KILL_S = 1.0
SESSION = r"""
import sys
from pathlib import Path
from hil.session import SessionConfig, run_session
run_session(SessionConfig(controller="smc", mode="realtime", bus=sys.argv[2], duration_s=1.5,
                          faults=("kill-ecu:%r",), out_dir=Path(sys.argv[1]), log_flush_ms=%r))
""" % (KILL_S, PERIOD_S * 1e3)


@pytest.mark.netns
def test_realtime_ecu_process_sigkilled_mid_session_keeps_its_logs(tmp_path, capsys):
    ok, why = netns_available()
    if not ok:
        pytest.skip(f"needs a private network namespace: {why}")
    out = tmp_path / "s"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run(netns_command([sys.executable, "-c", SESSION, str(out), BUS]), cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    plant = summary["plant"]
    assert plant["killed_at_sample"] == 1000 and summary["ecu"] == "process"
    t_kill = plant["killed_at_t_s"]
    assert not (out / "ecu.json").exists()  # its report is written at STOP; the CAN logs are its record

    # What the plant saw (its log is closed normally): commands from the ECU, sensor frames to it.
    dec_plant = read_log(out / "plant.blf")
    t0_plant = next(iter(can.BLFReader(str(out / "plant.blf")))).timestamp  # read_log: relative to the first frame
    due_cmd = set(dec_plant.command_sample[dec_plant.command_t_s + t0_plant < t_kill - BOUND_S].tolist())
    due_sensor = set(dec_plant.sensor_sample[dec_plant.sensor_t_s + t0_plant < t_kill - BOUND_S].tolist())
    assert len(due_cmd) > 500 and len(due_sensor) > 500, (len(due_cmd), len(due_sensor))
    for fmt, reader in _readers(out, "ecu").items():
        msgs = list(reader)
        reader.stop()
        dec = read_log(out / f"ecu.{fmt}")  # python-can's reader + cantools, E2E checked
        assert dec.sessions and dec.sessions[-1]["command"] == 1, fmt  # START (from the plant), no STOP
        assert dec.frames["AFSMC_Sensor"]["tx"] == 0 and dec.frames["AFSMC_Command"]["rx"] == 0, fmt
        cmd = set(dec.command_sample.tolist())
        assert due_cmd <= cmd, (fmt, sorted(due_cmd - cmd)[:5])
        assert due_sensor <= set(dec.sensor_sample.tolist()), fmt
        # Nothing after the kill, and the last frame within the bound of it.
        assert msgs[-1].timestamp < t_kill and t_kill - msgs[-1].timestamp <= BOUND_S, (fmt, t_kill - msgs[-1].timestamp)
        comp = dec.completeness()
        assert not comp["complete"] and comp["announced_samples"] == 1500, fmt
        assert comp["sensor_samples_found"] == len(set(dec.sensor_sample.tolist())), fmt

    # `afsmc hil replay` says it: the missing STOP and the samples found of those announced.
    code = main(["hil", "replay", str(out / "ecu.blf"), "--json"])
    outp, err = capsys.readouterr()
    found = json.loads(outp)["completeness"]["sensor_samples_found"]
    assert code == 1 and 900 <= found < 1000
    assert f"no STOP frame after the START: the log is truncated; found {found} of the 1500" in err, err
