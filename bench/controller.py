"""Cost of one 4-corner controller sample (`python -m bench.controller`), printed as JSON.

Times `reference.step_kernel` inside an njit driver loop (what the fused closed loop pays, no Python
overhead) for afsmc, smc and the 625-rule brute-force afsmc, and `force_loop.step_inner` for
afsmc-eq (the default controller: the AFSMC law, its equivalent control and the inner force
loop, shipped gains); then the memory length L sweep used to choose the default: ns per step and
the measured GL truncation error (relative error of the bounded-memory frequency response against
the infinite-memory GL one, docs/controller.md).

`--baseline-root DIR` (a checkout of another commit) instead measures the step costs only, in
subprocesses alternating between this checkout and DIR (`--ab-rounds` each), both running this
file's drivers against their own firmware_model, so before and after share the machine's load:
best and median ns per step of each, the ratio of the bests, the load average of every run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from numba import njit

from firmware_model import reference as ref
from firmware_model.config import ControllerConfig
from firmware_model.fractional import binomial_weights
from firmware_model.force_loop import step_inner
from firmware_model.gains import default_gains


@njit(cache=True)
def drive(kind, sensors_seq, gains, cfg, gl_w, state, hist, pos, u, diag):
    acc = 0.0
    for k in range(sensors_seq.shape[0]):
        ref.step_kernel(kind, sensors_seq[k], gains, cfg, gl_w, state, hist, pos, u, diag)
        acc += u[0]
    return acc


@njit(cache=True)
def drive_inner(seq, kind, ideal, gains, cfg, state, extra, law, law_state, law_scratch, fd_buf, ig, icfg, gl_w, istate,
                hist, pos, scratch, u, diag):
    acc = 0.0
    for k in range(seq.shape[0]):
        step_inner(kind, ideal, seq[k], gains, cfg, state, extra, law, law_state, law_scratch, fd_buf, ig, icfg, gl_w,
                   istate, hist, pos, scratch, u, diag)
        acc += u[0]
    return acc


def sensor_sequence(n: int, seed: int = 0) -> np.ndarray:
    """Plausible corner signals: body 1.2 Hz, wheel 11 Hz, noise; force about 500 N."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 1e-3
    seq = np.zeros((n, 4, 5))
    for c in range(4):
        ph = rng.uniform(0, 2 * np.pi, 3)
        w1, w2 = 2 * np.pi * 1.2, 2 * np.pi * 11.0
        seq[:, c, 0] = 0.02 * np.sin(w1 * t + ph[0])
        seq[:, c, 1] = 0.02 * w1 * np.cos(w1 * t + ph[0])
        seq[:, c, 2] = 0.01 * np.sin(w2 * t + ph[1])
        seq[:, c, 3] = 0.01 * w2 * np.cos(w2 * t + ph[1])
        seq[:, c, 4] = 500.0 * np.sin(w1 * t + ph[2]) + rng.normal(0, 5.0, n)
    return seq


def time_kind(kind: str, memory_len: int, n_steps: int, repeats: int, cpu: bool = False) -> float:
    """Best-of-`repeats` ns per 4-corner step (wall, or thread CPU time)."""
    gains = default_gains("smc" if kind == "smc" else "afsmc")
    ctrl = ref.ReferenceController(gains, kind=kind, config=ControllerConfig(memory_len=memory_len))
    seq = sensor_sequence(n_steps)
    u = np.zeros(4)
    diag = np.zeros((4, ref.N_DIAG))
    drive(ctrl.kind_code, seq[:10], *ctrl.kernel_args(), u, diag)  # compile / warm
    return _best(lambda: drive(ctrl.kind_code, seq, *ctrl.kernel_args(), u, diag), ctrl.reset, n_steps, repeats, cpu)


def _best(run, reset, n_steps: int, repeats: int, cpu: bool) -> float:
    """Best-of-`repeats` ns per step of `run`, wall clock or (cpu) this thread's CPU time."""
    clock = time.thread_time if cpu else time.perf_counter
    best = np.inf
    for _ in range(repeats):
        reset()
        t0 = clock()
        run()
        best = min(best, clock() - t0)
    return best / n_steps * 1e9


def time_force(name: str, n_steps: int, repeats: int, cpu: bool = False) -> float:
    """Best-of-`repeats` ns per 4-corner step of an inner-loop controller (registry name, shipped gains)."""
    from closedloop.registry import make_controller

    ctrl = make_controller(name)
    base = sensor_sequence(n_steps)
    seq = np.zeros((n_steps, 4, 7))
    seq[:, :, :5] = base
    seq[:, :, 5] = 2e6 * np.tanh(base[:, :, 4] / 1000.0)  # load pressure PL, Pa
    seq[:, :, 6] = 1e-4 * np.sin(np.arange(n_steps) * 2e-3)[:, None]  # spool position, m
    u = np.zeros(4)
    diag = np.zeros((4, ref.N_DIAG))
    drive_inner(seq[:10], *ctrl.kernel_args(), u, diag)
    return _best(lambda: drive_inner(seq, *ctrl.kernel_args(), u, diag), ctrl.reset, n_steps, repeats, cpu)


def step_times(n_steps: int, repeats: int) -> dict:
    """ns per 4-corner step: afsmc, smc, passive (reference kernel, default L) and afsmc-eq, wall
    clock, and thread CPU time under "<kind>_cpu" (measured in separate runs)."""
    default_l = ControllerConfig().memory_len
    out = {}
    for cpu in (False, True):
        tag = "_cpu" if cpu else ""
        for k in ("afsmc", "smc", "passive"):
            out[k + tag] = time_kind(k, default_l, n_steps, repeats, cpu)
        out["afsmc-eq" + tag] = time_force("afsmc-eq", n_steps, repeats, cpu)
    return out


def compare_roots(baseline: Path, n_steps: int, repeats: int, rounds: int) -> dict:
    """step_times in subprocesses, alternating this checkout and `baseline` (module docstring)."""
    from bench.perf import child_env, load

    import tempfile

    this = Path(__file__).resolve().parents[1]
    # This file, copied under its own module name and path: numba caches its drivers per source
    # path, so the copy's cache entries (compiled against each root's firmware_model, in each
    # root's cache folder) never mix with this module's.
    folder = Path(tempfile.gettempdir()) / "afsmc_bench_controller_ab"
    folder.mkdir(exist_ok=True)
    copy = folder / "bench_controller_ab.py"
    text = Path(__file__).read_text()
    if not copy.is_file() or copy.read_text() != text:
        copy.write_text(text)
    code = (f"import json, sys; sys.path.insert(0, {str(folder)!r}); import bench_controller_ab as m; "
            f"print(json.dumps(m.step_times({n_steps}, {repeats})))")
    runs: dict = {"this": [], "baseline": []}
    for _ in range(rounds):
        for label, root in (("this", this), ("baseline", baseline.resolve())):
            proc = subprocess.run([sys.executable, "-c", code], cwd=root, env=child_env(root), capture_output=True,
                                  text=True, check=False)
            if proc.returncode != 0:
                raise RuntimeError(f"{root}: {proc.stderr[-600:]}")
            runs[label].append({"ns_per_step": json.loads(proc.stdout.strip().splitlines()[-1]), "load_1min": load()})
    out: dict = {"roots": {"this": str(this), "baseline": str(baseline.resolve())}, "rounds": rounds, "runs": runs,
                 "best_ns_per_step": {}, "median_ns_per_step": {}, "baseline_over_this": {}}
    for label in runs:
        kinds = runs[label][0]["ns_per_step"]
        out["best_ns_per_step"][label] = {k: min(r["ns_per_step"][k] for r in runs[label]) for k in kinds}
        out["median_ns_per_step"][label] = {k: float(np.median([r["ns_per_step"][k] for r in runs[label]])) for k in kinds}
    for k, v in out["best_ns_per_step"]["this"].items():
        out["baseline_over_this"][k] = out["best_ns_per_step"]["baseline"][k] / v
    out["load_1min_runs"] = [r["load_1min"] for label in runs for r in runs[label]]
    out["cpu_count"] = os.cpu_count()
    return out


def truncation_error(order: float, memory_len: int, freq_hz: float, h_s: float = 1e-3) -> float:
    """|H_L - H_inf| / |H_inf| at freq_hz; H_inf = ((1 - z) / h)^a is the full-memory GL."""
    z = np.exp(-1j * 2 * np.pi * freq_hz * h_s)
    w = binomial_weights(order, memory_len) * h_s ** (-order)
    h_l = np.sum(w * z ** np.arange(memory_len))
    h_inf = ((1 - z) / h_s) ** order
    return float(abs(h_l - h_inf) / abs(h_inf))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--sweep", type=int, nargs="*", default=[64, 128, 256, 512, 1024, 2048, 4096])
    ap.add_argument("--baseline-root", type=Path, default=None, help="another checkout: before/after step costs only")
    ap.add_argument("--ab-rounds", type=int, default=3, help="subprocess runs of each checkout (--baseline-root)")
    args = ap.parse_args(argv)
    if args.baseline_root is not None:
        print(json.dumps(compare_roots(args.baseline_root, args.steps, args.repeats, args.ab_rounds), indent=2))
        return
    default_l = ControllerConfig().memory_len
    ns = {k: time_kind(k, default_l, args.steps, args.repeats) for k in ("afsmc", "smc", "afsmc-brute", "passive")}
    ns["afsmc-eq"] = time_force("afsmc-eq", args.steps, args.repeats)
    sweep = []
    for n_mem in args.sweep:
        ns_step = time_kind("afsmc", n_mem, args.steps // 2, args.repeats)
        row = {"L": n_mem, "memory_s": n_mem * 1e-3, "afsmc_ns_per_step": ns_step}
        for order in (-0.88, -0.47, 0.3, 0.75, 0.97):
            for f in (1.0, 11.0):
                row[f"rel_err_a{order:+.2f}_{f:g}Hz"] = truncation_error(order, n_mem, f)
        sweep.append(row)
    print(json.dumps({
        "memory_len": default_l,
        "ns_per_step": ns,
        "brute_over_factorised": ns["afsmc-brute"] / ns["afsmc"],
        "memory_sweep": sweep,
    }, indent=2))


if __name__ == "__main__":
    main()
