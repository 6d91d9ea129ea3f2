"""`afsmc hil session|plant|ecu|replay` and `afsmc demo`: the HIL from the command line.

`register(subparsers)` is called by hil/cli.py. Each handler takes the argparse namespace and
returns an exit code; user mistakes raise ConfigError (printed as one line, exit 2, by afsmc_cli.main).
"""

from __future__ import annotations

import functools
import os
import signal
import subprocess
import sys
from pathlib import Path

from afsmc_cli.main import UsageError, add_scenario_args, check_scenario, load_vehicle_arg
from afsmc_common.outputs import LOG_FLUSH_MS_DEFAULT, log_flush_period_s
from closedloop.registry import CONTROLLER_NAMES as CONTROLLERS

_NETNS_ENV = "AFSMC_IN_NETNS"  # set inside the namespace so that the child does not unshare again


def _add_session_args(p, *, controller_default: str = "afsmc", with_ecu: bool = True) -> None:
    p.add_argument("--controller", default=controller_default, choices=CONTROLLERS,
                   help=f"firmware the ECU runs (default {controller_default})")
    p.add_argument("--gains", default=None, help="gain file (JSON); default: the controller's default gains")
    add_scenario_args(p)
    p.add_argument("--mode", default="lockstep", choices=("lockstep", "realtime"), help="default lockstep")
    p.add_argument("--bus", default="auto",
                   help="auto (vcan0 if present, else virtual), socketcan:IFACE, virtual[:CH], udp:GROUP[:PORT]")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="drop:P, delay:BURST_MS:EVERY_MS, duplicate:P, reorder:P, corrupt:P, counter-jump:P[:JUMP], "
                        "kill-ecu:T_S; optional @plant|@ecu (default both); repeatable")
    p.add_argument("--out", default=None, help="session folder (default out/hil/<time>-<controller>-<mode>)")
    p.add_argument("--timeout-ms", type=float, default=1000.0, help="lockstep: wait for a command, ms (default 1000)")
    p.add_argument("--deadline-us", type=float, default=800.0,
                   help="real-time: command k due this long after tick k, us (default 800)")
    p.add_argument("--max-delta-counter", type=int, default=None,
                   help="E2E: alive-counter gap still accepted (default: the DBC's, 1)")
    p.add_argument("--netns", action="store_true",
                   help="run inside a private network namespace (loopback multicast; needed for udp here)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON instead of a table")
    p.add_argument("--rt-priority", type=int, default=None,
                   help="SCHED_FIFO priority 1..99 for the nodes (root; for real-time runs on a busy machine)")
    p.add_argument("--cpus", default=None, metavar="PLANT,ECU",
                   help="pin the plant node and the ECU node to these CPUs, e.g. 0,1 (default: anywhere); "
                        "with --rt-priority only: pinned under normal scheduling a node gets one core's share")
    p.add_argument("--force", action="store_true", help="replace an existing non-empty --out folder")
    p.add_argument("--log-flush-ms", type=float, default=LOG_FLUSH_MS_DEFAULT, metavar="MS",
                   help=f"every node writes its CAN logs out every MS ms, 10..10000 (default {LOG_FLUSH_MS_DEFAULT:g}): "
                        f"a node killed with SIGKILL loses at most its last MS ms; 0: at exit only")
    p.add_argument("--no-spin", action="store_true",
                   help="real time: never busy-poll for an expected frame (default: a SCHED_FIFO node on udp or "
                        "socketcan does, for up to 0.4 ms a sample, which saves the wake-up of a blocking wait)")
    if with_ecu:
        p.add_argument("--ecu-log", action="store_true", help="also write the ECU's own log when it runs in this process (inline in lockstep, or a "
                                                             "thread); an ECU process always writes one")


def register(subparsers) -> None:
    from hil.ecu_args import add_ecu_args  # not hil.nodes.ecu_node: that loads the CAN stack and the kernels

    hil = subparsers.add_parser("hil", help="hardware-in-the-loop over CAN FD: sessions, nodes, log replay")
    sub = hil.add_subparsers(dest="hil_command", required=True)

    p = sub.add_parser("session", help="plant and ECU nodes on one bus: a run, its CAN logs and summary")
    _add_session_args(p)
    p.set_defaults(func=cmd_session)

    p = sub.add_parser("plant", help="the plant node and session host alone, against an ECU on the bus")
    _add_session_args(p, with_ecu=False)
    p.set_defaults(func=cmd_plant)

    p = sub.add_parser("ecu", help="the controller ECU node alone, serving sessions on the bus")
    add_ecu_args(p)
    p.set_defaults(func=cmd_ecu)

    p = sub.add_parser("replay", help="decode a session's CAN log (.blf/.asc/.log) and plot it")
    p.add_argument("log", help="plant.blf, plant.asc, plant.log (or the ECU's)")
    p.add_argument("--plot", default=None, help="write a PNG of sensors, commands and diagnostics")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=cmd_replay)

    p = subparsers.add_parser("demo", help="the main job: fixed-point firmware, float reference, afsmc-eq (float and firmware) and passive in HIL")
    add_scenario_args(p)
    p.add_argument("--bus", default="auto", help="default auto (vcan0 if present, else the in-process virtual bus)")
    p.add_argument("--mode", default="lockstep", choices=("lockstep", "realtime"), help="default lockstep")
    p.add_argument("--out", default="out/demo", help="folder for plots, CAN logs and summaries (default out/demo)")
    p.add_argument("--netns", action="store_true", help="run inside a private network namespace (udp)")
    p.add_argument("--force", action="store_true", help="replace existing session folders under --out")
    p.set_defaults(func=cmd_demo)


# ------------------------------------------------------------------------------------ helpers


def _reexec_in_netns(argv: list[str]) -> int:
    from hil.bus import netns_available, netns_command

    ok, why = netns_available()
    if not ok:
        raise UsageError(f"--netns: {why}")
    env = dict(os.environ, **{_NETNS_ENV: "1"})
    root = Path(__file__).resolve().parents[1]
    env["PYTHONPATH"] = os.pathsep.join([str(root), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    child = subprocess.Popen(netns_command([sys.executable, "-m", "afsmc_cli.main", *argv]), env=env)
    try:
        return child.wait()
    except KeyboardInterrupt:
        # SIGTERM (or Ctrl-C) reached us: pass it on so that the child closes its logs and marks
        # its folder interrupted (a terminal's Ctrl-C reaches the child by itself as well).
        if child.poll() is None:
            child.send_signal(signal.SIGTERM)
        try:
            child.wait(timeout=60)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()
        raise


def _scenario_argv(a) -> list[str]:
    out = ["--road", a.road, "--speed", repr(a.speed), "--duration", repr(a.duration), "--seed", str(a.seed)]
    if a.torque:
        out += ["--torque", a.torque]
    if a.vehicle:
        out += ["--vehicle", a.vehicle]
    return out


def _session_argv(a, command: str) -> list[str]:
    argv = ["hil", command, "--controller", a.controller, *_scenario_argv(a), "--mode", a.mode, "--bus", a.bus,
            "--timeout-ms", repr(a.timeout_ms), "--deadline-us", repr(a.deadline_us)]
    for f in a.fault:
        argv += ["--fault", f]
    for opt, val in (("--gains", a.gains), ("--out", a.out), ("--max-delta-counter", a.max_delta_counter)):
        if val is not None:
            argv += [opt, str(val)]
    if a.json:
        argv.append("--json")
    if a.rt_priority is not None:
        argv += ["--rt-priority", str(a.rt_priority)]
    if a.cpus is not None:
        argv += ["--cpus", a.cpus]
    if a.force:
        argv.append("--force")
    argv += ["--log-flush-ms", repr(a.log_flush_ms)]
    if getattr(a, "ecu_log", False):
        argv.append("--ecu-log")
    if getattr(a, "no_spin", False):
        argv.append("--no-spin")
    return argv


def _session_config(a, *, ecu: str = "auto"):
    from hil.session import SessionConfig

    check_scenario(a)
    if not 1.0 <= a.timeout_ms <= 60000.0:
        raise UsageError(f"--timeout-ms {a.timeout_ms:g} is out of range [1, 60000]")
    if not 50.0 <= a.deadline_us <= 1000.0:
        raise UsageError(f"--deadline-us {a.deadline_us:g} is out of range [50, 1000]")
    log_flush_period_s(a.log_flush_ms)  # the option's own name in the message
    return SessionConfig(
        controller=a.controller, mode=a.mode, bus=a.bus, road=a.road, speed_mps=a.speed, duration_s=a.duration,
        seed=a.seed, torque=a.torque, vehicle=load_vehicle_arg(a.vehicle), gains_path=a.gains, faults=tuple(a.fault),
        out_dir=a.out, timeout_s=a.timeout_ms * 1e-3, deadline_s=a.deadline_us * 1e-6,
        max_delta_counter=a.max_delta_counter, ecu=ecu, ecu_log=True if getattr(a, "ecu_log", False) else None,
        rt_priority=a.rt_priority, cpus=_parse_cpus(a.cpus), force=a.force, log_flush_ms=a.log_flush_ms,
        spin=not getattr(a, "no_spin", False),
    )


def _parse_cpus(text):
    if text is None:
        return None
    parts = text.split(",")
    if len(parts) != 2 or not all(x.strip().isdigit() for x in parts):
        raise UsageError(f"--cpus '{text}' must be two CPU numbers PLANT,ECU, e.g. 0,1")
    return (int(parts[0]), int(parts[1]))


def _run_and_report(a, ecu: str) -> int:
    from afsmc_common.outputs import dumps_strict
    from hil.session import print_summary, run_session

    res = run_session(_session_config(a, ecu=ecu))
    if a.json:
        print(dumps_strict(res.summary))
    else:
        print_summary(res.summary)
        print(f"session folder: {res.out_dir}  (CAN logs plant.asc/.blf/.log, plant.npz, summary.json)")
    from plant.limits import run_warning

    warning = run_warning(res.result, res.config.vehicle)  # bump stops, tyre lift-off
    if warning:
        print(warning, file=sys.stderr)
    return 0


# ----------------------------------------------------------------------------------- handlers


def cmd_session(a) -> int:
    if a.netns and not os.environ.get(_NETNS_ENV):
        return _reexec_in_netns(_session_argv(a, "session"))
    return _run_and_report(a, "auto")


def cmd_plant(a) -> int:
    if a.netns and not os.environ.get(_NETNS_ENV):
        raise UsageError("--netns isolates this process: an ECU elsewhere could not reach it; use `hil session --netns`")
    return _run_and_report(a, "external")


def cmd_ecu(a) -> int:
    from hil.nodes.ecu_node import run_ecu

    return run_ecu(a)


#: `afsmc hil replay` of a log that is not one whole session (no STOP after its START, or a
#: sample count short of the START's): the summary is printed, then one line, exit 1.
EXIT_INCOMPLETE = 1


def cmd_replay(a) -> int:
    from afsmc_common.outputs import atomic_write, dumps_strict
    from afsmc_cli.main import check_plot_path
    from hil.replay import plot_log, print_log_summary, read_log

    plot = check_plot_path(a.plot) if a.plot else None
    dec = read_log(a.log)
    summary = dec.summary()
    if a.json:
        print(dumps_strict(summary))
    else:
        print_log_summary(dec)
    if plot:
        atomic_write(plot, lambda tmp: plot_log(dec, tmp), "--plot")
        if not a.json:
            print(f"wrote {plot}")
    problem = summary["completeness"]["problem"]
    if problem:
        print(f"afsmc hil replay: incomplete: {problem}", file=sys.stderr)
        return EXIT_INCOMPLETE
    return 0


def cmd_demo(a) -> int:
    if a.netns and not os.environ.get(_NETNS_ENV):
        argv = ["demo", *_scenario_argv(a), "--bus", a.bus, "--mode", a.mode, "--out", a.out] + (["--force"] if a.force else [])
        return _reexec_in_netns(argv)
    return run_demo(a)


#: The demo's HIL sessions, in order: passive, the paper's loop (float reference, fixed-point
#: firmware) and the redesign that rides best, afsmc-eq (the AFSMC law with its nominal-model
#: equivalent control through the inner force loop; its ECU reads the actuator-sensor frame too),
#: float and as its integer-only firmware afsmc-eq-fixed (the shipping firmware).
DEMO_HIL_FORCE = "afsmc-eq"
DEMO_HIL_FORCE_FIXED = "afsmc-eq-fixed"
#: The rest of the redesign (issue 12), offline on the same road: (column label, registry name,
#: actuator). afsmc-force (the AFSMC law alone through the inner loop), skyhook and lqr run over
#: the bus as well (`afsmc hil session --controller afsmc-force`); the demo keeps them offline for
#: its run time. The ideal actuator (the outer law's force applied exactly) is the bound of what
#: the inner loop could reach, and exists only offline.
DEMO_OFFLINE = (
    ("afsmc-eq ideal act. (offline bound)", "afsmc-eq", "ideal"),
    ("afsmc-force (offline)", "afsmc-force", "hydraulic"),
    ("skyhook (offline)", "skyhook", "hydraulic"),
    ("lqr (offline)", "lqr", "hydraulic"),
)
DEMO_RIDE_PNG = "demo_ride.png"
DEMO_OVERLAY_PNG = "demo_overlay.png"


def start_offline_warm_up(runs) -> subprocess.Popen | None:
    """A second process that loads or compiles the offline loop's kernel (closedloop.loop.warm_up)
    for `runs` while this one runs the HIL sessions. On an empty numba cache (a fresh install)
    the two compiles then share the two cores instead of following each other; on a warm cache
    it only loads (~2 s of the other core). None if it cannot start: this process compiles it
    itself when it gets there."""
    code = f"from closedloop.loop import warm_up; warm_up({tuple(runs)!r})"
    try:
        return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    except OSError:
        return None


def run_demo(a) -> int:
    """Passive, the float reference, the fixed-point firmware, afsmc-eq and its fixed-point
    firmware afsmc-eq-fixed, each a HIL session on one road; then afsmc-eq's ideal-actuator bound,
    afsmc-force, skyhook and lqr offline on the same road; the comfort table and figures.

    Sessions one at a time (real time, an external bus): the offline runs follow them, their
    kernels loaded meanwhile by a second process (`start_offline_warm_up`). Two at a time (lockstep
    on the in-process bus, `run_demo_jobs`): the offline runs are one more job of the same two
    processes, so no process loads kernels that another one then loads again."""
    # The firmware sessions run the generic integer step: the same integers as the generated one
    # (tests/test_fixed_gen.py), ~12 us a sample instead of ~1 us, i.e. ~0.1 s more per 10 s
    # session, but ~35 s CPU less to compile on an empty numba cache, where the generated
    # afsmc-eq-fixed step alone was the cold demo's longest compile (docs/performance.md, "A new
    # user's first demo"). Forked workers inherit the choice; an ECU process keeps its own.
    from firmware_model.fixed.controller import prefer_generated_step

    prefer_old = prefer_generated_step(False)
    warm = None
    try:
        if _demo_workers(a) < 2:
            warm = start_offline_warm_up([(name, act, False) for _, name, act in DEMO_OFFLINE]
                                         + [("passive", "hydraulic", True)])
        return _run_demo(a, warm)
    finally:
        prefer_generated_step(prefer_old)
        if warm is not None and warm.poll() is None:
            warm.kill()
            warm.wait()


def _demo_workers(a) -> int:
    """Processes for the demo's HIL sessions: two in lockstep on an in-process bus (the sessions
    are independent and each is one core's per-frame Python), else one (a real-time session
    needs the cores to itself; sessions on one external bus would share its traffic)."""
    from hil.bus import parse_bus_spec

    if a.mode != "lockstep" or not parse_bus_spec(a.bus).in_process:
        return 1
    return max(1, min(2, os.cpu_count() or 1))


def lockstep_check(r) -> str:
    """The line saying whether lockstep session `r` (a SessionResult) equals the offline loop with
    CAN quantisation on its road, with the gains its ECU ran."""
    import numpy as np

    from closedloop.loop import run_closed_loop
    from closedloop.registry import resolve_gains

    cfg = r.config
    name = cfg.controller
    gains = None if name == "passive" else resolve_gains(name, r.out_dir / "gains.json")  # what the ECU ran
    off = run_closed_loop(cfg.vehicle, cfg.excitation(), name, gains=gains, can_quantization=True)
    same = np.array_equal(off.x, r.result.x) and np.array_equal(off.u, r.result.u)
    return (f"HIL {name} vs offline loop with CAN quantisation: "
            + ("bit-identical" if same else f"DIFFERENT (max |du| {np.abs(off.u - r.result.u).max():.3g} V)"))


def demo_session(cfg):
    """One demo session: (SessionResult, its lockstep_check line (None in real time), its
    plant.comfort metrics)."""
    from hil.session import run_session
    from plant.comfort import comfort_metrics

    r = run_session(cfg)
    return r, (lockstep_check(r) if cfg.mode == "lockstep" else None), comfort_metrics(r.result, cfg.vehicle)


def demo_offline(cfg) -> dict:
    """The demo's offline runs (DEMO_OFFLINE) on cfg's road: {label: (LoopResult, its
    plant.comfort metrics)}."""
    from closedloop.loop import run_closed_loop
    from plant.comfort import comfort_metrics

    exc = cfg.excitation()
    runs = {label: run_closed_loop(cfg.vehicle, exc, name, actuator=actuator) for label, name, actuator in DEMO_OFFLINE}
    return {label: (res, comfort_metrics(res, cfg.vehicle)) for label, res in runs.items()}


def run_demo_jobs(cfgs: dict, a, offline: bool = True, warm=None, early=None):
    """The demo's HIL sessions and offline runs: ({name: demo_session(cfg)} in cfgs' order,
    demo_offline(...) or None, early's return value or None). `early`: (names, fn), fn called
    with {name: SessionResult} of those sessions and {label: LoopResult} of the offline runs as
    soon as they are done (the figure of the ride, while the last sessions run). On two processes where
    `_demo_workers` allows (forked: they inherit the loaded modules and kernels), in the order of
    `_submit_demo_jobs` (the firmwares' ECU kernels compiled beside the first session, then the
    offline runs and the other sessions), each session checked against the offline loop in the
    process that ran it. Each
    session's folder is transactional on its own, as in `afsmc hil session`. One at a time
    otherwise, the offline runs last (after `warm`, the warm-up process, if any, is done)."""
    first = next(iter(cfgs.values()))
    workers = min(_demo_workers(a), len(cfgs))
    off_labels = ", ".join(label for label, _, _ in DEMO_OFFLINE)
    if workers < 2:
        results = {}
        for name, cfg in cfgs.items():
            print(f"HIL session {name} ({a.mode}, {a.road}, {a.duration:g} s) ...", flush=True)
            results[name] = demo_session(cfg)
        runs = None
        if offline:
            if warm is not None:
                warm.wait()  # its kernels are in the cache now (or it failed, and the loop compiles here)
            print(f"offline (the fused loop, no frames): {off_labels} ...", flush=True)
            runs = demo_offline(first)
        early_out = None
        if early is not None and runs is not None:
            names, fn = early
            early_out = fn({n: results[n][0] for n in names}, {label: res for label, (res, _) in runs.items()})
        return results, runs, early_out
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    print(f"HIL sessions {', '.join(cfgs)} ({a.mode}, {a.road}, {a.duration:g} s; {workers} at a time) ...",
          flush=True)
    if offline:
        print(f"offline (the fused loop, no frames), beside them: {off_labels} ...", flush=True)
    with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("fork"),
                             initializer=_pool_worker_init) as pool:
        off_future, futures, warms = _submit_demo_jobs(pool, cfgs, first, offline)
        early_out = None
        try:
            _preload_report_modules()  # this process waits meanwhile
            if early is not None and off_future is not None:
                names, fn = early
                off = off_future.result()
                early_out = fn({n: futures[n].result()[0] for n in names}, {label: res for label, (res, _) in off.items()})
            results = {name: f.result() for name, f in futures.items()}
            for f in warms:
                f.result()  # a failed warm-up is a failed demo (its session would fail the same way)
            return results, (off_future.result() if off_future is not None else None), early_out
        except BaseException:
            for f in [*futures.values(), off_future, *warms]:
                if f is not None:
                    f.cancel()
            if isinstance(early_out, multiprocessing.process.BaseProcess):  # a figure still drawing
                early_out.terminate()  # its file is written atomically: none or whole
                early_out.join()
            raise


#: The firmwares whose ECU kernels the demo compiles in a job of their own, heaviest first (on an
#: empty numba cache, thirteenth session: afsmc-eq-fixed's generated step ~60 s CPU, afsmc-fixed's
#: ~27 s, nothing else over 20 s; since `run_demo` runs the generic steps, ~15 s for
#: afsmc-eq-fixed's). See `_submit_demo_jobs`.
DEMO_WARM_ECUS = (DEMO_HIL_FORCE_FIXED, "afsmc-fixed")


def demo_warm_ecu(controller: str) -> None:
    """Compile (or load) the kernels of an ECU running `controller` (hil.nodes.ecu_node.
    warm_up_ecu_kernels): none of the plant's."""
    from hil.nodes import make_node_controller
    from hil.nodes.ecu_node import warm_up_ecu_kernels

    warm_up_ecu_kernels(make_node_controller(controller), controller)


def _submit_demo_jobs(pool, cfgs: dict, first, offline: bool):
    """The demo's jobs on the two workers, in the order that has each kernel compiled in one
    process only on an empty numba cache (a kernel one worker has compiled is in the cache
    folder, where the other loads it): first the heaviest firmware's ECU kernels (DEMO_WARM_ECUS,
    which need none of the plant's) beside the first session (passive: the plant's kernels, which
    every later job then loads), then the other firmware's, the offline runs and the remaining
    sessions. Before (twelfth session) the two workers started with the offline runs and passive,
    so both compiled the plant (~22-25 s CPU each), and each firmware step came last on its
    worker (docs/performance.md, "Thirteenth session"). Returns (offline future or None, {name: session future}, warm-up futures)."""
    names = list(cfgs)
    warm_names = [n for n in DEMO_WARM_ECUS if n in cfgs]

    def submit(fn, *args):  # every job through _pool_job (its interrupt handling)
        return pool.submit(_pool_job, fn, *args)

    warms = [submit(demo_warm_ecu, warm_names[0])] if warm_names else []
    futures = {names[0]: submit(demo_session, cfgs[names[0]])}
    warms += [submit(demo_warm_ecu, n) for n in warm_names[1:]]
    off_future = submit(demo_offline, first) if offline else None
    futures.update((name, submit(demo_session, cfgs[name])) for name in names[1:])
    return off_future, {name: futures[name] for name in names}, warms


def _preload_report_modules() -> None:
    """What the demo's table and figures import (matplotlib, scipy.signal for the spectra),
    while this process would otherwise only wait for its workers."""
    import scipy.signal  # noqa: F401  (plant.plots imports it where it draws the spectra)

    import plant.plots  # noqa: F401


#: A forked child's exit code for a user error it sent to its parent (`_child_main`).
_CHILD_USER_ERROR = 2
#: ... and for an interrupt (as the command's own).
_CHILD_INTERRUPTED = 130


def _quiet_interrupt(signum, frame) -> None:
    """SIGINT / SIGTERM in a forked worker that is not running a job: end quietly (the parent
    got the same Ctrl-C and reports it once), not with multiprocessing's traceback."""
    raise SystemExit(_CHILD_INTERRUPTED)


#: In a demo pool worker: a job is running (`_pool_job`); an interrupt has arrived.
_worker_busy = False
_worker_interrupted = False


def _worker_interrupt(signum, frame) -> None:
    """A demo pool worker's SIGINT / SIGTERM handler. Idle: end quietly. In a job: the command's
    handler (afsmc_common.interrupts), which a session honours at its next sample. Either way the
    jobs still queued for this worker (the pool hands them out before they can be cancelled) are
    refused when they reach it, so a Ctrl-C does not wait for sessions that start after it."""
    global _worker_interrupted
    from afsmc_common import interrupts

    _worker_interrupted = True
    if not _worker_busy:
        _quiet_interrupt(signum, frame)
    interrupts.handler(signum, frame)


def _pool_worker_init() -> None:
    import signal

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _worker_interrupt)


def _pool_job(fn, *args):
    """fn(*args) in a demo pool worker (see `_worker_interrupt`); an interrupted session saves its
    records marked interrupted and its KeyboardInterrupt goes to the parent as the job's result."""
    global _worker_busy
    if _worker_interrupted:
        raise KeyboardInterrupt()
    _worker_busy = True
    try:
        return fn(*args)
    finally:
        _worker_busy = False


def _child_main(conn, fn, args) -> None:
    """A forked child's body: fn(*args); a user error (what `main` would print on one line) goes
    to the parent through `conn` with exit code 2, an interrupt ends it with 130, both without a
    traceback; any other exception is a bug and keeps its traceback."""
    import signal

    from afsmc_cli.main import user_error_message
    from afsmc_common import ConfigError

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _quiet_interrupt)
    try:
        fn(*args)
    except (ConfigError, OSError) as exc:  # what a figure meets; user_error_message reads no args for them
        msg = user_error_message(None, exc)
        if msg is None:
            raise
        conn.send(" ".join(str(msg).split()))
        sys.exit(_CHILD_USER_ERROR)
    finally:
        conn.close()


def _in_forked_child(fn, *args) -> "multiprocessing.Process":
    """fn(*args) in a forked child (it inherits this process's modules and data); join it with
    `_join_child`."""
    import multiprocessing

    ctx = multiprocessing.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child_main, args=(send, fn, args))
    proc.start()
    send.close()  # the child holds its own end
    proc.afsmc_errors = recv
    return proc


def _join_child(proc, what: str) -> None:
    """Wait for a child of `_in_forked_child`: its user error raised here as ConfigError (one
    line from `main`), an interrupt as KeyboardInterrupt, anything else as a bug."""
    from afsmc_common import ConfigError

    proc.join()
    recv = proc.afsmc_errors
    msg = recv.recv() if proc.exitcode == _CHILD_USER_ERROR and recv.poll() else None
    recv.close()
    if msg is not None:
        raise ConfigError(msg)
    if proc.exitcode == _CHILD_INTERRUPTED:
        raise KeyboardInterrupt()
    if proc.exitcode != 0:
        raise RuntimeError(f"afsmc demo: {what} failed in its process (exit code {proc.exitcode})")


def _run_demo(a, warm) -> int:
    from afsmc_common.outputs import check_folder_free
    from hil.nodes import fixed_model_error
    from hil.session import SessionConfig
    from plant.plots import plot_ride

    check_scenario(a)
    vehicle = load_vehicle_arg(a.vehicle)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    firmware = "afsmc-fixed"
    why = fixed_model_error()
    if why:
        print(f"note: {why}; running the float reference 'afsmc' in its place", flush=True)
        firmware = None
    force_firmware = DEMO_HIL_FORCE_FIXED
    why = fixed_model_error(force_firmware)
    if why:
        print(f"note: {why}; running the float '{DEMO_HIL_FORCE}' only", flush=True)
        force_firmware = None
    runs = (["passive", "afsmc"] + ([firmware] if firmware else []) + [DEMO_HIL_FORCE]
            + ([force_firmware] if force_firmware else []))
    cfgs = {name: SessionConfig(controller=name, mode=a.mode, bus=a.bus, road=a.road, speed_mps=a.speed,
                                duration_s=a.duration, seed=a.seed, torque=a.torque, vehicle=vehicle,
                                out_dir=out / name, force=a.force) for name in runs}
    for cfg in cfgs.values():  # all refused now, before any runs: the workers would find them one by one
        check_folder_free(cfg.out_dir, force=a.force, what="demo session folder")
    hil_active = firmware or "afsmc"
    bound = tuple(label for label, _, act in DEMO_OFFLINE if act == "ideal")
    ride_path = out / DEMO_RIDE_PNG

    def draw_ride(hil, offline_runs):
        """The ride figure in a forked child, started as soon as its runs are there."""
        ride_runs = [("passive", hil["passive"].result), (f"{hil_active} (HIL)", hil[hil_active].result),
                     (f"{DEMO_HIL_FORCE} (HIL)", hil[DEMO_HIL_FORCE].result), *offline_runs.items()]
        return _in_forked_child(functools.partial(plot_ride, bound_labels=bound, title=(
            f"Demo: {a.road} at {a.speed:g} m/s, {a.duration:g} s: what the occupants feel "
            f"(ISO 2631-1 weighted spectra) and what it costs")), ride_runs, vehicle, ride_path)

    jobs, off_jobs, ride_child = run_demo_jobs(cfgs, a, warm=warm,
                                               early=(("passive", hil_active, DEMO_HIL_FORCE), draw_ride))
    try:
        return _demo_report(a, vehicle, out, jobs, off_jobs, firmware, force_firmware, ride_path, ride_child)
    finally:
        if ride_child.exitcode is None:  # an error on the way: the figure's process is not left behind
            ride_child.join()


def _demo_report(a, vehicle, out, jobs, off_jobs, firmware, force_firmware, ride_png, ride_child) -> int:
    """The demo's table, checks, overlay figure and demo.json; the ride figure's process
    (`ride_child`, drawing ride_png) is joined before demo.json is written."""
    from plant.plots import plot_run

    results = {name: r for name, (r, _, _) in jobs.items()}
    offline = {label: res for label, (res, _) in off_jobs.items()}
    # The overlay of every HIL run in a forked child while this process writes the table and the
    # checks; the ride figure (spectra) has been drawing in another since its runs were done
    # (run_demo_jobs' `early`). Both are joined before demo.json is written.
    plot = out / DEMO_OVERLAY_PNG
    overlays = {f"{n} (HIL)": r.result for n, r in results.items() if n != "passive"}
    overlay_child = _in_forked_child(functools.partial(plot_run, overlays=overlays, label="passive"),
                                     results["passive"].result, plot,
                                     f"HIL demo: {a.road} at {a.speed:g} m/s: displacements "
                                     f"(accelerations, which the occupants feel: {DEMO_RIDE_PNG})")
    try:
        return _demo_tables(a, vehicle, out, jobs, off_jobs, results, offline, firmware, force_firmware, ride_png,
                            ride_child, plot, overlay_child)
    finally:
        if overlay_child.exitcode is None:  # an error on the way: the figure's process is not left behind
            overlay_child.join()


def _demo_tables(a, vehicle, out, jobs, off_jobs, results, offline, firmware, force_firmware, ride_png, ride_child,
                 plot, overlay_child) -> int:
    """The table and checks (printed), the figures' processes joined, demo.json."""
    import numpy as np

    from afsmc_cli.main import print_ratio_table
    from plant import metrics

    s0 = results["passive"].summary
    print(f"transport {s0['transport']} (ECU: {s0['ecu']}), {s0['samples']} samples per run")
    table = {("passive" if n == "passive" else f"{n} (HIL)"): {**r.summary["metrics"], **comfort}
             for n, (r, _, comfort) in jobs.items()}
    for label, (res, comfort) in off_jobs.items():
        table[label] = {**metrics.ride_metrics(res, vehicle), **comfort}
    print_ratio_table(table, f"HIL demo: {a.road}, {a.speed:g} m/s, {a.duration:g} s, {a.mode}: passive's values, "
                             f"the others as ratios vs passive (< 1: better than passive)",
                      note="'= v': the value itself where passive is 0. Command of the ideal actuator: its force (N).")
    lines = [line for _, line, _ in jobs.values() if line is not None]  # lockstep: each session vs the offline loop
    for fixed, flt, what in ((firmware, "afsmc", "fixed vs float"),
                             (force_firmware, DEMO_HIL_FORCE, "fixed vs float, inner force loop")):
        fw = results.get(fixed) if fixed else None
        if fw is None:
            lines.append(f"{what}: not compared (the fixed-point model is not available)")
            continue
        fl = results[flt]
        diff = fw.result.u - fl.result.u
        du = float(np.abs(diff).max())
        du_rms = float(np.sqrt(np.mean(diff * diff)))
        n_same = int(np.sum(np.all(fw.result.u == fl.result.u, axis=1)))
        mf, mr = fw.summary["metrics"], fl.summary["metrics"]
        lines.append(f"{what} ({fixed} vs {flt}): max |u_fixed - u_float| = {du:.4g} V (RMS {du_rms:.3g} V), "
                     f"samples with identical commands {n_same}/{fw.result.u.shape[0]}, cost1 ratio "
                     f"{mf['cost1'] / mr['cost1']:.4f}, Table V ratio {mf['cost_tableV'] / mr['cost_tableV']:.4f}")
    for line in lines:
        print(line)
    from plant.limits import run_warning

    runs_by_label = {**{f"{n} (HIL)": r.result for n, r in results.items()}, **offline}
    for label, res in runs_by_label.items():  # bump stops, tyre lift-off: one line per run that hit them
        warning = run_warning(res, vehicle, label)
        if warning:
            print(warning, file=sys.stderr)
    _join_child(overlay_child, DEMO_OVERLAY_PNG)
    _join_child(ride_child, DEMO_RIDE_PNG)
    summary = {"runs": {n: r.summary for n, r in results.items()}, "checks": lines, "plot": str(plot),
               "ride_plot": str(ride_png), "table": table,
               "offline": {label: {"controller": name, "actuator": act, "metrics": table[label]}
                           for label, name, act in DEMO_OFFLINE}}
    from afsmc_common.outputs import atomic_write_text, dumps_strict

    atomic_write_text(out / "demo.json", dumps_strict(summary, indent=2) + "\n")
    print(f"wrote {ride_png} (spectra, command, travel, tyre load) and {plot} (displacements); "
          f"CAN logs and NPZ in {', '.join(str(out / n) for n in results)}")
    return 0
