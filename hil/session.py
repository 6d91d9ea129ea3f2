"""A HIL session: plant node + ECU node on one bus, a run, its logs, NPZ and summary.

Placement of the ECU by transport: on the in-process `virtual` bus (hil.bus.InProcessBus) a
lockstep session runs the ECU inline, driven from the plant's thread by the frames queued for it
(`InlineEcu`: the nodes hand frames over through the bus without a thread switch), a real-time
one in a thread of this process; on `udp` multicast and `socketcan` it runs as a separate process
(`python -m hil.nodes.ecu_node`), so it shares nothing with the plant but the bus. `external`
runs the plant and host only, against an ECU already on the bus (a board, or `afsmc hil ecu`).

Session folder (`out_dir`):

| file | content |
|---|---|
| `plant.asc`, `plant.blf`, `plant.log` | every frame the plant node saw or sent (the wire view) |
| `ecu.asc`, `ecu.blf`, `ecu.log` | the ECU node's view (ECUs started by the session) |
| `plant.npz` | `LoopResult.arrays()` of the run plus the `hil_*` / `diag_*` records |
| `ecu.json` | the ECU's own report (E2E counts, stale cycles, failsafe, injected faults) |
| `gains.json` | the gains the ECU ran (not for passive) |
| `summary.json` | the summary printed at the end |
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from hil.bus import LOG_FORMATS, BusSpec, Link, NodeLog, open_bus, parse_bus_spec
from afsmc_common.outputs import LOG_FLUSH_MS_DEFAULT, OutputFolder, dumps_strict, log_flush_period_s
from hil.faults import kill_time_s, parse_faults
from closedloop.loop import LoopResult
from closedloop.stepper import PlantStepper
from plant.params import ConfigError, VehicleParams

from .nodes import (
    ACT_SENSOR_ID,
    COMMAND_ID,
    DIAG_ID,
    DT_S,
    FAILSAFE_AFTER_MISSES,
    RECOVER_AFTER_VALID,
    SENSOR_ID,
    SESSION_ID,
    check_controller_name,
    check_mode,
    FIXED_MODELS,
    fixed_model_error,
    RealtimeThread,
    check_cpu,
)
from .nodes.ecu_node import EcuKilled, EcuNode
from .nodes.plant_node import PlantNode

ECU_PLACEMENTS = ("auto", "inline", "thread", "process", "external")


@dataclasses.dataclass
class SessionConfig:
    controller: str = "afsmc"
    mode: str = "lockstep"
    bus: str | BusSpec = "auto"
    road: str = "iso8608:C"
    speed_mps: float = 20.0
    duration_s: float = 10.0
    seed: int = 0
    torque: str | None = None
    vehicle: VehicleParams = dataclasses.field(default_factory=VehicleParams)
    gains: object = None  # a GainSet, or None: gains_path or the controller's defaults
    gains_path: str | None = None
    faults: tuple = ()
    out_dir: str | Path | None = None
    timeout_s: float = 1.0  # lockstep: wait for a command before counting a miss
    deadline_s: float = 0.8e-3  # real-time: command k due this long after tick k
    max_delta_counter: int | None = None  # E2E counter gap accepted (None: the DBC's, 1)
    ecu: str = "auto"
    ready_timeout_s: float = 120.0  # a fresh ECU process may have to compile its kernels
    log_formats: tuple = LOG_FORMATS
    # The ECU's own log: None = only when it is a separate process. In this process (inline or a
    # thread) it sees the very frames the plant logs, and writing them twice costs ~0.1 ms of the
    # shared interpreter a sample.
    ecu_log: bool | None = None
    rt_priority: int | None = None  # SCHED_FIFO priority of both nodes (None: normal scheduling)
    cpus: tuple | None = None  # (plant CPU, ECU CPU): each node pinned to one (None: anywhere)
    force: bool = False  # replace an existing non-empty out_dir (else refused before the run)
    # Every node's CAN logs go to the kernel this often (0: at exit only): what a SIGKILL can lose.
    log_flush_ms: float = LOG_FLUSH_MS_DEFAULT
    # Real time: a SCHED_FIFO node on a process transport busy-polls for the frames it expects
    # (hil.nodes.may_spin); False: it always waits blocking.
    spin: bool = True

    def excitation(self):
        """The road and torque tables of this session's scenario (what the plant node runs on)."""
        from plant.sim import make_excitation

        return make_excitation(self.road, self.torque, duration_s=self.duration_s, speed_mps=self.speed_mps,
                               seed=self.seed, vehicle=self.vehicle)

    def validate(self) -> None:
        check_controller_name(self.controller)
        check_mode(self.mode)
        if self.ecu not in ECU_PLACEMENTS:
            raise ConfigError(f"ecu placement '{self.ecu}' must be one of {', '.join(ECU_PLACEMENTS)}")
        if not 0.0 < self.duration_s <= 3600.0:
            raise ConfigError(f"duration {self.duration_s:g} s is out of range (0, 3600]")
        if not 0.0 < self.speed_mps <= 100.0:
            raise ConfigError(f"speed {self.speed_mps:g} m/s is out of range (0, 100]")
        if not (isinstance(self.seed, int) and 0 <= self.seed <= 0xFFFFFFFF):
            raise ConfigError(f"seed {self.seed!r} must be an integer in 0..4294967295 (it travels in the session frame)")
        if not 1e-3 <= self.timeout_s <= 60.0:
            raise ConfigError(f"lockstep timeout {self.timeout_s * 1e3:g} ms is out of range [1, 60000] ms")
        if not 50e-6 <= self.deadline_s <= DT_S:
            raise ConfigError(f"real-time command deadline {self.deadline_s * 1e6:g} us is out of range [50, 1000] us")
        if self.max_delta_counter is not None and not (isinstance(self.max_delta_counter, int)
                                                       and 1 <= self.max_delta_counter <= 254):
            raise ConfigError(f"max delta counter {self.max_delta_counter!r} must be an integer in 1..254")
        log_flush_period_s(self.log_flush_ms, "log flush period")
        if self.cpus is not None:
            if len(self.cpus) != 2:
                raise ConfigError(f"cpus {self.cpus!r} must be two CPUs: (plant, ECU)")
            check_cpu(self.cpus[0], "plant cpu")
            check_cpu(self.cpus[1], "ECU cpu")
        if self.controller in FIXED_MODELS and self.ecu != "external":
            why = fixed_model_error(self.controller)
            if why:
                raise ConfigError(f"controller '{self.controller}': {why}")


@dataclasses.dataclass
class SessionResult:
    config: SessionConfig
    bus: BusSpec
    ecu_placement: str
    result: LoopResult
    hil: dict
    summary: dict
    out_dir: Path
    plant_log: dict
    ecu_report: dict | None


def default_out_dir(controller: str, mode: str) -> Path:
    return Path("out") / "hil" / f"{time.strftime('%Y%m%d-%H%M%S')}-{controller}-{mode}"


def _gains(cfg: SessionConfig):
    from closedloop.registry import resolve_gains

    return resolve_gains(cfg.controller, cfg.gains if cfg.gains is not None else cfg.gains_path)


def _record_gains(cfg: SessionConfig, gains, out_dir: Path) -> bool:
    """Write what the ECU runs to out_dir/gains.json, for the record and for an ECU process to load
    (`resolve_gains(controller, path)` reads it back): a GainSet as saved by save_gains; the
    skyhook and LQR laws' parameter vectors as a copy of the gain file they came from. False when
    there is no file to write (passive, or a law parameter array given in code)."""
    import shutil

    from closedloop.registry import get
    from firmware_model.gains import GAINS_DIR, GainSet, save_gains

    if gains is None:
        return False
    if isinstance(gains, GainSet):
        save_gains(gains, out_dir / "gains.json")
        return True
    if cfg.gains is not None:
        return False
    spec = get(cfg.controller)
    shutil.copyfile(cfg.gains_path or GAINS_DIR / spec.default_gains, out_dir / "gains.json")
    return True


class _ProcessEcu:
    """The ECU as a child process (udp / socketcan): it shares nothing with us but the bus."""

    def __init__(self, cfg: SessionConfig, spec: BusSpec, out_dir: Path, faults, gains):
        argv = [sys.executable, "-m", "hil.nodes.ecu_node", "--bus", str(spec), "--controller", cfg.controller,
                "--sessions", "1", "--out", str(out_dir), "--in-place"]
        if cfg.ecu_log is False:
            argv += ["--no-log"]
        if cfg.mode == "realtime":
            argv += ["--buffer-log", "--log-capacity", str(_log_capacity(cfg.duration_s))]
        argv += ["--log-flush-ms", repr(float(cfg.log_flush_ms))]
        if cfg.rt_priority is not None:
            argv += ["--rt-priority", str(cfg.rt_priority)]
        if cfg.cpus is not None:
            argv += ["--cpu", str(cfg.cpus[1])]
        if not cfg.spin:
            argv += ["--no-spin"]
        if gains is not None:
            argv += ["--gains", str(out_dir / "gains.json")]
        for f in faults:
            if f.kind != "kill-ecu":
                argv += ["--fault", f.text]
        if cfg.max_delta_counter is not None:
            argv += ["--max-delta-counter", str(cfg.max_delta_counter)]
        self.out_path = out_dir / "ecu.out"
        self._out = open(self.out_path, "w")
        root = Path(__file__).resolve().parents[1]
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join([str(root), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
        self.proc = subprocess.Popen(argv, stdout=self._out, stderr=subprocess.STDOUT, env=env, cwd=str(root))
        self.killed = False

    def alive(self) -> None:
        rc = self.proc.poll()
        if rc is not None:
            self._out.flush()
            tail = self.out_path.read_text().strip().splitlines()[-1:] or [f"exit code {rc}"]
            raise ConfigError(f"the ECU process exited before the session started: {tail[0]}")

    def kill(self) -> None:
        self.proc.kill()
        self.proc.wait()  # dead before the plant sends another frame
        self.killed = True

    def close(self, timeout_s: float = 10.0, raise_error: bool = True) -> None:
        try:
            if self.proc.poll() is None:
                try:
                    self.proc.wait(timeout=timeout_s)
                except subprocess.TimeoutExpired:
                    self.proc.send_signal(signal.SIGTERM)  # the node closes its logs on SIGTERM
                    try:
                        self.proc.wait(timeout=5.0)
                    except subprocess.TimeoutExpired:
                        self.proc.kill()
                        self.proc.wait()
        finally:
            self._out.close()


def _ecu_link(cfg: SessionConfig, spec: BusSpec, out_dir: Path, buffered: bool) -> Link:
    """The in-process ECU's Link on its own bus, with its log when the session keeps one (the log
    closed again if the bus does not open)."""
    log = NodeLog(out_dir, "ecu", cfg.log_formats, channel_name=spec.channel, buffered=buffered,
                  capacity=_log_capacity(cfg.duration_s),
                  flush_period_s=log_flush_period_s(cfg.log_flush_ms)) if cfg.ecu_log else None
    try:
        return Link(open_bus(spec), log, own_ids=(COMMAND_ID, DIAG_ID))
    except BaseException:
        if log is not None:
            log.close()
        raise


class _InlineLink(Link):
    """The plant's Link when the ECU runs inline (`InlineEcu`): before each read the ECU handles
    every frame queued for it on its own bus (its answers go onto the bus, into this node's
    queue). A read then waits as before (a lockstep miss still waits out its timeout), except once
    the ECU has ended: it sends nothing more, so the read does not wait."""

    def __init__(self, bus, log=None, own_ids=()):
        super().__init__(bus, log, own_ids)
        self.peer: InlineEcu | None = None

    @property
    def peer_finished(self) -> bool:
        return self.peer is not None and self.peer.done

    def recv(self, timeout):
        peer = self.peer
        if peer is not None:
            peer.pump()
            if peer.done:
                timeout = 0.0
        return super().recv(timeout)


class InlineEcu:
    """The ECU node driven from the plant's thread: a lockstep session on an in-process bus.

    The node is the same EcuNode on its own Link and bus (it sees only the CAN frames its bus
    delivers, as in a thread or a process); only who runs it differs. `EcuNode.serve_steps` is a
    generator that asks for its next frame; `pump()`, which the plant's Link calls before every
    read (`_InlineLink`), hands it each frame queued on its bus until none is left. So a lockstep
    sample is: the plant sends its sensor frame(s), its read pumps the ECU, which checks, steps
    and sends the command frame (and every 10 samples the Diag frame), and the read returns the
    command: no thread switch, no condition-variable hand-over, no GIL contention between the
    nodes (measured in docs/hil.md, "Lockstep without threads"). The frames, their order, the
    E2E counters, faults and logs are what they are with the ECU in a thread; a real-time
    session keeps the thread (its ECU must answer while the plant idles to its tick)."""

    def __init__(self, cfg: SessionConfig, spec: BusSpec, out_dir: Path, faults, gains):
        link = self.link = _ecu_link(cfg, spec, out_dir, buffered=False)
        self.stop_event = threading.Event()
        self.kill_event = threading.Event()
        self.error: BaseException | None = None
        self.killed = False
        self.done = False
        try:
            self.node = EcuNode(link, cfg.controller, gains, faults=[f for f in faults if f.kind != "kill-ecu"],
                                max_delta_counter=cfg.max_delta_counter, stop_event=self.stop_event,
                                kill_event=self.kill_event, report_dir=out_dir, honour_signals=False,
                                collect_at_reset=False)
            self._steps = self.node.serve_steps(1)
            self._advance(None, first=True)  # to its first read
        except BaseException:
            link.close()
            raise

    def _advance(self, msg, first: bool = False) -> None:
        try:
            if first:
                next(self._steps)
            else:
                self._steps.send(msg)
        except (StopIteration, EcuKilled):
            self._end()
        except BaseException as exc:
            self.error = exc
            self._end()
            raise

    def _end(self) -> None:
        if not self.done:
            self.done = True
            self.link.close()

    def pump(self) -> None:
        """Hand the ECU every frame queued for it; return when none is left (or it has ended).
        After the kill-ecu fault it is handed one more read, where it stops dead (as its thread
        does at its next read)."""
        link = self.link
        while not self.done:
            msg = link.recv(0.0)
            if msg is None and not self.kill_event.is_set():
                return
            self._advance(msg)

    def alive(self) -> None:
        if self.error is not None:
            raise self.error
        if self.done:
            raise ConfigError("the ECU ended before the session started")

    def kill(self) -> None:
        self.kill_event.set()
        self.killed = True

    def close(self, timeout_s: float = 10.0, raise_error: bool = True) -> None:
        """Stop the node where it is (it writes its report, as its thread does on the stop event)
        and close its link; then the error it raised, if any."""
        if not self.done:
            self.stop_event.set()
            for _ in range(100):  # it ends at its next read; bounded in case it does not
                if self.done:
                    break
                try:
                    self._advance(None)
                except BaseException:  # kept in self.error
                    break
            self._end()
        if self.error is not None and raise_error:
            raise self.error


class _ThreadEcu:
    """The ECU in a thread of this process (an in-process bus, real-time sessions)."""

    def __init__(self, cfg: SessionConfig, spec: BusSpec, out_dir: Path, faults, gains):
        link = self.link = _ecu_link(cfg, spec, out_dir, buffered=cfg.mode == "realtime")
        self.stop_event = threading.Event()
        self.kill_event = threading.Event()
        try:
            self.node = EcuNode(link, cfg.controller, gains, faults=[f for f in faults if f.kind != "kill-ecu"],
                                max_delta_counter=cfg.max_delta_counter, stop_event=self.stop_event,
                                kill_event=self.kill_event, report_dir=out_dir)
        except BaseException:
            link.close()
            raise
        self.error: BaseException | None = None
        self.killed = False
        self.rt_priority = cfg.rt_priority
        self.cpu = cfg.cpus[1] if cfg.cpus else None
        self.thread = threading.Thread(target=self._main, name="afsmc-ecu", daemon=True)
        self.thread.start()

    def _main(self) -> None:
        try:
            with RealtimeThread(self.rt_priority, self.cpu):  # this thread only (Linux: per thread)
                self.node.serve(1)
        except BaseException as exc:  # reported by alive() / close()
            self.error = exc
        finally:
            self.link.close()

    def alive(self) -> None:
        if self.error is not None:
            raise self.error
        if not self.thread.is_alive():
            raise ConfigError("the ECU thread ended before the session started")

    def kill(self) -> None:
        self.kill_event.set()
        self.killed = True

    def close(self, timeout_s: float = 10.0, raise_error: bool = True) -> None:
        self.thread.join(timeout_s)
        if self.thread.is_alive():
            self.stop_event.set()
            self.thread.join(5.0)
        if self.error is not None and raise_error:
            raise self.error


def run_session(cfg: SessionConfig) -> SessionResult:
    """Run one session; every log is closed on every path (errors, interrupts, a dead ECU).

    The session folder is transactional (afsmc_common.outputs.OutputFolder): the run writes into
    a temporary sibling folder that is renamed into place when complete. An existing non-empty
    folder is refused before anything runs (unless `cfg.force`), so a mistake in any option
    leaves a finished session as it was. A run interrupted after START (SIGINT, SIGTERM, an
    error) keeps what it recorded, marked `"interrupted": true` in its summary.json."""
    cfg.validate()
    faults = parse_faults(cfg.faults)
    spec = parse_bus_spec(cfg.bus)
    placement = cfg.ecu
    if placement == "auto":
        placement = ("inline" if cfg.mode == "lockstep" else "thread") if spec.in_process else "process"
    if placement == "inline" and not (spec.in_process and cfg.mode == "lockstep"):
        raise ConfigError("an inline ECU (driven by the plant's thread) needs a lockstep session on the "
                          "in-process virtual bus")
    if placement == "process" and spec.in_process:
        raise ConfigError("the virtual bus is in-process: the ECU cannot run as a separate process on it")
    if placement == "external" and spec.in_process:
        raise ConfigError("--bus virtual is in-process: no external ECU can be on it; use socketcan or udp")
    t_kill = kill_time_s(faults)
    if t_kill is not None and placement == "external":
        raise ConfigError("--fault kill-ecu needs an ECU started by the session (not an external one)")

    stepper = PlantStepper(cfg.vehicle, cfg.excitation(), actuated=cfg.controller != "passive", dt_s=DT_S)
    gains = _gains(cfg)
    final_dir = Path(cfg.out_dir) if cfg.out_dir is not None else default_out_dir(cfg.controller, cfg.mode)
    folder = OutputFolder(final_dir, force=cfg.force)
    out_dir = folder.tmp
    started = False
    try:
        has_file = _record_gains(cfg, gains, out_dir)
        if gains is not None and not has_file and placement == "process":
            raise ConfigError(f"controller '{cfg.controller}': an ECU process loads its gains from a file; pass a "
                              f"gain file (gains_path) rather than a parameter array")
        plant, plant_log, ecu, started = _run_nodes(cfg, spec, placement, faults, gains, stepper, out_dir, t_kill)
    except BaseException as exc:
        # Nothing ran (a bad bus, no ECU): the temporary folder goes and final_dir is untouched.
        # Something ran: keep it, marked interrupted.
        state = getattr(exc, "_afsmc_session", None)
        if state is not None:
            # The live nodes (bus queues, locks, a generator) must not travel on with the
            # exception: a demo worker pickles it back to its parent, which then got "cannot
            # pickle '_thread.lock'" instead of the session's own error.
            del exc._afsmc_session
        if not started and state is None:
            folder.abort()
            raise
        with _signals_deferred():
            where = _save_interrupted(cfg, spec, placement, faults, folder, state, exc)
        print(f"afsmc hil: session interrupted ({_reason(exc)}); what it recorded is in {where}", file=sys.stderr)
        raise

    with _signals_deferred():  # a second Ctrl-C must not leave the folder half-written
        try:
            res, hil, ecu_report, summary = _write_records(cfg, spec, placement, faults, plant, plant_log, ecu, out_dir,
                                                           folder.final)
        except BaseException:
            folder.abort()
            raise
        final = folder.commit()
    return SessionResult(cfg, spec, placement, res, hil, summary, final,
                         {k: final / Path(v).name for k, v in plant_log.paths.items()}, ecu_report)


def _log_capacity(duration_s: float) -> int:
    """Frames a node's buffered log preallocates: per sample the two sensor frames and a command
    frame, a Diag frame every 10, with room for duplicates and session frames (4 per sample)."""
    return 4 * int(round(duration_s / DT_S)) + 1024


def _reason(exc: BaseException) -> str:
    if isinstance(exc, KeyboardInterrupt):
        return "interrupted (SIGINT / SIGTERM)"
    return f"{type(exc).__name__}: {exc}"


class _signals_deferred:
    """SIGINT / SIGTERM held back (delivered on exit) while the records are written and the folder
    is moved into place: an interrupt there would leave neither the old folder nor the new one."""

    _SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __enter__(self):
        self._old = None
        if threading.current_thread() is threading.main_thread():
            self._old = signal.pthread_sigmask(signal.SIG_BLOCK, self._SIGNALS)
        return self

    def __exit__(self, *exc):
        if self._old is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, self._old)


def _run_nodes(cfg, spec, placement, faults, gains, stepper, out_dir, t_kill):
    plant_log = ecu = link = plant = None
    finished = started = False
    switch_s = sys.getswitchinterval()
    realtime = cfg.mode == "realtime"
    rt = RealtimeThread(cfg.rt_priority, cfg.cpus[0] if cfg.cpus else None)
    rt_entered = False
    try:
        rt.__enter__()
        rt_entered = True
        if realtime and (placement == "thread" or cfg.log_flush_ms):
            # Two nodes in one interpreter: a plant catching up on late ticks never blocks, and
            # the ECU thread would get the GIL only every 5 ms (the default switch interval). The
            # log thread likewise: holding the GIL for up to 5 ms, it would make the node miss.
            sys.setswitchinterval(1e-4)
        plant_log = NodeLog(out_dir, "plant", cfg.log_formats, channel_name=spec.channel, buffered=realtime,
                            capacity=_log_capacity(cfg.duration_s), flush_period_s=log_flush_period_s(cfg.log_flush_ms))
        link_class = _InlineLink if placement == "inline" else Link
        link = link_class(open_bus(spec), plant_log, own_ids=(SENSOR_ID, ACT_SENSOR_ID, SESSION_ID))
        if placement == "inline":
            ecu = InlineEcu(cfg, spec, out_dir, faults, gains)
            link.peer = ecu
        elif placement == "thread":
            ecu = _ThreadEcu(cfg, spec, out_dir, faults, gains)
        elif placement == "process":
            ecu = _ProcessEcu(cfg, spec, out_dir, faults, gains)
        kill_sample = None if t_kill is None else int(round(t_kill / DT_S))
        plant = PlantNode(stepper, link, controller=cfg.controller, mode=cfg.mode, faults=faults, seed=cfg.seed,
                          timeout_s=cfg.timeout_s, deadline_s=cfg.deadline_s,
                          max_delta_counter=cfg.max_delta_counter,
                          kill=ecu.kill if ecu is not None else None, kill_sample=kill_sample, spin=cfg.spin)
        plant.connect(cfg.ready_timeout_s, alive=ecu.alive if ecu is not None else None)
        started = True
        plant.start()
        plant.run()
        plant.finish(ecu_alive=not (ecu is not None and ecu.killed))
        finished = True
    except BaseException as exc:
        if started:
            exc._afsmc_session = (plant, plant_log, ecu)
        raise
    finally:
        sys.setswitchinterval(switch_s)
        if rt_entered:
            rt.__exit__(None, None, None)
        try:
            if ecu is not None:
                if not finished:
                    _abort(plant, ecu)
                ecu.close(timeout_s=10.0 if finished else 1.0, raise_error=finished)
        finally:
            if link is not None:
                link.close()
            elif plant_log is not None:
                plant_log.close()
    return plant, plant_log, ecu, started


def _ecu_report(placement, ecu, out_dir):
    if placement in ("thread", "inline") and ecu is not None and ecu.node.reports:
        return ecu.node.reports[-1]
    path = out_dir / "ecu.json"
    if path.exists():
        try:
            return json.loads(path.read_text())
        except (OSError, ValueError):
            return None
    return None


def _write_records(cfg, spec, placement, faults, plant, plant_log, ecu, out_dir, final_dir):
    res = plant.result()
    hil = plant.hil_arrays()
    ecu_report = _ecu_report(placement, ecu, out_dir)
    np.savez_compressed(out_dir / "plant.npz", **{**res.arrays(), **hil})
    summary = build_summary(cfg, spec, placement, plant, res, ecu_report, faults)
    # Paths as they will be once the folder is moved into place.
    summary["files"] = {**{f"plant.{k}": str(final_dir / v.name) for k, v in plant_log.paths.items()},
                        "npz": str(final_dir / "plant.npz")}
    summary["interrupted"] = False
    (out_dir / "summary.json").write_text(dumps_strict(summary, indent=2) + "\n")
    return res, hil, ecu_report, summary


def _save_interrupted(cfg, spec, placement, faults, folder, state, exc) -> Path:
    """What an interrupted session recorded, with a summary.json saying so; returns the folder."""
    out_dir = folder.tmp
    summary = {"interrupted": True, "reason": _reason(exc), "controller": cfg.controller, "mode": cfg.mode,
               "transport": str(spec), "ecu": placement, "road": cfg.road, "duration_s": cfg.duration_s,
               "seed": cfg.seed, "faults": [f.text for f in faults]}
    if state is not None:
        plant, plant_log, ecu = state
        if plant_log is not None:
            plant_log.close()  # idempotent; the nodes closed it already on their exit path
        if plant is not None and plant.stepper.k > 0:
            try:
                res = plant.result()
                np.savez_compressed(out_dir / "plant.npz", **{**res.arrays(), **plant.hil_arrays()})
                summary["samples"] = int(plant.stepper.k)
                summary["samples_planned"] = int(plant.n)
                summary["plant"] = plant.report()
            except Exception as e:  # the records may be what broke; keep the logs regardless
                summary["records_error"] = f"{type(e).__name__}: {e}"
        else:
            summary["samples"] = 0
        er = _ecu_report(placement, ecu, out_dir)
        if er is not None:
            summary["ecu_report"] = er
    summary["holds"] = sorted(p.name for p in out_dir.iterdir())
    summary["holds"].append("summary.json")
    (out_dir / "summary.json").write_text(dumps_strict(summary, indent=2) + "\n")
    return folder.commit_interrupted()


def _abort(plant, ecu) -> None:
    """An error or interrupt mid-session: tell the ECU to stop so that it closes its logs too."""
    if isinstance(ecu, (_ThreadEcu, InlineEcu)):
        ecu.stop_event.set()
    if plant is not None:
        try:
            plant.finish(max_wait_s=0.0, ecu_alive=False)
        except Exception:  # the bus itself may be what failed; the ECU's timeout covers that
            pass


def json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def build_summary(cfg, spec, placement, plant: PlantNode, res: LoopResult, ecu_report, faults) -> dict:
    from plant import metrics

    pr = plant.report()
    m = metrics.ride_metrics(res, cfg.vehicle) if res.x.shape[0] else {}
    fd = plant.final_diag or (plant.diags[-1] if plant.diags else None)  # a killed ECU sends no final one
    return {
        "controller": cfg.controller,
        "mode": cfg.mode,
        "transport": str(spec),
        "ecu": placement,
        "road": cfg.road,
        "speed_mps": cfg.speed_mps,
        "duration_s": cfg.duration_s,
        "seed": cfg.seed,
        "faults": [f.text for f in faults],
        "samples": pr["samples"],
        "metrics": m,
        "plant": pr,
        "ecu_report": ecu_report,
        "ecu_last_diag": None if fd is None else {
            "sample": fd.sample, "ok": fd.ok, "sensor_stale": fd.sensor_stale, "failsafe": fd.failsafe,
            "rx": dict(fd.rx), "exec_time_us": fd.exec_time_us},
        "failsafe_rules": {"enter_after_missed_cycles": FAILSAFE_AFTER_MISSES,
                           "recover_after_valid": RECOVER_AFTER_VALID},
    }


# ------------------------------------------------------------------------------------ summary

_METRIC_ROWS = (
    ("cost1", "paper cost1  sum(Z^2 + Z''^2)", ""),
    ("cost_tableV", "Table V cost  sum(Z^2)", "m^2"),
    ("heave_acc_wk_rms", "heave acc Wk RMS (ISO 2631)", "m/s^2"),
    ("susp_travel_max", "suspension travel peak", "m"),
)


def _fmt_us(p: dict) -> str:
    if not p or not p.get("n"):
        return "-"
    return f"{p['p50']:.0f} / {p['p99']:.0f} / {p['p99.9']:.0f} (max {p['max']:.0f})"


def summary_rows(s: dict) -> list[tuple[str, str]]:
    pr = s["plant"]
    rows = [("controller", s["controller"]), ("mode", s["mode"]), ("transport", f"{s['transport']} (ECU: {s['ecu']})"),
            ("samples", f"{s['samples']}  ({pr['samples_per_s']:.0f} samples/s wall)")]
    for key, label, unit in _METRIC_ROWS:
        if key in s["metrics"]:
            rows.append((label, f"{s['metrics'][key]:.5g} {unit}".rstrip()))
    rows.append(("round trip p50 / p99 / p99.9, us", _fmt_us(pr["rtt_us"])))
    if s["mode"] == "realtime":
        rows.append(("tick lateness p50 / p99 / p99.9, us", _fmt_us(pr["lateness_us"])))
        rows.append(("plant overruns (> 1 ms late)", str(pr["overruns"])))
    rows.append(("deadline misses" if s["mode"] == "realtime" else "lockstep misses (timeouts)", str(pr["misses"])))
    inj = {k: v for k, v in pr["faults"]["counts"].items() if v}
    er = s.get("ecu_report") or {}
    if er:
        inj_e = {k: v for k, v in er.get("faults", {}).get("counts", {}).items() if v}
    else:
        inj_e = {}
    if s["faults"]:
        rows.append(("faults", ", ".join(s["faults"])))
        rows.append(("injected @plant (sensor)", ", ".join(f"{k} {v}" for k, v in inj.items()) or "0"))
        rows.append(("injected @ecu (command)", ", ".join(f"{k} {v}" for k, v in inj_e.items()) or "0"))
    rej = {k: v for k, v in pr["command_rx"].items() if v and k not in ("ok",)}
    rows.append(("plant E2E on commands", ", ".join(f"{k} {v}" for k, v in rej.items()) or "all ok"))
    if er:
        rej_e = {k: v for k, v in er["sensor_rx"].items() if v and k not in ("ok",)}
        rows.append(("ECU E2E on sensors", ", ".join(f"{k} {v}" for k, v in rej_e.items()) or "all ok"))
        rows.append(("ECU stale cycles", str(er["stale_cycles"])))
    elif s.get("ecu_last_diag"):
        d = s["ecu_last_diag"]
        rows.append((f"ECU E2E on sensors (Diag of sample {d['sample']})",
                     ", ".join(f"{k} {v}" for k, v in d["rx"].items() if v) or "all ok"))
    fs = pr["failsafe"]
    text = f"plant {fs['entries']} (cycles {fs['failsafe_cycles']})"
    if er:
        text += f", ECU {er['failsafe']['entries']} (cycles {er['failsafe']['failsafe_cycles']})"
    rows.append(("failsafe entries", text))
    if pr["killed_at_sample"] is not None:
        rows.append(("ECU killed at sample", str(pr["killed_at_sample"])))
    return rows


def print_summary(s: dict, console=None) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"HIL session: {s['controller']}, {s['mode']}, {s['road']}, {s['duration_s']:g} s")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    for k, v in summary_rows(s):
        table.add_row(k, v)
    (console or Console()).print(table)
