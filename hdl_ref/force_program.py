"""The integer inner force loop of ``afsmc-force-fixed`` / ``afsmc-eq-fixed`` as an operation list
(one corner), in the style of ``hdl_ref.top.program``: one op per fixed-point operation of
``firmware_model.fixed.force_loop`` (stage E ``equivalent``, then ``fixed_inner``: ``predict``,
``trim``, ``flow_demand``, ``valve_inversion``, ``spool_command``, ``adapt_kff``), in the model's
order and formats, each op tagged with the stage module it belongs to.

The model's branches become data: both sides are computed and a ``mux`` picks one (the fades of
stage E, the sign of qv in the radicand, the first sample's state in predict, the frozen kff
update); an op that the model runs only on one side carries ``when`` (a flag), and its
checked-overflow and saturation events count only when the flag is set, as the model's status
counts them only when it runs the op. Comparisons are on raws, as the model's (``cmp``: both
operands on the same grid, asserted).

Op kinds beyond top.program's (mul, add, sub, neg, resize, sat): ``abs`` (|a| into out, checked),
``cmp`` (a flag: a <op> b on raws; b None: against 0), ``inside`` (a flag: -l < a < l), ``not`` /
``and`` (flags), ``mux`` (cond ? a : b, raw copy onto out's grid; None = 0), ``clamp_hi`` /
``clamp_lo`` (one-sided saturating points: a > l -> l / a < l -> l), ``clamp`` (a < lo -> lo,
a > hi -> hi, one point). Sequential units (not in the stage modules; the existing blocks):
``sqrt`` (sqrt_fx.v), ``recip`` (recip.v), ``gl`` (the two GL MACs of the trim, gl_mac_pair).

Split stages: ``trim`` runs its GL MACs between the force error and the FOPID trim, so its ops
are the modules ``trim_error`` (ef) and ``trim`` (u_trim from ef and the two GL results);
``valve_inversion`` runs sqrt and recip, so ``valve_radicand`` (pl_n, rad) and ``valve_spool``
(xv_w, xv_ref); ``adapt_kff`` runs a recip, so ``adapt_norm`` (dv2 .. dvms_f) and ``adapt_kff``
(inv_ms .. kff_next, with fixed_inner's frozen-while-saturated gate).
"""

from __future__ import annotations

from firmware_model.fixed.force_tables import FFMT_NAMES, FK_FMT, FK_NAMES, FP_FMT, FP_NAMES
from firmware_model.fixed.formats import FormatTable, load_table

from hdl_ref import FORCE_STAGE_MODULES, top

#: the inner loop's raw sensor row sfull[c] (force_loop.fixed_inner)
SFULL_COLS = ("z_in", "zd_in", "w_in", "wd_in", "f_in", "pl_in", "xv_in")
#: the per-corner state read by the step (force_tables.FS_*), as the stage modules' inputs
STATE_INPUTS = {"fs_fdr": "fd_c", "fs_fdp": "fd_p", "fs_dv": "dv", "fs_xvr": "xv_ref", "fs_kff": "kff",
                "fs_dvms": "dvms"}
#: the stage modules, in step order (None: a sequential unit runs between them)
FORCE_STAGES = FORCE_STAGE_MODULES
#: model function of each stage module (firmware_model.fixed.force_loop)
MODEL_FUNCTION = {"equivalent": "equivalent", "predict": "predict", "trim_error": "trim", "trim": "trim",
                  "flow_demand": "flow_demand", "valve_radicand": "valve_inversion",
                  "valve_spool": "valve_inversion", "spool_command": "spool_command", "adapt_norm": "adapt_kff",
                  "adapt_kff": "adapt_kff"}
FLAG_KINDS = ("cmp", "inside", "not", "and")


class ForceProgram(top.Program):
    """top.Program with flags (1-bit results: Fmt None) and the ``when`` of an op."""

    def __init__(self, table: FormatTable, consts: dict):
        super().__init__(table, consts)
        self.cols = {}       # column name (force_tables.FI_NAMES or a state output) -> register
        self.when = None     # ops added now run only when this flag is set (a model branch)

    def reg(self, name, fmt_name):
        self.src[name] = (f"r_{name}", None if fmt_name is None else self.t[fmt_name])
        return name

    def op(self, kind, dst, srcs, out, **extra):
        if self.when is not None and "when" not in extra:
            extra["when"] = self.when
        return super().op(kind, dst, srcs, out, **extra)

    def col(self, name, reg):
        self.cols[name] = reg
        return reg

    def raw_grid(self, *srcs):
        """The model compares these raws directly: they must share the grid."""
        fr = {self.src[s][1].frac_bits for s in srcs if s is not None}
        assert len(fr) <= 1, ("raw comparison across grids", srcs)

    def cmp(self, dst, a, rel, b=None):
        self.raw_grid(a, b)
        return self.op("cmp", dst, (a, b), None, rel=rel)

    def inside(self, dst, a, lim):
        self.raw_grid(a, lim)
        return self.op("inside", dst, (a, lim), None)

    def mux(self, dst, cond, a, b, out):
        self.raw_grid(*(s for s in (a, b) if s is not None))
        return self.op("mux", dst, (cond, a, b), out)

    def clamp_hi(self, dst, a, lim, point, out=None):
        self.raw_grid(a, lim)
        return self.op("clamp_hi", dst, (a, lim), out or self.fmt_name(a), point=point)

    def clamp_lo(self, dst, a, lim, point, out=None):
        self.raw_grid(a, lim)
        return self.op("clamp_lo", dst, (a, lim), out or self.fmt_name(a), point=point)

    def clamp(self, dst, a, lo, hi, point):
        self.raw_grid(a, lo, hi)
        return self.op("clamp", dst, (a, lo, hi), self.fmt_name(a), point=point)

    def sat(self, dst, a, lim, point):
        self.raw_grid(a, lim)
        return super().sat(dst, a, lim, point)


def constants(table: FormatTable) -> dict:
    """Sources of the inner loop's constants: name (force_tables.FK_NAMES / FP_NAMES) -> (port, Fmt)."""
    out = {}
    for k, n in enumerate(FK_NAMES):
        out[n] = (n, table[FFMT_NAMES[FK_FMT[k]]])
    for k, n in enumerate(FP_NAMES):
        if FP_FMT[k] is not None:
            out[n] = (n, table[FFMT_NAMES[FP_FMT[k]]])
    return out


def _fade(p: ForceProgram, u: str, ax: str) -> str:
    """force_loop.fade: 1 if |x| <= x_on, 0 if |x| >= x_off, else sat(round(slope round(x_off - |x|)), 1)."""
    on = p.cmp(f"eq_{u}_is_on", ax, "le", f"eq_{u}_on")
    off = p.cmp(f"eq_{u}_is_off", ax, "ge", f"eq_{u}_off")
    mid = p.op("and", f"eq_{u}_mid", (p.op("not", f"eq_{u}_n_on", (on,), None),
                                       p.op("not", f"eq_{u}_n_off", (off,), None)), None)
    p.when = mid
    rem = p.sub(f"eq_{u}_rem", f"eq_{u}_off", ax, f"eq_{u}_rem")
    remb = p.resize(f"eq_{u}_rem_b", rem, f"eq_{u}_rem_b")
    fw = p.mul(f"eq_{u}_fw", f"eq_kf{u}", remb, "eq_fade_w")
    fwc = p.clamp_hi(f"eq_{u}_fwc", fw, "eq_one", "eq_fade")  # eq_fade_w and the fades share u1.16
    p.when = None
    tail = p.mux(f"eq_{u}_tail", off, None, fwc, "eq_fade_w")
    return p.col(f"eq_fade_{u}", p.mux(f"eq_fade_{u}", on, "eq_one", tail, f"eq_fade_{u}"))


def program(table: FormatTable | None = None, eq: bool = True) -> ForceProgram:
    """The inner loop of one corner (stage E first when ``eq``: afsmc-eq-fixed), fixed_inner's order."""
    table = load_table() if table is None else table
    p = ForceProgram(table, constants(table))
    for col in SFULL_COLS:
        p.src[col] = (col, table[col])
    for name, (expr, fmt) in p.consts.items():
        p.src[name] = (expr, fmt)
    for name, fmt in STATE_INPUTS.items():
        p.src[name] = (name, table[fmt])
    p.src["fs_started"] = ("fs_started", None)
    p.src["fd_outer"] = ("fd", table["fd"])    # the outer law's Fd (controller.afsmc_outer)
    fd = "fd_outer"
    if eq:
        p.stage = "equivalent"
        d = p.col("eq_d", p.sub("eq_d", "z_in", "w_in", "eq_d"))
        ad = p.op("abs", "eq_ad", (d,), "eq_ad")
        fdd = _fade(p, "d", ad)
        dd = p.col("eq_dd", p.sub("eq_dd", "zd_in", "wd_in", "eq_dd"))
        av = p.op("abs", "eq_av", (dd,), "eq_av")
        fvv = _fade(p, "v", av)
        fa = p.col("eq_fade", p.mul("eq_fade", fdd, fvv, "eq_fade"))
        ck = p.mul("eq_ck", "eq_k_rel", d, "eq_cancel_acc")
        cc = p.mul("eq_cc", "eq_c_rel", dd, "eq_cancel_acc")
        ca = p.add("eq_ca", ck, cc, "eq_cancel_acc")
        cn = p.col("eq_cancel", p.resize("eq_cancel", ca, "eq_cancel"))
        t1 = p.mul("eq_t1", fa, cn, "eq_acc")
        t2 = p.mul("eq_t2", "eq_c_gnd", "wd_in", "eq_acc")
        eqa = p.col("eq_acc", p.add("eq_acc", t1, t2, "eq_acc"))
        fs = p.add("eq_fs", "fd_outer", eqa, "eq_fd_acc")
        # the end stop: x = |d| - d_end beyond d_end (else 0), k_end x, subtracted for d > 0 (added else)
        on = p.cmp("eq_stop_on", ad, "gt", "eq_d_end")
        p.when = on
        xr = p.sub("eq_xr", ad, "eq_d_end", "eq_x")
        p.when = None
        x = p.mux("eq_x", on, xr, None, "eq_x")
        st = p.mul("eq_st", "eq_k_end", x, "eq_stop")
        pos = p.cmp("eq_d_pos", d, "gt")
        # both sides without a ``when``: eq_fd_acc holds either exactly (force_tables.range_proof), so
        # neither can raise the overflow flag the model would count only on its own side
        fsm = p.sub("eq_fs_m", fs, st, "eq_fd_acc")
        fsp = p.add("eq_fs_p", fs, st, "eq_fd_acc")
        fs = p.mux("eq_fs_st", pos, fsm, fsp, "eq_fd_acc")
        fd = p.col("eq_fd", p.resize("eq_fd", p.sat("eq_fss", fs, "eq_fd_lim", "eq_fd_guard"), "fd"))

    p.stage = "predict"
    fdc = p.col("fd_c", p.resize("fd_c", p.sat("fd_cs", fd, "fd_max", "fd_max"), "fd_c"))
    dvw = p.sub("dv_w", "zd_in", "wd_in", "dv_w")
    dv = p.col("dv", p.resize("dv", p.sat("dv_s", dvw, "dv_lim", "dv"), "dv"))
    dvb = p.col("dv_b", p.resize("dv_b", dv, "dv_b"))
    # the first sample (fs_started = 0): the previous values are this sample's (fixed_inner also
    # starts kff at kff0 and predict the previous spool reference at 0)
    first = p.op("not", "first", ("fs_started",), None)
    kff = p.col("kff", p.mux("kff_cur", first, "kff0", "fs_kff", "kff"))
    p.when = first
    fdp0 = p.resize("fdp0", fdc, "fd_p")
    p.when = None
    fdr_prev = p.mux("fdr_prev", first, fdc, "fs_fdr", "fd_c")
    dv_prev = p.mux("dv_prev", first, dv, "fs_dv", "dv")
    fdp_prev = p.mux("fdp_prev", first, fdp0, "fs_fdp", "fd_p")
    xv_prev = p.col("xv_prev", p.mux("xv_prev", first, None, "fs_xvr", "xv_ref"))
    dfr = p.sub("dfr", fdc, fdr_prev, "dfr")
    pdf = p.mul("pdf", "pred", dfr, "pdf")
    fdp = p.col("fd_p", p.add("fd_p", fdc, pdf, "fd_p"))
    dfd = p.col("dfd", p.sub("dfd", fdp, fdp_prev, "dfd"))
    ddv = p.sub("ddv", dv, dv_prev, "ddv")
    pdv = p.mul("pdv", "pred", ddv, "pdv")
    dvp = p.col("dv_p", p.add("dv_p", dv, pdv, "dv_p"))
    ff = p.col("ff", p.mul("ff", "c_ff", dvp, "ff"))

    p.stage = "trim_error"
    e1 = p.mul("e1", "kinvf", fdc, "e_acc")
    e2 = p.mul("e2", "kf", "f_in", "e_acc")
    ef = p.col("ef", p.resize("ef", p.sub("ea", e1, e2, "e_acc"), "ef"))
    p.stage = None
    p.op("gl", "d_int_t", (ef,), "d_int_t")   # the ring write and both GL MACs (L = memory_len)
    p.reg("d_der_t", "d_der_t")
    p.col("d_int_t", "d_int_t")
    p.col("d_der_t", "d_der_t")
    p.stage = "trim"
    up = p.col("up_t", p.mul("up_t", "kp_t", ef, "up_t"))
    uiw = p.mul("ui_t_wide", "ki_t", "d_int_t", "ui_t_wide")
    ui = p.col("ui_t", p.resize("ui_t", p.sat("ui_s", uiw, "ui_lim", "ui_t"), "ui_t"))
    ud = p.col("ud_t", p.mul("ud_t", "kd_t", "d_der_t", "ud_t"))
    ua = p.add("utr1", up, ui, "utr_acc")
    ua = p.add("utr2", ua, ud, "utr_acc")
    ut = p.col("u_trim", p.resize("u_trim", ua, "u_trim"))

    p.stage = "flow_demand"
    kffb = p.col("kff_b", p.resize("kff_b", kff, "kff_b"))
    r1 = p.col("r_rate", p.mul("r_rate", "c_rate", dfd, "r_term"))
    r2 = p.col("r_kf", p.mul("r_kf", "c_kf", fdp, "r_term"))
    r3 = p.col("r_kf_f", p.mul("r_kf_f", "c_kf_f", "f_in", "r_term"))
    r4 = p.col("r_trim", p.mul("r_trim", "c_trim", ut, "r_term"))
    r5 = p.col("r_ff", p.mul("r_ff", kffb, ff, "r_term"))
    r6 = p.col("r_leak", p.mul("r_leak", "c_leak", "pl_in", "r_term"))
    qa = p.add("qa1", r1, r2, "qv_acc")
    qa = p.sub("qa2", qa, r3, "qv_acc")
    qa = p.add("qa3", qa, r4, "qv_acc")
    qa = p.add("qa4", qa, r5, "qv_acc")
    qa = p.col("qv_acc", p.add("qv_acc", qa, r6, "qv_acc"))
    qv = p.col("qv", p.resize("qv", p.sat("qv_s", qa, "qv_lim", "qv_guard"), "qv"))

    p.stage = "valve_radicand"
    pln = p.col("pl_n", p.mul("pl_n", "kpl", "pl_in", "pl_n"))
    pos = p.cmp("qv_pos", qv, "ge")
    p.when = pos
    rsub = p.sub("rad_sub", "one", pln, "rad_w")
    p.when = p.op("not", "qv_neg", (pos,), None)
    radd = p.add("rad_add", "one", pln, "rad_w")
    p.when = None
    radw = p.mux("rad_w", pos, rsub, radd, "rad_w")
    radf = p.clamp_lo("rad_f", radw, "rad_min", "rad_floor")
    rad = p.col("rad", p.resize("rad", radf, "rad"))
    p.stage = None
    sq = p.col("sq", p.op("sqrt", "sq", (rad,), "sq"))
    rsq = p.col("rsq", p.op("recip", "rsq", (sq,), "rsq"))
    p.stage = "valve_spool"
    xvw = p.col("xv_w", p.mul("xv_w", qv, rsq, "xv_w"))
    xvr = p.col("xv_ref", p.resize("xv_ref", p.sat("xv_s", xvw, "xv_max", "xv"), "xv_ref"))

    p.stage = "spool_command"
    dxv = p.col("dxv", p.sub("dxv", xvr, xv_prev, "dxv"))
    u1 = p.mul("u1", "inv_kc", xvr, "u_acc")
    u2 = p.mul("u2", "c_lead", dxv, "u_acc")
    u3 = p.mul("u3", "c_ks", xv_prev, "u_acc")
    u4 = p.mul("u4", "c_ksx", "xv_in", "u_acc")
    uacc = p.add("uacc1", u1, u2, "u_acc")
    uacc = p.add("uacc2", uacc, u3, "u_acc")
    uacc = p.col("u_acc", p.sub("u_acc", uacc, u4, "u_acc"))
    p.col("u", p.resize("u", p.sat("u_s", uacc, "umax_acc", "u"), "u"))

    p.stage = "adapt_norm"
    dv2 = p.col("dv2", p.mul("dv2", dv, dvb, "dv2"))
    ddm = p.sub("ddm", dv2, "fs_dvms", "ddm")
    ddmb = p.resize("ddm_b", ddm, "ddm_b")
    dinc = p.mul("dms_inc", "a_ms", ddmb, "dms_inc")
    dvms = p.col("dvms", p.add("dvms", "fs_dvms", dinc, "dvms"))
    dvf = p.col("dvms_f", p.clamp_lo("dvms_f", dvms, "dvms_floor", "dvms_floor", out="dvms_f"))
    p.stage = None
    inv = p.col("inv_ms", p.op("recip", "inv_ms", (dvf,), "inv_ms"))
    p.stage = "adapt_kff"
    wad = p.col("w_ad", p.mul("w_ad", "g_ad", inv, "w_ad"))
    ed = p.mul("ed", ef, dvb, "ed")
    edb = p.col("ed_b", p.resize("ed_b", ed, "ed_b"))
    incw = p.mul("inc_w", edb, wad, "inc_w")
    inc = p.col("inc", p.resize("inc", p.sat("inc_s", incw, "inc_lim", "inc_guard"), "inc"))
    # fixed_inner: the update is frozen while the valve saturates (on the model's grids)
    ad = p.col("adapt", p.op("and", "adapt", (p.inside("u_in", uacc, "umax_acc"), p.inside("xv_in_lim", xvw, "xv_max")),
                             None))
    p.when = ad
    ks1 = p.add("ks_adapt", kff, inc, "kff_sum")
    p.when = p.op("not", "frozen", (ad,), None)
    ks0 = p.resize("ks_hold", kff, "kff_sum")
    p.when = None
    ks = p.mux("kff_sum", ad, ks1, ks0, "kff_sum")
    ksc = p.clamp("kff_c", ks, "kff_lo", "kff_hi", "kff")
    p.col("kff_next", p.resize("kff_next", ksc, "kff"))
    p.stage = None
    return p


# ---- a schedule estimate of a force-family top (not built: docs/hdl.md) -------------------------
#: issue occupancy and result latency (cycles) per unit: the multiplier and gauss_mu are pipelined
#: (one issue per cycle), sqrt_fx / recip are FSMs (one input at a time per instance), the GL fin
#: of a corner is its own gl_mac_pair; latencies as afsmc_top's (+1: the unit's input register)
UNITS = {"mul": (1, top.LAT["mul"]), "gauss": (1, top.LAT["gauss"]), "recip": (top.RECIP_WB, top.LAT["recip"]),
         "sqrt": (23, 24), "recip_rsq": (top.RECIP_WB, top.LAT["recip"]),
         "recip_inv": (top.RECIP_WB, top.LAT["recip"]), "gl": (1, top.GL_FIN_CYCLES)}


def _unit(o) -> str | None:
    if o.kind == "recip":
        return {"rsq": "recip_rsq", "inv_ms": "recip_inv"}.get(o.dst, "recip")
    if o.kind in ("mul", "gauss", "sqrt"):
        return o.kind
    if o.kind == "gl":
        return None  # one unit per corner: no sharing
    return None


def four_corner_ops(eq: bool = True) -> list:
    """(corner, op, srcs renamed, dst renamed) of the outer law (afsmc_top's front program up to
    phi_update: controller.afsmc_outer) and the force program, for the four corners."""
    front, _ = top.programs()
    outer = [o for o in front.ops if o.stage not in ("force_error",) and o.kind != "glstart"]
    inner = program(eq=eq).ops
    out = []
    for c in range(4):
        for pre, part in (("o.", outer), ("f.", inner)):
            made = {o.dst for o in part if o.dst}
            for o in part:
                srcs = []
                for s in list(o.srcs) + ([o.extra["when"]] if "when" in o.extra else []):
                    if s is None:
                        continue
                    if s == "fd_outer":
                        srcs.append(f"o.fd@{c}")
                    else:
                        srcs.append(f"{pre}{s}@{c}" if s in made else s)
                out.append((c, o, srcs, f"{pre}{o.dst}@{c}" if o.dst else None))
    return out


def schedule_estimate(eq: bool = True, memory_len: int = 64) -> dict:
    """List schedule (longest remaining path first) of the four corners' ops on one shared
    datapath with UNITS; every corner's GL MAC over the L - 1 older samples starts with the update
    (afsmc_top's split MAC), so its fin waits for cycle L - 1 + 4 at the earliest. Returns the
    cycles from start to the last result and the multiplier's issue count (its lower bound)."""
    ops = four_corner_ops(eq)
    prod = {d: k for k, (_, _, _, d) in enumerate(ops) if d}
    lat = []
    for c, o, srcs, d in ops:
        u = _unit(o)
        lat.append(UNITS[u][1] if u else (UNITS["gl"][1] if o.kind == "gl" else 1))
    succ = {k: [] for k in range(len(ops))}
    for k, (_, _, srcs, _) in enumerate(ops):
        for s in srcs:
            if s in prod:
                succ[prod[s]].append(k)
    prio = {}
    for k in reversed(range(len(ops))):
        prio[k] = lat[k] + max((prio[j] for j in succ[k]), default=0)
    ready, done_t = {}, {}
    busy = {u: set() for u in UNITS}
    free = {u: 0 for u in UNITS}
    pending = set(range(len(ops)))
    while pending:
        cand = [k for k in pending if all(s not in prod or prod[s] in done_t for s in ops[k][2])]
        k = max(cand, key=lambda j: (prio[j], -j))
        c, o, srcs, d = ops[k]
        t = max([ready[s] for s in srcs if s in prod] + [0])
        u = _unit(o)
        if o.kind == "gl":
            t = max(t, memory_len - 1 + 4)
        elif u in ("mul", "gauss"):
            while t in busy[u]:
                t += 1
            busy[u].add(t)
        elif u:
            t = max(t, free[u])
            free[u] = t + UNITS[u][0]
        done_t[k] = t
        if d:
            ready[d] = t + lat[k]
        pending.remove(k)
    end = max(done_t[k] + lat[k] for k in done_t)
    return {"cycles": end + 2, "mul_issues": len(busy["mul"]), "gauss_issues": len(busy["gauss"]),
            "ops": len(ops)}
