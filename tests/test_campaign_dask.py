"""The campaign engine on Dask: results equal the chunks evaluated directly (bit for bit) on a
LocalCluster of threads, of 2 processes with one killed mid-campaign, and on a `dask scheduler`
+ 2 `dask worker` processes started separately; interrupted + resumed equals straight.

Everything listens on 127.0.0.1 only.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

distributed = pytest.importorskip("distributed")
pa = pytest.importorskip("pyarrow")

from studies.campaign import engine
from studies.campaign.chunk import evaluate_chunk
from studies.campaign.spec import parse_spec

ROOT = Path(__file__).resolve().parents[1]

SPEC = """
[campaign]
name = "dask-test"
seed = 5
samples = 12
chunk_samples = 2
duration_s = {duration}
controllers = ["passive", "afsmc"]
[vehicle]
sprung_mass_kg = {{ uniform = [1300.0, 1700.0] }}
unsprung_front_kg = {{ scale = [0.8, 1.2] }}
[road]
amplitude_m = {{ uniform = [0.01, 0.07] }}
speed_mps = {{ uniform = [10.0, 30.0] }}
"""


def make_spec(duration=1.0):
    return parse_spec(SPEC.format(duration=duration))


def direct(spec) -> pa.Table:
    """The reference: every chunk evaluated in this process, no Dask, no files."""
    return pa.concat_tables([evaluate_chunk(spec, c.first, c.stop) for c in engine.plan(spec)])


def canonical(t: pa.Table) -> pa.Table:
    return t.replace_schema_metadata(None).sort_by([("sample", "ascending"), ("controller", "ascending")])


def assert_identical(out: Path, ref: pa.Table) -> None:
    got = canonical(engine.load_results(out))
    keys = list(zip(got.column("sample").to_pylist(), got.column("controller").to_pylist()))
    assert len(keys) == len(set(keys)), "a (sample, controller) row is duplicated"
    assert got.num_rows == ref.num_rows
    assert got.equals(canonical(ref))  # bit-identical values, NaN positions included


@pytest.fixture(scope="module")
def reference():
    spec = make_spec()
    return spec, direct(spec)


def test_interrupted_then_resumed_equals_straight(tmp_path, reference):
    spec, ref = reference
    from distributed import Client, LocalCluster

    # threads in this process: inproc:// transport, no socket at all
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cl, Client(cl) as client:

        class Stop(Exception):
            pass

        written = []

        def stop_after_two(chunk, info):
            written.append(chunk.index)
            if len(written) == 2:
                raise Stop

        with pytest.raises(Stop):
            engine.run_campaign(spec, tmp_path, client=client, progress=False, on_chunk=stop_after_two, log=lambda s: None)
        # each worker loaded the kernels once, through the plugin, before its first task
        plugins = client.run(lambda dask_worker: sorted(dask_worker.plugins))
        assert all(engine.WarmUpPlugin.name in names for names in plugins.values()), plugins
        files = sorted(p.name for p in (tmp_path / "chunks").glob("chunk-*.parquet"))
        assert len(files) == 2
        mtimes = {p: p.stat().st_mtime_ns for p in (tmp_path / "chunks").glob("chunk-*.parquet")}
        s = engine.run_campaign(spec, tmp_path, client=client, progress=False, log=lambda s: None)
        assert s["chunks_skipped"] == 2 and s["chunks"] == 6
        assert all(p.stat().st_mtime_ns == t for p, t in mtimes.items())  # finished chunks untouched
        assert_identical(tmp_path, ref)
        again = engine.run_campaign(spec, tmp_path, client=client, progress=False, log=lambda s: None)
        assert again["chunks_skipped"] == 6


def _killed_pid(marker: Path) -> int:
    """The pid the fault injection wrote before SIGKILLing itself (the run must have killed)."""
    assert marker.exists(), "no worker was killed"
    return int(marker.read_text().split()[0])


@pytest.mark.slow
def test_two_processes_one_killed_loses_nothing(tmp_path):
    """2 worker processes (LocalCluster, nannies); one SIGKILLs itself with a finished but
    undelivered chunk: the chunk reruns elsewhere, every row is there once, values equal the
    direct evaluation."""
    from distributed import Client, LocalCluster

    spec = make_spec()
    ref = direct(spec)
    marker = tmp_path / "killed"
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None) as cl, Client(cl) as client:
        pids = set(client.run(os.getpid).values())
        s = engine.run_campaign(spec, tmp_path / "out", client=client, progress=False, log=lambda s: None, kill_marker=str(marker))
        assert _killed_pid(marker) in pids
        assert s["chunks_skipped"] == 0
    assert_identical(tmp_path / "out", ref)


def _wait_for(path: Path, timeout_s: float) -> None:
    t0 = time.time()
    while not path.exists():
        if time.time() - t0 > timeout_s:
            raise TimeoutError(f"{path} did not appear in {timeout_s} s")
        time.sleep(0.2)


@pytest.mark.slow
def test_separate_scheduler_and_worker_processes(tmp_path):
    """`dask scheduler` and 2 `dask worker` processes started by hand (as a user would on a
    cluster), on loopback; `--scheduler ADDRESS` mode through the CLI; one worker killed."""
    from distributed import Client

    spec_path = tmp_path / "spec.toml"
    spec_path.write_text(SPEC.format(duration=1.0))
    spec = parse_spec(spec_path.read_text())
    ref = direct(spec)  # the same spec as `reference`: recomputed here to keep the test stand-alone
    sched_file = tmp_path / "scheduler.json"
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    dask = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    procs = [subprocess.Popen(dask + ["--host", "127.0.0.1", "--port", "0", "--no-dashboard", "--scheduler-file", str(sched_file)],
                              env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        _wait_for(sched_file, 60)
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        for _ in range(2):
            procs.append(subprocess.Popen(
                [sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1", "--host", "127.0.0.1",
                 "--no-dashboard", "--name", f"w{len(procs)}"],
                env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        with Client(address, timeout="60s") as watcher:
            watcher.wait_for_workers(2, timeout=120)
            pids = set(watcher.run(os.getpid).values())
            marker = tmp_path / "killed"
            engine.run_campaign(spec, tmp_path / "out", scheduler=address, progress=False, log=lambda s: None, kill_marker=str(marker))
            assert _killed_pid(marker) in pids
        assert_identical(tmp_path / "out", ref)
        # the CLI's --scheduler mode on the same cluster: everything is done, nothing reruns
        r = subprocess.run([sys.executable, "-m", "studies.campaign.cli", "campaign", "run", str(spec_path),
                            "--out", str(tmp_path / "out"), "--scheduler", address, "--no-progress"],
                           env=env, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr
        assert "nothing to run" in r.stdout
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()


def test_cli_errors_are_one_line(tmp_path):
    from hil.cli import main

    bad = tmp_path / "bad.toml"
    bad.write_text(SPEC.format(duration=1.0).replace('"afsmc"]', '"afsmc", "nope"]'))
    r = subprocess.run([sys.executable, "-c", "import sys; from hil.cli import main; sys.exit(main(sys.argv[1:]))",
                        "campaign", "run", str(bad), "--out", str(tmp_path / "o")],
                       env=dict(os.environ, PYTHONPATH=str(ROOT)), capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "'nope' is not one of" in r.stderr
    assert main(["campaign", "report", str(tmp_path / "missing")]) == 2


MALLOC_PROBE = """
import sys, time, numpy as np
if sys.argv[1] == "fix":
    from studies.campaign.engine import restore_malloc_thresholds
    assert restore_malloc_thresholds()
c0 = time.process_time()
for _ in range(300):
    a = np.empty(100_001 * 4)  # one road table of a 5 s run (3.2 MB)
    a[::512] = 1.0  # touch every page
print(time.process_time() - c0)
"""


def test_worker_plugin_restores_malloc_thresholds_under_the_nannys_environment():
    """The nanny's MALLOC_TRIM_THRESHOLD_ makes every large array a fresh mmap: allocating and
    touching a road table 300 times costs > 10x the CPU until the thresholds are restored."""
    env = dict(os.environ, MALLOC_TRIM_THRESHOLD_="65536", PYTHONPATH=str(ROOT))
    cpu = {}
    for mode in ("nofix", "fix"):
        r = subprocess.run([sys.executable, "-c", MALLOC_PROBE, mode], env=env, capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        cpu[mode] = float(r.stdout)
    assert cpu["nofix"] > 10 * cpu["fix"], cpu
