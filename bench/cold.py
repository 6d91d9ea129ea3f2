"""What a new user waits for (issue 15, "a cold start that does not stall"): `afsmc demo`, a
1 s `afsmc simulate` and (with --tune) `afsmc tune --protocol paper` with an empty numba cache (what a fresh install meets), then the same again
with the cache those runs filled. Printed as one JSON object.

    python -m bench.cold [--root DIR] [--out FILE] [--skip-demo] [--tune] [--skip-simulate]

Each command runs in a subprocess of `root` (default: this checkout) with NUMBA_CACHE_DIR set to
a new empty folder (a user's folder, which _afsmc_cache respects), so nothing compiled by this
or an earlier process is reused. Wall and child CPU per run, with the 1-min load average next to
it: on the shared 2-core machine compare CPU, and read the load. `pip install` itself is not
timed (it copies no compiled code: every kernel compiles on first use).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

from bench.perf import run_cli

ROOT = Path(__file__).resolve().parents[1]


def run(root: Path, args: list[str], cache_dir: Path) -> dict:
    r = run_cli(root, args, env_extra={"NUMBA_CACHE_DIR": str(cache_dir)})
    return {k: round(v, 3) for k, v in r.items()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.cold", description=__doc__.split("\n\n")[0])
    ap.add_argument("--root", type=Path, default=ROOT, help="the checkout to run (default: this one)")
    ap.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    ap.add_argument("--skip-demo", action="store_true", help="no demo figures")
    ap.add_argument("--skip-simulate", action="store_true", help="no simulate figures")
    ap.add_argument("--tune", action="store_true", help="also `afsmc tune --protocol paper` (5050 evaluations; "
                                                          "the issue's <= 120 s from an empty cache)")
    a = ap.parse_args(argv)
    root = a.root.resolve()
    cases = {} if a.skip_simulate else {"simulate_1s": ["simulate", "--duration", "1", "--json"]}
    out: dict = {"root": str(root), "started": time.strftime("%Y-%m-%d %H:%M:%S"), "cpus": os.cpu_count()}
    with tempfile.TemporaryDirectory(prefix="afsmc_cold_") as tmp:
        tmp = Path(tmp)
        if not a.skip_demo:
            cases["demo"] = ["demo", "--out", str(tmp / "demo_out")]
        if a.tune:
            cases["tune_paper"] = ["tune", "--protocol", "paper", "--no-progress", "--out", str(tmp / "tune_cold.json")]
        for name, args in cases.items():
            cache = tmp / f"cache_{name}"
            cache.mkdir()
            cold = run(root, args, cache)
            if name == "demo":  # a later run writes into a fresh folder (the demo refuses a finished one)
                args = ["demo", "--out", str(tmp / "demo_out2")]
            if name == "tune_paper":  # tune refuses to overwrite a result
                args = args[:-1] + [str(tmp / "tune_warm.json")]
            warm = run(root, args, cache)
            out[name] = {"cold": cold, "warm": warm, "cold_minus_warm_cpu_s": round(cold["cpu_s"] - warm["cpu_s"], 3)}
            print(f"{name}: cold {cold['wall_s']:.1f} s wall / {cold['cpu_s']:.1f} s CPU, warm {warm['wall_s']:.1f} / "
                  f"{warm['cpu_s']:.1f} (load {cold['load_1min']} / {warm['load_1min']})", file=sys.stderr, flush=True)
    text = json.dumps(out, indent=2)
    print(text)
    if a.out is not None:
        a.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
