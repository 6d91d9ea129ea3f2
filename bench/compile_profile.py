"""Which njit kernels a command compiles, in which process, for how many CPU seconds (issue 15,
"a cold start that does not stall"). Printed as one JSON object.

    python -m bench.compile_profile [--out FILE] [--top N] [--keep-cache] -- demo --out DIR

Runs `afsmc ARGS` in a subprocess of this checkout with NUMBA_CACHE_DIR a new empty folder (what
a fresh install meets) and a numba event listener installed before the CLI starts; forked
workers (the demo's two) inherit it. Each "numba:compile" event (numba fires it only on a cache
miss, around the compile proper) is written as one JSON line by the process it ran in, with the
thread CPU seconds it took in total and exclusive of the compiles nested in it (a callee
dispatcher compiled while the caller is typed). Code inlined into a caller (`inline="always"`,
`overload`s, LLVM inlining) is the caller's own time. "numba:compiler_lock" time outside any
compile is loading from the cache and typing the call. A kernel listed under two processes, or
twice in one, compiled twice.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
import tempfile
import time
from pathlib import Path

from bench.perf import cli_module, run_cli

ROOT = Path(__file__).resolve().parents[1]

#: Installed in the child before the CLI's main(): events to EVENTS_DIR/<pid>.jsonl.
BOOTSTRAP = r"""
import hashlib, json, os, sys, threading, time
from numba.core import event as ev
_dir = os.environ["AFSMC_COMPILE_EVENTS_DIR"]
_tls = threading.local()
_files = {}
def _out():
    pid = os.getpid()
    f = _files.get(pid)
    if f is None:
        f = _files[pid] = open(os.path.join(_dir, f"{pid}.jsonl"), "a", buffering=1)
    return f
class _L(ev.Listener):
    def on_start(self, e):
        st = getattr(_tls, "st", None)
        if st is None:
            st = _tls.st = []
        st.append([time.thread_time(), time.perf_counter(), 0.0, e.kind == "numba:compile"])
    def on_end(self, e):
        t0, w0, nested, is_compile = _tls.st.pop()
        cpu = time.thread_time() - t0
        if _tls.st:  # a compile's time is its caller's nested time; a lock frame passes its compiles on
            _tls.st[-1][2] += cpu if is_compile else nested
        if e.kind == "numba:compile":
            d = e.data["dispatcher"]
            f = d.py_func
            name = f"{f.__module__}.{f.__qualname__}"
            sig = ", ".join(str(a) for a in e.data["args"])
            if len(sig) > 300:  # the signature's hash keeps two long ones apart
                sig = sig[:240] + f"... #{hashlib.sha1(sig.encode()).hexdigest()[:10]}"
            rec = {"pid": os.getpid(), "kind": "compile", "name": name, "sig": sig,
                   "depth": sum(1 for fr in _tls.st if fr[3]), "cpu_s": cpu, "self_cpu_s": cpu - nested,
                   "wall_s": time.perf_counter() - w0, "t": time.time()}
        else:  # compiler_lock: only the outermost, nested ones are inside it
            if _tls.st:
                return
            rec = {"pid": os.getpid(), "kind": "lock", "cpu_s": cpu, "t": time.time()}
        _out().write(json.dumps(rec) + "\n")
class _Lock(_L):
    pass
ev.register("numba:compile", _L())
ev.register("numba:compiler_lock", _Lock())
"""


def run_profiled(root: Path, args: list[str], events_dir: Path, cache_dir: Path) -> dict:
    """bench.perf.run_cli with the listener's bootstrap, an empty cache folder and the events folder."""
    code = BOOTSTRAP + f"\nfrom {cli_module(root)} import main\nsys.exit(main())\n"
    r = run_cli(root, args, code=code,
                env_extra={"NUMBA_CACHE_DIR": str(cache_dir), "AFSMC_COMPILE_EVENTS_DIR": str(events_dir)})
    return {"wall_s": round(r["wall_s"], 3), "cpu_s": round(r["cpu_s"], 3), "load_1min": r["load_1min"]}


def summarise(events_dir: Path, top: int) -> dict:
    recs = []
    for p in sorted(events_dir.glob("*.jsonl")):
        recs += [json.loads(line) for line in p.read_text().splitlines() if line.strip()]
    t0 = min((r["t"] for r in recs), default=0.0)
    pids = sorted({r["pid"] for r in recs}, key=lambda p: min(r["t"] for r in recs if r["pid"] == p))
    proc_label = {p: f"p{i}" for i, p in enumerate(pids)}  # p0: the first to compile (the CLI's process)
    comp = [r for r in recs if r["kind"] == "compile"]
    per_proc = {}
    for p in pids:
        c = [r for r in comp if r["pid"] == p]
        lock = sum(r["cpu_s"] for r in recs if r["pid"] == p and r["kind"] == "lock")
        compiled = sum(r["cpu_s"] for r in c if r["depth"] == 0)
        per_proc[proc_label[p]] = {"pid": p, "compiles": len(c), "compile_cpu_s": round(compiled, 2),
                                   "lock_cpu_s": round(lock, 2), "load_and_typing_cpu_s": round(lock - compiled, 2)}
    by_name: dict = collections.defaultdict(lambda: {"self_cpu_s": 0.0, "n": 0, "procs": collections.Counter(),
                                                     "sigs": set()})
    for r in comp:
        b = by_name[r["name"]]
        b["self_cpu_s"] += r["self_cpu_s"]
        b["n"] += 1
        b["procs"][proc_label[r["pid"]]] += 1
        b["sigs"].add(r["sig"])
    rows = sorted(by_name.items(), key=lambda kv: -kv[1]["self_cpu_s"])
    total_self = sum(r["self_cpu_s"] for r in comp)
    # Compiled more than once: the same kernel and signature in two processes (or twice in one).
    dup = collections.defaultdict(list)
    for r in comp:
        dup[(r["name"], r["sig"])].append(r["self_cpu_s"])
    repeated = sum(sum(v) - max(v) for v in dup.values() if len(v) > 1)
    return {
        "processes": per_proc,
        "compile_self_cpu_s_total": round(total_self, 2),
        "compiled_again_cpu_s": round(repeated, 2),
        "top": [{"name": n, "self_cpu_s": round(b["self_cpu_s"], 2), "compiles": b["n"],
                 "signatures": len(b["sigs"]), "processes": dict(b["procs"])} for n, b in rows[:top]],
        "events": [{**{k: (round(v, 3) if isinstance(v, float) else v) for k, v in r.items() if k not in ("pid", "t")},
                    "proc": proc_label[r["pid"]], "at_s": round(r["t"] - t0, 2)} for r in comp],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.compile_profile", description=__doc__.split("\n\n")[0])
    ap.add_argument("--root", type=Path, default=ROOT, help="the checkout to run (default: this one)")
    ap.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    ap.add_argument("--top", type=int, default=40, help="kernels in the table (default 40)")
    ap.add_argument("args", nargs=argparse.REMAINDER, help="-- then the afsmc command (default: demo)")
    a = ap.parse_args(argv)
    args = [x for x in a.args if x != "--"] or ["demo"]
    with tempfile.TemporaryDirectory(prefix="afsmc_compile_profile_") as tmp:
        tmp = Path(tmp)
        (tmp / "events").mkdir()
        (tmp / "cache").mkdir()
        if args[0] == "demo" and "--out" not in args:
            args += ["--out", str(tmp / "demo_out")]
        run = run_profiled(a.root.resolve(), args, tmp / "events", tmp / "cache")
        out = {"args": args, "started": time.strftime("%Y-%m-%d %H:%M:%S"), "run": run, **summarise(tmp / "events", a.top)}
    text = json.dumps(out, indent=1)
    if a.out is not None:
        a.out.write_text(text + "\n")
    print(f"{' '.join(args[:1])}: {run['wall_s']:.1f} s wall, {run['cpu_s']:.1f} s CPU (load {run['load_1min']}); "
          f"compiles {out['compile_self_cpu_s_total']:.1f} s CPU, {out['compiled_again_cpu_s']:.1f} s of it again",
          file=sys.stderr)
    for p, v in out["processes"].items():
        print(f"  {p}: {v}", file=sys.stderr)
    for r in out["top"]:
        print(f"  {r['self_cpu_s']:7.2f} s  x{r['compiles']} {r['processes']}  {r['name']}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
