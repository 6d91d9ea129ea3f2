"""The controller ECU node: the firmware model behind the frame interface.

It knows the car only through the sensor frames' decoded, quantised values and answers each
with a command frame (valve volts, the sample index answered, status bits) and every 10 samples a
diagnostic frame. A host steers it with session frames:

- RESET: controller back to power-on, answered with a Diag frame (the host's "ECU is alive");
- START (mode, kind, seed): a run begins; the seed seeds this node's fault injector;
- STOP: a final Diag frame with the receive counters, the run ends.

Per cycle (a sensor frame arriving, or in real-time mode a 1 ms period passing without one):

- usable sensor frame (E2E OK / OK_SOME_LOST): controller step, command `Ok`;
- REPEATED frame: ignored (no new cycle: it is the same sample again);
- corrupt / wrong length / jumped counter, or no frame within 1.5 ms in real-time mode: a stale
  cycle, the previous command repeated with `SensorStale`, addressed to the last valid sample
  plus the stale cycles since;
- a controller that reads the actuator's PL and xv (the force family) needs the sample's
  actuator-sensor frame too: the cycle is valid when both frames of one sample index are usable;
  an actuator-sensor frame that fails E2E, or a sensor frame whose partner has not come when the
  next sensor frame (or the real-time stale time) arrives, makes the cycle stale as above;
- FAILSAFE_AFTER_MISSES consecutive stale cycles: failsafe, the failsafe command
  (`hil.nodes.failsafe_command`, today 0 V) with `Failsafe`, the controller
  reset (its integrals describe a loop that no longer exists); RECOVER_AFTER_VALID consecutive
  valid frames leave it (the controller runs on those, its output withheld until the last).

A valid cycle's E2E check, decode, controller step and command encode are one compiled call
(`hil.nodes.ecu_fast`, on the receivers' and the controller's own arrays); its duration is the
cycle's exec time (`ecu.json` `exec_time_us`, the Diag frame's ExecTime). The rest of the cycle
(stale cycles, the failsafe monitor and its command, diag, faults, sends) stays here.

Run it alone with `afsmc hil ecu` (or `python -m hil.nodes.ecu_node`) against a plant on a real bus.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path

import numpy as np

from firmware_model import reference as ref
from hil.ecu_args import add_ecu_args
from hil.bus import LOG_FORMATS, Link, NodeLog, open_bus, parse_bus_spec
from hil.faults import FaultInjector, parse_faults
from canframes import (
    ActSensorFrame,
    CommandFrame,
    DiagFrame,
    E2EStatus,
    SensorFrame,
    SessionCommand,
    SessionFrame,
    SessionMode,
)
from canframes.codec import RX_COUNTER_FIELDS, rx_counters
from afsmc_common import ConfigError, interrupts
from afsmc_common.outputs import OutputFolder, dumps_strict, log_flush_period_s

from .ecu_fast import R_SAMPLE, R_SAT, R_STEPPED, WANT_ANY, WANT_NONE, FastPath
from . import (
    ACT_SENSOR_ID,
    COMMAND_ID,
    CONTROLLER_KINDS,
    DIAG_EVERY_SAMPLES,
    DIAG_ID,
    DIAG_MIN_SLACK_S,
    DT_S,
    ECU_SPIN_EARLY_S,
    ECU_SPIN_LATE_S,
    READS_ACT_SENSORS,
    SENSOR_ID,
    SESSION_ID,
    START_LEAD_S,
    FailsafeMonitor,
    NoGC,
    RealtimeThread,
    check_cpu,
    collect_and_freeze,
    e2e_counts,
    failsafe_command,
    make_node_controller,
    may_spin,
    percentiles_us,
)

#: Real-time mode: a sensor frame later than this after the previous one makes a stale cycle,
#: then one more per further millisecond.
STALE_AFTER_S = 1.5 * DT_S
#: Real-time: after answering a sensor frame that came at t, the ECU lets its log thread write until
#: t + this (the next frame is due at t + 1 ms; 0.3 ms kept for its jitter).
LOG_IDLE_UNTIL_S = 0.7 * DT_S
_POLL_S = 0.05  # how often a waiting ECU looks at its stop / kill events


class _SumOfReceivers:
    """The Diag frame's receive counters over both sensor-side streams (sensor and actuator-sensor
    frames) of a force-family ECU: a mapping with canframes.RX_COUNTER_FIELDS keys."""

    def __init__(self, *receivers):
        self.receivers = receivers

    def keys(self):
        return RX_COUNTER_FIELDS

    def get(self, field, default=0):
        return sum(rx_counters(r)[field] for r in self.receivers)

    def __getitem__(self, field):
        return self.get(field)


def warm_up_ecu_kernels(ctrl, controller: str, command=None, sensor=None, act=None) -> None:
    """Compile (or load from the cache) every kernel an ECU node running `controller` calls in a
    session: its controller's step (`ctrl`, a node controller, reset after), the frames' codecs
    and the per-frame compiled calls (FastPath). Nothing here touches the plant's kernels, so
    `afsmc demo` runs it for a firmware in one worker while the other compiles the plant
    (`afsmc_cli.hil_cmds.demo_warm_ecu`). `command`, `sensor`, `act`: the node's frame objects
    (new ones by default)."""
    command = CommandFrame() if command is None else command
    sensor = SensorFrame() if sensor is None else sensor
    act = ActSensorFrame() if act is None else act
    reads_act = controller in READS_ACT_SENSORS
    ctrl.step(np.zeros((4, 7 if reads_act else 5)))
    ctrl.reset()
    command.encode(0, np.zeros(4), 0)
    sensor.decode(sensor.encode(0, np.zeros((4, 5)), 0))
    act.decode(act.encode(0, np.zeros((4, 2)), 0))
    # The per-frame compiled calls (compiled or loaded from the cache here, not mid-session).
    FastPath(ctrl, controller, sensor.receiver(), act.receiver())


class EcuKilled(Exception):
    """The kill-ecu fault in thread mode: the node stops dead, mid-session."""


class EcuNode:
    def __init__(self, link: Link, controller: str, gains=None, *, faults=(), max_delta_counter: int | None = None,
                 stop_event: threading.Event | None = None, kill_event: threading.Event | None = None,
                 idle_timeout_s: float = 30.0, report_dir: Path | None = None, spin: bool = True,
                 honour_signals: bool = True, collect_at_reset: bool = True):
        self.link = link
        # False for an ECU driven inline by the plant's thread (hil.session's lockstep scheduler):
        # the plant's loop honours SIGINT / SIGTERM; the ECU's steps do not raise in its middle.
        self.honour_signals = honour_signals
        # False when the node shares its interpreter with a plant node, which collects and freezes
        # right before START (PlantNode.start): one full collection per session, not two.
        self.collect_at_reset = collect_at_reset
        self.controller_name = controller
        self.ctrl = make_node_controller(controller, gains)
        self.kind = CONTROLLER_KINDS[controller]
        self.reads_act = controller in READS_ACT_SENSORS  # needs the actuator-sensor frame too
        self.faults = parse_faults(faults)
        self.max_delta_counter = max_delta_counter
        self.stop_event = stop_event or threading.Event()
        self.kill_event = kill_event or threading.Event()
        self.idle_timeout_s = idle_timeout_s
        self.spin = spin  # real time: may busy-poll for the next sensor frame (may_spin decides)
        self.report_dir = Path(report_dir) if report_dir else None
        self.reports: list[dict] = []
        self.in_session = False  # between START and the session's end
        self._t_start = 0.0  # perf_counter when the session's START arrived
        self._sensor = SensorFrame()
        self._act = ActSensorFrame()
        self._command = CommandFrame()
        self._diag = DiagFrame()
        self._session_rx = SessionFrame().receiver(max_delta_counter=254)
        self._session = SessionFrame()
        self._diag_counter = 0
        self._warm_up()

    def _warm_up(self) -> None:
        # First calls compile / load numba kernels; do it before telling the host we are ready.
        warm_up_ecu_kernels(self.ctrl, self.controller_name, self._command, self._sensor, self._act)

    # ------------------------------------------------------------------------------ sending

    def _send_diag(self, sample: int, *, ok: bool, stale: bool, failsafe: bool, rx=None, exec_us: int = 0) -> None:
        d = getattr(self.ctrl, "diag", None)
        d = np.asarray(d, dtype=np.float64) if d is not None else np.zeros((4, ref.N_DIAG))
        if d.ndim != 2 or d.shape[0] != 4 or d.shape[1] <= ref.D_PHI:
            d = np.zeros((4, ref.N_DIAG))
        data = self._diag.encode(sample, self._diag_counter, kind=self.kind, fd_n=d[:, ref.D_FD], s=d[:, ref.D_S],
                                 phi_hat=d[:, ref.D_PHI], rx=rx, exec_time_us=exec_us, ok=ok,
                                 sensor_stale=stale, failsafe=failsafe)
        self._diag_counter += 1
        self.link.send(self._diag.message(data))

    # ------------------------------------------------------------------------------ serving

    def serve(self, sessions: int = 1) -> list[dict]:
        """Answer RESETs and run sessions until `sessions` runs are done (0: until stopped)."""
        try:
            with interrupts.honoured():
                self._drive(self.serve_steps(sessions))
        except EcuKilled:
            pass
        return self.reports

    def _drive(self, steps) -> None:
        """Run `serve_steps` on this thread: each frame it asks for is read from the bus."""
        try:
            req = next(steps)
            while True:
                timeout, due = req
                msg = self.link.recv(timeout) if due is None else self._recv_realtime(timeout, due)
                req = steps.send(msg)
        except StopIteration:
            return

    def serve_steps(self, sessions: int = 1):
        """`serve` as a generator: it yields `(timeout_s, due)` where the node reads the next frame
        (due: the perf_counter time a real-time sensor frame is expected, for the busy-poll window;
        None: a plain read) and is sent the frame, or None when none came within the timeout. A
        thread drives it from the bus (`serve`); a lockstep session on an in-process bus drives it
        from the plant's thread with the frames queued for this node (hil.session.InlineEcu), so
        that the two nodes hand frames over without a thread switch. Raises EcuKilled on the
        kill-ecu fault."""
        done = 0
        while not self.stop_event.is_set() and (sessions == 0 or done < sessions):
            ctl = yield from self._wait_session()
            if ctl is None:
                break
            report = yield from self._run(ctl)
            self.reports.append(report)
            self._write_report(report)
            done += 1

    def _check_kill(self) -> None:
        if self.kill_event.is_set():
            raise EcuKilled()

    def _session_frame(self, msg):
        if self._session_rx.check(msg.arbitration_id, msg.data).usable:
            return self._session.decode(msg.data)
        return None

    def _wait_session(self):
        """Idle: answer RESET with a Diag frame; return the START control (None when stopped)."""
        while not self.stop_event.is_set():
            self._check_kill()
            if self.honour_signals:
                interrupts.check()
            msg = yield (_POLL_S, None)
            if msg is None or msg.arbitration_id != SESSION_ID:
                continue
            ctl = self._session_frame(msg)
            if ctl is None:
                continue
            if ctl.command == SessionCommand.RESET:
                self.ctrl.reset()
                # Collect now, while the host waits for our answer; after START a collection of
                # this interpreter's ~10^6 objects would cost the first 100+ samples.
                if self.collect_at_reset:
                    collect_and_freeze()
                self._send_diag(0, ok=True, stale=False, failsafe=False)
            elif ctl.command == SessionCommand.START:
                if ctl.kind != self.kind:
                    print(f"afsmc ecu: ignoring START for kind {ctl.kind.name.lower()}: this ECU runs "
                          f"{self.controller_name}", file=sys.stderr)
                    continue
                self._t_start = time.perf_counter()
                return ctl
        return None

    def _recv_realtime(self, timeout: float, due: float):
        """The next frame, busy-polled from ECU_SPIN_EARLY_S before the sensor frame `due`
        (perf_counter) to ECU_SPIN_LATE_S after it, waited for otherwise; None when `timeout`
        passes or the spin window opens (the caller's loop comes back)."""
        now = time.perf_counter()
        lo = due - ECU_SPIN_EARLY_S
        if now < lo:
            return self.link.recv(min(timeout, lo - now))
        hi = due + ECU_SPIN_LATE_S
        if now < hi:
            return self.link.poll(min(hi, now + timeout))
        return self.link.recv(timeout)

    def _run(self, ctl):
        self.in_session = True
        with NoGC(collect=False):  # collected when RESET was answered
            report = yield from self._run_session(ctl)
        self.in_session = False
        return report

    def _run_session(self, ctl) -> dict:
        realtime = ctl.mode == SessionMode.REALTIME
        ctrl = self.ctrl
        ctrl.reset()
        sensor_rx = self._sensor.receiver(self.max_delta_counter)
        reads_act = self.reads_act
        act_rx = self._act.receiver(self.max_delta_counter) if reads_act else None
        rx_for_diag = _SumOfReceivers(sensor_rx, act_rx) if reads_act else sensor_rx
        monitor = FailsafeMonitor()
        injector = FaultInjector(self.faults, "ecu", ctl.seed, self.link.send)
        cmd = self._command
        n_cap = ctl.n_samples if 0 < ctl.n_samples <= 10_000_000 else 100_000
        exec_s = np.full(n_cap, np.nan)
        last_out = np.zeros(4)
        fs_out = np.zeros(4)  # the failsafe command, preallocated
        # The per-frame compiled calls (hil/nodes/ecu_fast.py) on the receivers' state arrays and
        # the controller's own. The force family's sample: the sensor frame's (4, 5) and the
        # actuator frame's (4, 2) side by side in fast.io.full, the inner loop's (4, 7) row; each
        # half waits in fast.pend_s / fast.pend_a for its partner.
        fast = FastPath(ctrl, self.controller_name, sensor_rx, act_rx)
        res = fast.res
        full, pend_s, pend_a = fast.io.full, fast.pend_s, fast.pend_a
        fused_dt = 0.0  # the last fused call's duration (its exec time)
        pend_s_k = pend_a_k = -1  # sample index of the frame waiting for its partner (-1: none)
        incomplete_cycles = 0  # stale cycles for want of a usable actuator-sensor frame
        last_valid_k = -1
        since_valid = 0
        counter = 0
        valid_cycles = stale_cycles = missing_cycles = 0
        diag_pending = False
        diag_sent = diag_deferred = 0
        ok_bit = stale_bit = failsafe_bit = False
        t_last_arrival = None
        t_last_frame = time.perf_counter()
        stopped_by = "stop"
        k = 0
        missing_since_arrival = 0  # real-time stale cycles since the last sensor frame arrived
        n_run = ctl.n_samples  # 0: open-ended
        spin = realtime and self.spin and may_spin(self.link.in_process)
        while True:
            if self.stop_event.is_set():
                stopped_by = "stop-event"
                break
            if self.honour_signals:
                interrupts.check()  # SIGTERM / SIGINT (an ECU process): end here, between frames
            stale_at = None
            timeout = _POLL_S
            if realtime and t_last_arrival is not None:
                stale_at = t_last_arrival + STALE_AFTER_S + DT_S * missing_since_arrival
                timeout = min(_POLL_S, max(0.0, stale_at - time.perf_counter()))
            due = None
            if spin:
                # When the next sensor frame is due: the first comes START_LEAD_S after START.
                due = (self._t_start + START_LEAD_S if t_last_arrival is None
                       else t_last_arrival + DT_S * (1 + missing_since_arrival))
            msg = yield (timeout, due)  # the next frame (_drive: _recv_realtime or link.recv)
            self._check_kill()
            now = time.perf_counter()
            # This frame's cycles, in order: 2 (a valid sample, stepped and its command encoded in
            # fast.command by the frame's fused call), 1 (a valid sample in the row, to step) or 0
            # (stale). A sensor frame can close its predecessor's cycle (stale: no partner came) and
            # open its own.
            cycles = []
            if msg is None:
                if now - t_last_frame > self.idle_timeout_s:
                    stopped_by = "idle-timeout"
                    break
                over = n_run and last_valid_k + since_valid + 1 >= n_run  # nothing more is due
                if stale_at is None or now < stale_at or over:
                    continue
                t_cycle = stale_at - (STALE_AFTER_S - DT_S)  # when the frame would have come
                missing_since_arrival += 1
                if pend_s_k >= 0:  # its sensor frame came, the actuator frame did not
                    pend_s_k = -1
                    incomplete_cycles += 1
                else:
                    missing_cycles += 1
                cycles.append(0)
            else:
                t_last_frame = now
                fid = msg.arbitration_id
                if fid == SESSION_ID:
                    c = self._session_frame(msg)
                    if c is not None and c.command in (SessionCommand.STOP, SessionCommand.RESET):
                        stopped_by = c.command.name.lower()
                        break
                    continue
                if fid == ACT_SENSOR_ID and reads_act:
                    data = msg.data if type(msg.data) is bytes else bytes(msg.data)
                    t0 = time.perf_counter()
                    status = fast.act(fid, data, pend_s_k, counter)  # steps when it completes pend_s_k
                    fused_dt = time.perf_counter() - t0
                    if status == E2EStatus.REPEATED:
                        continue
                    if status <= E2EStatus.OK_SOME_LOST:
                        if res[R_STEPPED]:  # it completed the waiting sensor frame's sample
                            # (straight into the row: pend_a keeps the frame still waiting, if any)
                            k = int(res[R_SAMPLE])
                            pend_s_k = -1
                            cycles.append(2)
                        else:  # arrived first (or its sensor frame was lost): wait for the partner
                            pend_a_k = int(res[R_SAMPLE])  # its values are in pend_a
                            continue
                    elif pend_s_k >= 0:  # the waiting sample's second frame is bad
                        pend_s_k = -1
                        incomplete_cycles += 1
                        cycles.append(0)
                    else:
                        continue  # its sensor frame already made the cycle stale
                elif fid != SENSOR_ID:
                    continue
                else:
                    data = msg.data if type(msg.data) is bytes else bytes(msg.data)
                    # Without the inner loop every usable sensor frame is a sample: check, decode,
                    # step and encode in the one call. The force family steps when the frame
                    # completes the waiting actuator frame's sample, unless a previous sensor
                    # frame still waits: its stale cycle (a failsafe entry resets the controller)
                    # comes first, and the step after it (cycle 1).
                    want = WANT_ANY if not reads_act else (pend_a_k if pend_s_k < 0 else WANT_NONE)
                    t0 = time.perf_counter()
                    status = fast.sensor(fid, data, want, counter)
                    fused_dt = time.perf_counter() - t0
                    if status == E2EStatus.REPEATED:
                        continue
                    t_last_arrival = t_cycle = now
                    missing_since_arrival = 0
                    if pend_s_k >= 0:  # the previous sample's actuator frame never came
                        pend_s_k = -1
                        incomplete_cycles += 1
                        cycles.append(0)
                    if status <= E2EStatus.OK_SOME_LOST:
                        ks = int(res[R_SAMPLE])
                        if res[R_STEPPED]:  # without the inner loop, or its actuator frame came first
                            k = ks
                            if reads_act:
                                pend_a_k = -1
                            cycles.append(2)
                        elif ks == pend_a_k:  # its actuator frame came first, after a stale cycle
                            k = ks
                            full[:, :5] = pend_s
                            full[:, 5:] = pend_a
                            pend_a_k = -1
                            cycles.append(1)
                        else:  # its values are in pend_s
                            pend_s_k = ks
                    else:
                        cycles.append(0)
            for cycle in cycles:
                if cycle:
                    if cycle == 1:
                        t0 = time.perf_counter()
                        fast.step(k, counter)
                        dt_exec = time.perf_counter() - t0
                    else:
                        dt_exec = fused_dt  # E2E check, decode, step and encode
                    if valid_cycles < n_cap:
                        exec_s[valid_cycles] = dt_exec
                    valid_cycles += 1
                    last_valid_k = k
                    since_valid = 0
                    active = monitor.update(True)
                    if active:
                        out = fs_out
                        failsafe_command(out)
                    else:
                        # The controller's own output array: only its next step (or a failsafe
                        # entry's reset, after which fs_out is sent) changes it.
                        out = fast.io.u
                    ok_bit, stale_bit, failsafe_bit = not active, False, active
                    exec_us = int(round(dt_exec * 1e6))
                else:
                    stale_cycles += 1
                    since_valid += 1
                    k = max(0, last_valid_k + since_valid)
                    was = monitor.active
                    active = monitor.update(False)
                    if active and not was:
                        ctrl.reset()
                    if active:
                        out = fs_out
                        failsafe_command(out)
                    else:
                        out = last_out
                    ok_bit, stale_bit, failsafe_bit = False, True, active
                    exec_us = 0
                last_out = out
                if cycle and ok_bit and res[R_SAT] >= 0:  # the fused call's command, as encoded
                    cmd.saturated += int(res[R_SAT])
                    data = fast.command.tobytes()
                else:  # (a NaN volt raises here, as CommandFrame.encode does)
                    data = cmd.encode(k, out, counter, ok=ok_bit, sensor_stale=stale_bit, failsafe=failsafe_bit)
                counter += 1
                injector.send(cmd.message(data), k * DT_S)
                if k % DIAG_EVERY_SAMPLES == 0:
                    diag_pending = True
                if diag_pending:
                    slack = (t_cycle + DT_S - time.perf_counter()) if realtime else 1.0
                    if slack >= DIAG_MIN_SLACK_S:
                        self._send_diag(k, ok=ok_bit, stale=stale_bit, failsafe=failsafe_bit, rx=rx_for_diag,
                                        exec_us=exec_us)
                        diag_sent += 1
                        diag_pending = False
                    else:
                        diag_deferred += 1
            if realtime and cycles:
                # Until shortly before the next sensor frame is due, the log thread may write.
                self.link.idle(t_cycle + LOG_IDLE_UNTIL_S)
        injector.close()
        if stopped_by in ("stop", "reset"):
            self._send_diag(max(0, last_valid_k), ok=ok_bit, stale=stale_bit, failsafe=failsafe_bit, rx=rx_for_diag)
        report = {
            "controller": self.controller_name,
            "kind": self.kind.name.lower(),
            "mode": "realtime" if realtime else "lockstep",
            "seed": ctl.seed,
            "ended_by": stopped_by,
            "valid_cycles": valid_cycles,
            "stale_cycles": stale_cycles,
            "missing_cycles": missing_cycles,
            "last_valid_sample": last_valid_k,
            "commands_sent": counter,
            "diag_sent": diag_sent,
            "diag_deferred": diag_deferred,
            "sensor_rx": e2e_counts(sensor_rx),
            "failsafe": monitor.report(),
            "faults": injector.report(),
            "exec_time_us": percentiles_us(exec_s[: min(valid_cycles, n_cap)]),
            "busy_polled": spin,
        }
        generated = getattr(self.ctrl, "generated", None)
        if generated is not None:  # a fixed-point firmware: which of its two steps (the same integers) ran
            report["firmware_step"] = "generated" if generated else "generic"
        if reads_act:
            report["act_sensor_rx"] = e2e_counts(act_rx)
            report["incomplete_cycles"] = incomplete_cycles
        return report

    def _write_report(self, report: dict) -> None:
        if self.report_dir is None:
            return
        path = self.report_dir / "ecu.json"
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(dumps_strict(report, indent=2) + "\n")
        tmp.replace(path)  # a reader never sees half a report


# ---------------------------------------------------------------------------------------- CLI


def _load_gains(path, controller):
    from closedloop.registry import resolve_gains

    return resolve_gains(controller, path)


def run_ecu(args) -> int:
    """The ECU node on its own (`afsmc hil ecu`). Its `--out` folder is transactional: written in a
    temporary sibling and moved into place at exit, which Ctrl-C (SIGINT) and SIGTERM reach through
    the normal path (logs closed and complete, `summary.json` saying whether a session was cut)."""
    spec = parse_bus_spec(args.bus)
    if spec.in_process:
        raise ConfigError("--bus virtual is in-process: an ECU on its own needs socketcan:IFACE or udp:GROUP "
                          "(use `afsmc hil session` to run both nodes on the virtual bus)")
    if args.sessions < 0:
        raise ConfigError(f"--sessions {args.sessions} must be >= 0")
    if args.idle_timeout <= 0:
        raise ConfigError(f"--idle-timeout {args.idle_timeout:g} s must be > 0")
    check_cpu(args.cpu, "--cpu")
    flush_s = log_flush_period_s(args.log_flush_ms)
    faults = parse_faults(args.fault)
    if any(f.kind == "kill-ecu" for f in faults):
        raise ConfigError("--fault kill-ecu is the session's to apply; an ECU does not kill itself")
    gains = _load_gains(args.gains, args.controller)
    folder = out = None
    if args.out and getattr(args, "in_place", False):
        out = Path(args.out)  # a session's own temporary folder: the session commits it
    elif args.out:
        folder = OutputFolder(args.out, force=getattr(args, "force", False))
        out = folder.tmp
    node = None
    interrupted: BaseException | None = None
    if flush_s and out and not args.no_log:
        # The log thread shares the GIL with the node: at the default 5 ms switch interval it
        # could hold it through a whole sample.
        sys.setswitchinterval(1e-4)
    try:
        with RealtimeThread(args.rt_priority, args.cpu):
            log = (NodeLog(out, "ecu", LOG_FORMATS, channel_name=spec.channel, buffered=args.buffer_log,
                           capacity=getattr(args, "log_capacity", 4096), flush_period_s=flush_s)
                   if out and not args.no_log else None)
            try:
                link = Link(open_bus(spec), log, own_ids=(COMMAND_ID, DIAG_ID))
            except BaseException:
                if log:
                    log.close()
                raise
            try:
                node = EcuNode(link, args.controller, gains, faults=faults, max_delta_counter=args.max_delta_counter,
                               idle_timeout_s=args.idle_timeout, report_dir=out, spin=not args.no_spin)
                print(f"afsmc ecu: {args.controller} on {spec}, ready", flush=True)
                node.serve(args.sessions)
            except KeyboardInterrupt as exc:  # SIGINT or SIGTERM, honoured between polls (afsmc_common.interrupts)
                interrupted = exc
            finally:
                link.close()
    except BaseException:
        if folder is not None:
            if node is None:
                folder.abort()  # nothing served: leave no folder behind
            else:
                folder.commit_interrupted()
        raise
    if folder is not None:
        cut = node is not None and node.in_session
        (out / "summary.json").write_text(dumps_strict({
            "interrupted": bool(cut), "stopped_by": "signal" if interrupted else "sessions done",
            "sessions_completed": len(node.reports) if node else 0,
            "holds": sorted([p.name for p in out.iterdir()] + ["summary.json"])}, indent=2) + "\n")
        where = folder.commit_interrupted() if cut else folder.commit()
        print(f"afsmc ecu: records in {where}", file=sys.stderr)
    return 0


def main(argv: list[str] | None = None) -> int:
    # SIGTERM from a session (or Ctrl-C) ends the node through the normal path, logs closed and
    # files complete; inside the serving loop at the next poll, not wherever it lands.
    interrupts.install()
    parser = argparse.ArgumentParser(prog="afsmc-ecu", description="the HIL's controller ECU node")
    add_ecu_args(parser)
    parser.add_argument("--in-place", action="store_true", help=argparse.SUPPRESS)  # a session's child
    # A session's child: frames to preallocate for --buffer-log (growing the store mid-run copies
    # it, milliseconds at 10^5 frames).
    parser.add_argument("--log-capacity", type=int, default=4096, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    try:
        return run_ecu(args)
    except ConfigError as exc:
        print(f"afsmc ecu: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
