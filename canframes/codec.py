"""Fast CAN frame packing generated from `afsmc.dbc`, bit-identical to cantools.

The DBC is loaded once with cantools at import. For every message a `MessageLayout` turns the
signal list into a small int64 table (start bit, length, signedness) that numba kernels
(`kernels.py`) pack and unpack; for the two 1 ms frames scaling, rounding, saturation, packing
and the E2E CRC run in one compiled call (`encode_sealed` / `decode_scaled`), because at this
size the cost is the per-call overhead of Python and numpy, not the arithmetic.

Rounding and saturation (the contract, matching cantools 45 exactly):

- A scaled signal's raw value is `round((value - offset) / scale)` computed in float64 with
  round-half-to-even (Python's `round`, numpy's `rint`): exactly what cantools' `encode_message`
  does, so the bytes are identical. Decoding is `raw * scale + offset`, as cantools'.
- Out-of-range values saturate to the DBC [min, max] (in the raw domain: raw is clipped to the
  raws of min and max) instead of wrapping; each frame object counts clamped values in
  `saturated`. cantools would raise for them; its bytes for the clamped value are ours.
- NaN cannot be encoded in an integer signal and raises; +-inf saturate. Float32 signals (the
  diagnostic s and phi_hat) carry NaN as NaN and clamp finite overflow to the DBC range.
- Integer fields with exact meaning (sample index, flags, enums, seed) are validated and raise
  `ConfigError` when out of range instead of saturating; the alive counter is taken mod 256.

`quantize_sensors(values)` returns decode(encode(values)) for the sensor block without building a
frame (same float operations, so bit-identical), `quantize_act_sensors` the same for the actuator
transducers (PL, xv); `quantize_into` is their numba twin for fused loops.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import struct
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, ClassVar, NamedTuple

import can
import cantools
import numpy as np

from afsmc_common import CORNERS, DBC_PATH, ConfigError

from . import kernels as _k
from .e2e import E2EReceiver, E2EStatus, p05_seal

# DBC_PATH (afsmc_common) is re-exported: the database is the contract of both nodes.
DATABASE = cantools.database.load_file(str(DBC_PATH))

#: Column order of the sensor block, as in `firmware_model.reference` (S_Z, S_ZD, S_W, S_WD, S_F).
SENSOR_QUANTITIES = ("Z", "ZD", "W", "WD", "F")
#: Column order of the actuator-sensor block, as in `plant.sensors` (AS_PL, AS_XV): load pressure
#: in Pa, spool position in m.
ACT_SENSOR_QUANTITIES = ("PL", "XV")

_U32_MAX = 0xFFFFFFFF
_F32 = struct.Struct("<f")
_U32 = struct.Struct("<I")


@dataclasses.dataclass(frozen=True)
class SignalLayout:
    name: str
    start_bit: int
    length_bits: int
    is_signed: bool
    is_float: bool  # IEEE float32 (SIG_VALTYPE_ 1); raw is the bit pattern
    scale: float | int
    offset: float | int
    minimum: float
    maximum: float
    raw_min: int  # for float32 signals: unused (0)
    raw_max: int
    unit: str
    choices: Mapping[int, str] | None

    @property
    def is_scaled(self) -> bool:
        return not self.is_float and not (self.scale == 1 and self.offset == 0)

    def to_raw(self, value) -> tuple[int, bool]:
        """(raw integer, saturated?) for one physical value; the generic (slow) path."""
        if self.is_float:
            v = float(value)
            if v > self.maximum:
                return _U32.unpack(_F32.pack(self.maximum))[0], True
            if v < self.minimum:
                return _U32.unpack(_F32.pack(self.minimum))[0], True
            return _U32.unpack(_F32.pack(v))[0], False
        if isinstance(value, (int, np.integer)) and not self.is_scaled:
            raw = int(value)
        else:
            v = float(value)
            if math.isnan(v):
                raise ConfigError(
                    f"signal '{self.name}' is NaN; allowed range {self.minimum}..{self.maximum} {self.unit}".rstrip()
                )
            if math.isinf(v):
                return (self.raw_max if v > 0 else self.raw_min), True
            raw = round((v - self.offset) / self.scale) if self.is_scaled else round(v)
        if raw > self.raw_max:
            return self.raw_max, True
        if raw < self.raw_min:
            return self.raw_min, True
        return raw, False

    def from_raw(self, raw: int):
        if self.is_float:
            return _F32.unpack(_U32.pack(raw))[0]
        if not self.is_scaled:
            return raw
        return raw * self.scale + self.offset


def _signal_layout(sig) -> SignalLayout:
    if sig.byte_order != "little_endian":
        raise RuntimeError(f"afsmc.dbc: signal {sig.name} must be Intel (@1); the fast codec packs little-endian")
    if sig.is_float:
        if sig.length != 32:
            raise RuntimeError(f"afsmc.dbc: float signal {sig.name} must be 32 bits")
        raw_min = raw_max = 0
    else:
        conv = sig.conversion
        scale, offset = conv.scale, conv.offset
        if not (scale == 1 and offset == 0) and isinstance(scale, int):
            # cantools' LinearIntegerConversion rounds through divmod; the fast path does not model it.
            raise RuntimeError(f"afsmc.dbc: signal {sig.name} has an integer scale other than 1")
        if scale == 1 and offset == 0:
            raw_min, raw_max = round(sig.minimum), round(sig.maximum)
        else:
            raw_min = round((sig.minimum - offset) / scale)
            raw_max = round((sig.maximum - offset) / scale)
        lo = -(1 << (sig.length - 1)) if sig.is_signed else 0
        hi = (1 << (sig.length - 1)) - 1 if sig.is_signed else (1 << sig.length) - 1
        if not lo <= raw_min <= raw_max <= hi:
            raise RuntimeError(f"afsmc.dbc: range of {sig.name} does not fit its {sig.length} bits")
    return SignalLayout(
        name=sig.name,
        start_bit=sig.start,
        length_bits=sig.length,
        is_signed=sig.is_signed,
        is_float=sig.is_float,
        scale=sig.conversion.scale,
        offset=sig.conversion.offset,
        minimum=float(sig.minimum),
        maximum=float(sig.maximum),
        raw_min=raw_min,
        raw_max=raw_max,
        unit=sig.unit or "",
        choices=dict(sig.choices) if sig.choices else None,
    )


class MessageLayout:
    """One DBC message: its signals in start-bit order and the bit-layout table the kernels use."""

    def __init__(self, message) -> None:
        self.message = message  # the cantools Message (tests compare against it)
        self.name: str = message.name
        self.frame_id: int = message.frame_id
        self.length: int = message.length
        self.is_fd: bool = message.is_fd
        self.cycle_time_s: float | None = message.cycle_time / 1000.0 if message.cycle_time else None
        self.senders: tuple[str, ...] = tuple(message.senders)
        self.receivers: tuple[str, ...] = tuple(sorted(message.receivers))
        attrs = message.dbc.attributes
        self.data_id: int = int(attrs["E2EDataID"].value)
        mdc = attrs.get("E2EMaxDeltaCounter")
        self.max_delta_counter: int = int(mdc.value) if mdc is not None else 1
        self.signals: tuple[SignalLayout, ...] = tuple(
            sorted((_signal_layout(s) for s in message.signals), key=lambda s: s.start_bit)
        )
        self.index: dict[str, int] = {s.name: i for i, s in enumerate(self.signals)}
        used = 0
        for s in self.signals:
            mask = ((1 << s.length_bits) - 1) << s.start_bit
            if used & mask or s.start_bit + s.length_bits > 8 * self.length:
                raise RuntimeError(f"afsmc.dbc: signal {s.name} overlaps another or the frame end")
            used |= mask
        crc, alive = self.signals[0], self.signals[1]
        if (crc.start_bit, crc.length_bits, alive.start_bit, alive.length_bits) != (0, 16, 16, 8):
            raise RuntimeError(f"afsmc.dbc: {self.name} must start with the E2E CRC (0|16) and alive counter (16|8)")
        self.table = np.array(
            [(s.start_bit, s.length_bits, int(s.is_signed and not s.is_float)) for s in self.signals], dtype=np.int64
        )
        self.table.setflags(write=False)

    def pack_raw(self, raws: Sequence[int]) -> bytes:
        """Frame bytes with each signal's raw integer (two's complement or bit pattern) in place."""
        return _k.pack(np.asarray(raws, dtype=np.int64), self.table, self.length).tobytes()

    def unpack_raw(self, data) -> list[int]:
        return _k.unpack(data if type(data) is bytes else bytes(data), self.table).tolist()

    def qtable(self, names: Sequence[str]) -> np.ndarray:
        """(m, 4) float64 scale, offset, raw_min, raw_max of the named scaled signals."""
        sigs = [self.signals[self.index[n]] for n in names]
        if any(not s.is_scaled for s in sigs):
            raise RuntimeError(f"afsmc.dbc: {self.name}: {names} must all be scaled integer signals")
        q = np.array([(s.scale, s.offset, s.raw_min, s.raw_max) for s in sigs], dtype=np.float64)
        q.setflags(write=False)
        return q


LAYOUTS: dict[str, MessageLayout] = {m.name: MessageLayout(m) for m in DATABASE.messages}
_BY_ID: dict[int, MessageLayout] = {lay.frame_id: lay for lay in LAYOUTS.values()}


def make_can_message(frame_id: int, data: bytes, timestamp: float = 0.0) -> can.Message:
    """A python-can CAN FD message (bit-rate switch on, standard 11-bit ID)."""
    return can.Message(
        arbitration_id=frame_id,
        data=data,
        is_extended_id=False,
        is_fd=True,
        bitrate_switch=True,
        timestamp=timestamp,
    )


# ---------------------------------------------------------------------------------- enums


class SessionCommand(enum.IntEnum):
    NONE = 0
    START = 1
    STOP = 2
    RESET = 3


class SessionMode(enum.IntEnum):
    LOCKSTEP = 0
    REALTIME = 1


class ControllerKind(enum.IntEnum):
    """What the ECU runs, as the Session and Diag frames name it (`closedloop.registry`'s
    `frame_kind`). 0-2: the paper's laws with the FOPID straight to the valve, the same numbers
    as firmware_model's KIND_PASSIVE, KIND_SMC, KIND_AFSMC; 3-7: outer laws through the inner
    force loop, which reads the actuator-sensor frame as well (7: the last value of the 3-bit
    field). A fixed-point model carries the
    kind of the law it implements (afsmc-fixed: AFSMC)."""

    PASSIVE = 0
    SMC = 1
    AFSMC = 2
    SMC_FORCE = 3
    AFSMC_FORCE = 4
    SKYHOOK = 5
    LQR = 6
    AFSMC_EQ = 7


def _check_enum_against_dbc(cls: type[enum.IntEnum], message: str, signal: str) -> None:
    choices = LAYOUTS[message].signals[LAYOUTS[message].index[signal]].choices or {}
    want = {int(k): str(v) for k, v in choices.items()}
    have = {int(m): m.name.lower() for m in cls}
    if want != have:
        raise RuntimeError(f"afsmc.dbc VAL_ {message}.{signal} {want} differs from {cls.__name__} {have}")


_check_enum_against_dbc(SessionCommand, "AFSMC_Session", "Session_Cmd")
_check_enum_against_dbc(SessionMode, "AFSMC_Session", "Session_Mode")
_check_enum_against_dbc(ControllerKind, "AFSMC_Session", "Session_Kind")
_check_enum_against_dbc(ControllerKind, "AFSMC_Diag", "Diag_Kind")


# ----------------------------------------------------------------------------- frame codecs


def _check_uint(name: str, value, maximum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 0 <= value <= maximum:
        raise ConfigError(f"{name} must be an integer in 0..{maximum}, got {value!r}")
    return int(value)


def _check_enum(name: str, cls: type[enum.IntEnum], value) -> int:
    """An enum member, its number, or its DBC value-table name (case-insensitive)."""
    try:
        if isinstance(value, str):
            return int(cls[value.upper()])
        return int(cls(value))
    except (KeyError, ValueError):
        allowed = ", ".join(f"{m.value} {m.name.lower()}" for m in cls)
        raise ConfigError(f"{name} must be one of {allowed}; got {value!r}") from None


class FrameCodec:
    """Base of the per-message codecs. An instance owns its `saturated` counter (values clamped
    to the DBC range since creation); the layout is shared."""

    MESSAGE: ClassVar[str]

    def __init__(self) -> None:
        self.layout = LAYOUTS[self.MESSAGE]
        self.saturated = 0

    @property
    def frame_id(self) -> int:
        return self.layout.frame_id

    @property
    def length(self) -> int:
        return self.layout.length

    @property
    def data_id(self) -> int:
        return self.layout.data_id

    @property
    def cycle_time_s(self) -> float | None:
        return self.layout.cycle_time_s

    def receiver(self, max_delta_counter: int | None = None) -> E2EReceiver:
        """An E2E checker for this frame; the allowed counter gap defaults to the DBC's."""
        mdc = self.layout.max_delta_counter if max_delta_counter is None else max_delta_counter
        return E2EReceiver(self.frame_id, self.length, self.data_id, mdc)

    def message(self, data: bytes, timestamp: float = 0.0) -> can.Message:
        return make_can_message(self.frame_id, data, timestamp)

    def encode_signals(self, values: Mapping[str, Any], counter: int) -> bytes:
        """Generic encoder: every signal but the CRC and alive counter by name, physical units."""
        lay = self.layout
        raws = [0] * len(lay.signals)
        raws[1] = counter & 0xFF
        missing = [s.name for s in lay.signals[2:] if s.name not in values]
        if missing:
            raise ConfigError(f"{lay.name}: missing signal(s) {', '.join(missing)}")
        for i, s in enumerate(lay.signals[2:], start=2):
            raws[i], sat = s.to_raw(values[s.name])
            self.saturated += sat
        return p05_seal(lay.pack_raw(raws), lay.data_id)

    def decode_signals(self, data) -> dict[str, Any]:
        """Every signal by name (E2E not checked here: use `receiver()` first)."""
        lay = self.layout
        return {s.name: s.from_raw(r) for s, r in zip(lay.signals, lay.unpack_raw(data))}


class _ScaledFrame(FrameCodec):
    """A frame of integer header fields followed by one block of scaled signals (`NAMES`)."""

    NAMES: ClassVar[tuple[str, ...]]
    HEADER: ClassVar[tuple[str, ...]]  # signals before the block, CRC and alive counter first

    def __init__(self) -> None:
        super().__init__()
        lay = self.layout
        order = [s.name for s in lay.signals]
        if order != [*self.HEADER, *self.NAMES]:
            raise RuntimeError(f"afsmc.dbc: {lay.name} signal order {order} differs from the codec's")
        self._q = lay.qtable(self.NAMES)
        self._n_header = len(self.HEADER)

    def _seal(self, header: list[int], v: np.ndarray) -> bytes:
        frame, n_sat = _k.encode_sealed(np.array(header, dtype=np.int64), v, self._q, self.layout.table,
                                        self.layout.length, self.layout.data_id)
        if n_sat < 0:
            s = self.layout.signals[self._n_header - 1 - n_sat]
            raise ConfigError(f"signal '{s.name}' is NaN; allowed range {s.minimum}..{s.maximum} {s.unit}")
        self.saturated += n_sat
        return frame.tobytes()

    def _open(self, data) -> tuple[list[int], np.ndarray]:
        raws, vals = _k.decode_scaled(data if type(data) is bytes else bytes(data),
                                      self.layout.table, self._n_header, self._q)
        return raws.tolist(), vals


class SensorFrame(_ScaledFrame):
    """PLANT -> ECU every 1 ms: sample index and the (4, 5) sensor block."""

    MESSAGE = "AFSMC_Sensor"
    HEADER = ("Sensor_CRC", "Sensor_Alive", "Sensor_Sample")
    NAMES = tuple(f"{q}_{c}" for c in CORNERS for q in SENSOR_QUANTITIES)

    def encode(self, sample: int, values, counter: int) -> bytes:
        _check_uint("sensor sample index", sample, _U32_MAX)
        v = np.ascontiguousarray(values, dtype=np.float64)
        if v.shape != (4, 5):
            raise ConfigError(f"sensor values must have shape (4, 5), got {v.shape}")
        return self._seal([0, counter & 0xFF, sample], v.reshape(20))

    def decode(self, data) -> tuple[int, np.ndarray]:
        """(sample index, sensor values (4, 5) float64) exactly as cantools decodes them."""
        raws, vals = self._open(data)
        return raws[2], vals.reshape(4, 5)


class ActSensorFrame(_ScaledFrame):
    """PLANT -> ECU every 1 ms, right after the sensor frame of the same sample: the actuator's
    own transducers per corner, load pressure PL (Pa) and spool position xv (m), the (4, 2) block
    in `ACT_SENSOR_QUANTITIES` order. The inner force loop needs both frames of a sample."""

    MESSAGE = "AFSMC_ActSensor"
    HEADER = ("ActSensor_CRC", "ActSensor_Alive", "ActSensor_Sample")
    NAMES = tuple(f"{q}_{c}" for c in CORNERS for q in ACT_SENSOR_QUANTITIES)

    def encode(self, sample: int, values, counter: int) -> bytes:
        _check_uint("actuator sensor sample index", sample, _U32_MAX)
        v = np.ascontiguousarray(values, dtype=np.float64)
        if v.shape != (4, 2):
            raise ConfigError(f"actuator sensor values must have shape (4, 2), got {v.shape}")
        return self._seal([0, counter & 0xFF, sample], v.reshape(8))

    def decode(self, data) -> tuple[int, np.ndarray]:
        """(sample index, [PL, xv] per corner (4, 2) float64) exactly as cantools decodes them."""
        raws, vals = self._open(data)
        return raws[2], vals.reshape(4, 2)


class CommandStatus(NamedTuple):
    ok: bool
    sensor_stale: bool
    failsafe: bool


class CommandFrame(_ScaledFrame):
    """ECU -> PLANT every 1 ms: the valve volts answering a sensor sample, and status bits."""

    MESSAGE = "AFSMC_Command"
    HEADER = ("Command_CRC", "Command_Alive", "Command_Sample", "Command_Ok", "Command_SensorStale",
              "Command_Failsafe")
    NAMES = tuple(f"U_{c}" for c in CORNERS)

    def encode(self, sample: int, volts, counter: int, *, ok: bool = True, sensor_stale: bool = False,
               failsafe: bool = False) -> bytes:
        _check_uint("command sample index", sample, _U32_MAX)
        v = np.ascontiguousarray(volts, dtype=np.float64)
        if v.shape != (4,):
            raise ConfigError(f"valve volts must have shape (4,), got {v.shape}")
        return self._seal([0, counter & 0xFF, sample, int(bool(ok)), int(bool(sensor_stale)),
                           int(bool(failsafe))], v)

    def decode(self, data) -> tuple[int, np.ndarray, CommandStatus]:
        raws, vals = self._open(data)
        return raws[2], vals, CommandStatus(bool(raws[3]), bool(raws[4]), bool(raws[5]))


#: E2EReceiver statistic -> Diag signal suffix.
RX_COUNTER_FIELDS = ("bad_crc", "repeated", "jumped", "lost", "bad_length", "wrong_id")
_RX_SIGNALS = ("RxBadCrc", "RxRepeated", "RxJumped", "RxLost", "RxBadLength", "RxWrongId")


def rx_counters(receiver: E2EReceiver) -> dict[str, int]:
    """The diagnostic frame's receive counters from an `E2EReceiver`."""
    c = receiver.counts
    return {
        "bad_crc": c[E2EStatus.BAD_CRC],
        "repeated": c[E2EStatus.REPEATED],
        "jumped": c[E2EStatus.JUMPED],
        "lost": receiver.lost,
        "bad_length": c[E2EStatus.WRONG_LENGTH],
        "wrong_id": c[E2EStatus.WRONG_ID],
    }


@dataclasses.dataclass(frozen=True)
class DiagData:
    sample: int
    kind: ControllerKind
    ok: bool
    sensor_stale: bool
    failsafe: bool
    fd_n: np.ndarray  # (4,) desired force
    s: np.ndarray  # (4,) sliding variable (float32 precision)
    phi_hat: np.ndarray  # (4,) adaptive estimate (float32 precision)
    rx: dict[str, int]  # RX_COUNTER_FIELDS, each saturating at 65535
    exec_time_us: int  # saturating at 65535


class DiagFrame(FrameCodec):
    """ECU -> HOST every 10 ms: controller internals and receive-error counters."""

    MESSAGE = "AFSMC_Diag"

    def encode(self, sample: int, counter: int, *, kind, fd_n, s, phi_hat, rx=None,
               exec_time_us: int = 0, ok: bool = True, sensor_stale: bool = False,
               failsafe: bool = False) -> bytes:
        """`rx`: an E2EReceiver, a mapping with RX_COUNTER_FIELDS keys, or None (zeros)."""
        values: dict[str, Any] = {
            "Diag_Sample": _check_uint("diag sample index", sample, _U32_MAX),
            "Diag_Kind": _check_enum("controller kind", ControllerKind, kind),
            "Diag_Ok": int(bool(ok)),
            "Diag_SensorStale": int(bool(sensor_stale)),
            "Diag_Failsafe": int(bool(failsafe)),
            "Diag_ExecTime": max(0, int(exec_time_us)),
        }
        for name, arr in (("FD", fd_n), ("S", s), ("PHI", phi_hat)):
            a = np.asarray(arr, dtype=np.float64)
            if a.shape != (4,):
                raise ConfigError(f"diag {name.lower()} must have shape (4,), got {a.shape}")
            for c, x in zip(CORNERS, a.tolist()):
                values[f"{name}_{c}"] = x
        counts = rx_counters(rx) if isinstance(rx, E2EReceiver) else dict(rx or {})
        for field, sig in zip(RX_COUNTER_FIELDS, _RX_SIGNALS):
            values[f"Diag_{sig}"] = max(0, int(counts.get(field, 0)))
        return self.encode_signals(values, counter)

    def decode(self, data) -> DiagData:
        d = self.decode_signals(data)
        return DiagData(
            sample=d["Diag_Sample"],
            kind=ControllerKind(d["Diag_Kind"]),
            ok=bool(d["Diag_Ok"]),
            sensor_stale=bool(d["Diag_SensorStale"]),
            failsafe=bool(d["Diag_Failsafe"]),
            fd_n=np.array([d[f"FD_{c}"] for c in CORNERS]),
            s=np.array([d[f"S_{c}"] for c in CORNERS]),
            phi_hat=np.array([d[f"PHI_{c}"] for c in CORNERS]),
            rx={f: d[f"Diag_{sig}"] for f, sig in zip(RX_COUNTER_FIELDS, _RX_SIGNALS)},
            exec_time_us=d["Diag_ExecTime"],
        )


@dataclasses.dataclass(frozen=True)
class SessionControl:
    command: SessionCommand
    mode: SessionMode
    kind: ControllerKind
    seed: int
    n_samples: int  # 0: run until stopped


class SessionFrame(FrameCodec):
    """HOST -> PLANT, ECU on demand: start / stop / reset a run and configure it."""

    MESSAGE = "AFSMC_Session"

    def encode(self, counter: int, command, *, mode=SessionMode.LOCKSTEP, kind=ControllerKind.AFSMC,
               seed: int = 0, n_samples: int = 0) -> bytes:
        values = {
            "Session_Cmd": _check_enum("session command", SessionCommand, command),
            "Session_Mode": _check_enum("session mode", SessionMode, mode),
            "Session_Kind": _check_enum("controller kind", ControllerKind, kind),
            "Session_Seed": _check_uint("seed", seed, _U32_MAX),
            "Session_Samples": _check_uint("n_samples", n_samples, _U32_MAX),
        }
        return self.encode_signals(values, counter)

    def decode(self, data) -> SessionControl:
        d = self.decode_signals(data)
        return SessionControl(
            command=SessionCommand(d["Session_Cmd"]),
            mode=SessionMode(d["Session_Mode"]),
            kind=ControllerKind(d["Session_Kind"]),
            seed=d["Session_Seed"],
            n_samples=d["Session_Samples"],
        )


FRAME_CODECS: dict[int, type[FrameCodec]] = {
    LAYOUTS[cls.MESSAGE].frame_id: cls for cls in (SessionFrame, SensorFrame, ActSensorFrame, CommandFrame, DiagFrame)
}

# ------------------------------------------------------------------------------- quantisation


class QuantTables(NamedTuple):
    """Per-element scale, offset and raw limits (float64, read-only) of a block of signals."""

    scale: np.ndarray
    offset: np.ndarray
    raw_min: np.ndarray
    raw_max: np.ndarray


def _tables(cls: type[_ScaledFrame], shape: tuple[int, ...]) -> QuantTables:
    q = LAYOUTS[cls.MESSAGE].qtable(cls.NAMES)
    cols = []
    for j in range(4):
        c = np.ascontiguousarray(q[:, j]).reshape(shape)
        c.setflags(write=False)
        cols.append(c)
    return QuantTables(*cols)


SENSOR_QUANT = _tables(SensorFrame, (4, 5))
ACT_SENSOR_QUANT = _tables(ActSensorFrame, (4, 2))
COMMAND_QUANT = _tables(CommandFrame, (4,))


def _quantize(values, q: QuantTables, what: str, cls: type[_ScaledFrame]) -> np.ndarray:
    v = np.asarray(values, dtype=np.float64)
    if v.shape != q.scale.shape:
        raise ConfigError(f"{what} must have shape {q.scale.shape}, got {v.shape}")
    r = np.minimum(np.maximum(np.rint((v - q.offset) / q.scale), q.raw_min), q.raw_max)
    if np.isnan(r).any():
        lay = LAYOUTS[cls.MESSAGE]
        s = lay.signals[lay.index[cls.NAMES[int(np.flatnonzero(np.isnan(r))[0])]]]
        raise ConfigError(f"signal '{s.name}' is NaN; allowed range {s.minimum}..{s.maximum} {s.unit}")
    return r * q.scale + q.offset


def quantize_sensors(values) -> np.ndarray:
    """(4, 5) float64 sensor values as a receiver decodes them after the sensor frame: rounded
    half-to-even to the DBC resolution and saturated to its range. Bit-identical to
    `SensorFrame().decode(SensorFrame().encode(k, values, c))[1]`, without building a frame."""
    return _quantize(values, SENSOR_QUANT, "sensor values", SensorFrame)


def quantize_act_sensors(values) -> np.ndarray:
    """(4, 2) [PL Pa, xv m] per corner as the ECU decodes them after the actuator-sensor frame
    (see quantize_sensors): bit-identical to ActSensorFrame's decode(encode(...))."""
    return _quantize(values, ACT_SENSOR_QUANT, "actuator sensor values", ActSensorFrame)


def quantize_command(volts) -> np.ndarray:
    """(4,) valve volts as the plant decodes them from the command frame (see quantize_sensors)."""
    return _quantize(volts, COMMAND_QUANT, "valve volts", CommandFrame)


def saturation_mask(values, q: QuantTables = SENSOR_QUANT) -> np.ndarray:
    """Which elements of `values` a frame would clamp (outside the DBC range after rounding)."""
    r = np.rint((np.asarray(values, dtype=np.float64) - q.offset) / q.scale)
    return (r < q.raw_min) | (r > q.raw_max)


#: numba twin of quantize_sensors / quantize_command for fused loops, on 1-D views:
#: `quantize_into(x.reshape(-1), *(t.reshape(-1) for t in SENSOR_QUANT), out.reshape(-1))`.
#: Returns the number of saturated elements, or -1 at a NaN.
quantize_into = _k.quantize_into


def layout_for_id(frame_id: int) -> MessageLayout:
    try:
        return _BY_ID[frame_id]
    except KeyError:
        known = ", ".join(f"{i:#x}" for i in sorted(_BY_ID))
        raise ConfigError(f"frame id {frame_id:#x} is not in afsmc.dbc (known: {known})") from None
