"""Generator of the force loop's stage modules: one combinational Verilog module per stage of
``hdl_ref.force_program`` (stage E ``equivalent`` and the inner loop's ``predict`` ... ``adapt_kff``;
docs/hdl.md), as ``hdl_ref.stages`` does for the paper controller's stages: every product its own
``fx_mul``, every add / resize / saturation ``top.alu_op`` (afsmc_top's code), and the force loop's
extra kinds (abs, comparisons, flags, muxes, one-sided clamps) from ``alu_op`` below.

Ports: the inputs the stage reads (sensor columns ``z_in`` ..., the outer law's ``fd``, state
``fs_*``, constants named as in force_tables.FK_NAMES / FP_NAMES, columns of earlier stages), the
columns it writes (force_tables.FI_NAMES, plus ``kff`` / ``xv_prev``: the state as the model reads
it after the first-sample initialisation), ``ovf`` (a checked narrowing overflowed in an op the
model ran: FLAG_OVERFLOW) and ``sat``: per saturating point of the stage (``StageModule.sat_fields``,
force_tables.FSAT_POINTS names) a field holding how many of its ops clamped (the model's count
increment; stage E's eq_fade has two ops: a 2-bit field).

``python -m hdl_ref.force_stages`` writes ``hdl_ref/rtl/<stage>.v`` (checked in; a test checks they
are current).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from hdl_ref import RTL_DIR, force_program as fp, top

#: external sources whose port has another name (the demand is ``fd`` in E and in predict)
PORT_ALIAS = {"fd_outer": "fd", "eq_fd": "fd"}
CMP_OPS = {"le": "<=", "ge": ">=", "lt": "<", "gt": ">"}


@dataclass
class StageModule:
    name: str
    verilog: str
    inputs: list = field(default_factory=list)      # (port, Fmt or None for a flag, kind)
    outputs: list = field(default_factory=list)     # (column, Fmt or None)
    sat_fields: list = field(default_factory=list)  # (FSAT point, width), LSB first


def _w(fmt) -> str:
    return "1" if fmt is None else top.bits(fmt.name)


def _cmpw(*fmts) -> int:
    return max(f.total_bits for f in fmts if f is not None) + 2


def _x(expr, fmt, width):
    return f"{width}'sd0" if expr is None else top.ext(expr, fmt, width)


def _fit(expr, fmt, out) -> str:
    """The raw of fmt as out's bit vector (the model copies the raw: same grid, it fits)."""
    if expr is None:
        return f"{{{top.bits(out.name)}{{1'b0}}}}"
    assert fmt.frac_bits == out.frac_bits and fmt.total_bits - fmt.signed <= out.total_bits - out.signed, (fmt, out)
    if fmt.total_bits == out.total_bits:
        return expr
    pad = out.total_bits - fmt.total_bits
    sign = f"{expr}[{fmt.total_bits - 1}]" if fmt.signed else "1'b0"
    return f"{{{{{pad}{{{sign}}}}}, {expr}}}"


def alu_op(o, srcs, v, out_fmt):
    """(lines, checked-overflow wire or None, saturation expression or None) of one op."""
    if o.kind in top.ALU_KINDS:
        return top.alu_op(o, srcs, v)
    if o.kind == "abs":
        (ea, fa), = srcs
        wd = fa.total_bits + 2
        return ([f"    wire signed [{wd - 1}:0] {v}_x = {top.ext(ea, fa, wd)};",
                 f"    wire signed [{wd - 1}:0] {v}_m = {v}_x[{wd - 1}] ? -{v}_x : {v}_x;",
                 f"    wire [{top.bits(o.out)}-1:0] {v};\n    wire {v}_ovf;",
                 f"    fx_resize #(.IN_SIGNED(1), .IN_INT({wd - 1 - fa.frac_bits}), .IN_FRAC({fa.frac_bits}), "
                 f"{top.fp('OUT', o.out)}, .RND(0), .OVF(1)) u_{o.dst} (.x({v}_m), .y({v}), .ovf({v}_ovf));"],
                f"{v}_ovf", None)
    if o.kind in ("cmp", "inside"):
        (ea, fa), (eb, fb) = srcs
        wd = _cmpw(fa, fb)
        if o.kind == "cmp":
            return [f"    wire {v} = {_x(ea, fa, wd)} {CMP_OPS[o.extra['rel']]} {_x(eb, fb, wd)};"], None, None
        xa, xl = _x(ea, fa, wd), _x(eb, fb, wd)
        return [f"    wire signed [{wd - 1}:0] {v}_a = {xa};\n    wire signed [{wd - 1}:0] {v}_l = {xl};",
                f"    wire {v} = ({v}_a < {v}_l) && ({v}_a > -{v}_l);"], None, None
    if o.kind == "not":
        (ea, _), = srcs
        return [f"    wire {v} = ~{ea};"], None, None
    if o.kind == "and":
        (ea, _), (eb, _) = srcs
        return [f"    wire {v} = {ea} & {eb};"], None, None
    if o.kind == "mux":
        (ec, _), (ea, fa), (eb, fb) = srcs
        return [f"    wire [{top.bits(o.out)}-1:0] {v} = {ec} ? {_fit(ea, fa, out_fmt)} : {_fit(eb, fb, out_fmt)};"], \
            None, None
    if o.kind in ("clamp_hi", "clamp_lo", "clamp"):
        fa = srcs[0][1]
        wd = _cmpw(*(f for _, f in srcs))
        ob = out_fmt.total_bits
        assert fa.frac_bits == out_fmt.frac_bits and fa.total_bits <= ob + 1, (o.dst, fa, out_fmt)
        lines = [f"    wire signed [{wd - 1}:0] {v}_a = {top.ext(srcs[0][0], fa, wd)};"]
        names = {"clamp_hi": ["hi"], "clamp_lo": ["lo"], "clamp": ["lo", "hi"]}[o.kind]
        for nm, (el, fl) in zip(names, srcs[1:]):
            rel = ">" if nm == "hi" else "<"
            lines += [f"    wire signed [{wd - 1}:0] {v}_{nm}l = {top.ext(el, fl, wd)};",
                      f"    wire {v}_{nm} = {v}_a {rel} {v}_{nm}l;"]
        val = f"{v}_a[{ob - 1}:0]"
        for nm in reversed(names):
            val = f"{v}_{nm} ? {v}_{nm}l[{ob - 1}:0] : ({val})"
        lines.append(f"    wire [{top.bits(o.out)}-1:0] {v} = {val};")
        return lines, None, "(" + " | ".join(f"{v}_{nm}" for nm in names) + ")"
    raise ValueError(f"op kind {o.kind} has no combinational form")


def _port_of(p: fp.ForceProgram, src: str) -> tuple[str, str]:
    if src in p.consts:
        return src, "const"
    if src in fp.SFULL_COLS:
        return src, "sensor"
    if src in fp.STATE_INPUTS or src == "fs_started":
        return src, "state"
    if src in PORT_ALIAS:
        return PORT_ALIAS[src], "column"
    col = {r: c for c, r in p.cols.items()}.get(src)
    assert col is not None, f"source {src} is neither an input nor a column"
    return col, "column"


def stage_module(p: fp.ForceProgram, stage: str) -> StageModule:
    ops = [o for o in p.ops if o.stage == stage]
    if not ops:
        raise ValueError(f"no ops of stage {stage!r}")
    produced = {o.dst for o in ops if o.dst}
    m = StageModule(stage, "")
    expr = {}
    for o in ops:
        for s in list(o.srcs) + ([o.extra["when"]] if "when" in o.extra else []):
            if s is None or s in produced or s in expr:
                continue
            port, kind = _port_of(p, s)
            expr[s] = port
            m.inputs.append((port, p.src[s][1], kind))
    for o in ops:
        expr[o.dst] = f"v_{o.dst}"
    cols = {r: c for c, r in p.cols.items()}
    m.outputs = [(cols[o.dst], p.src[o.dst][1]) for o in ops if o.dst in cols]
    body, ovfs, sats = [], [], {}
    for o in ops:
        srcs = [(None, None) if s is None else (expr[s], p.src[s][1]) for s in o.srcs]
        v = expr[o.dst]
        gate = (lambda e: f"({e} & {expr[o.extra['when']]})") if "when" in o.extra else (lambda e: e)
        if o.kind == "mul":
            (ea, fa), (eb, fb) = srcs
            body += [f"    wire [{top.bits(o.out)}-1:0] {v};\n    wire {v}_ovf;",
                     f"    fx_mul #({top.fp('A', fa.name)}, {top.fp('B', fb.name)}, {top.fp('OUT', o.out)}, "
                     f".RND(0), .OVF(1)) u_{o.dst} (.a({ea}), .b({eb}), .y({v}), .ovf({v}_ovf));"]
            ovfs.append(gate(f"{v}_ovf"))
            continue
        lines, ovf, sat = alu_op(o, srcs, v, p.src[o.dst][1])
        body += lines
        if ovf:
            ovfs.append(gate(ovf))
        if sat:
            sats.setdefault(o.extra["point"], []).append(gate(sat))
    for pt, terms in sats.items():
        m.sat_fields.append((pt, len(terms).bit_length()))
    ports = [n for n, _, _ in m.inputs] + [c for c, _ in m.outputs] + ["ovf"] + (["sat"] if sats else [])
    lines = ["// generated by hdl_ref.force_stages (python -m hdl_ref.force_stages): do not edit.",
             f"// {stage}: ops of firmware_model.fixed.force_loop.{fp.MODEL_FUNCTION[stage]} "
             "(one corner, combinational; hdl_ref.force_program).",
             "`default_nettype none", f"module {stage} ({', '.join(ports)});", f"`include \"{top.FORMATS_INCLUDE}\""]
    lines += [f"    input  wire [{_w(f)}-1:0] {n};" for n, f, _ in m.inputs]
    lines += [f"    output wire [{_w(f)}-1:0] {c};" for c, f in m.outputs]
    lines.append("    output wire ovf;")
    sat_w = sum(w for _, w in m.sat_fields)
    if sats:
        lines.append(f"    output wire [{sat_w - 1}:0] sat;")
    lines += body
    lines += [f"    assign {c} = v_{p.cols[c]};" for c, _ in m.outputs]
    no_ovf = "1'b0"
    lines.append(f"    assign ovf = {' | '.join(ovfs) if ovfs else no_ovf};")
    if sats:
        fields = []
        for pt, w in m.sat_fields:
            terms = sats[pt]
            fields.append(terms[0] if w == 1 else " + ".join(f"{{{w - 1}'d0, {t}}}" for t in terms))
        lines.append(f"    assign sat = {{{', '.join(f'({f})' for f in reversed(fields))}}};")
    lines += ["endmodule", "`default_nettype wire", ""]
    m.verilog = "\n".join(lines)
    return m


def modules(program: fp.ForceProgram | None = None) -> dict[str, StageModule]:
    p = fp.program() if program is None else program
    return {s: stage_module(p, s) for s in fp.FORCE_STAGES}


def path_of(stage: str) -> Path:
    return RTL_DIR / f"{stage}.v"


def write() -> dict[str, StageModule]:
    mods = modules()
    for name, m in mods.items():
        path_of(name).write_text(m.verilog)
    return mods


if __name__ == "__main__":
    for name, m in write().items():
        print(f"{path_of(name)}: {len(m.inputs)} inputs, {len(m.outputs)} outputs, saturating points {m.sat_fields}")
