"""Body torques Tx (roll) and Ty (pitch) from braking and cornering (MODEL.md section 1).

The paper's torque figures (5, 6) are lost, so the shapes are parameters with documented
defaults (docs/inputs_and_metrics.md). Sign convention, from the model's `Z = T q`:

- pitch `phi > 0` raises the front (Z1, Z2 get `+a phi`), and `Ty > 0` drives `phi'' > 0`.
  Braking at deceleration `g_x * g` loads the front tyres: `Ty = -Ms g_x g h_cg` (nose down).
- roll `alpha > 0` raises the right side (Z2, Z3 get `+d/2 alpha`), and `Tx > 0` drives
  `alpha'' > 0`. A left turn (lateral acceleration `g_y * g` to the left, ISO 8855 `a_y > 0`)
  throws the body outward, right side down: `Tx = -Ms g_y g h_cg`. Negative `g_y` is a right turn.

The torque through the CG height is the tyre-force moment about the sprung mass's CG for a body
that rotates about its CG (no roll/pitch centres, no anti-dive geometry).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .params import GRAVITY_MPS2, ConfigError, VehicleParams  # noqa: F401  (GRAVITY_MPS2 re-exported)
#: CG height above the ground the torques act through, m (VehicleParams has no such field).
CG_HEIGHT_M = 0.55
#: Default event timing, s: the event starts at START, ramps linearly over RAMP, holds for HOLD,
#: ramps back over RAMP.
START_S = 1.0
RAMP_S = 0.2
HOLD_S = 1.0
BRAKING_G = 0.5
CORNERING_G = 0.4

MAX_G = 1.5
MAX_TORQUE_NM = 5.0e4
MAX_TIME_S = 1.0e4

KINDS = ("braking", "cornering", "trapezoid", "step")
SPEC_FORMS = (
    "none, braking[:G[:START[:RAMP[:HOLD]]]], cornering[:G[:START[:RAMP[:HOLD]]]], "
    "trapezoid:TX_NM:TY_NM[:START[:RAMP[:HOLD]]], step:TX_NM:TY_NM[:START], or several joined by '+'"
)
_FIELDS = {
    "braking": ((), ("g", "start", "ramp", "hold")),
    "cornering": ((), ("g", "start", "ramp", "hold")),
    "trapezoid": (("tx_nm", "ty_nm"), ("start", "ramp", "hold")),
    "step": (("tx_nm", "ty_nm"), ("start",)),
}


@dataclass(frozen=True)
class TorqueEvent:
    """One torque event. braking/cornering carry `level_g` (torques follow from the vehicle);
    trapezoid/step carry the torques directly. `step` ignores ramp and hold (it stays on)."""

    kind: str
    level_g: float = 0.0
    tx_nm: float = 0.0
    ty_nm: float = 0.0
    start_s: float = START_S
    ramp_s: float = RAMP_S
    hold_s: float = HOLD_S

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ConfigError(f"torque kind '{self.kind}' is unknown (allowed: {SPEC_FORMS})")
        for name in ("level_g", "tx_nm", "ty_nm", "start_s", "ramp_s", "hold_s"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ConfigError(f"torque {self.kind}: {name} = {value!r} must be a finite number")
            object.__setattr__(self, name, float(value))
        k = self.kind
        if k == "braking" and not (0.0 < self.level_g <= MAX_G):
            raise ConfigError(f"torque braking: deceleration {self.level_g!r} g is out of range (allowed 0 < g <= {MAX_G})")
        if k == "cornering" and not (self.level_g != 0.0 and abs(self.level_g) <= MAX_G):
            raise ConfigError(
                f"torque cornering: lateral acceleration {self.level_g!r} g is out of range "
                f"(allowed 0 < |g| <= {MAX_G}; > 0 is a left turn)"
            )
        for name in ("tx_nm", "ty_nm"):
            if abs(getattr(self, name)) > MAX_TORQUE_NM:
                raise ConfigError(
                    f"torque {k}: {name} = {getattr(self, name)!r} N m is out of range (allowed |T| <= {MAX_TORQUE_NM:g} N m)"
                )
        for name in ("start_s", "ramp_s", "hold_s"):
            value = getattr(self, name)
            if not (0.0 <= value <= MAX_TIME_S):
                raise ConfigError(f"torque {k}: {name} = {value!r} s is out of range (allowed 0 <= value <= {MAX_TIME_S:g} s)")

    def bound_nm(self, vehicle: VehicleParams, cg_height_m: float) -> float:
        """The largest |Tx| or |Ty| an event of this kind may have, N m (what __post_init__ allows)."""
        if self.kind in ("braking", "cornering"):
            return vehicle.sprung_mass_kg * MAX_G * GRAVITY_MPS2 * cg_height_m
        return MAX_TORQUE_NM

    def torques_nm(self, vehicle: VehicleParams, cg_height_m: float) -> tuple[float, float]:
        """Peak (Tx, Ty) of this event, N m."""
        moment = vehicle.sprung_mass_kg * self.level_g * GRAVITY_MPS2 * cg_height_m
        if self.kind == "braking":
            return 0.0, -moment
        if self.kind == "cornering":
            return -moment, 0.0
        return self.tx_nm, self.ty_nm

    def shape(self, t_s: np.ndarray) -> np.ndarray:
        """Unit-peak time course: 0 before start, linear ramps, plateau (a step stays at 1)."""
        t0 = self.start_s
        if self.kind == "step":
            return (t_s >= t0).astype(np.float64)
        t1 = t0 + self.ramp_s + self.hold_s
        if self.ramp_s > 0.0:
            up = np.clip((t_s - t0) / self.ramp_s, 0.0, 1.0)
            down = np.clip((t_s - t1) / self.ramp_s, 0.0, 1.0)
        else:
            up = (t_s >= t0).astype(np.float64)
            down = (t_s >= t1).astype(np.float64)
        return up - down

    def __str__(self) -> str:
        timing = f"{self.start_s:g}:{self.ramp_s:g}:{self.hold_s:g}"
        if self.kind in ("braking", "cornering"):
            return f"{self.kind}:{self.level_g:g}:{timing}"
        if self.kind == "step":
            return f"step:{self.tx_nm:g}:{self.ty_nm:g}:{self.start_s:g}"
        return f"trapezoid:{self.tx_nm:g}:{self.ty_nm:g}:{timing}"


@dataclass(frozen=True)
class TorqueSpec:
    """A sum of torque events (empty: no torque)."""

    events: tuple[TorqueEvent, ...] = ()

    def __post_init__(self) -> None:
        if not all(isinstance(e, TorqueEvent) for e in self.events):
            raise ConfigError("TorqueSpec.events must be TorqueEvent objects")

    def __str__(self) -> str:
        return "+".join(str(e) for e in self.events) or "none"


def _number(spec: str, field: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(f"torque spec '{spec}': {field} '{text}' is not a number") from None
    if not math.isfinite(value):
        raise ConfigError(f"torque spec '{spec}': {field} '{text}' must be finite")
    return value


def _form(kind: str) -> str:
    required, optional = _FIELDS[kind]
    text = kind + "".join(":" + r.upper() for r in required)
    return text + "".join("[:" + o.upper() for o in optional) + "]" * len(optional)


def _parse_event(spec: str, text: str) -> TorqueEvent:
    parts = [p.strip() for p in text.split(":")]
    kind = parts[0].lower()
    args = parts[1:]
    if kind not in _FIELDS:
        raise ConfigError(f"torque spec '{spec}': unknown kind '{parts[0]}' (allowed: {SPEC_FORMS})")
    required, optional = _FIELDS[kind]
    if any(a == "" for a in args):
        raise ConfigError(f"torque spec '{spec}': empty field (form: {_form(kind)})")
    if not (len(required) <= len(args) <= len(required) + len(optional)):
        raise ConfigError(f"torque spec '{spec}': {kind} takes {_form(kind)}, got {len(args)} field(s)")
    names = required + optional
    v = {names[i]: _number(spec, names[i], a) for i, a in enumerate(args)}
    timing = {
        "start_s": v.get("start", START_S),
        "ramp_s": v.get("ramp", RAMP_S),
        "hold_s": v.get("hold", HOLD_S),
    }
    if kind == "braking":
        return TorqueEvent("braking", level_g=v.get("g", BRAKING_G), **timing)
    if kind == "cornering":
        return TorqueEvent("cornering", level_g=v.get("g", CORNERING_G), **timing)
    return TorqueEvent(kind, tx_nm=v["tx_nm"], ty_nm=v["ty_nm"], **timing)


def parse_torque(spec: str | TorqueSpec | TorqueEvent | None) -> TorqueSpec:
    """Parse a torque spec (forms in `SPEC_FORMS`); None, '' and 'none' mean no torque."""
    if isinstance(spec, TorqueSpec):
        return spec
    if isinstance(spec, TorqueEvent):
        return TorqueSpec((spec,))
    if spec is None:
        return TorqueSpec()
    if not isinstance(spec, str):
        raise ConfigError(f"torque spec must be a string like 'braking', got {type(spec).__name__}")
    text = spec.strip()
    if text.lower() in ("", "none"):
        return TorqueSpec()
    pieces = [p.strip() for p in text.split("+")]
    if any(p == "" for p in pieces):
        raise ConfigError(f"torque spec '{spec}': empty term around '+' (allowed: {SPEC_FORMS})")
    return TorqueSpec(tuple(_parse_event(spec, p) for p in pieces))


def torque_table(
    spec: str | TorqueSpec | TorqueEvent | None,
    t_s: np.ndarray,
    *,
    vehicle: VehicleParams,
    cg_height_m: float = CG_HEIGHT_M,
) -> np.ndarray:
    """(K, 2) float64 table of (Tx roll, Ty pitch), N m, at times t_s."""
    parsed = parse_torque(spec)
    t = np.asarray(t_s, dtype=np.float64)
    if t.ndim != 1 or t.size == 0 or not np.all(np.isfinite(t)):
        raise ConfigError("torque time grid t_s must be a non-empty 1-D array of finite times")
    if isinstance(cg_height_m, bool) or not (isinstance(cg_height_m, (int, float)) and 0.0 < cg_height_m <= 3.0):
        raise ConfigError(f"CG height {cg_height_m!r} m is out of range (allowed 0 < h_cg <= 3 m)")
    out = np.zeros((t.size, 2))
    for event in parsed.events:
        tx, ty = event.torques_nm(vehicle, float(cg_height_m))
        s = event.shape(t)
        out[:, 0] += tx * s
        out[:, 1] += ty * s
    check_summed_bound(parsed, out, t, vehicle, float(cg_height_m))
    return out


def check_summed_bound(spec: TorqueSpec, table: np.ndarray, t_s: np.ndarray, vehicle: VehicleParams,
                       cg_height_m: float) -> None:
    """Refuse a sum of events whose torque exceeds what one of its events may be.

    Each event is bounded (|g| <= MAX_G: the tyre-grip limit MAX_G Ms g h_cg for braking and
    cornering; |T| <= MAX_TORQUE_NM for trapezoid and step); a sum of events is bounded the same
    way, by the largest bound among its events, at every instant of the table (events that do not
    overlap in time may each reach it). Refused, not clipped: a clipped sum would not be the input
    the user wrote (issue 14: 200 stacked braking events gave 6.7 m of suspension travel).
    """
    if len(spec.events) < 2:
        return
    bound = max(e.bound_nm(vehicle, cg_height_m) for e in spec.events)
    for col, axis in ((0, "roll torque Tx"), (1, "pitch torque Ty")):
        peak_i = int(np.argmax(np.abs(table[:, col])))
        peak = float(abs(table[peak_i, col]))
        if peak > bound * (1.0 + 1e-12):  # three 0.5 g events make 1.5 g up to rounding
            text = str(spec)
            if len(text) > 80:
                text = f"{text[:60]}... ({len(spec.events)} events)"
            raise ConfigError(
                f"torque spec '{text}': the events sum to a {axis} of {peak / 1e3:.4g} kN m at t = "
                f"{float(t_s[peak_i]):.4g} s, above the largest one event may have (allowed |sum| <= "
                f"{bound / 1e3:.4g} kN m at every instant)"
            )
