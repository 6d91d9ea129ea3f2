"""Bit-true fixed-point operations on int64 raw values (integer only, numba).

A format is (signed, int_bits, frac_bits); total bits = signed + int_bits + frac_bits (en_cl_fix
convention: the sign bit is not counted in int_bits). A raw int64 ``r`` means ``r * 2**-frac_bits``.
Inside njit code a format travels as one packed int64 *format code* (``fmt_code``) so the ops keep
short signatures and numba can constant-fold them when the codes are module constants.

Every op is defined as: take the exact rational result of the operation on the raw operands, round
it to the output grid with ``rnd``, then apply ``ovf`` to the output range. This is the semantics of
en_cl_fix and of APyTypes' ``cast`` (quantise, then overflow), and the tests check it bit for bit
against both APyTypes and ``fractions.Fraction``.

No silent wrap: every intermediate is proven to fit int64 from the formats (the full-precision
result of an op must have at most 62 magnitude bits), checked again at run time (FLAG_BAD_FORMAT);
operands outside their declared formats are clamped and flagged (FLAG_BAD_INPUT); shift counts of
any size are handled explicitly because LLVM shifts by >= 64 are poison.

``status`` is an int64 array; ops OR sticky FLAG_* bits into ``status[0]``.
"""

from __future__ import annotations

from fractions import Fraction
import math

import numpy as np
from numba import njit

from afsmc_common import ConfigError

# --- modes -------------------------------------------------------------------------------------
# Rounding (quantisation) modes. APyTypes equivalents in brackets (apytypes.QuantizationMode).
RND_HALF_UP = 0    # floor(x + 1/2), ties toward +inf (the default)         [RND == TIES_POS]
RND_HALF_EVEN = 1  # nearest, ties to even (convergent)                      [RND_CONV == TIES_EVEN]
RND_FLOOR = 2      # truncate: drop bits, toward -inf                        [TRN == TO_NEG]
RND_HALF_AWAY = 3  # nearest, ties away from zero (symmetric)                [RND_INF == TIES_AWAY]
RND_ZERO = 4       # toward zero (magnitude truncation)                      [TRN_ZERO == TO_ZERO]
N_RND = 5

# Overflow modes. WRAP exists only as an explicit choice; nothing defaults to it.
OVF_SAT = 0        # clamp to the output range, FLAG_SAT (expected clipping)  [SAT]
OVF_CHECKED = 1    # clamp like SAT but FLAG_OVERFLOW: the value was required to fit
OVF_WRAP = 2       # two's complement wrap to the output width, FLAG_WRAP     [WRAP]
N_OVF = 3

RND_NAMES = {RND_HALF_UP: "half_up", RND_HALF_EVEN: "half_even", RND_FLOOR: "floor",
             RND_HALF_AWAY: "half_away", RND_ZERO: "zero"}
OVF_NAMES = {OVF_SAT: "sat", OVF_CHECKED: "checked", OVF_WRAP: "wrap"}

# Sticky status bits (status[0]).
FLAG_SAT = 1         # an OVF_SAT op clipped
FLAG_WRAP = 2        # an OVF_WRAP op wrapped
FLAG_OVERFLOW = 4    # an OVF_CHECKED op overflowed (result clipped): a must-hold range was violated
FLAG_BAD_INPUT = 8   # an operand was outside its declared format (clamped to it)
FLAG_BAD_FORMAT = 16 # formats break an op's int64 precondition, or a bad mode code (result 0)
FLAG_DIV_ZERO = 32   # reciprocal of zero (result: output maximum)
FLAG_NAMES = {FLAG_SAT: "sat", FLAG_WRAP: "wrap", FLAG_OVERFLOW: "overflow",
              FLAG_BAD_INPUT: "bad_input", FLAG_BAD_FORMAT: "bad_format", FLAG_DIV_ZERO: "div_zero"}
# Flags a correct model must never raise when every signal stays in its must-hold range.
FLAGS_ERROR = FLAG_OVERFLOW | FLAG_BAD_INPUT | FLAG_BAD_FORMAT | FLAG_DIV_ZERO

MAX_MAG_BITS = 62    # int_bits + frac_bits <= 62: |raw| <= 2^62, so a +- b of raws never wraps int64
INT64_MAX = 0x7FFFFFFFFFFFFFFF
_OFF = 128           # int_bits and frac_bits are stored with this offset in 8-bit fields
_FIELD_MIN = -127
_FIELD_MAX = 127
_SHIFT_CLAMP = 512   # |shift| beyond this cannot change any result (all raws have < 64 bits)


class FixedOverflowError(ArithmeticError):
    """A Python wrapper called without a status array hit an error flag (checked overflow, ...)."""


def _config_error():
    return ConfigError


def fmt_code(signed, int_bits: int, frac_bits: int) -> int:
    """Pack a format into the int64 code the njit ops take. Raises ConfigError if invalid."""
    problem = format_problem(signed, int_bits, frac_bits)
    if problem:
        raise _config_error()(problem)
    return (1 if signed else 0) | ((int_bits + _OFF) << 1) | ((frac_bits + _OFF) << 9)


def format_problem(signed, int_bits, frac_bits) -> str:
    """'' if (signed, int_bits, frac_bits) is a valid format, else a one-line reason."""
    if not isinstance(int_bits, (int, np.integer)) or not isinstance(frac_bits, (int, np.integer)):
        return f"int_bits and frac_bits must be integers, got {int_bits!r}, {frac_bits!r}"
    if signed not in (0, 1, True, False):
        return f"signed must be a bool, got {signed!r}"
    for nm, v in (("int_bits", int_bits), ("frac_bits", frac_bits)):
        if not _FIELD_MIN <= v <= _FIELD_MAX:
            return f"{nm} = {v} outside [{_FIELD_MIN}, {_FIELD_MAX}]"
    mag = int_bits + frac_bits
    if not 0 <= mag <= MAX_MAG_BITS:
        return f"int_bits + frac_bits = {mag} outside [0, {MAX_MAG_BITS}] (raw must fit int64 with headroom)"
    if int(bool(signed)) + mag < 1:
        return "total bits must be >= 1"
    return ""


def decode(code: int) -> tuple[int, int, int]:
    """(signed, int_bits, frac_bits) of a format code."""
    code = int(code)
    return code & 1, ((code >> 1) & 0xFF) - _OFF, ((code >> 9) & 0xFF) - _OFF


def _as_code(fmt) -> int:
    """Accept a Fmt-like object (with .code), a (signed, int, frac) tuple or a code."""
    if hasattr(fmt, "code"):
        return int(fmt.code)
    if isinstance(fmt, tuple):
        return fmt_code(*fmt)
    code = int(fmt)
    s, i, f = decode(code)
    if code < 0 or code >> 17 or format_problem(s, i, f):
        raise _config_error()(f"invalid format code {code}")
    return code


# --- njit core -----------------------------------------------------------------------------------
@njit(cache=True)
def _fsigned(code):
    return code & 1


@njit(cache=True)
def _fint(code):
    return ((code >> 1) & 0xFF) - _OFF


@njit(cache=True)
def ffrac(code):
    return ((code >> 9) & 0xFF) - _OFF


@njit(cache=True)
def fmag(code):
    return _fint(code) + ffrac(code)


@njit(cache=True)
def fvalid(code):
    if code < 0 or (code >> 17) != 0:
        return False
    m = fmag(code)
    return 0 <= m <= MAX_MAG_BITS and _fsigned(code) + m >= 1


@njit(cache=True)
def fhi(code):
    return (np.int64(1) << fmag(code)) - 1


@njit(cache=True)
def flo(code):
    if _fsigned(code) == 1:
        return -(np.int64(1) << fmag(code))
    return np.int64(0)


@njit(cache=True)
def clamp_in(r, code, status):
    """Operand must lie in its declared format; otherwise clamp (never wrap) and flag."""
    hi = fhi(code)
    lo = flo(code)
    if r > hi:
        status[0] |= FLAG_BAD_INPUT
        return hi
    if r < lo:
        status[0] |= FLAG_BAD_INPUT
        return lo
    return r


@njit(cache=True)
def _wrap(x, code):
    """x modulo 2^total_bits into the format's range; x may be any int64."""
    hi = fhi(code)
    if _fsigned(code) == 1:
        mask = (hi << 1) | 1  # 2^(m+1) - 1 <= 2^63 - 1: no 1 << 63 needed
    else:
        mask = hi
    v = x & mask
    if v > hi:
        v = (v - mask) - 1  # v - 2^n without forming 2^n (n may be 63)
    return v


@njit(cache=True)
def _overflow(x, code, ovf, status):
    """Apply the overflow mode to an in-grid value x (|x| <= 2^62 + 1)."""
    hi = fhi(code)
    lo = flo(code)
    if lo <= x <= hi:
        return x
    if ovf == OVF_WRAP:
        status[0] |= FLAG_WRAP
        return _wrap(x, code)
    if ovf == OVF_CHECKED:
        status[0] |= FLAG_OVERFLOW
    else:
        status[0] |= FLAG_SAT
    return hi if x > hi else lo


@njit(cache=True)
def _round_shift(r, d, rnd):
    """round_rnd(r / 2^d) for d >= 1, any size; requires |r| <= 2^62."""
    if d >= 64:
        # |r / 2^d| <= 2^62 / 2^64 = 1/4: no ties, nearest modes give 0.
        if rnd == RND_FLOOR and r < 0:
            return np.int64(-1)
        return np.int64(0)
    q = r >> d  # arithmetic: floor(r / 2^d)
    if d == 63:
        mask = INT64_MAX
    else:
        mask = (np.int64(1) << d) - 1
    rem = r & mask  # r - q 2^d, in [0, 2^d)
    half = np.int64(1) << (d - 1)
    inc = 0
    if rnd == RND_HALF_UP:
        inc = 1 if rem >= half else 0
    elif rnd == RND_HALF_EVEN:
        if rem > half or (rem == half and (q & 1) == 1):
            inc = 1
    elif rnd == RND_FLOOR:
        inc = 0
    elif rnd == RND_HALF_AWAY:
        # on a tie the value is q + 1/2, positive iff q >= 0
        if rem > half or (rem == half and q >= 0):
            inc = 1
    else:  # RND_ZERO
        if r < 0 and rem != 0:
            inc = 1
    return q + inc


@njit(cache=True)
def requant(r, d, ocode, rnd, ovf, status):
    """Quantise the exact value r * 2^-d onto the output grid, then apply ovf.

    d is (input frac bits) - (output frac bits), any size. Requires |r| <= 2^62 (every op's
    full-precision result does, by its format precondition).
    """
    if d > 0:
        return _overflow(_round_shift(r, d, rnd), ocode, ovf, status)
    if r == 0:
        return np.int64(0)
    k = -d
    hi = fhi(ocode)
    nlo = -flo(ocode)
    # r * 2^k in range <=> -floor(-lo / 2^k) <= r <= floor(hi / 2^k); hi, -lo <= 2^62 so any
    # k >= 63 leaves only r == 0 in range (handled above), and shifts stay below 64.
    if k >= 63:
        fits = False
    else:
        fits = -(nlo >> k) <= r <= (hi >> k)
    if fits:
        return r << k
    if ovf == OVF_WRAP:
        status[0] |= FLAG_WRAP
        n = _fsigned(ocode) + fmag(ocode)
        if k >= n:
            return np.int64(0)  # all surviving bits shifted past the word
        if _fsigned(ocode) == 1:
            mask = (hi << 1) | 1
        else:
            mask = hi
        # keep the low n-k bits before shifting so the shift itself cannot leave int64
        return _wrap((r & (mask >> k)) << k, ocode)
    if ovf == OVF_CHECKED:
        status[0] |= FLAG_OVERFLOW
    else:
        status[0] |= FLAG_SAT
    return hi if r > 0 else -nlo


@njit(cache=True)
def _modes_ok(rnd, ovf, status):
    if 0 <= rnd < N_RND and 0 <= ovf < N_OVF:
        return True
    status[0] |= FLAG_BAD_FORMAT
    return False


# --- public njit ops -------------------------------------------------------------------------------
@njit(cache=True)
def fx_resize(r, a_fmt, out_fmt, rnd, ovf, status):
    """Re-express raw r of format a_fmt in out_fmt."""
    if not (fvalid(a_fmt) and fvalid(out_fmt) and _modes_ok(rnd, ovf, status)):
        status[0] |= FLAG_BAD_FORMAT
        return np.int64(0)
    r = clamp_in(r, a_fmt, status)
    return requant(r, ffrac(a_fmt) - ffrac(out_fmt), out_fmt, rnd, ovf, status)


@njit(cache=True)
def _addsub(a, a_fmt, b, b_fmt, out_fmt, rnd, ovf, status, neg_b):
    if not (fvalid(a_fmt) and fvalid(b_fmt) and fvalid(out_fmt) and _modes_ok(rnd, ovf, status)):
        status[0] |= FLAG_BAD_FORMAT
        return np.int64(0)
    fa = ffrac(a_fmt)
    fb = ffrac(b_fmt)
    fm = max(fa, fb)
    # aligned operands must each have <= 61 magnitude bits so their sum has <= 62
    if fmag(a_fmt) + (fm - fa) > MAX_MAG_BITS - 1 or fmag(b_fmt) + (fm - fb) > MAX_MAG_BITS - 1:
        status[0] |= FLAG_BAD_FORMAT
        return np.int64(0)
    a = clamp_in(a, a_fmt, status) << (fm - fa)
    b = clamp_in(b, b_fmt, status) << (fm - fb)
    s = a - b if neg_b else a + b
    return requant(s, fm - ffrac(out_fmt), out_fmt, rnd, ovf, status)


@njit(cache=True)
def fx_add(a, a_fmt, b, b_fmt, out_fmt, rnd, ovf, status):
    """a + b, exact, then rounded/overflowed into out_fmt."""
    return _addsub(a, a_fmt, b, b_fmt, out_fmt, rnd, ovf, status, False)


@njit(cache=True)
def fx_sub(a, a_fmt, b, b_fmt, out_fmt, rnd, ovf, status):
    """a - b, exact, then rounded/overflowed into out_fmt."""
    return _addsub(a, a_fmt, b, b_fmt, out_fmt, rnd, ovf, status, True)


@njit(cache=True)
def fx_mul(a, a_fmt, b, b_fmt, out_fmt, rnd, ovf, status):
    """a * b, exact (needs mag(a) + mag(b) <= 62), then rounded/overflowed into out_fmt."""
    if not (fvalid(a_fmt) and fvalid(b_fmt) and fvalid(out_fmt) and _modes_ok(rnd, ovf, status)):
        status[0] |= FLAG_BAD_FORMAT
        return np.int64(0)
    if fmag(a_fmt) + fmag(b_fmt) > MAX_MAG_BITS:
        status[0] |= FLAG_BAD_FORMAT
        return np.int64(0)
    p = clamp_in(a, a_fmt, status) * clamp_in(b, b_fmt, status)
    return requant(p, ffrac(a_fmt) + ffrac(b_fmt) - ffrac(out_fmt), out_fmt, rnd, ovf, status)


@njit(cache=True)
def fx_neg(a, a_fmt, out_fmt, rnd, ovf, status):
    """-a into out_fmt (the negation itself is exact: |a| <= 2^62)."""
    if not (fvalid(a_fmt) and fvalid(out_fmt) and _modes_ok(rnd, ovf, status)):
        status[0] |= FLAG_BAD_FORMAT
        return np.int64(0)
    a = clamp_in(a, a_fmt, status)
    return requant(-a, ffrac(a_fmt) - ffrac(out_fmt), out_fmt, rnd, ovf, status)


@njit(cache=True)
def fx_abs(a, a_fmt, out_fmt, rnd, ovf, status):
    """|a| into out_fmt."""
    if not (fvalid(a_fmt) and fvalid(out_fmt) and _modes_ok(rnd, ovf, status)):
        status[0] |= FLAG_BAD_FORMAT
        return np.int64(0)
    a = clamp_in(a, a_fmt, status)
    if a < 0:
        a = -a
    return requant(a, ffrac(a_fmt) - ffrac(out_fmt), out_fmt, rnd, ovf, status)


@njit(cache=True)
def fx_shift(a, a_fmt, n, out_fmt, rnd, ovf, status):
    """a * 2^n (n > 0 left, n < 0 right, any size) into out_fmt."""
    if not (fvalid(a_fmt) and fvalid(out_fmt) and _modes_ok(rnd, ovf, status)):
        status[0] |= FLAG_BAD_FORMAT
        return np.int64(0)
    # beyond +-512 every result is already fixed (0, -1 or an overflow), so clamping n is exact
    # and keeps d = frac - n from overflowing for n near the int64 limits
    if n > _SHIFT_CLAMP:
        n = _SHIFT_CLAMP
    elif n < -_SHIFT_CLAMP:
        n = -_SHIFT_CLAMP
    a = clamp_in(a, a_fmt, status)
    return requant(a, ffrac(a_fmt) - n - ffrac(out_fmt), out_fmt, rnd, ovf, status)


@njit(cache=True)
def fx_to_float(r, a_fmt):
    """Value of raw r as float64 (for reports and the float side of comparisons)."""
    return float(r) * 2.0 ** (-ffrac(a_fmt))




# --- vector loops (for table building, tests and reports; not for the control step) --------------
@njit(cache=True)
def _resize_vec(r, a_fmt, out_fmt, rnd, ovf, status, out):
    for k in range(r.size):
        out[k] = fx_resize(r[k], a_fmt, out_fmt, rnd, ovf, status)


@njit(cache=True)
def _binary_vec(op, a, a_fmt, b, b_fmt, out_fmt, rnd, ovf, status, out):
    for k in range(a.size):
        if op == 0:
            out[k] = fx_add(a[k], a_fmt, b[k], b_fmt, out_fmt, rnd, ovf, status)
        elif op == 1:
            out[k] = fx_sub(a[k], a_fmt, b[k], b_fmt, out_fmt, rnd, ovf, status)
        else:
            out[k] = fx_mul(a[k], a_fmt, b[k], b_fmt, out_fmt, rnd, ovf, status)


@njit(cache=True)
def _unary_vec(op, a, a_fmt, n, out_fmt, rnd, ovf, status, out):
    for k in range(a.size):
        if op == 0:
            out[k] = fx_neg(a[k], a_fmt, out_fmt, rnd, ovf, status)
        elif op == 1:
            out[k] = fx_abs(a[k], a_fmt, out_fmt, rnd, ovf, status)
        else:
            out[k] = fx_shift(a[k], a_fmt, n[k], out_fmt, rnd, ovf, status)


# --- readable Python wrappers --------------------------------------------------------------------
def new_status() -> np.ndarray:
    """A zeroed status array for the njit ops (status[0] collects FLAG_* bits)."""
    return np.zeros(1, dtype=np.int64)


def flag_names(flags: int) -> list[str]:
    return [nm for bit, nm in FLAG_NAMES.items() if int(flags) & bit]


def _check_modes(rnd, ovf):
    if rnd not in RND_NAMES:
        raise _config_error()(f"rounding mode {rnd!r} not one of {sorted(RND_NAMES)} ({RND_NAMES})")
    if ovf not in OVF_NAMES:
        raise _config_error()(f"overflow mode {ovf!r} not one of {sorted(OVF_NAMES)} ({OVF_NAMES})")


def add_fits(a_fmt, b_fmt) -> bool:
    """True if fx_add/fx_sub of these formats is exact in int64 (the op's precondition)."""
    sa, ia, fa = decode(_as_code(a_fmt))
    sb, ib, fb = decode(_as_code(b_fmt))
    fm = max(fa, fb)
    return max(ia + fm, ib + fm) <= MAX_MAG_BITS - 1


def mul_fits(a_fmt, b_fmt) -> bool:
    """True if the full product of these formats fits int64: mag(a) + mag(b) <= 62."""
    _, ia, fa = decode(_as_code(a_fmt))
    _, ib, fb = decode(_as_code(b_fmt))
    return (ia + fa) + (ib + fb) <= MAX_MAG_BITS


def finish(status, own, result):
    if own and int(status[0]) & FLAGS_ERROR:
        raise FixedOverflowError(f"fixed-point op flagged {flag_names(int(status[0]))}")
    return result


def _arr(x):
    # a copy: broadcast views are read-only-ish and numba warns about them
    return np.array(x, dtype=np.int64, copy=True).ravel()


def resize(r, a_fmt, out_fmt, rnd=RND_HALF_UP, ovf=OVF_SAT, status=None):
    """fx_resize with Fmt objects; r a Python int or an integer array."""
    _check_modes(rnd, ovf)
    a, o = _as_code(a_fmt), _as_code(out_fmt)
    own = status is None
    st = new_status() if own else status
    if np.ndim(r) == 0:
        return finish(st, own, int(fx_resize(int(r), a, o, rnd, ovf, st)))
    x = _arr(r)
    out = np.empty_like(x)
    _resize_vec(x, a, o, rnd, ovf, st, out)
    return finish(st, own, out.reshape(np.shape(r)))


def _binary(op, a, a_fmt, b, b_fmt, out_fmt, rnd, ovf, status):
    _check_modes(rnd, ovf)
    ca, cb, co = _as_code(a_fmt), _as_code(b_fmt), _as_code(out_fmt)
    fits = mul_fits(ca, cb) if op == 2 else add_fits(ca, cb)
    if not fits:
        what = "product" if op == 2 else "sum"
        raise _config_error()(f"full-precision {what} of formats {decode(ca)} and {decode(cb)} "
                              f"exceeds {MAX_MAG_BITS} magnitude bits (int64)")
    own = status is None
    st = new_status() if own else status
    if np.ndim(a) == 0 and np.ndim(b) == 0:
        f = (fx_add, fx_sub, fx_mul)[op]
        return finish(st, own, int(f(int(a), ca, int(b), cb, co, rnd, ovf, st)))
    xa, xb = np.broadcast_arrays(np.asarray(a, dtype=np.int64), np.asarray(b, dtype=np.int64))
    shape = xa.shape
    xa, xb = _arr(xa), _arr(xb)
    out = np.empty_like(xa)
    _binary_vec(op, xa, ca, xb, cb, co, rnd, ovf, st, out)
    return finish(st, own, out.reshape(shape))


def add(a, a_fmt, b, b_fmt, out_fmt, rnd=RND_HALF_UP, ovf=OVF_SAT, status=None):
    return _binary(0, a, a_fmt, b, b_fmt, out_fmt, rnd, ovf, status)


def sub(a, a_fmt, b, b_fmt, out_fmt, rnd=RND_HALF_UP, ovf=OVF_SAT, status=None):
    return _binary(1, a, a_fmt, b, b_fmt, out_fmt, rnd, ovf, status)


def mul(a, a_fmt, b, b_fmt, out_fmt, rnd=RND_HALF_UP, ovf=OVF_SAT, status=None):
    return _binary(2, a, a_fmt, b, b_fmt, out_fmt, rnd, ovf, status)


def _unary(op, a, a_fmt, n, out_fmt, rnd, ovf, status):
    _check_modes(rnd, ovf)
    ca, co = _as_code(a_fmt), _as_code(out_fmt)
    own = status is None
    st = new_status() if own else status
    if np.ndim(a) == 0 and np.ndim(n) == 0:
        if op == 0:
            v = fx_neg(int(a), ca, co, rnd, ovf, st)
        elif op == 1:
            v = fx_abs(int(a), ca, co, rnd, ovf, st)
        else:
            v = fx_shift(int(a), ca, int(n), co, rnd, ovf, st)
        return finish(st, own, int(v))
    xa, xn = np.broadcast_arrays(np.asarray(a, dtype=np.int64), np.asarray(n, dtype=np.int64))
    shape = xa.shape
    xa, xn = _arr(xa), _arr(xn)
    out = np.empty_like(xa)
    _unary_vec(op, xa, ca, xn, co, rnd, ovf, st, out)
    return finish(st, own, out.reshape(shape))


def neg(a, a_fmt, out_fmt, rnd=RND_HALF_UP, ovf=OVF_SAT, status=None):
    return _unary(0, a, a_fmt, 0, out_fmt, rnd, ovf, status)


def absolute(a, a_fmt, out_fmt, rnd=RND_HALF_UP, ovf=OVF_SAT, status=None):
    return _unary(1, a, a_fmt, 0, out_fmt, rnd, ovf, status)


def shift(a, a_fmt, n, out_fmt, rnd=RND_HALF_UP, ovf=OVF_SAT, status=None):
    return _unary(2, a, a_fmt, n, out_fmt, rnd, ovf, status)


def to_float(r, a_fmt):
    """Raw -> float64 (exact when |r| < 2^53). Scalars or arrays."""
    _, _, f = decode(_as_code(a_fmt))
    if np.ndim(r) == 0:
        return math.ldexp(float(int(r)), -f)
    return np.ldexp(np.asarray(r, dtype=np.int64).astype(np.float64), -f)


def quantize_exact(value, a_fmt, rnd=RND_HALF_UP, ovf=OVF_SAT) -> tuple[int, int]:
    """Exact quantisation of a float/int/Fraction into a_fmt: (raw, flags).

    For building constants and tables outside the step; the value is taken exactly (a float64 is
    converted to its exact binary fraction), so the result is the same bit pattern the njit ops
    would give for the same rational input.
    """
    _check_modes(rnd, ovf)
    s, i, f = decode(_as_code(a_fmt))
    if isinstance(value, float) and not math.isfinite(value):
        raise _config_error()(f"cannot quantise non-finite value {value!r}")
    if isinstance(value, float):
        # a float64 is n / 2^k exactly: t = n 2^(f - k), its floor and the remainder's comparison
        # with 1/2 in integers (the same values as the Fraction path, ~20x faster: table builds)
        n, d = value.as_integer_ratio()
        sh = (d.bit_length() - 1) - f
        if sh <= 0:
            fl, cmp, nonzero = n << -sh, -1, False
        else:
            fl = n >> sh
            r = n - (fl << sh)          # rem = r / 2^sh in [0, 1)
            h = 1 << (sh - 1)
            cmp, nonzero = (r > h) - (r < h), r != 0
        positive, negative = n > 0, n < 0
    else:
        t = Fraction(value) * (Fraction(2) ** f)
        fl = math.floor(t)
        rem = t - fl
        half = Fraction(1, 2)
        cmp, nonzero = (rem > half) - (rem < half), rem != 0
        positive, negative = t > 0, t < 0
    if rnd == RND_HALF_UP:
        x = fl + (1 if cmp >= 0 else 0)
    elif rnd == RND_HALF_EVEN:
        x = fl + (1 if cmp > 0 or (cmp == 0 and fl % 2 == 1) else 0)
    elif rnd == RND_FLOOR:
        x = fl
    elif rnd == RND_HALF_AWAY:
        x = fl + (1 if cmp > 0 or (cmp == 0 and positive) else 0)
    else:
        x = fl + (1 if (negative and nonzero) else 0)
    m = i + f
    lo = -(1 << m) if s else 0
    hi = (1 << m) - 1
    if lo <= x <= hi:
        return int(x), 0
    if ovf == OVF_WRAP:
        n = s + m
        x = (x - lo) % (1 << n) + lo
        return int(x), FLAG_WRAP
    return int(hi if x > hi else lo), (FLAG_OVERFLOW if ovf == OVF_CHECKED else FLAG_SAT)


def quantize_exact_array(values, a_fmt, rnd=RND_HALF_UP, ovf=OVF_CHECKED) -> tuple[np.ndarray, np.ndarray]:
    """quantize_exact of each float64 of `values` (flattened): (raws, flags) int64 arrays, element
    for element the same as quantize_exact(float(v), a_fmt, rnd, ovf).

    Vectorised for round half up, checked (the GL weight tables, ~2500 a build): with f >= 0 the
    scale t = v 2^f is exact (a power of two), and for |t| < 2^52 so is t + 1/2 (its ulp is at most
    1/2), hence floor(t + 1/2) = floor(t) + (frac(t) >= 1/2) is quantize_exact's RND_HALF_UP result
    exactly; a value outside its format saturates with FLAG_OVERFLOW as there. Any other mode, a
    non-finite value, f < 0 or an element with |t| >= 2^52: quantize_exact one by one."""
    v = np.asarray(values, dtype=np.float64).ravel()
    s, i, f = decode(_as_code(a_fmt))
    if rnd == RND_HALF_UP and ovf == OVF_CHECKED and f >= 0 and bool(np.all(np.isfinite(v))):
        t = np.ldexp(v, f)
        if bool(np.all(np.abs(t) < 2.0 ** 52)):
            raw = np.floor(t + 0.5).astype(np.int64)
            m = i + f
            lo = -(1 << m) if s else 0
            hi = (1 << m) - 1
            flags = np.zeros(v.size, dtype=np.int64)
            if m < 63:
                above, below = raw > hi, raw < lo
                raw[above] = hi
                raw[below] = lo
                flags[above | below] = FLAG_OVERFLOW
            return raw, flags
    out = [quantize_exact(float(x), a_fmt, rnd, ovf) for x in v]
    return (np.array([r for r, _ in out], dtype=np.int64).reshape(v.shape),
            np.array([fl for _, fl in out], dtype=np.int64).reshape(v.shape))


def fx_from_float(x, a_fmt, rnd=RND_HALF_UP, ovf=OVF_CHECKED) -> int:
    """Constant builder: float -> raw. Defaults to checked, so an unrepresentable constant raises."""
    raw, flags = quantize_exact(x, a_fmt, rnd, ovf)
    if flags & FLAGS_ERROR:
        raise _config_error()(f"constant {x!r} does not fit format {decode(_as_code(a_fmt))}")
    return raw


def from_float_array(xs, a_fmt, rnd=RND_HALF_UP, ovf=OVF_CHECKED) -> np.ndarray:
    """Table builder: float array -> raw int64 array, exact per element (like fx_from_float)."""
    flat = np.asarray(xs, dtype=np.float64)
    out = np.array([fx_from_float(float(v), a_fmt, rnd, ovf) for v in flat.ravel()], dtype=np.int64)
    return out.reshape(flat.shape)
