"""Campaign engine throughput and identity checks, all ratios from one run.

    python -m bench.campaign [--samples 96] [--chunk 16] [--duration 5] [--out bench/campaign.json]

Prints (and writes) one JSON object:

- `direct`: every chunk evaluated in this process by `studies.campaign.chunk.evaluate_chunk`
  (road synthesis + one `closedloop.evaluate.evaluate_batch` call per run + rows), no Dask, no files;
  `batch_only`: just the `evaluate_batch` calls on prebuilt excitations (the kernels' time).
- `engine_1`, `engine_2`: `run_campaign` on a LocalCluster of 1 / 2 single-threaded worker
  processes; `compute_s` runs from the first submit to the last chunk written (cluster start
  and the warm-up plugin excluded; `elapsed_s` includes them).
- ratios: engine_2 / engine_1 throughput, engine_1 / direct (the engine's cost on one core);
  wall times are the best of `--repeat`; the CPU-time ratios (thread CPU of the tasks vs of the
  direct loop) are what the other jobs' load inflates least.
- identity: results of 1 worker, 2 workers, a run interrupted after 2 chunks and resumed, and a
  run with a worker SIGKILLed mid-campaign, each compared bit for bit with the direct rows.
- `scheduler_task_overhead_s`: per-task cost of no-op tasks on this scheduler (sets the task
  size a large cluster needs), and the projection of a 10,000-sample campaign.

    python -m bench.campaign --ten-thousand [--workers 2] [--chunk 32] [--out bench/campaign_10k.json]

runs the issue's figure instead: 10,000 runs of 5 s (5000 samples x passive + afsmc) through the
engine on a LocalCluster of `--workers`, and reports the wall time with the load average at the
start and the end, the measured per-task cost (wall and CPU) and the engine's overhead per task,
the scheduler's cost per no-op task on the same cluster, the same campaign's time on N workers
from those measurements, and the task length that keeps a 1000-worker cluster busy.

The machine is shared with other jobs: wall times are inflated by their load (`loadavg` is
recorded at the start and the end).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

from afsmc_common.outputs import dumps_strict

ROOT = Path(__file__).resolve().parents[1]

SPEC = """
[campaign]
name = "bench"
seed = 2026
samples = {samples}
chunk_samples = {chunk}
duration_s = {duration}
controllers = ["passive", "afsmc"]
[vehicle]
sprung_mass_kg = {{ uniform = [1300.0, 1750.0] }}
spring_front_n_per_m = {{ scale = [0.85, 1.15] }}
spring_rear_n_per_m = {{ scale = [0.85, 1.15] }}
unsprung_front_kg = {{ scale = [0.85, 1.15] }}
tyre_stiffness_n_per_m = {{ scale = [0.85, 1.15] }}
[road]
kind = "random"
amplitude_m = {{ uniform = [0.01, 0.07] }}
speed_mps = {{ uniform = [10.0, 30.0] }}
"""


def canonical(t):
    return t.replace_schema_metadata(None).sort_by([("sample", "ascending"), ("controller", "ascending")])


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=96)
    ap.add_argument("--chunk", type=int, default=8)
    ap.add_argument("--repeat", type=int, default=3, help="timings are the best of this many")
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--out", default=None, help="JSON output (default bench/campaign.json, bench/campaign_10k.json)")
    ap.add_argument("--ten-thousand", action="store_true", help="the 10,000-run campaign only (see the docstring)")
    ap.add_argument("--workers", type=int, default=2, help="--ten-thousand: local workers")
    args = ap.parse_args(argv)
    if args.ten_thousand:
        return ten_thousand(args)
    args.out = args.out or str(ROOT / "bench" / "campaign.json")

    import numpy as np
    import pyarrow as pa
    from distributed import Client

    from studies.campaign import engine
    from studies.campaign.chunk import evaluate_chunk, excitation_of, warm_up
    from studies.campaign.spec import parse_spec, sample_inputs, vehicle_of

    spec = parse_spec(SPEC.format(samples=args.samples, chunk=args.chunk, duration=args.duration))
    n_runs = spec.samples * len(spec.controllers)
    res: dict = {"samples": spec.samples, "runs": n_runs, "chunk_samples": spec.chunk_samples,
                 "duration_s": spec.duration_s, "controllers": list(spec.controllers),
                 "loadavg_start": os.getloadavg(), "cpus": os.cpu_count(),
                 "note": "wall-clock figures on a shared 2-core machine: the load averages at start and end are part of "
                         "each; CPU-time ratios are the least load-sensitive"}

    warm_up(spec)
    walls, cpus = [], []
    for _ in range(args.repeat):
        t0, c0 = time.perf_counter(), time.thread_time()
        direct = pa.concat_tables([evaluate_chunk(spec, c.first, c.stop) for c in engine.plan(spec)])
        walls.append(time.perf_counter() - t0)
        cpus.append(time.thread_time() - c0)
    res["direct"] = {"wall_s": min(walls), "cpu_s": min(cpus)}

    from closedloop.evaluate import evaluate_batch

    inputs = sample_inputs(spec, 0, spec.samples)
    vehicles = [vehicle_of(i) for i in inputs]
    excs = [excitation_of(spec, i, v) for i, v in zip(inputs, vehicles)]
    g = [spec.gains["afsmc"]]  # a GainSet
    walls, cpus = [], []
    for _ in range(args.repeat):
        t0, c0 = time.perf_counter(), time.thread_time()
        for v, e in zip(vehicles, excs):
            for c in spec.controllers:
                evaluate_batch(v, [e], c, g, validate=False)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.thread_time() - c0)
    res["batch_only"] = {"wall_s": min(walls), "cpu_s": min(cpus)}

    identity = {}
    tmp = Path(tempfile.mkdtemp(prefix="afsmc-bench-campaign-"))
    for n in (1, 2):
        cluster = engine.start_local_cluster(n)
        with Client(cluster) as client:
            best = None
            for r in range(args.repeat):
                s = engine.run_campaign(spec, tmp / f"w{n}-{r}", client=client, progress=False, log=lambda m: None)
                if best is None or s["compute_s"] < best["compute_s"]:
                    best = s
            s = best
            res[f"engine_{n}"] = {"compute_s": s["compute_s"], "task_s_sum": float(np.sum(s["task_elapsed_s"])),
                                  "task_cpu_s_sum": float(np.sum(s["task_cpu_s"])), "tasks": len(s["task_elapsed_s"])}
            import shutil

            shutil.copytree(tmp / f"w{n}-0", tmp / f"w{n}")
            identity[f"workers_{n}_equals_direct"] = canonical(engine.load_results(tmp / f"w{n}")).equals(canonical(direct))
            if n == 2:
                class Stop(Exception):
                    pass

                count = []

                def stop(chunk, info):
                    count.append(1)
                    if len(count) == 2:
                        raise Stop

                try:
                    engine.run_campaign(spec, tmp / "resumed", client=client, progress=False, log=lambda m: None, on_chunk=stop)
                except Stop:
                    pass
                s2 = engine.run_campaign(spec, tmp / "resumed", client=client, progress=False, log=lambda m: None)
                identity["resumed_skipped_chunks"] = s2["chunks_skipped"]
                identity["interrupted_resumed_equals_straight"] = canonical(engine.load_results(tmp / "resumed")).equals(
                    canonical(engine.load_results(tmp / "w2")))
                marker = tmp / "killed"
                engine.run_campaign(spec, tmp / "killed_run", client=client, progress=False, log=lambda m: None, kill_marker=str(marker))
                identity["worker_killed"] = marker.exists()
                identity["killed_run_equals_straight"] = canonical(engine.load_results(tmp / "killed_run")).equals(
                    canonical(engine.load_results(tmp / "w2")))
                # scheduler cost per task: no-op tasks
                m = 2000
                t0 = time.perf_counter()
                futs = client.map(lambda i: i, range(m), pure=False)
                client.gather(futs)
                res["scheduler_task_overhead_s"] = (time.perf_counter() - t0) / m
        cluster.close()
    res["identity"] = identity

    for k in ("direct", "batch_only"):
        res[k]["runs_per_s"] = n_runs / res[k]["wall_s"]
    for n in (1, 2):
        e = res[f"engine_{n}"]
        e["runs_per_s"] = n_runs / e["compute_s"]
        e["task_s_mean"] = e["task_s_sum"] / e["tasks"]
        # what the engine adds per task beyond the chunk's own compute (scheduling, transfer, write)
        e["overhead_per_task_s"] = (e["compute_s"] * n - e["task_s_sum"]) / e["tasks"]
        e["overhead_share"] = e["overhead_per_task_s"] / e["task_s_mean"]
        # CPU the workers actually got, in cores: < n means the machine's other load, not the
        # engine, limited the throughput (the tasks' own CPU time does not grow with load)
        e["cores_obtained"] = e["task_cpu_s_sum"] / e["compute_s"]
    res["ratio_2_workers_vs_1"] = res["engine_2"]["runs_per_s"] / res["engine_1"]["runs_per_s"]
    res["ratio_engine_1_vs_direct"] = res["engine_1"]["runs_per_s"] / res["direct"]["runs_per_s"]
    res["ratio_engine_2_vs_direct"] = res["engine_2"]["runs_per_s"] / res["direct"]["runs_per_s"]
    res["ratio_direct_vs_batch_only"] = res["direct"]["runs_per_s"] / res["batch_only"]["runs_per_s"]
    # CPU time is what the other jobs' load inflates least: the same rows' CPU in the workers vs
    # in this process (1.0 = the engine adds no compute to a chunk)
    res["ratio_task_cpu_engine_1_vs_direct"] = res["engine_1"]["task_cpu_s_sum"] / res["direct"]["cpu_s"]
    res["ratio_task_cpu_engine_2_vs_direct"] = res["engine_2"]["task_cpu_s_sum"] / res["direct"]["cpu_s"]
    # projection: a 10,000-sample campaign (passive + afsmc = 20,000 runs of duration_s)
    per_sample_s = res["engine_1"]["task_s_mean"] / spec.chunk_samples
    ovh = max(res["engine_2"]["overhead_per_task_s"], res["scheduler_task_overhead_s"])
    import math

    proj = {}
    n_tasks = math.ceil(10_000 / spec.chunk_samples)
    task_s = per_sample_s * spec.chunk_samples
    for workers in (1, 2, 16, 128, 1000):
        waves = math.ceil(n_tasks / workers)
        # the tasks run in waves on the workers; the scheduler hands them out one at a time
        proj[str(workers)] = max(waves * (task_s + ovh), n_tasks * res["scheduler_task_overhead_s"])
    res["per_sample_s"] = per_sample_s
    res["projection_10000_samples_s"] = proj
    # smallest task (s) that keeps 1000 workers busy: the scheduler must hand out 1000 tasks per
    # task duration, at scheduler_task_overhead_s each; ask for 10x headroom
    res["task_s_for_1000_workers"] = 10 * 1000 * res["scheduler_task_overhead_s"]
    res["loadavg_end"] = os.getloadavg()
    text = dumps_strict(res, indent=2)
    print(text)
    Path(args.out).write_text(text + "\n")
    return res


def projection(n_tasks: int, task_s: float, overhead_s: float, sched_s: float, workers: int) -> float:
    """Campaign wall time on `workers` workers: the tasks run in waves, each task costing its own
    compute plus the engine's overhead per task; the scheduler hands tasks out one at a time at
    sched_s each, which bounds the rate for a large cluster."""
    import math

    return max(math.ceil(n_tasks / workers) * (task_s + overhead_s), n_tasks * sched_s)


def ten_thousand(args) -> dict:
    """10,000 runs of `--duration` s (passive + afsmc) through the engine, measured once."""
    import math

    import numpy as np
    from distributed import Client

    from studies.campaign import engine
    from studies.campaign.spec import parse_spec

    chunk = args.chunk if args.chunk != 8 else 32  # 8 is the small bench's default
    spec = parse_spec(SPEC.format(samples=5000, chunk=chunk, duration=args.duration))
    out_json = args.out or str(ROOT / "bench" / "campaign_10k.json")
    res: dict = {"samples": spec.samples, "runs": spec.samples * len(spec.controllers), "duration_s": spec.duration_s,
                 "chunk_samples": spec.chunk_samples, "workers": args.workers, "cpus": os.cpu_count(),
                 "loadavg_start": os.getloadavg()}
    tmp = Path(tempfile.mkdtemp(prefix="afsmc-bench-10k-"))
    cluster = engine.start_local_cluster(args.workers)
    with Client(cluster) as client:
        t0 = time.perf_counter()
        s = engine.run_campaign(spec, tmp / "run", client=client, progress=False, log=lambda m: None)
        res["wall_s"] = time.perf_counter() - t0  # warm-up plugin included
        res["compute_s"] = s["compute_s"]  # first submit to last chunk written
        res["loadavg_end"] = os.getloadavg()
        m = 2000
        t1 = time.perf_counter()
        client.gather(client.map(lambda i: i, range(m), pure=False))
        res["scheduler_task_overhead_s"] = (time.perf_counter() - t1) / m
    cluster.close()
    rows = engine.load_results(tmp / "run")
    res["rows"] = rows.num_rows
    res["diverged"] = int(np.sum(rows.column("diverged").to_numpy(zero_copy_only=False)))
    el, cpu = np.array(s["task_elapsed_s"]), np.array(s["task_cpu_s"])
    n_tasks = len(el)
    res["tasks"] = n_tasks
    res["task_s_mean"] = float(el.mean())
    res["task_cpu_s_mean"] = float(cpu.mean())
    res["cpu_s_total"] = float(cpu.sum())
    res["cpu_s_per_run"] = float(cpu.sum() / res["runs"])
    res["runs_per_s"] = res["runs"] / res["compute_s"]
    res["cores_obtained"] = float(cpu.sum() / res["compute_s"])
    # what a task costs the engine beyond its own compute (scheduling, transfer, the Parquet write)
    res["overhead_per_task_s"] = (res["compute_s"] * args.workers - float(el.sum())) / n_tasks
    # projections use the task's CPU time: on an idle worker a task's wall time is its CPU time
    # (the measured wall time here is inflated by the machine's other load)
    ovh = max(res["overhead_per_task_s"], res["scheduler_task_overhead_s"])
    res["projection_s"] = {str(w): projection(n_tasks, res["task_cpu_s_mean"], ovh, res["scheduler_task_overhead_s"], w)
                           for w in (1, 2, 4, 16, 128, 1000)}
    # a 1000-worker cluster stays busy while the scheduler hands out 1000 tasks in less than one
    # task's duration; 10x headroom. In samples per task at this spec's cost per sample:
    t_min = 1000 * res["scheduler_task_overhead_s"]
    per_sample_cpu = res["cpu_s_total"] / spec.samples
    res["task_s_for_1000_workers"] = 10 * t_min
    res["chunk_samples_for_1000_workers"] = math.ceil(10 * t_min / per_sample_cpu)
    text = dumps_strict(res, indent=2)
    print(text)
    Path(out_json).write_text(text + "\n")
    return res


if __name__ == "__main__":
    main()
