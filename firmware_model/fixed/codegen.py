"""Generator of ``firmware_model/fixed/step_gen.py``: the fixed-point step specialised for one format
table (issue 13, "Speed"; docs/performance.md, "The fixed-point step").

The generic kernels (``controller.fixed_step``, ``force_loop.fixed_force_step`` and their stage
functions) take the formats as run-time codes, so every op decodes and validates three codes per
call (~12 ns an op, ~1000 ops a step). This generator reads those kernels' own source (``ast``),
evaluates every format argument against the table (``fc[F_X]`` -> the code of signal x) and
replaces each call of a generic op (``fx_mul`` .. ``fx_to_float``, ``gauss_mu``, ``recip``,
``sqrt_fx``, ``gl_mac_pair``) by a call of an op written for its formats: limits and shift counts
as literals, the format validity and the int64 preconditions proven here once (a table that breaks
one, or needs a shift >= 64, is refused with a one-line ConfigError), the overflow test left out on
a side that the operand ranges prove unreachable, the operand clamp left out where the operand is
an op result of that same format (on every path to the op). Everything else -- control flow, the
order of the ops, the saturation counters, the writes of internals and state -- is the generic
kernel's own text, so the generated step is the generic one with each op replaced by its
specialisation; each specialised op has the generic op's semantics (exact result, round with rnd,
then ovf, flags ORed into status[0]), which tests/test_fixed_gen.py checks op by op and on whole
traces. Finally every stage and op is inlined in the source (``Inliner``) into one flat function
per step (``ENTRY_FUNCTIONS``): numba's own inlining refcounts every array argument per call site.
The GL pairs (a vectorised common case, ``OpWriter._gl_pair_fast``) are inlined the same way and
also kept as functions of their own (``INLINED_AND_KEPT``: what tests/test_fixed_gen.py runs against
lut.gl_mac_pair; the step's copy is the same source, its locals renamed); the entry functions and
the pairs are compiled without numba's reference counting (``NJIT_STEP``). Every branch that records
a flag or a saturation count is hinted cold (``mark_cold_branches``, ``hints.unlikely``), so LLVM
keeps the hot path a straight run of not-taken branches. The loops of ``INTERLEAVED_LOOPS`` (the
fuzzy basis's four inputs) are interleaved once ``check_independent`` has proven their iterations
independent: four dependency chains side by side for the out-of-order core. (The kernel's own
corner loop is split into stage groups -- force_loop.fixed_force_step -- for the same reason.)

Why the kernel and not hdl_ref's op list (``hdl_ref.top.program``, ``force_program.program``):
that IR is a dataflow for the RTL scheduler (the model's branches computed on both sides and
muxed, no internals or state layout), so a step emitted from it would do more work and need a
second, hand-kept mapping onto the model's arrays; the kernel's source already is the step.

A helper (a stage function) that takes format *indices* as arguments (``force_loop.fade``) is
cloned per call site with those arguments bound. A ``for v in range(n)`` loop whose formats
depend on ``v`` is unrolled (with today's table none is: the four fuzzy inputs share one format).
The generated module imports only numpy, numba and firmware_model modules that do not import the
kernels (no import cycle), and records the format codes and the table-derived constants it was
generated for: ``step_gen.matches`` is how a controller decides to use it (the generic step
otherwise).

Regenerate: ``python -m firmware_model.fixed.codegen`` (tests/test_fixed_gen.py checks the
checked-in file is current, byte for byte).
"""

from __future__ import annotations

import ast
import copy
import hashlib
import inspect
import math
import re
from pathlib import Path

import numpy as np

from afsmc_common import ConfigError
from firmware_model.fixed import controller as _ctl_mod
from firmware_model.fixed import force_loop as _force_mod
from firmware_model.fixed import force_tables, hints, lut, ops, tables
from firmware_model.fixed.formats import DEFAULT_TABLE, FormatTable, load_table

OUT_PATH = Path(__file__).with_name("step_gen.py")
INT64_MAX = (1 << 63) - 1

#: kernel functions copied (specialised) into the generated module, in order, per source module
KERNEL_FUNCTIONS = (
    (_ctl_mod, ("_sat", "xi_sq", "sliding_surface", "desired_force", "phi_update", "force_error", "fopid",
                "fuzzy_basis", "afsmc_outer", "fixed_step", "quantise_inputs", "diag_from_internals",
                "fixed_sample")),
    (_force_mod, ("fade", "equivalent", "predict", "trim", "flow_demand", "valve_inversion", "spool_command",
                  "adapt_kff", "inner_head", "inner_tail", "fixed_inner", "fixed_force_step", "quantise_full",
                  "force_diag", "fixed_force_sample")),
)
#: the functions the generated module defines (each a flat function: everything it calls inlined)
ENTRY_FUNCTIONS = ("fixed_step", "quantise_inputs", "diag_from_internals", "fixed_sample",
                   "fixed_force_step", "quantise_full", "force_diag", "fixed_force_sample")
#: name of the format-code array -> (index names module, format names) of the kernels
CODE_ARRAYS = {"fc": tables.FMT_NAMES, "ffc": force_tables.FFMT_NAMES}
#: modules the generated code may import names from (none imports controller or force_loop)
IMPORT_FROM = ("firmware_model.fixed.tables", "firmware_model.fixed.force_tables", "firmware_model.fixed.lut",
               "firmware_model.fixed.ops", "firmware_model.fixed.hints", "firmware_model.force_loop",
               "firmware_model.reference")
BUILTINS = {"range", "float", "int", "min", "max", "abs", "True", "False", "None"}
#: the decorator of every generated function numba compiles on its own (the entry functions and
#: the GL pairs): without numba's reference counting (NRT). The steps allocate nothing (a function
#: that did would not compile so), so NRT's only work in them was an atomic incref/decref of each
#: array argument and view per call: ~0.2 us of the force step's ~1.7 us, ~0.3 us more with the
#: float boundary (docs/performance.md, "The fixed-point step"). Their callers keep NRT.
NJIT_STEP = "njit(cache=True, _nrt=False)"
#: op name prefixes whose ops are inlined into the entry functions *and* written as functions of
#: their own: the GL pairs. As calls (four a step) they cost the calling convention -- ~30 array
#: fields pushed per call -- about 35 ns of the 4-corner step (docs/performance.md, "The fixed-point
#: step", twelfth session); the kept function is what the op test compiles and runs.
INLINED_AND_KEPT = ("glpair_",)


def _fmt(code: int):
    s, i, f = ops.decode(code)
    lo = -(1 << (i + f)) if s else 0
    hi = (1 << (i + f)) - 1
    return s, i, f, lo, hi


def _fname(code: int) -> str:
    s, i, f = ops.decode(code)
    return f"{'s' if s else 'u'}{i}_{f}".replace("-", "m")


def visit_statements(visitor: ast.NodeTransformer, stmts: list) -> list:
    """A statement list through `visitor`, each statement replaced by what its visit returns (a
    node, or a list of nodes spliced in)."""
    out = []
    for st in stmts:
        r = visitor.visit(st)
        out += r if isinstance(r, list) else [r]
    return out


def _refuse(what: str):
    raise ConfigError(f"step generator: {what}")


class OpWriter:
    """Specialised ops, each written once (by name) as njit source text."""

    RND_SUFFIX = {ops.RND_HALF_UP: "", ops.RND_HALF_EVEN: "_he", ops.RND_FLOOR: "_fl", ops.RND_HALF_AWAY: "_ha",
                  ops.RND_ZERO: "_rz"}
    OVF_SUFFIX = {ops.OVF_CHECKED: "", ops.OVF_SAT: "_sat"}

    def __init__(self):
        self.defs: dict[str, str] = {}
        #: op name -> the format its result is proven to lie in (requant clamps every result into it)
        self.out_code: dict[str, int] = {}
        #: op name -> (generic op, its format codes and modes, which operands are proven in range):
        #: what tests/test_fixed_gen.py checks each written op against
        self.meta: dict[str, tuple] = {}
        #: glpair op name -> (its format codes e, w_a, w_b, out_a, out_b; acc_bits, rnd, ovf): what
        #: tests/test_fixed_gen.py checks each against lut.gl_mac_pair (compiled: it reads arrays)
        self.gl_meta: dict[str, tuple] = {}

    # -- pieces --------------------------------------------------------------------------------
    @staticmethod
    def _modes(rnd, ovf):
        if rnd not in ops.RND_NAMES:
            _refuse(f"rounding mode {rnd!r} not one of {sorted(ops.RND_NAMES)}")
        if ovf == ops.OVF_WRAP:
            _refuse("OVF_WRAP is not specialised (the step never wraps)")
        if ovf not in ops.OVF_NAMES:
            _refuse(f"overflow mode {ovf!r} not one of {sorted(ops.OVF_NAMES)}")

    def _suffix(self, rnd, ovf):
        return self.RND_SUFFIX[rnd] + self.OVF_SUFFIX[ovf]

    @staticmethod
    def _clamp(var, code, proven=False, ind="    "):
        """ops.clamp_in; nothing when the operand is proven in its format (an op result of that format)."""
        if proven:
            return []
        _, _, _, lo, hi = _fmt(code)
        return [f"{ind}if {var} > {hi}:", f"{ind}    status[0] |= FLAG_BAD_INPUT", f"{ind}    {var} = {hi}",
                f"{ind}elif {var} < {lo}:", f"{ind}    status[0] |= FLAG_BAD_INPUT", f"{ind}    {var} = {lo}"]

    @staticmethod
    def _saturate(var, ovf, sides, ind):
        """Lines clamping var with ops._overflow's flag (FLAG_SAT, or FLAG_OVERFLOW for CHECKED):
        `sides` is a list of (test, value): where var's test holds it becomes value. One if/elif
        chain, left open so that a caller can end it with an else."""
        flag = "FLAG_OVERFLOW" if ovf == ops.OVF_CHECKED else "FLAG_SAT"
        out = []
        for n, (test, value) in enumerate(sides):
            out += [f"{ind}{'if' if n == 0 else 'elif'} {test}:", f"{ind}    status[0] |= {flag}", f"{ind}    {var} = {value}"]
        return out

    def _limit(self, var, code, ovf, vmin, vmax, ind="    "):
        """ops._overflow for ovf in (SAT, CHECKED): clamp to the output range with the flag; a side
        the bounds [vmin, vmax] of var prove unreachable is left out."""
        _, _, _, lo, hi = _fmt(code)
        sides = ([(f"{var} > {hi}", hi)] if vmax > hi else []) + ([(f"{var} < {lo}", lo)] if vmin < lo else [])
        return self._saturate(var, ovf, sides, ind)

    def _requant(self, var, d, code, rnd, ovf, vmin, vmax, ind="    "):
        """ops.requant(var, d, code, rnd, ovf) for a literal d; var in [vmin, vmax] (|var| <= 2^62).
        Leaves the result in var; returns the lines."""
        if not (-(1 << 62) <= vmin <= vmax <= (1 << 62)):
            _refuse(f"intermediate range [{vmin}, {vmax}] exceeds 2^62")
        _, _, _, lo, hi = _fmt(code)
        if d > 0:
            if d >= 64:
                _refuse(f"right shift by {d} >= 64 bits")
            lines = self._round(var, d, rnd, vmin, vmax, ind)
            q_lo, q_hi = vmin >> d, (vmax >> d) + 1
            if rnd == ops.RND_FLOOR:
                q_hi -= 1
            return lines + self._limit(var, code, ovf, q_lo, q_hi, ind)
        k = -d
        if k >= 63:
            _refuse(f"left shift by {k} >= 63 bits")
        if k == 0:
            return self._limit(var, code, ovf, vmin, vmax, ind)
        up, dn = hi >> k, -((-lo) >> k)
        sides = ([(f"{var} > {up}", hi)] if vmax > up else []) + ([(f"{var} < {dn}", lo)] if vmin < dn else [])
        if not sides:
            return [f"{ind}{var} = {var} << {k}"]
        return self._saturate(var, ovf, sides, ind) + [f"{ind}else:", f"{ind}    {var} = {var} << {k}"]

    @staticmethod
    def isqrt_lines(var, d, n_max, ind="    "):
        """r, rem = lut.isqrt_rem(var << d) for 0 <= var << d <= n_max, its restoring loop started at
        b0, the highest power of 4 <= n_max, instead of searched down from 2^60 (a loop of ~10
        steps, ~15 ns of the 4-corner step): the same bits. isqrt_rem's main loop starts at B(n), the
        highest power of 4 <= n (n = 0: no step, r = rem = 0); every step from b0 >= B(n) down to
        4 B(n) meets r = 0 and t = bit > n (n < 4 B(n) <= bit), so it only shifts r = 0 and bit:
        the state at bit = B(n) is isqrt_rem's, and both end at bit = 0 (tests/test_fixed_gen.py,
        the sqrt ops against lut.sqrt_fx at the format's extremes)."""
        if not 1 <= n_max < 1 << 62:
            _refuse(f"sqrt: radicand bound {n_max} outside [1, 2^62)")
        k = (n_max.bit_length() - 1) // 2  # b0 = 4^k
        n0 = f"{var} << {d}" if d else var
        return [f"{ind}rem = {n0}", f"{ind}r = 0", f"{ind}bit_ = {1 << (2 * k)}",
                f"{ind}for _ in range({k + 1}):", f"{ind}    t_ = r + bit_", f"{ind}    if rem >= t_:",
                f"{ind}        rem -= t_", f"{ind}        r = (r >> 1) + bit_", f"{ind}    else:",
                f"{ind}        r >>= 1", f"{ind}    bit_ >>= 2"]

    @staticmethod
    def _round(var, d, rnd, vmin, vmax, ind):
        """ops._round_shift(var, d, rnd) for 1 <= d <= 63."""
        half = 1 << (d - 1)
        mask = INT64_MAX if d == 63 else (1 << d) - 1
        if rnd == ops.RND_FLOOR:
            return [f"{ind}{var} = {var} >> {d}"]
        if rnd == ops.RND_HALF_UP and vmax + half <= INT64_MAX:
            # floor(r / 2^d) + (rem >= half) == floor((r + half) / 2^d): one add, one shift
            return [f"{ind}{var} = ({var} + {half}) >> {d}"]
        lines = [f"{ind}q_ = {var} >> {d}", f"{ind}rem_ = {var} & {mask}"]
        if rnd == ops.RND_HALF_UP:
            cond = f"rem_ >= {half}"
        elif rnd == ops.RND_HALF_EVEN:
            cond = f"rem_ > {half} or (rem_ == {half} and (q_ & 1) == 1)"
        elif rnd == ops.RND_HALF_AWAY:
            cond = f"rem_ > {half} or (rem_ == {half} and q_ >= 0)"
        else:  # RND_ZERO
            cond = f"{var} < 0 and rem_ != 0"
        return lines + [f"{ind}{var} = q_ + 1 if {cond} else q_"]

    def _requant_runtime(self, var, dvar, dmin, dmax, code, rnd, ovf, ind="    "):
        """ops.requant with a run-time d in [dmin, dmax] (recip's exponent): both branches, shift
        counts proven in range here."""
        if dmax >= 63 or dmin <= -63:
            _refuse(f"run-time shift range [{dmin}, {dmax}] reaches 63 bits")
        _, _, _, lo, hi = _fmt(code)
        i2 = ind + "    "
        lines = [f"{ind}if {dvar} > 0:", f"{i2}q_ = {var} >> {dvar}", f"{i2}rem_ = {var} & ((1 << {dvar}) - 1)",
                 f"{i2}half_ = 1 << ({dvar} - 1)"]
        if rnd == ops.RND_HALF_UP:
            cond = "rem_ >= half_"
        elif rnd == ops.RND_HALF_EVEN:
            cond = "rem_ > half_ or (rem_ == half_ and (q_ & 1) == 1)"
        elif rnd == ops.RND_FLOOR:
            cond = "False"
        elif rnd == ops.RND_HALF_AWAY:
            cond = "rem_ > half_ or (rem_ == half_ and q_ >= 0)"
        else:
            cond = f"{var} < 0 and rem_ != 0"
        lines += [f"{i2}{var} = q_ + 1 if {cond} else q_"]
        lines += self._limit(var, code, ovf, -(1 << 62), 1 << 62, i2)
        lines += [f"{ind}else:", f"{i2}k_ = -{dvar}"]
        lines += self._saturate(var, ovf, [(f"{var} > ({hi} >> k_)", hi), (f"{var} < -({-lo} >> k_)", lo)], i2)
        lines += [f"{i2}else:", f"{i2}    {var} = {var} << k_"]
        return lines

    def _add(self, name, args, body, inline=True):
        if name not in self.defs:
            deco = '@njit(cache=True, inline="always")' if inline else f"@{NJIT_STEP}"
            self.defs[name] = "\n".join([deco, f"def {name}({', '.join(args)}):"] + body)
        return name

    # -- the ops -------------------------------------------------------------------------------
    @staticmethod
    def _proof(proven):
        return "" if not any(proven) else "_p" + "".join("1" if p else "0" for p in proven)

    def resize(self, a, o, rnd, ovf, kind="resize", proven=(False,)):
        """fx_resize / fx_neg / fx_abs."""
        self._modes(rnd, ovf)
        name = f"{kind}_{_fname(a)}_{_fname(o)}{self._suffix(rnd, ovf)}{self._proof(proven)}"
        self.out_code[name] = o
        self.meta[name] = ("fx_" + kind, (a, o), rnd, ovf, proven)
        _, _, fa, lo, hi = _fmt(a)
        _, _, fo, _, _ = _fmt(o)
        body = self._clamp("r", a, proven[0])
        vmin, vmax = lo, hi
        if kind == "neg":
            body.append("    r = -r")
            vmin, vmax = -hi, -lo
        elif kind == "abs":
            body.append("    if r < 0:\n        r = -r")
            vmin, vmax = max(0, lo), max(hi, -lo)
        body += self._requant("r", fa - fo, o, rnd, ovf, vmin, vmax) + ["    return r"]
        return self._add(name, ("r", "status"), body)

    def addsub(self, a, b, o, rnd, ovf, sub, proven=(False, False)):
        self._modes(rnd, ovf)
        name = f"{'sub' if sub else 'add'}_{_fname(a)}_{_fname(b)}_{_fname(o)}{self._suffix(rnd, ovf)}{self._proof(proven)}"
        self.out_code[name] = o
        self.meta[name] = ("fx_sub" if sub else "fx_add", (a, b, o), rnd, ovf, proven)
        _, ia, fa, alo, ahi = _fmt(a)
        _, ib, fb, blo, bhi = _fmt(b)
        fo = _fmt(o)[2]
        fm = max(fa, fb)
        if (ia + fa) + (fm - fa) > ops.MAX_MAG_BITS - 1 or (ib + fb) + (fm - fb) > ops.MAX_MAG_BITS - 1:
            _refuse(f"aligned sum of {_fname(a)} and {_fname(b)} exceeds {ops.MAX_MAG_BITS} magnitude bits")
        sa, sb = fm - fa, fm - fb
        body = self._clamp("a", a, proven[0]) + self._clamp("b", b, proven[1])
        ea = f"(a << {sa})" if sa else "a"
        eb = f"(b << {sb})" if sb else "b"
        body.append(f"    s = {ea} {'-' if sub else '+'} {eb}")
        alo, ahi, blo, bhi = alo << sa, ahi << sa, blo << sb, bhi << sb
        vmin, vmax = (alo - bhi, ahi - blo) if sub else (alo + blo, ahi + bhi)
        body += self._requant("s", fm - fo, o, rnd, ovf, vmin, vmax) + ["    return s"]
        return self._add(name, ("a", "b", "status"), body)

    def mul(self, a, b, o, rnd, ovf, proven=(False, False)):
        self._modes(rnd, ovf)
        name = f"mul_{_fname(a)}_{_fname(b)}_{_fname(o)}{self._suffix(rnd, ovf)}{self._proof(proven)}"
        self.out_code[name] = o
        self.meta[name] = ("fx_mul", (a, b, o), rnd, ovf, proven)
        _, ia, fa, alo, ahi = _fmt(a)
        _, ib, fb, blo, bhi = _fmt(b)
        fo = _fmt(o)[2]
        if (ia + fa) + (ib + fb) > ops.MAX_MAG_BITS:
            _refuse(f"product of {_fname(a)} and {_fname(b)} exceeds {ops.MAX_MAG_BITS} magnitude bits")
        body = self._clamp("a", a, proven[0]) + self._clamp("b", b, proven[1]) + ["    p = a * b"]
        corners = [x * y for x in (alo, ahi) for y in (blo, bhi)]
        body += self._requant("p", fa + fb - fo, o, rnd, ovf, min(corners), max(corners)) + ["    return p"]
        return self._add(name, ("a", "b", "status"), body)

    def to_float(self, a):
        f = _fmt(a)[2]
        scale = 2.0 ** (-f)  # a power of two: exact, and the same double fx_to_float forms
        return self._add(f"tofloat_{_fname(a)}", ("r",), [f"    return float(r) * {scale!r}"])

    def gauss(self, x, w, shift, proven=(False,)):
        _, ix, fx, _, _ = _fmt(x)
        sw, iw, fw, _, _ = _fmt(w)
        if sw:
            _refuse("gauss: 1/w format must be unsigned")
        if not 0 <= shift <= 62:
            _refuse(f"gauss: shift {shift} outside [0, 62]")
        if (ix + fx) + 1 + (iw + fw) > ops.MAX_MAG_BITS:
            _refuse("gauss: |x - c| (1/w) does not fit int64")
        name = f"gauss_{_fname(x)}_{_fname(w)}_{shift}{self._proof(proven)}"
        self.meta[name] = ("gauss_mu", (x, w), shift, None, proven)
        body = self._clamp("x", x, proven[0]) + self._clamp("c", x) + self._clamp("inv_w", w)
        body += ["    dx = x - c", "    if dx < 0:", "        dx = -dx", "    dr = dx * inv_w",
                 f"    i = dr >> {shift}", "    if i >= table.size - 1:", "        return 0", "    t0 = table[i]"]
        if shift == 0:
            body += ["    return t0"]
        else:
            body += [f"    t = dr - (i << {shift})",
                     f"    return t0 + (((table[i + 1] - t0) * t + {1 << (shift - 1)}) >> {shift})"]
        return self._add(name, ("x", "c", "inv_w", "table", "status"), body)

    def recip(self, x, o, iterations, rnd, ovf, proven=(False,)):
        self._modes(rnd, ovf)
        _, ix, fx, _, _ = _fmt(x)
        fo = _fmt(o)[2]
        _, _, _, _, ohi = _fmt(o)
        mag = ix + fx
        if mag + 1 > ops.MAX_MAG_BITS:
            _refuse(f"recip: operand {_fname(x)} too wide")
        if not 0 <= iterations <= 4:
            _refuse(f"recip: iterations {iterations} outside [0, 4]")
        P, Q = lut.RECIP_P, lut.RECIP_Q
        name = f"recip_{_fname(x)}_{_fname(o)}_{iterations}{self._suffix(rnd, ovf)}{self._proof(proven)}"
        self.out_code[name] = o
        self.meta[name] = ("recip", (x, o), rnd, ovf, proven, iterations)
        body = self._clamp("x", x, proven[0])
        body += ["    if x == 0:", "        status[0] |= FLAG_DIV_ZERO", f"        return {ohi}",
                 "    a = -x if x < 0 else x", "    L = bit_length(a)",
                 f"    if L <= {P}:", f"        m = a << ({P} - L)", "    else:", f"        m = a >> (L - {P})",
                 "    s = bit_length(seed.size) - 1", f"    y = seed[(m >> ({P - 1} - s)) - (1 << s)]"]
        for _ in range(iterations):
            body += [f"    e = {1 << (P + Q + 1)} - m * y", f"    e = (e + {1 << (P - 1)}) >> {P}",
                     f"    y = (y * e + {1 << (Q - 1)}) >> {Q}"]
        body += ["    if x < 0:", "        y = -y", f"    d = L + {Q - fx - fo}"]
        # L = bit_length(|x|) in [1, mag + 1]
        body += self._requant_runtime("y", "d", 1 + Q - fx - fo, mag + 1 + Q - fx - fo, o, rnd, ovf)
        body += ["    return y"]
        return self._add(name, ("x", "seed", "status"), body)

    def sqrt(self, x, o, rnd, ovf, proven=(False,)):
        self._modes(rnd, ovf)
        _, ix, fx, _, _ = _fmt(x)
        fo = _fmt(o)[2]
        d = 2 * fo - fx
        if d < 0 or (ix + fx) + d > ops.MAX_MAG_BITS:
            _refuse(f"sqrt: {_fname(x)} -> {_fname(o)} needs 2 out.frac >= x.frac and x 2^d < 2^62")
        name = f"sqrt_{_fname(x)}_{_fname(o)}{self._suffix(rnd, ovf)}{self._proof(proven)}"
        self.out_code[name] = o
        self.meta[name] = ("sqrt_fx", (x, o), rnd, ovf, proven)
        body = self._clamp("x", x, proven[0])
        body += ["    if x < 0:", "        status[0] |= FLAG_BAD_INPUT", "        x = 0"]
        body += self.isqrt_lines("x", d, ((1 << (ix + fx)) - 1) << d)
        if rnd not in (ops.RND_FLOOR, ops.RND_ZERO):
            body += ["    if rem > r:", "        r += 1"]
        rmax = math.isqrt(((1 << (ix + fx)) - 1) << d) + 1
        body += self._requant("r", 0, o, rnd, ovf, 0, rmax) + ["    return r"]
        return self._add(name, ("x", "status"), body)

    @staticmethod
    def _gl_pair_fast(e, wa, wb, acc_hi):
        """The pair's common case as a loop LLVM vectorises (its 4 calls were ~0.5 of the ~2 us step):
        when every operand lies in its format, the clamps are the identity and no flag is set;
        when L max|e| max|w| <= acc_hi, no partial sum can leave the accumulator (so neither the
        magnitude sums nor gl_partial_sum_leaves are needed); and when the formats are signed
        of <= 31 magnitude bits, the operands are exact as int32 and their products (< 2^62) as
        int64 (LLVM's vpmuldq). The loop forms the sums and, alongside, the OR of x ^ (x >> 63)
        (= |x| or |x| - 1) per operand: in [-2^m, 2^m - 1] exactly when it is below 2^m. `ok`
        False (an operand out of range, or L too long): the sums are thrown away and the general
        loop runs, so the bits and flags are the general loop's either way (a sum of truncated
        out-of-range operands may have wrapped in int64 then -- numba's add wraps, defined -- and is
        never used). The ring is read as
        its two contiguous runs (newest back to index 0, then from the end), with unsigned
        indices (numba adds no negative-index fix-up). Lines, or [] where it does not apply."""
        codes = (e, wa, wb)
        fm = [_fmt(c) for c in codes]
        if not all(s and lo == -(hi + 1) and 1 <= i + f <= 31 for s, i, f, lo, hi in fm):
            return []
        m_e, m_a, m_b = (i + f for _, i, f, _, _ in fm)
        l_safe = acc_hi // ((1 << m_e) * (1 << max(m_a, m_b)))
        if l_safe < 1:
            return []
        run = ("    ej = hist[np.uint64({idx})]", "    wa = w_a[np.uint64(j)]", "    wb = w_b[np.uint64(j)]",
               "    eo |= ej ^ (ej >> 63)", "    wo_a |= wa ^ (wa >> 63)", "    wo_b |= wb ^ (wb >> 63)",
               "    ec = np.int64(np.int32(ej))", "    acc_a += np.int64(np.int32(wa)) * ec",
               "    acc_b += np.int64(np.int32(wb)) * ec")
        lines = ["    ok = False", f"    if L <= {l_safe}:", "        eo = 0", "        wo_a = 0", "        wo_b = 0",
                 "        n1 = min(pos + 1, L)", "        for j in range(n1):"]
        lines += ["        " + x.format(idx="pos - j") for x in run]
        lines += ["        for j in range(n1, L):"]
        lines += ["        " + x.format(idx="H + pos - j") for x in run]
        lines += [f"        ok = (eo >> {m_e}) == 0 and (wo_a >> {m_a}) == 0 and (wo_b >> {m_b}) == 0"]
        return lines

    def gl_pair(self, e, wa, wb, oa, ob, acc_bits, rnd, ovf):
        self._modes(rnd, ovf)
        if not 2 <= acc_bits <= 63:
            _refuse(f"gl_mac: acc_bits {acc_bits} outside [2, 63]")
        _, ie, fe, elo, ehi = _fmt(e)
        _, iwa, fwa, alo, ahi = _fmt(wa)
        _, iwb, fwb, blo, bhi = _fmt(wb)
        # gl_mac_ok's format part; its run-time part (L <= H, pos, bit_length(L)) stays a test
        lbits = min(ops.MAX_MAG_BITS - (ie + fe) - (iwa + fwa), ops.MAX_MAG_BITS - (ie + fe) - (iwb + fwb))
        if lbits < 1:
            _refuse("gl_mac: e x w leaves no room for the sum in int64")
        name = f"glpair_{_fname(e)}_{_fname(wa)}_{_fname(wb)}_{_fname(oa)}_{_fname(ob)}{self._suffix(rnd, ovf)}"
        self.gl_meta[name] = ((e, wa, wb, oa, ob), acc_bits, rnd, ovf)
        acc_hi = (1 << (acc_bits - 1)) - 1
        body = ["    H = hist.size", "    L = w_a.size",
                f"    if w_b.size != L or L > H or pos < 0 or pos >= H or bit_length(L) > {lbits}:",
                "        # a failed precondition: the generic pair (which flags it) gives the same bits",
                f"        return gl_mac_pair(hist, pos, w_a, w_b, {e}, {wa}, {wb}, {oa}, {ob}, {acc_bits}, {rnd}, "
                f"{ovf}, status)",
                "    acc_a = 0", "    acc_b = 0"]
        fast = self._gl_pair_fast(e, wa, wb, acc_hi)
        i0 = "    "
        if fast:
            body += fast + ["    if not ok:", "        acc_a = 0", "        acc_b = 0"]
            i0 = "        "
        body += [i0 + x for x in (
            "mag_a = 0", "mag_b = 0", "bad = False",
            "for j in range(L):", "    i = pos - j if j <= pos else H + pos - j",
            "    ej = hist[i]", "    wa = w_a[j]", "    wb = w_b[j]",
            f"    bad |= (ej > {ehi}) | (ej < {elo}) | (wa > {ahi}) | (wa < {alo}) | (wb > {bhi}) | (wb < {blo})",
            f"    ec = min(max(ej, {elo}), {ehi})",
            f"    pa = min(max(wa, {alo}), {ahi}) * ec", f"    pb = min(max(wb, {blo}), {bhi}) * ec",
            "    acc_a += pa", "    acc_b += pb",
            "    mag_a += pa if pa >= 0 else -pa", "    mag_b += pb if pb >= 0 else -pb",
            "if bad:", "    status[0] |= FLAG_BAD_INPUT",
            f"if ((mag_a > {acc_hi} and gl_partial_sum_leaves(hist, pos, w_a, {wa}, {e}, {acc_bits}))",
            f"        or (mag_b > {acc_hi} and gl_partial_sum_leaves(hist, pos, w_b, {wb}, {e}, {acc_bits}))):",
            "    status[0] |= FLAG_OVERFLOW")]
        big = 1 << 62
        body += self._requant("acc_a", fe + fwa - _fmt(oa)[2], oa, rnd, ovf, -big, big)
        body += self._requant("acc_b", fe + fwb - _fmt(ob)[2], ob, rnd, ovf, -big, big)
        body += ["    return acc_a, acc_b"]
        return self._add(name, ("hist", "pos", "w_a", "w_b", "status"), body, inline=False)


class Specialiser(ast.NodeTransformer):
    """Rewrites one kernel function: format arguments evaluated, generic op calls replaced."""

    def __init__(self, gen: "Generator", env: dict, bound: dict | None = None, known: dict | None = None):
        self.gen = gen
        self.env = env
        self.bound = dict(bound or {})  # loop variables / bound parameters -> int
        #: local name -> format code its value is proven to lie in (assigned from an op's result and
        #: not reassigned since, on every path): the op reading it needs no operand clamp
        self.known = {} if known is None else known

    def proven(self, node, code):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
            return self.gen.ops.out_code.get(node.func.id) == code
        if isinstance(node, ast.Name):
            return self.known.get(node.id) == code
        return False

    @staticmethod
    def _stored(nodes):
        return {x.id for st in nodes for x in ast.walk(st) if isinstance(x, ast.Name) and isinstance(x.ctx, ast.Store)}

    def visit_Assign(self, node):
        node.value = self.visit(node.value)
        for name in self._stored(node.targets):
            self.known.pop(name, None)
        if len(node.targets) == 1 and isinstance(node.targets[0], ast.Name):
            v = node.value
            if isinstance(v, ast.Call) and isinstance(v.func, ast.Name) and v.func.id in self.gen.ops.out_code:
                self.known[node.targets[0].id] = self.gen.ops.out_code[v.func.id]
        node.targets = [self.visit(t) for t in node.targets]
        return node

    def visit_AugAssign(self, node):
        self.generic_visit(node)
        for name in self._stored([node.target]):
            self.known.pop(name, None)
        return node

    def visit_If(self, node):
        node.test = self.visit(node.test)
        before = dict(self.known)
        node.body = self._block(node.body)
        self.known.clear()
        self.known.update(before)
        node.orelse = self._block(node.orelse)
        gone = self._stored(node.body) | self._stored(node.orelse)
        self.known.clear()
        self.known.update({k: v for k, v in before.items() if k not in gone})
        return node

    def _block(self, stmts):
        return visit_statements(self, stmts)

    def const(self, node, what):
        try:
            v = eval(compile(ast.Expression(body=node), "<kernel>", "eval"), dict(self.env), dict(self.bound))
        except Exception:
            _refuse(f"{what} {ast.unparse(node)!r} is not a constant of the kernel")
        return int(v)

    def code(self, node):
        """The format code of a format argument fc[<index>] / ffc[<index>]."""
        if not (isinstance(node, ast.Subscript) and isinstance(node.value, ast.Name)
                and node.value.id in CODE_ARRAYS):
            _refuse(f"format argument {ast.unparse(node)!r} is not fc[...] / ffc[...]")
        return self.gen.codes[node.value.id][self.const(node.slice, "format index")]

    def assume(self, node, what):
        """A table constant the generated op takes as a literal (pc[P_SHIFT], fpc[FP_ITER]): recorded,
        and step_gen.matches checks it."""
        if not (isinstance(node, ast.Subscript) and isinstance(node.value, ast.Name)
                and node.value.id in self.gen.consts):
            _refuse(f"{what} {ast.unparse(node)!r} is not pc[...] / fpc[...]")
        arr = node.value.id
        idx = self.const(node.slice, what)
        val = int(self.gen.consts[arr][idx])
        self.gen.assumptions[(arr, idx)] = val
        return val

    def visit_For(self, node):
        # a name assigned in the loop is unknown at its top (the previous iteration, or before it)
        gone = self._stored(node.body) | self._stored(node.orelse) | self._stored([node.target])
        for name in gone:
            self.known.pop(name, None)
        r = self._visit_for(node)
        for name in gone:
            self.known.pop(name, None)
        return r

    def _visit_for(self, node):
        it = node.iter
        if (isinstance(node.target, ast.Name) and isinstance(it, ast.Call) and isinstance(it.func, ast.Name)
                and it.func.id == "range" and len(it.args) == 1 and not it.keywords):
            var = node.target.id
            try:
                n = self.const(it.args[0], "loop bound")
            except ConfigError:
                n = None
            if n is not None and self._depends(node.body, var, n):
                out = []
                for v in range(n):  # unroll: this loop's formats differ between iterations
                    sub = Specialiser(self.gen, self.env, {**self.bound, var: v}, self.known)
                    out += sub._block([_Substitute({var: v}).visit(st) for st in copy.deepcopy(node.body)])
                return out
            if n is not None and n > 0:
                # formats equal for every iteration: evaluate them at var = 0, keep the loop
                sub = Specialiser(self.gen, self.env, {**self.bound, var: 0}, self.known)
                node.body = sub._block(node.body)
                node.orelse = self._block(node.orelse)
                return node
        self.generic_visit(node)
        return node

    def _depends(self, body, var, n):
        """Whether a format index inside body takes different values for var = 0 .. n-1."""
        for st in body:
            for sub in ast.walk(st):
                if (isinstance(sub, ast.Subscript) and isinstance(sub.value, ast.Name) and sub.value.id in CODE_ARRAYS
                        and any(isinstance(x, ast.Name) and x.id == var for x in ast.walk(sub.slice))):
                    vals = set()
                    for v in range(n):
                        try:
                            vals.add(self.gen.codes[sub.value.id][int(eval(compile(ast.Expression(body=sub.slice),
                                                                               "<k>", "eval"), dict(self.env),
                                                                      {**self.bound, var: v}))])
                        except NameError:
                            return True  # depends on another run-time name too: unroll to resolve
                    if len(vals) > 1:
                        return True
        return False

    def visit_Call(self, node):
        self.generic_visit(node)
        if not isinstance(node.func, ast.Name):
            return node
        fn, a = node.func.id, node.args
        w = self.gen.ops
        name = None
        if fn == "fx_mul":
            ca, cb = self.code(a[1]), self.code(a[3])
            name = w.mul(ca, cb, self.code(a[4]), self.const(a[5], "rnd"), self.const(a[6], "ovf"),
                         (self.proven(a[0], ca), self.proven(a[2], cb)))
            args = [a[0], a[2], a[7]]
        elif fn in ("fx_add", "fx_sub"):
            ca, cb = self.code(a[1]), self.code(a[3])
            name = w.addsub(ca, cb, self.code(a[4]), self.const(a[5], "rnd"), self.const(a[6], "ovf"),
                            fn == "fx_sub", (self.proven(a[0], ca), self.proven(a[2], cb)))
            args = [a[0], a[2], a[7]]
        elif fn in ("fx_resize", "fx_neg", "fx_abs"):
            ca = self.code(a[1])
            name = w.resize(ca, self.code(a[2]), self.const(a[3], "rnd"), self.const(a[4], "ovf"),
                            kind=fn[3:], proven=(self.proven(a[0], ca),))
            args = [a[0], a[5]]
        elif fn == "fx_to_float":
            name = w.to_float(self.code(a[1]))
            args = [a[0]]
        elif fn == "gauss_mu":
            cx = self.code(a[3])
            name = w.gauss(cx, self.code(a[4]), self.assume(a[5], "gauss shift"), (self.proven(a[0], cx),))
            args = [a[0], a[1], a[2], a[6], a[7]]
        elif fn == "recip":
            cx = self.code(a[1])
            name = w.recip(cx, self.code(a[2]), self.assume(a[4], "recip iterations"),
                           self.const(a[5], "rnd"), self.const(a[6], "ovf"), (self.proven(a[0], cx),))
            args = [a[0], a[3], a[7]]
        elif fn == "sqrt_fx":
            cx = self.code(a[1])
            name = w.sqrt(cx, self.code(a[2]), self.const(a[3], "rnd"), self.const(a[4], "ovf"),
                          (self.proven(a[0], cx),))
            args = [a[0], a[5]]
        elif fn == "gl_mac_pair":
            name = w.gl_pair(self.code(a[4]), self.code(a[5]), self.code(a[6]), self.code(a[7]), self.code(a[8]),
                             self.const(a[9], "acc_bits"), self.const(a[10], "rnd"), self.const(a[11], "ovf"))
            args = [a[0], a[1], a[2], a[3], a[12]]
        elif fn in ("fx_shift", "gl_mac", "clamp_in", "requant"):
            _refuse(f"generic op {fn} has no specialisation")
        elif fn in self.gen.format_params:
            return self.gen.clone_call(node, self)
        if name is None:
            return node
        return ast.copy_location(ast.Call(func=ast.Name(name, ast.Load()), args=args, keywords=[]), node)


class _Substitute(ast.NodeTransformer):
    def __init__(self, values):
        self.values = values

    def visit_Name(self, node):
        if node.id in self.values and isinstance(node.ctx, ast.Load):
            return ast.copy_location(ast.Constant(self.values[node.id]), node)
        return node



# ---- inlining: one flat function per step --------------------------------------------------------
# numba's own inlining (inline="always") binds every array argument to a new variable at each call
# site, paying an atomic incref/decref pair per array per call (NRT): measured, the specialised ops
# inlined that way ran at 8.7 us a step, their refcounting dominating. So the generator inlines in
# the source instead: each call of a stage or an op becomes its body, its locals renamed per call
# site, arguments that are plain names substituted, others bound once to a scalar temporary, and
# its returns lowered to an assignment of the result (the statements after a returning `if`
# moved into its other branch). Tried and dropped: the flags ORed into a local and stored once at
# the end of the step (one scalar instead of ~500 stores on cold branches) made the step slower,
# 2.57 against 2.07 us (A/B in one process): the local chains every op's flag test into one
# serial dependency, while the stores stay off the critical path.

def _assigned(fd):
    out = {a.arg for a in fd.args.args}
    for sub in ast.walk(fd):
        if isinstance(sub, ast.Name) and isinstance(sub.ctx, ast.Store):
            out.add(sub.id)
    return out


def _has_return(stmts):
    return any(isinstance(x, ast.Return) for st in stmts for x in ast.walk(st))


def _lower_returns(stmts, ret):
    """stmts with every `return X` replaced by `ret = X` and the control flow that skips the rest."""
    out = []
    for k, st in enumerate(stmts):
        if isinstance(st, ast.Return):
            if st.value is not None:
                out.append(ast.Assign(targets=[ast.Name(ret, ast.Store())], value=st.value, lineno=0))
            return out
        if isinstance(st, ast.If) and _has_return([st]):
            rest = stmts[k + 1:]
            body = _lower_returns(st.body + rest, ret)
            orelse = _lower_returns(st.orelse + rest, ret)
            out.append(ast.If(test=st.test, body=body or [ast.Pass()], orelse=orelse))
            return out
        if isinstance(st, (ast.For, ast.While, ast.With, ast.Try)) and _has_return([st]):
            _refuse("a return inside a loop cannot be inlined")
        out.append(st)
    return out


class _Rename(ast.NodeTransformer):
    def __init__(self, names: dict):
        self.names = names  # old -> new name or an expression node

    def visit_Name(self, node):
        if node.id in self.names:
            new = self.names[node.id]
            if isinstance(new, str):
                return ast.copy_location(ast.Name(new, node.ctx), node)
            if isinstance(node.ctx, ast.Load):
                return copy.deepcopy(new)
        return node


class Inliner:
    """Inlines calls of the functions in `templates` (name -> FunctionDef) into a function body."""

    def __init__(self, templates: dict):
        self.templates = templates
        self.n = 0

    def function(self, fd):
        fd = copy.deepcopy(fd)
        fd.body = self.block(fd.body)
        return fd

    def block(self, stmts):
        out = []
        for st in stmts:
            pre = []
            if isinstance(st, (ast.For, ast.While)):
                if isinstance(st, ast.While) and self._calls(st.test):
                    _refuse("an inlined call in a while condition")
                st.iter = self.expr(st.iter, pre) if isinstance(st, ast.For) else st.iter
                st.body = self.block(st.body)
                st.orelse = self.block(st.orelse)
            elif isinstance(st, ast.If):
                st.test = self.expr(st.test, pre)
                st.body = self.block(st.body)
                st.orelse = self.block(st.orelse)
            elif isinstance(st, (ast.Assign, ast.AugAssign, ast.AnnAssign, ast.Expr, ast.Return)):
                if isinstance(st, ast.Expr) and self._is_inlined_call(st.value):
                    self.call(st.value, pre, want=False)
                    out += pre
                    continue
                if st.value is not None:
                    st.value = self.expr(st.value, pre)
                if isinstance(st, (ast.Assign, ast.AugAssign, ast.AnnAssign)):
                    tg = st.targets if isinstance(st, ast.Assign) else [st.target]
                    for t in tg:
                        if self._calls(t):
                            _refuse("an inlined call in an assignment target")
            out += pre + [st]
        return out

    def _is_inlined_call(self, node):
        return isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in self.templates

    def _calls(self, node):
        return any(self._is_inlined_call(x) for x in ast.walk(node))

    def expr(self, node, pre):
        """node with its inlined calls replaced by their result names, in evaluation order (post-order,
        left to right), their bodies appended to pre."""
        for sub in ast.walk(node):
            if isinstance(sub, (ast.BoolOp, ast.IfExp, ast.Lambda, ast.ListComp, ast.GeneratorExp)) and self._calls(sub):
                _refuse(f"an inlined call under a conditional expression: {ast.unparse(sub)!r}")
        return _ExprInliner(self, pre).visit(node)

    def call(self, node, pre, want=True):
        fd = self.templates[node.func.id]
        if node.keywords or len(node.args) != len(fd.args.args):
            _refuse(f"call of {node.func.id} must pass every argument by position")
        self.n += 1
        pfx = f"{node.func.id}_{self.n}_"
        params = [a.arg for a in fd.args.args]
        written = _assigned(fd)
        body_written = {x.id for x in ast.walk(fd) if isinstance(x, ast.Name) and isinstance(x.ctx, ast.Store)}
        names = {}
        for p, a in zip(params, node.args):
            if isinstance(a, (ast.Name, ast.Constant)) and p not in body_written:
                names[p] = a  # substituted (arrays stay one reference: no refcounting)
            else:
                tmp = pfx + p
                pre.append(ast.Assign(targets=[ast.Name(tmp, ast.Store())], value=a, lineno=0))
                names[p] = tmp
        for v in written - set(params):
            names[v] = pfx + v
        body = [_Rename(names).visit(st) for st in copy.deepcopy(fd.body)]
        if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
            body = body[1:]  # the docstring
        ret = pfx + "ret"
        body = self.block(_lower_returns(body, ret))
        pre += body
        return ast.Name(ret, ast.Load()) if want else None


class _ExprInliner(ast.NodeTransformer):
    def __init__(self, inl: Inliner, pre: list):
        self.inl = inl
        self.pre = pre

    def visit_Call(self, node):
        self.generic_visit(node)
        if self.inl._is_inlined_call(node):
            return self.inl.call(node, self.pre)
        return node

def writes_status(st) -> bool:
    """Whether statement st writes status[...] (a flag ORed in, a saturation count incremented)."""
    tg = st.targets if isinstance(st, ast.Assign) else [st.target] if isinstance(st, ast.AugAssign) else []
    return any(isinstance(t, ast.Subscript) and isinstance(t.value, ast.Name) and t.value.id == "status" for t in tg)


class _ColdBranches(ast.NodeTransformer):
    """Wraps the test of every `if` (and `elif`) whose body starts by writing status[...] in
    hints.unlikely: the branches that record a flag or a saturation count, laid out of the hot
    path by LLVM. The test's value is unchanged (unlikely returns it)."""

    def visit_If(self, node):
        self.generic_visit(node)
        if node.body and writes_status(node.body[0]):
            node.test = ast.Call(func=ast.Name("unlikely", ast.Load()), args=[node.test], keywords=[])
        return node


def mark_cold_branches(fd: ast.FunctionDef) -> ast.FunctionDef:
    """fd with its flag- and count-recording branches hinted cold (_ColdBranches)."""
    fd = _ColdBranches().visit(fd)
    ast.fix_missing_locations(fd)
    return fd


#: kernel loops whose iterations the generator interleaves, by (stage function, loop variable): the
#: loop is replaced by its body once per iteration (the loop variable a literal, the body's names
#: renamed per iteration), statement by statement side by side -- nested loops of equal literal
#: ranges merged -- so the out-of-order core sees the iterations' dependency chains together. Only
#: when `check_independent` proves the iterations independent (else ConfigError). fuzzy_basis's four
#: inputs: 1.18 -> 1.08 us a 4-corner step (docs/performance.md, "The fixed-point step", twelfth
#: session); the corners interleaved the same way were slower (1.51 us: twice the code).
INTERLEAVED_LOOPS = (("fuzzy_basis", "i"),)
#: calls an interleaved body may make: pure functions of their arguments
PURE_CALLS = {"range", "bit_length", "min", "max", "abs", "int", "unlikely", "np.int64", "np.int32", "np.uint64"}


def _call_name(node) -> str:
    f = node.func
    return f.id if isinstance(f, ast.Name) else ast.unparse(f)


def _literal_range(it):
    if (isinstance(it, ast.Call) and isinstance(it.func, ast.Name) and it.func.id == "range" and len(it.args) == 1
            and isinstance(it.args[0], ast.Constant) and isinstance(it.args[0].value, int)):
        return it.args[0].value
    return None


def check_independent(loop: ast.For, env: dict) -> None:
    """ConfigError unless the iterations of `loop` (a `for v in range(<literal>)`) are independent,
    so that interleaving them keeps every value: (1) it calls only PURE_CALLS; (2) status is only
    updated by `|=` / `+=` (commutative: the order of the iterations does not change it) and never
    read otherwise; (3) no scalar is carried from one iteration to the next: every name the body
    assigns is assigned, on every path, before it is read (a nested loop may carry a scalar it
    initialised before it); (4) for every array the body writes, the cells iteration v writes are
    neither written nor read by any other iteration, the indices evaluated for every value of v and
    of the nested loops' variables (module constants from env; an index part without loop
    variables is the same cell part in every iteration, a part depending on any other assigned name
    is refused). Arrays passed to the step are taken not to share memory (as every caller passes them)."""
    var = loop.target.id
    n = _literal_range(loop.iter)
    if n is None:
        _refuse(f"interleave: loop over {var} has no literal range")
    assigned = {x.id for st in loop.body for x in ast.walk(st) if isinstance(x, ast.Name) and isinstance(x.ctx, ast.Store)}
    if var in assigned:  # the interleave substitutes its value for every load of it
        _refuse(f"interleave: the loop variable {var} is assigned in its body")
    for x in ast.walk(loop):
        if isinstance(x, ast.Subscript) and not isinstance(x.value, ast.Name):
            # a[0][i], q.state[i]: cells the array check below cannot name
            _refuse(f"interleave: subscript of {ast.unparse(x.value)!r} (not an array name) in the loop over {var}")
        if isinstance(x, ast.Call) and _call_name(x) not in PURE_CALLS:
            _refuse(f"interleave: call of {_call_name(x)} in the loop over {var}")
        if isinstance(x, (ast.While, ast.Return, ast.Break, ast.Continue)):
            _refuse(f"interleave: {type(x).__name__} in the loop over {var}")
    # (2) status
    ok_status = set()
    status_ops = {}  # cell -> operator: |= and += each commute with themselves, not with each other
    for x in ast.walk(loop):
        if (isinstance(x, ast.AugAssign) and isinstance(x.target, ast.Subscript) and isinstance(x.target.value, ast.Name)
                and x.target.value.id == "status"):
            if not isinstance(x.op, (ast.BitOr, ast.Add)):
                _refuse("interleave: status updated by other than |= or +=")
            try:
                cell = _eval_index(x.target.slice, env, {})
            except Exception:
                _refuse(f"interleave: status index {ast.unparse(x.target.slice)!r} is not a constant")
            if status_ops.setdefault(cell, type(x.op)) is not type(x.op):
                _refuse(f"interleave: status[{cell}] updated by both |= and +=")
            ok_status.add(id(x.target.value))
    for x in ast.walk(loop):
        if isinstance(x, ast.Name) and x.id == "status" and id(x) not in ok_status:
            _refuse("interleave: status read in the loop")

    # (3) scalars: definite assignment before use, per iteration
    def loads(node, defined):
        for x in ast.walk(node):
            if isinstance(x, ast.Name) and isinstance(x.ctx, ast.Load) and x.id in assigned and x.id not in defined:
                _refuse(f"interleave: {x.id} may be read before it is assigned in an iteration over {var}")

    def names_of(t):
        return {x.id for x in ast.walk(t) if isinstance(x, ast.Name) and isinstance(x.ctx, ast.Store)}

    def block(stmts, defined):
        for st in stmts:
            if isinstance(st, ast.If):
                loads(st.test, defined)
                defined |= block(st.body, set(defined)) & block(st.orelse, set(defined))
            elif isinstance(st, ast.For):
                loads(st.iter, defined)
                inner = block(st.body, set(defined) | names_of(st.target))
                m = _literal_range(st.iter)
                defined |= inner if m else set()
            elif isinstance(st, (ast.Assign, ast.AugAssign)):
                loads(st.value, defined)
                tgs = st.targets if isinstance(st, ast.Assign) else [st.target]
                for t in tgs:
                    if isinstance(st, ast.AugAssign) or isinstance(t, ast.Subscript):
                        loads(t, defined)
                    if isinstance(t, ast.Subscript):
                        loads(t.slice, defined)
                    defined |= {x.id for x in ast.walk(t) if isinstance(x, ast.Name) and isinstance(x.ctx, ast.Store)}
            elif isinstance(st, (ast.Expr, ast.Pass)):
                loads(st, defined)
            else:
                _refuse(f"interleave: statement {type(st).__name__} in the loop over {var}")
        return defined

    block(loop.body, {var})

    # (4) arrays: the cells each iteration writes and reads, of the arrays the body writes
    written_arrays = {x.value.id for x in ast.walk(loop) if isinstance(x, ast.Subscript)
                      and isinstance(x.ctx, ast.Store) and isinstance(x.value, ast.Name)} - {"status"}

    def cells(stmts, loopvals, out):
        for st in stmts:
            if isinstance(st, ast.For):
                m = _literal_range(st.iter)
                if m is None:
                    _refuse("interleave: nested loop without a literal range")
                for v in range(m):
                    cells(st.body, {**loopvals, st.target.id: v}, out)
                continue
            if isinstance(st, ast.If):
                cells([ast.Expr(value=st.test)], loopvals, out)
                cells(st.body, loopvals, out)
                cells(st.orelse, loopvals, out)
                continue
            for x in ast.walk(st):
                if isinstance(x, ast.Subscript) and isinstance(x.value, ast.Name) and x.value.id in assigned:
                    _refuse(f"interleave: array {x.value.id} assigned in the loop over {var}")
                if isinstance(x, ast.Subscript) and isinstance(x.value, ast.Name) and x.value.id in written_arrays:
                    parts = x.slice.elts if isinstance(x.slice, ast.Tuple) else [x.slice]
                    key = []
                    for part in parts:
                        used = {y.id for y in ast.walk(part) if isinstance(y, ast.Name)}
                        if used & assigned - set(loopvals):
                            _refuse(f"interleave: index {ast.unparse(part)!r} depends on a value computed in the loop")
                        try:  # loop variables and module constants: a number
                            key.append(_eval_index(part, env, loopvals))
                        except Exception:
                            if used & (set(loopvals) | {var}):
                                _refuse(f"interleave: index {ast.unparse(part)!r} cannot be evaluated")
                            key.append(ast.unparse(part))  # the same unknown (an argument) in every iteration
                    out.append((x.value.id, isinstance(x.ctx, ast.Store), tuple(key)))

    per = []
    for v in range(n):
        acc = []
        cells([st for st in loop.body], {var: v}, acc)
        per.append(acc)
    for v in range(n):
        w_v = [(a, k) for a, store, k in per[v] if store]
        for u in range(n):
            if u != v and any(a == b and _may_overlap(k, m) for a, k in w_v for b, _, m in per[u]):
                _refuse(f"interleave: iterations {v} and {u} of the loop over {var} may share an array cell")


def _eval_index(part: ast.expr, env: dict, loopvals: dict) -> int:
    """An index part as a number: literals, loop variables and module constants only (a constant
    is an upper-case module global, the kernels' convention; any other name may be a local that
    shadows a global, so it is not evaluated)."""
    for y in ast.walk(part):
        if isinstance(y, ast.Call):
            raise ValueError("a call in an index")
        if isinstance(y, ast.Name) and y.id not in loopvals and not (y.id.isupper() and y.id in env):
            raise ValueError(f"{y.id} is neither a loop variable nor a module constant")
    value = eval(compile(ast.Expression(body=part), "<index>", "eval"), {"__builtins__": {}, **env}, dict(loopvals))
    if not isinstance(value, (int, np.integer)) or isinstance(value, bool):
        raise ValueError(f"index {ast.unparse(part)!r} is not an integer")
    return int(value)


def _may_overlap(k1: tuple, k2: tuple) -> bool:
    """Whether two index tuples may name a common cell: they are proven apart only where both name
    a number at the same position and the numbers differ (an unknown part, the same or not, proves
    nothing; a shorter tuple is a row holding the longer one's cells)."""
    return not any(isinstance(a, int) and isinstance(b, int) and a != b for a, b in zip(k1, k2))


class _Rename2(ast.NodeTransformer):
    def __init__(self, names, sfx, var, value):
        self.names, self.sfx, self.var, self.value = names, sfx, var, value

    def visit_Name(self, node):
        if node.id == self.var and isinstance(node.ctx, ast.Load):
            return ast.copy_location(ast.Constant(self.value), node)
        if node.id in self.names:
            return ast.copy_location(ast.Name(node.id + self.sfx, node.ctx), node)
        return node


def _side_by_side(copies):
    """The statement lists of the copies zipped: nested loops of one literal range merged (their
    targets but the first set from it), everything else one copy after the other."""
    out = []
    for grp in zip(*copies):
        a = grp[0]
        if (all(isinstance(x, ast.For) for x in grp) and _literal_range(a.iter) is not None
                and len({ast.unparse(x.iter) for x in grp}) == 1 and not any(x.orelse for x in grp)):
            body = [ast.Assign(targets=[ast.Name(x.target.id, ast.Store())], value=ast.Name(a.target.id, ast.Load()),
                               lineno=0) for x in grp[1:]]
            out.append(ast.For(target=a.target, iter=a.iter, body=body + _side_by_side([x.body for x in grp]),
                               orelse=[], lineno=0))
        else:
            out += list(grp)
    return out


class _Interleave(ast.NodeTransformer):
    def __init__(self, loops, env):
        self.loops = tuple(loops)
        self.pats = [re.compile(rf"^{re.escape(fn)}_\d+_{re.escape(v)}$") for fn, v in self.loops]
        self.env = env
        self.done = 0
        self.found = set()  # the loops (fn, var) met at least once

    def _blk(self, stmts):
        return visit_statements(self, stmts)

    def generic_visit(self, node):
        for field in ("body", "orelse"):
            if isinstance(getattr(node, field, None), list) and not isinstance(node, ast.expr):
                setattr(node, field, self._blk(getattr(node, field)))
        return node

    def visit_For(self, node):
        self.generic_visit(node)
        hits = [spec for spec, p in zip(self.loops, self.pats) if isinstance(node.target, ast.Name) and p.match(node.target.id)]
        if not hits:
            return node
        self.found.update(hits)
        check_independent(node, self.env)
        var = node.target.id
        names = {x.id for st in node.body for x in ast.walk(st) if isinstance(x, ast.Name) and isinstance(x.ctx, ast.Store)}
        copies = [[_Rename2(names, f"_v{v}", var, v).visit(copy.deepcopy(st)) for st in node.body]
                  for v in range(_literal_range(node.iter))]
        self.done += 1
        return _side_by_side(copies)


def interleave_loops(fd: ast.FunctionDef, env: dict, loops=INTERLEAVED_LOOPS,
                     found: set | None = None) -> tuple[ast.FunctionDef, int]:
    """fd with the INTERLEAVED_LOOPS interleaved (check_independent first); and how many were.
    `found`, if given, gets each listed (function, variable) met."""
    t = _Interleave(loops, env)
    fd.body = t._blk(fd.body)
    ast.fix_missing_locations(fd)
    if found is not None:
        found |= t.found
    return fd, t.done


class Generator:
    def __init__(self, table: FormatTable):
        self.table = table
        self.codes = {arr: [table[n].code for n in names] for arr, names in CODE_ARRAYS.items()}
        ft = force_tables.build_force_tables(table=table)
        self.consts = {"pc": ft.outer.pc, "fpc": ft.fpc}
        self.assumptions: dict = {}
        self.ops = OpWriter()
        self.funcs: dict[str, tuple[ast.FunctionDef, dict]] = {}   # name -> (tree, module env)
        self.out: dict[str, str] = {}                               # name -> generated source
        self.format_params: dict[str, list[int]] = {}               # helper -> positions of format params
        self.clones: dict[tuple, str] = {}
        for mod, names in KERNEL_FUNCTIONS:
            tree = ast.parse(Path(inspect.getsourcefile(mod)).read_text())
            defs = {n.name: n for n in tree.body if isinstance(n, ast.FunctionDef)}
            for n in names:
                if n not in defs:
                    _refuse(f"{mod.__name__} has no function {n}")
                self.funcs[n] = (defs[n], vars(mod))
            if mod is _force_mod:
                # force_loop's own _sat is controller's text: the one generated _sat serves both
                if ast.dump(defs["_sat"]) != ast.dump(self.funcs["_sat"][0]):
                    _refuse("controller._sat and force_loop._sat differ")
        for n, (fd, _) in self.funcs.items():
            pos = self._format_param_positions(fd)
            if pos:
                self.format_params[n] = pos

    @staticmethod
    def _format_param_positions(fd):
        """Parameters used only as the index of fc[...] / ffc[...] (format indices passed in)."""
        params = [a.arg for a in fd.args.args]
        # every use of the parameter must be as such an index: count those uses against all uses
        uses = {p: 0 for p in params}
        idx_uses = {p: 0 for p in params}
        for sub in ast.walk(fd):
            if isinstance(sub, ast.Name) and sub.id in uses and isinstance(sub.ctx, ast.Load):
                uses[sub.id] += 1
            if (isinstance(sub, ast.Subscript) and isinstance(sub.value, ast.Name) and sub.value.id in CODE_ARRAYS
                    and isinstance(sub.slice, ast.Name) and sub.slice.id in idx_uses):
                idx_uses[sub.slice.id] += 1
        return [k for k, p in enumerate(params) if idx_uses[p] and idx_uses[p] == uses[p]]

    def clone_call(self, call, spec: Specialiser):
        """A call of a helper with format-index parameters: call its clone with them bound."""
        fn = call.func.id
        pos = self.format_params[fn]
        vals = tuple(spec.const(call.args[k], f"format index argument {k} of {fn}") for k in pos)
        key = (fn, vals)
        if key not in self.clones:
            cname = f"{fn}_{len([k for k in self.clones if k[0] == fn])}"
            self.clones[key] = cname
            fd, env = self.funcs[fn]
            fd = copy.deepcopy(fd)
            params = [a.arg for a in fd.args.args]
            bind = {params[k]: v for k, v in zip(pos, vals)}
            fd.args.args = [a for k, a in enumerate(fd.args.args) if k not in pos]
            fd.name = cname
            fd = _Substitute(bind).visit(fd)
            self.out[cname] = self._emit(fd, env)
        args = [x for k, x in enumerate(call.args) if k not in pos]
        return ast.copy_location(ast.Call(func=ast.Name(self.clones[key], ast.Load()), args=args, keywords=[]), call)

    def _emit(self, fd, env):
        fd = Specialiser(self, env).visit(copy.deepcopy(fd))
        ast.fix_missing_locations(fd)
        return fd

    def index_env(self) -> dict:
        """The globals of the modules that define the INTERLEAVED_LOOPS' functions (the index
        constants their cells use); ConfigError if two of them bind a name differently."""
        env = {}
        for fn, _ in INTERLEAVED_LOOPS:
            if fn not in self.funcs:
                _refuse(f"interleave: INTERLEAVED_LOOPS names {fn}, which is not a kernel function")
            for k, v in self.funcs[fn][1].items():
                if k in env and env[k] is not v:
                    _refuse(f"interleave: {k} means two things in the interleaved functions' modules")
                env[k] = v
        return env

    def run(self) -> str:
        spec = {}
        for n, (fd, env) in self.funcs.items():
            if n in self.format_params:
                continue  # only its clones are used
            spec[n] = self._emit(fd, env)
        spec.update(self.out)  # the clones
        templates = {n: fd for n, fd in spec.items() if n not in ENTRY_FUNCTIONS}
        for n, src in self.ops.defs.items():
            if 'inline="always"' in src.splitlines()[0] or n.startswith(INLINED_AND_KEPT):
                templates[n] = ast.parse(src).body[0]
        inl = Inliner(templates)
        self.out = {}
        found = set()
        for n in ENTRY_FUNCTIONS:
            fd, _ = interleave_loops(inl.function(spec[n]), self.index_env(), found=found)
            fd = mark_cold_branches(fd)
            fd.decorator_list = [ast.parse(NJIT_STEP).body[0].value]
            ast.fix_missing_locations(fd)
            self.out[n] = ast.unparse(fd)
        missing = [f"{fn}/{v}" for fn, v in INTERLEAVED_LOOPS if (fn, v) not in found]
        if missing:  # a listed loop no longer found (renamed, or unrolled): not a silently slower step
            _refuse(f"interleave: INTERLEAVED_LOOPS lists {', '.join(missing)}, which no entry function holds")
        #: every op written (inlined ones included), for the op-by-op test (without the cold hints:
        #: it runs them as plain Python)
        self.op_sources = dict(self.ops.defs)
        self.ops.defs = {n: ast.unparse(mark_cold_branches(ast.parse(src).body[0]))
                         for n, src in self.ops.defs.items()
                         if n not in templates or n.startswith(INLINED_AND_KEPT)}
        return self.module_text()

    def _free_names(self):
        defined = set(self.out) | set(self.ops.defs)
        used = set()
        for src in list(self.out.values()) + list(self.ops.defs.values()):
            tree = ast.parse(src)
            local = set()
            for sub in ast.walk(tree):
                if isinstance(sub, ast.FunctionDef):
                    local |= {a.arg for a in sub.args.args}
                elif isinstance(sub, ast.Name) and isinstance(sub.ctx, ast.Store):
                    local.add(sub.id)
            for sub in ast.walk(tree):
                if isinstance(sub, ast.Name) and isinstance(sub.ctx, ast.Load) and sub.id not in local:
                    used.add(sub.id)
        return sorted(used - defined - BUILTINS - {"np", "njit"})

    def module_text(self) -> str:
        import importlib

        imports: dict[str, list[str]] = {}
        literals = []
        envs = [env for _, env in self.funcs.values()]
        own = set()  # names the kernel modules assign themselves: their values, not an import
        for mod, _ in KERNEL_FUNCTIONS:
            for st in ast.parse(Path(inspect.getsourcefile(mod)).read_text()).body:
                if isinstance(st, ast.Assign):
                    for t in st.targets:
                        own |= {n.id for n in ast.walk(t) if isinstance(n, ast.Name)}
        for name in self._free_names():
            obj = None
            for env in envs:
                if name in env:
                    obj = env[name]
                    break
            if obj is None and name.startswith("FLAG_"):
                obj = getattr(ops, name)
            if name in ("bit_length", "isqrt_rem", "gl_mac_pair", "gl_partial_sum_leaves"):
                obj = getattr(lut, name)
            if name == "unlikely":
                obj = hints.unlikely
            if obj is None:
                _refuse(f"name {name!r} of the kernel not found")
            src = None
            for m in IMPORT_FROM:
                mod = importlib.import_module(m)
                if hasattr(mod, name) and getattr(mod, name) is obj or (
                        isinstance(obj, (int, np.integer)) and hasattr(mod, name) and getattr(mod, name) == obj
                        and type(getattr(mod, name)) is type(obj)):
                    src = m
                    break
            if name in own and isinstance(obj, (int, np.integer)) and not isinstance(obj, bool):
                literals.append(f"{name} = {int(obj)}  # as in the kernel module")
            elif src is not None and not name.startswith("_"):
                imports.setdefault(src, []).append(name)
            else:
                _refuse(f"name {name!r} ({type(obj).__name__}) cannot be imported without a cycle")
        table_sha = table_digest(self.table)
        lines = ['"""GENERATED by firmware_model/fixed/codegen.py from formats.toml -- do not edit.',
                 "",
                 "The fixed-point steps (controller.fixed_step, force_loop.fixed_force_step and what they call)",
                 "with every fixed-point op specialised for the formats of one table (codegen's docstring). Use",
                 "only through `matches` (the controllers do): for any other table the generic step runs.",
                 '"""', "", "from __future__ import annotations", "", "import numpy as np", "from numba import njit", ""]
        for m in sorted(imports):
            names = sorted(imports[m])
            lines.append(f"from {m} import (")
            cur = "   "
            for n in names:
                if len(cur) + len(n) + 2 > 110:
                    lines.append(cur)
                    cur = "   "
                cur += f" {n},"
            lines += [cur, ")"]
        lines += ["", "#: sha256 of the format table it was generated from (codegen.table_digest)",
                  f"TABLE_SHA256 = {table_sha!r}"]
        for arr in CODE_ARRAYS:
            vals = ", ".join(str(c) for c in self.codes[arr])
            lines.append(f"#: the format codes ({arr}) every specialised op was written for")
            lines.append(f"{arr.upper()}_CODES = ({vals},)")
        ass = ", ".join(f"({a!r}, {i}, {v})" for (a, i), v in sorted(self.assumptions.items()))
        lines += ["#: table constants taken as literals: (array, index, value)", f"ASSUMED = ({ass},)"]
        lines += literals
        lines += ["", "",
                  "def matches(fc, ffc=None, pc=None, fpc=None) -> bool:",
                  '    """Whether the tables are the ones this module was generated for: the format codes, and the',
                  '    constants taken as literals, equal (the arrays given; ffc/fpc for the inner force loop)."""',
                  "    arrays = {'fc': fc, 'ffc': ffc, 'pc': pc, 'fpc': fpc}",
                  "    if tuple(int(c) for c in fc) != FC_CODES:",
                  "        return False",
                  "    if ffc is not None and tuple(int(c) for c in ffc) != FFC_CODES:",
                  "        return False",
                  "    for arr, idx, val in ASSUMED:",
                  "        a = arrays[arr]",
                  "        if a is None:",
                  "            if arr == 'fpc':",
                  "                continue  # the legacy step reads no fpc",
                  "            return False",
                  "        if int(a[idx]) != val:",
                  "            return False",
                  "    return True", "", ""]
        lines.append("# ---- the specialised ops -------------------------------------------------------------------")
        for n in sorted(self.ops.defs):
            lines += ["", "", self.ops.defs[n]]
        lines += ["", "", "# ---- the kernels (their generic source, each op replaced) -------------------------------------"]
        for n, src in self.out.items():
            lines += ["", "", src]
        return "\n".join(lines) + "\n"


def table_digest(table: FormatTable) -> str:
    """sha256 over every signal's (name, signed, int_bits, frac_bits) in table order."""
    h = hashlib.sha256()
    for f in table.signals.values():
        h.update(f"{f.name}:{int(f.signed)}:{f.int_bits}:{f.frac_bits};".encode())
    return h.hexdigest()


def generate(table: FormatTable | None = None) -> str:
    """The text of step_gen.py for the table (None: formats.toml)."""
    return Generator(load_table(DEFAULT_TABLE) if table is None else table).run()


def main() -> None:
    OUT_PATH.write_text(generate())
    print(f"wrote {OUT_PATH}")


if __name__ == "__main__":
    main()
