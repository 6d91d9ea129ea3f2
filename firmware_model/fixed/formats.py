"""Fixed-point formats and the one format table of the firmware model.

``Fmt`` names a format (signed, int_bits, frac_bits; total = signed + int_bits + frac_bits, the
en_cl_fix convention) together with the range the signal must hold. ``FormatTable`` maps signal
names to formats and lists the multiplies and accumulators the firmware performs, so one check
(``check_table``) can prove before any step runs that every product fits a 25 x 18 DSP multiplier,
every accumulator fits 48 bits and every intermediate fits int64.

TOML layout (``firmware_model/fixed/formats.toml``)::

    schema = "afsmc-formats/1"
    [signals.e_force]                 # or:  e_force = "s1.16"
    signed = true
    int_bits = 1
    frac_bits = 16
    range = [-1.5, 1.5]               # must-hold range (value units), optional
    description = "(Fd - F) / Fref"
    [products.kp_e]                   # out is optional (the format the product is rounded into)
    a = "kp"
    b = "e_force"
    out = "u_p"
    [accumulators.gl_int]
    fmt = "gl_acc"                    # a signal whose format is the accumulator
    product = "w_e"                   # the product summed into it, optional
    terms = 1000                      # how many products, optional (proves no growth overflow)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction
import math
import re
import tomllib
from pathlib import Path

from firmware_model.fixed import ops

from afsmc_common import ConfigError  # noqa: F401  (re-exported for the fixed package)

SCHEMA = "afsmc-formats/1"
DEFAULT_TABLE = Path(__file__).with_name("formats.toml")
DSP_A_BITS = 25   # Xilinx DSP48E1/E2 multiplier: 25 x 18 signed (27 x 18 on E2; 25 is the safe one)
DSP_B_BITS = 18
ACC_BITS = 48     # DSP48 P register
FLOAT64_BITS = 53

_SHORT = re.compile(r"^([su])(-?\d+)\.(-?\d+)$")


@dataclass(frozen=True)
class Fmt:
    """A named fixed-point format. Values are raw * 2**-frac_bits."""

    name: str
    signed: bool
    int_bits: int
    frac_bits: int
    description: str = ""
    range: tuple[float, float] | None = None  # must-hold range in value units

    def __post_init__(self):
        problem = ops.format_problem(self.signed, self.int_bits, self.frac_bits)
        if problem:
            raise ConfigError(f"format {self.name!r}: {problem}")
        object.__setattr__(self, "signed", bool(self.signed))
        # the packed code, once: the table builds ask for it per constant (format_problem each time)
        object.__setattr__(self, "_code", ops.fmt_code(self.signed, self.int_bits, self.frac_bits))
        if self.range is not None:
            lo, hi = (float(v) for v in self.range)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                raise ConfigError(f"format {self.name!r}: range {self.range!r} must be finite [lo, hi]")
            object.__setattr__(self, "range", (lo, hi))

    @classmethod
    def parse(cls, name: str, short: str, **kw) -> "Fmt":
        """'s1.14' = signed, 1 int bit, 14 frac bits (16 bits); 'u0.16' unsigned 16 bits."""
        m = _SHORT.match(short.strip())
        if not m:
            raise ConfigError(f"format {name!r}: {short!r} is not like 's1.14' or 'u0.16'")
        return cls(name, m.group(1) == "s", int(m.group(2)), int(m.group(3)), **kw)

    @property
    def short(self) -> str:
        return f"{'s' if self.signed else 'u'}{self.int_bits}.{self.frac_bits}"

    @property
    def total_bits(self) -> int:
        return int(self.signed) + self.int_bits + self.frac_bits

    @property
    def mag_bits(self) -> int:
        return self.int_bits + self.frac_bits

    @property
    def signed_width(self) -> int:
        """Width as an operand of a signed multiplier (an unsigned value needs a zero sign bit)."""
        return self.mag_bits + 1

    @property
    def code(self) -> int:
        """Packed int64 the njit ops take."""
        return self._code

    @property
    def min_raw(self) -> int:
        return -(1 << self.mag_bits) if self.signed else 0

    @property
    def max_raw(self) -> int:
        return (1 << self.mag_bits) - 1

    @property
    def resolution(self) -> float:
        return math.ldexp(1.0, -self.frac_bits)

    @property
    def min_value(self) -> float:
        return math.ldexp(float(self.min_raw), -self.frac_bits)

    @property
    def max_value(self) -> float:
        return math.ldexp(float(self.max_raw), -self.frac_bits)

    @property
    def float64_exact(self) -> bool:
        """Every value of this format is a float64 exactly (<= 53 magnitude bits, exponent in range)."""
        return self.mag_bits <= FLOAT64_BITS and -1074 <= -self.frac_bits and self.int_bits <= 1023

    def quantize(self, x, rnd=ops.RND_HALF_UP, ovf=ops.OVF_SAT) -> int:
        """float/Fraction -> raw, exactly (see ops.quantize_exact)."""
        return ops.quantize_exact(x, self, rnd, ovf)[0]

    def to_float(self, raw):
        return ops.to_float(raw, self)

    def exact(self, raw: int) -> Fraction:
        return Fraction(int(raw), 1) * Fraction(2) ** -self.frac_bits

    def holds(self, lo: float, hi: float) -> bool:
        return self.min_value <= lo and hi <= self.max_value

    def range_problem(self) -> str:
        if self.range is None:
            return ""
        lo, hi = self.range
        if self.holds(lo, hi):
            return ""
        return (f"signal {self.name!r} ({self.short}) holds [{self.min_value:.6g}, {self.max_value:.6g}], "
                f"must hold [{lo:.6g}, {hi:.6g}]")

    def export(self) -> dict:
        """C/Verilog-friendly description."""
        return {"name": self.name, "signed": int(self.signed), "int_bits": self.int_bits,
                "frac_bits": self.frac_bits, "total_bits": self.total_bits, "short": self.short,
                "description": self.description}


@dataclass(frozen=True)
class Product:
    name: str
    a: str
    b: str
    out: str | None = None


@dataclass(frozen=True)
class Accumulator:
    name: str
    fmt: str
    product: str | None = None
    terms: int | None = None


@dataclass
class FormatTable:
    """Signal name -> Fmt, plus the multiplies and accumulators that use them."""

    signals: dict[str, Fmt] = field(default_factory=dict)
    products: dict[str, Product] = field(default_factory=dict)
    accumulators: dict[str, Accumulator] = field(default_factory=dict)

    def __getitem__(self, name: str) -> Fmt:
        try:
            return self.signals[name]
        except KeyError:
            raise ConfigError(f"format table has no signal {name!r}") from None

    def __contains__(self, name: str) -> bool:
        return name in self.signals

    def codes(self) -> dict[str, int]:
        return {n: f.code for n, f in self.signals.items()}

    @classmethod
    def from_dict(cls, data: dict) -> "FormatTable":
        schema = data.get("schema", SCHEMA)
        if schema != SCHEMA:
            raise ConfigError(f"format table schema {schema!r}, expected {SCHEMA!r}")
        unknown = set(data) - {"schema", "signals", "products", "accumulators"}
        if unknown:
            raise ConfigError(f"format table: unknown sections {sorted(unknown)}")
        t = cls()
        for name, spec in data.get("signals", {}).items():
            if isinstance(spec, str):
                t.signals[name] = Fmt.parse(name, spec)
                continue
            spec = dict(spec)
            try:
                if "q" in spec:
                    t.signals[name] = Fmt.parse(name, spec.pop("q"), description=spec.pop("description", ""),
                                                range=_range(name, spec.pop("range", None)))
                else:
                    t.signals[name] = Fmt(name, spec.pop("signed"), spec.pop("int_bits"), spec.pop("frac_bits"),
                                          spec.pop("description", ""), _range(name, spec.pop("range", None)))
            except KeyError as e:
                raise ConfigError(f"signal {name!r}: missing field {e.args[0]!r}") from None
            if spec:
                raise ConfigError(f"signal {name!r}: unknown fields {sorted(spec)}")
        for name, spec in data.get("products", {}).items():
            try:
                t.products[name] = Product(name, spec["a"], spec["b"], spec.get("out"))
            except KeyError as e:
                raise ConfigError(f"product {name!r}: missing field {e.args[0]!r}") from None
        for name, spec in data.get("accumulators", {}).items():
            try:
                t.accumulators[name] = Accumulator(name, spec["fmt"], spec.get("product"), spec.get("terms"))
            except KeyError as e:
                raise ConfigError(f"accumulator {name!r}: missing field {e.args[0]!r}") from None
        return t

    @classmethod
    def from_toml(cls, path: str | Path = DEFAULT_TABLE) -> "FormatTable":
        path = Path(path)
        try:
            with open(path, "rb") as fh:
                data = tomllib.load(fh)
        except FileNotFoundError:
            raise ConfigError(f"format table {str(path)!r} not found") from None
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"format table {str(path)!r}: {e}") from None
        return cls.from_dict(data)

    def export_rows(self) -> list[dict]:
        return [f.export() for f in self.signals.values()]

    def to_c_header(self, prefix: str = "AFSMC_FMT_") -> str:
        lines = ["/* generated from the afsmc format table: value = raw * 2^-FRAC */"]
        for f in self.signals.values():
            n = prefix + re.sub(r"\W", "_", f.name).upper()
            lines += [f"#define {n}_SIGNED {int(f.signed)}", f"#define {n}_INT {f.int_bits}",
                      f"#define {n}_FRAC {f.frac_bits}", f"#define {n}_BITS {f.total_bits}"]
        return "\n".join(lines) + "\n"

    def to_verilog_header(self, prefix: str = "FMT_") -> str:
        lines = ["// generated from the afsmc format table: value = raw * 2^-FRAC"]
        for f in self.signals.values():
            n = prefix + re.sub(r"\W", "_", f.name).upper()
            lines += [f"localparam integer {n}_SIGNED = {int(f.signed)};", f"localparam integer {n}_INT = {f.int_bits};",
                      f"localparam integer {n}_FRAC = {f.frac_bits};", f"localparam integer {n}_BITS = {f.total_bits};"]
        return "\n".join(lines) + "\n"


def _range(name, r):
    if r is None:
        return None
    if not (isinstance(r, (list, tuple)) and len(r) == 2):
        raise ConfigError(f"signal {name!r}: range must be [lo, hi], got {r!r}")
    return (float(r[0]), float(r[1]))


def load_table(path: str | Path = DEFAULT_TABLE) -> FormatTable:
    return FormatTable.from_toml(path)


def dsp_fits(a: Fmt, b: Fmt, a_bits: int = DSP_A_BITS, b_bits: int = DSP_B_BITS) -> bool:
    """Both operands fit a signed a_bits x b_bits multiplier (either operand order)."""
    wa, wb = sorted((a.signed_width, b.signed_width), reverse=True)
    return wa <= a_bits and wb <= b_bits


def product_full(a: Fmt, b: Fmt) -> tuple[bool, int, int]:
    """(signed, int_bits, frac_bits) of the exact product (the en_cl_fix / APyTypes full width).

    Signed x signed gets one more integer bit only for (-2^ma)(-2^mb) = +2^(ma+mb); with it a
    25 x 18 signed product is the 43 bits a DSP48 multiplier delivers."""
    signed = a.signed or b.signed
    ib = a.int_bits + b.int_bits + (1 if (a.signed and b.signed) else 0)
    return signed, ib, a.frac_bits + b.frac_bits


def product_bits(a: Fmt, b: Fmt) -> int:
    s, i, f = product_full(a, b)
    return int(s) + i + f


def check_table(table: FormatTable, dsp=(DSP_A_BITS, DSP_B_BITS), acc_bits: int = ACC_BITS) -> list[str]:
    """Every problem with the table, one line each; [] means the table is sound."""
    problems = []
    for f in table.signals.values():
        p = f.range_problem()
        if p:
            problems.append(p)
    for p in table.products.values():
        missing = [n for n in (p.a, p.b, p.out) if n is not None and n not in table.signals]
        if missing:
            problems.append(f"product {p.name!r}: unknown signals {missing}")
            continue
        a, b = table.signals[p.a], table.signals[p.b]
        if not dsp_fits(a, b, *dsp):
            problems.append(f"product {p.name!r}: {p.a} ({a.signed_width} signed bits) x {p.b} "
                            f"({b.signed_width}) does not fit a {dsp[0]} x {dsp[1]} signed multiplier")
        if not ops.mul_fits(a, b):
            problems.append(f"product {p.name!r}: full product needs {a.mag_bits + b.mag_bits} magnitude "
                            f"bits > {ops.MAX_MAG_BITS} (int64)")
        if product_bits(a, b) > 63:
            problems.append(f"product {p.name!r}: full product {product_bits(a, b)} bits > 63")
    for acc in table.accumulators.values():
        if acc.fmt not in table.signals:
            problems.append(f"accumulator {acc.name!r}: unknown signal {acc.fmt!r}")
            continue
        f = table.signals[acc.fmt]
        if f.total_bits > acc_bits:
            problems.append(f"accumulator {acc.name!r}: {f.short} is {f.total_bits} bits > {acc_bits}")
        if acc.product is not None:
            if acc.product not in table.products:
                problems.append(f"accumulator {acc.name!r}: unknown product {acc.product!r}")
                continue
            p = table.products[acc.product]
            if p.a not in table.signals or p.b not in table.signals:
                continue  # already reported above
            a, b = table.signals[p.a], table.signals[p.b]
            if not isinstance(acc.terms, int) or acc.terms < 1:
                problems.append(f"accumulator {acc.name!r}: needs terms >= 1 with a product")
                continue
            # worst case |sum| of terms exact products, in the accumulator's units
            worst = acc.terms * max(abs(a.min_raw), a.max_raw) * max(abs(b.min_raw), b.max_raw)
            shift = f.frac_bits - (a.frac_bits + b.frac_bits)
            worst_acc = Fraction(worst) * Fraction(2) ** shift
            if worst_acc > f.max_raw:
                problems.append(f"accumulator {acc.name!r}: {acc.terms} x {p.a} x {p.b} can reach "
                                f"{float(worst_acc):.4g} raw > {f.short} max {f.max_raw}")
    return problems


def check_float64_exact(table: FormatTable) -> list[str]:
    """Problems that stop a float64 model that holds quantised values from being exact:
    a signal wider than 53 bits, or a product / accumulator whose exact value needs more."""
    problems = []
    for f in table.signals.values():
        if not f.float64_exact:
            problems.append(f"signal {f.name!r} ({f.short}): {f.mag_bits} magnitude bits > {FLOAT64_BITS}")
    for p in table.products.values():
        if p.a in table.signals and p.b in table.signals:
            a, b = table.signals[p.a], table.signals[p.b]
            if a.mag_bits + b.mag_bits > FLOAT64_BITS:
                problems.append(f"product {p.name!r}: exact product needs {a.mag_bits + b.mag_bits} bits > {FLOAT64_BITS}")
    for acc in table.accumulators.values():
        if acc.fmt in table.signals and table.signals[acc.fmt].mag_bits > FLOAT64_BITS:
            problems.append(f"accumulator {acc.name!r}: {table.signals[acc.fmt].mag_bits} bits > {FLOAT64_BITS}")
    return problems
