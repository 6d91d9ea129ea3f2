"""Generator of ``afsmc_top``: the four-corner controller, stage by stage the integer operations
of ``firmware_model.fixed.controller.fixed_step``.

The step is written once below (``program``) as a list of operations on named registers, in the
kernel's order and with the kernel's formats (every format from the table, every constant from
``FirmwareTables.items()``, loaded with ``$readmemh`` from the files ``afsmc gains export``
writes). A list scheduler places them on one time-multiplexed datapath:

- one 25 x 18 signed multiplier (every product of the table fits it; issue 1 per cycle, result in
  the destination register 3 cycles later), each product kind rounding the shared product with
  its own ``fx_resize``;
- one ``gauss_mu`` pipeline and one ``recip`` FSM;
- adds, subtractions, resizes and the six saturating points as their own small ``fx_resize``
  instances (latency 1, any number per cycle);
- four ``gl_mac_pair`` units, one per corner: one history ring of L samples and two lanes
  (D^-lambda, D^eta) each holding only its corner's weight set, read in the same pass. The MAC
  over the L - 1 older samples starts with the update (``pre``); the corner's ``e`` is written
  and its j = 0 term added when it exists (``fin``), so a corner's GL result is ready
  ``GL_FIN_CYCLES`` after its e instead of L + 3 (the sum is exact in any order: see gl_mac.v).

One corner at a time runs the *front* program (stages 1-8, schedule length ``TF``); then, when all
MACs are done, each corner runs the *back* program (stages 10-11, ``TB``). The same schedule serves
every corner: only the per-corner constants, phi_hat and the MAC unit differ. The generated file
is ``hdl_ref/rtl/afsmc_top.v`` (checked in; tests/test_hdl_top.py checks it is current).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from firmware_model.export import MEMH_PATTERN
from firmware_model.fixed.formats import Fmt, FormatTable, load_table
from firmware_model.fixed.tables import INTERNAL_NAMES, N_INT, SAT_POINTS, build_tables

from hdl_ref import RTL_DIR

MUL_A, MUL_B = 25, 18          # signed operand widths of the shared multiplier
MUL_P = MUL_A + MUL_B          # exact product
# The gauss and recip inputs are registered once between the schedule state and the unit (the
# first P&R of the top, with them decoded combinationally from the state counter, made
# state -> operand mux -> |x - c| * inv_w -> table address the critical path: 42.3 MHz).
UNIT_IN_REG = 1
# gauss_mu with PIPE = 1 (its block-RAM -> product -> add path was then the critical one, 52 MHz)
GAUSS_PIPE = 1
# and PIPE_IN = 1: the |x - c| inv_w product registered before the table index (with the GL reads
# registered, register -> subtract -> multiply -> index compare -> table address was the critical
# path, 17.3 ns = 57.9 MHz)
GAUSS_PIPE_IN = 1
# and PIPE_RD = 1: the table words registered (then block RAM clock-to-out 5.8 ns -> T1 - T0 ->
# interpolation product was the critical path, 17.1 ns = 58.4 MHz)
GAUSS_PIPE_RD = 1
# gl_mac_pair's register between the block-RAM reads and the e x w product (the RAM -> product
# path was the top's critical one: 59.2 MHz); one cycle more from fin to done
GL_RD_REG = 1
# fin (the corner's e written into its ring) -> done of the GL MACs, when the MAC over the older
# samples (started with the update) is already done: the j = 0 read, [register,] product,
# accumulate, requantise (gl_ring)
GL_FIN_CYCLES = 4 + GL_RD_REG
LAT = {"mul": 3, "gauss": 3 + UNIT_IN_REG + GAUSS_PIPE + GAUSS_PIPE_IN + GAUSS_PIPE_RD, "recip": 13 + UNIT_IN_REG, "alu": 1, "glstart": 1}
RECIP_WB = 12                  # recip: y valid 12 cycles after its start cycle (3 + 4 ITER + 1)
FORMATS_INCLUDE = "afsmc_formats.vh"
SIN_COLS = ("z_in", "zd_in", "w_in", "wd_in", "f_in")
ROM_TABLES = ("gauss_table", "recip_seed", "w_int", "w_der")  # loaded by the block modules


@dataclass
class Op:
    kind: str              # mul | add | sub | neg | resize | sat | gauss | recip | glstart
    dst: str | None
    srcs: tuple
    out: str | None        # format (table signal) of the result
    extra: dict = field(default_factory=dict)
    t: int = -1            # scheduled issue cycle
    id: int = 0
    stage: str | None = None  # the firmware stage function (controller.xi_sq, ...) it belongs to


class Program:
    """Registers (name -> Fmt), sources (name -> (verilog expr, Fmt)) and the ops."""

    def __init__(self, table: FormatTable, consts: dict):
        self.t = table
        self.src = {}      # name -> (expr, Fmt)
        self.ops: list[Op] = []
        self.consts = consts
        self.dbg = {}      # internals column -> register name
        self.stage = None  # ops added now belong to this stage (hdl_ref.stages makes its module)

    def reg(self, name, fmt_name):
        self.src[name] = (f"r_{name}", self.t[fmt_name])
        return name

    def op(self, kind, dst, srcs, out, **extra):
        o = Op(kind, dst, tuple(srcs), out, extra, id=len(self.ops), stage=self.stage)
        self.ops.append(o)
        if dst is not None:
            self.reg(dst, out)
        return dst

    def mul(self, dst, a, b, out):
        return self.op("mul", dst, (a, b), out)

    def add(self, dst, a, b, out):
        return self.op("add", dst, (a, b), out)

    def sub(self, dst, a, b, out):
        return self.op("sub", dst, (a, b), out)

    def resize(self, dst, a, out):
        return self.op("resize", dst, (a,), out)

    def sat(self, dst, a, lim, point):
        return self.op("sat", dst, (a, lim), self.fmt_name(a), point=point)

    def fmt_name(self, s):
        return self.src[s][1].name


def program(table: FormatTable, consts: dict) -> tuple[Program, Program]:
    """Front (stages 1-8) and back (10-11) programs of one corner, as fixed_step."""
    f = Program(table, consts)
    for j, col in enumerate(SIN_COLS):
        f.src[f"in{j}"] = (f"in_{col}", table[col])
    for name, (expr, fmt) in consts.items():
        f.src[name] = (expr, fmt)
    f.src["phi"] = ("phi_cur", table["phi"])
    for j in range(5):
        f.dbg[f"{INTERNAL_NAMES[j]}"] = f"in{j}"
    for i in range(4):
        xw = f.mul(f"xw{i}", f"in{i}", f"kx{i}", "x_wide")
        xs = f.sat(f"xs{i}", xw, "clip", "x_clip")
        x = f.resize(f"x{i}", xs, "x")
        f.dbg[f"x{i}"] = x
        ms = None
        for k in range(5):
            m = f.op("gauss", f"mu{i}{k}", (x, f"centre{k}"), "mu")
            f.dbg[f"mu{i}{k}"] = m
            # fx_add(0, m) into mu_sum is the exact value of m rounded once: a resize
            ms = f.resize(f"ms{i}{k}", m, "mu_sum") if ms is None else f.add(f"ms{i}{k}", ms, m, "mu_sum")
        f.dbg[f"mu_sum{i}"] = ms
        r = f.op("recip", f"r{i}", (ms,), "recip")
        f.dbg[f"recip{i}"] = r
        qa = None
        for k in range(5):
            nu = f.mul(f"nu{i}{k}", f"mu{i}{k}", r, "nu")
            f.dbg[f"nu{i}{k}"] = nu
            sq = f.mul(f"sq{i}{k}", nu, nu, "nu_sq")
            qa = f.resize(f"qa{i}{k}", sq, "q_acc") if qa is None else f.add(f"qa{i}{k}", qa, sq, "q_acc")
        f.dbg[f"q{i}"] = f.resize(f"q{i}", qa, "q")
    f.stage = "xi_sq"
    p1 = f.mul("p1", "q0", "q1", "xi2p")
    p2 = f.mul("p2", p1, "q2", "xi2p")
    xi2 = f.mul("xi2", p2, "q3", "xi2")
    f.dbg.update(xi2p0=p1, xi2p1=p2, xi2=xi2)
    f.stage = "sliding_surface"
    a1 = f.mul("a1", "in1", "kv", "s_acc")
    a2 = f.mul("a2", "in0", "cz", "s_acc")
    sa = f.add("sa", a1, a2, "s_acc")
    sw = f.sat("sws", f.resize("sw", sa, "s_wide"), "s_limit", "s")
    s = f.resize("s", sw, "s")
    sb = f.resize("sb", s, "s_b")
    f.stage = "desired_force"
    phi0 = f.resize("phi0", "phi", "phi")       # the phi_hat of this sample, for the record
    phib = f.resize("phib", "phi", "phi_b")
    t1 = f.mul("t1", sb, phib, "t1")
    t2 = f.mul("t2", t1, xi2, "t2")
    fa = f.mul("fa", "khm", t2, "fd_acc")
    fb = f.mul("fb", "kcz", "in1", "fd_acc")
    fm = f.mul("fm", "kmu", s, "fd_acc")
    acc = f.op("neg", "acc1", (fa,), "fd_acc")
    acc = f.sub("acc2", acc, fb, "fd_acc")
    acc = f.sub("acc3", acc, fm, "fd_acc")
    fdw = f.sat("fdws", f.resize("fdw", acc, "fd_wide"), "fd_limit", "fd")
    fd = f.resize("fd", fdw, "fd")
    f.stage = "phi_update"
    s2 = f.mul("s2", s, sb, "s2")
    sx = f.mul("sx", s2, xi2, "sx")
    inc = f.mul("inc", "g2h", sx, "phi_inc")
    leak = f.mul("leak", "m2h", phib, "phi_leak")
    phn = f.add("phn1", "phi", inc, "phi")
    phn = f.sub("phn", phn, leak, "phi")
    f.dbg.update(s=s, s_b=sb, phi=phi0, phi_b=phib, s2=s2, sx=sx, phi_inc=inc, phi_leak=leak, phi_next=phn,
                 t1=t1, t2=t2, fd=fd)
    f.stage = "force_error"
    e1 = f.mul("e1", "kinvf", fd, "e_acc")
    e2 = f.mul("e2", "kf", "in4", "e_acc")
    ew = f.sat("ews", f.resize("ew", f.sub("ea", e1, e2, "e_acc"), "e_wide"), "e_limit", "e")
    e = f.resize("e", ew, "e")
    f.dbg["e"] = e
    f.stage = None
    f.op("glstart", None, (e,), None)

    b = Program(table, consts)
    for name, (expr, fmt) in consts.items():
        b.src[name] = (expr, fmt)
    b.src["e_saved"] = ("e_cur", table["e"])
    b.src["gli"] = ("gli_cur", table["d_int"])
    b.src["gld"] = ("gld_cur", table["d_der"])
    di = b.resize("di", "gli", "d_int")
    dd = b.resize("dd", "gld", "d_der")
    b.stage = "fopid"
    up = b.mul("up", "kp", "e_saved", "u_p")
    uiw = b.mul("uiw", "ki", di, "u_i_wide")
    ui = b.resize("ui", b.sat("uis", uiw, "integral_clamp", "u_i"), "u_i")
    ud = b.mul("ud", "kd", dd, "u_d")
    uu = b.add("uu", b.add("uu1", up, ui, "u_unsat"), ud, "u_unsat")
    u = b.resize("u", b.sat("us", uu, "u_max", "u"), "u")
    b.dbg.update(d_int=di, d_der=dd, u_p=up, u_i=ui, u_d=ud, u_unsat=uu, u=u)
    return f, b


def op_outputs(o: Op) -> tuple:
    """Registers an op writes: its dst and any further ones (``extra["also"]``: a unit with two results)."""
    return ((o.dst,) if o.dst else ()) + tuple(o.extra.get("also", ()))


def op_deps(o: Op) -> tuple:
    """Sources an op waits for: its operands and the flag of its ``when`` (force_program's branches)."""
    return tuple(s for s in (*o.srcs, o.extra.get("when")) if s is not None)


def list_schedule(ops, lat, unit, occupancy: dict, earliest=None, edge_extra=None) -> int:
    """ASAP list scheduling, longest remaining path first. ``lat(o)``: cycles from issue to the
    result in its register; ``unit(o)``: the shared unit it issues on (None: its own ALU);
    ``occupancy[unit]``: 1 = pipelined (one issue per cycle, any free cycle), n > 1 = an FSM busy n
    cycles from its issue (issues in scheduling order); ``earliest(o)``: a lower bound of its issue.
    ``o.extra["after"]`` (an earlier op's result name): o issues at least one cycle after that op
    (an issue order, not a data dependency: hdl_ref.force_top's accumulations).
    ``edge_extra(p, o)``: cycles more than ``lat(p)`` before o may issue on p's result (a result that
    o reads from a synchronous memory rather than a register: hdl_ref.force_top's operand stores).
    Sets every ``o.t``; returns the program length (every result written)."""
    prod = {d: o for o in ops for d in op_outputs(o)}
    lat_of = {o.id: lat(o) for o in ops}
    succ = {o.id: [] for o in ops}
    later = {o.id: [] for o in ops}
    for o in ops:
        for s in op_deps(o):
            if s in prod:
                succ[prod[s].id].append(o.id)
        if "after" in o.extra:
            later[prod[o.extra["after"]].id].append(o.id)
    extra = edge_extra or (lambda p_, o_: 0)
    by_id = {o.id: o for o in ops}
    prio = {}
    for o in reversed(ops):
        prio[o.id] = max(lat_of[o.id] + max((extra(o, by_id[s]) + prio[s] for s in succ[o.id]), default=0),
                         1 + max((prio[s] for s in later[o.id]), default=-1))
    ready = {}
    busy = {u: set() for u, n in occupancy.items() if n == 1}
    free = {u: 0 for u, n in occupancy.items() if n > 1}
    done = set()
    pending = list(ops)
    while pending:
        cand = [o for o in pending if all(s not in prod or prod[s].id in done for s in op_deps(o))
                and ("after" not in o.extra or prod[o.extra["after"]].id in done)]
        cand.sort(key=lambda o: -prio[o.id])
        o = cand[0]
        t = max([ready[s] + extra(prod[s], o) for s in op_deps(o) if s in prod] + [earliest(o) if earliest else 0]
                + ([prod[o.extra["after"]].t + 1] if "after" in o.extra else []))
        u = unit(o)
        if u in busy:
            while t in busy[u]:
                t += 1
            busy[u].add(t)
        elif u is not None:
            t = max(t, free[u])
            free[u] = t + occupancy[u]
        o.t = t
        for d in op_outputs(o):
            ready[d] = t + lat_of[o.id]
        done.add(o.id)
        pending.remove(o)
    return max(o.t + lat_of[o.id] for o in ops)


def _schedule(p: Program) -> int:
    """afsmc_top's schedule: 1 multiplier and 1 gauss issue per cycle, recip not pipelined."""
    return list_schedule(p.ops, lambda o: LAT["alu" if o.kind in ALU_KINDS else o.kind],
                         lambda o: o.kind if o.kind in ("mul", "gauss", "recip") else None,
                         {"mul": 1, "gauss": 1, "recip": RECIP_WB})


def ext(expr, fmt: Fmt, width: int, shift: int = 0) -> str:
    """expr (raw of fmt) as a width-bit signed vector times 2^shift."""
    w = fmt.total_bits
    pad = width - w - shift
    assert pad >= 1 or (fmt.signed and pad >= 0), (expr, fmt.short, width, shift)
    sign = f"{expr}[{w - 1}]" if fmt.signed else "1'b0"
    parts = ([f"{{{pad}{{{sign}}}}}"] if pad else []) + [expr] + ([f"{shift}'d0"] if shift else [])
    return "$signed({" + ", ".join(parts) + "})"


def fp(prefix, fmt_name):
    n = "FMT_" + fmt_name.upper()
    return f".{prefix}_SIGNED({n}_SIGNED), .{prefix}_INT({n}_INT), .{prefix}_FRAC({n}_FRAC)"


ALU_KINDS = ("add", "sub", "neg", "resize", "sat")


def bits(fmt_name):
    return f"FMT_{fmt_name.upper()}_BITS"


def alu_op(o: Op, srcs, v: str) -> tuple[list[str], str | None, str | None]:
    """Verilog of one add / sub / neg / resize / sat op (combinational): its lines (the result is
    the wire v), its checked-overflow wire and its saturation-event expression (or None).
    srcs: (verilog expr, Fmt) per source. Shared by afsmc_top and the stage modules."""
    if o.kind == "resize":
        (ea, fa), = srcs
        return ([f"    wire [{bits(o.out)}-1:0] {v};\n    wire {v}_ovf;",
                 f"    fx_resize #({fp('IN', fa.name)}, {fp('OUT', o.out)}, .RND(0), .OVF(1)) "
                 f"u_{o.dst} (.x({ea}), .y({v}), .ovf({v}_ovf));"], f"{v}_ovf", None)
    if o.kind == "sat":
        (ea, fa), (el, fl) = srcs
        width = max(fa.total_bits, fl.total_bits) + 2
        xa, xl = ext(ea, fa, width), ext(el, fl, width)
        return ([f"    wire signed [{width - 1}:0] {v}_a = {xa};\n    wire signed [{width - 1}:0] {v}_l = {xl};",
                 f"    wire signed [{width - 1}:0] {v}_nl = -{v}_l;",
                 f"    wire {v}_hi = {v}_a > {v}_l;\n    wire {v}_lo = {v}_a < {v}_nl;",
                 f"    wire [{bits(o.out)}-1:0] {v} = {v}_hi ? {v}_l[{fa.total_bits - 1}:0] : "
                 f"({v}_lo ? {v}_nl[{fa.total_bits - 1}:0] : {ea});"], None, f"({v}_hi | {v}_lo)")
    fm = max(s[1].frac_bits for s in srcs)
    width = max(s[1].total_bits + (0 if s[1].signed else 1) + fm - s[1].frac_bits for s in srcs) + 1
    terms = [ext(e, fx, width, fm - fx.frac_bits) for e, fx in srcs]
    expr = {"add": f"{terms[0]} + {terms[-1]}", "sub": f"{terms[0]} - {terms[-1]}", "neg": f"-{terms[0]}"}[o.kind]
    return ([f"    wire signed [{width - 1}:0] {v}_x = {expr};",
             f"    wire [{bits(o.out)}-1:0] {v};\n    wire {v}_ovf;",
             f"    fx_resize #(.IN_SIGNED(1), .IN_INT({width - 1 - fm}), .IN_FRAC({fm}), {fp('OUT', o.out)}, "
             f".RND(0), .OVF(1)) u_{o.dst} (.x({v}_x), .y({v}), .ovf({v}_ovf));"], f"{v}_ovf", None)


class Emitter:
    """afsmc_top's Verilog: its module, units and sequencer; ``datapath`` (the scheduled ops as
    registers, operators and per-state writes) goes through the hooks below, which
    hdl_ref.force_top's emitter overrides."""

    def __init__(self, table, tables, front, back, tf, tb):
        self.t, self.ft, self.f, self.b, self.tf, self.tb = table, tables, front, back, tf, tb
        self.L = []
        self.err_terms = []      # (program, state, ovf wire)
        self.sat_terms = {p: [] for p in SAT_POINTS}
        self.layout = []         # (column name, offset, width, signed) of the dbg bus per corner
        self.alu_kinds = ALU_KINDS

    def w(self, line=""):
        self.L.append(line)


    def run(self) -> str:
        t, ft = self.t, self.ft
        items = {n: (f, a) for n, f, a in ft.items()}
        self.items = items
        u_bits = t["u"].total_bits
        sin_w = sum(t[c].total_bits for c in SIN_COLS)
        # dbg bus layout: every internals column of one corner
        off = 0
        regs = {**{n: self.f.src[r] for n, r in self.f.dbg.items()}, **{n: self.b.src[r] for n, r in self.b.dbg.items()}}
        assert sorted(regs) == sorted(INTERNAL_NAMES), set(INTERNAL_NAMES) ^ set(regs)
        for n in INTERNAL_NAMES:
            fm = regs[n][1]
            self.layout.append((n, off, fm.total_bits, int(fm.signed)))
            off += fm.total_bits
        self.dbg_w = off
        w = self.w
        w("// generated by hdl_ref.top (python -m hdl_ref.top): do not edit.")
        w("// afsmc_top: the fixed-point AFSMC + FOPID controller of firmware_model/fixed/controller.py")
        w("// (fixed_step), four corners on one time-multiplexed datapath, bit for bit.")
        w("// Handshake: start (1 cycle, while busy is low) samples sin = {corner 3, .., corner 0}, each")
        w("// {f_in, wd_in, w_in, zd_in, z_in} raw; done pulses one cycle when u = {u3, .., u0} (format u),")
        w("// phi (phi_hat after the update, format phi), pos (ring position of the next sample), sat_cnt")
        w("// (the model's status[1..6], 32 bits each), err (a checked narrowing overflowed) and dbg")
        w("// (every internals column, layout in hdl_ref.top) are valid; they hold until the next done.")
        w(f"// rst: sequencer, counters, err and phi_hat to zero, then busy stays high {self.ft.config.memory_len} cycles")
        w("// while the GL history is zeroed: the model's reset() (power-on state).")
        w(f"// Cycles from start to done: 4 x {self.tf} (front) + wait for the GL MACs + 4 x {self.tb} (back) + 2.")
        w("`default_nettype none")
        files = self.files or {}
        params = [f"    parameter {n.upper()}_FILE = \"{files.get(n, MEMH_PATTERN.format(name=n))}\"" for n in items]
        w("module afsmc_top #(\n" + ",\n".join(params) + "\n) (clk, rst, start, sin, done, busy, u, phi, pos, sat_cnt, err, dbg);")
        w(f"`include \"{FORMATS_INCLUDE}\"")
        hb = max(1, (ft.config.memory_len - 1).bit_length())
        w("    input  wire clk;\n    input  wire rst;\n    input  wire start;")
        w(f"    input  wire [4*{sin_w}-1:0] sin;")
        w("    output reg  done;\n    output wire busy;")
        w(f"    output wire [4*{bits('u')}-1:0] u;")
        w(f"    output wire [4*{bits('phi')}-1:0] phi;")
        w(f"    output reg  [{hb - 1}:0] pos;")
        w(f"    output reg  [6*32-1:0] sat_cnt;")
        w("    output reg  err;")
        w(f"    output wire [4*{self.dbg_w}-1:0] dbg;")
        w(f"    localparam integer DBG_W = {self.dbg_w};")
        w(f"    localparam [8:0] TF_LAST = 9'd{self.tf - 1}, TB_LAST = 9'd{self.tb - 1};")
        w("    localparam [2:0] PH_IDLE = 3'd0, PH_FRONT = 3'd1, PH_WAIT = 3'd2, PH_BACK = 3'd3, PH_ADV = 3'd4,"
          " PH_CLEAR = 3'd5;")
        w("    reg [2:0] phase;\n    reg [1:0] corner;\n    reg [8:0] st;")
        w("    assign busy = phase != PH_IDLE;")
        w("    wire front = phase == PH_FRONT;\n    wire back = phase == PH_BACK;")
        w("    wire clr = phase == PH_CLEAR;  // after rst: the GL history is zeroed, one entry per cycle")
        # constant tables
        w("    // ---- constants: the $readmemh files of `afsmc gains export`")
        for n, (fm, a) in items.items():
            if n in ROM_TABLES:
                continue
            w(f"    reg [{bits(fm.name)}-1:0] m_{n} [0:{a.size - 1}];")
            w(f"    initial $readmemh({n.upper()}_FILE, m_{n});")
        # inputs
        w(f"    reg [4*{sin_w}-1:0] sin_r;")
        w(f"    wire [{sin_w - 1}:0] sin_c = sin_r[corner*{sin_w} +: {sin_w}];")
        off = 0
        for c in SIN_COLS:
            w(f"    wire [{bits(c)}-1:0] in_{c} = sin_c[{off} +: {t[c].total_bits}];")
            off += t[c].total_bits
        for n, (fm, a) in items.items():
            if n in ROM_TABLES:
                continue
            if a.ndim == 1 and a.size == 4 and n not in ("kx",):
                w(f"    wire [{bits(fm.name)}-1:0] k_{n} = m_{n}[corner];")
        # phi_hat state
        w(f"    reg [{bits('phi')}-1:0] phi_m [0:3];")
        w("    wire [FMT_PHI_BITS-1:0] phi_cur = phi_m[corner];")
        w("    assign phi = {phi_m[3], phi_m[2], phi_m[1], phi_m[0]};")
        w("    integer ci;\n    initial for (ci = 0; ci < 4; ci = ci + 1) phi_m[ci] = {FMT_PHI_BITS{1'b0}};")
        w(f"    reg [{bits('e')}-1:0] e_m [0:3];")
        # outputs per corner in small arrays written at constant word indices (a variable part
        # select into the 8k-bit debug bus made yosys and Icarus crawl)
        w(f"    reg [{bits('u')}-1:0] u_m [0:3];")
        w("    assign u = {u_m[3], u_m[2], u_m[1], u_m[0]};")
        for n, o_, wd, _ in self.layout:
            w(f"    reg [{wd - 1}:0] dbg_{n} [0:3];")
            for c in range(4):
                w(f"    assign dbg[{c}*DBG_W + {o_} +: {wd}] = dbg_{n}[{c}];")
        w("    wire [FMT_E_BITS-1:0] e_cur = e_m[corner];")
        self.units()
        self.seq = []
        self.kinds = {}
        for prog, name in ((self.f, "front"), (self.b, "back")):
            self.datapath(prog, name)
        w("    // ---- the schedule: multiplier operands and register writes per state")
        w("    always @(posedge clk) begin")
        self.L += self.seq
        w("        if (rst | clr) begin  // phi_hat back to its power-on zero, as the model's reset()")
        for c in range(4):
            w(f"            phi_m[{c}] <= {{FMT_PHI_BITS{{1'b0}}}};")
        w("        end")
        w("    end")
        self.control()
        w("endmodule\n`default_nettype wire")
        return "\n".join(self.L) + "\n"

    def multiplier_and_gauss(self, title: str, lint_unused_ovalid: bool) -> None:
        """The shared 25 x 18 multiplier and the outer law's Gaussian membership pipeline, as every top
        built on this emitter declares them (`title` heads the pipeline; a top that never reads the
        pipeline's valid output wraps it in a lint waiver)."""
        ft, w = self.ft, self.w
        w("    // ---- shared 25 x 18 multiplier: operands at issue, product one cycle later")
        w(f"    reg signed [{MUL_A - 1}:0] ma;\n    reg signed [{MUL_B - 1}:0] mb;\n    reg signed [{MUL_P - 1}:0] mp;")
        w("    always @(posedge clk) mp <= ma * mb;")
        gl = ft.gauss_lut
        n_log2 = (len(ft.gauss) - 1).bit_length() - 1
        pad = f", .PIPE_AD({self.GAUSS_PIPE_AD})" if self.GAUSS_PIPE_AD else ""
        ovalid = ("    /* verilator lint_off UNUSEDSIGNAL */\n    wire g_ovalid;\n    /* verilator lint_on UNUSEDSIGNAL */\n"
                  if lint_unused_ovalid else "    wire g_ovalid;\n")
        w(f"    // ---- {title}")
        w("    reg g_valid, g_valid_n;\n    reg [FMT_X_BITS-1:0] g_x, g_c, g_x_n, g_c_n;\n" + ovalid + "    wire [FMT_MU_BITS-1:0] g_mu;")
        w(f"    gauss_mu #({fp('X', 'x')}, .W_INT(FMT_INV_W_INT), .W_FRAC(FMT_INV_W_FRAC), {fp('OUT', 'gauss_table')}, "
          f".SHIFT({gl.shift}), .N_LOG2({n_log2}), .PIPE({GAUSS_PIPE}), .PIPE_IN({GAUSS_PIPE_IN}), .PIPE_RD({GAUSS_PIPE_RD}){pad}, .TABLE_FILE(GAUSS_TABLE_FILE)) u_gauss (.clk(clk), .rst(rst), "
          ".in_valid(g_valid), .x(g_x), .c(g_c), .inv_w(m_inv_w[0]), .out_valid(g_ovalid), .mu(g_mu));")

    def units(self):
        ft, w = self.ft, self.w
        self.multiplier_and_gauss("Gaussian membership pipeline and reciprocal", lint_unused_ovalid=False)
        rl = ft.recip_lut
        w("    reg rc_start, rc_start_n;\n    reg [FMT_MU_SUM_BITS-1:0] rc_x, rc_x_n;\n    wire rc_done, rc_busy, rc_ovf, rc_dz;\n    wire [FMT_RECIP_BITS-1:0] rc_y;")
        w(f"    recip #({fp('X', 'mu_sum')}, {fp('OUT', 'recip')}, .SEED_BITS({rl.seed_bits}), .ITER({rl.iterations}), "
          f".RND(0), .OVF(1), .SEED_FILE(RECIP_SEED_FILE)) u_recip (.clk(clk), .rst(rst), .start(rc_start), .x(rc_x), "
          ".done(rc_done), .busy(rc_busy), .y(rc_y), .ovf(rc_ovf), .div_zero(rc_dz));")
        L = ft.config.memory_len
        hb = max(1, (L - 1).bit_length())
        assert L == 1 << hb, "gl_mac's weight word {wsel, j} needs a power-of-two memory length"
        w("    // ---- GL operators: per corner one history ring and two lanes (D^-lambda, D^eta), each lane")
        w("    // holding only its corner's weight set; the MAC over the older samples starts with the update")
        w("    // (pre), the newest sample e and its j = 0 term come when the corner's e exists (fin)")
        w("    reg [3:0] gl_go, gl_pre;\n    reg gl_adv;\n    wire [3:0] gl_busy;")
        w("    wire [FMT_D_INT_BITS-1:0] gli_y [0:3];\n    wire [FMT_D_DER_BITS-1:0] gld_y [0:3];")
        w("    wire [FMT_D_INT_BITS-1:0] gli_cur = gli_y[corner];\n    wire [FMT_D_DER_BITS-1:0] gld_cur = gld_y[corner];")
        w("    genvar gc;\n    generate for (gc = 0; gc < 4; gc = gc + 1) begin : g_gl")
        w("        /* verilator lint_off UNUSEDSIGNAL */\n        wire gl_done;\n        /* verilator lint_on UNUSEDSIGNAL */")
        w(f"        gl_mac_pair #(.E_INT(FMT_E_INT), .E_FRAC(FMT_E_FRAC), .A_W_INT(FMT_W_INT_INT), .A_W_FRAC(FMT_W_INT_FRAC), "
          f"{fp('A_OUT', 'd_int')}, .B_W_INT(FMT_W_DER_INT), .B_W_FRAC(FMT_W_DER_FRAC), {fp('B_OUT', 'd_der')}, "
          f".ACC_BITS(48), .L({L}), .H({L}), .W_ROW(gc), .W_ROWS(4), .RD_REG({GL_RD_REG}), .RND(0), .OVF(1), "
          ".A_W_FILE(W_INT_FILE), .B_W_FILE(W_DER_FILE)) u_gl (.clk(clk), .rst(rst), .push(clr), .start(1'b0), "
          ".pre(gl_pre[gc]), .fin(gl_go[gc]), .advance(gl_adv | clr), .e_in(clr ? {FMT_E_BITS{1'b0}} : r_e), "
          ".done(gl_done), .busy(gl_busy[gc]), .ya(gli_y[gc]), .yb(gld_y[gc]));")
        w("    end endgenerate")

    # ---- hooks (hdl_ref.force_top's emitter overrides them) ----
    #: registers kept outside the register set (hdl_ref.force_top's operand store): datapath declares
    #: and writes no ``r_<name>`` for them and hands each write to ``store_write``
    stored = frozenset()
    #: the one-hot state vector (hdl_ref.force_top's ONE_HOT_STATE: ``sd[k]`` = the phase's state k) whose
    #: bits select the per-state writes instead of a ``case (st)`` (None: the state counter decoded)
    one_hot = None

    def store_write(self, state: int, dst: str, val: str) -> None:
        raise NotImplementedError

    def alu(self, o: Op, srcs, v, p: Program):
        """(lines, checked-overflow wire, saturation expression) of one combinational op."""
        return alu_op(o, srcs, v)

    def gate(self, o: Op, cond: str) -> str:
        """An op's overflow / saturation event as counted (the model counts only ops it runs)."""
        return cond

    def term_phase(self, o: Op, ph: str) -> str:
        """The condition under which an op's events count (its program's phase)."""
        return ph

    def on_write(self, dst: str, val: str, dbg_of: dict) -> list[str]:
        """Statements beside ``r_<dst> <= val`` (debug copy, state and output registers)."""
        out = []
        if dst in dbg_of:
            out.append(f"dbg_{dbg_of[dst]}[corner] <= {val};")
        if dst == "phn":
            out.append(f"phi_m[corner] <= {val};")
        if dst == "e":
            out.append(f"e_m[corner] <= {val};")
        if dst == "u":
            out.append(f"u_m[corner] <= {val};")
        return out

    #: 1: each product kind's rounded result registered before the destination registers (+1 cycle)
    MUL_WB_REG = 0
    #: gauss_mu's PIPE_AD (|x - c| registered before the product, +1 cycle)
    GAUSS_PIPE_AD = 0

    def mul_issue(self, issue: dict, o: Op, a: str, b: str) -> None:
        """The shared multiplier's operands of product o, loaded at the end of its issue state."""
        issue.setdefault(o.t, []).append(f"ma <= {a}; mb <= {b};")

    def mul_result(self, o: Op, frac: int) -> tuple[int, str, str]:
        """(write state, value, checked-overflow flag or None) of product o (its exact product has
        ``frac`` fraction bits): each product kind (frac, out) rounds the shared product with its own
        fx_resize."""
        w, kinds = self.w, self.kinds
        key = (frac, o.out)
        if key not in kinds:
            k = f"mk{len(kinds)}"
            kinds[key] = k
            w(f"    wire [{bits(o.out)}-1:0] {k}_y;\n    wire {k}_ovf;")
            w(f"    fx_resize #(.IN_SIGNED(1), .IN_INT({MUL_P - 1 - key[0]}), .IN_FRAC({key[0]}), {fp('OUT', o.out)}, "
              f".RND(0), .OVF(1)) u_{k} (.x(mp), .y({k}_y), .ovf({k}_ovf));")
            if self.MUL_WB_REG:
                w(f"    reg [{bits(o.out)}-1:0] {k}_yq;\n    reg {k}_ovq;\n"
                  f"    always @(posedge clk) begin {k}_yq <= {k}_y; {k}_ovq <= {k}_ovf; end")
        k = kinds[key]
        wb, q = 2 + self.MUL_WB_REG, "q" if self.MUL_WB_REG else ""
        return o.t + wb, f"{k}_y{q}", f"{k}_ov{q or 'f'}"

    def unit_op(self, o: Op, srcs, writes: dict, comb: dict, ph: str) -> None:
        """A gauss / recip / GL issue: its decoded inputs (comb) and result writes."""
        if o.kind == "gauss":
            (ex, _), (ec, _) = srcs
            comb.setdefault(o.t, []).append(f"g_valid_n = 1'b1; g_x_n = {ex}; g_c_n = {ec};")
            writes.setdefault(o.t + UNIT_IN_REG + GAUSS_PIPE + GAUSS_PIPE_IN + GAUSS_PIPE_RD + self.GAUSS_PIPE_AD + 2,
                              []).append((o.dst, "g_mu"))
        elif o.kind == "recip":
            (ex, _), = srcs
            comb.setdefault(o.t, []).append(f"rc_start_n = 1'b1; rc_x_n = {ex};")
            writes.setdefault(o.t + UNIT_IN_REG + RECIP_WB, []).append((o.dst, "rc_y"))
            self.err_terms.append((self.term_phase(o, ph), o.t + UNIT_IN_REG + RECIP_WB, self.gate(o, "(rc_ovf | rc_dz)")))
        elif o.kind == "glstart":
            comb.setdefault(o.t, []).append("gl_go[corner] = 1'b1;")
        else:
            raise ValueError(f"op kind {o.kind} has no datapath form")

    def after_case(self, ph: str) -> None:
        if ph == "front":  # the sensor inputs are internals columns too
            for j in range(5):
                self.seq.append(f"        if (st == 9'd0) dbg_{INTERNAL_NAMES[j]}[corner] <= in_{SIN_COLS[j]};")

    def datapath(self, p: Program, name):
        w, t = self.w, self.t
        ph = name
        w(f"    // ---- {name} program: registers and their operators")
        writes = {}     # state -> list of (dst, value expr)
        issue = {}      # state -> list of verilog statements (sequential, multiplier operands)
        comb = {}       # state -> list of blocking statements (gauss / recip inputs)
        for o in p.ops:
            for d in op_outputs(o):
                if d in self.stored:
                    continue
                fm = p.src[d][1]
                w(f"    reg [{bits(fm.name)}-1:0] r_{d};" if fm is not None else f"    reg r_{d};")
        for o in p.ops:
            srcs = [(None, None) if s is None else p.src[s] for s in o.srcs]
            v = f"v_{o.dst}" if o.dst else None
            if o.kind == "mul":
                (ea, fa), (eb, fb) = srcs
                wa, wb = (fa.total_bits + (0 if fa.signed else 1)), (fb.total_bits + (0 if fb.signed else 1))
                if not (wa <= MUL_A and wb <= MUL_B):
                    (ea, fa), (eb, fb), wa, wb = (eb, fb), (ea, fa), wb, wa
                assert wa <= MUL_A and wb <= MUL_B, (o.dst, fa.short, fb.short)
                self.mul_issue(issue, o, ext(ea, fa, MUL_A), ext(eb, fb, MUL_B))
                at, val, ovf = self.mul_result(o, fa.frac_bits + fb.frac_bits)
                writes.setdefault(at, []).append((o.dst, val))
                if ovf:  # (None: the emitter counts the product's overflow its own way)
                    self.err_terms.append((self.term_phase(o, ph), at, self.gate(o, ovf)))
            elif o.kind in self.alu_kinds:
                lines, ovf, sat = self.alu(o, srcs, v, p)
                for line in lines:
                    w(line)
                writes.setdefault(o.t, []).append((o.dst, v))
                if ovf:
                    self.err_terms.append((self.term_phase(o, ph), o.t, self.gate(o, ovf)))
                if sat:
                    self.sat_terms[o.extra["point"]].append((self.term_phase(o, ph), o.t, self.gate(o, sat)))
            else:
                self.unit_op(o, srcs, writes, comb, ph)
        setattr(self, f"{ph}_comb", comb)
        dbg_of = {r: n for n, r in p.dbg.items()}
        w = self.seq.append
        if self.one_hot:  # sd[s] implies the phase: a write of one state is the register's enable
            w("        begin")
            w(f"        (* parallel_case *) case (1'b1)")
        else:
            w(f"        if ({ph}) begin")
            w("        case (st)")
        for s in sorted(set(writes) | set(issue)):
            w(f"        {self.one_hot}[{s}]: begin" if self.one_hot else f"        9'd{s}: begin")
            for stmt in issue.get(s, []):
                w(f"            {stmt}")
            for dst, val in writes.get(s, []):
                if dst in self.stored:
                    self.store_write(s, dst, val)
                else:
                    w(f"            r_{dst} <= {val};")
                for stmt in self.on_write(dst, val, dbg_of):
                    w(f"            {stmt}")
            w("        end")
        w("        default: ;\n        endcase")
        self.after_case(ph)
        w("        end")

    def control(self):
        w = self.w
        w("    // ---- issue of the gauss / recip / GL units (decoded from the schedule state)")
        w("    always @* begin")
        w("        g_valid_n = 1'b0; g_x_n = {FMT_X_BITS{1'b0}}; g_c_n = {FMT_X_BITS{1'b0}};")
        w("        rc_start_n = 1'b0; rc_x_n = {FMT_MU_SUM_BITS{1'b0}}; gl_go = 4'd0; gl_adv = phase == PH_ADV;")
        w("        gl_pre = {4{phase == PH_IDLE && start}};  // the older samples' MACs start with the update")
        for ph in ("front", "back"):
            comb = getattr(self, f"{ph}_comb")
            if not comb:
                continue
            w(f"        if ({ph}) case (st)")
            for s in sorted(comb):
                w(f"            9'd{s}: begin {' '.join(comb[s])} end")
            w("            default: ;\n        endcase")
        w("    end")
        w("    // the gauss / recip operands enter their units one cycle later (UNIT_IN_REG), from registers")
        w("    always @(posedge clk) begin")
        w("        g_valid <= g_valid_n & ~rst; g_x <= g_x_n; g_c <= g_c_n;")
        w("        rc_start <= rc_start_n & ~rst; rc_x <= rc_x_n;")
        w("    end")
        w("    // ---- sequencing, saturation counters (status[1..6]) and the checked-overflow flag")
        w("    always @(posedge clk) begin")
        w("        done <= 1'b0;")
        w("        if (rst) begin")
        w("            phase <= PH_CLEAR; st <= 9'd0; corner <= 2'd0; pos <= 0; sat_cnt <= 0; err <= 1'b0;")
        w("        end else begin")
        w("            case (phase)")
        w("            PH_IDLE: if (start) begin sin_r <= sin; phase <= PH_FRONT; st <= 9'd0; corner <= 2'd0; end")
        w("            PH_FRONT: if (st == TF_LAST) begin st <= 9'd0; corner <= corner + 2'd1;"
          " if (corner == 2'd3) phase <= PH_WAIT; end else st <= st + 9'd1;")
        w("            PH_WAIT: if (gl_busy == 4'd0) begin phase <= PH_BACK; st <= 9'd0; corner <= 2'd0; end")
        w("            PH_BACK: if (st == TB_LAST) begin st <= 9'd0; corner <= corner + 2'd1;"
          " if (corner == 2'd3) phase <= PH_ADV; end else st <= st + 9'd1;")
        w(f"            PH_ADV: begin phase <= PH_IDLE; done <= 1'b1; pos <= (pos == {self.ft.config.memory_len - 1}) ? 0 : pos + 1'b1; end")
        hl = self.ft.config.memory_len - 1
        assert hl < 512, "the clear phase counts in the 9-bit state counter"
        w(f"            PH_CLEAR: if (st == 9'd{hl}) begin phase <= PH_IDLE; st <= 9'd0; end else st <= st + 9'd1;")
        w("            default: phase <= PH_IDLE;\n            endcase")
        for k, pt in enumerate(SAT_POINTS):
            terms = self.sat_terms[pt]
            if terms:
                inc = " + ".join(f"{{31'd0, ({ph} && st == 9'd{s} && {c})}}" for ph, s, c in terms)
                w(f"            sat_cnt[{32 * k} +: 32] <= sat_cnt[{32 * k} +: 32] + {inc};")
        terms = " | ".join(f"({ph} && st == 9'd{s} && {c})" for ph, s, c in self.err_terms)
        w(f"            if ({terms}) err <= 1'b1;")
        w("        end\n    end")


@dataclass
class TopDesign:
    verilog: str
    tf: int
    tb: int
    layout: list          # (internals column, offset, width, signed) in one corner's dbg slice
    dbg_w: int
    sin_layout: list      # (column, offset, width)
    mul_issues: int
    gl_t: int = 0         # front-program state of the GL start
    memory_len: int = 256

    @property
    def cycles(self) -> int:
        """start -> done cycles of one 4-corner update: corners 0-2's front programs, corner 3's up
        to its e (fin), the last term of its GL MACs (GL_FIN_CYCLES; the older samples' terms were
        summed meanwhile, ``design`` checks they are done by then), the WAIT exit, the four back
        programs, ADV/done."""
        return 3 * self.tf + self.gl_t + GL_FIN_CYCLES + 4 * self.tb + 4


def constants(ft) -> dict:
    """Program sources of the firmware constants: name -> (verilog expr in afsmc_top, Fmt)."""
    consts = {}
    for n, fm, a in ft.items():
        if n in ROM_TABLES:
            continue
        if n == "kx":
            for i in range(4):
                consts[f"kx{i}"] = (f"m_kx[{i}]", fm)
        elif n == "centres":
            for k in range(5):
                consts[f"centre{k}"] = (f"m_centres[{k}]", fm)
        elif a.size == 4:
            consts[n] = (f"k_{n}", fm)
        else:
            consts[n] = (f"m_{n}[0]", fm)
    return consts


def programs(table: FormatTable | None = None, tables=None) -> tuple[Program, Program]:
    """The front and back programs (unscheduled) of the controller's formats."""
    table = load_table() if table is None else table
    ft = build_tables(table=table) if tables is None else tables
    return program(table, constants(ft))


def design(tables=None, table: FormatTable | None = None, files: dict | None = None) -> TopDesign:
    """The generated top; ``files`` (table name -> path) replaces the default $readmemh file
    names (``afsmc_<name>.memh`` in the simulator's / synthesiser's working directory)."""
    table = load_table() if table is None else table
    ft = build_tables(table=table) if tables is None else tables
    consts = constants(ft)
    front, back = program(table, consts)
    tf = _schedule(front)
    tb = _schedule(back)
    em = Emitter(table, ft, front, back, tf, tb)
    em.files = files
    text = em.run()
    off, sl = 0, []
    for c in SIN_COLS:
        sl.append((c, off, table[c].total_bits))
        off += table[c].total_bits
    gl_t = next(o.t for o in front.ops if o.kind == "glstart")
    # the static cycle count needs corner 3's e to come after its ring has summed the L - 1 older
    # samples (they start with the update): else fin would wait for them
    assert 3 * tf + gl_t > ft.config.memory_len + 4, (tf, gl_t, ft.config.memory_len)
    return TopDesign(text, tf, tb, em.layout, em.dbg_w, sl, sum(o.kind == "mul" for o in front.ops + back.ops),
                     gl_t, ft.config.memory_len)


TOP_FILE = RTL_DIR / "afsmc_top.v"
TOP_SOURCES = ["fx_resize.v", "gauss_mu.v", "recip.v", "gl_mac.v", "afsmc_top.v"]


def write(path: Path = TOP_FILE) -> TopDesign:
    d = design()
    Path(path).write_text(d.verilog)
    return d


if __name__ == "__main__":
    d = write()
    print(f"{TOP_FILE}: front {d.tf} cycles, back {d.tb} cycles per corner, {d.mul_issues} products")
