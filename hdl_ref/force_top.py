"""Generator of ``force_top``: the whole ``afsmc-eq-fixed`` controller (firmware_model.fixed.force_loop
``fixed_force_step``: the integer AFSMC outer law, stage E, the inner force loop) for four corners
on one time-multiplexed datapath, in the manner of ``afsmc_top`` (hdl_ref.top).

One op list per corner (``program``): afsmc_top's front program up to the phi_hat update (the
model's ``controller.afsmc_outer``; its registers prefixed ``o_``) and the force loop's op list
(``hdl_ref.force_program``: stage E, predict ... adapt_kff), scheduled together by ``top.list_schedule``
on the shared units:

- one 25 x 18 multiplier (every product of both parts fits it), each product kind rounding the shared
  product with its own ``fx_resize`` (afsmc_top's datapath code, ``top.Emitter.datapath``);
- one ``gauss_mu`` pipeline and one ``recip`` (mu_sum -> recip) for the outer law; one ``sqrt_fx``
  (rad -> sq) and two ``recip`` (sq -> rsq, dvms_f -> inv_ms) for the inner loop;
- one ``gl_mac_pair_banked`` (L = the trim memory, 64): the four corners' ef rings in one memory
  (bank = corner) and the D^-lambda / D^eta lanes with the four corners' weight rows (each set
  once), one MAC at a time: corner c's MAC over its L - 1 older samples (``pre``) runs while the
  datapath works on other things (corner 0's from the update's start, corner c's from one cycle
  after corner c-1's result); ``fin`` writes ef and adds its j = 0 term when ef exists;
- adds, resizes, comparisons, muxes and the saturating points as their own small operators.

Issue 13's LUT budget (docs/hdl.md, force_top, session 10): the per-corner state words and phi_hat
are 4-deep shift registers and the inner corner's sensors a copy of the outer's (``ROTATE_CORNERS``:
no 4-way read multiplexers), the results that only products read sit in one block RAM
(``OPERAND_STORE``), the body state is also a one-hot ring (``ONE_HOT_STATE``) and two checked adds
round in their own carry chain (``ROUND_IN_ADD``): all bit for bit the model's, the cycles unchanged.
Session 11: the fifteen saturation counters count each body's events in narrow counters folded into
32-bit totals in a block RAM through one adder, read out by index (``COUNTER_FOLD``).

The two parts of one corner share nothing but Fd, so the schedule is *software pipelined*: body k
(T + 1 cycles, the same static schedule every time) runs the outer law of corner k and the inner
loop of corner k - 1, whose Fd the previous body handed over; five bodies cover the four corners
(the outer half idles in the last, the inner half in the first: their events and writes are gated).
The body's last cycle hands over: the inner corner's state (fd_c, fd_p, dv, xv_ref, kff, dvms,
started) and command, the outer corner's phi_hat and Fd. Then the rings advance and ``done`` pulses.

Constants are ``$readmemh``-loaded from the files of ``afsmc gains export --controller afsmc-eq-fixed``
(parameters ``<NAME>_FILE``, default the exporter's names: outer tables as afsmc_top, the inner
loop's ``il_*``); only the tables the datapath reads are declared. ``python -m hdl_ref.force_top``
writes hdl_ref/rtl/force_top.v (checked in; tests/test_hdl_force_top.py checks it is current).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from firmware_model.export import MEMH_PATTERN
from firmware_model.export.layout import CONTROLLER_EQ, INNER_PREFIX, items_for
from firmware_model.fixed.force_tables import FI_NAMES, FK_NAMES, FSAT_POINTS, build_force_tables
from firmware_model.fixed.formats import FormatTable, load_table
from firmware_model.fixed.tables import INTERNAL_NAMES

from hdl_ref import RTL_DIR, force_program as fpg, force_stages, top
from hdl_ref.top import GL_FIN_CYCLES, GL_RD_REG, LAT, MUL_A, MUL_B, MUL_P, RECIP_WB, UNIT_IN_REG, bits, fp

#: the outer law's saturating points that afsmc_outer runs (status[1..3]), then the inner loop's (status[8..19])
OUTER_SAT = ("x_clip", "s", "fd")
SAT_ORDER = OUTER_SAT + FSAT_POINTS
#: the counter readout's index width (COUNTER_FOLD: cnt_sel = the counter's SAT_ORDER index)
CNT_SEL_W = (len(SAT_ORDER) - 1).bit_length()
#: inner-loop state written back at the hand-over: (state source, the register it takes)
STATE_OUT = (("fs_fdr", "fd_c"), ("fs_fdp", "fd_p"), ("fs_dv", "dv"), ("fs_xvr", "xv_ref"), ("fs_kff", "kff_next"),
             ("fs_dvms", "dvms"))
FORCE_KINDS = ("abs", "cmp", "inside", "not", "and", "mux", "clamp_hi", "clamp_lo", "clamp")
ALU_KINDS = top.ALU_KINDS + FORCE_KINDS
#: fin (cycle t) -> the GL lanes' y, latched with done at the end of cycle t + GL_FIN_CYCLES: read in
#: the next cycle
GL_READ = GL_FIN_CYCLES + 1
#: sqrt_fx: done NB/2 + 1 cycles after its start (22 for rad u2.20 -> sq u1.20), the result
#: written one cycle later (as recip's RECIP_WB)
SQRT_DONE = 22
SQRT_WB = SQRT_DONE + 1
ROM_TABLES = ("gauss_table", "recip_seed", INNER_PREFIX + "trim_w_int", INNER_PREFIX + "trim_w_der")
FILE = RTL_DIR / "force_top.v"
SOURCES = ["fx_resize.v", "fx_resize_rt.v", "gauss_mu.v", "recip.v", "sqrt_fx.v", "gl_mac.v", "force_top.v"]
#: recip instances by result register: (name, input format, output format). The outer law's four
#: 1 / mu_sum run on the dvms_f -> inv_ms instance (``recip_input_shift``), which the inner loop uses
#: once per body: one recip fewer (the schedule still fits, docs/hdl.md)
#: SHARE_RSQ: the inner loop's sq -> rsq on it too (one recip for all six uses per body: 151 cycles per
#: body, 762 per update, <= 10 us above 76.2 MHz), its result clamped to rsq's 17 bits
SHARE_RSQ = True
RECIPS = {"o_r": ("rc", "dvms_f", "inv_ms"), "rsq": ("rc", "dvms_f", "inv_ms") if SHARE_RSQ else ("rs", "sq", "rsq"),
          "inv_ms": ("rc", "dvms_f", "inv_ms")}


def recip_input_shift(x_fmt, y_fmt, unit) -> int:
    """Left shift c of an x (format x_fmt, result y_fmt) into recip instance ``unit`` = (name, its x and
    y formats) that gives the model's result bit for bit: lut.recip's raw result is round(y_newton
    2^-d), d = 30 + L - x.frac - y.frac (L the bit length of |x|), and the Newton value depends only
    on |x|'s bits normalised; x << c has bit length L + c, so with the unit's formats d is the same
    when c = (unit x.frac + unit y.frac) - (x.frac + y.frac). The raw result then saturates at the
    same bound when the two output formats have the same signedness and magnitude bits; an unsigned
    output with fewer magnitude bits takes the unit's raw clamped to its own bound (``recip_clamp``):
    saturating at the wider bound, then the narrower, is saturating at the narrower."""
    t = load_table()
    ux, uy, xf, yf = t[unit[1]], t[unit[2]], t[x_fmt], t[y_fmt]
    c = ux.frac_bits + uy.frac_bits - xf.frac_bits - yf.frac_bits
    assert c >= 0 and xf.total_bits - xf.signed + c <= ux.total_bits - ux.signed, (x_fmt, unit, c)
    m_u, m_y = uy.int_bits + uy.frac_bits, yf.int_bits + yf.frac_bits
    assert uy.signed == yf.signed and (m_u == m_y or (m_u > m_y and not yf.signed)), (y_fmt, unit)
    assert ux.signed or not xf.signed, (x_fmt, unit)
    return c


def recip_clamp(y_fmt, unit) -> int | None:
    """The magnitude bits to clamp the unit's raw result to for a result of format y_fmt (None: the same)."""
    t = load_table()
    m_u, m_y = (t[f].int_bits + t[f].frac_bits for f in (unit[2], y_fmt))
    return m_y if m_y < m_u else None


def _recip_of(dst: str):
    return RECIPS["o_r"] if dst.startswith("o_r") else RECIPS[dst]


def lat(o) -> int:
    """Issue -> result in its register (cycles) of an op of the merged program."""
    if o.kind in ALU_KINDS:
        return LAT["alu"]
    if o.kind == "sqrt":
        return UNIT_IN_REG + SQRT_WB + 1
    if o.kind == "recip":
        return UNIT_IN_REG + recip_wb(_recip_of(o.dst)[0]) + 1
    if o.kind == "gl":
        return GL_READ + 1
    if o.kind == "mul":
        return LAT["mul"] + MUL_WB_REG + MUL_GENERIC
    if o.kind == "gauss":
        return LAT["gauss"] + GAUSS_PIPE_AD
    return LAT[o.kind]


def unit(o):
    if o.kind in ("mul", "gauss", "sqrt"):
        return o.kind
    if o.kind == "recip":
        return _recip_of(o.dst)[0]
    return None


#: recip's OUT_REG (the shifted y registered before its requantisation: +1 cycle): the first P&R
#: with registered events had the dvms_f -> inv_ms recip's y_r -> shift -> round -> y as its
#: critical path (18.1 ns, 55.1 MHz)
RECIP_OUT_REG = 1
#: recip's PIPE (|x| registered with x, the seed word loaded from the block RAM's output register, the
#: Newton product from operand registers into registered partial products, summed one cycle later:
#: +1 + 2 ITER cycles): its state -> operand mux -> 34 x 34 product -> p_r path was the critical one
#: (17.0 ns, 58.8 MHz), and with OUT_REG alone x_r -> |x| -> bit length -> shift -> seed address
RECIP_PIPE = 1
#: recip's NARROW (an unsigned x: the output overflow from y's bit length and the shift, so only the
#: output's window of the shifted y is built): both instances (RECIP_NONNEG makes the shared one unsigned)
RECIP_NARROW = 1
RECIP_ITER = 2                 # the Newton steps RECIP_WB counts (top.RECIP_WB = 3 + 4 ITER + 1)
RECIP_WB_F = RECIP_WB + RECIP_OUT_REG + RECIP_PIPE * (1 + 2 * RECIP_ITER)


#: recip instances whose x is taken as unsigned (its sign bit dropped): x >= 0 for every valid table
#: (mu_sum is unsigned; dvms_f = max(dvms, dvms_floor), and force_tables requires 1 / floor to fit
#: inv_ms: floor > 0). A negative x still gives the model's result: the model's y < 0 into an unsigned
#: output clamps to 0 with the overflow flag (|1/x| >= 2^-x.int is at least one output LSB,
#: ``nonneg_recip``), so the instance's result is replaced by 0 and flagged when x's sign is set. Its
#: |x| negation, its bit length's extra state and the sign handling of its 78-bit output shift go.
RECIP_NONNEG = ("rc",)


def nonneg_recip(unit) -> bool:
    """RECIP_NONNEG for instance (name, x format, y format); asserts the replacement is exact."""
    if unit[0] not in RECIP_NONNEG:
        return False
    t = load_table()
    xf, yf = t[unit[1]], t[unit[2]]
    assert not yf.signed and yf.frac_bits >= xf.int_bits, unit  # the model clamps 1/x for x < 0 to 0, flagged
    return True


def recip_wb(name: str) -> int:
    """Start -> result written, of recip instance ``name``: RECIP_WB_F, and with PIPE one cycle more
    for a signed input (its |x| and bit length in two states)."""
    unit = next(u for u in RECIPS.values() if u[0] == name)
    return RECIP_WB_F + RECIP_PIPE * int(load_table()[unit[1]].signed and not nonneg_recip(unit))


#: each product kind's rounded result registered, then written to its destinations (+1 cycle per
#: product): with the product -> kind's fx_resize -> destination registers in one cycle, mp -> the
#: overflow reductions -> a destination's set/reset was the critical path (15.1 ns, 66.4 MHz: the
#: 45 kinds' results fan out to registers all over the chip)
MUL_WB_REG = 1
#: 1: every product requantised by one run-time-format resize (``_ForceEmitter.product_resize``:
#: shift, rounding and saturation bounds per product from a microcode ROM indexed by the state)
#: instead of one fx_resize per product kind (45), +1 cycle per product (the shift registered)
MUL_GENERIC = 1
#: gauss_mu's PIPE_AD: |x - c| registered before the |x - c| inv_w product (+1 cycle of its latency)
GAUSS_PIPE_AD = 1
#: the per-corner state words (fd_c, fd_p, dv, xv_ref, kff, dvms, started) and phi_hat as 4-deep shift
#: registers advanced at the hand-over (the running corner's word always in entry 3; between updates
#: entry 3 - c holds corner c), and the inner corner's sensor slice a register taken from the outer
#: corner's at the hand-over (the inner loop runs the previous body's outer corner): no 4-way read
#: multiplexers on ~370 bits of state and sensors
ROTATE_CORNERS = True
#: results that only products read, each written by a pipelined unit (the outer law's 20 memberships mu
#: and 20 nu = mu r, and the xi / t / sx / ff products that lengthen no chain), kept in one block RAM
#: (``operand_store``) instead of registers: each is one source of the multiplier's operand multiplexers
#: less (the store's output is one source); read two cycles ahead (address, then the RAM's output
#: register), so a product reading one waits STORE_EXTRA cycles more than on a register
OPERAND_STORE = True
#: the body's state also as a one-hot ring ``sd`` (T + 1 flip-flops, sd[k] = body && st == k): every
#: per-state write, operand select, unit issue and event reads one flip-flop instead of a decode of the
#: 9-bit counter (kept for the clear phase and the product-format ROM's address)
ONE_HOT_STATE = True
#: checked adds whose rounding can ride in the adder's carry chain (``round_in_add``): phi_hat's update
#: and dv_p
ROUND_IN_ADD = True
#: the fifteen 32-bit saturation counters as narrow per-body counters (one bit per event state of the
#: body: mostly 1 bit) folded into 32-bit totals in a 16-word block RAM through one shared adder,
#: one counter per cycle in the body's last len(SAT_ORDER) states (every body, after its last event),
#: read out by index (``cnt_sel`` -> ``cnt_q``, one cycle, while busy is low) instead of a 480-bit
#: register bus that adds in every cycle (False: the ``sat_cnt`` bus as before)
COUNTER_FOLD = True
STORE_EXTRA = 2
OCCUPANCY = {"mul": 1, "gauss": 1, "sqrt": SQRT_WB, **{r[0]: recip_wb(r[0]) for r in RECIPS.values()}}


def product_formats(prods, in_w: int = MUL_P) -> dict:
    """fx_resize_rt's parameters and control words for products (frac of the exact product, result
    Fmt), in order: LS (largest left shift), RB (shift bits), M_LO / M_HI (the range of the outputs'
    magnitude bits M that the mask spans), Y_W (the widest result) and per product the word
    {signed, mask of bits >= M in M_LO .. M_HI - 1, r = frac - out.frac + LS}."""
    ds = [frac - f.frac_bits for frac, f in prods]
    ms = [f.int_bits + f.frac_bits for _, f in prods]
    ls = max(0, -min(ds))
    rb = max(1, (max(ds) + ls).bit_length())
    m_lo, m_hi = min(ms), max(ms)
    y_w = max(f.total_bits for _, f in prods)
    assert m_hi + 2 <= in_w + ls and y_w <= in_w + ls - 1, (m_hi, y_w, in_w, ls)
    mw = m_hi - m_lo
    words = []
    for (frac, f), d, m in zip(prods, ds, ms):
        mask = sum(1 << (i - m_lo) for i in range(m_lo, m_hi) if i >= m)
        words.append((int(f.signed) << (rb + mw)) | (mask << rb) | (d + ls))
    return {"ls": ls, "rb": rb, "m_lo": m_lo, "m_hi": m_hi, "y_w": y_w, "words": words}


def outer_constants(ft) -> dict:
    """afsmc_top's constant sources (top.constants) of the outer law's tables."""
    return top.constants(ft.outer)


def program(ft, table: FormatTable | None = None) -> fpg.ForceProgram:
    """One corner's ops: the outer law (afsmc_top's front program up to phi_update, registers
    ``o_*``, each op ``extra["part"] = "o"``) and the force loop with stage E (``part = "i"``),
    Fd handed over in ``r_fd_hand``; sources named as the force_top module's wires."""
    table = ft.table if table is None else table
    oc = outer_constants(ft)
    front, _ = top.program(table, oc)
    outer = [o for o in front.ops if o.stage != "force_error" and o.kind != "glstart"]
    inner = fpg.program(table, eq=True)
    m = fpg.ForceProgram(table, {})
    made = {o.dst for o in outer if o.dst}
    ren = lambda s: f"o_{s}" if s in made else s  # noqa: E731
    # sources: the corner's sensors (outer corner co, inner corner ci), constants, state
    for j, col in enumerate(top.SIN_COLS):
        m.src[f"in{j}"] = (f"o_{col}", table[col])
    for col in fpg.SFULL_COLS:
        m.src[col] = (f"i_{col}", table[col])
    used = {s for o in outer for s in o.srcs}
    for n, (expr, fm) in oc.items():
        if n in used:
            m.src[n] = (expr, fm)
    for n, (_, fm) in fpg.constants(table).items():
        assert n not in m.src, f"constant {n} named in both parts"
        expr = f"ki_{n}" if n in FK_NAMES else f"m_{INNER_PREFIX}{n}[0]"
        m.src[n] = (expr, fm)
    for s, fmt in fpg.STATE_INPUTS.items():
        m.src[s] = (f"{s}_cur", table[fmt])
    m.src["fs_started"] = ("started[3]" if ROTATE_CORNERS else "started[ci]", None)
    m.src["phi"] = ("phi_cur", table["phi"])
    m.src["fd_hand"] = ("r_fd_hand", table["fd"])
    for o in outer:
        no = dataclasses.replace(o, dst=ren(o.dst) if o.dst else None, srcs=tuple(ren(s) for s in o.srcs),
                                 extra={**o.extra, "part": "o"}, id=len(m.ops))
        m.ops.append(no)
        if no.dst:
            m.reg(no.dst, no.out)
    for o in inner.ops:
        extra = {**o.extra, "part": "i"}
        if o.kind == "gl":
            extra["also"] = ("d_der_t",)
        no = dataclasses.replace(o, srcs=tuple("fd_hand" if s == "fd_outer" else s for s in o.srcs), extra=extra,
                                 id=len(m.ops))
        m.ops.append(no)
        for d in top.op_outputs(no):
            m.reg(d, inner.src[d][1].name if inner.src[d][1] is not None else None)
    m.cols = dict(inner.cols)
    m.dbg = {n: ren(r) for n, r in front.dbg.items() if ren(r) in {o.dst for o in m.ops}}
    if FOLD_ACCUMULATIONS:
        fold_accumulations(m)
        fold_post_chains(m)
    return m


def _readers(m: fpg.ForceProgram) -> tuple[dict, set]:
    """(register -> the ops that read it, the registers a debug column or output reads): what the
    folds below check before they take an intermediate register away."""
    readers = {}
    for o in m.ops:
        for s_ in top.op_deps(o):
            readers.setdefault(s_, []).append(o)
    return readers, set(m.dbg.values()) | set(m.cols.values())


def _drop_ops(m: fpg.ForceProgram, drop: set) -> None:
    """The program without the ops of ids `drop`, renumbered in order."""
    m.ops = [o for o in m.ops if o.id not in drop]
    for j, o in enumerate(m.ops):
        o.id = j


def fold_post_chains(m: fpg.ForceProgram) -> None:
    """Results of one pipelined unit (same result format) that each go through the same chain of
    ``sat`` / ``resize`` ops (their other operands constants or inputs, the same ones): the chain as
    one operator applied to the unit's output as each result is written, the chain's last register
    written then (``extra["post"]`` on the unit op: the chain's ops; ``also``: the last register). The
    outer law's four x_wide -> clip -> x. The intermediate registers must have no other reader and no
    debug column."""
    prod = {d: o for o in m.ops for d in top.op_outputs(o)}
    readers, dbg_regs = _readers(m)
    groups = {}
    for u in m.ops:
        if u.kind not in ("mul", "gauss") or "when" in u.extra or "acc" in u.extra or "also" in u.extra:
            continue
        chain, cur = [], u.dst
        while True:
            nxt = readers.get(cur, [])
            if len(nxt) != 1 or cur in dbg_regs:
                break
            a = nxt[0]
            if (a.kind not in ("sat", "resize") or a.srcs[0] != cur or "when" in a.extra
                    or any(x in prod for x in a.srcs[1:])):
                break
            chain.append(a)
            cur = a.dst
        if chain:
            sig = (u.kind, u.out, tuple((a.kind, a.srcs[1:], a.out, a.extra.get("point")) for a in chain))
            groups.setdefault(sig, []).append((u, chain))
    drop = set()
    for sig, members in groups.items():
        if len(members) < 2:
            continue
        for u, chain in members:
            u.extra = {**u.extra, "post": sig, "also": (chain[-1].dst,)}
            drop |= {a.id for a in chain}
    _drop_ops(m, drop)


#: the outer law's sums of a unit's results (mu_sum: the five memberships, q_acc: the five nu^2) as
#: accumulators written with each result, one adder per sum instead of a resize and four adds with
#: registers of their own (``fold_accumulations``)
FOLD_ACCUMULATIONS = True


def fold_accumulations(m: fpg.ForceProgram) -> None:
    """Fold each chain ``a0 = resize(u0)`` (or ``a1 = add(u0, u1)``), ``a_k = add(a_{k-1}, u_k)`` or
    ``sub(a_{k-1}, u_k)`` (the u_k results of one pipelined unit: the gauss pipeline, or the multiplier
    with one result format) into an accumulator: the chain's last register ``A`` is cleared before
    the body and ``A <= A + u_k`` (or ``A - u_k``) is written with each u_k (``extra["acc"] = A`` on
    the unit ops; the last one also produces A, so A's readers wait for it). add(0, u0) is
    resize(u0) (the exact sum rounded once; for an add head, u0 must fit A's format exactly), and
    the model's order of the adds is kept: each u_k issues after u_{k-1} (``extra["after"]``) and a
    pipelined unit writes in issue order (``design`` asserts it on the schedule). The intermediate
    sums must have no reader but the next add (no debug column); ops under a ``when`` are left alone.
    One operator per accumulator (two with a sub) instead of one per add."""
    t = m.t
    prod = {o.dst: o for o in m.ops if o.dst}
    readers, dbg_regs = _readers(m)
    fmt = lambda f: (f.signed, f.int_bits, f.frac_bits)  # noqa: E731

    def unit_of(name):
        u = prod.get(name)
        if u is None or "when" in u.extra or "acc" in u.extra:
            return None, None
        if u.kind == "gauss":
            return u, ("gauss",)
        if u.kind == "mul":
            fa, fb = (m.src[x][1] for x in u.srcs)
            key = fmt(t[u.out]) if MUL_GENERIC else (fa.frac_bits + fb.frac_bits, u.out)
            return u, ("mul", key)
        return None, None

    drop = set()
    for head in list(m.ops):
        if "when" in head.extra or head.id in drop:
            continue
        if head.kind == "resize":
            u0, key = unit_of(head.srcs[0])
            members = [(u0, False)]
        elif head.kind == "add":
            (u0, key), (u1, k1) = unit_of(head.srcs[0]), unit_of(head.srcs[1])
            f0, fo = m.src[head.srcs[0]][1], t[head.out]
            exact = (f0 is not None and f0.frac_bits <= fo.frac_bits and f0.int_bits <= fo.int_bits
                     and (fo.signed or not f0.signed))
            if u1 is None or k1 != key or not exact or u0 is u1:
                continue
            members = [(u0, False), (u1, False)]
        else:
            continue
        if u0 is None:
            continue
        chain = [head]
        while True:
            cur = chain[-1]
            nxt = readers.get(cur.dst, [])
            if len(nxt) != 1 or cur.dst in dbg_regs:
                break
            a = nxt[0]
            if a.kind not in ("add", "sub") or a.srcs[0] != cur.dst or a.out != head.out or "when" in a.extra:
                break
            u, k = unit_of(a.srcs[1])
            if u is None or k != key or any(u is x for x, _ in members):
                break
            chain.append(a)
            members.append((u, a.kind == "sub"))
        if len(chain) < 2:
            continue
        acc = chain[-1].dst
        for k, (u, sub) in enumerate(members):
            u.extra = {**u.extra, "acc": acc, "acc_k": k, "acc_sub": sub,
                       **({"after": members[k - 1][0].dst} if k else {})}
        members[-1][0].extra["also"] = (acc,)
        drop |= {c.id for c in chain}
    _drop_ops(m, drop)


def operand_store(p: fpg.ForceProgram, T: int) -> list:
    """The operand store's registers (address order) for program p, whose body is T cycles on registers:
    results of a gauss or (ungated) product op whose every reader is a product, taken in program order
    while the body stays T cycles with each read STORE_EXTRA cycles later (the scheduler decides) and
    no product reads two of them (one read port) and no two are written in one state (one write port)."""
    if not OPERAND_STORE:
        return []
    readers, _ = _readers(p)
    cand = [o.dst for o in p.ops if o.kind in ("gauss", "mul") and o.dst and "when" not in o.extra
            and "post" not in o.extra and readers.get(o.dst) and all(r.kind == "mul" for r in readers[o.dst])]
    muls = [o for o in p.ops if o.kind == "mul"]
    chosen = set()
    for d in cand:
        trial = chosen | {d}
        if any(len({s_ for s_ in o.srcs if s_ in trial}) > 1 for o in muls):
            continue
        if _schedule(p, trial) == T and len({o.t + lat(o) - 1 for o in p.ops if o.dst in trial}) == len(trial):
            chosen = trial  # (the body as long, one write per state: a unit's result is written lat - 1 after its issue)
    _schedule(p, set())  # (the caller schedules again with the chosen store)
    return [d for d in cand if d in chosen]


def _schedule(p: fpg.ForceProgram, stored) -> int:
    """top.list_schedule of the body on the shared units, products reading a stored register later."""
    extra = lambda pr, o: STORE_EXTRA if (o.kind == "mul" and pr.dst in stored) else 0  # noqa: E731
    return top.list_schedule(p.ops, lat, unit, OCCUPANCY, edge_extra=extra)


def round_in_add(o, srcs, v, fo):
    """The checked add ``o`` (sources srcs, result format fo) with its half-up rounding in the adder itself
    (ROUND_IN_ADD), or None when it does not apply: when the sum drops RS >= 1 fraction bits and one
    operand b has at most fo.frac + 1 of them, x = a + b rounded is floor((x + 2^(RS-1)) 2^-RS) =
    floor((a_h + b_h + 1) / 2) with a_h = floor(a 2^(fo.frac+1)) and b_h = b 2^(fo.frac+1) exact (a's bits
    below the half bit carry into nothing: b has none there, and half up reads only the half bit), and
    a_h + b_h + 1 is one carry chain ({a_h, 1} + {b_h, 1} = 2 (a_h + b_h + 1)). The rounded value goes
    through fx_resize with no fraction bits to drop (its overflow, clamp and flag as before): the
    rounding's incrementer over the result's magnitude bits goes, bit for bit the same."""
    (ea, fa), (eb, fb) = srcs
    fm = max(fa.frac_bits, fb.frac_bits)
    fh = fo.frac_bits + 1
    if fm - fo.frac_bits < 1 or min(fa.frac_bits, fb.frac_bits) > fh:
        return None
    if fa.frac_bits < fb.frac_bits:
        (ea, fa), (eb, fb) = (eb, fb), (ea, fa)
    k = fa.frac_bits - fh          # a's bits below the half bit, dropped (floor)
    ia = fa.total_bits + (0 if fa.signed else 1) - k
    ib = fb.total_bits + (0 if fb.signed else 1) + fh - fb.frac_bits
    wd = max(ia, ib) + 1           # a_h + b_h + 1 fits
    lines = ["    /* verilator lint_off UNUSEDSIGNAL */",  # (a's bits under the half bit, the sum's two low bits)
             f"    wire signed [{wd + k - 1}:0] {v}_a0 = {top.ext(ea, fa, wd + k)};",
             f"    wire signed [{wd - 1}:0] {v}_a = {v}_a0[{wd + k - 1}:{k}];" if k else
             f"    wire signed [{wd - 1}:0] {v}_a = {v}_a0;",
             f"    wire signed [{wd - 1}:0] {v}_b = {top.ext(eb, fb, wd, fh - fb.frac_bits)};",
             f"    wire signed [{wd}:0] {v}_s = {{{v}_a, 1'b1}} + {{{v}_b, 1'b1}};  // 2 (a_h + b_h + 1)",
             "    /* verilator lint_on UNUSEDSIGNAL */",
             f"    wire signed [{wd - 2}:0] {v}_x = {v}_s[{wd}:2];  // x rounded half up (frac {fo.frac_bits})",
             f"    wire [{top.bits(fo.name)}-1:0] {v};\n    wire {v}_ovf;",
             f"    fx_resize #(.IN_SIGNED(1), .IN_INT({wd - 2 - fo.frac_bits}), .IN_FRAC({fo.frac_bits}), "
             f"{top.fp('OUT', fo.name)}, .RND(0), .OVF(1)) u_{o.dst} (.x({v}_x), .y({v}), .ovf({v}_ovf));"]
    return lines, f"{v}_ovf", None


class _ForceEmitter(top.Emitter):
    """afsmc_top's emitter (its datapath code and hooks) for the pipelined force-family body."""

    MUL_WB_REG = MUL_WB_REG
    GAUSS_PIPE_AD = GAUSS_PIPE_AD

    def __init__(self, table, ft, prog, T, items, store=()):
        super().__init__(table, ft.outer, prog, None, T, 0)
        self.store = list(store)
        self.stored = frozenset(store)
        self.store_writes = []
        self.one_hot = "sd" if ONE_HOT_STATE else None
        self.fft, self.p, self.T, self.items = ft, prog, T, items
        self.alu_kinds = ALU_KINDS
        self.sat_terms = {p: [] for p in SAT_ORDER}
        self.cnt_slots = None
        self.outer_dbg = {r: n for n, r in prog.dbg.items()}
        self.inner_dbg = {r: n for n, r in prog.cols.items() if n in FI_NAMES}
        # fold_accumulations' members: result register -> its op (the accumulator in extra["acc"])
        self.acc_member = {o.dst: o for o in prog.ops if "acc" in o.extra}
        self.accs = sorted({o.extra["acc"] for o in self.acc_member.values()})
        self.acc_val = {}
        self.post_member = {o.dst: o for o in prog.ops if "post" in o.extra}
        self.post_ops = {}

    # hooks
    def alu(self, o, srcs, v, p):
        if ROUND_IN_ADD and o.kind == "add":
            r = round_in_add(o, srcs, v, self.t[o.out])
            if r is not None:
                return r
        return force_stages.alu_op(o, srcs, v, p.src[o.dst][1])

    def gate(self, o, cond):
        w = o.extra.get("when")
        return f"({cond} & r_{w})" if w else cond

    def term_phase(self, o, ph):
        return "b_ov" if o.extra["part"] == "o" else "b_iv"

    def on_write(self, dst, val, dbg_of):
        out = self._dbg_write(dst, val)
        if dst in self.acc_member:  # fold_accumulations: the accumulator takes the result too
            o = self.acc_member[dst]
            a, kind = o.extra["acc"], "sub" if o.extra["acc_sub"] else "add"
            v = f"v_{a}" + ("_sub" if kind == "sub" else "")
            if (a, kind) not in self.acc_val:  # its adder (A + the unit's result), and its subtractor
                self.acc_val[a, kind] = val
                lines, ovf, _ = top.alu_op(top.Op(kind, v[2:], (a, dst), self.p.src[a][1].name),
                                           [(f"r_{a}", self.p.src[a][1]), (val, self.p.src[dst][1])], v)
                for line in lines:
                    self.w(line)
            assert self.acc_val[a, kind] == val, (a, val, self.acc_val[a, kind])
            self.err_terms.append((self.term_phase(o, None), o.t + lat(o) - 1, self.gate(o, f"{v}_ovf")))
            out += [f"r_{a} <= {v};"] + self._dbg_write(a, v)
        if dst in self.post_member:  # fold_post_chains: the chain's operator on the written result
            o = self.post_member[dst]
            sig = o.extra["post"]
            if sig not in self.post_ops:
                k = len(self.post_ops)
                e, f, ops = val, self.p.src[dst][1], []
                for j, (kind, rest, out_f, point) in enumerate(sig[2]):
                    v = f"v_pf{k}_{j}"
                    lines, ovf, sat = top.alu_op(top.Op(kind, v[2:], (None,) + rest, out_f, {"point": point}),
                                                 [(e, f)] + [self.p.src[x] for x in rest], v)
                    for line in lines:
                        self.w(line)
                    ops.append((ovf, sat, point))
                    e, f = v, self.t[out_f]
                self.post_ops[sig] = (val, e, ops)
            v0, e, ops = self.post_ops[sig]
            assert v0 == val, (dst, val, v0)
            at = o.t + lat(o) - 1
            for ovf, sat, point in ops:
                if ovf:
                    self.err_terms.append((self.term_phase(o, None), at, self.gate(o, ovf)))
                if sat:
                    self.sat_terms[point].append((self.term_phase(o, None), at, self.gate(o, sat)))
            fin, = o.extra["also"]
            out += [f"r_{fin} <= {e};"] + self._dbg_write(fin, e)
        return out

    def _dbg_write(self, dst, val):
        if dst in self.outer_dbg:
            return [f"if (ov) dbg_o_{self.outer_dbg[dst]}[co] <= {val};"]
        if dst in self.inner_dbg:
            return [f"if (iv) dbg_i_{self.inner_dbg[dst]}[ci] <= {val};"]
        return []

    def mul_issue(self, issue, o, a, b):
        self.mul_ops.append((o.t, a, b))

    def mul_result(self, o, frac):
        if not MUL_GENERIC:
            return super().mul_result(o, frac)
        # product_resize: the product of issue state t is in mp in state t + 2, shifted in t + 2, rounded
        # and saturated in t + 3, written from gp_y in t + 4
        assert (o.t, frac, self.t[o.out]) in self.gp_ops
        # an ungated product's overflow is counted by the one event of product_resize (its part in the ROM)
        return o.t + 4, f"gp_y_{o.out}", "gp_ovf" if "when" in o.extra else None

    def product_resize(self):
        """One requantisation of the shared product for every product (MUL_GENERIC): fx_resize_rt
        (fx_resize's RND(0) OVF(1) with the format a run-time input) fed from a ROM indexed by the
        state (a block RAM with its output register: read in t + 1 for the product issued in t, whose
        product is in mp in t + 2): the shift, the mask of the output's bits >= M, its signedness,
        and whether its overflow counts when the outer / inner part runs (``product_formats``)."""
        w = self.w
        muls = sorted((o for o in self.p.ops if o.kind == "mul"), key=lambda o: o.t)
        self.gp_ops = [(o.t, sum(self.p.src[s][1].frac_bits for s in o.srcs), self.t[o.out]) for o in muls]
        # the product's overflow counts (as the model's status) when its part runs: the ROM's bits o / i;
        # a product under a `when` has an event of its own (mul_result)
        cnt = [0 if "when" in o.extra else (1 if o.extra["part"] == "o" else 2) for o in muls]
        pf = product_formats([(frac, f) for _, frac, f in self.gp_ops])
        rb, mw, uw = pf["rb"], pf["m_hi"] - pf["m_lo"], pf["rb"] + pf["m_hi"] - pf["m_lo"] + 3
        w(f"    // ---- the product's requantisation (MUL_GENERIC): one fx_resize_rt for the {len(muls)} products, its")
        w("    // format per state in gp_rom: {counted in part i / o, signed, mask of bits >= M, shift r}")
        w(f"    (* ram_style = \"block\" *) reg [{uw - 1}:0] gp_rom [0:511];")
        w(f"    reg [{uw - 1}:0] gp_uc;")
        w("    initial begin")
        seen = set()
        for (t, frac, f), c, word in zip(self.gp_ops, cnt, pf["words"]):
            assert t + 1 not in seen, ("one product per issue state", t)
            seen.add(t + 1)
            w(f"        gp_rom[{t + 1}] = {uw}'h{(c << (uw - 2)) | word:x};  // {f.name}: shift {frac - f.frac_bits}")
        w("    end")
        w("    always @(posedge clk) gp_uc <= gp_rom[st];  // the product issued in state st - 1")
        w(f"    wire [{pf['y_w'] - 1}:0] gp_y;\n    wire gp_ovf;\n    reg [1:0] gp_c1, gp_c2;  // counted when the outer [0] / inner [1] part runs")
        w(f"    always @(posedge clk) begin gp_c1 <= gp_uc[{uw - 1}:{uw - 2}]; gp_c2 <= gp_c1; end")
        w(f"    fx_resize_rt #(.IN_W({MUL_P}), .LS({pf['ls']}), .RB({rb}), .M_LO({pf['m_lo']}), .M_HI({pf['m_hi']}), "
          f".Y_W({pf['y_w']})) u_gp (.clk(clk), .x(mp), .r(gp_uc[{rb - 1}:0]), .mk(gp_uc[{rb + mw - 1}:{rb}]), "
          f".sg(gp_uc[{rb + mw}]), .y(gp_y), .ovf(gp_ovf));")
        # the ungated products' checked overflows: one event (gp_ovf is the product of state st - 4's)
        self.err_terms.append((None, None, "(body & gp_ovf & ((gp_c2[0] & ov) | (gp_c2[1] & iv)))"))
        for n in sorted({f.name for _, _, f in self.gp_ops}):  # each result format's view (its destinations' width)
            w(f"    wire [{bits(n)}-1:0] gp_y_{n} = gp_y[{bits(n)}-1:0];")

    # the body's state k: decoded from the counter, or ONE_HOT_STATE's bit sd[k]
    def in_state(self, k: int, body: bool = True) -> str:
        if self.one_hot:
            return f"{self.one_hot}[{k}]"
        return f"(body && st == 9'd{k})" if body else f"st == 9'd{k}"

    def state_case(self) -> str:
        return "(* parallel_case *) case (1'b1)" if self.one_hot else "if (body) case (st)"

    def state_item(self, k: int) -> str:
        return f"{self.one_hot}[{k}]" if self.one_hot else f"9'd{k}"

    def operand_store_decl(self):
        """The operand store's read side (OPERAND_STORE): each stored register's operand expression is
        the store's output viewed in its format."""
        w, p = self.w, self.p
        p.src = dict(p.src)
        fmts = {p.src[d][1].name: p.src[d][1] for d in self.store}
        self.store_w = max(f.total_bits for f in fmts.values())
        self.store_aw = max(1, (len(self.store) - 1).bit_length())
        w(f"    // ---- the operand store (OPERAND_STORE): {len(self.store)} results that only products read, in one block RAM,")
        w(f"    // address = {{{', '.join(self.store)}}} in order; read {STORE_EXTRA} cycles before the issue (address, output register)")
        w(f"    reg [{self.store_w - 1}:0] os_rd, os_q;")
        for n in sorted(fmts):
            w(f"    wire [{bits(n)}-1:0] os_rd_{n} = os_rd[{bits(n)}-1:0];")
        for d in self.store:
            p.src[d] = (f"os_rd_{p.src[d][1].name}", p.src[d][1])

    def store_write(self, state, dst, val):
        self.store_writes.append((state, dst, val))

    def operand_store_ports(self):
        """Its write port (one write per state: the unit result as the register would take it) and read
        port (the address decoded two states before the reading product's issue)."""
        w, W, A = self.w, self.store_w, self.store_aw
        addr = {d: j for j, d in enumerate(self.store)}
        ws = {}
        for s_, d, val in self.store_writes:
            assert s_ not in ws, ("one operand-store write per state", s_, d, ws.get(s_))
            ws[s_] = (d, val)
        assert sorted(d for d, _ in ws.values()) == sorted(self.store), "each stored register written once per body"
        rd = {}
        for o in self.p.ops:
            if o.kind != "mul":
                continue
            ss = {s_ for s_ in o.srcs if s_ in addr}
            if not ss:
                continue
            d, = ss
            wt = next(s_ for s_, (dd, _) in ws.items() if dd == d)
            # the address is sampled at the end of state t - STORE_EXTRA: after the write's edge (end of wt)
            assert o.t - STORE_EXTRA > wt and o.t - STORE_EXTRA not in rd, (o.dst, o.t, d, wt)
            rd[o.t - STORE_EXTRA] = d
        w(f"    (* ram_style = \"block\", no_rw_check *) reg [{W - 1}:0] os_ram [0:{(1 << A) - 1}];")
        w(f"    reg os_we;\n    reg [{A - 1}:0] os_wa, os_ra;\n    reg [{W - 1}:0] os_wd;")
        w("    always @* begin")
        w(f"        os_we = 1'b0; os_wa = {A}'d0; os_wd = {W}'d0; os_ra = {A}'d0;")
        w(f"        {self.state_case()}")
        for s_ in sorted(ws):
            d, val = ws[s_]
            wd = self.p.src[d][1].total_bits
            v = val if wd == W else f"{{{W - wd}'d0, {val}}}"
            w(f"            {self.state_item(s_)}: begin os_we = 1'b1; os_wa = {A}'d{addr[d]}; os_wd = {v}; end")
        w("            default: ;\n        endcase")
        w(f"        {self.state_case()}")
        for s_ in sorted(rd):
            w(f"            {self.state_item(s_)}: os_ra = {A}'d{addr[rd[s_]]};")
        w("            default: ;\n        endcase")
        w("    end")
        w("    always @(posedge clk) begin")
        w("        if (os_we) os_ram[os_wa] <= os_wd;")
        w("        os_q <= os_ram[os_ra];\n        os_rd <= os_q;")
        w("    end")

    def mul_operands(self):
        """The multiplier's operand registers loaded from one-hot selects decoded a cycle ahead (one
        per distinct operand expression): with ma / mb decoded from the state counter, st ->
        decode -> 90-way operand mux -> mb was the critical path (14.7 ns, 68.0 MHz)."""
        w = self.w
        w("    // ---- the multiplier's operands: ma / mb <= the source whose select is set; a select is")
        w("    // registered in the cycle before its product's issue state (the body's state 0 follows the")
        w("    // hand-over state T or the idle start)")
        for reg, wd, k in (("ma", MUL_A, 1), ("mb", MUL_B, 2)):
            srcs = {}
            for t, *ab in self.mul_ops:
                srcs.setdefault(ab[k - 1], []).append(t)
            w(f"    reg [{len(srcs) - 1}:0] {reg}_sel;")
            w("    always @(posedge clk) begin")
            for j, (e, ts) in enumerate(srcs.items()):
                conds = []
                for t in sorted(set(ts)):
                    conds.append(self.in_state(t - 1) if t > 0 else f"{self.in_state(self.T)} || (phase == PH_IDLE && start)")
                w(f"        {reg}_sel[{j}] <= {' || '.join(conds)};")
            w("    end")
            terms = " | ".join(f"({{{wd}{{{reg}_sel[{j}]}}}} & {e})" for j, e in enumerate(srcs))
            w(f"    always @(posedge clk) {reg} <= {terms};")

    def unit_op(self, o, srcs, writes, comb, ph):
        if o.kind == "gauss":
            return super().unit_op(o, srcs, writes, comb, ph)
        if o.kind in ("recip", "sqrt"):
            (ex, fx), = srcs
            name, flags = (_recip_of(o.dst)[0], "dz") if o.kind == "recip" else ("sq", "bad")
            if o.kind == "recip" and (fx.name, o.out) != _recip_of(o.dst)[1:]:  # a shared instance
                ux = self.t[_recip_of(o.dst)[1]]
                ex = top.ext(ex, fx, ux.total_bits, recip_input_shift(fx.name, o.out, _recip_of(o.dst)))
            wb = recip_wb(name) if o.kind == "recip" else SQRT_WB
            comb.setdefault(o.t, []).append(f"{name}_start_n = 1'b1; {name}_x_n = {ex};")
            at = o.t + UNIT_IN_REG + wb
            nn = o.kind == "recip" and nonneg_recip(_recip_of(o.dst))
            val, ovf = (f"{name}_yv", f"{name}_ovv") if nn else (f"{name}_y", f"{name}_ovf")
            m = recip_clamp(o.out, _recip_of(o.dst)) if o.kind == "recip" else None
            if m is not None:  # a narrower result of a shared recip (SHARE_RSQ): its own bound
                um = self.t[_recip_of(o.dst)[2]].int_bits + self.t[_recip_of(o.dst)[2]].frac_bits
                self.w(f"    wire {name}_hi_{o.out} = |{val}[{um - 1}:{m}];")
                self.w(f"    wire [{bits(o.out)}-1:0] {name}_y_{o.out} = {name}_hi_{o.out} ? {{{m}{{1'b1}}}} : {val}[{m - 1}:0];")
                val, ovf = f"{name}_y_{o.out}", f"{ovf} | {name}_hi_{o.out}"
            writes.setdefault(at, []).append((o.dst, val))
            self.err_terms.append((self.term_phase(o, ph), at, self.gate(o, f"({ovf} | {name}_{flags})")))
            return None
        if o.kind == "gl":
            comb.setdefault(o.t, []).append("gl_fin = iv;")
            at = o.t + GL_READ
            writes.setdefault(at, []).extend([(o.dst, "gli_y"), ("d_der_t", "gld_y")])
            # the unit is idle again: the next corner's MAC over its older samples
            comb.setdefault(at + 1, []).append("gl_pre = iv && ov; gl_bank = co;")
            self.gl_pre_t = at + 1
            return None
        raise ValueError(f"op kind {o.kind} has no datapath form")

    def after_case(self, ph):
        w = self.seq.append
        w(f"        if ({self.in_state(self.T)}) begin  // hand-over: the inner corner's state and command, the outer's phi_hat and Fd")
        w("            if (iv) begin")
        if ROTATE_CORNERS:  # each per-corner word a 4-deep shift register: the next corner's word moves to [3]
            for s, col in STATE_OUT:
                w(f"                {s}_m[0] <= r_{col}; {s}_m[1] <= {s}_m[0]; {s}_m[2] <= {s}_m[1]; {s}_m[3] <= {s}_m[2];")
            w("                started <= {started[2:0], 1'b1}; u_m[ci] <= r_u;")
        else:
            for s, col in STATE_OUT:
                w(f"                {s}_m[ci] <= r_{col};")
            w("                started[ci] <= 1'b1; u_m[ci] <= r_u;")
        w("            end")
        if ROTATE_CORNERS:
            w("            if (ov) begin phi_m[0] <= r_o_phn; phi_m[1] <= phi_m[0]; phi_m[2] <= phi_m[1]; phi_m[3] <= phi_m[2]; end")
            w("            sin_i <= sin_o;  // the outer corner's sensors are the next body's inner corner's")
        else:
            w("            if (ov) phi_m[co] <= r_o_phn;")
        w("            r_fd_hand <= r_o_fd;")
        for a in self.accs:  # fold_accumulations: each sum starts from 0 in the next body
            w(f"            r_{a} <= 0;")
        w("        end")

    # the module
    def run(self) -> str:
        t, T, w = self.t, self.T, self.w
        L = self.fft.tw_int.shape[1]
        self.memory_len = L
        hb = max(1, (L - 1).bit_length())
        sin_w = sum(t[c].total_bits for c in fpg.SFULL_COLS)
        self.sin_w = sin_w
        # debug bus: the outer law's internals columns, then the inner loop's (FI_NAMES order)
        self.layout, off = [], 0
        for part, names in (("o", [n for n in INTERNAL_NAMES if n in self.p.dbg]),
                            ("i", [n for n in FI_NAMES if n in self.p.cols and self.p.cols[n] in self.inner_dbg])):
            for n in names:
                reg = self.p.dbg[n] if part == "o" else self.p.cols[n]
                fm = self.p.src[reg][1]
                wd, sg = (1, 0) if fm is None else (fm.total_bits, int(fm.signed))
                self.layout.append((f"{part}_{n}", off, wd, sg))
                off += wd
        self.dbg_w = off
        st_w = sum(t[fpg.STATE_INPUTS[s]].total_bits for s, _ in STATE_OUT) + 1
        self.st_w = st_w
        w("// generated by hdl_ref.force_top (python -m hdl_ref.force_top): do not edit.")
        w("// force_top: the fixed-point afsmc-eq-fixed controller of firmware_model/fixed/force_loop.py")
        w("// (fixed_force_step: AFSMC outer law, stage E, inner force loop), four corners on one")
        w("// time-multiplexed datapath, bit for bit. Body k (of 5) runs corner k's outer law and corner")
        w(f"// k-1's inner loop on one static schedule of {T} cycles + 1 hand-over cycle.")
        w("// Handshake: start (1 cycle, busy low) samples sin = {corner 3, .., corner 0}, each")
        w("// {xv_in, pl_in, f_in, wd_in, w_in, zd_in, z_in} raw; done pulses when u (4 x u), phi (phi_hat),")
        w("// state (4 x {started, dvms, kff, xv_ref, dv, fd_p, fd_c}), pos (ring position of the next sample),")
        if COUNTER_FOLD:
            w("// err (a checked narrowing or a unit flagged: must stay 0) and dbg (internals, layout in")
            w("// hdl_ref.force_top) are valid until the next done. The saturation counters (status[1..3] x_clip,")
            w("// s, fd, then status[8..19], 32 bits each, wrapping) are read by index while busy is low:")
            w("// cnt_q = counter cnt_sel one cycle after cnt_sel (during an update the fold owns the read port).")
        else:
            w("// sat_cnt (status[1..3] x_clip, s, fd, then status[8..19]), err (a checked narrowing or a unit")
            w("// flagged: must stay 0) and dbg (internals, layout in hdl_ref.force_top) are valid until the next done.")
        w(f"// rst: the model's reset(): state, counters, err to zero, then busy {4 * L} cycles while the rings clear.")
        w("`default_nettype none")
        files = self.files or {}
        params = [f"    parameter {n.upper()}_FILE = \"{files.get(n, MEMH_PATTERN.format(name=n))}\"" for n in self.items]
        w("module force_top #(\n" + ",\n".join(params) + "\n) (clk, rst, start, sin, done, busy, u, phi, state, pos, "
          + ("cnt_sel, cnt_q, " if COUNTER_FOLD else "sat_cnt, ") + "err, dbg);")
        w(f"`include \"{top.FORMATS_INCLUDE}\"")
        w("    input  wire clk;\n    input  wire rst;\n    input  wire start;")
        w(f"    input  wire [4*{sin_w}-1:0] sin;")
        w("    output reg  done;\n    output wire busy;")
        w(f"    output wire [4*{bits('u')}-1:0] u;\n    output wire [4*{bits('phi')}-1:0] phi;")
        w(f"    output wire [4*{st_w}-1:0] state;")
        w(f"    output reg  [{hb - 1}:0] pos;")
        if COUNTER_FOLD:
            w(f"    input  wire [{CNT_SEL_W - 1}:0] cnt_sel;\n    output reg  [31:0] cnt_q;")
        else:
            w(f"    output reg  [{len(SAT_ORDER)}*32-1:0] sat_cnt;")
        w("    output reg  err;")
        w(f"    output wire [4*{self.dbg_w}-1:0] dbg;")
        w(f"    localparam [8:0] T_LAST = 9'd{T};")
        w("    localparam [1:0] PH_IDLE = 2'd0, PH_BODY = 2'd1, PH_ADV = 2'd2, PH_CLEAR = 2'd3;")
        w("    reg [1:0] phase;\n    reg [2:0] it;\n    reg [8:0] st;")
        if self.one_hot:
            w(f"    /* verilator lint_off UNUSEDSIGNAL */\n    reg [{T}:0] sd;  // one-hot body state (ONE_HOT_STATE): sd[k] = body && st == k\n"
              "    /* verilator lint_on UNUSEDSIGNAL */")
            w(f"    initial sd = {T + 1}'d0;")
            w(f"    always @(posedge clk) sd <= rst ? {T + 1}'d0 : {{sd[{T - 1}:0], (phase == PH_IDLE && start) || (sd[{T}] && it != 3'd4)}};")
        w("    assign busy = phase != PH_IDLE;")
        w("    wire body = phase == PH_BODY;\n    wire clr = phase == PH_CLEAR;  // after rst: the rings are zeroed, one entry per cycle")
        w("    // body it: the outer half runs corner co = it (valid: ov), the inner half corner ci = it - 1 (iv);")
        w("    // registers, not decoded from it (they select every per-corner constant and state word)")
        w("    reg ov, iv;\n    reg [1:0] co, ci;")
        w("    wire b_ov = body & ov;\n    wire b_iv = body & iv;")
        w("    // ---- constants: the $readmemh files of `afsmc gains export --controller afsmc-eq-fixed`")
        per_corner = []
        for n, (fm, a) in self.items.items():
            if n in ROM_TABLES:
                continue
            w(f"    reg [{bits(fm.name)}-1:0] m_{n} [0:{a.size - 1}];")
            w(f"    initial $readmemh({n.upper()}_FILE, m_{n});")
            if a.size == 4 and n not in ("kx",):
                per_corner.append((n, fm))
        for n, fm in per_corner:
            if n.startswith(INNER_PREFIX):
                w(f"    wire [{bits(fm.name)}-1:0] ki_{n[len(INNER_PREFIX):]} = m_{n}[ci];")
            else:
                w(f"    wire [{bits(fm.name)}-1:0] k_{n} = m_{n}[co];")
        w(f"    reg [4*{sin_w}-1:0] sin_r;")
        w(f"    wire [{sin_w - 1}:0] sin_o = sin_r[co*{sin_w} +: {sin_w}];")
        if ROTATE_CORNERS:  # the inner corner (it - 1) is the previous body's outer corner: its slice kept
            w(f"    reg [{sin_w - 1}:0] sin_i;\n    initial sin_i = {sin_w}'d0;")
        else:
            w(f"    wire [{sin_w - 1}:0] sin_i = sin_r[ci*{sin_w} +: {sin_w}];")
        off = 0
        for c in fpg.SFULL_COLS:
            wd = t[c].total_bits
            if c in top.SIN_COLS:
                w(f"    wire [{bits(c)}-1:0] o_{c} = sin_o[{off} +: {wd}];")
            w(f"    wire [{bits(c)}-1:0] i_{c} = sin_i[{off} +: {wd}];")
            off += wd
        self.sin_layout = []
        off = 0
        for c in fpg.SFULL_COLS:
            self.sin_layout.append((c, off, t[c].total_bits))
            off += t[c].total_bits
        # state
        # ROTATE_CORNERS: entry 3 - c holds corner c between updates, entry 3 the running corner's
        slot = (lambda c: 3 - c) if ROTATE_CORNERS else (lambda c: c)  # noqa: E731
        cur_o, cur_i = ("3", "3") if ROTATE_CORNERS else ("co", "ci")
        w(f"    reg [{bits('phi')}-1:0] phi_m [0:3];\n    wire [FMT_PHI_BITS-1:0] phi_cur = phi_m[{cur_o}];")
        w(f"    assign phi = {{phi_m[{slot(3)}], phi_m[{slot(2)}], phi_m[{slot(1)}], phi_m[{slot(0)}]}};")
        for s, _ in STATE_OUT:
            fm = fpg.STATE_INPUTS[s]
            w(f"    reg [{bits(fm)}-1:0] {s}_m [0:3];\n    wire [{bits(fm)}-1:0] {s}_cur = {s}_m[{cur_i}];")
        w("    reg [3:0] started;")
        w(f"    reg [{bits('u')}-1:0] u_m [0:3];\n    assign u = {{u_m[3], u_m[2], u_m[1], u_m[0]}};")
        w(f"    reg [{bits('fd')}-1:0] r_fd_hand;  // the outer law's Fd of the corner whose inner loop runs next")
        srow = lambda c: "{" + ", ".join([f"started[{slot(c)}]"] + [f"{s}_m[{slot(c)}]" for s, _ in reversed(STATE_OUT)]) + "}"  # noqa: E731
        w(f"    assign state = {{{', '.join(srow(c) for c in (3, 2, 1, 0))}}};")
        w("    integer ci0;\n    initial begin\n        for (ci0 = 0; ci0 < 4; ci0 = ci0 + 1) begin")
        w("            phi_m[ci0] = {FMT_PHI_BITS{1'b0}}; u_m[ci0] = {FMT_U_BITS{1'b0}};")
        for s, _ in STATE_OUT:
            w(f"            {s}_m[ci0] = 0;")
        w("        end\n        started = 4'd0; r_fd_hand = {FMT_FD_BITS{1'b0}};\n    end")
        for n, o_, wd, _ in self.layout:
            w(f"    reg [{wd - 1}:0] dbg_{n} [0:3];")
            for c in range(4):
                w(f"    assign dbg[{c}*{self.dbg_w} + {o_} +: {wd}] = dbg_{n}[{c}];")
        self.units()
        self.seq = []
        self.kinds = {}
        self.mul_ops = []
        if MUL_GENERIC:
            self.product_resize()
        if self.store:
            self.operand_store_decl()
        self.datapath(self.p, "body")
        if self.store:
            self.operand_store_ports()
        if self.accs:  # (rst clears them too)
            w("    initial begin " + " ".join(f"r_{a} = 0;" for a in self.accs) + " end")
        self.mul_operands()
        w("    // ---- the schedule: multiplier operands, register writes per state, the hand-over")
        w("    always @(posedge clk) begin")
        self.L += self.seq
        w("        if (rst | clr) begin  // the model's reset(): phi_hat and the inner state to zero")
        w("            started <= 4'd0;")
        for a in self.accs:
            w(f"            r_{a} <= 0;")
        for c in range(4):
            w(f"            phi_m[{c}] <= {{FMT_PHI_BITS{{1'b0}}}};")
            for s, _ in STATE_OUT:
                w(f"            {s}_m[{c}] <= 0;")
        w("        end")
        w("    end")
        self.control()
        w("endmodule\n`default_nettype wire")
        return "\n".join(self.L) + "\n"

    def units(self):
        ft, w = self.ft, self.w
        self.multiplier_and_gauss("the outer law's Gaussian membership pipeline", lint_unused_ovalid=True)
        rl = ft.recip_lut
        assert rl.iterations == RECIP_ITER, (rl.iterations, RECIP_ITER)
        w("    // ---- reciprocals (outer mu_sum, inner sq and dvms_f) and the square root")
        self.unit_names = []
        for unit in dict.fromkeys(RECIPS.values()):
            name, xf, yf = unit
            self.unit_names.append((name, xf))
            w(f"    reg {name}_start, {name}_start_n;\n    reg [{bits(xf)}-1:0] {name}_x, {name}_x_n;")
            w(f"    /* verilator lint_off UNUSEDSIGNAL */\n    wire {name}_done, {name}_busy;\n"
              f"    /* verilator lint_on UNUSEDSIGNAL */\n    wire {name}_ovf, {name}_dz;\n    wire [{bits(yf)}-1:0] {name}_y;")
            nn = nonneg_recip(unit)
            xpar = (f".X_SIGNED(0), .X_INT({bits(xf).replace('_BITS', '_INT')}), .X_FRAC({bits(xf).replace('_BITS', '_FRAC')})"
                    if nn else fp('X', xf))
            xin = f"{name}_x[{bits(xf)}-2:0]" if nn else f"{name}_x"
            w(f"    recip #({xpar}, {fp('OUT', yf)}, .SEED_BITS({rl.seed_bits}), .ITER({rl.iterations}), "
              f".RND(0), .OVF(1), .OUT_REG({RECIP_OUT_REG}), .PIPE({RECIP_PIPE}), "
              f"{f'.NARROW({RECIP_NARROW}), ' if RECIP_NARROW and (nn or not self.t[xf].signed) else ''}"
              f".SEED_FILE(RECIP_SEED_FILE)) u_{name} (.clk(clk), .rst(rst), .start({name}_start), "
              f".x({xin}), .done({name}_done), .busy({name}_busy), .y({name}_y), .ovf({name}_ovf), .div_zero({name}_dz));")
            if nn:  # RECIP_NONNEG: a negative x (an invalid table) gives the model's 0, flagged
                assert self.t[xf].signed
                w(f"    reg {name}_neg;  // the sign of the x in flight (its result is read before the next start)")
                w(f"    always @(posedge clk) if ({name}_start) {name}_neg <= {name}_x[{bits(xf)}-1];")
                w(f"    wire [{bits(yf)}-1:0] {name}_yv = {name}_neg ? {{{bits(yf)}{{1'b0}}}} : {name}_y;")
                w(f"    wire {name}_ovv = {name}_neg | {name}_ovf;")
        self.unit_names.append(("sq", "rad"))
        w("    reg sq_start, sq_start_n;\n    reg [FMT_RAD_BITS-1:0] sq_x, sq_x_n;")
        w("    /* verilator lint_off UNUSEDSIGNAL */\n    wire sq_done, sq_busy;\n    /* verilator lint_on UNUSEDSIGNAL */\n"
          "    wire sq_ovf, sq_bad;\n    wire [FMT_SQ_BITS-1:0] sq_y;")
        w(f"    sqrt_fx #({fp('X', 'rad')}, {fp('OUT', 'sq')}, .RND(0), .OVF(1)) u_sq (.clk(clk), .rst(rst), "
          ".start(sq_start), .x(sq_x), .done(sq_done), .busy(sq_busy), .y(sq_y), .ovf(sq_ovf), .bad(sq_bad));")
        L = self.memory_len
        w("    // ---- the trim's GL operators: one history memory holding the four corners' ef rings (bank =")
        w("    // corner) and two lanes (D^-lambda, D^eta) holding the four corners' weight rows (wsel = corner), one")
        w("    // MAC at a time: corner c's MAC over its L - 1 older samples (pre) runs while the outer law works (corner")
        w("    // 0's from the update's start, corner c's after corner c-1's result), its ef and j = 0 term come when")
        w("    // the corner's ef exists (fin)")
        w("    reg gl_fin, gl_pre;\n    reg [1:0] gl_bank;\n    wire gl_adv = phase == PH_ADV;")
        w("    /* verilator lint_off UNUSEDSIGNAL */\n    wire gl_busy, gl_done;\n    /* verilator lint_on UNUSEDSIGNAL */")
        w("    wire [FMT_D_INT_T_BITS-1:0] gli_y;\n    wire [FMT_D_DER_T_BITS-1:0] gld_y;")
        w(f"    gl_mac_pair_banked #(.E_INT(FMT_EF_INT), .E_FRAC(FMT_EF_FRAC), .A_W_INT(FMT_W_INT_INT), .A_W_FRAC(FMT_W_INT_FRAC), "
          f"{fp('A_OUT', 'd_int_t')}, .B_W_INT(FMT_W_DER_INT), .B_W_FRAC(FMT_W_DER_FRAC), {fp('B_OUT', 'd_der_t')}, "
          f".ACC_BITS(48), .L({L}), .H({L}), .BANK_BITS(2), .WSEL_BITS(2), .W_ROW(0), .W_ROWS(4), .RD_REG({GL_RD_REG}), "
          f".RND(0), .OVF(1), .A_W_FILE({(INNER_PREFIX + 'trim_w_int').upper()}_FILE), "
          f".B_W_FILE({(INNER_PREFIX + 'trim_w_der').upper()}_FILE)) "
          "u_gl (.clk(clk), .rst(rst), .push(clr), .start(1'b0), .pre(gl_pre), .fin(gl_fin), .advance(gl_adv | clr), "
          ".bank(gl_bank), .wsel(gl_bank), .e_in(clr ? {FMT_EF_BITS{1'b0}} : r_ef), .done(gl_done), .busy(gl_busy), "
          ".ya(gli_y), .yb(gld_y));")

    def control(self):
        w = self.w
        w("    // ---- unit issues (decoded from the schedule state), registered once before the units")
        w("    always @* begin")
        w("        g_valid_n = 1'b0; g_x_n = {FMT_X_BITS{1'b0}}; g_c_n = {FMT_X_BITS{1'b0}}; gl_fin = 1'b0;")
        w("        gl_pre = phase == PH_IDLE && start;  // corner 0's older samples: with the update")
        w("        gl_bank = clr ? st[7:6] : 2'd0;  // the clear writes bank st[7:6] at position st[5:0]")
        for name, xf in self.unit_names:
            w(f"        {name}_start_n = 1'b0; {name}_x_n = {{{bits(xf)}{{1'b0}}}};")
        comb = self.body_comb
        assert self.memory_len == 64, "the clear's bank / position split of st assumes L = 64"
        w(f"        {self.state_case()}")
        for s in sorted(comb):
            w(f"            {self.state_item(s)}: begin {' '.join(comb[s])} end")
        w("            default: ;\n        endcase")
        w("    end")
        w("    always @(posedge clk) begin")
        w("        g_valid <= g_valid_n & ~rst; g_x <= g_x_n; g_c <= g_c_n;")
        for name, _ in self.unit_names:
            w(f"        {name}_start <= {name}_start_n & ~rst; {name}_x <= {name}_x_n;")
        w("    end")
        w("    // ---- sequencing, saturation counters and the checked-overflow flag")
        # events of one condition in several states (an accumulator's adds, the x clips) are one event:
        # they exclude each other (one state at a time), so the counts do not change
        def merged(terms):
            out = {}
            for ph, s_, c in terms:
                out.setdefault((ph, c), []).append(s_)
            return [(ph, ss, c) for (ph, c), ss in out.items()]

        self.err_terms = merged(self.err_terms)
        self.sat_terms = {p: merged(v) for p, v in self.sat_terms.items()}
        n_ev = len(self.err_terms) + sum(len(v) for v in self.sat_terms.values())
        w(f"    reg [{n_ev - 1}:0] ev_q;")
        w("    always @(posedge clk) begin")
        w("        done <= 1'b0;")
        w("        if (rst) begin")
        w("            phase <= PH_CLEAR; st <= 9'd0; it <= 3'd0; pos <= 0; " + ("" if COUNTER_FOLD else "sat_cnt <= 0; ")
          + "err <= 1'b0;"
          " ov <= 1'b0; iv <= 1'b0; co <= 2'd0; ci <= 2'd0;")
        w("        end else begin")
        w("            case (phase)")
        w("            PH_IDLE: if (start) begin sin_r <= sin; phase <= PH_BODY; st <= 9'd0; it <= 3'd0;"
          " ov <= 1'b1; iv <= 1'b0; co <= 2'd0; ci <= 2'd3; end")
        w("            PH_BODY: if (st == T_LAST) begin st <= 9'd0; it <= it + 3'd1; co <= co + 2'd1; ci <= ci + 2'd1;"
          " iv <= 1'b1; ov <= it != 3'd3; if (it == 3'd4) phase <= PH_ADV; end else st <= st + 9'd1;")
        L = self.memory_len
        w(f"            PH_ADV: begin phase <= PH_IDLE; done <= 1'b1; pos <= (pos == {L - 1}) ? 0 : pos + 1'b1; end")
        w(f"            PH_CLEAR: if (st == 9'd{4 * L - 1}) begin phase <= PH_IDLE; st <= 9'd0; end else st <= st + 9'd1;")
        w("            default: phase <= PH_IDLE;\n            endcase")
        # every event (a saturating op clamped, a checked narrowing overflowed) is registered in the
        # cycle after its op and counted from the register: the first P&R had the op -> the 250-term OR
        # into err as its critical path (18.1 ns, 55 MHz)
        events = [(ph, s_, c) for ph, s_, c in self.err_terms]
        sat_at = []
        for pt in SAT_ORDER:
            terms = self.sat_terms[pt]
            assert terms, f"saturating point {pt} has no op"
            sat_at.append((len(events), len(terms)))
            events += terms
        n_err = len(self.err_terms)
        if not COUNTER_FOLD:
            for k, (first, n) in enumerate(sat_at):
                inc = " + ".join(f"{{31'd0, ev_q[{first + j}]}}" for j in range(n))
                w(f"            sat_cnt[{32 * k} +: 32] <= sat_cnt[{32 * k} +: 32] + {inc};")
        w(f"            if (|ev_q[{n_err - 1}:0]) err <= 1'b1;")
        self.events = events
        w("        end\n    end")
        if COUNTER_FOLD:
            self.counter_fold(sat_at)
        w(f"    // the events of the cycle: checked overflows [{n_err - 1}:0], then each saturating point's ops")
        def term(ph, ss, c):
            if ss == [None]:
                return c
            at = " || ".join(self.in_state(s_, body=False) for s_ in sorted(ss))
            return f"({ph} && {at if len(ss) == 1 else '(' + at + ')'} && {c})"

        bus = ", ".join(term(*e) for e in reversed(events))
        w(f"    always @(posedge clk) ev_q <= rst ? {len(events)}'d0 : {{{bus}}};")

    def counter_fold(self, sat_at):
        """COUNTER_FOLD: counter k's events of one body in a narrow counter n_k (as many bits as the
        body has event states for it), folded into its 32-bit total (word k of a 16 x 32 block RAM)
        in its slot: one of the body's last len(SAT_ORDER) states, at least two after its last event
        state (the event's register, then n_k's), so every body's events are in the totals by the
        body's end (body 4's last slot writes in the advance cycle, before done). The fold of slot f:
        the RAM's read address (the slot's counter, from st[3:0] of state f - 2) registered in state
        f - 1, so its output holds the total in state f; in state f the total plus n_k into the sum
        register, n_k cleared; the write (the RAM's other port) in state f + 1. The read port serves
        the readout (cnt_sel -> cnt_q, the RAM's output register) while busy is low. PH_CLEAR (rst)
        writes 0 to every word (the sum register held at 0 by its synchronous reset)."""
        w, T = self.w, self.T
        n_sat = len(SAT_ORDER)
        last, width = [], []
        for pt in SAT_ORDER:
            states = [s_ for _, ss, _ in self.sat_terms[pt] for s_ in ss]
            assert None not in states, pt  # a counted event belongs to a body state
            last.append(max(states))
            width.append(len(states).bit_length())  # one event per state and body at most
        order = sorted(range(n_sat), key=lambda k: (last[k], k))
        slots = {k: T - n_sat + 1 + j for j, k in enumerate(order)}  # the body's last n_sat states
        for k, f in slots.items():
            assert f >= last[k] + 2, (SAT_ORDER[k], f, last[k])
        # st[3:0] of state f - 2 names slot f's counter: the slots lie in 16 consecutive states
        assert n_sat <= 16 and (1 << CNT_SEL_W) >= n_sat and min(slots.values()) >= 2
        self.cnt_slots = {SAT_ORDER[k]: f for k, f in slots.items()}
        nw = max(width)
        w("    // ---- saturation counters (COUNTER_FOLD): per-body narrow counts folded into 32-bit totals")
        w(f"    (* ram_style = \"block\", no_rw_check *) reg [31:0] cnt_ram [0:{(1 << CNT_SEL_W) - 1}];"
          "  // word k: counter k (SAT_ORDER)")
        w(f"    reg [{CNT_SEL_W - 1}:0] cnt_fa, cnt_fb, cnt_wa;  // slot f's counter in states f - 1, f; the write's")
        w("    reg [31:0] cnt_sum;\n    reg cnt_we;")
        w(f"    wire [{CNT_SEL_W - 1}:0] cnt_ra = busy ? cnt_fa : cnt_sel;")
        fold = {k: self.in_state(f, body=False) for k, f in slots.items()}
        for k, (first, n) in enumerate(sat_at):
            if width[k] == 1:  # one event state: a flag
                nxt = f"(cnt_n{k} | ev_q[{first}])"
            else:
                nxt = f"cnt_n{k} + " + " + ".join(f"{{{width[k] - 1}'d0, ev_q[{first + j}]}}" for j in range(n))
            w(f"    reg [{width[k] - 1}:0] cnt_n{k};  // {SAT_ORDER[k]}: last event state {last[k]}, folded in state {slots[k]}")
            w(f"    always @(posedge clk) cnt_n{k} <= (rst || {fold[k]}) ? {width[k]}'d0 : {nxt};")
        sel = " | ".join(f"({{{nw}{{{fold[k]}}}}} & " + (f"cnt_n{k}" if width[k] == nw else
                                                           f"{{{nw - width[k]}'d0, cnt_n{k}}}") + ")"
                         for k in order)
        w(f"    wire [{nw - 1}:0] cnt_nsel = {sel};")
        w(f"    wire cnt_fold = {' | '.join(fold[k] for k in order)};")
        w("    always @(posedge clk) begin")
        w(f"        case (st[{CNT_SEL_W - 1}:0])  // the counter of the slot two states on")
        for k in order:
            w(f"        {CNT_SEL_W}'d{(slots[k] - 2) % 16}: cnt_fa <= {CNT_SEL_W}'d{k};")
        w(f"        default: cnt_fa <= {CNT_SEL_W}'d0;\n        endcase")
        w("        cnt_fb <= cnt_fa;")
        w(f"        if (phase == PH_CLEAR) begin cnt_sum <= 32'd0; cnt_wa <= st[{CNT_SEL_W - 1}:0]; cnt_we <= 1'b1; end")
        w(f"        else begin cnt_sum <= cnt_q + {{{32 - nw}'d0, cnt_nsel}}; cnt_wa <= cnt_fb; cnt_we <= cnt_fold; end")
        w("    end")
        w("    always @(posedge clk) begin  // the RAM: read port (fold / readout), write port")
        w("        cnt_q <= cnt_ram[cnt_ra];")
        w("        if (cnt_we) cnt_ram[cnt_wa] <= cnt_sum;")
        w("    end")


@dataclass
class ForceTopDesign:
    verilog: str
    t_body: int           # schedule length of one body (the hand-over cycle comes after)
    layout: list          # (dbg column "o_<internals>" / "i_<FI name>", offset, width, signed) per corner
    dbg_w: int
    sin_layout: list      # (column, offset, width) of one corner's sin slice
    st_w: int
    mul_issues: int
    gl_t: int
    memory_len: int
    tables: list          # the $readmemh tables it loads (export names)
    cnt_slots: dict | None = None  # COUNTER_FOLD: saturating point -> the body state its count folds in
                                   # (None: the sat_cnt bus)

    @property
    def cycles(self) -> int:
        """start -> done of one 4-corner update: the start cycle, five bodies of T + 1 cycles and the
        advance (done high in the cycle after it)."""
        return 5 * (self.t_body + 1) + 2


def design(ft=None, files: dict | None = None) -> ForceTopDesign:
    """The generated top for ForceTables ``ft`` (None: the afsmc-eq default gains); ``files``
    (export table name -> path) replaces the default $readmemh file names."""
    ft = default_tables() if ft is None else ft
    table = ft.table
    p = program(ft)
    store = operand_store(p, _schedule(p, set()))
    T = _schedule(p, set(store))
    # fold_accumulations: each sum's terms written in the model's order (pipelined units: written in
    # issue order), the last one (which produces the sum for its readers) after the others
    accs = {}
    for o in p.ops:
        if "acc" in o.extra:
            accs.setdefault(o.extra["acc"], []).append(o)
    for a, ms in accs.items():
        ts = [o.t for o in sorted(ms, key=lambda o: o.extra["acc_k"])]
        assert ts == sorted(set(ts)) and "also" in max(ms, key=lambda o: o.t).extra, (a, ts)
    items = {n: (f, a) for n, f, a in items_for(CONTROLLER_EQ, ft)}
    exprs = {p.src[s][0] for o in p.ops for s in top.op_deps(o) if s in p.src}
    # and the constants of the folded chains' operators (fold_post_chains)
    exprs |= {p.src[x][0] for o in p.ops if "post" in o.extra for c in o.extra["post"][2] for x in c[1] if x in p.src}

    def reads(n):  # the datapath reads table n (a memory word, a per-corner wire or a unit's file)
        inner = n[len(INNER_PREFIX):] if n.startswith(INNER_PREFIX) else None
        return (n in ROM_TABLES or n == "inv_w" or f"k_{n}" in exprs or any(e.startswith(f"m_{n}[") for e in exprs)
                or (inner is not None and f"ki_{inner}" in exprs))

    keep = {n: v for n, v in items.items() if reads(n)}
    em = _ForceEmitter(table, ft, p, T, keep, store)
    em.files = files
    text = em.run()
    gl_t = next(o.t for o in p.ops if o.kind == "gl")
    L = ft.tw_int.shape[1]
    # the static schedule: corner 0's fin (body 1) after its MAC over the L - 1 older samples (from the
    # update's start), corner c's fin (body c + 1) after its MAC that began one cycle after corner
    # c-1's result (body c); the MAC reads L - 1 samples, then product, accumulate: L + 3 + RD_REG
    mac = L + 3 + GL_RD_REG
    assert (T + 1) + gl_t > mac and (T + 1) + gl_t - em.gl_pre_t > mac, (T, gl_t, em.gl_pre_t, L)
    return ForceTopDesign(text, T, em.layout, em.dbg_w, em.sin_layout, em.st_w, sum(o.kind == "mul" for o in p.ops),
                          gl_t, L, list(keep), em.cnt_slots)


def default_tables():
    from firmware_model.gains import GAINS_DIR, load_gains

    return build_force_tables(load_gains(GAINS_DIR / "afsmc_eq.json"))


def write(path: Path = FILE) -> ForceTopDesign:
    d = design()
    Path(path).write_text(d.verilog)
    return d


if __name__ == "__main__":
    d = write()
    print(f"{FILE}: body {d.t_body} + 1 cycles, {d.cycles} cycles per update, {d.mul_issues} products per body")
