"""CAN frame faults in the offline loop, at batch speed, with a lockstep HIL session's semantics.

A lockstep HIL session (hil/session.py) runs the plant node and the ECU node over CAN frames;
hil/faults.py injects faults into the frames in flight. Which frames are lost, rejected or late
depends only on the faults, their seed and the frame sequence, never on the values the frames
carry (the CRC-16 catches every single-bit corruption; the alive counters follow the sample
index). So a session's whole protocol can be played out up front, without any physics
(`lockstep_protocol`), as a table per sample:

- the ECU's controller events in that sample: a step on the sensor frame of sample j (j = k
  normally; j < k when a delay or reorder fault held frame j), or a reset (the ECU entering its
  failsafe on a stale cycle resets the controller);
- what the plant applies over the sample: the ECU output of which step event (or zero volts),
  and whether the failsafe bypass valve (plant.model.ACT_BYPASS) is open.

`run_faulted` is the fused loop consuming that table; it calls the two halves of the one sample
step (closedloop.step.controller_step and plant_step), so a faulted run is the same computation
as the HIL session with the same faults (tests/test_campaign_faults.py checks it bit for bit).

The rules played out are the HIL nodes' (hil/nodes/plant_node.py, ecu_node.py, hil/faults.py):

- Fault draws: the injectors' (`random.Random("afsmc-faults:{seed}:{side}")`, one draw per fault
  per frame offered, then a `randrange` per corrupt fault that hits), so a campaign run with fault
  seed S has exactly the faults of `afsmc hil session --fault ... --seed S`.
- E2E (canframes.e2e, Profile 5): a corrupt frame is BAD_CRC (reference counter kept), a counter
  gap beyond the DBC's max delta is JUMPED (rejected, the reference resynchronises), the same
  counter again REPEATED (ignored).
- ECU, per received sensor frame that is not REPEATED: usable -> a controller step, command `Ok`
  (or the failsafe command while in failsafe); rejected -> a stale cycle, the previous command
  repeated, addressed to the last valid sample plus the stale cycles since; FAILSAFE_AFTER_MISSES
  consecutive stale cycles -> failsafe (controller reset, 0 V, failsafe bit), RECOVER_AFTER_VALID
  consecutive valid frames leave it. A lost sensor frame makes no cycle at all.
- Plant, per sample k: reads the command frames in arrival order until one answers k (a
  command) or one is rejected (a miss); none left is a miss (the lockstep timeout). Every usable
  command read updates the command it holds (zero-order hold). FAILSAFE_AFTER_MISSES consecutive
  misses -> failsafe: 0 V with the bypass open; RECOVER_AFTER_VALID valid samples leave it. Out
  of failsafe the bypass follows the held command's failsafe bit (the ECU's failsafe).

What is not modelled: the timing of a real-time session (deadline misses), the lockstep
timeout firing on a slow ECU (the model's ECU always answers in time), `kill-ecu`. The
constants below restate hil/nodes' (this layer may not import hil); the equality test with a
HIL session breaks if either side changes.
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

from . import registry, step
from .registry import FAMILY_FIXED, FAMILY_FLOAT

FRAME_FAULT_KINDS = ("drop", "delay", "duplicate", "reorder", "corrupt", "counter-jump")
SIDES = ("plant", "ecu", "both")
FAULT_SYNTAX = ("drop:P, delay:BURST_MS:EVERY_MS, duplicate:P, reorder:P, corrupt:P, counter-jump:P[:JUMP], "
                "each optionally @plant|@ecu|@both")
DEFAULT_JUMP = 16

#: Event codes in a protocol's event table (ev_frame): >= 0 a controller step on that sample's
#: sensor frame; EV_RESET the controller back to power-on.
EV_RESET = -1
#: src code: the plant applies zero volts (nothing received yet, or a failsafe command).
SRC_ZERO = -1


@dataclasses.dataclass(frozen=True)
class FrameFault:
    kind: str
    side: str = "both"
    p: float = 0.0
    burst_ms: float = 0.0
    every_ms: float = 0.0
    jump: int = DEFAULT_JUMP
    text: str = ""

    def applies_to(self, side: str) -> bool:
        return self.side in (side, "both")

    def __str__(self) -> str:
        return self.text or self.kind


def _number(text: str, what: str, spec: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ConfigError(f"fault '{spec}': {what} '{text}' is not a number") from None
    if not math.isfinite(v):
        raise ConfigError(f"fault '{spec}': {what} must be finite")
    return v


def _probability(text: str, spec: str) -> float:
    p = _number(text, "probability", spec)
    if not 0.0 <= p <= 1.0:
        raise ConfigError(f"fault '{spec}': probability {p:g} must be in 0..1")
    return p


def parse_frame_fault(text: str) -> FrameFault:
    """One fault in the HIL's `--fault` syntax (hil.faults), frame faults only."""
    if not isinstance(text, str) or not text.strip():
        raise ConfigError(f"fault must be one of {FAULT_SYNTAX}; got {text!r}")
    spec = text.strip()
    body, _, side = spec.partition("@")
    side = side or "both"
    if side not in SIDES:
        raise ConfigError(f"fault '{spec}': side '@{side}' must be one of @plant, @ecu, @both")
    kind, *args = body.split(":")
    kind = kind.lower()
    if kind == "kill-ecu":
        raise ConfigError(f"fault '{spec}': kill-ecu needs a HIL session (an offline run has no ECU to kill); "
                          f"frame faults: {', '.join(FRAME_FAULT_KINDS)}")
    if kind not in FRAME_FAULT_KINDS:
        raise ConfigError(f"fault '{spec}': kind '{kind}' must be one of {', '.join(FRAME_FAULT_KINDS)}")
    if kind in ("drop", "duplicate", "reorder", "corrupt"):
        if len(args) != 1:
            raise ConfigError(f"fault '{spec}': use {kind}:P with P in 0..1")
        return FrameFault(kind, side, p=_probability(args[0], spec), text=spec)
    if kind == "counter-jump":
        if len(args) not in (1, 2):
            raise ConfigError(f"fault '{spec}': use counter-jump:P[:JUMP], P in 0..1, JUMP in 2..255")
        jump = DEFAULT_JUMP
        if len(args) == 2:
            j = _number(args[1], "jump", spec)
            if j != int(j) or not 2 <= j <= 255:
                raise ConfigError(f"fault '{spec}': jump {args[1]} must be an integer in 2..255")
            jump = int(j)
        return FrameFault(kind, side, p=_probability(args[0], spec), jump=jump, text=spec)
    if len(args) != 2:
        raise ConfigError(f"fault '{spec}': use delay:BURST_MS:EVERY_MS")
    burst = _number(args[0], "burst_ms", spec)
    every = _number(args[1], "every_ms", spec)
    if not every > 0:
        raise ConfigError(f"fault '{spec}': every_ms {every:g} must be > 0")
    if not 0 < burst < every:
        raise ConfigError(f"fault '{spec}': burst_ms {burst:g} must be in (0, every_ms={every:g})")
    return FrameFault(kind, side, burst_ms=burst, every_ms=every, text=spec)


def parse_frame_faults(texts) -> tuple[FrameFault, ...]:
    return tuple(t if isinstance(t, FrameFault) else parse_frame_fault(t) for t in (texts or ()))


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

    def __init__(self, faults, side: str, seed, frame_bytes: int):
        self.faults = tuple(f for f in faults if f.applies_to(side))
        self._rng = random.Random(f"afsmc-faults:{seed}:{side}")
        self._bits = 8 * frame_bytes
        self.counts = {k: 0 for k in FRAME_FAULT_KINDS}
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
_OK, _SOME_LOST, _REPEATED, _JUMPED, _BAD_CRC = 0, 1, 2, 3, 4


class CounterReceiver:
    """canframes.e2e.E2EReceiver's classification on abstract frames (CRC: the corrupt flag)."""

    def __init__(self, max_delta: int):
        self.max_delta = max_delta
        self.last = None
        self.counts = {"ok": 0, "ok_some_lost": 0, "repeated": 0, "jumped": 0, "bad_crc": 0}

    def check(self, f: Frame) -> int:
        st = self._classify(f)
        self.counts[("ok", "ok_some_lost", "repeated", "jumped", "bad_crc")[st]] += 1
        return st

    def _classify(self, f):
        if f.corrupt:
            return _BAD_CRC
        if self.last is None:
            self.last = f.counter
            return _OK
        delta = (f.counter - self.last) & 0xFF
        if delta == 0:
            return _REPEATED
        self.last = f.counter
        if delta == 1:
            return _OK
        return _SOME_LOST if delta <= self.max_delta else _JUMPED


class FailsafeMonitor:
    """hil.nodes.FailsafeMonitor."""

    def __init__(self, n_fail, n_recover):
        self.n_fail, self.n_recover = n_fail, n_recover
        self.active, self.misses, self.valid_run, self.entries, self.cycle = False, 0, 0, 0, 0
        self.entered_at: list[int] = []

    def update(self, valid: bool) -> bool:
        if valid:
            self.misses = 0
            if self.active:
                self.valid_run += 1
                if self.valid_run >= self.n_recover:
                    self.active = False
        else:
            self.valid_run = 0
            self.misses += 1
            if not self.active and self.misses >= self.n_fail:
                self.active = True
                self.entries += 1
                self.entered_at.append(self.cycle)
        self.cycle += 1
        return self.active


@dataclasses.dataclass
class FrameProtocol:
    """A lockstep session's protocol for n samples, as the faulted loop consumes it."""

    n: int
    ev_ptr: np.ndarray  # (n + 1,) int64: sample k's events are ev_ptr[k]:ev_ptr[k + 1]
    ev_frame: np.ndarray  # (n_events,) int64: the sensor sample a step reads, or EV_RESET
    src: np.ndarray  # (n,) int64: the step event whose output the plant applies, or SRC_ZERO
    bypass: np.ndarray  # (n,) bool: the failsafe bypass valve open over the sample
    cmd_valid: np.ndarray  # (n,) bool: a command answering the sample arrived (the HIL's hil_cmd_valid)
    plant_failsafe: np.ndarray  # (n,) bool: the plant node in failsafe (hil_failsafe)
    report: dict  # counts as the HIL nodes report them

    @property
    def faulted(self) -> bool:
        """Whether anything differs from a clean session (else the plain loop is the same run)."""
        return bool(self.report["plant"]["misses"] or self.report["ecu"]["stale_cycles"]
                    or self.report["ecu"]["late_steps"] or self.bypass.any())


@functools.lru_cache(maxsize=1)
def _max_deltas() -> tuple[int, int]:
    from canframes import CommandFrame, SensorFrame

    return SensorFrame().layout.max_delta_counter, CommandFrame().layout.max_delta_counter


@functools.lru_cache(maxsize=1)
def _frame_bytes() -> tuple[int, int]:
    from canframes import CommandFrame, SensorFrame

    return SensorFrame().length, CommandFrame().length


def lockstep_protocol(n: int, faults, seed: int, *, dt_s: float = SAMPLE_PERIOD_S,
                      n_fail: int = FAILSAFE_AFTER_MISSES, n_recover: int = RECOVER_AFTER_VALID) -> FrameProtocol:
    """Play out a lockstep session of n samples with `faults` (texts or FrameFaults) seeded by
    `seed` (the session seed): see the module docstring for the rules."""
    faults = parse_frame_faults(faults)
    if not (isinstance(seed, int) and 0 <= seed <= 0xFFFFFFFF):
        raise ConfigError(f"fault seed {seed!r} must be an integer in 0..4294967295 (the HIL session's range)")
    md_sensor, md_cmd = _max_deltas()
    b_sensor, b_cmd = _frame_bytes()
    inj_p = FrameInjector(faults, "plant", seed, b_sensor)
    inj_e = FrameInjector(faults, "ecu", seed, b_cmd)
    sensor_rx, cmd_rx = CounterReceiver(md_sensor), CounterReceiver(md_cmd)
    mon_e, mon_p = FailsafeMonitor(n_fail, n_recover), FailsafeMonitor(n_fail, n_recover)
    fifo: deque = deque()  # command frames on their way to the plant
    ev_ptr = np.zeros(n + 1, dtype=np.int64)
    ev_frame: list[int] = []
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
    delivered: list = []
    emitted: list = []
    for k in range(n):
        delivered.clear()
        inj_p.send(Frame(k, k), k * dt_s, delivered)
        for f in delivered:  # the ECU handles every frame that reached it, in order
            st = sensor_rx.check(f)
            if st == _REPEATED:
                continue
            if st <= _SOME_LOST:
                ev_frame.append(f.addr)
                event = len(ev_frame) - 1
                late_steps += f.addr != k
                valid_cycles += 1
                k_e = f.addr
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
                  "faults": inj_p.report()},
        "ecu": {"valid_cycles": valid_cycles, "stale_cycles": stale_cycles, "late_steps": late_steps,
                "commands_sent": counter, "sensor_rx": dict(sensor_rx.counts),
                "failsafe": {"entries": mon_e.entries, "entered_at_cycle": list(mon_e.entered_at)},
                "faults": inj_e.report()},
    }
    return FrameProtocol(n, ev_ptr, np.array(ev_frame, dtype=np.int64), src, bypass, cmd_valid, plant_fs, report)


# ---- the faulted loop ----------------------------------------------------------------------------


@njit(cache=True)
def reset_controller(ctrl):
    """The controller's power-on state, as ReferenceController.reset / FixedController.reset
    leave it (all state, history and ring positions zero). Frames-capable families only."""
    if ctrl.family == FAMILY_FLOAT:
        f = ctrl.flt
        f.state[:] = 0.0
        f.hist[:] = 0.0
        f.pos[:] = 0
    elif ctrl.family == FAMILY_FIXED:
        q = ctrl.fix
        q.state[:] = 0
        q.hist[:] = 0
        q.pos[:] = 0
        q.internals[:] = 0
        q.status[:] = 0
        q.u_raw[:] = 0


@njit(cache=True)
def run_faulted(n, ctrl, plant, plant_bypass, exo, quant, smodel, io, rec, ev_ptr, ev_frame, src, bypass, out, cur):
    """Samples 0..n-1 with the protocol's events (closedloop.step's two halves; rec has n rows):
    per sample the ECU's controller events, then the plant holds the command src[k] names over
    the sample, the bypass valve open where bypass[k]. out (n_events, 4): each step's command.
    Returns (status, sample reached)."""
    step.sense(0, plant, quant, smodel, io)
    for k in range(n):
        for e in range(ev_ptr[k], ev_ptr[k + 1]):
            j = ev_frame[e]
            if j < 0:
                reset_controller(ctrl)
                continue
            if j != k:  # a frame held by a delay/reorder fault: the controller reads what it carried
                for c in range(4):
                    for s in range(io.sensors.shape[1]):
                        cur[c, s] = io.sensors[c, s]
                        io.sensors[c, s] = rec.sensors[j, c, s]
            step.controller_step(ctrl, io, rec.diag[k])
            for c in range(4):
                out[e, c] = io.u[c]
            if j != k:
                for c in range(4):
                    for s in range(io.sensors.shape[1]):
                        io.sensors[c, s] = cur[c, s]
        s_k = src[k]
        for c in range(4):
            io.u[c] = 0.0 if s_k < 0 else out[s_k, c]
        status = step.plant_step(k, k, plant_bypass if bypass[k] else plant, exo, quant, smodel, io, rec)
        if status != 0:
            return status, k
    return 0, n


def check_frames_capable(controller: str) -> None:
    spec = registry.get(controller)
    if not spec.frames_capable or spec.family not in (FAMILY_FLOAT, FAMILY_FIXED):
        names = [n for n, s in registry.CONTROLLERS.items() if s.frames_capable and s.family in (FAMILY_FLOAT, FAMILY_FIXED)]
        raise ConfigError(f"controller '{controller}': the offline frame-fault model plays out the sensor and "
                          f"command streams only, not the actuator-sensor frame the inner force loop needs "
                          f"(the HIL runs it with faults: afsmc hil session --fault); frame faults here take "
                          f"{', '.join(names)}")


def run_with_frame_faults(vehicle, excitation, controller: str, protocol: FrameProtocol, *, gains=None, config=None,
                          dt_s: float = SAMPLE_PERIOD_S, sensor_noise: dict | None = None, sensor_delay: bool = False,
                          noise_seed: int = 0):
    """The fused loop of `controller` (a frames-capable registry name) through CAN frames with the
    faults of `protocol` (`lockstep_protocol`): the sensors and commands quantised as the frames
    carry them, the ECU's and the plant's reactions to every lost or rejected frame as in a
    lockstep HIL session. Raises plant.sim.SimulationDiverged like run_closed_loop."""
    from plant import model
    from plant.sim import raise_diverged, substeps_per_sample

    from .loop import controller_struct, result_from_record

    check_sample_period(dt_s)
    check_frames_capable(controller)
    spec = registry.get(controller)
    n_sub = substeps_per_sample(dt_s, excitation.dt_sub_s)
    n = excitation.n_sub_steps // n_sub
    if protocol.n != n:
        raise ConfigError(f"the fault protocol covers {protocol.n} samples, the run has {n}")
    ctrl = registry.make_controller(controller, gains, config)
    mode = model.ACT_HYDRAULIC if spec.actuated else model.ACT_NONE
    plant = step.new_plant(vehicle.to_array(), mode)
    # the same plant (shared arrays) with the failsafe bypass open, as closedloop.stepper does it
    plant_bypass = plant._replace(mode=np.int64(model.ACT_BYPASS)) if spec.actuated else plant
    rec = step.new_record(n)
    smodel = step.sensor_model(n + 1, sensor_noise, sensor_delay, noise_seed)
    out = np.zeros((max(1, protocol.ev_frame.shape[0]), 4))
    io = step.new_io()
    status, k = run_faulted(n, controller_struct(ctrl, spec), plant, plant_bypass, step.exo_of(excitation, n_sub),
                            step.can_quant(True), smodel, io, rec, protocol.ev_ptr, protocol.ev_frame, protocol.src,
                            protocol.bypass, out, np.zeros_like(io.sensors))
    if status != 0:
        raise_diverged(status, k, plant.x, dt_s)
    return result_from_record(rec, n, excitation, n_sub, dt_s, controller)
