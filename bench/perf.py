"""The speed figures of issue 15 in one run (`python -m bench.perf`), printed as one JSON object.

    python -m bench.perf [--repeat 3] [--baseline-root DIR] [--compare LABEL=DIR ...] [--only SECTIONS]
                         [--latency-only] [--skip-cli] [--out FILE]

The machine is shared (2 cores, other jobs), so every figure carries the 1-min load average read
next to it, and both wall and CPU time: CPU time (thread time for one-core figures, process or
child CPU for the rest) is the part another process's load inflates least (it still pays for
cache and frequency effects). Each figure is the best of `--repeat` after a warm-up (compile).
Ratios compare numbers taken in this same run.

- `plant`: `plant.sim.simulate` of a 10 s actuated run (bench.sim's sine roads and valve
  command, outputs recorded every sample) and the same sub-steps through `model.advance` alone.
- `controller`: `reference.step_kernel`, 4 corners, AFSMC, in an njit loop (bench.controller);
  with `--baseline-root`, also `bench.controller.compare_roots`: afsmc, smc, passive and afsmc-eq
  per step in subprocesses alternating between this checkout and the baseline (`--repeat` each).
- `closed_loop`: `closedloop.loop.run_closed_loop` of 10 s on iso8608:C at 20 m/s (excitation
  built outside the timing), float `afsmc` and `afsmc-force`, one core.
- `batch`: `evaluate_batch` of 8 AFSMC runs (one gain set, 8 road seeds, 10 s; the roads stacked
  once as the tuner does, and `_list`: stacked at each call) with numba's
  threads at the machine's count and at 1 (serial), in simulated s per wall s and as a ratio.
- `roads`: `plant.roads.road_tables` of iso8608:C for 300 s at the half-sub-step rate, against
  the four-pass form it replaced (rebuilt here from the module's per-track kernel, the same bits).
- `cli` (subprocess, warm cache, `afsmc` = `afsmc_cli.main.main` with PYTHONPATH=root):
  `simulate --duration 300` minus `--duration 10` for passive and afsmc (what a user waits per
  simulated second: 290 s / the difference), `simulate --duration 0.1` and `--help` wall time.
  With `--baseline-root` (an unmodified checkout of the base commit) the same commands run there
  too, interleaved with ours, so before and after share the machine's load. Each command runs
  `--repeat` times: best and median of wall and of child CPU, the load average of every run.
- `startup` (subprocess, warm cache, each root): where `simulate --duration 0.1 --json` spends
  its time: `python -X importtime` of the imports it makes (cumulative, the heavy packages) and
  the phases timed in the process (parser, imports, numba's first call of a cached kernel, the
  smallest one: numba's own set-up, which imports scipy.linalg for its BLAS check; excitation;
  the loop's first call, which loads its cached kernels; the metrics), wall and process CPU,
  median of `--repeat`.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def load() -> float:
    return round(os.getloadavg()[0], 2)


def best_of(fn, repeat: int, clock=time.thread_time) -> dict:
    wall, cpu = math.inf, math.inf
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), clock()
        fn()
        cpu = min(cpu, clock() - c0)
        wall = min(wall, time.perf_counter() - w0)
    return {"wall_s": wall, "cpu_s": cpu, "load_1min": load()}


def plant_figures(repeat: int) -> dict:
    from bench.sim import DT_SUB, DURATION, _advance_only, excitation, valve
    from plant import model
    from plant.params import VehicleParams
    from plant.sim import simulate

    v = VehicleParams()
    ex = excitation(DURATION)
    n = int(round(DURATION / 1e-3))
    u = valve(n)
    n_sub = 10
    simulate(v, excitation(0.01), u_v=u[:10])
    out = {}
    r = best_of(lambda: simulate(v, ex, u_v=u), repeat)
    out["simulate_actuated"] = {**r, "real_time_factor": DURATION / r["wall_s"], "real_time_factor_cpu": DURATION / r["cpu_s"],
                                "ns_per_substep_cpu": r["cpu_s"] / (n * n_sub) * 1e9}
    p = v.to_array()
    work = model.new_work()

    def kernel():
        x = np.zeros(model.N_X)
        _advance_only(x, u, ex.road_m, ex.road_rate_mps, ex.torque_nm, p, True, n_sub, work)

    kernel()
    r = best_of(kernel, repeat)
    out["advance_only_actuated"] = {**r, "real_time_factor": DURATION / r["wall_s"], "real_time_factor_cpu": DURATION / r["cpu_s"],
                                    "ns_per_substep_cpu": r["cpu_s"] / (n * n_sub) * 1e9}
    return out


def controller_figures(repeat: int) -> dict:
    from bench.controller import drive, sensor_sequence
    from firmware_model import reference as ref
    from firmware_model.config import ControllerConfig
    from firmware_model.gains import default_gains

    ctrl = ref.ReferenceController(default_gains("afsmc"), kind="afsmc", config=ControllerConfig())
    seq = sensor_sequence(20000)
    u = np.zeros(4)
    diag = np.zeros((4, ref.N_DIAG))
    drive(ctrl.kind_code, seq[:10], *ctrl.kernel_args(), u, diag)

    def run():
        ctrl.reset()
        drive(ctrl.kind_code, seq, *ctrl.kernel_args(), u, diag)

    r = best_of(run, repeat)
    return {"afsmc_step": {**r, "us_per_step": r["wall_s"] / seq.shape[0] * 1e6, "us_per_step_cpu": r["cpu_s"] / seq.shape[0] * 1e6}}


def closed_loop_figures(repeat: int) -> dict:
    from closedloop.loop import run_closed_loop
    from closedloop.registry import resolve_gains
    from plant.params import VehicleParams
    from plant.sim import make_excitation

    v = VehicleParams()
    ex = make_excitation("iso8608:C", None, duration_s=10.0, speed_mps=20.0, seed=0, vehicle=v)
    short = make_excitation("iso8608:C", None, duration_s=0.05, speed_mps=20.0, seed=0, vehicle=v)
    out = {}
    for name in ("passive", "afsmc", "afsmc-force"):
        g = resolve_gains(name, None)
        run_closed_loop(v, short, name, gains=g)
        r = best_of(lambda: run_closed_loop(v, ex, name, gains=g), repeat)
        out[name] = {**r, "real_time_factor": 10.0 / r["wall_s"], "real_time_factor_cpu": 10.0 / r["cpu_s"]}
    return out


def batch_figures(repeat: int) -> dict:
    import numba

    from closedloop.evaluate import evaluate_batch, stack_excitations
    from firmware_model.gains import default_gains
    from plant.params import VehicleParams
    from plant.sim import make_excitation

    v = VehicleParams()
    excs = [make_excitation("iso8608:C", None, duration_s=10.0, speed_mps=20.0, seed=s, vehicle=v) for s in range(8)]
    # As the tuner calls it (its RoadSet stacks the roads once), and with a list stacked per call.
    stacked = stack_excitations(excs)
    g = default_gains("afsmc")
    evaluate_batch(v, excs[:2], "afsmc", g)
    threads = numba.config.NUMBA_NUM_THREADS
    res = {}
    for suffix, arg in (("", stacked), ("_list", excs)):
        for label, n_threads in (("parallel", threads), ("serial", 1)):
            numba.set_num_threads(n_threads)
            r = best_of(lambda: evaluate_batch(v, arg, "afsmc", g), repeat, clock=time.process_time)
            res[label + suffix] = {**r, "threads": n_threads, "simulated_s_per_wall_s": 80.0 / r["wall_s"]}
        res["speedup_vs_serial" + suffix] = res["serial" + suffix]["wall_s"] / res["parallel" + suffix]["wall_s"]
    numba.set_num_threads(threads)
    return res


def road_figures(repeat: int) -> dict:
    from plant import roads
    from plant.params import VehicleParams
    from plant.sim import Excitation

    wb = VehicleParams().wheelbase_m
    t = Excitation.grid(300.0, 1e-4)

    def four_pass():
        road = roads.parse_road("iso8608:C")
        parts = roads._stochastic(road, 0)
        road_m, rate = np.zeros((t.size, 4)), np.zeros((t.size, 4))
        x_front = 20.0 * t
        for x, (left, right) in ((x_front, (0, 1)), (x_front - wb, (3, 2))):
            h, slope = roads._track(road, x, parts)
            road_m[:, left], road_m[:, right] = h[0], h[1]
            rate[:, left], rate[:, right] = 20.0 * slope[0], 20.0 * slope[1]
        return road_m, rate

    def fused():
        return roads.road_tables("iso8608:C", t, speed_mps=20.0, wheelbase_m=wb, seed=0)

    a, b = fused(), four_pass()
    same = bool(np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1]))
    rf = best_of(fused, repeat)
    r4 = best_of(four_pass, repeat)
    return {"rows": int(t.size), "bit_identical": same, "fused": rf, "four_pass": r4,
            "speedup_cpu": r4["cpu_s"] / rf["cpu_s"], "fused_ns_per_row_cpu": rf["cpu_s"] / t.size * 1e9}


def child_env(root: Path) -> dict:
    """The environment of a subprocess run in `root`: its own sources on the path and no numba
    cache folder inherited from this process (_afsmc_cache sets NUMBA_CACHE_DIR, marked, when
    this process imports a package; a baseline checkout predates the mark and would take it for
    the user's choice)."""
    env = dict(os.environ, PYTHONPATH=str(root))
    auto = env.pop("AFSMC_NUMBA_CACHE_AUTO", None)
    if auto is not None and env.get("NUMBA_CACHE_DIR") == auto:
        del env["NUMBA_CACHE_DIR"]
    return env


def cli_module(root: Path) -> str:
    """The module of the `afsmc` entry point in a checkout (hil.cli before the issue-11 layout)."""
    return "afsmc_cli.main" if (root / "afsmc_cli" / "main.py").is_file() else "hil.cli"


def run_cli(root: Path, args: list[str], code: str | None = None, env_extra: dict | None = None) -> dict:
    """`afsmc ARGS` in `root` (or `python -c code`), with `env_extra` set in its environment: wall,
    child CPU, load average."""
    env = {**child_env(root), **(env_extra or {})}
    code = code or f"import sys; from {cli_module(root)} import main; sys.exit(main())"
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    w0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", code, *args], cwd=root, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - w0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise RuntimeError(f"{root}: afsmc {' '.join(args)} failed: {proc.stderr[-400:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"wall_s": wall, "cpu_s": cpu, "load_1min": load()}


def summarise(runs: list[dict]) -> dict:
    """Best and median wall and CPU of repeated runs, with the load average next to each run."""
    walls = sorted(r["wall_s"] for r in runs)
    cpus = sorted(r["cpu_s"] for r in runs)
    best = min(runs, key=lambda r: r["wall_s"])
    return {"wall_s": walls[0], "wall_median_s": float(np.median(walls)), "cpu_s": cpus[0],
            "cpu_median_s": float(np.median(cpus)), "load_1min": best["load_1min"],
            "runs": [{k: round(v, 4) for k, v in r.items()} for r in runs]}


def cli_figures(roots: dict[str, Path], repeat: int, throughput: bool = True) -> dict:
    cases = {
        "help": ["--help"],
        "simulate_0.1": ["simulate", "--duration", "0.1", "--json"],
        "simulate_0.1_afsmc": ["simulate", "--controller", "afsmc", "--duration", "0.1", "--json"],
        "simulate_0.1_table": ["simulate", "--duration", "0.1"],
    }
    if throughput:
        for ctrl in ("passive", "afsmc"):
            for d in ("10", "300"):
                cases[f"{ctrl}_{d}"] = ["simulate", "--controller", ctrl, "--duration", d, "--json"]
    for root in roots.values():  # warm the numba cache and the OS page cache
        run_cli(root, cases["simulate_0.1"])
        run_cli(root, cases["simulate_0.1_afsmc"])
    runs: dict[str, dict[str, list]] = {label: {case: [] for case in cases} for label in roots}
    bare = []  # the interpreter alone (site, .pth files): the floor under every figure
    for _ in range(repeat):
        bare.append(run_cli(ROOT, [], code="pass"))
        for case, args in cases.items():
            for label, root in roots.items():  # interleaved: before and after see the same load
                runs[label][case].append(run_cli(root, args))
    out = {"python_c_pass": summarise(bare)}
    for label, r in runs.items():
        o = {case: summarise(v) for case, v in r.items()}
        for ctrl in ("passive", "afsmc") if throughput else ():
            dw = o[f"{ctrl}_300"]["wall_s"] - o[f"{ctrl}_10"]["wall_s"]
            dc = o[f"{ctrl}_300"]["cpu_s"] - o[f"{ctrl}_10"]["cpu_s"]
            o[f"{ctrl}_300_minus_10"] = {"wall_s": dw, "cpu_s": dc, "real_time_factor": 290.0 / dw,
                                         "real_time_factor_cpu": 290.0 / dc}
        out[label] = o
    for label in roots:
        if label != "this" and label in out:
            out[f"ratio_{label}_over_this"] = {
                case: {"wall": out[label][case]["wall_s"] / out["this"][case]["wall_s"],
                       "cpu": out[label][case]["cpu_s"] / out["this"][case]["cpu_s"]}
                for case in cases}
    return out


#: Modules whose cumulative import time the startup section reports.
HEAVY_IMPORTS = ("numpy", "numba", "scipy", "scipy.signal", "scipy.fft", "cantools", "can", "rich", "matplotlib",
                 "closedloop.loop", "closedloop.registry", "plant.metrics", "plant.comfort", "plant.roads",
                 "canframes", "afsmc_cli.main")

#: Runs `simulate --duration 0.1 --json` in phases (as afsmc_cli.main does it) and prints their
#: wall and process CPU times as JSON.
_PHASES = r"""
import json, sys, time
t = [(time.perf_counter(), time.process_time())]
def mark(): t.append((time.perf_counter(), time.process_time()))
from afsmc_cli import main as cli
args = cli.build_parser().parse_args(["simulate", "--duration", "0.1", "--json"]); mark()
from closedloop.loop import run_closed_loop
from closedloop.registry import resolve_gains
from plant import metrics
from plant.comfort import comfort_metrics
import numpy as np
mark()
metrics.accumulate_costs(np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(metrics.N_ACC)); mark()
vehicle = cli.load_vehicle_arg(args.vehicle); exc = cli._excitation(args, vehicle); mark()
res = run_closed_loop(vehicle, exc, args.controller, gains=resolve_gains(args.controller, args.gains)); mark()
m = {**metrics.ride_metrics(res, vehicle), **comfort_metrics(res, vehicle)}; mark()
names = ["parser", "imports", "numba_first_call", "excitation", "closed_loop", "metrics"]
print(json.dumps({n: {"wall_s": t[i + 1][0] - t[i][0], "cpu_s": t[i + 1][1] - t[i][1]} for i, n in enumerate(names)}))
"""


def import_times(root: Path, code: str) -> dict:
    """Cumulative import time (s) of HEAVY_IMPORTS in one `python -X importtime -c code`."""
    proc = subprocess.run([sys.executable, "-X", "importtime", "-c", code], cwd=root, env=child_env(root),
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{root}: {proc.stderr[-400:]}")
    out = {}
    for line in proc.stderr.splitlines():
        if not line.startswith("import time:") or "|" not in line:
            continue
        _, cum, name = (x.strip() for x in line[len("import time:"):].split("|"))
        if name in HEAVY_IMPORTS and cum.isdigit():
            out[name] = int(cum) * 1e-6
    return out


def startup_figures(roots: dict[str, Path], repeat: int) -> dict:
    out = {}
    for label, root in roots.items():
        run_cli(root, ["simulate", "--duration", "0.1", "--json"])  # warm
        phases, imports = [], []
        for _ in range(repeat):
            if cli_module(root) == "afsmc_cli.main":  # the phases script uses this layout's names
                proc = subprocess.run([sys.executable, "-c", _PHASES], cwd=root, env=child_env(root),
                                      capture_output=True, text=True)
                if proc.returncode != 0:
                    raise RuntimeError(f"{root}: {proc.stderr[-400:]}")
                phases.append(json.loads(proc.stdout.strip().splitlines()[-1]))
            imports.append(import_times(root, f"import sys; from {cli_module(root)} import main; "
                                              "sys.exit(main(['simulate', '--duration', '0.1', '--json']))"))
        names = sorted(set().union(*imports))
        out[label] = {"load_1min": load(),
                      "import_cumulative_s_median": {n: float(np.median([i.get(n, 0.0) for i in imports])) for n in names}}
        if phases:
            out[label]["phases_median"] = {n: {k: float(np.median([p[n][k] for p in phases])) for k in ("wall_s", "cpu_s")}
                                           for n in phases[0]}
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--baseline-root", type=Path, default=None, help="checkout of the base commit, for the CLI figures")
    ap.add_argument("--compare", action="append", default=[], metavar="LABEL=DIR",
                    help="another checkout for the CLI and startup figures, reported under LABEL; repeatable")
    ap.add_argument("--latency-only", action="store_true",
                    help="cli: only --help and the 0.1 s runs (not the 10 s / 300 s throughput pairs)")
    ap.add_argument("--skip-cli", action="store_true")
    ap.add_argument("--only", default=None,
                    help="comma-separated sections: plant, controller, closed_loop, batch, roads, cli, startup")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    sections = {"plant": plant_figures, "controller": controller_figures, "closed_loop": closed_loop_figures,
                "batch": batch_figures, "roads": road_figures}
    only = set(args.only.split(",")) if args.only else None
    out: dict = {"cpu_count": os.cpu_count(), "load_start": list(os.getloadavg())}
    for name, fn in sections.items():
        if only is None or name in only:
            out[name] = fn(args.repeat)
    if args.baseline_root and (only is None or "controller" in only):
        from bench.controller import compare_roots

        # before/after of the controller steps (afsmc, smc, passive, afsmc-eq), interleaved subprocesses
        out["controller"]["baseline_ab"] = compare_roots(args.baseline_root, 20000, args.repeat, args.repeat)
    roots = {"this": ROOT}
    if args.baseline_root:
        roots["baseline"] = args.baseline_root.resolve()
    for item in args.compare:
        label, _, folder = item.partition("=")
        roots[label] = Path(folder).resolve()
    if not args.skip_cli and (only is None or "cli" in only):
        out["cli"] = cli_figures(roots, args.repeat, throughput=not args.latency_only)
    if not args.skip_cli and (only is None or "startup" in only):
        out["startup"] = startup_figures(roots, args.repeat)
    out["load_end"] = list(os.getloadavg())
    text = json.dumps(out, indent=1)
    print(text)
    if args.out:
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
