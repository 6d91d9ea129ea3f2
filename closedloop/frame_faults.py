"""CAN frame faults in the offline loop, at batch speed, with a lockstep HIL session's semantics.

A lockstep HIL session (hil/session.py) runs the plant node and the ECU node over CAN frames;
hil/faults.py injects faults into the frames in flight. Which frames are lost, rejected or late
depends only on the faults, their seed and the frame sequence, never on the values the frames
carry (the CRC-16 catches every single-bit corruption; the alive counters follow the sample
index). So a session's whole protocol can be played out up front, without any physics
(`lockstep_protocol`), as a table per sample:

- the ECU's controller events in that sample: a step on the sensor frame of sample j (j = k
  normally; j < k when a delay or reorder fault held frame j) and, for the force family, the
  PL, xv the ECU holds, of the actuator-sensor frame of sample ja (ja = j: the ECU pairs the
  frames by sample, and the E2E counters reject an older frame after a newer one); or a reset
  (the ECU entering its failsafe on a stale cycle resets the controller);
- what the plant applies over the sample: the ECU output of which step event (or zero volts),
  and whether the failsafe bypass valve (plant.model.ACT_BYPASS) is open.

`run_faulted` is the fused loop consuming that table; it calls the two halves of the one sample
step (closedloop.step.controller_step and plant_step), so a faulted run is the same computation
as the HIL session with the same faults (tests/test_campaign_faults.py checks it bit for bit).

The rules played out are the HIL nodes' (hil/nodes/plant_node.py, ecu_node.py, hil/faults.py):

- Fault syntax: canframes.faultspec, the HIL's one parser (kill-ecu refused: no ECU to kill).
- Fault draws: the injectors' (`random.Random("afsmc-faults:{seed}:{side}")`, one draw per fault
  per frame offered, then a `randrange` per corrupt fault that hits; the plant's actuator-sensor
  frames through an injector of their own, `"afsmc-faults:{seed}:plant:act"`), so a campaign run
  with fault seed S has exactly the faults of `afsmc hil session --fault ... --seed S`.
- E2E (canframes.e2e, Profile 5): a corrupt frame is BAD_CRC (reference counter kept), a counter
  gap beyond the DBC's max delta is JUMPED (rejected, the reference resynchronises), the same
  counter again REPEATED (ignored); each stream has its own receiver.
- ECU, per received sensor frame that is not REPEATED: usable -> a controller step, command `Ok`
  (or the failsafe command while in failsafe); rejected -> a stale cycle, the previous command
  repeated, addressed to the last valid sample plus the stale cycles since; FAILSAFE_AFTER_MISSES
  consecutive stale cycles -> failsafe (controller reset, 0 V, failsafe bit), RECOVER_AFTER_VALID
  consecutive valid frames leave it. A lost sensor frame makes no cycle at all.
- ECU of the force family (act_stream: it reads PL and xv from the actuator-sensor frame, sent by
  the plant right after each sensor frame): a cycle is valid when both frames of one sample index
  are usable, whichever came first; a usable sensor frame whose partner has not come waits; the
  next sensor frame, or a bad (BAD_CRC / JUMPED) actuator-sensor frame, makes the waiting cycle
  stale. The step reads the sensor frame's values and the PL, xv of the last usable
  actuator-sensor frame, which is what the ECU's buffer holds (the same sample by the pairing
  rule; the model follows the buffer, not the rule).
- Plant, per sample k: reads the command frames in arrival order until one answers k (a
  command) or one is rejected (a miss); none left is a miss (the lockstep timeout). Every usable
  command read updates the command it holds (zero-order hold). FAILSAFE_AFTER_MISSES consecutive
  misses -> failsafe: 0 V with the bypass open; RECOVER_AFTER_VALID valid samples leave it. Out
  of failsafe the bypass follows the held command's failsafe bit (the ECU's failsafe).

What is not modelled: the timing of a real-time session (deadline misses, the ECU's real-time
stale timer), the lockstep timeout firing on a slow ECU (the model's ECU always answers in time),
`kill-ecu`. The failsafe rule comes from canframes.e2e, as the HIL nodes take it; the equality
test with a HIL session breaks if either side changes its rules.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import random
from collections import deque

import numpy as np
from numba import njit

from afsmc_common import SAMPLE_PERIOD_S, ConfigError, check_sample_period
from canframes import FAILSAFE_AFTER_MISSES, RECOVER_AFTER_VALID
from canframes.e2e import FailsafeMonitor
from canframes.faultspec import FRAME_FAULTS, FaultSpec, parse_fault, parse_faults
from canframes.kernels import (E2E_BAD_CRC, E2E_JUMPED, E2E_LAST, E2E_OK, E2E_OK_SOME_LOST, E2E_REPEATED,
                               E2E_STATE_LEN, e2e_counter)

from . import registry, step

#: Why an offline run refuses kill-ecu (the rest of the syntax is the HIL's: canframes.faultspec).
KILL_ECU_REFUSED = ("kill-ecu needs a HIL session (an offline run has no ECU to kill); "
                    f"frame faults: {', '.join(FRAME_FAULTS)}")

#: Event codes in a protocol's event table (ev_frame): >= 0 a controller step on that sample's
#: sensor frame; EV_RESET the controller back to power-on.
EV_RESET = -1
#: src code: the plant applies zero volts (nothing received yet, or a failsafe command).
SRC_ZERO = -1


def parse_frame_fault(text: str) -> FaultSpec:
    """One fault in the HIL's `--fault` syntax, frame faults only (kill-ecu refused)."""
    return parse_fault(text, option="fault", kill_ecu_refused=KILL_ECU_REFUSED)


def parse_frame_faults(texts) -> tuple[FaultSpec, ...]:
    return parse_faults(texts, option="fault", kill_ecu_refused=KILL_ECU_REFUSED)


# ---- the protocol, played out without payloads ---------------------------------------------------


class Frame:
    """A frame in flight: what the receivers judge (counter, corrupt) and what it stands for."""

    __slots__ = ("addr", "counter", "corrupt", "src", "fs")

    def __init__(self, addr, counter, src=SRC_ZERO, fs=False):
        self.addr = addr  # the sample index the frame carries
        self.counter = counter & 0xFF  # the E2E alive counter on the wire
        self.corrupt = False
        self.src = src  # command frames: the step event whose output they carry (SRC_ZERO: 0 V)
        self.fs = fs  # command frames: the failsafe bit

    def copy(self):
        f = Frame(self.addr, self.counter, self.src, self.fs)
        f.corrupt = self.corrupt
        return f


class FrameInjector:
    """hil.faults.FaultInjector's decisions on abstract frames (same draws, same order)."""

    def __init__(self, faults, side: str, seed, frame_bytes: int, stream: str = ""):
        self.faults = tuple(f for f in faults if f.applies_to(side))
        # hil.faults.FaultInjector's seed string (stream "act": the plant's actuator-sensor frames)
        self._rng = random.Random(f"afsmc-faults:{seed}:{side}" + (f":{stream}" if stream else ""))
        self._bits = 8 * frame_bytes
        self.counts = {k: 0 for k in FRAME_FAULTS}
        self.events: list[tuple[str, int]] = []
        self.n_frames = 0
        self._offset = 0
        self._delayed: list[tuple[float, Frame]] = []
        self._reordered: list[Frame] = []

    def _hit(self, kind, n):
        self.counts[kind] += 1
        self.events.append((kind, n))

    def send(self, f: Frame, t_s: float, out: list) -> None:
        if not self.faults:
            out.append(f)
            return
        n = self.n_frames
        self.n_frames += 1
        while self._delayed and self._delayed[0][0] <= t_s + 1e-9:
            out.append(self._delayed.pop(0)[1])
        draws = [self._rng.random() for _ in self.faults]
        for fl, r in zip(self.faults, draws):
            if fl.kind == "counter-jump" and r < fl.p:
                self._offset = (self._offset + fl.jump - 1) & 0xFF
                self._hit("counter-jump", n)
        f.counter = (f.counter + self._offset) & 0xFF
        for fl, r in zip(self.faults, draws):
            if fl.kind == "corrupt" and r < fl.p:
                self._rng.randrange(self._bits)  # the bit the HIL flips: any one fails the CRC
                f.corrupt = True
                self._hit("corrupt", n)
        for fl, r in zip(self.faults, draws):
            if fl.kind == "drop" and r < fl.p:
                self._hit("drop", n)
                return
        for fl in self.faults:
            if fl.kind == "delay":
                t_ms = 1e3 * t_s
                start_ms = math.floor(t_ms / fl.every_ms) * fl.every_ms
                if t_ms < start_ms + fl.burst_ms:
                    self._delayed.append((1e-3 * (start_ms + fl.burst_ms), f))
                    self._hit("delay", n)
                    return
        copies = 1
        for fl, r in zip(self.faults, draws):
            if fl.kind == "duplicate" and r < fl.p:
                copies = 2
                self._hit("duplicate", n)
        for fl, r in zip(self.faults, draws):
            if fl.kind == "reorder" and r < fl.p:
                self._reordered.append(f)
                self._hit("reorder", n)
                return
        out.append(f)
        if copies == 2:
            out.append(f.copy())
        held, self._reordered = self._reordered, []
        out.extend(held)

    def report(self) -> dict:
        return {"counts": dict(self.counts), "frames": self.n_frames, "events": list(self.events)}


# E2E statuses (canframes.e2e.E2EStatus values)
_OK, _SOME_LOST, _REPEATED, _JUMPED, _BAD_CRC = E2E_OK, E2E_OK_SOME_LOST, E2E_REPEATED, E2E_JUMPED, E2E_BAD_CRC


class CounterReceiver:
    """canframes.e2e.E2EReceiver's classification on abstract frames (CRC: the corrupt flag)."""

    def __init__(self, max_delta: int):
        self.max_delta = max_delta
        self.state = np.zeros(E2E_STATE_LEN, dtype=np.int64)
        self.state[E2E_LAST] = -1  # no frame yet
        self.counts = {"ok": 0, "ok_some_lost": 0, "repeated": 0, "jumped": 0, "bad_crc": 0}

    def check(self, f: Frame) -> int:
        st = self._classify(f)
        self.counts[("ok", "ok_some_lost", "repeated", "jumped", "bad_crc")[st]] += 1
        return st

    def _classify(self, f):
        if f.corrupt:
            return _BAD_CRC
        return int(e2e_counter(self.state, self.max_delta, f.counter))  # the receivers' one rule


@dataclasses.dataclass
class FrameProtocol:
    """A lockstep session's protocol for n samples, as the faulted loop consumes it."""

    n: int
    ev_ptr: np.ndarray  # (n + 1,) int64: sample k's events are ev_ptr[k]:ev_ptr[k + 1]
    ev_frame: np.ndarray  # (n_events,) int64: the sensor sample a step reads, or EV_RESET
    ev_act: np.ndarray  # (n_events,) int64: the sample of the PL, xv a step reads (act stream; else ev_frame)
    src: np.ndarray  # (n,) int64: the step event whose output the plant applies, or SRC_ZERO
    bypass: np.ndarray  # (n,) bool: the failsafe bypass valve open over the sample
    cmd_valid: np.ndarray  # (n,) bool: a command answering the sample arrived (the HIL's hil_cmd_valid)
    plant_failsafe: np.ndarray  # (n,) bool: the plant node in failsafe (hil_failsafe)
    report: dict  # counts as the HIL nodes report them
    act_stream: bool = False  # the actuator-sensor frames played out (a force-family session)

    @property
    def faulted(self) -> bool:
        """Whether anything differs from a clean session (else the plain loop is the same run)."""
        return bool(self.report["plant"]["misses"] or self.report["ecu"]["stale_cycles"]
                    or self.report["ecu"]["late_steps"] or self.bypass.any())


@functools.lru_cache(maxsize=1)
def _frames():
    from canframes import ActSensorFrame, CommandFrame, SensorFrame

    return SensorFrame(), CommandFrame(), ActSensorFrame()


class _Ecu:
    """The ECU node's reaction to the sensor-side frames (hil/nodes/ecu_node.py, EcuNode._run_session,
    lockstep): per frame, the cycles it makes, as (sensor sample, act sample) for a valid one or
    None for a stale one. With the act stream (a force-family ECU) a cycle is valid when both
    frames of one sample index are usable: a sensor frame waits for its actuator-sensor partner
    (or the partner for it); a sensor frame arriving while one waits, or an actuator-sensor frame
    that fails E2E while one waits, makes the waiting cycle stale (`incomplete_cycles`)."""

    def __init__(self, md_sensor: int, md_act: int | None):
        self.sensor_rx = CounterReceiver(md_sensor)
        self.act_rx = CounterReceiver(md_act) if md_act is not None else None
        self.pend_s = self.pend_a = -1  # the sample of a frame waiting for its partner (-1: none)
        self.incomplete = 0

    def sensor(self, f: Frame) -> list:
        st = self.sensor_rx.check(f)
        if st == _REPEATED:
            return []
        if self.act_rx is None:
            return [(f.addr, f.addr) if st <= _SOME_LOST else None]
        cycles = []
        if self.pend_s >= 0:  # the previous sample's actuator frame never came
            self.pend_s = -1
            self.incomplete += 1
            cycles.append(None)
        if st > _SOME_LOST:
            cycles.append(None)
        elif f.addr == self.pend_a:  # its actuator frame came first (its PL, xv wait in the ECU's pend_a)
            cycles.append((f.addr, f.addr))
            self.pend_a = -1
        else:
            self.pend_s = f.addr
        return cycles

    def act(self, f: Frame) -> list:
        st = self.act_rx.check(f)
        if st == _REPEATED:
            return []
        if st <= _SOME_LOST:
            if f.addr == self.pend_s:  # completes the waiting sensor frame's sample
                self.pend_s = -1
                return [(f.addr, f.addr)]  # (the frame still waiting in pend_a, if any, keeps waiting)
            self.pend_a = f.addr
            return []
        if self.pend_s >= 0:  # the waiting sample's second frame is bad
            self.pend_s = -1
            self.incomplete += 1
            return [None]
        return []  # its sensor frame already made the cycle stale


def lockstep_protocol(n: int, faults, seed: int, *, act_stream: bool = False, dt_s: float = SAMPLE_PERIOD_S,
                      n_fail: int = FAILSAFE_AFTER_MISSES, n_recover: int = RECOVER_AFTER_VALID) -> FrameProtocol:
    """Play out a lockstep session of n samples with `faults` (texts or FaultSpecs) seeded by
    `seed` (the session seed): see the module docstring for the rules. act_stream: the session's
    controller reads the actuator-sensor frame too (the force family, `registry.ControllerSpec
    .reads_actuator_sensors`): the plant sends it after each sensor frame through its own injector."""
    faults = parse_frame_faults(faults)
    if not (isinstance(seed, int) and 0 <= seed <= 0xFFFFFFFF):
        raise ConfigError(f"fault seed {seed!r} must be an integer in 0..4294967295 (the HIL session's range)")
    f_sensor, f_cmd, f_act = _frames()
    inj_p = FrameInjector(faults, "plant", seed, f_sensor.length)
    inj_a = FrameInjector(faults, "plant", seed, f_act.length, stream="act") if act_stream else None
    inj_e = FrameInjector(faults, "ecu", seed, f_cmd.length)
    ecu = _Ecu(f_sensor.layout.max_delta_counter, f_act.layout.max_delta_counter if act_stream else None)
    cmd_rx = CounterReceiver(f_cmd.layout.max_delta_counter)
    mon_e, mon_p = FailsafeMonitor(n_fail, n_recover), FailsafeMonitor(n_fail, n_recover)
    fifo: deque = deque()  # command frames on their way to the plant
    ev_ptr = np.zeros(n + 1, dtype=np.int64)
    ev_frame: list[int] = []
    ev_act: list[int] = []
    src = np.full(n, SRC_ZERO, dtype=np.int64)
    bypass = np.zeros(n, dtype=bool)
    cmd_valid = np.zeros(n, dtype=bool)
    plant_fs = np.zeros(n, dtype=bool)
    # ECU state (hil/nodes/ecu_node.py, EcuNode._run_session)
    last_valid_k, since_valid, counter = -1, 0, 0
    last_src, stale_cycles, valid_cycles, late_steps = SRC_ZERO, 0, 0, 0
    # plant state (PlantNode): the command it holds (step event, failsafe bit)
    held_src, held_fs = SRC_ZERO, False
    misses = rejected = 0
    sent_s: list = []
    sent_a: list = []
    emitted: list = []
    for k in range(n):
        sent_s.clear()
        sent_a.clear()
        # the plant sends sample k's sensor frame, then (force family) its actuator-sensor frame;
        # the ECU handles every frame that reached it, in that order
        inj_p.send(Frame(k, k), k * dt_s, sent_s)
        if inj_a is not None:
            inj_a.send(Frame(k, k), k * dt_s, sent_a)
        cycles = [c for f in sent_s for c in ecu.sensor(f)] + [c for f in sent_a for c in ecu.act(f)]
        for cyc in cycles:
            if cyc is not None:
                ev_frame.append(cyc[0])
                ev_act.append(cyc[1])
                event = len(ev_frame) - 1
                late_steps += cyc[0] != k or cyc[1] != k
                valid_cycles += 1
                k_e = cyc[0]
                last_valid_k, since_valid = k_e, 0
                active = mon_e.update(True)
                out_src = SRC_ZERO if active else event
            else:
                stale_cycles += 1
                since_valid += 1
                k_e = max(0, last_valid_k + since_valid)
                was = mon_e.active
                active = mon_e.update(False)
                if active and not was:
                    ev_frame.append(EV_RESET)
                    ev_act.append(EV_RESET)
                out_src = SRC_ZERO if active else last_src
            last_src = out_src
            emitted.clear()
            inj_e.send(Frame(k_e, counter, out_src, active), k_e * dt_s, emitted)
            counter += 1
            fifo.extend(emitted)
        ev_ptr[k + 1] = len(ev_frame)
        got = False
        while fifo:  # the plant's wait for the command answering k
            c = fifo.popleft()
            st = cmd_rx.check(c)
            if st == _REPEATED:
                continue
            if st > _SOME_LOST:
                rejected += 1
                break
            held_src, held_fs = c.src, c.fs
            if c.addr == k:
                got = True
                break
        misses += not got
        cmd_valid[k] = got
        active = mon_p.update(got)
        plant_fs[k] = active
        if active:
            src[k], bypass[k] = SRC_ZERO, True
        else:
            src[k], bypass[k] = held_src, held_fs
    for c in fifo:  # read by the plant node after the run (PlantNode.finish): counted, not applied
        cmd_rx.check(c)
    report = {
        "plant": {"misses": misses, "rejected_commands": rejected, "command_rx": dict(cmd_rx.counts),
                  "failsafe": {"entries": mon_p.entries, "entered_at_cycle": list(mon_p.entered_at),
                               "failsafe_cycles": int(plant_fs.sum())},
                  "faults": inj_p.report(), "faults_act": inj_a.report() if inj_a is not None else None},
        "ecu": {"valid_cycles": valid_cycles, "stale_cycles": stale_cycles, "late_steps": late_steps,
                "commands_sent": counter, "sensor_rx": dict(ecu.sensor_rx.counts),
                "failsafe": {"entries": mon_e.entries, "entered_at_cycle": list(mon_e.entered_at)},
                "faults": inj_e.report()},
    }
    if act_stream:
        report["ecu"]["act_sensor_rx"] = dict(ecu.act_rx.counts)
        report["ecu"]["incomplete_cycles"] = ecu.incomplete
    return FrameProtocol(n, ev_ptr, np.array(ev_frame, dtype=np.int64), np.array(ev_act, dtype=np.int64), src,
                         bypass, cmd_valid, plant_fs, report, bool(act_stream))


# ---- the faulted loop ----------------------------------------------------------------------------


@njit(cache=True)
def run_faulted(n, ctrl, plant, plant_bypass, exo, quant, smodel, io, rec, ev_ptr, ev_frame, ev_act, src, bypass,
                out, act_hist, cur):
    """Samples 0..n-1 with the protocol's events (closedloop.step's two halves; rec has n rows):
    per sample the ECU's controller events, then the plant holds the command src[k] names over
    the sample, the bypass valve open where bypass[k]. out (n_events, 4): each step's command;
    act_hist (n, 4, N_ACT_SENSORS): each sample's PL, xv as the actuator frame carried them
    (for a step on a held frame); cur (4, N_FULL): scratch. Returns (status, sample reached)."""
    n_s = io.sensors.shape[1]
    n_full = io.full.shape[1]
    step.sense(0, plant, quant, smodel, io)
    for k in range(n):
        for c in range(4):
            for s in range(n_full - n_s):
                act_hist[k, c, s] = io.full[c, n_s + s]
        for e in range(ev_ptr[k], ev_ptr[k + 1]):
            j = ev_frame[e]
            if j < 0:
                step.reset_controller(ctrl)
                continue
            ja = ev_act[e]
            held = j != k or ja != k
            if held:  # frames held by a delay/reorder fault: the controller reads what they carried
                for c in range(4):
                    for s in range(n_full):
                        cur[c, s] = io.full[c, s]
                    for s in range(n_s):
                        io.sensors[c, s] = rec.sensors[j, c, s]
                        io.full[c, s] = rec.sensors[j, c, s]
                    for s in range(n_full - n_s):
                        io.full[c, n_s + s] = act_hist[ja, c, s]
            step.controller_step(ctrl, io, rec.diag[k])
            for c in range(4):
                out[e, c] = io.u[c]
            if held:  # (io.sensors is io.full's first columns, as sense leaves them)
                for c in range(4):
                    for s in range(n_full):
                        io.full[c, s] = cur[c, s]
                    for s in range(n_s):
                        io.sensors[c, s] = cur[c, s]
        s_k = src[k]
        for c in range(4):
            io.u[c] = 0.0 if s_k < 0 else out[s_k, c]
        status = step.plant_step(k, k, plant_bypass if bypass[k] else plant, exo, quant, smodel, io, rec)
        if status != 0:
            return status, k
    return 0, n


def check_frames_capable(controller: str) -> None:
    """Frame faults take the controllers that run over the CAN frames (a frame kind: the HIL's)."""
    if not registry.get(controller).frames_capable:
        names = [n for n, s in registry.CONTROLLERS.items() if s.frames_capable]
        raise ConfigError(f"controller '{controller}' has no frame kind (closedloop.registry), so it runs over no "
                          f"CAN frames; frame faults take {', '.join(names)}")


def run_with_frame_faults(vehicle, excitation, controller: str, protocol: FrameProtocol, *, gains=None, config=None,
                          dt_s: float = SAMPLE_PERIOD_S, sensor_noise: dict | None = None, sensor_delay: bool = False,
                          noise_seed: int = 0):
    """The fused loop of `controller` (a frames-capable registry name) through CAN frames with the
    faults of `protocol` (`lockstep_protocol`, with act_stream for a controller that reads the
    actuator-sensor frame): the sensors and commands quantised as the frames carry them, the
    ECU's and the plant's reactions to every lost or rejected frame as in a lockstep HIL session.
    Raises plant.sim.SimulationDiverged like run_closed_loop."""
    from plant import model
    from plant.sim import check_sub_step, raise_diverged, substeps_per_sample

    from .loop import controller_struct, result_from_record

    check_sample_period(dt_s)
    check_frames_capable(controller)
    spec = registry.get(controller)
    if protocol.act_stream != spec.reads_actuator_sensors:
        raise ConfigError(f"controller '{controller}' {'reads' if spec.reads_actuator_sensors else 'reads no'} "
                          f"actuator-sensor frame, the fault protocol was played out "
                          f"{'with' if protocol.act_stream else 'without'} it: use "
                          f"lockstep_protocol(..., act_stream={spec.reads_actuator_sensors})")
    n_sub = substeps_per_sample(dt_s, excitation.dt_sub_s)
    n = excitation.n_sub_steps // n_sub
    if protocol.n != n:
        raise ConfigError(f"the fault protocol covers {protocol.n} samples, the run has {n}")
    ctrl = registry.make_controller(controller, gains, config)
    mode = model.ACT_HYDRAULIC if spec.actuated else model.ACT_NONE
    check_sub_step(vehicle.to_array(), excitation.dt_sub_s, mode, bypass=spec.actuated)  # failsafe: the bypass
    plant = step.new_plant(vehicle.to_array(), mode)
    # the same plant (shared arrays) with the failsafe bypass open, as closedloop.stepper does it
    plant_bypass = plant._replace(mode=np.int64(model.ACT_BYPASS)) if spec.actuated else plant
    rec = step.new_record(n)
    smodel = step.sensor_model(n + 1, sensor_noise, sensor_delay, noise_seed)
    out = np.zeros((max(1, protocol.ev_frame.shape[0]), 4))
    io = step.new_io()
    status, k = run_faulted(n, controller_struct(ctrl, spec), plant, plant_bypass, step.exo_of(excitation, n_sub),
                            step.can_quant(True), smodel, io, rec, protocol.ev_ptr, protocol.ev_frame,
                            protocol.ev_act, protocol.src, protocol.bypass, out,
                            np.zeros((max(1, n), 4, io.full.shape[1] - io.sensors.shape[1])),
                            np.zeros_like(io.full))
    if status != 0:
        raise_diverged(status, k, plant.x, dt_s)
    return result_from_record(rec, n, excitation, n_sub, dt_s, controller)
