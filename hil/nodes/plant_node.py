"""The plant node: the simulated car behind the frame interface, and the session's clock.

Per sample k it publishes a sensor frame (the values of `PlantStepper.sensors()`, which the
frame quantises) and, when the session's controller reads the actuator's PL and xv (the force
family), right after it the actuator-sensor frame of the same k (`PlantStepper.actuator_sensors()`;
the other sessions leave the bus as it was: on a real 2 Mbit/s bus its 245.5 us would delay their
command, docs/can.md), waits for the command answering k, applies the latest valid command (zero-order
hold) over the interval and steps the physics:

- lockstep: the wait for command k ends when it arrives or after `timeout_s` (a miss); the plant
  is paced by the ECU, so a session is bit-identical to the offline loop with CAN quantisation;
- real-time: sample k is due at `t0 + k * 1 ms` (absolute deadlines on `time.perf_counter`, so a
  late sample does not shift the later ones); command k must arrive by `tick + deadline_s`, else
  it is a deadline miss and the newest valid command received so far is held. The plant's own
  lateness against its tick is recorded apart (jitter, overruns).

Failsafe (docs/hil.md): FAILSAFE_AFTER_MISSES consecutive samples without a valid command for
that sample -> the failsafe command (`hil.nodes.failsafe_command`: today 0 V) from that sample on; RECOVER_AFTER_VALID consecutive
valid commands -> the commands apply again. After DEAD_AFTER_MISSES consecutive misses a lockstep
plant waits at most 1 ms per sample (the ECU is gone; the full timeout each sample would stall
the run) until a valid command comes back.

The plant also plays the session host: RESET until the ECU answers with a Diag frame, START,
and STOP at the end (then it collects the ECU's final Diag frame with its receive counters).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from afsmc_common import interrupts
from hil.bus import Link
from hil.faults import ACT_FAULTED_IDS, FaultInjector
from canframes import (
    ActSensorFrame,
    CommandFrame,
    E2EStatus,
    DiagData,
    DiagFrame,
    SensorFrame,
    SessionCommand,
    SessionFrame,
)
from closedloop.loop import LoopResult
from closedloop.stepper import PlantStepper
from plant.params import ConfigError
from plant.sim import Excitation

from . import (
    COMMAND_ID,
    CONTROLLER_KINDS,
    DEAD_AFTER_MISSES,
    DIAG_ID,
    DT_S,
    FAILSAFE_ACTION,
    READS_ACT_SENSORS,
    PLANT_SPIN_S,
    SPIN_S,
    START_LEAD_S,
    FailsafeAction,
    FailsafeMonitor,
    NoGC,
    check_mode,
    collect_and_freeze,
    failsafe_command,
    e2e_counts,
    may_spin,
    percentiles_us,
)

#: Real-time: the log thread stops writing this long before the plant's spin to the tick begins.
LOG_MARGIN_S = 100e-6
_RESET_EVERY_S = 0.05
REJECTED = -2  # _handle: a command frame that failed E2E (not a sample index)


class PlantNode:
    def __init__(self, stepper: PlantStepper, link: Link, *, controller: str, mode: str = "lockstep",
                 faults=(), seed: int = 0, timeout_s: float = 1.0, deadline_s: float = 0.8e-3,
                 max_delta_counter: int | None = None, kill: Callable[[], None] | None = None,
                 kill_sample: int | None = None, failsafe_action: FailsafeAction = FAILSAFE_ACTION,
                 spin: bool = True):
        self.stepper = stepper
        self.failsafe_action = failsafe_action
        self.spin = spin  # real time: may busy-poll for its command (may_spin decides)
        self.busy_polled = False  # whether the run did
        self.link = link
        self.controller = controller
        self.kind = CONTROLLER_KINDS[controller]
        self.sends_act = controller in READS_ACT_SENSORS  # the actuator-sensor frame every sample
        self.mode = check_mode(mode)
        self.seed = int(seed)
        self.timeout_s = float(timeout_s)
        self.deadline_s = float(deadline_s)
        self.kill = kill
        self.kill_sample = kill_sample
        self.killed_at: int | None = None
        self.killed_at_t_s: float | None = None  # wall clock (time.time, the logs' clock) of the kill
        self.injector = FaultInjector(faults, "plant", seed, link.send)
        # The actuator-sensor frames: the same faults, drawn apart (the sensor stream's draws stay
        # what they were before this frame existed).
        self.act_injector = FaultInjector(faults, "plant", seed, link.send, faulted_ids=ACT_FAULTED_IDS, stream="act")
        self._sensor = SensorFrame()
        self._act = ActSensorFrame()
        self._cmd = CommandFrame()
        self._diag = DiagFrame()
        self._session = SessionFrame()
        self.cmd_rx = self._cmd.receiver(max_delta_counter)
        self._diag_rx = self._diag.receiver(max_delta_counter=254)
        self.monitor = FailsafeMonitor()
        n = stepper.n_samples
        self.n = n
        self.sensors = np.zeros((n, 4, 5))
        self.act_sensors = np.zeros((n, 4, 2))  # [PL, xv] per corner as the actuator frame carried them
        self.cmd_valid = np.zeros(n, dtype=bool)
        self.cmd_sample = np.full(n, -1, dtype=np.int64)
        self.cmd_alive = np.full(n, -1, dtype=np.int64)  # alive counter of the applied frame
        self.cmd_bits = np.zeros((n, 3), dtype=bool)  # ok, sensor_stale, failsafe of the applied frame
        self.failsafe = np.zeros(n, dtype=bool)
        self.t_send_s = np.full(n, np.nan)
        self.rtt_s = np.full(n, np.nan)
        self.lateness_s = np.full(n, np.nan)
        self.diags: list[DiagData] = []
        self.final_diag: DiagData | None = None
        self._latest_volts = np.zeros(4)
        self._failsafe_u = np.zeros(4)  # preallocated: the loop allocates nothing per sample
        self._latest_bits = (False, False, False)
        self._latest_sample = -1
        self._latest_alive = -1
        self._session_counter = 0
        self._k_sent = -1
        self._running = False
        self.late_commands = 0  # usable commands for the current or an earlier sample after the wait
        self.other_sample_commands = 0  # usable commands not answering the sample waited for
        self.usable_commands = 0
        self.rejected_commands = 0  # command frames that failed E2E during a wait (each a miss)
        self.other_frames = 0
        self.wall_s = 0.0
        self._warm_up()

    def _warm_up(self) -> None:
        # The first calls compile or load numba kernels (seconds to minutes after a source edit):
        # do it before the ECU is told to start, so that no timeout fires on compilation.
        st = self.stepper
        e, rows = st.excitation, 2 * st.n_sub + 1  # one sample's worth of the tables
        one = Excitation(e.dt_sub_s, e.road_m[:rows].copy(), e.road_rate_mps[:rows].copy(), e.torque_nm[:rows].copy())
        probe = PlantStepper(st.vehicle, one, actuated=st.actuated, dt_s=st.dt_s)
        probe.step(np.zeros(4))
        probe.sensors()
        self._sensor.decode(self._sensor.encode(0, probe.sensors(), 0))
        self._act.decode(self._act.encode(0, probe.actuator_sensors(), 0))
        self._cmd.decode(self._cmd.encode(0, np.zeros(4), 0))

    # ------------------------------------------------------------------------------ session

    def _send_session(self, command, n_samples: int = 0) -> None:
        data = self._session.encode(self._session_counter, command, mode=self.mode, kind=self.kind,
                                    seed=self.seed & 0xFFFFFFFF, n_samples=n_samples)
        self._session_counter += 1
        self.link.send(self._session.message(data))

    def connect(self, timeout_s: float = 60.0, alive: Callable[[], None] | None = None) -> DiagData:
        """RESET every 50 ms until the ECU answers with a Diag frame of the session's kind."""
        t_end = time.perf_counter() + timeout_s
        next_reset = 0.0
        while True:
            now = time.perf_counter()
            if now >= t_end:
                raise ConfigError(f"no ECU answered on the bus within {timeout_s:g} s (session RESET sent every "
                                  f"{_RESET_EVERY_S * 1e3:g} ms, no Diag frame came back)")
            if alive is not None:
                alive()
            if now >= next_reset:
                self._send_session(SessionCommand.RESET)
                next_reset = now + _RESET_EVERY_S
            msg = self.link.recv(max(0.0, min(next_reset, t_end) - time.perf_counter()))
            if msg is None or msg.arbitration_id != DIAG_ID:
                continue
            if not self._diag_rx.check(msg.arbitration_id, msg.data).usable:
                continue
            d = self._diag.decode(msg.data)
            if d.kind != self.kind:
                raise ConfigError(f"the ECU on the bus runs a {d.kind.name.lower()} controller; the session "
                                  f"asked for {self.controller} ({self.kind.name.lower()})")
            return d

    def start(self) -> None:
        # Collect before START, not after: the ECU starts counting cycles from here.
        collect_and_freeze()
        self._send_session(SessionCommand.START, n_samples=self.n)
        self._running = True

    def finish(self, quiet_s: float = 0.1, max_wait_s: float = 3.0, ecu_alive: bool = True) -> DiagData | None:
        """STOP, then collect frames until the bus is quiet (the ECU's final Diag is the last)."""
        self._send_session(SessionCommand.STOP)
        if not ecu_alive:
            self._running = False
            return None
        n_diag = len(self.diags)
        t_end = time.perf_counter() + max_wait_s
        last = time.perf_counter()
        while True:
            now = time.perf_counter()
            if now >= t_end or (len(self.diags) > n_diag and now - last >= quiet_s):
                break
            msg = self.link.recv(min(quiet_s, t_end - now))
            if msg is not None:
                last = time.perf_counter()
                self._handle(msg, last)
            elif self.link.peer_finished:  # an inline ECU that has ended sends nothing more
                break
        self._running = False
        if len(self.diags) > n_diag:
            self.final_diag = self.diags[-1]
        return self.final_diag

    # --------------------------------------------------------------------------- receiving

    def _handle(self, msg, now: float) -> int | None:
        """One received frame; the sample index of a usable command frame, else None."""
        fid = msg.arbitration_id
        if fid == COMMAND_ID:
            status = self.cmd_rx.check(fid, msg.data)
            if not status.usable:
                # A command that arrived damaged (CRC, length) or out of sequence (jumped) answers
                # nothing, and nothing else will: the wait ends now as a miss. A REPEATED frame
                # (a duplicate of one already used) is no answer either, but not a loss.
                return None if status == E2EStatus.REPEATED else REJECTED
            sample, volts, bits = self._cmd.decode(msg.data)
            self.usable_commands += 1
            self._latest_volts = volts
            self._latest_bits = (bits.ok, bits.sensor_stale, bits.failsafe)
            self._latest_sample = sample
            self._latest_alive = msg.data[2]
            if 0 <= sample <= self._k_sent and math.isnan(self.rtt_s[sample]):
                self.rtt_s[sample] = now - self.t_send_s[sample]
            return sample
        if fid == DIAG_ID:
            if self._diag_rx.check(fid, msg.data).usable and self._running:
                self.diags.append(self._diag.decode(msg.data))
            return None
        self.other_frames += 1
        return None

    def _wait_for(self, k: int, deadline: float, spin_until: float | None = None) -> bool:
        """True when a usable command answering k is read by `deadline`. A command frame that
        fails E2E ends the wait at once (a miss): in lockstep the ECU sends exactly one command
        per sensor frame, so waiting out the timeout would only stall the run (issue 14). Until
        `spin_until` (real time, `may_spin`) the bus is busy-polled rather than waited on."""
        while True:
            now = time.perf_counter()
            if spin_until is not None and now < spin_until:
                msg = self.link.poll(min(spin_until, deadline))
                if msg is None and time.perf_counter() < deadline:
                    continue  # the spin is over, the wait is not: block for the rest
            else:
                # Past the deadline, frames already queued are still read (recv(0)): a plant that
                # runs late must not leave the ECU's answers piling up unread.
                msg = self.link.recv(max(0.0, deadline - now))
            if msg is None:
                return False
            now = time.perf_counter()
            got = self._handle(msg, now)
            if got == REJECTED:
                self.rejected_commands += 1
                return False
            if got == k:
                if now <= deadline:
                    return True
                self.late_commands += 1  # read after the deadline: too late for this sample
                return False
            if got is not None:
                self.other_sample_commands += 1

    def _idle_until(self, t: float) -> None:
        while True:
            rem = t - time.perf_counter()
            if rem <= 0.0:
                return
            # Blocking wait to SPIN_S before the tick, then polling on perf_counter (recv(0)).
            msg = self.link.recv(rem - SPIN_S if rem > SPIN_S else 0.0)
            if msg is not None:
                got = self._handle(msg, time.perf_counter())
                if got is not None and got != REJECTED:
                    self.late_commands += 1

    # ------------------------------------------------------------------------------ running

    def run(self) -> None:
        """All samples of the run (call `connect` and `start` first)."""
        with NoGC(collect=False), interrupts.honoured():  # collected in start(); Ctrl-C at a sample
            self._run()

    def _run(self) -> None:
        stepper, n = self.stepper, self.n
        realtime = self.mode == "realtime"
        sensor, act = self._sensor, self._act
        t_wall = time.perf_counter()
        t0 = t_wall + START_LEAD_S
        # Sample k's sensor frames are encoded right after sample k - 1's step, before the wait for
        # tick k: at the tick the plant only sends.
        data = sensor.encode(0, stepper.sensors(), 0) if n else b""
        sends_act = self.sends_act
        data_act = act.encode(0, stepper.actuator_sensors(), 0) if n and sends_act else b""
        spin = realtime and self.spin and may_spin(self.link.in_process)
        self.busy_polled = spin
        spin_until = None
        for k in range(n):
            interrupts.check()  # a SIGINT / SIGTERM ends the run here, between two samples
            if self.kill_sample is not None and k == self.kill_sample and self.kill is not None:
                self.killed_at_t_s = time.time()
                self.kill()
                self.killed_at = k
            msg = sensor.message(data)
            msg_act = act.message(data_act) if sends_act else None
            if realtime:
                tick = t0 + k * DT_S
                # The slack before the tick is the log thread's (it stops 0.1 ms before the spin).
                self.link.idle(tick - SPIN_S - LOG_MARGIN_S)
                self._idle_until(tick)
            self.injector.send(msg, k * DT_S)
            if sends_act:
                self.act_injector.send(msg_act, k * DT_S)
            t_send = time.perf_counter()
            self.t_send_s[k] = t_send
            self._k_sent = k
            if realtime:
                self.lateness_s[k] = t_send - tick
                # The plant's clock rules: command k is due deadline_s after tick k, so a plant that
                # fell behind catches up instead of waiting out full budgets (its lateness is
                # recorded apart; the ECU's own latency is the round trip).
                deadline = tick + self.deadline_s
                if spin:
                    spin_until = t_send + PLANT_SPIN_S
            else:
                dead = self.monitor.misses >= DEAD_AFTER_MISSES
                wait = min(self.timeout_s, DT_S) if dead else self.timeout_s
                deadline = t_send + wait
            got = self._wait_for(k, deadline, spin_until)
            active = self.monitor.update(got)
            self.cmd_valid[k] = got
            self.failsafe[k] = active
            if active:
                u = self._failsafe_u
                bypass = failsafe_command(u, self.failsafe_action)
            else:
                u = self._latest_volts
                self.cmd_sample[k] = self._latest_sample
                self.cmd_alive[k] = self._latest_alive
                self.cmd_bits[k] = self._latest_bits
                # the ECU declared failsafe (its sensor stream went bad): the plant side opens the bypass too
                bypass = self._latest_bits[2] and self.failsafe_action is FailsafeAction.BYPASS
            stepper.step(u, bypass=bool(bypass))
            self.sensors[k] = sensor.decode(data)[1]  # what frame k carried
            if k + 1 < n:
                data = sensor.encode(k + 1, stepper.sensors(), k + 1)
            if sends_act:
                self.act_sensors[k] = act.decode(data_act)[1]
                if k + 1 < n:
                    data_act = act.encode(k + 1, stepper.actuator_sensors(), k + 1)
        self.wall_s = time.perf_counter() - t_wall
        self.injector.close()
        self.act_injector.close()

    # ------------------------------------------------------------------------------ results

    def result(self) -> LoopResult:
        k = self.stepper.k
        return self.stepper.result(self.controller, sensors=self.sensors[:k].copy())

    def hil_arrays(self) -> dict[str, np.ndarray]:
        """Per-sample HIL records (prefix `hil_`) and the decoded Diag frames (prefix `diag_`)."""
        k = self.stepper.k
        t0 = self.t_send_s[0] if k and np.isfinite(self.t_send_s[0]) else 0.0
        out = {
            "hil_cmd_valid": self.cmd_valid[:k],
            "hil_cmd_sample": self.cmd_sample[:k],
            "hil_cmd_alive": self.cmd_alive[:k],
            "hil_cmd_ok": self.cmd_bits[:k, 0],
            "hil_cmd_sensor_stale": self.cmd_bits[:k, 1],
            "hil_cmd_failsafe": self.cmd_bits[:k, 2],
            "hil_failsafe": self.failsafe[:k],
            "hil_t_send_s": self.t_send_s[:k] - t0,
            "hil_rtt_s": self.rtt_s[:k],
            "hil_lateness_s": self.lateness_s[:k],
        }
        if self.sends_act:
            out["hil_act_sensors"] = self.act_sensors[:k]  # [PL, xv] per corner as frame k carried them
        d = self.diags
        out["diag_sample"] = np.array([x.sample for x in d], dtype=np.int64)
        out["diag_fd_n"] = np.array([x.fd_n for x in d]).reshape(-1, 4)
        out["diag_s"] = np.array([x.s for x in d]).reshape(-1, 4)
        out["diag_phi_hat"] = np.array([x.phi_hat for x in d]).reshape(-1, 4)
        out["diag_status"] = np.array([(x.ok, x.sensor_stale, x.failsafe) for x in d], dtype=bool).reshape(-1, 3)
        out["diag_exec_time_us"] = np.array([x.exec_time_us for x in d], dtype=np.int64)
        return out

    def report(self) -> dict:
        k = self.stepper.k
        late = self.lateness_s[:k]
        return {
            "samples": int(k),
            "wall_s": self.wall_s,
            "samples_per_s": k / self.wall_s if self.wall_s > 0 else float("nan"),
            "command_rx": e2e_counts(self.cmd_rx),
            "usable_commands": self.usable_commands,
            "misses": int((~self.cmd_valid[:k]).sum()),
            "late_commands": self.late_commands,
            "rejected_commands": self.rejected_commands,
            "other_sample_commands": self.other_sample_commands,
            "failsafe": self.monitor.report(),
            "rtt_us": percentiles_us(self.rtt_s[:k]),
            "lateness_us": percentiles_us(late),
            "overruns": int(np.sum(late > DT_S)) if self.mode == "realtime" else 0,
            "busy_polled": self.busy_polled,
            "faults": self.injector.report(),
            "faults_act": self.act_injector.report() if self.sends_act else None,
            "killed_at_sample": self.killed_at,
            "killed_at_t_s": self.killed_at_t_s,
            "diag_frames": len(self.diags),
            "other_frames": self.other_frames,
        }
