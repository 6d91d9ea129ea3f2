"""Campaign spec (TOML): what to vary, how to sample it, which controllers to run.

Every run's inputs are a pure function of (campaign seed, sample index) and the spec, so results
do not depend on the worker count, the chunk order or on resuming: `sample_inputs(spec, i)`.

Format (docs/campaigns.md has the full reference; `campaigns/robustness.toml` is an example):

    [campaign]
    name = "robustness"
    seed = 2026
    samples = 1024            # number of samples (each runs every controller)
    sampler = "sobol"         # sobol | lhs | mc
    duration_s = 5.0
    chunk_samples = 8         # samples per Dask task
    controllers = ["passive", "afsmc", "afsmc-fixed"]

    [gains]                   # optional gain files per controller (default: gains/ defaults)
    afsmc = "gains/tuned_afsmc.json"

    [vehicle]                 # any plant.params.VehicleParams field: number or distribution
    sprung_mass_kg = { uniform = [1300.0, 1750.0] }
    spring_front_n_per_m = { scale = [0.85, 1.15] }     # factor on the nominal value
    tyre_stiffness_n_per_m = { normal = [175500.0, 8000.0] }   # truncated at +-3 sigma

    [road]
    kind = { choice = ["random", "iso8608"] }   # random | iso8608 | bump | pothole | sine | zero
    amplitude_m = { uniform = [0.01, 0.07] }    # random/sine amplitude, bump height, pothole depth
    iso_class = { choice = ["B", "C", "D"] }
    length_m = 2.0                              # bump / pothole length
    frequency_hz = 1.5                          # sine
    speed_mps = { uniform = [10.0, 30.0] }

    [torque]
    kind = { choice = ["none", "braking", "cornering"] }
    level_g = { uniform = [0.2, 0.6] }

    [sensors]                 # white noise per channel (SI units), a one-sample delay
    noise_std = { Z = 5e-4, Zd = { uniform = [0.0, 0.02] }, F = 20.0 }   # Z Zd W Wd F PL xv
    delay_samples = { choice = [0, 1] }

    [can]
    quantization = true       # needed by faults (the frames quantise)
    faults = ["drop:0.01@plant", { fault = "corrupt@ecu", p = { uniform = [0.0, 0.02] } }]

Distributions map one uniform coordinate u in [0, 1) of the sampler by their inverse CDF, so
Sobol / LHS / MC all drive every kind. The road's random phases, the sensor noise and the CAN
fault draws come from seeds derived from (campaign seed, sample index) and are not sampler
dimensions; every controller of a sample sees the same road, noise and faults.
"""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
import warnings
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from afsmc_common import ConfigError
from plant.params import VehicleParams
from plant.roads import ISO_CLASSES, MAX_AMPLITUDE_M, MAX_HEIGHT_M, MAX_LENGTH_M, MIN_LENGTH_M, MAX_SINE_HZ
from plant.torques import MAX_G

from .controllers import batch_kinds, controller_kinds, gain_family

SAMPLERS = ("sobol", "lhs", "mc")
DIST_KINDS = ("uniform", "scale", "normal", "choice")
ROAD_KINDS = ("random", "iso8608", "bump", "pothole", "sine", "zero")
TORQUE_KINDS = ("none", "braking", "cornering")
MAX_SAMPLES = 10_000_000
MAX_DURATION_S = 600.0
MAX_SPEED_MPS = 100.0
MAX_CHUNK = 10_000
#: Truncation of normal distributions, in standard deviations (keeps masses and springs > 0).
NORMAL_TRUNC_SIGMA = 3.0

_SECTIONS = ("campaign", "gains", "vehicle", "road", "torque", "sensors", "can", "constraints")
_CAMPAIGN_KEYS = ("name", "seed", "samples", "sampler", "duration_s", "chunk_samples", "controllers")
_ROAD_KEYS = ("kind", "amplitude_m", "iso_class", "length_m", "frequency_hz", "speed_mps")
_TORQUE_KEYS = ("kind", "level_g")
_SENSOR_KEYS = ("noise_std", "delay_samples")
#: Sensor noise channels (closedloop.step.sensor_model): the corner sensors, then PL and xv.
NOISE_CHANNELS = ("Z", "Zd", "W", "Wd", "F", "PL", "xv")
#: Largest noise standard deviation accepted per channel (SI units: m, m/s, m, m/s, N, Pa, m):
#: far beyond any real sensor, small enough to catch a unit slip (mm for m).
MAX_NOISE = {"Z": 0.1, "Zd": 10.0, "W": 0.1, "Wd": 10.0, "F": 1e5, "PL": 1e7, "xv": 1e-2}
#: Fault kinds whose probability may be a distribution ({ fault = "KIND@SIDE", p = ... }).
P_FAULTS = ("drop", "duplicate", "reorder", "corrupt", "counter-jump")
_CAN_KEYS = ("quantization", "faults")
_CONSTRAINT_KEYS = ("travel_limit_m", "tyre_load_limit", "saturation_limit", "pressure_limit")


@dataclass(frozen=True)
class Dist:
    """One input: a constant or a distribution over [lo, hi] / (mean, std) / a list of choices."""

    name: str  # "vehicle.sprung_mass_kg", "road.amplitude_m", ...
    kind: str  # const | uniform | scale | normal | choice
    args: tuple = ()
    nominal: float = 0.0  # for `scale`: the value the factors multiply

    @property
    def sampled(self) -> bool:
        return self.kind != "const"

    def value(self, u: float):
        """The input at uniform coordinate u in [0, 1)."""
        k, a = self.kind, self.args
        if k == "const":
            return a[0]
        if k == "choice":
            return a[min(int(u * len(a)), len(a) - 1)]
        if k == "uniform":
            return a[0] + u * (a[1] - a[0])
        if k == "scale":
            return self.nominal * (a[0] + u * (a[1] - a[0]))
        lo = stats.norm.cdf(-NORMAL_TRUNC_SIGMA)
        return a[0] + a[1] * float(stats.norm.ppf(lo + u * (1.0 - 2.0 * lo)))

    def bounds(self) -> tuple[float, float]:
        """Smallest and largest value the input can take (numbers only)."""
        k, a = self.kind, self.args
        if k == "const":
            return a[0], a[0]
        if k == "choice":
            return min(a), max(a)
        if k == "uniform":
            return a[0], a[1]
        if k == "scale":
            return self.nominal * a[0], self.nominal * a[1]
        return a[0] - NORMAL_TRUNC_SIGMA * a[1], a[0] + NORMAL_TRUNC_SIGMA * a[1]


@dataclass(frozen=True)
class CampaignSpec:
    name: str
    seed: int
    samples: int
    sampler: str
    duration_s: float
    chunk_samples: int
    controllers: tuple[str, ...]  # passive first (the baseline every ratio divides by)
    gains: dict  # controller -> (4, 8) float array (JSON-able lists after to_dict)
    inputs: tuple[Dist, ...]  # every input, constants included, in a fixed order
    can_quantization: bool = False
    constraints: dict = field(default_factory=dict)
    source: str = ""  # the TOML text the spec was read from
    #: CAN frame faults: per entry a template "KIND:{p}@SIDE" (or a fixed fault text) whose
    #: probability is input `can.fault<i>.p`; empty: no faults (runs skip the frame path)
    fault_templates: tuple[str, ...] = ()

    @property
    def sampled(self) -> tuple[Dist, ...]:
        return tuple(d for d in self.inputs if d.sampled)

    @property
    def noisy_sensors(self) -> bool:
        """Whether any run can see sensor noise or delay (else the exact-sensor batch path)."""
        return any(d.name.startswith("sensors.") and d.bounds()[1] > 0.0 for d in self.inputs)

    @property
    def frame_faults(self) -> bool:
        return bool(self.fault_templates)

    def input(self, name: str) -> Dist:
        for d in self.inputs:
            if d.name == name:
                return d
        raise KeyError(name)

    def digest(self) -> str:
        """Identifies the campaign's results: everything that changes a row (not `samples`,
        so a campaign can be extended; not chunking either, which is checked separately)."""
        payload = {
            "seed": self.seed,
            "sampler": self.sampler,
            "samples": self.samples if self.sampler == "lhs" else None,  # an LHS design depends on n
            "duration_s": self.duration_s,
            "controllers": self.controllers,
            "gains": {k: gains_payload(v) for k, v in sorted(self.gains.items())},
            "inputs": [(d.name, d.kind, list(d.args), d.nominal) for d in self.inputs],
            "can_quantization": self.can_quantization,
            "faults": list(self.fault_templates),
        }
        return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()[:16]


def gains_payload(g) -> list:
    """A controller's gains as plain lists (digest, JSON): a GainSet's (4, 8) rows plus its inner
    force-loop block when it has one, or a law parameter vector (skyhook, LQR)."""
    if hasattr(g, "to_array"):
        out = [np.asarray(g.to_array()).tolist()]
        if getattr(g, "inner", None) is not None:
            out.append(np.asarray(g.inner_array()).tolist())
        return out
    return np.asarray(g).tolist()


def _err(where: str, msg: str) -> ConfigError:
    return ConfigError(f"campaign spec {where}: {msg}")


def _number(where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise _err(where, f"must be a finite number, got {value!r}")
    return float(value)


def _check_range(where: str, value: float, lo: float, hi: float, *, low_open: bool = False) -> None:
    if not ((lo < value) if low_open else (lo <= value)) or value > hi:
        op = "<" if low_open else "<="
        raise _err(where, f"{value!r} is out of range (allowed {lo:g} {op} value <= {hi:g})")


def _parse_dist(where: str, raw: Any, lo: float, hi: float, *, low_open: bool, nominal: float = 0.0,
                choices: tuple | None = None) -> Dist:
    """A constant or {uniform|scale|normal|choice = [...]}; every value it can take must lie in
    [lo, hi] (or be one of `choices` for categorical inputs)."""
    if isinstance(raw, dict):
        if len(raw) != 1 or next(iter(raw)) not in DIST_KINDS:
            raise _err(where, f"a distribution is one of {{{' | '.join(k + ' = [...]' for k in DIST_KINDS)}}}, got {raw!r}")
        kind, args = next(iter(raw.items()))
        if not isinstance(args, list) or not args:
            raise _err(where, f"{kind} takes a non-empty list, got {args!r}")
        if kind == "choice":
            vals = tuple(_const(where, a, lo, hi, low_open, choices) for a in args)
            return Dist(where, "choice", vals)
        if choices is not None:
            raise _err(where, f"is categorical: use a constant or {{choice = [...]}} of {', '.join(map(str, choices))}")
        if len(args) != 2:
            raise _err(where, f"{kind} takes 2 numbers, got {len(args)}")
        a0, a1 = (_number(where, a) for a in args)
        if kind in ("uniform", "scale") and not a0 < a1:
            raise _err(where, f"{kind} = [{a0:g}, {a1:g}] needs low < high")
        if kind == "normal" and not a1 > 0.0:
            raise _err(where, f"normal = [mean, std] needs std > 0, got {a1:g}")
        if kind == "scale" and not a0 > 0.0:
            raise _err(where, f"scale factors must be > 0, got {a0:g}")
        d = Dist(where, kind, (a0, a1), nominal)
        b_lo, b_hi = d.bounds()
        for v in (b_lo, b_hi):
            try:
                _check_range(where, v, lo, hi, low_open=low_open)
            except ConfigError:
                op = "<" if low_open else "<="
                tail = f" (normal is truncated at +-{NORMAL_TRUNC_SIGMA:g} sigma)" if kind == "normal" else ""
                raise _err(where, f"{kind} reaches {v:g}, outside the allowed {lo:g} {op} value <= {hi:g}{tail}") from None
        return d
    return Dist(where, "const", (_const(where, raw, lo, hi, low_open, choices),))


def _const(where, raw, lo, hi, low_open, choices):
    if choices is not None:
        if raw not in choices:
            raise _err(where, f"{raw!r} is not one of {', '.join(map(str, choices))}")
        return raw
    v = _number(where, raw)
    _check_range(where, v, lo, hi, low_open=low_open)
    return v


def _table(data: dict, section: str, allowed: tuple) -> dict:
    t = data.get(section, {})
    if not isinstance(t, dict):
        raise _err(f"[{section}]", "must be a table")
    for k in t:
        if k not in allowed:
            raise _err(f"[{section}]", f"unknown key '{k}' (allowed: {', '.join(allowed)})")
    return t


def parse_spec(text: str, *, base_dir: Path | None = None, load_gains: bool = True) -> CampaignSpec:
    """Parse and validate a campaign spec; every mistake is a one-line ConfigError.
    With load_gains=False the gain files are not read (a report needs no gains)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"campaign spec is not valid TOML: {exc}") from None
    for k in data:
        if k not in _SECTIONS:
            raise _err("", f"unknown section [{k}] (allowed: {', '.join(_SECTIONS)})")
    base_dir = base_dir or Path.cwd()
    c = _table(data, "campaign", _CAMPAIGN_KEYS)
    name = c.get("name", "campaign")
    if not isinstance(name, str) or not name:
        raise _err("campaign.name", f"must be a non-empty string, got {name!r}")
    seed = c.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
        raise _err("campaign.seed", f"{seed!r} must be an integer in [0, 2^63)")
    samples = c.get("samples", 64)
    if isinstance(samples, bool) or not isinstance(samples, int) or not 1 <= samples <= MAX_SAMPLES:
        raise _err("campaign.samples", f"{samples!r} must be an integer in [1, {MAX_SAMPLES}]")
    sampler = c.get("sampler", "sobol")
    if sampler not in SAMPLERS:
        raise _err("campaign.sampler", f"'{sampler}' is not one of {', '.join(SAMPLERS)}")
    duration = _number("campaign.duration_s", c.get("duration_s", 5.0))
    _check_range("campaign.duration_s", duration, 0.0, MAX_DURATION_S, low_open=True)
    chunk = c.get("chunk_samples", 8)
    if isinstance(chunk, bool) or not isinstance(chunk, int) or not 1 <= chunk <= MAX_CHUNK:
        raise _err("campaign.chunk_samples", f"{chunk!r} must be an integer in [1, {MAX_CHUNK}]")
    controllers = _parse_controllers(c.get("controllers", ["passive", "afsmc"]))
    gain_table = _table(data, "gains", controller_kinds())
    gains = _parse_gains(gain_table, controllers, base_dir) if load_gains else {}

    inputs: list[Dist] = []
    veh = data.get("vehicle", {})
    if not isinstance(veh, dict):
        raise _err("[vehicle]", "must be a table")
    nominal = VehicleParams()
    names = [f.name for f in fields(VehicleParams)]
    for key, raw in veh.items():
        if key not in names:
            raise _err("[vehicle]", f"unknown vehicle parameter '{key}' (allowed: {', '.join(names)})")
    for key in names:  # every vehicle field is an input column, in the dataclass's order
        lo_open = VehicleParams.allowed_range(key) == "> 0"
        raw = veh.get(key, getattr(nominal, key))
        inputs.append(_parse_dist(f"vehicle.{key}", raw, 0.0, math.inf, low_open=lo_open, nominal=getattr(nominal, key)))

    r = _table(data, "road", _ROAD_KEYS)
    inputs.append(_parse_dist("road.kind", r.get("kind", "random"), 0, 0, low_open=False, choices=ROAD_KINDS))
    inputs.append(_parse_dist("road.amplitude_m", r.get("amplitude_m", 0.05), 0.0, min(MAX_AMPLITUDE_M, MAX_HEIGHT_M), low_open=True))
    inputs.append(_parse_dist("road.iso_class", r.get("iso_class", "C"), 0, 0, low_open=False, choices=tuple(ISO_CLASSES)))
    inputs.append(_parse_dist("road.length_m", r.get("length_m", 2.0), MIN_LENGTH_M, MAX_LENGTH_M, low_open=False))
    inputs.append(_parse_dist("road.frequency_hz", r.get("frequency_hz", 1.5), 0.0, MAX_SINE_HZ, low_open=True))
    inputs.append(_parse_dist("road.speed_mps", r.get("speed_mps", 20.0), 0.0, MAX_SPEED_MPS, low_open=True))

    t = _table(data, "torque", _TORQUE_KEYS)
    inputs.append(_parse_dist("torque.kind", t.get("kind", "none"), 0, 0, low_open=False, choices=TORQUE_KINDS))
    inputs.append(_parse_dist("torque.level_g", t.get("level_g", 0.5), 0.0, MAX_G, low_open=True))

    s = _table(data, "sensors", _SENSOR_KEYS)
    noise = s.get("noise_std", 0)
    if isinstance(noise, (int, float)) and not isinstance(noise, bool) and noise == 0:
        noise = {}
    if not isinstance(noise, dict):
        raise _err("sensors.noise_std", f"must be 0 or a table of channels ({', '.join(NOISE_CHANNELS)}) "
                                        f"to a standard deviation in SI units, got {noise!r}")
    for key in noise:
        if key not in NOISE_CHANNELS:
            raise _err("sensors.noise_std", f"unknown channel '{key}' (allowed: {', '.join(NOISE_CHANNELS)})")
    for key in NOISE_CHANNELS:  # every channel is an input column (0: exact)
        inputs.append(_parse_dist(f"sensors.noise_{key}", noise.get(key, 0.0), 0.0, MAX_NOISE[key], low_open=False))
    inputs.append(_parse_dist("sensors.delay_samples", s.get("delay_samples", 0), 0.0, 1.0, low_open=False))
    d = inputs[-1]
    if any(v not in (0.0, 1.0) for v in (d.args if d.kind == "choice" else d.bounds())) or d.kind not in ("const", "choice"):
        raise _err("sensors.delay_samples", "the loop delays every sensor by 0 or 1 sample: use 0, 1 or {choice = [0, 1]}")
    can = _table(data, "can", _CAN_KEYS)
    quant = can.get("quantization", False)
    if not isinstance(quant, bool):
        raise _err("can.quantization", f"must be true or false, got {quant!r}")
    templates = _parse_faults(can.get("faults", []), inputs)
    if templates and not quant:
        raise _err("can.faults", "faults hit CAN frames, and the frames quantise: set can.quantization = true")
    if templates:
        from closedloop.frame_faults import check_frames_capable

        for ctrl in controllers:
            try:
                check_frames_capable(ctrl)
            except ConfigError as exc:
                raise _err("can.faults", str(exc)) from None
    k = _table(data, "constraints", _CONSTRAINT_KEYS)
    constraints = {
        "travel_limit_m": 0.08, "tyre_load_limit": 1.0, "saturation_limit": 0.05, "pressure_limit": 1.0,
    }
    for key in _CONSTRAINT_KEYS:
        if key in k:
            v = _number(f"constraints.{key}", k[key])
            _check_range(f"constraints.{key}", v, 0.0, 10.0, low_open=True)
            constraints[key] = v
    return CampaignSpec(
        name, seed, samples, sampler, duration, chunk, controllers, gains, tuple(inputs),
        can_quantization=quant, constraints=constraints, source=text, fault_templates=templates,
    )


def _parse_faults(raw, inputs: list) -> tuple[str, ...]:
    """can.faults: fault texts in the HIL's --fault syntax, or { fault = "KIND@SIDE", p = DIST }
    for a probability that varies over the campaign (input `can.fault<i>.p`)."""
    from closedloop.frame_faults import parse_frame_fault

    if not isinstance(raw, list):
        raise _err("can.faults", f"must be a list of fault texts (e.g. 'drop:0.01@plant') or {{fault, p}} tables, got {raw!r}")
    out = []
    for i, f in enumerate(raw):
        where = f"can.faults[{i}]"
        if isinstance(f, str):
            try:
                ff = parse_frame_fault(f)
            except ConfigError as exc:
                raise _err(where, str(exc)) from None
            p = ff.p if ff.kind in P_FAULTS else 0.0
            inputs.append(_parse_dist(f"can.fault{i}.p", p, 0.0, 1.0, low_open=False))
            out.append(f.strip())
            continue
        if not isinstance(f, dict) or set(f) != {"fault", "p"} or not isinstance(f["fault"], str):
            raise _err(where, f"must be a fault text or {{ fault = \"KIND@SIDE\", p = ... }}, got {f!r}")
        body, _, side = f["fault"].strip().partition("@")
        kind, *rest = body.split(":")
        if kind not in P_FAULTS:
            raise _err(where, f"fault '{kind}' takes no probability distribution (allowed: {', '.join(P_FAULTS)})")
        template = kind + ":{p}" + (":" + ":".join(rest) if rest else "") + (f"@{side}" if side else "")
        try:
            parse_frame_fault(template.format(p=0.5))
        except ConfigError as exc:
            raise _err(where, str(exc)) from None
        inputs.append(_parse_dist(f"can.fault{i}.p", f["p"], 0.0, 1.0, low_open=False))
        out.append(template)
    return tuple(out)


def fault_texts(spec: CampaignSpec, inputs: dict) -> tuple[str, ...]:
    """Sample `inputs`' CAN faults in the HIL's --fault syntax."""
    out = []
    for i, t in enumerate(spec.fault_templates):
        out.append(t.format(p=repr(inputs[f"can.fault{i}.p"])) if "{p}" in t else t)
    return tuple(out)


def sensor_options(inputs: dict) -> tuple[dict | None, bool]:
    """(noise standard deviations by channel or None, one-sample delay) of a sample."""
    sd = {k: inputs[f"sensors.noise_{k}"] for k in NOISE_CHANNELS}
    return (sd if any(v > 0.0 for v in sd.values()) else None), inputs["sensors.delay_samples"] == 1.0


def _parse_controllers(raw) -> tuple[str, ...]:
    allowed = controller_kinds()
    if not isinstance(raw, list) or not raw or not all(isinstance(x, str) for x in raw):
        raise _err("campaign.controllers", f"must be a non-empty list of names from {', '.join(allowed)}")
    for x in raw:
        if x not in allowed:
            raise _err("campaign.controllers", f"'{x}' is not one of {', '.join(allowed)}")
    if len(set(raw)) != len(raw):
        raise _err("campaign.controllers", f"lists a controller twice: {raw}")
    # passive always runs: it is the baseline of every ratio
    return ("passive",) + tuple(x for x in raw if x != "passive")


def _parse_gains(table: dict, controllers: tuple, base_dir: Path) -> dict:
    """controller -> what it runs, resolved by the closed loop's registry (its default gain file
    when the spec names none): a GainSet (AFSMC / SMC laws, with the inner force-loop block the
    file may hold) or a law parameter vector (skyhook, LQR)."""
    from closedloop.registry import resolve_gains

    out = {}
    for ctrl in controllers:
        if gain_family(ctrl) is None:
            if ctrl in table:
                raise _err(f"gains.{ctrl}", f"controller '{ctrl}' takes no gains")
            continue
        path = None
        if ctrl in table:
            path = Path(table[ctrl]) if isinstance(table[ctrl], str) else None
            if path is None:
                raise _err(f"gains.{ctrl}", f"must be a file path string, got {table[ctrl]!r}")
            path = path if path.is_absolute() else base_dir / path
            if not path.exists():
                raise _err(f"gains.{ctrl}", f"file '{path}' does not exist")
        try:
            out[ctrl] = resolve_gains(ctrl, path)
        except ConfigError as exc:
            raise _err(f"gains.{ctrl}", str(exc)) from None
    return out


def load_spec(path: str | Path) -> CampaignSpec:
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"campaign spec '{path}' does not exist") from None
    # gain paths resolve against the spec's folder first, then the project root (gains/...)
    base = path.resolve().parent
    for cand in (base, base.parent, Path.cwd()):
        if all((cand / v).exists() for v in _gain_paths(text)):
            base = cand
            break
    return parse_spec(text, base_dir=base)


def _gain_paths(text: str) -> list[str]:
    try:
        g = tomllib.loads(text).get("gains", {})
    except tomllib.TOMLDecodeError:
        return []
    return [v for v in g.values() if isinstance(v, str)] if isinstance(g, dict) else []


# ---------------------------------------------------------------------------------------------
# Sampling


def unit_coordinates(spec: CampaignSpec, first: int, stop: int) -> np.ndarray:
    """(stop - first, n sampled inputs) coordinates in [0, 1) of samples first..stop-1.

    Sobol: point i of the scrambled sequence seeded by the campaign seed (fast_forward(i)).
    LHS: rows i of the one design of `spec.samples` points. MC: a generator seeded by
    (seed, i) per sample. Each depends on (seed, i) and the spec only."""
    from scipy.stats import qmc

    d = len(spec.sampled)
    n = stop - first
    if d == 0:
        return np.zeros((n, 0))
    if spec.sampler == "sobol":
        eng = qmc.Sobol(d, scramble=True, seed=spec.seed)
        if first > 0:  # scipy's fast_forward(0) underflows
            eng.fast_forward(first)
        with warnings.catch_warnings():  # chunks are rarely powers of 2; the sequence is the same
            warnings.simplefilter("ignore", UserWarning)
            return eng.random(n)
    if spec.sampler == "lhs":
        return qmc.LatinHypercube(d, seed=spec.seed).random(spec.samples)[first:stop]
    return np.stack([np.random.default_rng([spec.seed, 1, i]).random(d) for i in range(first, stop)])


def road_seed(spec: CampaignSpec, index: int) -> int:
    """The seed of sample `index`'s road phases (independent of the sampler's coordinates)."""
    return int(np.random.SeedSequence([spec.seed, 2, index]).generate_state(1, dtype=np.uint32)[0])


def noise_seed(spec: CampaignSpec, index: int) -> int:
    """The seed of sample `index`'s sensor noise."""
    return int(np.random.SeedSequence([spec.seed, 3, index]).generate_state(1, dtype=np.uint32)[0])


def fault_seed(spec: CampaignSpec, index: int) -> int:
    """The session seed of sample `index`'s CAN faults (0..2^32-1: a HIL session's range, so
    `afsmc hil session --seed` with it replays the same faults)."""
    return int(np.random.SeedSequence([spec.seed, 4, index]).generate_state(1, dtype=np.uint32)[0])


def sample_inputs(spec: CampaignSpec, first: int, stop: int) -> list[dict]:
    """The inputs of samples first..stop-1 as dicts {input name: value, 'sample', 'road_seed'}."""
    u = unit_coordinates(spec, first, stop)
    out = []
    for row, i in enumerate(range(first, stop)):
        values = {"sample": i, "road_seed": road_seed(spec, i), "noise_seed": noise_seed(spec, i),
                  "fault_seed": fault_seed(spec, i)}
        col = 0
        for d in spec.inputs:
            if d.sampled:
                values[d.name] = d.value(float(u[row, col]))
                col += 1
            else:
                values[d.name] = d.value(0.0)
        out.append(values)
    return out


def road_string(inputs: dict) -> str:
    """The plant.roads spec string of a sample's road."""
    k = inputs["road.kind"]
    a = inputs["road.amplitude_m"]
    if k == "random":
        return f"random:{a!r}"
    if k == "iso8608":
        return f"iso8608:{inputs['road.iso_class']}"
    if k in ("bump", "pothole"):
        return f"{k}:{a!r}:{inputs['road.length_m']!r}"
    if k == "sine":
        return f"sine:{a!r}:{inputs['road.frequency_hz']!r}"
    return "zero"


def torque_string(inputs: dict) -> str | None:
    k = inputs["torque.kind"]
    return None if k == "none" else f"{k}:{inputs['torque.level_g']!r}"


def vehicle_of(inputs: dict) -> VehicleParams:
    return VehicleParams(**{f.name: inputs[f"vehicle.{f.name}"] for f in fields(VehicleParams)})


def controller_lists(spec: CampaignSpec) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(controllers the batch evaluator runs, controllers that need the fused loop)."""
    b = batch_kinds()
    return tuple(c for c in spec.controllers if c in b), tuple(c for c in spec.controllers if c not in b)
