"""Controller gains: per-corner frozen dataclasses, a four-corner `GainSet`, versioned JSON files.

File format (docs/architecture.md, "Gain files"):

    {"schema": "afsmc-gains/1", "controller": "afsmc" | "smc",
     "corners": {"FL": {"Kp": .., ...}, "FR": {..}, "RR": {..}, "RL": {..}},
     "provenance": {...free-form strings/numbers...}}

Every gain is checked against its bound (the paper's for the eight AFSMC gains and the FOPID
ones, docs/controller.md for the SMC's K and Phi); a bad file raises `ConfigError` naming the gain,
the corner and the allowed range.
"""

from __future__ import annotations

import json
import math
import numbers
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from afsmc_common import ConfigError

SCHEMA = "afsmc-gains/1"
#: Schema 2 adds an optional "inner" block: the inner force loop's gains per corner (InnerGains).
#: A set without one is still written as schema 1, so old readers and old files keep working.
SCHEMA_INNER = "afsmc-gains/2"
SCHEMAS = (SCHEMA, SCHEMA_INNER)
CORNER_NAMES = ("FL", "FR", "RR", "RL")
CONTROLLER_KINDS = ("afsmc", "smc")
N_GAINS = 8

# Columns of the (4, 8) gain array the kernel reads.
G_KP = 0
G_KI = 1
G_KD = 2
G_LAMBDA = 3
G_ETA = 4
G_C = 5
G_GAMMA = 6  # AFSMC: adaptation gain gamma
G_MU = 7  # AFSMC: mu (reaching gain and leakage 2 mu)
G_K = 6  # SMC: switching gain K, m/s^2
G_PHI = 7  # SMC: boundary layer Phi, m/s

#: The shipped gain files live next to the package (repository `gains/`).
GAINS_DIR = Path(__file__).resolve().parents[1] / "gains"
# The project's default gains: the ABC-tuned AFSMC set (docs/tuning.md: it beats Table IV by far
# but not passive on the validation roads) and the hand-picked SMC set (its ABC run did not
# converge and is kept as gains/tuned_smc.json for the record).
DEFAULT_FILES = {"afsmc": "tuned_afsmc.json", "smc": "smc_default.json"}


def _check_value(key: str, value: Any, lo: float, hi: float, corner: str | None) -> float:
    where = f"corner {corner}: " if corner else ""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ConfigError(f"{where}gain '{key}' must be a number in [{lo:g}, {hi:g}], got {type(value).__name__} {value!r}")
    v = float(value)
    if math.isnan(v) or not (lo <= v <= hi):
        raise ConfigError(f"{where}gain '{key}' = {value!r} is out of range [{lo:g}, {hi:g}]")
    return v


class _CornerGains:
    """Shared behaviour of the per-corner gain records (fields in kernel column order)."""

    #: (JSON key, low, high) per field, in column order.
    SPEC: ClassVar[tuple[tuple[str, float, float], ...]] = ()
    #: JSON keys a file may leave out, with the value they then take (fields added after files existed).
    OPTIONAL: ClassVar[dict[str, float]] = {}
    CONTROLLER: ClassVar[str] = ""

    def __post_init__(self) -> None:
        self._validate(None)

    def _validate(self, corner: str | None) -> None:
        for f, (key, lo, hi) in zip(fields(self), self.SPEC):
            object.__setattr__(self, f.name, _check_value(key, getattr(self, f.name), lo, hi, corner))

    @classmethod
    def keys(cls) -> tuple[str, ...]:
        return tuple(k for k, _, _ in cls.SPEC)

    @classmethod
    def bounds(cls) -> np.ndarray:
        """(8, 2) [low, high] per column."""
        return np.array([[lo, hi] for _, lo, hi in cls.SPEC], dtype=np.float64)

    def to_tuple(self) -> tuple[float, ...]:
        return tuple(getattr(self, f.name) for f in fields(self))

    def to_dict(self) -> dict[str, float]:
        return dict(zip(self.keys(), self.to_tuple()))

    @classmethod
    def from_dict(cls, data: Any, corner: str | None = None):
        where = f"corner {corner}: " if corner else ""
        if not isinstance(data, dict):
            raise ConfigError(f"{where}gains must be an object of {', '.join(cls.keys())}, got {type(data).__name__}")
        keys = cls.keys()
        for k in data:
            if k not in keys:
                raise ConfigError(f"{where}unknown gain '{k}' for controller '{cls.CONTROLLER}' (allowed: {', '.join(keys)})")
        for k in keys:
            if k not in data and k not in cls.OPTIONAL:
                raise ConfigError(f"{where}gain '{k}' is missing (needs {', '.join(keys)})")
        values = [_check_value(k, data.get(k, cls.OPTIONAL.get(k)), lo, hi, corner) for k, lo, hi in cls.SPEC]
        try:
            return cls(*values)
        except ConfigError as exc:  # a check across fields (_validate): name the corner too
            if not where or str(exc).startswith(where):
                raise
            raise ConfigError(f"{where}{exc}") from None


_FOPID_SPEC = (("Kp", 1.0, 500.0), ("Ki", 1.0, 500.0), ("Kd", 1.0, 500.0), ("lambda", 0.0, 1.0), ("eta", 0.0, 1.0))


@dataclass(frozen=True)
class AfsmcGains(_CornerGains):
    """One corner of the AFSMC + FOPID controller (paper Table IV columns, paper bounds)."""

    kp: float
    ki: float
    kd: float
    lam: float  # integral order lambda
    eta: float  # derivative order eta
    c: float  # sliding-surface slope, 1/s
    gamma: float  # adaptation gain
    mu: float  # reaching gain, 1/s

    SPEC: ClassVar = _FOPID_SPEC + (("c", 1.0, 10.0), ("gamma", 0.0, 1.0), ("mu", 1.0, 10.0))
    CONTROLLER: ClassVar = "afsmc"


@dataclass(frozen=True)
class SmcGains(_CornerGains):
    """One corner of the baseline SMC + FOPID (K, Phi bounds: docs/controller.md)."""

    kp: float
    ki: float
    kd: float
    lam: float
    eta: float
    c: float  # sliding-surface slope, 1/s
    k_mps2: float  # switching gain K (Fd = Msj K at full switching), m/s^2
    phi_mps: float  # boundary-layer width Phi of sat(s / Phi), m/s

    SPEC: ClassVar = _FOPID_SPEC + (("c", 1.0, 10.0), ("K", 0.0, 20.0), ("Phi", 1e-3, 1.0))
    CONTROLLER: ClassVar = "smc"


CORNER_CLASS = {"afsmc": AfsmcGains, "smc": SmcGains}

#: Largest total proportional gain kF + Kp of the inner loop, 1/s: phase margin >= 40 deg and
#: gain margin >= 6.9 dB at the 1 kHz sample (scripts/inner_loop_analysis.py, docs/controller.md).
INNER_KP_TOTAL_MAX = 900.0


@dataclass(frozen=True)
class InnerGains(_CornerGains):
    """One corner of the inner force loop (firmware_model.force_loop, IG_* column order).

    Bounds from the loop analysis in docs/controller.md ("Inner force loop"), not the paper's:
    the trim's Kp adds to kF (both 1/s on the pressure error), Ki and Kd are relative to them.
    """

    kf: float  # pressure/force loop bandwidth, 1/s
    ks: float  # spool position loop gain, -
    lead: float  # share of the valve-lag inversion tau xv_ref', -
    kff: float  # initial piston-flow feedforward scale, -
    ga: float  # normalised adaptation rate of kff, 1/s
    kp: float  # FOPID trim, 1/s
    ki: float  # 1/s^(1 + lambda)
    kd: float  # s^(eta - 1)
    lam: float
    eta: float

    SPEC: ClassVar = (
        ("kF", 0.0, INNER_KP_TOTAL_MAX), ("ks", 0.0, 20.0), ("lead", 0.0, 1.0), ("kff", 0.5, 1.5),
        ("ga", 0.0, 50.0), ("Kp", 0.0, 400.0), ("Ki", 0.0, 2000.0), ("Kd", 0.0, 3.0),
        ("lambda", 0.0, 1.0), ("eta", 0.0, 1.0),
    )
    CONTROLLER: ClassVar = "inner"

    def _validate(self, corner: str | None) -> None:
        super()._validate(corner)
        if self.kf + self.kp > INNER_KP_TOTAL_MAX:
            where = f"corner {corner}: " if corner else ""
            raise ConfigError(
                f"{where}inner gains kF + Kp = {self.kf + self.kp:g} must be <= {INNER_KP_TOTAL_MAX:g} 1/s (loop stability)"
            )


#: The inner loop's default gains (docs/controller.md, "Inner force loop"), all corners.
DEFAULT_INNER = {"kF": 600.0, "ks": 15.0, "lead": 1.0, "kff": 1.0, "ga": 3.0,
                 "Kp": 0.0, "Ki": 0.0, "Kd": 0.0, "lambda": 0.5, "eta": 0.5}


@dataclass(frozen=True)
class EquivalentGains(_CornerGains):
    """One corner of the AFSMC's nominal-model equivalent control (afsmc-eq; outer_laws.EQ_*
    column order, outer_laws.equivalent_force). Bounds from the car (docs/controller.md,
    "Equivalent control"): the cancellation of at most the passive spring (17.5-20 kN/m) and
    damper (1.3-1.6 kN s/m) of the corner or as much again added, a groundhook up to the wheel's
    critical damping (~5.3 kN s/m), fades inside the travel to the stops (0.10 m) and the
    relative speeds a road gives (< 3 m/s); a fade may end beyond them (then it never acts).
    The soft end stop (d_end, k_end; docs/controller.md "Peak travel: a soft end stop"): d_end
    inside the travel to the stops' 0.2 m bound as the fades', k_end up to 200 kN/m (Ap Psup =
    3.5 kN at 17 mm past d_end: a stiffer stop only saturates sooner). A file without them (every
    file before the ninth session) has no stop: k_end 0 (d_end then 0.1 m, the stops, and inert)."""

    k_rel: float  # N/m on Zj - Wj (> 0 cancels part of the passive spring)
    c_rel: float  # N s/m on Zj' - Wj' (> 0 cancels part of the passive damper)
    c_gnd: float  # N s/m on Wj' (groundhook)
    d_on: float  # m: full cancellation up to this travel
    d_off: float  # m: none from this travel
    v_on: float  # m/s: full cancellation up to this relative speed
    v_off: float  # m/s: none from this relative speed
    d_end: float = 0.1  # m: the end stop acts beyond this travel
    k_end: float = 0.0  # N/m on |Zj - Wj| - d_end (0: no end stop)

    SPEC: ClassVar = (
        ("k_rel_n_per_m", -20000.0, 20000.0), ("c_rel_ns_per_m", -2000.0, 2000.0), ("c_gnd_ns_per_m", 0.0, 6000.0),
        ("d_on_m", 0.0, 0.2), ("d_off_m", 0.0, 0.2), ("v_on_mps", 0.0, 5.0), ("v_off_mps", 0.0, 5.0),
        ("d_end_m", 0.0, 0.2), ("k_end_n_per_m", 0.0, 200000.0),
    )
    OPTIONAL: ClassVar = {"d_end_m": 0.1, "k_end_n_per_m": 0.0}
    CONTROLLER: ClassVar = "equivalent"

    def _validate(self, corner: str | None) -> None:
        super()._validate(corner)
        where = f"corner {corner}: " if corner else ""
        if not self.d_off > self.d_on:
            raise ConfigError(f"{where}equivalent control d_off_m = {self.d_off:g} must be > d_on_m = {self.d_on:g}")
        if not self.v_off > self.v_on:
            raise ConfigError(f"{where}equivalent control v_off_mps = {self.v_off:g} must be > v_on_mps = {self.v_on:g}")


def default_inner_gains() -> tuple:
    return tuple(InnerGains.from_dict(DEFAULT_INNER, n) for n in CORNER_NAMES)


def gain_bounds(controller: str) -> np.ndarray:
    """(8, 2) bounds of the gain columns of `controller` (for the tuner)."""
    return _corner_class(controller).bounds()


def _corner_class(controller: Any) -> type[_CornerGains]:
    if controller not in CORNER_CLASS:
        raise ConfigError(f"controller '{controller}' must be one of {', '.join(CONTROLLER_KINDS)}")
    return CORNER_CLASS[controller]


def _parse_block(data: dict, key: str, cls) -> tuple | None:
    """A gain file's optional per-corner block `key` (an object keyed by corner), or None."""
    block = data.get(key)
    if block is None:
        return None
    if not isinstance(block, dict) or set(block) != set(CORNER_NAMES):
        raise ConfigError(f"'{key}' must be an object keyed {', '.join(CORNER_NAMES)}")
    return tuple(cls.from_dict(block[n], n) for n in CORNER_NAMES)


def _corner_block(block, cls, what: str, key: str) -> tuple:
    """An optional per-corner block of a gain set (4 records of `cls`), validated."""
    out = tuple(block)
    if len(out) != 4:
        raise ConfigError(f"{what} need 4 corners ({', '.join(CORNER_NAMES)}), got {len(out)}")
    for name, g in zip(CORNER_NAMES, out):
        if not isinstance(g, cls):
            raise ConfigError(f"corner {name}: expected {cls.__name__} in '{key}', got {type(g).__name__}")
        g._validate(name)
    return out


@dataclass(frozen=True)
class GainSet:
    """Gains of the four corners (order FL, FR, RR, RL) of one controller kind."""

    controller: str
    corners: tuple
    provenance: dict = field(default_factory=dict, compare=False, hash=False)
    #: None: the legacy FOPID force loop; else 4 InnerGains (the inner force loop, schema 2).
    inner: tuple | None = None
    #: None: the paper's law; else 4 EquivalentGains (afsmc-eq's equivalent control, schema 2,
    #: AFSMC sets with an inner block only).
    equivalent: tuple | None = None

    def __post_init__(self) -> None:
        cls = _corner_class(self.controller)
        corners = tuple(self.corners)
        if len(corners) != 4:
            raise ConfigError(f"a gain set needs 4 corners ({', '.join(CORNER_NAMES)}), got {len(corners)}")
        for name, g in zip(CORNER_NAMES, corners):
            if not isinstance(g, cls):
                raise ConfigError(
                    f"corner {name}: expected {cls.__name__} for controller '{self.controller}', got {type(g).__name__}"
                )
            g._validate(name)
        if not isinstance(self.provenance, dict):
            raise ConfigError(f"provenance must be an object, got {type(self.provenance).__name__}")
        object.__setattr__(self, "corners", corners)
        object.__setattr__(self, "provenance", dict(self.provenance))
        if self.inner is not None:
            object.__setattr__(self, "inner", _corner_block(self.inner, InnerGains, "inner gains", "inner"))
        if self.equivalent is not None:
            if self.inner is None or self.controller != "afsmc":
                raise ConfigError("an 'equivalent' block needs an AFSMC gain set with an 'inner' block "
                                  "(the equivalent control runs through the inner force loop)")
            object.__setattr__(self, "equivalent", _corner_block(self.equivalent, EquivalentGains, "equivalent control",
                                                                 "equivalent"))

    def equivalent_array(self) -> np.ndarray | None:
        """(4 * N_EQ_CORNER,) equivalent-control vector in outer_laws.EQ_* order, or None."""
        if self.equivalent is None:
            return None
        return np.array([v for g in self.equivalent for v in g.to_tuple()], dtype=np.float64)

    def with_equivalent(self, equivalent) -> "GainSet":
        """This set with an equivalent-control block (4 EquivalentGains, or a dict for all corners)."""
        if isinstance(equivalent, dict):
            equivalent = tuple(EquivalentGains.from_dict(equivalent, n) for n in CORNER_NAMES)
        return GainSet(self.controller, self.corners, dict(self.provenance), self.inner, tuple(equivalent))

    def inner_array(self) -> np.ndarray | None:
        """(4, N_INNER_GAINS) inner-loop gains in IG_* column order, or None (legacy loop)."""
        if self.inner is None:
            return None
        return np.array([g.to_tuple() for g in self.inner], dtype=np.float64)

    def with_inner(self, inner=None) -> "GainSet":
        """This set with inner-loop gains (None: the defaults; a dict: the same on all corners)."""
        if inner is None:
            inner = default_inner_gains()
        elif isinstance(inner, dict):
            inner = tuple(InnerGains.from_dict(inner, n) for n in CORNER_NAMES)
        return GainSet(self.controller, self.corners, dict(self.provenance), tuple(inner), self.equivalent)

    def to_array(self) -> np.ndarray:
        """(4, 8) float64 in kernel column order (G_* indices)."""
        return np.array([g.to_tuple() for g in self.corners], dtype=np.float64)

    @classmethod
    def from_array(cls, controller: str, array, provenance: dict | None = None) -> "GainSet":
        """From a (4, 8) array (or 32 values, corner-major), validated."""
        kind = _corner_class(controller)
        a = np.asarray(array, dtype=np.float64)
        if a.size != 4 * N_GAINS:
            raise ConfigError(f"gain array must have 4 x {N_GAINS} values, got shape {a.shape}")
        a = a.reshape(4, N_GAINS)
        corners = []
        for name, row in zip(CORNER_NAMES, a):
            corners.append(kind.from_dict(dict(zip(kind.keys(), (float(v) for v in row))), name))
        return cls(controller, tuple(corners), dict(provenance or {}))

    @classmethod
    def uniform(cls, controller: str, gains: dict, provenance: dict | None = None) -> "GainSet":
        """The same gains (a dict keyed like the JSON file) on all four corners."""
        kind = _corner_class(controller)
        corners = tuple(kind.from_dict(gains, name) for name in CORNER_NAMES)
        return cls(controller, corners, dict(provenance or {}))

    def to_dict(self) -> dict:
        d = {
            "schema": SCHEMA if self.inner is None else SCHEMA_INNER,
            "controller": self.controller,
            "corners": {name: g.to_dict() for name, g in zip(CORNER_NAMES, self.corners)},
        }
        if self.inner is not None:
            d["inner"] = {name: g.to_dict() for name, g in zip(CORNER_NAMES, self.inner)}
        if self.equivalent is not None:
            d["equivalent"] = {name: g.to_dict() for name, g in zip(CORNER_NAMES, self.equivalent)}
        d["provenance"] = dict(self.provenance)
        return d

    @classmethod
    def from_dict(cls, data: Any) -> "GainSet":
        if not isinstance(data, dict):
            raise ConfigError(f"a gain file must hold a JSON object, got {type(data).__name__}")
        schema = data.get("schema")
        allowed = ("schema", "controller", "corners", "provenance") + (("inner", "equivalent") if schema == SCHEMA_INNER else ())
        for k in data:
            if k not in allowed:
                raise ConfigError(f"unknown top-level key '{k}' (allowed: {', '.join(allowed)})")
        if schema not in SCHEMAS:
            raise ConfigError(f"schema is {schema!r}, expected '{SCHEMA}' or '{SCHEMA_INNER}'")
        controller = data.get("controller")
        kind = _corner_class(controller)
        corners = data.get("corners")
        if not isinstance(corners, dict):
            raise ConfigError(f"'corners' must be an object keyed {', '.join(CORNER_NAMES)}")
        for name in corners:
            if name not in CORNER_NAMES:
                raise ConfigError(f"unknown corner '{name}' (allowed: {', '.join(CORNER_NAMES)})")
        for name in CORNER_NAMES:
            if name not in corners:
                raise ConfigError(f"corner '{name}' is missing (needs {', '.join(CORNER_NAMES)})")
        provenance = data.get("provenance", {})
        if not isinstance(provenance, dict):
            raise ConfigError(f"'provenance' must be an object, got {type(provenance).__name__}")
        inner, eq = _parse_block(data, "inner", InnerGains), _parse_block(data, "equivalent", EquivalentGains)
        return cls(controller, tuple(kind.from_dict(corners[n], n) for n in CORNER_NAMES), provenance, inner, eq)


def load_gains(path: str | Path) -> GainSet:
    """Read and validate a gain file; every problem is a one-line ConfigError naming the file."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"gain file '{path}' does not exist") from None
    except OSError as exc:
        raise ConfigError(f"gain file '{path}' cannot be read: {exc.strerror}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"gain file '{path}' is not valid JSON: {exc.msg} at line {exc.lineno}") from None
    try:
        return GainSet.from_dict(data)
    except ConfigError as exc:
        raise ConfigError(f"gain file '{path}': {exc}") from None


def save_gains(gains: GainSet, path: str | Path) -> Path:
    """Write `gains` as a schema-versioned JSON file (floats round-trip exactly)."""
    if not isinstance(gains, GainSet):
        raise ConfigError(f"save_gains needs a GainSet, got {type(gains).__name__}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(gains.to_dict(), indent=2, allow_nan=False) + "\n")
    return path


def default_gains(controller: str) -> GainSet:
    """The project's default gains for `controller` (the shipped files in `gains/`)."""
    _corner_class(controller)
    return load_gains(GAINS_DIR / DEFAULT_FILES[controller])


def paper_table_iv() -> GainSet:
    """The paper's Table IV (C1..C4 -> FL, FR, RR, RL)."""
    return load_gains(GAINS_DIR / "paper_table_iv.json")
