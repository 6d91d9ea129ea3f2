"""The machine's own real-time floor (`python -m bench.rt_probe CPU SECONDS [PRIORITY]`), as JSON.

A cyclictest-like probe: one thread, pinned to CPU, under SCHED_FIFO at PRIORITY (default 20, the
benches' node priority), wakes at every 1 ms tick as the HIL nodes do (a blocking sleep to 200 us
before the tick, then polling the clock) and records how late it got there. It does nothing else:
no bus, no GIL partner, no log. So a stall it sees is the machine's (the hypervisor taking the
vCPU away, interrupts, kernel work), and a HIL node on the same CPU cannot do better. bench.hil
runs it on both node CPUs before each real-time cell, under the same background load.
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np

from hil.nodes import DT_S as TICK_S
from hil.nodes import SPIN_S, NoGC, RealtimeThread

#: Lateness thresholds reported, s: 0.5 ms, and 0.8 ms (the default command deadline: a stall of
#: this length at a tick is a miss whatever the nodes do).
THRESHOLDS_S = (0.5e-3, 0.8e-3)


def probe(seconds: float) -> np.ndarray:
    """Lateness (s) at each tick of a `seconds` long 1 kHz loop in the calling thread."""
    n = int(round(seconds / TICK_S))
    late = np.empty(n)
    clock, sleep = time.perf_counter, time.sleep
    t0 = clock() + 10e-3
    for k in range(n):
        tick = t0 + k * TICK_S
        rem = tick - clock() - SPIN_S
        if rem > 0.0:
            sleep(rem)
        while clock() < tick:
            pass
        late[k] = clock() - tick
    return late


def summary(late: np.ndarray) -> dict:
    out = {"ticks": int(late.size),
           "p50_us": float(np.median(late) * 1e6), "p99_us": float(np.percentile(late, 99) * 1e6),
           "p99.9_us": float(np.percentile(late, 99.9) * 1e6), "max_us": float(late.max() * 1e6)}
    for th in THRESHOLDS_S:
        over = late > th
        # Stalls, not ticks: consecutive late ticks are one event.
        out[f"ticks_over_{th * 1e3:g}ms"] = int(over.sum())
        out[f"stalls_over_{th * 1e3:g}ms"] = int(np.count_nonzero(over[1:] & ~over[:-1]) + over[0])
    return out


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) not in (2, 3):
        print("usage: python -m bench.rt_probe CPU SECONDS [PRIORITY]", file=sys.stderr)
        return 2
    cpu, seconds = int(argv[0]), float(argv[1])
    prio = int(argv[2]) if len(argv) == 3 else 20
    # The nodes' own set-up: pinned, SCHED_FIFO (0: normal scheduling), timer slack 1 ns, memory
    # locked, the garbage collector off.
    with RealtimeThread(prio or None, cpu), NoGC():
        res = summary(probe(seconds))
    res.update(cpu=cpu, rt_priority=prio)
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
