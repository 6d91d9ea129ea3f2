"""Road profiles under the four wheels (MODEL.md section 1; definitions in docs/inputs_and_metrics.md).

Geometry. The track coordinate `x` (m) is the distance travelled: at `t = 0` the front axle stands
on `x = 0` and the rear axle on `x = -wheelbase`. Front wheels are at `x = v t`, rear wheels at
`x = v t - wheelbase`, so a rear wheel sees its side's track exactly `wheelbase / v` later.
Left wheels (0 FL, 3 RL) share the left track, right wheels (1 FR, 2 RR) the right one. The road
is flat (0) for `x <= 0`; stochastic profiles fade in over the first `FADE_M` metres so that the
car, which starts at equilibrium, meets no jump.

Stochastic profiles (ISO 8608 and `random`) are sums of sinusoids in space with seeded random
phases and frequencies on the grid `n_i = i / period`, so the profile is periodic with the
documented period. The sum is evaluated exactly (inverse real FFT) on a node grid of at least 32
nodes per shortest wavelength together with its analytic slope, and read between nodes by cubic
Hermite interpolation; the rate column is the derivative of that same interpolant (times the
speed), so height and rate are consistent and both within ~1e-5 relative of the sinusoid sum.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numba import njit

from .params import ConfigError

#: ISO 8608 classes and the geometric-mean Gd(n0) of each (m^3): A 16e-6, ..., H 262144e-6.
ISO_CLASSES = "ABCDEFGH"
ISO_N0_CPM = 0.1
ISO_WAVINESS = 2.0
#: ISO 8608's spatial-frequency range of classification, cycle/m (wavelengths 0.35 m ... 91 m).
ISO_BAND_CPM = (0.011, 2.83)
#: `random:A` default band, cycle/m (at 20 m/s: 1 ... 40 Hz, body modes to beyond wheel hop).
RANDOM_BAND_CPM = (0.05, 2.0)
#: Periods of the synthesised stochastic profiles, m. ISO: long, for statistics (about 7 min at
#: 20 m/s before it repeats). random: short enough that a 10 s run sees most of the peak to
#: which the profile is normalised.
ISO_PERIOD_M = 8192.0
RANDOM_PERIOD_M = 1024.0
#: Raised-cosine fade-in length of stochastic profiles at the start of the track, m.
FADE_M = 5.0
#: Where bump, pothole and step start on the track by default, m (0.25 s at 20 m/s).
EVENT_START_M = 5.0
BUMP_LENGTH_M = 5.0
POTHOLE_LENGTH_M = 1.0

# Plausibility limits: they catch unit mistakes (5 meaning 5 cm) rather than physics.
MAX_HEIGHT_M = 0.3
MAX_AMPLITUDE_M = 0.2
MAX_LENGTH_M = 100.0
MIN_LENGTH_M = 0.05
MAX_START_M = 1.0e5
MAX_SINE_HZ = 100.0
BAND_LIMITS_CPM = (0.005, 10.0)
#: Nodes per shortest wavelength of the synthesis grid.
NODES_PER_WAVELENGTH = 32

KINDS = ("zero", "iso8608", "bump", "pothole", "step", "sine", "random")
SPEC_FORMS = (
    "zero, iso8608:CLASS (A-H), bump:HEIGHT[:LENGTH[:START]], pothole:DEPTH[:LENGTH[:START]], "
    "step:HEIGHT[:START], sine:AMPLITUDE:FREQ_HZ, random:AMPLITUDE[:LO_CPM:HI_CPM]"
)

# Phase-stream tags, so that iso8608 and random roads of one seed differ in shape while the ISO
# classes of one seed share it (a class change only rescales the road).
_TAG_ISO = 8608
_TAG_RANDOM = 1


def iso8608_gd0_m3(iso_class: str) -> float:
    """Gd(n0) of an ISO 8608 class (geometric mean of the class), m^3."""
    return 16e-6 * 4.0 ** ISO_CLASSES.index(iso_class)


@dataclass(frozen=True)
class RoadSpec:
    """A parsed, validated road. `height_m` is the bump height, the pothole depth (> 0, a dip),
    the step height (signed) or the sine / random amplitude; other fields as named."""

    kind: str
    height_m: float = 0.0
    length_m: float = 0.0
    start_m: float = EVENT_START_M
    freq_hz: float = 0.0
    iso_class: str = ""
    band_lo_cpm: float = 0.0
    band_hi_cpm: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ConfigError(f"road kind '{self.kind}' is unknown (allowed: {SPEC_FORMS})")
        for name in ("height_m", "length_m", "start_m", "freq_hz", "band_lo_cpm", "band_hi_cpm"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ConfigError(f"road {self.kind}: {name} = {value!r} must be a finite number")
            object.__setattr__(self, name, float(value))
        k = self.kind
        if k == "iso8608":
            if self.iso_class not in tuple(ISO_CLASSES):
                raise ConfigError(f"road iso8608: class '{self.iso_class}' must be one of A-H")
        if k in ("bump", "pothole"):
            what = "height" if k == "bump" else "depth"
            _check_range(f"road {k}: {what}", self.height_m, 0.0, MAX_HEIGHT_M, "m", low_open=True)
            _check_range(f"road {k}: length", self.length_m, MIN_LENGTH_M, MAX_LENGTH_M, "m")
        if k == "step":
            if self.height_m == 0.0 or abs(self.height_m) > MAX_HEIGHT_M:
                raise ConfigError(
                    f"road step: height {self.height_m!r} m must be nonzero with |height| <= {MAX_HEIGHT_M} m"
                )
        if k in ("bump", "pothole", "step"):
            _check_range(f"road {k}: start", self.start_m, 0.0, MAX_START_M, "m")
        if k in ("sine", "random"):
            _check_range(f"road {k}: amplitude", self.height_m, 0.0, MAX_AMPLITUDE_M, "m", low_open=True)
        if k == "sine":
            _check_range("road sine: frequency", self.freq_hz, 0.0, MAX_SINE_HZ, "Hz", low_open=True)
        if k == "random":
            lo, hi = BAND_LIMITS_CPM
            if not (lo <= self.band_lo_cpm < self.band_hi_cpm <= hi):
                raise ConfigError(
                    f"road random: band {self.band_lo_cpm!r}..{self.band_hi_cpm!r} cycle/m must satisfy "
                    f"{lo} <= LO < HI <= {hi}"
                )

    def __str__(self) -> str:
        k = self.kind
        if k == "zero":
            return "zero"
        if k == "iso8608":
            return f"iso8608:{self.iso_class}"
        if k in ("bump", "pothole"):
            return f"{k}:{self.height_m:g}:{self.length_m:g}:{self.start_m:g}"
        if k == "step":
            return f"step:{self.height_m:g}:{self.start_m:g}"
        if k == "sine":
            return f"sine:{self.height_m:g}:{self.freq_hz:g}"
        return f"random:{self.height_m:g}:{self.band_lo_cpm:g}:{self.band_hi_cpm:g}"


def _check_range(what: str, value: float, lo: float, hi: float, unit: str, low_open: bool = False) -> None:
    ok = (lo < value if low_open else lo <= value) and value <= hi
    if not ok:
        op = "<" if low_open else "<="
        raise ConfigError(f"{what} {value!r} {unit} is out of range (allowed {lo:g} {op} value <= {hi:g} {unit})")


def _number(spec: str, field: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(f"road spec '{spec}': {field} '{text}' is not a number") from None
    if not math.isfinite(value):
        raise ConfigError(f"road spec '{spec}': {field} '{text}' must be finite")
    return value


# kind -> (required field names, optional field names)
_FIELDS = {
    "zero": ((), ()),
    "iso8608": (("class",), ()),
    "bump": (("height",), ("length", "start")),
    "pothole": (("depth",), ("length", "start")),
    "step": (("height",), ("start",)),
    "sine": (("amplitude", "frequency"), ()),
    "random": (("amplitude",), ("lo_cpm", "hi_cpm")),
}


def parse_road(spec: str | RoadSpec) -> RoadSpec:
    """Parse a road spec string (forms in `SPEC_FORMS`); a RoadSpec passes through."""
    if isinstance(spec, RoadSpec):
        return spec
    if spec is None:
        return RoadSpec("zero")
    if not isinstance(spec, str):
        raise ConfigError(f"road spec must be a string like 'iso8608:C', got {type(spec).__name__}")
    parts = [p.strip() for p in spec.strip().split(":")]
    kind = parts[0].lower()
    args = parts[1:]
    if kind not in _FIELDS:
        raise ConfigError(f"road spec '{spec}': unknown kind '{parts[0]}' (allowed: {SPEC_FORMS})")
    required, optional = _FIELDS[kind]
    if any(a == "" for a in args):
        raise ConfigError(f"road spec '{spec}': empty field (form: {_form(kind)})")
    if not (len(required) <= len(args) <= len(required) + len(optional)):
        raise ConfigError(f"road spec '{spec}': {kind} takes {_form(kind)}, got {len(args)} field(s)")
    if kind == "zero":
        return RoadSpec("zero")
    if kind == "iso8608":
        cls = args[0].upper()
        if len(cls) != 1 or cls not in ISO_CLASSES:
            raise ConfigError(f"road spec '{spec}': ISO 8608 class '{args[0]}' must be one of A-H")
        return RoadSpec("iso8608", iso_class=cls)
    names = required + optional
    v = {names[i]: _number(spec, names[i], a) for i, a in enumerate(args)}
    if kind in ("bump", "pothole"):
        height = v.get("height", v.get("depth"))
        default_len = BUMP_LENGTH_M if kind == "bump" else POTHOLE_LENGTH_M
        return RoadSpec(
            kind, height_m=height, length_m=v.get("length", default_len), start_m=v.get("start", EVENT_START_M)
        )
    if kind == "step":
        return RoadSpec("step", height_m=v["height"], start_m=v.get("start", EVENT_START_M))
    if kind == "sine":
        return RoadSpec("sine", height_m=v["amplitude"], freq_hz=v["frequency"])
    if len(args) == 2:
        raise ConfigError(f"road spec '{spec}': random takes amplitude or amplitude:LO_CPM:HI_CPM, got 2 fields")
    lo, hi = RANDOM_BAND_CPM
    return RoadSpec("random", height_m=v["amplitude"], band_lo_cpm=v.get("lo_cpm", lo), band_hi_cpm=v.get("hi_cpm", hi))


def _form(kind: str) -> str:
    required, optional = _FIELDS[kind]
    text = kind + "".join(":" + r.upper() for r in required)
    if optional:
        text += "".join("[:" + o.upper() for o in optional) + "]" * len(optional)
    return text


# ---------------------------------------------------------------------------------------------
# Stochastic profiles


def next_fast_len_real(n: int) -> int:
    """The smallest 2^a 3^b 5^c >= n (n >= 1): the sizes the real FFT (pocketfft, in numpy and
    scipy) transforms fastest; what scipy.fft.next_fast_len(n, real=True) returns, without the
    ~0.2 s import (tests/test_roads.py holds them equal)."""
    if n < 1:
        raise ConfigError(f"FFT length {n} must be >= 1")
    best = 1 << (n - 1).bit_length()  # the next power of two
    p5 = 1
    while p5 < best:
        p35 = p5
        while p35 < best:
            q = p35
            while q < n:
                q *= 2
            best = min(best, q)
            p35 *= 3
        p5 *= 5
    return best


@lru_cache(maxsize=8)
def _profile_nodes(kind_tag: int, seed: int, lo_cpm: float, hi_cpm: float, period_m: float, waviness: float):
    """Node grid (dx, heights (2, N), slopes (2, N)) of two independent unit-scale tracks.

    Line amplitudes follow Gd(n) = (n / n0)^-waviness with Gd(n0) = 1 m^3 (scale applied later).
    """
    dn = 1.0 / period_m
    n_nodes = next_fast_len_real(math.ceil(period_m * NODES_PER_WAVELENGTH * hi_cpm))
    k = np.arange(math.ceil(lo_cpm / dn - 1e-9), math.floor(hi_cpm / dn + 1e-9) + 1)
    n_cpm = k * dn
    amp = np.sqrt(2.0 * (n_cpm / ISO_N0_CPM) ** (-waviness) * dn)
    rng = np.random.default_rng(np.random.SeedSequence([kind_tag, seed]))
    y = np.empty((2, n_nodes))
    dy = np.empty((2, n_nodes))
    for track in range(2):
        phase = rng.uniform(0.0, 2.0 * np.pi, k.size)
        spec = np.zeros(n_nodes // 2 + 1, dtype=np.complex128)
        # irfft(X)[m] = (2/N) Re(X_k e^{2 pi i k m / N}): X_k = N/2 A e^{i phi} gives A cos(...).
        spec[k] = 0.5 * n_nodes * amp * np.exp(1j * phase)
        y[track] = np.fft.irfft(spec, n_nodes)
        dy[track] = np.fft.irfft(spec * (2j * np.pi * dn) * np.arange(spec.size), n_nodes)
    y.setflags(write=False)
    dy.setflags(write=False)
    return period_m / n_nodes, y, dy


@njit(cache=True)
def _hermite_at(dx, y, dy, x):
    """Periodic cubic Hermite interpolant of nodes (y, slopes dy) at x: (value, d/dx)."""
    n = y.size
    u = x / dx
    fl = math.floor(u)
    s = u - fl
    i = int(fl) % n
    j = (i + 1) % n
    m0 = dy[i] * dx
    m1 = dy[j] * dx
    s2 = s * s
    one_s = 1.0 - s
    val = (1.0 + 2.0 * s) * one_s * one_s * y[i] + s * one_s * one_s * m0 + s2 * (3.0 - 2.0 * s) * y[j] + s2 * (s - 1.0) * m1
    der = (6.0 * s2 - 6.0 * s) * (y[i] - y[j]) + (3.0 * s2 - 4.0 * s + 1.0) * m0 + (3.0 * s2 - 2.0 * s) * m1
    return val, der / dx


@njit(cache=True)
def _eval_stochastic(dx, y, dy, scale, fade_m, x, h_out, slope_out):
    """Faded, scaled profile (m) and slope (m/m) at track positions x, into h_out / slope_out."""
    for k in range(x.size):
        xk = x[k]
        if xk <= 0.0:
            h_out[k] = 0.0
            slope_out[k] = 0.0
            continue
        val, der = _hermite_at(dx, y, dy, xk)
        if xk < fade_m:
            # Raised-cosine fade-in: the car starts at equilibrium, so the road must start at 0.
            w = 0.5 * (1.0 - math.cos(math.pi * xk / fade_m))
            dw = 0.5 * math.pi / fade_m * math.sin(math.pi * xk / fade_m)
        else:
            w = 1.0
            dw = 0.0
        h_out[k] = scale * w * val
        slope_out[k] = scale * (dw * val + w * der)


@njit(cache=True)
def fill_stochastic(dx, y, dy, scale, fade_m, speed, wheelbase, t, road_m, rate):
    """Both tracks under all four wheels straight into the (K, 4) tables: the same arithmetic,
    operation for operation, as `_track` + `_eval_stochastic` + the column copies of
    `road_tables` (so the same bits; tests/test_roads.py checks), in one pass.

    Why: the four-pass form spent half its time in numpy temporaries and strided copies, and
    evaluated the Hermite cell (floor, index, basis) separately for the left and right track at
    the same x. Here x, the cell and the fade are computed once per axle and shared by both tracks.
    """
    n = y.shape[1]
    for k in range(t.size):
        x_front = speed * t[k]
        for axle in range(2):
            if axle == 0:
                xk = x_front
                c_left = 0
                c_right = 1
            else:
                xk = x_front - wheelbase
                c_left = 3
                c_right = 2
            if xk <= 0.0:
                road_m[k, c_left] = 0.0
                road_m[k, c_right] = 0.0
                # speed * 0.0, as road_tables' `speed * slope` of a zero slope
                rate[k, c_left] = speed * 0.0
                rate[k, c_right] = speed * 0.0
                continue
            u = xk / dx
            fl = math.floor(u)
            s = u - fl
            i = int(fl)
            if i >= n:  # x > 0, so i >= 0: this equals Python's i % n
                i = i % n
            j = i + 1
            if j == n:
                j = 0
            s2 = s * s
            one_s = 1.0 - s
            # The basis products, grouped as _hermite_at's left-to-right evaluation groups them.
            b_y0 = (1.0 + 2.0 * s) * one_s * one_s
            b_m0 = s * one_s * one_s
            b_y1 = s2 * (3.0 - 2.0 * s)
            b_m1 = s2 * (s - 1.0)
            d_y = 6.0 * s2 - 6.0 * s
            d_m0 = 3.0 * s2 - 4.0 * s + 1.0
            d_m1 = 3.0 * s2 - 2.0 * s
            if xk < fade_m:
                w = 0.5 * (1.0 - math.cos(math.pi * xk / fade_m))
                dw = 0.5 * math.pi / fade_m * math.sin(math.pi * xk / fade_m)
            else:
                w = 1.0
                dw = 0.0
            for track in range(2):
                m0 = dy[track, i] * dx
                m1 = dy[track, j] * dx
                yi = y[track, i]
                yj = y[track, j]
                val = b_y0 * yi + b_m0 * m0 + b_y1 * yj + b_m1 * m1
                der = (d_y * (yi - yj) + d_m0 * m0 + d_m1 * m1) / dx
                col = c_left if track == 0 else c_right
                road_m[k, col] = scale * w * val
                rate[k, col] = speed * (scale * (dw * val + w * der))


def _peak_abs(dx: float, y: np.ndarray, dy: np.ndarray) -> float:
    """max |interpolant| over a period: node maximum refined inside the adjacent intervals."""
    best = 0.0
    for track in range(y.shape[0]):
        i = int(np.argmax(np.abs(y[track])))
        for x in (i + np.linspace(-1.0, 1.0, 257)) * dx:
            best = max(best, abs(_hermite_at(dx, y[track], dy[track], x)[0]))
    return best


def _stochastic(road: RoadSpec, seed: int) -> tuple[float, float, np.ndarray, np.ndarray]:
    """(dx, scale, y, dy) for an iso8608 or random road."""
    if road.kind == "iso8608":
        dx, y, dy = _profile_nodes(_TAG_ISO, seed, *ISO_BAND_CPM, ISO_PERIOD_M, ISO_WAVINESS)
        return dx, math.sqrt(iso8608_gd0_m3(road.iso_class)), y, dy
    dx, y, dy = _profile_nodes(_TAG_RANDOM, seed, road.band_lo_cpm, road.band_hi_cpm, RANDOM_PERIOD_M, ISO_WAVINESS)
    return dx, road.height_m / _peak_abs_cached(seed, road.band_lo_cpm, road.band_hi_cpm), y, dy


@lru_cache(maxsize=8)
def _peak_abs_cached(seed: int, lo: float, hi: float) -> float:
    return _peak_abs(*_profile_nodes(_TAG_RANDOM, seed, lo, hi, RANDOM_PERIOD_M, ISO_WAVINESS))


def _track(road: RoadSpec, x: np.ndarray, seed_parts) -> tuple[np.ndarray, np.ndarray]:
    """Height (m) and slope (m/m) of the left (row 0) and right (row 1) tracks at distances x."""
    k = road.kind
    h = np.zeros((2, x.size))
    s = np.zeros((2, x.size))
    if k in ("iso8608", "random"):
        dx, scale, y, dy = seed_parts
        for track in range(2):
            _eval_stochastic(dx, y[track], dy[track], scale, FADE_M, x, h[track], s[track])
    elif k in ("bump", "pothole"):
        sign = 1.0 if k == "bump" else -1.0
        xi = (x - road.start_m) / road.length_m
        inside = (xi > 0.0) & (xi < 1.0)
        arg = 2.0 * np.pi * xi
        h[:] = np.where(inside, sign * 0.5 * road.height_m * (1.0 - np.cos(arg)), 0.0)
        s[:] = np.where(inside, sign * np.pi * road.height_m / road.length_m * np.sin(arg), 0.0)
    elif k == "step":
        # An ideal step: its rate is a Dirac impulse, which a table cannot hold; rate stays 0.
        h[:] = np.where(x >= road.start_m, road.height_m, 0.0)
    return h, s


def road_tables(
    spec: str | RoadSpec,
    t_s: np.ndarray,
    *,
    speed_mps: float,
    wheelbase_m: float,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Road height (m) and its time derivative (m/s) under wheels 0 FL, 1 FR, 2 RR, 3 RL at t_s.

    Returns two (K, 4) float64 arrays. Stochastic roads depend on `seed` (an int >= 0); the same
    seed gives the same road whatever the duration.
    """
    road = parse_road(spec)
    t = np.asarray(t_s, dtype=np.float64)
    if t.ndim != 1 or t.size == 0 or not np.all(np.isfinite(t)):
        raise ConfigError("road time grid t_s must be a non-empty 1-D array of finite times")
    if isinstance(speed_mps, bool) or not (isinstance(speed_mps, (int, float)) and 0.0 < speed_mps <= 100.0):
        raise ConfigError(f"speed {speed_mps!r} m/s is out of range (allowed 0 < speed <= 100 m/s)")
    if isinstance(wheelbase_m, bool) or not (isinstance(wheelbase_m, (int, float)) and 0.0 < wheelbase_m <= 20.0):
        raise ConfigError(f"wheelbase {wheelbase_m!r} m is out of range (allowed 0 < wheelbase <= 20 m)")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"road seed {seed!r} must be an integer >= 0")
    speed = float(speed_mps)
    road_m = np.zeros((t.size, 4))
    rate = np.zeros((t.size, 4))
    if road.kind == "zero":
        return road_m, rate
    if road.kind == "sine":
        w = 2.0 * np.pi * road.freq_hz
        road_m[:] = (road.height_m * np.sin(w * t))[:, None]
        rate[:] = (road.height_m * w * np.cos(w * t))[:, None]
        return road_m, rate
    if road.kind in ("iso8608", "random"):
        dx, scale, y, dy = _stochastic(road, int(seed))
        fill_stochastic(dx, y, dy, scale, FADE_M, speed, float(wheelbase_m), t, road_m, rate)
        return road_m, rate
    parts = None
    x_front = speed * t
    # Columns per axle: (left wheel, right wheel); left track is row 0.
    for x, (left, right) in ((x_front, (0, 1)), (x_front - float(wheelbase_m), (3, 2))):
        h, slope = _track(road, x, parts)
        road_m[:, left], road_m[:, right] = h[0], h[1]
        rate[:, left], rate[:, right] = speed * slope[0], speed * slope[1]
    return road_m, rate
