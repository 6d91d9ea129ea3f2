"""Speed and timing of the HIL (`python -m bench.hil`), printed as JSON.

Per transport (python-can's in-process `virtual` bus with the ECU in a thread; `udp` multicast
between two processes inside a private network namespace):

- lockstep: plant samples per second of a full session (frames, E2E, both nodes, logs in three
  formats), and its ratio to the baseline measured in the same run: the offline fused loop
  (`run_closed_loop(..., can_quantization=True)`, same controller, same road, same length);
- real-time: a paced 1 kHz session (`--seconds`, default 10; 60 for the full run): deadline
  misses, round-trip latency p50 / p99 / p99.9, tick lateness (jitter), overruns, failsafe entries.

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


def _session(bus: str, mode: str, duration_s: float, controller: str, rt_priority=None) -> dict:
    from hil.session import SessionConfig, run_session

    with tempfile.TemporaryDirectory() as tmp:
        res = run_session(SessionConfig(controller=controller, mode=mode, bus=bus, duration_s=duration_s, out_dir=tmp,
                                        rt_priority=rt_priority if mode == "realtime" else None))
    p = res.summary["plant"]
    e = res.ecu_report or {}
    return {
        "samples": p["samples"], "wall_s": p["wall_s"], "samples_per_s": p["samples_per_s"], "ecu": res.ecu_placement,
        "misses": p["misses"], "rtt_us": p["rtt_us"], "lateness_us": p["lateness_us"], "overruns": p["overruns"],
        "plant_failsafe_entries": p["failsafe"]["entries"],
        "ecu_failsafe_entries": e.get("failsafe", {}).get("entries"), "ecu_stale_cycles": e.get("stale_cycles"),
        "ecu_exec_time_us": e.get("exec_time_us"),
    }


def _transport(bus: str, lockstep_s: float, realtime_s: float, controller: str, rt_priority=None) -> dict:
    _session(bus, "lockstep", 0.05, controller)  # first session: kernels, imports, ECU start-up
    return {"lockstep": _session(bus, "lockstep", lockstep_s, controller),
            "realtime": _session(bus, "realtime", realtime_s, controller, rt_priority) if realtime_s > 0 else None}


def _udp_in_netns(args) -> dict:
    from hil.bus import netns_available, netns_command

    ok, why = netns_available()
    if not ok:
        return {"skipped": why}
    root = Path(__file__).resolve().parents[1]
    argv = [sys.executable, "-m", "bench.hil", "--inner-udp", "--lockstep-s", repr(args.lockstep_s),
            "--seconds", repr(args.seconds), "--controller", args.controller]
    if args.rt_priority is not None:
        argv += ["--rt-priority", str(args.rt_priority)]
    env = dict(os.environ, PYTHONPATH=str(root))
    r = subprocess.run(netns_command(argv), capture_output=True, text=True, cwd=root, env=env)
    if r.returncode != 0:
        return {"error": (r.stderr or r.stdout).strip().splitlines()[-1:]}
    return json.loads(r.stdout)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.hil", description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="real-time run per transport, s (default 10)")
    ap.add_argument("--lockstep-s", type=float, default=5.0, help="simulated length of the lockstep runs, s")
    ap.add_argument("--controller", default="afsmc")
    ap.add_argument("--transports", default="virtual,udp")
    ap.add_argument("--rt-priority", type=int, default=None,
                    help="SCHED_FIFO priority for the real-time runs (root); default: normal scheduling")
    ap.add_argument("--inner-udp", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.inner_udp:
        print(json.dumps(_transport(UDP_BUS, args.lockstep_s, args.seconds, args.controller, args.rt_priority)))
        return 0
    load0 = os.getloadavg()
    base = _offline_rate(args.controller, args.lockstep_s)
    out = {"bench": "hil", "python": platform.python_version(), "cpus": os.cpu_count(),
           "controller": args.controller, "rt_priority": args.rt_priority, "lockstep_s": args.lockstep_s, "realtime_s": args.seconds,
           "baseline_offline_fused_samples_per_s": base, "transports": {}}
    for t in args.transports.split(","):
        if t == "virtual":
            res = _transport("virtual:bench", args.lockstep_s, args.seconds, args.controller, args.rt_priority)
        elif t == "udp":
            res = _udp_in_netns(args)
        else:
            raise SystemExit(f"unknown transport {t!r} (virtual, udp)")
        if "lockstep" in res:
            res["lockstep"]["ratio_vs_offline"] = res["lockstep"]["samples_per_s"] / base
        out["transports"][t] = res
    out["load_average_1min"] = [load0[0], os.getloadavg()[0]]
    print(json.dumps(out, indent=2, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
