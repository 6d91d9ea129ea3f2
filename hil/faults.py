"""Fault injection on frames in flight between the HIL nodes.

A fault spec is `KIND:ARGS[@SIDE]`; several may be given per session (`--fault` repeated). The
syntax is parsed in one place, canframes.faultspec (the offline model of a lockstep session,
closedloop.frame_faults, parses it there too); this module injects the faults:

| spec | effect on each frame (seeded, one random draw per spec per frame) |
|---|---|
| `drop:P` | not sent |
| `delay:BURST_MS:EVERY_MS` | frames sent in the first BURST_MS of every EVERY_MS window are held and released, in order, before the first frame sent after the burst |
| `duplicate:P` | sent twice, back to back (identical bytes, same alive counter) |
| `reorder:P` | held back and sent right after the sender's next frame |
| `corrupt:P` | one random bit of the payload flipped (the CRC-16 catches every single-bit error) |
| `counter-jump:P[:JUMP]` | the sender's alive counter advances by JUMP (default 16) instead of 1, from this frame on (CRC resealed: the frame is authentic, its freshness is not) |
| `kill-ecu:T_S` | the ECU dies at session time T_S (process: SIGKILL; thread: stops dead) |

SIDE is `plant` (the plant's sensor frames, and its actuator-sensor frames through a second
injector with its own draws), `ecu` (the ECU's command frames) or `both` (the default). Faults hit
the 1 ms frames only: session control and diagnostics pass unharmed, so the host can still steer
a session and read the ECU's counters while the loop is being broken.

Time is the sender's session time (`t_s` of the frame it sends: the sample index times 1 ms), so a
lockstep session, whose wall-clock pace depends on the machine, sees the same faults as a
real-time one; the random draws depend only on the seed, the side and the frame sequence.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable, Iterable, Sequence

import can

from canframes import ActSensorFrame, CommandFrame, SensorFrame, layout_for_id, make_can_message
from canframes.e2e import p05_protect
# The one parser of the fault syntax (the offline model, closedloop.frame_faults, parses with it too).
from canframes.faultspec import FRAME_FAULTS, FaultSpec, parse_fault, parse_faults  # noqa: F401 (re-exported)
from afsmc_common import ConfigError

#: The frames faults apply to: the 1 ms control pair (the plant's actuator-sensor frames, 1 ms too,
#: go through an injector of their own: ACT_FAULTED_IDS, stream "act").
FAULTED_IDS = frozenset((SensorFrame().frame_id, CommandFrame().frame_id))
ACT_FAULTED_IDS = frozenset((ActSensorFrame().frame_id,))


def kill_time_s(faults: Sequence[FaultSpec]) -> float | None:
    for f in faults:
        if f.kind == "kill-ecu":
            return f.t_s
    return None


class FaultInjector:
    """Wraps one node's send path. `send(msg, t_s)` applies the node's faults and passes what is
    left to `emit` (the real send). `counts[kind]` are the frames each fault hit; `events` lists
    (kind, n) with n the frame's index in this sender's faulted stream (0-based)."""

    def __init__(self, faults: Sequence[FaultSpec], side: str, seed: int, emit: Callable[[can.Message], None],
                 faulted_ids: Iterable[int] = FAULTED_IDS, stream: str = ""):
        """`stream`: a name for a second faulted stream of the same side (the plant's actuator-sensor
        frames, "act"): its own injector with its own random draws, alive-counter offset and held
        frames, so that adding it leaves the draws on the first stream as they were."""
        if side not in ("plant", "ecu"):
            raise ConfigError(f"fault injector side '{side}' must be plant or ecu")
        self.side = side
        self.stream = stream
        self.faults = tuple(f for f in faults if f.applies_to(side))
        self._emit = emit
        self._ids = frozenset(faulted_ids)
        # A string seed is hashed by `random` with SHA-512: stable across runs and processes.
        self._rng = random.Random(f"afsmc-faults:{seed}:{side}" + (f":{stream}" if stream else ""))
        self.counts: dict[str, int] = {k: 0 for k in FRAME_FAULTS}
        self.events: list[tuple[str, int]] = []
        self.n_frames = 0  # faulted-stream frames offered to send()
        self.n_emitted = 0  # frames that reached the wire (duplicates included)
        self.n_discarded = 0  # frames still held when the injector was closed
        self._counter_offset = 0
        self._delayed: list[tuple[float, can.Message]] = []  # (release t_s, frame)
        self._reordered: list[can.Message] = []

    @property
    def active(self) -> bool:
        return bool(self.faults)

    def _out(self, msg: can.Message) -> None:
        self._emit(msg)
        self.n_emitted += 1

    def _hit(self, kind: str, n: int) -> None:
        self.counts[kind] += 1
        self.events.append((kind, n))

    def send(self, msg: can.Message, t_s: float) -> None:
        if not self.faults or msg.arbitration_id not in self._ids:
            self._out(msg)
            return
        n = self.n_frames
        self.n_frames += 1
        self._release_delayed(t_s)
        draws = [self._rng.random() for _ in self.faults]
        data = bytearray(msg.data)
        changed = False
        for f, r in zip(self.faults, draws):
            if f.kind == "counter-jump" and r < f.p:
                self._counter_offset = (self._counter_offset + f.jump - 1) & 0xFF
                self._hit("counter-jump", n)
        if self._counter_offset:
            p05_protect(data, layout_for_id(msg.arbitration_id).data_id, data[2] + self._counter_offset)
            changed = True
        for f, r in zip(self.faults, draws):
            if f.kind == "corrupt" and r < f.p:
                bit = self._rng.randrange(8 * len(data))
                data[bit // 8] ^= 1 << (bit % 8)
                changed = True
                self._hit("corrupt", n)
        if changed:
            msg = make_can_message(msg.arbitration_id, bytes(data))
        for f, r in zip(self.faults, draws):
            if f.kind == "drop" and r < f.p:
                self._hit("drop", n)
                return
        for f in self.faults:
            if f.kind == "delay":
                t_ms = 1e3 * t_s
                start_ms = math.floor(t_ms / f.every_ms) * f.every_ms
                if t_ms < start_ms + f.burst_ms:
                    self._delayed.append((1e-3 * (start_ms + f.burst_ms), msg))
                    self._hit("delay", n)
                    return
        copies = 1
        for f, r in zip(self.faults, draws):
            if f.kind == "duplicate" and r < f.p:
                copies = 2
                self._hit("duplicate", n)
        for f, r in zip(self.faults, draws):
            if f.kind == "reorder" and r < f.p:
                self._reordered.append(msg)
                self._hit("reorder", n)
                return
        self._out(msg)
        if copies == 2:
            self._out(make_can_message(msg.arbitration_id, bytes(msg.data)))
        held, self._reordered = self._reordered, []
        for m in held:
            self._out(m)

    def _release_delayed(self, t_s: float) -> None:
        # A small tolerance: t_s is k * 1e-3 in float, the window end a float product too.
        while self._delayed and self._delayed[0][0] <= t_s + 1e-9:
            self._out(self._delayed.pop(0)[1])

    def close(self) -> None:
        """Forget frames still held (the session is over; nobody waits for them)."""
        self.n_discarded += len(self._delayed) + len(self._reordered)
        self._delayed.clear()
        self._reordered.clear()

    def report(self) -> dict:
        return {"side": self.side, "stream": self.stream or "main", "faults": [str(f) for f in self.faults],
                "counts": dict(self.counts),
                "frames": self.n_frames, "emitted": self.n_emitted, "discarded": self.n_discarded,
                "events": [list(e) for e in self.events]}
