"""The force loop's stage modules (stage E and the inner loop of afsmc-eq-fixed / afsmc-force-fixed;
hdl_ref.force_program -> hdl_ref.force_stages) against the numba integer model, bit for bit,
through cocotb: every output column, the checked-overflow flag and each saturating point's count.
Vectors (hdl_ref/tb/force_vectors.py): a closed-loop afsmc-eq-fixed road trace, frames swept
through both fades of stage E, random full-format cases for two gain sets. Icarus in the default
run; Verilator under `slow`."""

import pytest

from hdl_ref import runner

pytestmark = pytest.mark.hdl


def test_committed_force_rtl_is_current():
    """hdl_ref/rtl/<force stage>.v are what hdl_ref.force_stages makes from today's table and op list."""
    from hdl_ref import force_stages

    for name, m in force_stages.modules().items():
        assert force_stages.path_of(name).read_text() == m.verilog, f"{name}: run python -m hdl_ref.force_stages"


@pytest.fixture(scope="module")
def cases():
    from hdl_ref.tb import force_vectors

    return force_vectors.all_cases()


@pytest.fixture(scope="module", params=["icarus", pytest.param("verilator", marks=pytest.mark.slow)])
def built(request, cases):
    sim = request.param
    reason = runner.missing_reason(sim)
    if reason:
        pytest.skip(reason)
    from hdl_ref.tb import force_vectors

    bdir, vec, uvec, gvec, _ = force_vectors.build(sim, cases)
    return sim, bdir, vec, uvec, gvec


def test_vectors_reach_every_branch(cases):
    """The cases run every branch of the loop: both fades' three regions, every saturating point
    clamping and passing, checked overflows (random cases only), the first sample, the frozen and
    the adapting kff update, both signs of qv, the end stop on either side and off."""
    from firmware_model.fixed.force_tables import FSAT_POINTS

    from hdl_ref.tb.force_vectors import GROUP

    sig = [c["sig"] for c in cases]
    for u in ("d", "v"):
        vals = {s[f"eq_fade_{u}"] for s in sig}
        one = sig[0]["eq_one"]
        assert 0 in vals and one in vals and len(vals - {0, one}) > 50, u
    for g in set(GROUP.values()):
        for k, pt in enumerate(FSAT_POINTS):
            counts = [int(c["status"][g][8 + k]) for c in cases]
            if any(counts):
                assert not all(counts), (g, pt)
    hit = {pt for c in cases for g in c["status"] for k, pt in enumerate(FSAT_POINTS) if c["status"][g][8 + k]}
    assert hit == set(FSAT_POINTS), set(FSAT_POINTS) - hit
    assert max(int(c["status"]["E"][8 + FSAT_POINTS.index("eq_fade")]) for c in cases) == 2  # both fades clamp at once
    ovf = [any(int(s[0]) for s in c["status"].values()) for c in cases]
    n_model = sum(not c["src"].startswith("afsmc_eq") for c in cases)
    assert not any(ovf[:n_model]) and sum(ovf) > 20
    assert {s["fs_started"] for s in sig} == {0, 1} and {s["adapt"] for s in sig} == {0, 1}
    # the end stop: beyond d_end with both signs of d (k_end on), and within it
    beyond = [s["eq_d"] for s in sig if abs(s["eq_d"]) > s["eq_d_end"] and s["eq_k_end"] > 0]
    assert min(beyond) < 0 < max(beyond) and sum(abs(s["eq_d"]) <= s["eq_d_end"] for s in sig) > 50, len(beyond)
    assert min(s["qv"] for s in sig) < 0 < max(s["qv"] for s in sig)


def test_force_stage_modules(built):
    """equivalent, predict, trim_error, trim, flow_demand, valve_radicand, valve_spool, spool_command,
    adapt_norm, adapt_kff against the model: every output; the unsplit stages' ovf against their
    model call's FLAG_OVERFLOW, a split stage's two ovf (with the GL / sqrt / recip block's own flag)
    against its call's; each saturating point's count."""
    from hdl_ref.tb.force_vectors import SPLIT

    sim, bdir, vec, _, _ = built
    res = runner.run(sim, bdir, "tb_force", "hdl_ref.tb.tb_force", vec, testcase="force_stages", tag="force")
    n = vec["steps"]
    for inst in vec["instances"]:
        for port, (_, _, exp) in inst["outputs"].items():
            got = res[inst["name"]][port]
            bad = [k for k in range(n) if got[k] != exp[k]]
            assert not bad, (f"{inst['desc']} {port}: {len(bad)} mismatches, first {vec['src'][bad[0]]}: "
                             f"rtl {got[bad[0]]} model {exp[bad[0]]}")
    for g, (a, b) in SPLIT.items():
        ra, rb = res[f"fs_{a}"]["ovf"], res[f"fs_{b}"]["ovf"]
        model, block = vec["groups"][g]["model"], vec["groups"][g]["block"]
        bad = [k for k in range(n) if (ra[k] | rb[k] | block[k]) != model[k]]
        assert not bad, f"{a}+{b} ovf: {len(bad)} mismatches, first {vec['src'][bad[0]]}"
    assert sum(res["fs_predict"]["ovf"]) > 0  # the flag is not stuck at 0


@pytest.mark.slow  # existing blocks on new formats; their own block tests run by default
def test_force_sequential_units(built):
    """sqrt_fx (rad -> sq), recip (sq -> rsq) and recip (dvms_f -> inv_ms) on the loop's formats and
    seed table, fed the cases' values and their input ranges: y, ovf, div_zero / bad and the latency."""
    sim, bdir, _, uvec, _ = built
    res = runner.run(sim, bdir, "tb_force", "hdl_ref.tb.tb_blocks", uvec, testcase="seq", tag="units")
    for inst in uvec["instances"]:
        for port, (_, _, exp) in inst["outputs"].items():
            assert res[inst["name"]][port] == exp, (inst["desc"], port)
        assert set(res["_cycles"][inst["name"]]) == {inst["cycles"]}, inst["desc"]
        assert len(set(inst["outputs"]["y"][2])) > 100, inst["desc"]  # not a constant output


@pytest.mark.slow
def test_trim_gl_pair(built):
    """The trim's GL MACs (L = 64, the controller's D^-lambda / D^eta weight rows of corners 0 and 3)
    on gl_mac_pair: the road's ef then random full-format ef over a wrapping ring, the split MAC with
    fin at every alignment and full MACs; both outputs and every latency against lut.gl_mac."""
    sim, bdir, _, _, gvec = built
    res = runner.run(sim, bdir, "tb_force", "hdl_ref.tb.tb_blocks", gvec, testcase="glp", tag="trim_gl")
    for inst in gvec["instances"]:
        assert res[inst["name"]]["y"] == inst["expected"], inst["desc"]
        assert res[inst["name"]]["cycles"] == inst["cycles"], inst["desc"]
        for lane in range(2):
            ys = [y[lane] for y in inst["expected"]]
            assert len(set(ys)) > len(ys) // 2, (inst["desc"], lane)  # not a constant output


@pytest.mark.slow
def test_force_stages_lint_clean(tmp_path):
    """yosys proc + check on every force stage module: no latch, undriven or multiply driven net
    (the synthesis report's problem parser)."""
    import shutil

    from firmware_model.fixed.formats import load_table
    from hdl_ref import FORCE_STAGE_MODULES, RTL_DIR, gen, top
    from hdl_ref.synth import synth

    gen.formats_header(load_table(), tmp_path / top.FORMATS_INCLUDE)
    for f in ("fx_resize.v", "fx_mul.v", *(f"{m}.v" for m in FORCE_STAGE_MODULES)):
        shutil.copy(RTL_DIR / f, tmp_path / f)
    for mod in FORCE_STAGE_MODULES:
        script = f"read_verilog -defer fx_resize.v fx_mul.v {mod}.v; hierarchy -top {mod}; proc; check; opt_clean; check"
        log = synth._run([synth.YOSYS, "-p", script], tmp_path, tmp_path / f"{mod}.log")
        assert synth._problems(log) == [], (mod, synth._problems(log))
        assert "Found and reported 0 problems" in log, mod


def test_committed_force_inner_is_current():
    from hdl_ref import force_inner

    assert force_inner.FILE.read_text() == force_inner.design()["verilog"], "run python -m hdl_ref.force_inner"


@pytest.mark.parametrize("sim,road_s,n_sweep", [("icarus", 0.07, 20),
                                                 pytest.param("verilator", 0.5, 200, marks=pytest.mark.slow)])
def test_force_inner_over_time(sim, road_s, n_sweep):
    """force_inner (stage E + the inner loop, four corners in turn, with the state, the trim rings,
    sqrt and both recips) against one FixedForceController over time: a closed-loop afsmc-eq-fixed
    road run replayed (past the 64-sample ring), then frames swept through both fades, the outer
    law's Fd given. Every sample: the four commands, the six state words of every corner, the
    twelve saturation counters; err never set; the cycle count constant."""
    reason = runner.missing_reason(sim)
    if reason:
        pytest.skip(reason)
    from hdl_ref.tb import force_vectors

    seq = force_vectors.inner_sequence(road_s, n_sweep)
    assert seq["n_road"] > 64  # the ring wraps
    assert seq["sat"][-1].sum() > 0 and seq["state"][:, :, 4].min() != seq["state"][:, :, 4].max()  # counts, kff moves
    bdir, vec = force_vectors.build_inner(sim, seq)
    res = runner.run(sim, bdir, "force_inner", "hdl_ref.tb.tb_force_inner", vec, testcase="inner", tag="inner")
    exp = vec["expected"]
    for k in range(len(exp["u"])):
        assert res["u"][k] == exp["u"][k] and res["state"][k] == exp["state"][k] and res["sat"][k] == exp["sat"][k], k
    assert not any(res["err"]) and len(set(res["cycles"])) == 1
