"""Speed and timing of the HIL (`python -m bench.hil`), printed as JSON.

Per transport (python-can's in-process `virtual` bus with the ECU in a thread; `udp` multicast
between two processes inside a private network namespace):

- lockstep: plant samples per second of a full session (frames, E2E, both nodes, logs in three
  formats), and its ratio to the baseline measured in the same run: the offline fused loop
  (`run_closed_loop(..., can_quantization=True)`, same controller, same road, same length);
- real-time: a paced 1 kHz session (`--seconds`, default 10; 60 for the full run): deadline
  misses, round-trip latency p50 / p99 / p99.9, tick lateness (jitter), overruns, failsafe entries;
  before it, `machine_floor`: bench.rt_probe on the node CPUs under the same load (`--probe-s`),
  the stalls that no node on this machine could avoid.

The load average is recorded: these are wall-clock numbers, and on a shared machine the other
processes' load is part of them.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from afsmc_common.outputs import dumps_strict

UDP_BUS = "udp:239.74.163.2"


def _offline_rate(controller: str, duration_s: float) -> float:
    from closedloop.loop import run_closed_loop
    from plant.params import VehicleParams
    from plant.sim import make_excitation

    v = VehicleParams()
    exc = make_excitation("iso8608:C", None, duration_s=duration_s, speed_mps=20.0, seed=0, vehicle=v)
    run_closed_loop(v, exc, controller, can_quantization=True)  # compile / load the kernel
    best = float("inf")
    for _ in range(3):
        t = time.perf_counter()
        run_closed_loop(v, exc, controller, can_quantization=True)
        best = min(best, time.perf_counter() - t)
    return exc.n_sub_steps // 10 / best


def _session(bus: str, mode: str, duration_s: float, controller: str, rt_priority=None, cpus=None,
             log_flush_ms=None, spin: bool = True) -> dict:
    from hil.session import SessionConfig, run_session

    rt = mode == "realtime"
    load = os.getloadavg()[0]
    steal0 = _steal_ms()
    # Pinned only under SCHED_FIFO: a normally scheduled node pinned to one core of a loaded
    # machine gets that core's share only (measured: > 99 % misses, the plant falls behind).
    with tempfile.TemporaryDirectory() as tmp:
        res = run_session(SessionConfig(controller=controller, mode=mode, bus=bus, duration_s=duration_s,
                                        out_dir=Path(tmp) / "s", rt_priority=rt_priority if rt else None,
                                        cpus=cpus if rt and rt_priority is not None else None, spin=spin,
                                        **({} if log_flush_ms is None else {"log_flush_ms": log_flush_ms})))
    steal1 = _steal_ms()
    p = res.summary["plant"]
    e = res.ecu_report or {}
    return {
        "load_average_1min": [load, os.getloadavg()[0]],
        "steal_ms_per_cpu": [round(b - a, 1) for a, b in zip(steal0, steal1)],
        "samples": p["samples"], "wall_s": p["wall_s"], "samples_per_s": p["samples_per_s"], "ecu": res.ecu_placement,
        "misses": p["misses"], "miss_percent": 100.0 * p["misses"] / max(1, p["samples"]),
        "rtt_us": p["rtt_us"], "lateness_us": p["lateness_us"], "overruns": p["overruns"],
        "plant_failsafe_entries": p["failsafe"]["entries"],
        "ecu_failsafe_entries": e.get("failsafe", {}).get("entries"), "ecu_stale_cycles": e.get("stale_cycles"),
        "ecu_exec_time_us": e.get("exec_time_us"),
    }


def _steal_ms() -> list[float]:
    """Time the hypervisor took each CPU away from this VM so far (/proc/stat 'steal'), ms: a
    descheduled vCPU stalls even a SCHED_FIFO thread."""
    out = []
    try:
        tick_ms = 1000.0 / os.sysconf("SC_CLK_TCK")
        for line in Path("/proc/stat").read_text().splitlines():
            f = line.split()
            if f[0].startswith("cpu") and f[0] != "cpu":
                out.append(int(f[8]) * tick_ms)
    except (OSError, ValueError, IndexError):
        pass
    return out


class _Busy:
    """One busy background process (`python -c 'while 1: pass'`) pinned to one CPU."""

    def __init__(self, cpu: int | None):
        self.proc = None
        if cpu is not None:
            self.proc = subprocess.Popen([sys.executable, "-c", "while 1: pass"])
            os.sched_setaffinity(self.proc.pid, {cpu})

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self.proc is not None:
            self.proc.kill()  # the one process this bench started
            self.proc.wait()


def _cases(args) -> list[tuple[str, int | None, int | None]]:
    """(label, rt priority, busy cpu) of the real-time runs."""
    if not args.matrix:
        return [("realtime", args.rt_priority, args.busy_cpu)]
    prio = args.rt_priority or 20
    cases = [("normal, idle", None, None), ("normal, 1 busy", None, args.busy_cpu_m),
             (f"fifo {prio}, idle", prio, None), (f"fifo {prio}, 1 busy", prio, args.busy_cpu_m)]
    if args.cases:
        keep = args.cases.split(";")
        cases = [c for c in cases if c[0] in keep]
    return cases


def _transport(bus: str, args) -> dict:
    _session(bus, "lockstep", 0.05, args.controller)  # first session: kernels, imports, ECU start-up
    flushes = args.log_flush_ms or [None]
    out = {}
    for flush_ms in flushes:
        key = "lockstep" if not args.log_flush_ms else f"lockstep, log flush {flush_ms:g} ms"
        out[key] = _session(bus, "lockstep", args.lockstep_s, args.controller, log_flush_ms=flush_ms)
    if args.seconds > 0:
        for rep in range(args.repeat):
            for label, prio, busy in _cases(args):
                for flush_ms in flushes:  # interleaved: each value sees the same machine
                    for spin in args.spin:
                        with _Busy(busy):
                            floor = _machine_floor(args.probe_s, args.cpus, prio)
                            r = _session(bus, "realtime", args.seconds, args.controller, prio, args.cpus, flush_ms,
                                         spin)
                        r["machine_floor"] = floor
                        r["rt_priority"], r["busy_cpu"], r["cpus"], r["log_flush_ms"] = prio, busy, args.cpus, flush_ms
                        r["spin"] = spin
                        key = "realtime" if not args.matrix else f"realtime: {label}"
                        if args.log_flush_ms:
                            key += f", log flush {flush_ms:g} ms"
                        if len(args.spin) > 1:
                            key += ", spin" if spin else ", no spin"
                        if args.repeat > 1:
                            key += f", run {rep + 1}"
                        out[key] = r
    return out


def _machine_floor(seconds: float, cpus, prio) -> dict | None:
    """bench.rt_probe on each node CPU at once, right before a real-time cell and under its load:
    the stalls a node there cannot avoid (None when `seconds` is 0 or the nodes are not pinned)."""
    if not seconds or cpus is None:
        return None
    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=str(root))
    procs = {cpu: subprocess.Popen([sys.executable, "-m", "bench.rt_probe", str(cpu), str(seconds), str(prio or 0)],
                                   stdout=subprocess.PIPE, text=True, cwd=root, env=env) for cpu in cpus}
    out = {}
    for cpu, p in procs.items():
        text, _ = p.communicate()
        out[f"cpu{cpu}"] = json.loads(text) if p.returncode == 0 else {"error": p.returncode}
    return out


def _udp_in_netns(args, argv_extra) -> dict:
    from hil.bus import netns_available, netns_command

    ok, why = netns_available()
    if not ok:
        return {"skipped": why}
    root = Path(__file__).resolve().parents[1]
    argv = [sys.executable, "-m", "bench.hil", "--inner-udp", *argv_extra]
    env = dict(os.environ, PYTHONPATH=str(root))
    r = subprocess.run(netns_command(argv), capture_output=True, text=True, cwd=root, env=env)
    if r.returncode != 0:
        return {"error": (r.stderr or r.stdout).strip().splitlines()[-1:]}
    return json.loads(r.stdout)


def _floats(text):
    return [float(v) for v in text.split(",")]


def _spins(text):
    vals = {"on": True, "off": False}
    try:
        return [vals[v] for v in text.split(",")]
    except KeyError:
        raise argparse.ArgumentTypeError(f"--spin {text!r}: on, off or on,off") from None


def _cpus(text):
    if text in (None, "", "none"):
        return None
    a, b = text.split(",")
    return (int(a), int(b))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.hil", description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="real-time run per case, s (default 10; 60 to measure)")
    ap.add_argument("--lockstep-s", type=float, default=5.0, help="simulated length of the lockstep runs, s")
    ap.add_argument("--controller", default="afsmc")
    ap.add_argument("--transports", default="virtual,udp")
    ap.add_argument("--rt-priority", type=int, default=None,
                    help="SCHED_FIFO priority for the real-time runs (root); default: normal scheduling")
    ap.add_argument("--cpus", default="0,1" if (os.cpu_count() or 1) >= 2 else "none",
                    help="PLANT,ECU CPUs the real-time nodes are pinned to (default 0,1; 'none': not pinned)")
    ap.add_argument("--busy-cpu", type=int, default=None,
                    help="run one busy background process pinned to this CPU during the real-time run")
    ap.add_argument("--matrix", action="store_true",
                    help="four real-time runs per transport: normal / SCHED_FIFO x idle / one busy process")
    ap.add_argument("--log-flush-ms", type=_floats, default=None, metavar="MS[,MS...]",
                    help="real-time runs with each of these log flush periods, interleaved (0: logs written at "
                         "exit only); default: the session's default")
    ap.add_argument("--repeat", type=int, default=1, help="real-time runs of every case, interleaved")
    ap.add_argument("--spin", type=_spins, default=[True], metavar="on|off|on,off",
                    help="real-time runs with the nodes' busy-polling on, off, or both interleaved (default on; "
                         "it applies to SCHED_FIFO nodes on udp only)")
    ap.add_argument("--probe-s", type=float, default=None,
                    help="before each real-time run, bench.rt_probe on the node CPUs for this long, s (the "
                         "machine's own stalls; default: the run's length, at most 20 s; 0: none)")
    ap.add_argument("--cases", default=None, help=argparse.SUPPRESS)  # with --matrix: labels to run, ';'-separated
    ap.add_argument("--busy-cpu-m", type=int, default=1, help=argparse.SUPPRESS)
    ap.add_argument("--inner-udp", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    args.cpus = _cpus(args.cpus)
    if args.probe_s is None:
        args.probe_s = min(args.seconds, 20.0)
    if args.inner_udp:
        print(dumps_strict(_transport(UDP_BUS, args)))
        return 0
    load0 = os.getloadavg()
    base = _offline_rate(args.controller, args.lockstep_s)
    out = {"bench": "hil", "python": platform.python_version(), "cpus": os.cpu_count(),
           "controller": args.controller, "rt_priority": args.rt_priority, "pinned_cpus": args.cpus,
           "lockstep_s": args.lockstep_s, "realtime_s": args.seconds,
           "note": "wall-clock numbers on a shared machine: the load average is part of each; pessimistic",
           "baseline_offline_fused_samples_per_s": base, "transports": {}}
    extra = [a for a in (argv if argv is not None else sys.argv[1:]) if a != "--inner-udp"]
    for t in args.transports.split(","):
        if t == "virtual":
            res = _transport("virtual:bench", args)
        elif t == "udp":
            res = _udp_in_netns(args, extra)
        else:
            raise SystemExit(f"unknown transport {t!r} (virtual, udp)")
        for key in res:
            if key.startswith("lockstep"):
                res[key]["ratio_vs_offline"] = res[key]["samples_per_s"] / base
        out["transports"][t] = res
    out["load_average_1min"] = [load0[0], os.getloadavg()[0]]
    print(dumps_strict(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
