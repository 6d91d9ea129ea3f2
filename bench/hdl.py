"""Simulation speed of afsmc_top (`python -m bench.hdl`), printed as JSON.

Replays the same closed-loop trace (tests/test_hdl_top.py's ISO C road with braking) into
afsmc_top on Icarus and on Verilator through the cocotb runner, and reports samples and clock
cycles per wall second of each, the Verilator build time, and Verilator's speed as a ratio to
Icarus measured in the same run. The wall time is the whole cocotb run (simulator start-up, the
Python side reading every output including the 8k-bit debug bus each sample).
"""

from __future__ import annotations

import argparse
import json
import time


def run(samples_icarus: int, samples_verilator: int) -> dict:
    from hdl_ref import runner
    from hdl_ref.tb import top_vectors as tv

    out = {"bench": "hdl", "cycles_per_update": None}
    road, torque = tv.ROADS[0]
    for sim, n in (("icarus", samples_icarus), ("verilator", samples_verilator)):
        reason = runner.missing_reason(sim)
        if reason:
            out[sim] = {"skipped": reason}
            continue
        t0 = time.perf_counter()
        bdir, d = tv.build_top(sim)
        t_build = time.perf_counter() - t0
        tr = tv.trace(road, torque, n * 1e-3)
        t0 = time.perf_counter()
        runner.run(sim, bdir, "afsmc_top", "hdl_ref.tb.tb_top", tv.vectors(d, tr), testcase="replay", tag="bench")
        wall = time.perf_counter() - t0
        n = tr["sin"].shape[0]
        out["cycles_per_update"] = d.cycles
        out[sim] = {"samples": n, "build_s": round(t_build, 2), "run_s": round(wall, 3),
                    "samples_per_s": round(n / wall, 2), "cycles_per_s": round(n * d.cycles / wall)}
    if "samples_per_s" in out.get("icarus", {}) and "samples_per_s" in out.get("verilator", {}):
        out["verilator_over_icarus"] = round(out["verilator"]["samples_per_s"] / out["icarus"]["samples_per_s"], 2)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--icarus-samples", type=int, default=60)
    ap.add_argument("--verilator-samples", type=int, default=1000)
    a = ap.parse_args()
    if a.icarus_samples < 1 or a.verilator_samples < 1:
        raise SystemExit("error: --icarus-samples and --verilator-samples must be >= 1")
    print(json.dumps(run(a.icarus_samples, a.verilator_samples), indent=1))


if __name__ == "__main__":
    main()
