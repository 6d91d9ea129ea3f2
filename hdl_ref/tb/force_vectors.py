"""Vectors of the force loop's stage modules (hdl_ref.force_stages) from the numba integer model.

Each *case* is one corner of one sample: the sensor row, the outer law's Fd, the state and the trim
ring before the step. ``corner_case`` runs the model's own stage functions
(``force_loop.equivalent``, ``predict``, ``trim``, ``flow_demand``, ``valve_inversion``,
``spool_command``, ``adapt_kff``) in fixed_inner's order, each with a status of its own, and checks
that the result equals ``fixed_inner`` on the same state (so the glue here is the model's). Every
module input and output is then a model value: the internals columns (force_tables.FI_NAMES), the
state as the model reads it, the constants of the corner; the checked-overflow flag and the
saturation counts per stage. For the split stages (trim, valve_inversion, adapt_kff: a GL MAC, sqrt
or recip between their modules) the model's flag covers both modules and the block: the test
compares ``ovf_a | ovf_b | block flag`` with it.

Sources: a closed-loop road trace of afsmc-eq-fixed (``run_closed_loop``, replayed into a fresh
``FixedForceController``; its commands must equal the loop's), frames swept through both fades of
stage E with both signs, and random cases over the full formats (a tenth of each column at its
format extremes; random state incl. the first sample) for the default and the ABC-tuned afsmc-eq
gains on every corner.
"""

from __future__ import annotations

import numpy as np

from firmware_model.fixed import lut, ops
from firmware_model.fixed import force_loop as fl
from firmware_model.fixed.force_tables import (FF_D_DER_T, FF_D_INT_T, FF_DVMS_F, FF_EF, FF_INV_MS, FF_RAD, FF_RSQ,
                                               FF_SQ, FF_W_DER, FF_W_INT, FI_ADAPT, FI_NAMES, FK_KFF0, FK_NAMES,
                                               FP_ITER, FP_NAMES, FP_UMAX_ACC, FP_XV_MAX, FS_DVMS, FS_FDP, FS_FDR,
                                               FS_DV, FS_KFF, FS_STARTED, FS_XVR, FSAT_POINTS, N_FI, N_FSTATUS,
                                               FULL_LSB, ForceTables, build_force_tables)
from firmware_model.fixed.formats import ACC_BITS
from firmware_model.fixed.tables import I_FD

from hdl_ref import force_program as fp
from hdl_ref import force_stages
from hdl_ref.gen import Instance, Port

#: module -> the model call whose status it shares (a split stage's modules share one)
GROUP = {"equivalent": "E", "predict": "P", "trim_error": "T", "trim": "T", "flow_demand": "Q",
         "valve_radicand": "V", "valve_spool": "V", "spool_command": "S", "adapt_norm": "A", "adapt_kff": "A"}
SPLIT = {"T": ("trim_error", "trim"), "V": ("valve_radicand", "valve_spool"), "A": ("adapt_norm", "adapt_kff")}
STATE_COL = {"fs_fdr": FS_FDR, "fs_fdp": FS_FDP, "fs_dv": FS_DV, "fs_xvr": FS_XVR, "fs_kff": FS_KFF,
             "fs_dvms": FS_DVMS, "fs_started": FS_STARTED}
TRACE_ROADS = (("iso8608:D", "braking", 25.0), ("bump:0.05", "cornering", 15.0))


def gain_sets():
    from firmware_model.gains import GAINS_DIR, load_gains

    return [("afsmc_eq", load_gains(GAINS_DIR / "afsmc_eq.json")),
            ("afsmc_eq_abc", load_gains(GAINS_DIR / "afsmc_eq_abc.json"))]


#: inner gains of the edge set: a trim strong enough to reach its integral clamp (the defaults have none)
EDGE_INNER = (500.0, 15.0, 1.0, 1.0, 30.0, 100.0, 2000.0, 3.0, 0.7, 0.4)


def edge_tables() -> ForceTables:
    """afsmc-eq gains with fades whose spans (515 um, 519 dv LSB) make the remainder's rounding onto
    its port grid overshoot 1 just above x_on (the clamp of the fade, which the shipped spans never
    reach), and EDGE_INNER."""
    import dataclasses

    g = gain_sets()[0][1]
    eqs = tuple(dataclasses.replace(e, d_on=0.010, d_off=0.010515, v_on=0.05, v_off=0.05519) for e in g.equivalent)
    return build_force_tables(dataclasses.replace(g, equivalent=eqs), inner_gains=EDGE_INNER)


def _flags(st) -> int:
    bad = int(st[0]) & ~ops.FLAG_OVERFLOW
    assert not bad, f"model flags {ops.flag_names(bad)}: the vectors must stay inside the formats"
    return int(bool(int(st[0]) & ops.FLAG_OVERFLOW))


def corner_case(ft: ForceTables, sfull, fd_outer: int, fstate, thist, p: int, c: int) -> dict:
    """One corner through the model's stage functions (copies of the state): every signal the
    modules read or write, the per-stage status and the sequential blocks' own flags."""
    sfull = np.ascontiguousarray(sfull, dtype=np.int64)
    fs0 = fstate.copy()
    fs, th = fstate.copy(), thist.copy()
    fint = np.zeros((4, N_FI), dtype=np.int64)
    o = ft.outer
    ffc, fkc, fpc, seed = ft.ffc, ft.fkc, ft.fpc, o.seed
    st = {g: np.zeros(N_FSTATUS, dtype=np.int64) for g in "EPTQVSA"}
    fd = int(fd_outer)
    eq_on = bool(fpc[FP_NAMES.index("eq_on")])
    if eq_on:
        fd = fl.equivalent(c, fd, sfull, ffc, fkc, fpc, fint, st["E"])
    # fixed_inner, one call per stage
    fint[c, fl.FI_PL] = sfull[c, 5]
    fint[c, fl.FI_XV] = sfull[c, 6]
    if fs[c, FS_STARTED] == 0:
        fs[c, FS_KFF] = fkc[c, FK_KFF0]
    fdc, dv, dvb, fdp, dfd, ff = fl.predict(c, fd, sfull, ffc, fpc, fs, fint, st["P"])
    kff_cur, xv_prev = int(fs[c, FS_KFF]), int(fs[c, FS_XVR])
    ef, ut = fl.trim(c, fdc, sfull, ffc, fkc, fpc, ft.tw_int, ft.tw_der, th, p, fint, st["T"])
    qv = fl.flow_demand(c, fdp, dfd, ut, ff, sfull, ffc, fkc, fpc, fs, fint, st["Q"])
    xvw, xvr = fl.valve_inversion(c, qv, sfull, ffc, fpc, seed, fint, st["V"])
    ua, u = fl.spool_command(c, xvr, sfull, ffc, fkc, fpc, fs, fint, st["S"])
    adapt = (-fpc[FP_UMAX_ACC] < ua < fpc[FP_UMAX_ACC]) and (-fpc[FP_XV_MAX] < xvw < fpc[FP_XV_MAX])
    kffn = fl.adapt_kff(c, ef, dv, dvb, adapt, ffc, fkc, fpc, seed, fs, fint, st["A"])
    fs[c, FS_KFF] = kffn
    fs[c, FS_FDP], fs[c, FS_FDR], fs[c, FS_DV], fs[c, FS_XVR] = fdp, fdc, dv, xvr
    # the same corner through fixed_inner: the glue above is the model's
    fs2, th2, fint2 = fstate.copy(), thist.copy(), np.zeros((4, N_FI), dtype=np.int64)
    st2 = np.zeros(N_FSTATUS, dtype=np.int64)
    if eq_on:
        fint2[c] = 0
        fd2 = fl.equivalent(c, int(fd_outer), sfull, ffc, fkc, fpc, fint2, st2)
    else:
        fd2 = int(fd_outer)
    u2 = fl.fixed_inner(c, fd2, sfull, ffc, fkc, fpc, seed, ft.tw_int, ft.tw_der, fs2, th2, p, fint2, st2)
    assert u2 == u and np.array_equal(fs2, fs) and np.array_equal(th2, th) and np.array_equal(fint2[c], fint[c])
    assert np.array_equal(st2[1:], sum(st.values())[1:])  # the counts; [0] holds sticky flag bits
    assert int(st2[0]) == int(np.bitwise_or.reduce([s[0] for s in st.values()]))
    # the sequential blocks on the model's values, each with a status of its own
    blk = {}
    s1 = ops.new_status()
    lut.gl_mac(th[c], p, ft.tw_int[c], ffc[FF_EF], ffc[FF_W_INT], ffc[FF_D_INT_T], ACC_BITS, ops.RND_HALF_UP,
               ops.OVF_CHECKED, s1)
    lut.gl_mac(th[c], p, ft.tw_der[c], ffc[FF_EF], ffc[FF_W_DER], ffc[FF_D_DER_T], ACC_BITS, ops.RND_HALF_UP,
               ops.OVF_CHECKED, s1)
    blk["T"] = int(s1[0] != 0)
    s2 = ops.new_status()
    lut.sqrt_fx(int(fint[c, fl.FI_RAD]), ffc[FF_RAD], ffc[FF_SQ], ops.RND_HALF_UP, ops.OVF_CHECKED, s2)
    lut.recip(int(fint[c, fl.FI_SQ]), ffc[FF_SQ], ffc[FF_RSQ], seed, fpc[FP_ITER], ops.RND_HALF_UP, ops.OVF_CHECKED, s2)
    blk["V"] = int(s2[0] != 0)
    s3 = ops.new_status()
    lut.recip(int(fint[c, fl.FI_DVMS_F]), ffc[FF_DVMS_F], ffc[FF_INV_MS], seed, fpc[FP_ITER], ops.RND_HALF_UP,
              ops.OVF_CHECKED, s3)
    blk["A"] = int(s3[0] != 0)
    sig = {n: int(fint[c, k]) for k, n in enumerate(FI_NAMES)}
    sig.update({col: int(sfull[c, j]) for j, col in enumerate(fp.SFULL_COLS)})
    sig.update({n: int(fs0[c, k]) for n, k in STATE_COL.items()})
    sig.update(kff=kff_cur, xv_prev=xv_prev, fd_outer=int(fd_outer), fd_loop=int(fd), adapt=int(fint[c, FI_ADAPT]))
    for k, n in enumerate(FK_NAMES):
        sig[n] = int(fkc[c, k])
    for k, n in enumerate(FP_NAMES):
        sig[n] = int(fpc[k])
    return {"sig": sig, "status": {g: s.copy() for g, s in st.items()}, "block": blk, "eq_on": eq_on}


def _port_value(module: str, port: str, sig: dict) -> int:
    if port == "fd":
        return sig["fd_outer"] if module == "equivalent" else sig["fd_loop"]
    return sig[port]


def trace_cases(ft_eq: ForceTables, duration_s: float, seed: int = 5) -> list:
    """Every corner-sample of closed-loop afsmc-eq-fixed runs on TRACE_ROADS, replayed."""
    from closedloop.loop import run_closed_loop
    from plant.model import X_PL, X_XV
    from plant.params import VehicleParams
    from plant.sim import make_excitation

    out = []
    v = VehicleParams()
    for road, torque, speed in TRACE_ROADS:
        ex = make_excitation(road, torque, duration_s=duration_s, speed_mps=speed, seed=seed, vehicle=v)
        run = run_closed_loop(v, ex, "afsmc-eq-fixed", gains=ft_eq.outer.gains)
        full = np.concatenate([run.sensors, run.x[:, None, X_PL:X_PL + 4].transpose(0, 2, 1),
                               run.x[:, None, X_XV:X_XV + 4].transpose(0, 2, 1)], axis=2)
        fx = fl.FixedForceController(ft_eq.outer.gains)
        for k in range(full.shape[0]):
            fs, th, p = fx._fstate.copy(), fx._thist.copy(), int(fx._tpos[0])
            u = fx.step(full[k])
            assert np.array_equal(u, run.u[k]), (road, k)  # the replay is the loop's controller
            sfull = fx._sfull.copy()
            fd_outer = fx.internals[:, I_FD]
            for c in range(4):
                case = corner_case(fx.tables, sfull, fd_outer[c], fs, th, p, c)
                case["src"] = f"{road} {torque} k={k}"
                assert case["sig"]["u"] == int(fx.inner_internals[c, fl.FI_U])
                out.append(case)
    return out


def sweep_frames(gains, n: int, seed: int = 7) -> np.ndarray:
    """Raw (n, 4, 7) frames: d and dd of each corner swept across [0, 1.3 x_off] with both signs
    (every branch of both fades, the slope's clamp at 1 included), the other columns random."""
    from firmware_model.outer_laws import EQ_D_OFF, EQ_D_ON, EQ_V_OFF, EQ_V_ON, N_EQ_CORNER

    lsb = np.array(FULL_LSB)
    rng = np.random.default_rng(seed)
    eq = gains.equivalent_array()
    raw = np.zeros((n, 4, 7), dtype=np.int64)
    for c in range(4):
        b = c * N_EQ_CORNER
        d = np.concatenate([np.linspace(0.0, 1.3 * eq[b + EQ_D_OFF], n // 2),
                            rng.uniform(eq[b + EQ_D_ON] * 0.98, eq[b + EQ_D_OFF] * 1.02, n - n // 2)])
        vv = rng.permutation(np.concatenate([np.linspace(0.0, 1.3 * eq[b + EQ_V_OFF], n // 2),
                                             rng.uniform(eq[b + EQ_V_ON] * 0.98, eq[b + EQ_V_OFF] * 1.02, n - n // 2)]))
        sgn_d, sgn_v = rng.choice([-1, 1], n), rng.choice([-1, 1], n)
        raw[:, c, 2] = np.rint(rng.uniform(-0.05, 0.05, n) / lsb[2])
        raw[:, c, 0] = raw[:, c, 2] + np.rint(sgn_d * d / lsb[0])
        raw[:, c, 3] = np.rint(rng.uniform(-1.5, 1.5, n) / lsb[3])
        raw[:, c, 1] = raw[:, c, 3] + np.rint(sgn_v * vv / lsb[1])
        raw[:, c, 4] = rng.integers(-100000, 100000, n)
        raw[:, c, 5] = rng.integers(-2000000, 2000000, n)
        raw[:, c, 6] = rng.integers(-200000, 200000, n)
    return raw


def frame_cases(ft: ForceTables, frames, name: str) -> list:
    """Raw frames through a fresh controller's integer step; every corner-sample a case."""
    fx = fl.FixedForceController(ft.outer.gains)
    out = []
    for k in range(frames.shape[0]):
        fs, th, p = fx._fstate.copy(), fx._thist.copy(), int(fx._tpos[0])
        fx.step_raw(frames[k])
        for c in range(4):
            case = corner_case(fx.tables, frames[k], fx.internals[c, I_FD], fs, th, p, c)
            case["src"] = f"{name} k={k}"
            out.append(case)
    return out


def _sample(f, n, rng):
    lo, hi = f.min_raw, f.max_raw
    v = rng.integers(lo, hi, n, endpoint=True)
    ext = rng.random(n) < 0.1
    v[ext] = rng.choice([lo, hi, 0, lo + 1, hi - 1], int(ext.sum()))
    return v


def random_cases(ft: ForceTables, n: int, seed: int, name: str, fade_edges: bool = False) -> list:
    """Cases whose sensors, Fd, state and ring are random over their full formats (a tenth at the
    extremes), the first-sample flag random, on every corner; ``fade_edges``: half of them with
    |z - w| and |zd - wd| at x_on + {0..3} and x_off - {0..3} (both signs), the fades' decision points."""
    from firmware_model.fixed.force_tables import FK_EQ_D_OFF, FK_EQ_D_ON, FK_EQ_V_OFF, FK_EQ_V_ON

    rng = np.random.default_rng(seed)
    t = ft.table
    L = ft.tw_int.shape[1]
    out = []
    for c in range(4):
        for k in range(n):
            sfull = np.zeros((4, 7), dtype=np.int64)
            for j, col in enumerate(fp.SFULL_COLS):
                sfull[:, j] = _sample(t[col], 4, rng)
            fs = np.zeros((4, len(STATE_COL)), dtype=np.int64)
            for nm, col in fp.STATE_INPUTS.items():
                fs[:, STATE_COL[nm]] = _sample(t[col], 4, rng)
            fs[:, FS_STARTED] = rng.random(4) < 0.85
            if fade_edges and k % 2:
                for col, ref, on, off in ((0, 2, FK_EQ_D_ON, FK_EQ_D_OFF), (1, 3, FK_EQ_V_ON, FK_EQ_V_OFF)):
                    j = int(rng.integers(0, 4))
                    x = ft.fkc[c, on] + j if rng.random() < 0.5 else ft.fkc[c, off] - j
                    sfull[c, ref] = rng.integers(-100000, 100000)
                    sfull[c, col] = sfull[c, ref] + rng.choice([-1, 1]) * x
            th = _sample(t["ef"], 4 * L, rng).reshape(4, L)
            fd = int(_sample(t["fd"], 1, rng)[0])
            case = corner_case(ft, sfull, fd, fs, th, int(rng.integers(0, L)), c)
            case["src"] = f"{name} random c={c} k={k}"
            out.append(case)
    return out


def all_cases(trace_s: float = 0.15, n_sweep: int = 150, n_random: int = 60) -> list:
    sets = gain_sets()
    ft0 = build_force_tables(sets[0][1])
    cases = trace_cases(ft0, trace_s)
    cases += frame_cases(ft0, sweep_frames(sets[0][1], n_sweep), "sweep")
    for k, (name, g) in enumerate(sets):
        cases += random_cases(build_force_tables(g), n_random, 31 + k, name, fade_edges=True)
    cases += random_cases(edge_tables(), n_random, 41, "afsmc_eq_edge", fade_edges=True)
    return cases


def bank(cases) -> tuple[list, dict]:
    """(wrapper instances, vectors): one instance per stage module, every case drives all."""
    mods = force_stages.modules()
    insts, vec = [], []
    for name, m in mods.items():
        grp = GROUP[name]
        ins = {n: [_port_value(name, n, cs["sig"]) for cs in cases] for n, _, _ in m.inputs}
        outputs = {col: [1 if f is None else f.total_bits, 0 if f is None else int(f.signed),
                         [cs["sig"][col] for cs in cases]] for col, f in m.outputs}
        record = {}
        flags = [_flags(cs["status"][grp]) for cs in cases]
        if grp in SPLIT:
            record["ovf"] = [1, 0]
        else:
            outputs["ovf"] = [1, 0, flags]
        if m.sat_fields:
            w = sum(b for _, b in m.sat_fields)
            vals = []
            for cs in cases:
                v, off = 0, 0
                for pt, b in m.sat_fields:
                    cnt = int(cs["status"][grp][8 + FSAT_POINTS.index(pt)])
                    assert cnt < (1 << b), (name, pt, cnt)
                    v |= cnt << off
                    off += b
                vals.append(v)
            outputs["sat"] = [w, 0, vals]
        ports = ([Port(n, 1 if f is None else f.total_bits, "in") for n, f, _ in m.inputs]
                 + [Port(col, 1 if f is None else f.total_bits, "out") for col, f in m.outputs]
                 + [Port("ovf", 1, "out")] + ([Port("sat", sum(b for _, b in m.sat_fields), "out")] if m.sat_fields else []))
        insts.append(Instance(name, f"fs_{name}", {}, ports))
        vec.append({"name": f"fs_{name}", "module": name, "desc": f"force stage {name}",
                    "inputs": {n: [1 if f is None else f.total_bits, ins[n]] for n, f, _ in m.inputs},
                    "outputs": outputs, "record": record,
                    "sat_fields": [[pt, b] for pt, b in m.sat_fields]})
    groups = {g: {"model": [_flags(cs["status"][g]) for cs in cases], "block": [cs["block"].get(g, 0) for cs in cases]}
              for g in SPLIT}
    return insts, {"kind": "comb", "steps": len(cases), "instances": vec, "groups": groups,
                   "src": [cs["src"] for cs in cases]}


def build(sim: str, cases=None):
    """Vectors, the generated wrapper (stage modules and the sequential units) and its simulator
    build; returns (build dir, stage vectors, unit vectors, trim-GL vectors, cases)."""
    from firmware_model.fixed.formats import load_table

    from hdl_ref import gen, runner, top

    cases = all_cases() if cases is None else cases
    insts, vec = bank(cases)
    gen_dir = runner.build_root() / sim / "force_gen"
    gen_dir.mkdir(parents=True, exist_ok=True)
    ft0 = build_force_tables(gain_sets()[0][1])
    uinsts, uvec = unit_bank(cases, ft0, gen_dir)
    ginsts, gvec = trim_gl_bank(cases, ft0, gen_dir)
    insts = insts + uinsts + ginsts
    wrapper = gen.write_wrapper(gen_dir / "tb_force.v", "tb_force", insts)
    gen.formats_header(load_table(), gen_dir / top.FORMATS_INCLUDE)
    sources = gen.rtl_sources(list(dict.fromkeys(i.module for i in insts))) + [wrapper]
    bdir = runner.build(sim, "force", sources, "tb_force", includes=[gen_dir])
    return bdir, vec, uvec, gvec, cases


N_UNIT = 600  # inputs per sequential unit (+ N_FLOOR_RUN for inv_ms)
N_FLOOR_RUN = 1500


def unit_bank(cases, ft: ForceTables, gen_dir, seed: int = 13) -> tuple[list, dict]:
    """The loop's sequential units on their own formats: sqrt_fx (rad -> sq), recip (sq -> rsq) and
    recip (dvms_f -> inv_ms) with the controller's seed table, each fed the values the cases
    produced, then random values over the unit's input range in the loop (rad_min .. rad max,
    sqrt(rad_min) .. 2, the dvms floor .. the format maximum) with the range ends; y, ovf (and
    div_zero) and the latency against lut.sqrt_fx / lut.recip."""
    from pathlib import Path

    from hdl_ref import gen
    from hdl_ref.tb.vectors import recip_cycles, sqrt_cycles

    rng = np.random.default_rng(seed)
    t = ft.table
    rl = ft.outer.recip_lut
    sfile = gen.recip_seed_file(rl, Path(gen_dir) / "force_recip_seed.hex")
    rad_min = int(ft.fpc[FP_NAMES.index("rad_min")])
    floor = int(ft.fpc[FP_NAMES.index("dvms_floor")])
    units = (("sq", "sqrt_fx", "rad", "sq", "rad", rad_min, t["rad"].max_raw),
             ("rsq", "recip", "sq", "rsq", "sq", 1 << (t["sq"].frac_bits - 2), t["sq"].max_raw),
             ("inv_ms", "recip", "dvms_f", "inv_ms", "dvms_f", floor, t["dvms_f"].max_raw))
    insts, vec = [], []
    for name, module, xn, yn, col, lo, hi in units:
        xf, of = t[xn], t[yn]
        seen = list(dict.fromkeys(cs["sig"][col] for cs in cases))[: N_UNIT // 2]
        x = seen + [lo, lo + 1, hi - 1, hi] + rng.integers(lo, hi, N_UNIT // 2, endpoint=True).tolist()
        if name == "inv_ms":
            # a run of consecutive inputs from the floor, where dvms sits whenever the relative speed
            # is small: the Newton step's rounding shows in about 1 of 500 of them (a 2^-2 instead of
            # 2^-1 round-up in y changes 3985 of the first 2M results, none of 600 random ones)
            x += list(range(lo, lo + N_FLOOR_RUN))
        x = [int(v) for v in x]
        ys, os_, zs = [], [], []
        for v in x:
            st = ops.new_status()
            if module == "sqrt_fx":
                ys.append(int(lut.sqrt_fx(v, xf.code, of.code, ops.RND_HALF_UP, ops.OVF_CHECKED, st)))
            else:
                ys.append(int(lut.recip(v, xf.code, of.code, ft.outer.seed, rl.iterations, ops.RND_HALF_UP,
                                        ops.OVF_CHECKED, st)))
            os_.append(int(bool(int(st[0]) & (ops.FLAG_SAT | ops.FLAG_OVERFLOW | ops.FLAG_WRAP))))
            zs.append(int(bool(int(st[0]) & ops.FLAG_DIV_ZERO)))
        params = {**gen.fmt_params("X", xf), **gen.fmt_params("OUT", of), "RND": ops.RND_HALF_UP,
                  "OVF": ops.OVF_CHECKED}
        ports = [Port("start", 1, "in"), Port("x", xf.total_bits, "in"), Port("done", 1, "out"),
                 Port("busy", 1, "out"), Port("y", of.total_bits, "out"), Port("ovf", 1, "out")]
        outputs = {"y": [of.total_bits, int(of.signed), ys], "ovf": [1, 0, os_]}
        if module == "recip":
            params.update({"SEED_BITS": rl.seed_bits, "ITER": rl.iterations, "SEED_FILE": str(sfile)})
            ports.append(Port("div_zero", 1, "out"))
            outputs["div_zero"] = [1, 0, zs]
            cyc = recip_cycles(rl.iterations)
        else:
            ports.append(Port("bad", 1, "out"))
            outputs["bad"] = [1, 0, [0] * len(x)]
            cyc = sqrt_cycles(xf, of)
        insts.append(Instance(module, f"fu_{name}", params, ports, clocked=True))
        vec.append({"name": f"fu_{name}", "desc": f"force loop {module} {xn} {xf.short} -> {yn} {of.short}",
                    "cycles": cyc, "inputs": {"x": [xf.total_bits, x]}, "outputs": outputs})
    return insts, {"kind": "seq", "steps": N_UNIT, "instances": vec}


def trim_gl_bank(cases, ft: ForceTables, gen_dir, seed: int = 17) -> tuple[list, dict]:
    """The trim's two GL MACs as a force top would run them: gl_mac_pair with L = H = memory_len
    (64), RD_REG = 1, lane A D^-lambda (w_int -> d_int_t), lane B D^eta (w_der -> d_der_t), each
    lane taking row W_ROW (corners 0 and 3) of the controller's 4-row weight tables, half up and
    checked. e: the road cases' ef of that corner, then random over ef's format with its extremes;
    each sample the split MAC (fin after every delay 0 .. L + 3, then random) or a full MAC; both
    outputs and every latency against the model's lut.gl_mac."""
    from pathlib import Path

    from hdl_ref import gen
    from hdl_ref.tb.vectors import gl_fin_cycles, gl_mac_cycles

    rng = np.random.default_rng(seed)
    t = ft.table
    ef, wi, wd, di, dd = t["ef"], t["w_int"], t["w_der"], t["d_int_t"], t["d_der_t"]
    L = ft.tw_int.shape[1]
    fa = gen.gl_weight_file(ft.tw_int, wi, Path(gen_dir) / "trim_w_int.hex")
    fb = gen.gl_weight_file(ft.tw_der, wd, Path(gen_dir) / "trim_w_der.hex")
    insts, vec = [], []
    road = [cs for cs in cases if not cs["src"].startswith(("afsmc_eq", "sweep"))]
    for c in (0, 3):
        params = {**gen.fmt_params("E", ef, signed=False), "A_W_INT": wi.int_bits, "A_W_FRAC": wi.frac_bits,
                  **gen.fmt_params("A_OUT", di), "B_W_INT": wd.int_bits, "B_W_FRAC": wd.frac_bits,
                  **gen.fmt_params("B_OUT", dd), "ACC_BITS": ACC_BITS, "L": L, "H": L, "W_ROW": c, "W_ROWS": 4,
                  "RD_REG": 1, "RND": ops.RND_HALF_UP, "OVF": ops.OVF_CHECKED, "A_W_FILE": str(fa), "B_W_FILE": str(fb)}
        n = 3 * L + 2 * L
        e_road = [cs["sig"]["ef"] for k, cs in enumerate(road) if k % 4 == c][: n // 2]
        e = np.array(e_road + _sample(ef, n - len(e_road), rng).tolist(), dtype=np.int64)
        e[len(e_road):len(e_road) + 3] = [ef.max_raw, ef.min_raw, 0]
        modes = [["pre", d] for d in range(L + 4)]
        while len(modes) < n:
            modes.append(["full", 0] if rng.random() < 0.2 else ["pre", int(rng.integers(0, 2 * L))])
        hist = np.zeros(L, dtype=np.int64)
        exp, cyc = [], []
        pos = 0
        for k in range(n):
            hist[pos] = e[k]
            outs = []
            for w, wf, of in ((ft.tw_int[c], wi, di), (ft.tw_der[c], wd, dd)):
                st = ops.new_status()
                outs.append(int(lut.gl_mac(hist, pos, w, ef.code, wf.code, of.code, ACC_BITS, ops.RND_HALF_UP,
                                           ops.OVF_CHECKED, st)))
                assert not int(st[0]) & ops.FLAGS_ERROR  # the builder's proof: the trim never overflows
            exp.append(outs)
            mode, d = modes[k]
            cyc.append(gl_fin_cycles(L, d, 1) if mode == "pre" else gl_mac_cycles(L) + 1)
            pos = pos + 1 if pos + 1 < L else 0
        name = f"fg_c{c}"
        insts.append(Instance("gl_mac_pair", name, params, [
            Port("push", 1, "in"), Port("start", 1, "in"), Port("pre", 1, "in"), Port("fin", 1, "in"),
            Port("advance", 1, "in"), Port("e_in", ef.total_bits, "in"), Port("done", 1, "out"),
            Port("busy", 1, "out"), Port("ya", di.total_bits, "out"), Port("yb", dd.total_bits, "out")],
            clocked=True))
        vec.append({"name": name, "desc": f"trim GL pair L={L} row {c} (D^-lambda, D^eta)",
                    "e_bits": ef.total_bits, "y_bits": [di.total_bits, dd.total_bits],
                    "y_signed": [1, 1], "e": e.tolist(), "modes": modes, "expected": exp, "cycles": cyc})
    return insts, {"kind": "glp", "instances": vec}


# ---- force_inner (stage E + the inner loop, four corners, over time) ------------------------------
def _pack(vals, widths) -> int:
    out, off = 0, 0
    for v, wd in zip(vals, widths):
        out |= (int(v) & ((1 << wd) - 1)) << off
        off += wd
    return out


def inner_sequence(duration_s: float = 0.3, n_sweep: int = 100, seed: int = 5) -> dict:
    """One afsmc-eq-fixed controller through a closed-loop road run (ISO 8608 D, 25 m/s, braking:
    its sensors replayed, past one ring length) and then frames swept through both fades: per
    sample the raw sensor rows, the outer law's Fd, and what force_inner must give: u raws, the
    state after the update (force_inner.STATE_OUT) and the saturation counts status[8..19]."""
    from closedloop.loop import run_closed_loop
    from plant.model import X_PL, X_XV
    from plant.params import VehicleParams
    from plant.sim import make_excitation

    from hdl_ref import force_inner

    g = gain_sets()[0][1]
    v = VehicleParams()
    ex = make_excitation("iso8608:D", "braking", duration_s=duration_s, speed_mps=25.0, seed=seed, vehicle=v)
    run = run_closed_loop(v, ex, "afsmc-eq-fixed", gains=g)
    full = np.concatenate([run.sensors, run.x[:, None, X_PL:X_PL + 4].transpose(0, 2, 1),
                           run.x[:, None, X_XV:X_XV + 4].transpose(0, 2, 1)], axis=2)
    fx = fl.FixedForceController(g)
    frames = sweep_frames(g, n_sweep, seed=9)
    rec = {"sfull": [], "fd": [], "u": [], "state": [], "sat": []}
    cols = [STATE_COL[s] for s, _ in force_inner.STATE_OUT]
    n_road = full.shape[0]
    for k in range(n_road + n_sweep):
        if k < n_road:
            u = fx.step(full[k])
            assert np.array_equal(u, run.u[k]), k  # the replay is the loop's controller
        else:
            fx.step_raw(frames[k - n_road])
        assert not int(fx.status[0]) & ops.FLAGS_ERROR, k
        rec["sfull"].append(fx._sfull.copy())
        rec["fd"].append(fx.internals[:, I_FD].copy())
        rec["u"].append(fx.inner_internals[:, fl.FI_U].copy())
        rec["state"].append(fx._fstate[:, cols].copy())
        rec["sat"].append(fx.status[8:8 + len(FSAT_POINTS)].copy())
    rec = {k: np.array(v) for k, v in rec.items()}
    rec["tables"] = fx.tables
    rec["n_road"] = n_road
    return rec


def inner_vectors(seq: dict, gen_dir) -> tuple[dict, dict]:
    """(vectors for tb_force_inner, build parameters) of an inner_sequence."""
    from pathlib import Path

    from hdl_ref import force_inner, gen

    ft = seq["tables"]
    t = ft.table
    d = force_inner.design()
    gen_dir = Path(gen_dir)
    params = {"SEED_FILE": str(gen.recip_seed_file(ft.outer.recip_lut, gen_dir / "fi_seed.hex")),
              "W_INT_FILE": str(gen.gl_weight_file(ft.tw_int, t["w_int"], gen_dir / "fi_w_int.hex")),
              "W_DER_FILE": str(gen.gl_weight_file(ft.tw_der, t["w_der"], gen_dir / "fi_w_der.hex"))}
    sw = [t[c].total_bits for c in fp.SFULL_COLS]
    sin = [_pack([seq["sfull"][k, c, j] for c in range(4) for j in range(7)], sw * 4) for k in range(len(seq["fd"]))]
    fdw = t["fd"].total_bits
    fd = [_pack(seq["fd"][k], [fdw] * 4) for k in range(len(seq["fd"]))]
    consts = {}
    for n, (wd, per_corner) in d["consts"].items():
        if n in FK_NAMES:
            consts[f"k_{n}"] = _pack(ft.fkc[:, FK_NAMES.index(n)], [wd] * 4)
        else:
            consts[f"k_{n}"] = _pack([ft.fpc[FP_NAMES.index(n)]], [wd])
    vec = {"sin": sin, "fd_in": fd, "consts": consts, "u_bits": t["u"].total_bits, "st_layout": d["st_layout"],
           "st_w": d["st_w"], "n_sat": len(FSAT_POINTS), "expected": {
               "u": seq["u"].tolist(), "state": seq["state"].tolist(), "sat": seq["sat"].tolist()}}
    return vec, params


def build_inner(sim: str, seq: dict) -> tuple:
    """force_inner with the sequence's $readmemh files (a variant of the committed RTL whose file
    parameters name them) built for sim; returns (build dir, vectors)."""
    from firmware_model.fixed.formats import load_table

    from hdl_ref import force_inner, gen, runner, top

    gdir = runner.build_root() / sim / "force_inner_gen"
    gdir.mkdir(parents=True, exist_ok=True)
    vec, files = inner_vectors(seq, gdir)
    gen.formats_header(load_table(), gdir / top.FORMATS_INCLUDE)
    (gdir / "force_inner.v").write_text(force_inner.design(files=files)["verilog"])
    srcs = [force_inner.RTL_DIR / f for f in force_inner.SOURCES[:-1]] + [gdir / "force_inner.v"]
    return runner.build(sim, "force_inner", srcs, "force_inner", includes=[gdir]), vec
