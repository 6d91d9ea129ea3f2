"""The one parser of CAN fault specs, `KIND:ARGS[@SIDE]` (the HIL's `--fault`, a campaign's `can.faults`).

It lives here, beside the frames the faults hit, because both sides of the project parse the same
syntax: the HIL (hil/faults.py, which injects the faults into real frames in flight) and the
offline model of a lockstep session (closedloop/frame_faults.py), which may not import hil. It
imports nothing but afsmc_common, so the ECU process pulls in no kernel or plant code with it.

| spec | meaning (the injector's effect: hil/faults.py) |
|---|---|
| `drop:P`, `duplicate:P`, `reorder:P`, `corrupt:P` | per frame, with probability P in 0..1 |
| `delay:BURST_MS:EVERY_MS` | the frames of the first BURST_MS of every EVERY_MS window held |
| `counter-jump:P[:JUMP]` | the alive counter jumps by JUMP (2..255, default 16) with probability P |
| `kill-ecu:T_S` | the ECU dies at session time T_S >= 0 (no side; a HIL session's only) |

SIDE is `plant`, `ecu` or `both` (the default). Errors are one line naming the fault, the field
and its allowed range, prefixed by what the caller calls the option (`--fault` or `fault`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable

from afsmc_common import ConfigError

#: Faults on the 1 ms frames (what an injector does to a frame in flight).
FRAME_FAULTS = ("drop", "delay", "duplicate", "reorder", "corrupt", "counter-jump")
#: Every fault kind: the frame faults and the HIL session's kill-ecu.
FAULT_KINDS = FRAME_FAULTS + ("kill-ecu",)
SIDES = ("plant", "ecu", "both")
DEFAULT_JUMP = 16
_FRAME_SYNTAX = "drop:P, delay:BURST_MS:EVERY_MS, duplicate:P, reorder:P, corrupt:P, counter-jump:P[:JUMP]"
_SIDE_SYNTAX = "each optionally @plant|@ecu|@both"
#: The syntax of every fault (FAULT_SYNTAX) and of the frame faults only (FRAME_FAULT_SYNTAX).
FAULT_SYNTAX = f"{_FRAME_SYNTAX}, kill-ecu:T_S, {_SIDE_SYNTAX}"
FRAME_FAULT_SYNTAX = f"{_FRAME_SYNTAX}, {_SIDE_SYNTAX}"


@dataclasses.dataclass(frozen=True)
class FaultSpec:
    kind: str
    side: str = "both"
    p: float = 0.0
    burst_ms: float = 0.0
    every_ms: float = 0.0
    jump: int = DEFAULT_JUMP
    t_s: float = 0.0
    text: str = ""

    def applies_to(self, side: str) -> bool:
        """Whether this fault hits the frames `side` ("plant" or "ecu") sends."""
        return self.kind != "kill-ecu" and self.side in (side, "both")

    def __str__(self) -> str:
        return self.text or self.kind


def _number(text: str, what: str, where: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ConfigError(f"{where}: {what} '{text}' is not a number") from None
    if not math.isfinite(v):
        raise ConfigError(f"{where}: {what} must be finite")
    return v


def _probability(text: str, where: str) -> float:
    p = _number(text, "probability", where)
    if not 0.0 <= p <= 1.0:
        raise ConfigError(f"{where}: probability {p:g} must be in 0..1")
    return p


def parse_fault(text: str, *, option: str = "--fault", kill_ecu_refused: str | None = None) -> FaultSpec:
    """One fault spec; ConfigError naming the field and its allowed range, prefixed by `option`
    (what the caller's user typed: `--fault`, a campaign's `fault`). kill_ecu_refused: None where
    kill-ecu is allowed (a HIL session), else why it is not (the error's text)."""
    if not isinstance(text, str) or not text.strip():
        syntax = FAULT_SYNTAX if kill_ecu_refused is None else FRAME_FAULT_SYNTAX
        raise ConfigError(f"{option} must be one of {syntax}; got {text!r}")
    spec = text.strip()
    where = f"{option} '{spec}'"
    body, _, side = spec.partition("@")
    side = side or "both"
    if side not in SIDES:
        raise ConfigError(f"{where}: side '@{side}' must be one of @plant, @ecu, @both")
    kind, *args = body.split(":")
    kind = kind.lower()
    if kind == "kill-ecu" and kill_ecu_refused is not None:
        raise ConfigError(f"{where}: {kill_ecu_refused}")
    kinds = FAULT_KINDS if kill_ecu_refused is None else FRAME_FAULTS
    if kind not in kinds:
        raise ConfigError(f"{where}: kind '{kind}' must be one of {', '.join(kinds)}")
    if kind in ("drop", "duplicate", "reorder", "corrupt"):
        if len(args) != 1:
            raise ConfigError(f"{where}: use {kind}:P with P in 0..1")
        return FaultSpec(kind, side, p=_probability(args[0], where), text=spec)
    if kind == "counter-jump":
        if len(args) not in (1, 2):
            raise ConfigError(f"{where}: use counter-jump:P[:JUMP], P in 0..1, JUMP in 2..255")
        jump = DEFAULT_JUMP
        if len(args) == 2:
            j = _number(args[1], "jump", where)
            if j != int(j) or not 2 <= j <= 255:
                raise ConfigError(f"{where}: jump {args[1]} must be an integer in 2..255")
            jump = int(j)
        return FaultSpec(kind, side, p=_probability(args[0], where), jump=jump, text=spec)
    if kind == "delay":
        if len(args) != 2:
            raise ConfigError(f"{where}: use delay:BURST_MS:EVERY_MS")
        burst = _number(args[0], "burst_ms", where)
        every = _number(args[1], "every_ms", where)
        if not every > 0:
            raise ConfigError(f"{where}: every_ms {every:g} must be > 0")
        if not 0 < burst < every:
            raise ConfigError(f"{where}: burst_ms {burst:g} must be in (0, every_ms={every:g})")
        return FaultSpec(kind, side, burst_ms=burst, every_ms=every, text=spec)
    # kill-ecu
    if len(args) != 1 or side != "both":
        raise ConfigError(f"{where}: use kill-ecu:T_S (no side)")
    t = _number(args[0], "t_s", where)
    if not t >= 0:
        raise ConfigError(f"{where}: t_s {t:g} must be >= 0")
    return FaultSpec(kind, side, t_s=t, text=spec)


def parse_faults(texts: Iterable[str | FaultSpec] | None, *, option: str = "--fault",
                 kill_ecu_refused: str | None = None) -> tuple[FaultSpec, ...]:
    """Several fault specs (texts or FaultSpecs); kill-ecu at most once."""
    faults = tuple(t if isinstance(t, FaultSpec) else parse_fault(t, option=option, kill_ecu_refused=kill_ecu_refused)
                   for t in (texts or ()))
    if kill_ecu_refused is not None and any(f.kind == "kill-ecu" for f in faults):
        f = next(f for f in faults if f.kind == "kill-ecu")
        raise ConfigError(f"{option} '{f}': {kill_ecu_refused}")
    if sum(f.kind == "kill-ecu" for f in faults) > 1:
        raise ConfigError(f"{option} kill-ecu may be given once per session")
    return faults
