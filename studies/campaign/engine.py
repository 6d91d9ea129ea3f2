"""Run a campaign on Dask: chunks of samples as tasks, one Parquet file per finished chunk.

Layout of the output folder DIR:

    DIR/campaign.json          the spec's digest, chunking and sample count (checked on resume)
    DIR/spec.toml              the spec as given
    DIR/chunks/chunk-000042.parquet   rows of samples [42 c, 43 c) (c = chunk_samples)

The client, not the workers, writes the files (workers need no shared disk): each result is
written to a temporary name and renamed (os.replace, atomic on POSIX), so a chunk file is either
complete or absent. Resume = skip the chunks whose file exists and matches. A worker that dies
mid-task loses only that task: the scheduler reruns it on another worker (Dask's
`distributed.scheduler.allowed-failures`, default 3), and since a chunk is written once, by
name, no row can be duplicated.
"""

from __future__ import annotations

import json
import os
import signal
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import pyarrow as pa
import pyarrow.parquet as pq
from distributed import WorkerPlugin

from plant.params import ConfigError

from .spec import CampaignSpec

CHUNK_DIR = "chunks"
META_FILE = "campaign.json"
FORMAT = "afsmc-campaign/1"
LOOPBACK = "127.0.0.1"


@dataclass(frozen=True)
class Chunk:
    index: int
    first: int
    stop: int

    @property
    def filename(self) -> str:
        return f"chunk-{self.index:06d}.parquet"


def plan(spec: CampaignSpec, limit: int | None = None) -> list[Chunk]:
    n = spec.samples if limit is None else min(limit, spec.samples)
    c = spec.chunk_samples
    return [Chunk(i, i * c, min((i + 1) * c, n)) for i in range((n + c - 1) // c)]


def prepare_dir(spec: CampaignSpec, out: Path) -> None:
    """Create DIR or check that it holds this campaign (a different spec is refused)."""
    out.mkdir(parents=True, exist_ok=True)
    (out / CHUNK_DIR).mkdir(exist_ok=True)
    meta = {"format": FORMAT, "name": spec.name, "digest": spec.digest(), "chunk_samples": spec.chunk_samples}
    path = out / META_FILE
    if path.exists():
        old = json.loads(path.read_text())
        for key in ("format", "digest", "chunk_samples"):
            if old.get(key) != meta[key]:
                raise ConfigError(
                    f"output folder '{out}' holds a campaign with a different {key} "
                    f"({old.get(key)!r}, this spec: {meta[key]!r}); use a new --out"
                )
    else:
        _atomic_write_bytes(path, (json.dumps(meta, indent=2) + "\n").encode())
    _atomic_write_bytes(out / "spec.toml", spec.source.encode())


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def write_chunk(out: Path, chunk: Chunk, table: pa.Table, info: dict | None = None) -> Path:
    """Write one chunk atomically (temp file + os.replace); `info` goes to the file metadata."""
    meta = dict(table.schema.metadata or {})
    meta[b"afsmc.chunk"] = json.dumps({"index": chunk.index, "first": chunk.first, "stop": chunk.stop, **(info or {})}).encode()
    table = table.replace_schema_metadata(meta)
    path = out / CHUNK_DIR / chunk.filename
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    pq.write_table(table, tmp)
    os.replace(tmp, path)
    return path


def chunk_done(out: Path, chunk: Chunk, n_controllers: int) -> bool:
    """True when the chunk's file exists, is readable and covers exactly its samples."""
    path = out / CHUNK_DIR / chunk.filename
    if not path.exists():
        return False
    try:
        md = pq.read_metadata(path)
        info = json.loads(md.metadata[b"afsmc.chunk"])
    except Exception:  # a foreign or damaged file is recomputed, never trusted
        return False
    return info.get("first") == chunk.first and info.get("stop") == chunk.stop and md.num_rows == (chunk.stop - chunk.first) * n_controllers


def load_results(out: str | Path) -> pa.Table:
    """Every finished chunk's rows, sorted by (sample, controller order)."""
    out = Path(out)
    files = sorted((out / CHUNK_DIR).glob("chunk-*.parquet"))
    if not files:
        raise ConfigError(f"'{out}' holds no campaign results (no {CHUNK_DIR}/chunk-*.parquet)")
    tables = [pq.read_table(f).replace_schema_metadata(None) for f in files]
    return pa.concat_tables(tables)


# ---------------------------------------------------------------------------------------------
# Worker side


def run_chunk_task(spec: CampaignSpec, first: int, stop: int, kill_marker: str | None = None) -> tuple[pa.Table, dict]:
    """The Dask task: rows of one chunk plus how long it took and where (for the bench).

    `kill_marker` is fault injection for the tests and the bench: the first task to find that
    file absent creates it and SIGKILLs its own worker process after computing its rows (the
    worst moment: the work is done, the result not yet delivered)."""
    import numba

    from .chunk import evaluate_chunk

    # Dask spreads the chunks over the workers; numba's prange over the one run of each
    # evaluate_batch call has nothing to split, so it gets one thread (per calling thread).
    numba.set_num_threads(1)
    t0, c0 = time.perf_counter(), time.thread_time()
    table = evaluate_chunk(spec, first, stop)
    cpu_s = time.thread_time() - c0  # what the machine's other load does not inflate
    if kill_marker is not None:
        try:
            fd = os.open(kill_marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            pass
        else:
            os.write(fd, f"{os.getpid()} {first} {stop}\n".encode())
            os.close(fd)
            os.kill(os.getpid(), signal.SIGKILL)
    return table, {"elapsed_s": time.perf_counter() - t0, "cpu_s": cpu_s, "pid": os.getpid()}


def restore_malloc_thresholds() -> bool:
    """Undo what the Dask nanny's MALLOC_TRIM_THRESHOLD_=65536 does to this workload.

    Setting that variable switches off glibc's dynamic mmap threshold, so every array above
    128 KiB (the road tables of each run are MBs) is a fresh mmap whose pages fault in zeroed:
    measured, a chunk took 1.5-1.7x the CPU time in a nanny-spawned worker that it takes in a
    plain process. Fixing the mmap threshold at glibc's maximum (32 MiB) lets those arrays be
    reused from the heap again. Returns True when applied (Linux/glibc, variable set)."""
    import ctypes
    import sys

    if "MALLOC_TRIM_THRESHOLD_" not in os.environ or not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return False
    m_trim_threshold, m_mmap_threshold = -1, -3  # glibc's mallopt parameter numbers
    return bool(libc.mallopt(m_mmap_threshold, 32 << 20)) and bool(libc.mallopt(m_trim_threshold, 64 << 20))


class WarmUpPlugin(WorkerPlugin):
    """Worker plugin: load every kernel once when a worker joins (also after a restart), so
    the first task does not pay numba's load/compile time."""

    name = "afsmc-campaign-warmup"

    def __init__(self, spec: CampaignSpec):
        self.spec = spec

    def setup(self, worker=None):
        from .chunk import warm_up

        restore_malloc_thresholds()
        warm_up(self.spec)

    def teardown(self, worker=None):
        pass


# ---------------------------------------------------------------------------------------------
# Client side


def start_local_cluster(n_workers: int):
    """A LocalCluster of `n_workers` single-threaded processes on loopback (call this from under
    `if __name__ == "__main__":` in a script: the nannies spawn fresh interpreters)."""
    from distributed import LocalCluster

    try:
        import bokeh  # noqa: F401

        dashboard = f"{LOOPBACK}:0"
    except ModuleNotFoundError:
        dashboard = None
    return LocalCluster(
        n_workers=n_workers, threads_per_worker=1, processes=True, host=LOOPBACK,
        dashboard_address=dashboard, silence_logs=40,
    )


def run_campaign(
    spec: CampaignSpec,
    out: str | Path,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    limit: int | None = None,
    client=None,
    progress: bool = True,
    on_chunk: Callable[[Chunk, dict], None] | None = None,
    log: Callable[[str], None] = print,
    kill_marker: str | None = None,
) -> dict:
    """Run (or resume) the campaign into `out`. Returns a summary dict.

    `client`: an existing distributed.Client (tests); else `scheduler` (an address of a running
    `dask scheduler`) or a LocalCluster of `workers` processes (default 2). `on_chunk(chunk,
    info)` is called after each chunk file is written. `kill_marker`: see run_chunk_task."""
    from distributed import Client, as_completed

    out = Path(out)
    if limit is not None and limit < 1:
        raise ConfigError(f"--limit {limit} must be >= 1")
    if workers is not None and not 1 <= workers <= 1024:
        raise ConfigError(f"--workers {workers} must be in [1, 1024]")
    if workers is not None and (scheduler or client is not None):
        raise ConfigError("--workers sizes the local cluster; with --scheduler the cluster's own workers run (drop --workers)")
    prepare_dir(spec, out)
    chunks = plan(spec, limit)
    n_ctrl = len(spec.controllers)
    todo = [c for c in chunks if not chunk_done(out, c, n_ctrl)]
    total_runs = sum(c.stop - c.first for c in chunks) * n_ctrl
    skipped_runs = total_runs - sum(c.stop - c.first for c in todo) * n_ctrl
    summary = {"chunks": len(chunks), "chunks_skipped": len(chunks) - len(todo), "runs": total_runs}
    if not todo:
        log(f"all {len(chunks)} chunks of '{out}' are done; nothing to run")
        summary["elapsed_s"] = 0.0
        return summary
    cluster = None
    own_client = client is None
    t0 = time.perf_counter()
    try:
        if own_client:
            if scheduler:
                client = Client(scheduler, timeout="30s")
            else:
                cluster = start_local_cluster(workers or 2)
                client = Client(cluster)
        log(f"dask dashboard: {client.dashboard_link}" + ("" if _has_bokeh() else " (install bokeh to serve it)"))
        client.register_plugin(WarmUpPlugin(spec))
        t_tasks = time.perf_counter()
        # keys name the campaign and chunk: a rerun of the same chunk is the same task
        futures = [
            client.submit(run_chunk_task, spec, c.first, c.stop, kill_marker, key=f"afsmc-chunk-{spec.digest()}-{c.index}-{c.stop}", pure=False)
            for c in todo
        ]
        by_key = {f.key: c for f, c in zip(futures, todo)}
        elapsed_tasks, cpu_tasks = [], []
        with _progress(progress, total_runs, skipped_runs) as bar:
            for fut in as_completed(futures):
                chunk = by_key[fut.key]
                table, info = fut.result()
                write_chunk(out, chunk, table, info)
                elapsed_tasks.append(info["elapsed_s"])
                cpu_tasks.append(info["cpu_s"])
                bar((chunk.stop - chunk.first) * n_ctrl)
                fut.release()
                if on_chunk is not None:
                    on_chunk(chunk, info)
        summary["elapsed_s"] = time.perf_counter() - t0  # cluster start and warm-up included
        summary["compute_s"] = time.perf_counter() - t_tasks  # first submit to last chunk written
        summary["task_elapsed_s"] = elapsed_tasks
        summary["task_cpu_s"] = cpu_tasks
        return summary
    finally:
        if own_client and client is not None:
            client.close()
        if cluster is not None:
            cluster.close()


def _has_bokeh() -> bool:
    try:
        import bokeh  # noqa: F401

        return True
    except ModuleNotFoundError:
        return False


class _progress:
    """A rich progress bar of runs (done / total, runs per second, ETA); a no-op when off."""

    def __init__(self, enabled: bool, total: int, done: int):
        self.enabled, self.total, self.done = enabled, total, done
        self._bar = None

    def __enter__(self):
        if self.enabled:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

            self._bar = Progress(
                TextColumn("runs"), BarColumn(), MofNCompleteColumn(),
                TextColumn("{task.fields[rate]}"), TextColumn("ETA"), TimeRemainingColumn(),
            )
            self._bar.start()
            self._task = self._bar.add_task("runs", total=self.total, completed=self.done, rate="")
            self._t0, self._base = time.perf_counter(), self.done
        return self._update

    def _update(self, n: int) -> None:
        self.done += n
        if self._bar is not None:
            dt = time.perf_counter() - self._t0
            rate = (self.done - self._base) / dt if dt > 0 else 0.0
            self._bar.update(self._task, completed=self.done, rate=f"{rate:.1f} runs/s")

    def __exit__(self, *exc):
        if self._bar is not None:
            self._bar.stop()
        return False
