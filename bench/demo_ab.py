"""`afsmc demo` (warm numba cache) and lockstep samples/s, this checkout against a baseline
checkout, alternated (`python -m bench.demo_ab --baseline-root DIR`), printed as one JSON object.

- `demo`: `afsmc demo --out TMP --force` through bench.perf.run_cli (a subprocess in each root:
  wall, child CPU, 1-min load average), the roots alternated `--rounds` times after one warm-up
  run each (that fills each root's numba cache and the OS page cache);
- `lockstep`: `python -m bench.hil --seconds 0 --lockstep-s S --transports virtual --controller C`
  in each root (a session of S simulated seconds, all logs written: plant samples per wall second,
  round trip p50), the roots alternated `--hil-rounds` times per controller.

The machine is shared: compare the two roots within a round (the same load), not across rounds.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from bench.perf import ROOT, child_env, load, run_cli


def demo_run(root: Path, tmp: Path) -> dict:
    r = run_cli(root, ["demo", "--out", str(tmp / "demo"), "--force"])
    return {k: round(v, 3) for k, v in r.items()}


def hil_run(root: Path, controller: str, seconds: float) -> dict:
    load0 = load()
    proc = subprocess.run([sys.executable, "-m", "bench.hil", "--seconds", "0", "--lockstep-s", repr(seconds),
                           "--transports", "virtual", "--controller", controller], cwd=root, env=child_env(root),
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{root}: bench.hil failed: {proc.stderr[-400:]}")
    res = json.loads(proc.stdout)
    ls = res["transports"]["virtual"]["lockstep"]
    return {"samples_per_s": round(ls["samples_per_s"], 1), "ratio_vs_offline": round(ls["ratio_vs_offline"], 4),
            "rtt_p50_us": round(ls.get("rtt_us", {}).get("p50", float("nan")), 1), "load_1min": [load0, load()]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.demo_ab", description=__doc__.splitlines()[0])
    ap.add_argument("--baseline-root", required=True, type=Path)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--hil-rounds", type=int, default=2)
    ap.add_argument("--lockstep-s", type=float, default=5.0)
    ap.add_argument("--controllers", default="afsmc,afsmc-eq-fixed,passive")
    ap.add_argument("--skip-demo", action="store_true")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args(argv)
    roots = {"baseline": a.baseline_root.resolve(), "this": ROOT}
    out = {"bench": "demo_ab", "roots": {k: str(v) for k, v in roots.items()}, "demo": {}, "lockstep": {}}
    with tempfile.TemporaryDirectory() as tmp:
        if not a.skip_demo:
            for label, root in roots.items():
                (Path(tmp) / label).mkdir()
                out["demo"].setdefault("warm_up", {})[label] = demo_run(root, Path(tmp) / label)
            for r in range(a.rounds):
                for label, root in roots.items():
                    out["demo"].setdefault(label, []).append(demo_run(root, Path(tmp) / label))
                    print(f"demo round {r} {label}: {out['demo'][label][-1]}", file=sys.stderr, flush=True)
    for c in a.controllers.split(","):
        for r in range(a.hil_rounds):
            for label, root in roots.items():
                out["lockstep"].setdefault(c, {}).setdefault(label, []).append(hil_run(root, c, a.lockstep_s))
                print(f"lockstep {c} round {r} {label}: {out['lockstep'][c][label][-1]}", file=sys.stderr, flush=True)
    text = json.dumps(out, indent=2)
    if a.out:
        a.out.write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
