"""RTL twins of the fixed-point blocks against the numba model, bit for bit, on every available
simulator (Icarus, Verilator) through cocotb. Vectors: hdl_ref/tb/vectors.py; cocotb side:
hdl_ref/tb/tb_blocks.py. The pytest side re-compares what the RTL produced (the results file),
so a simulation that silently ran nothing cannot pass."""

import pytest

from firmware_model.fixed import ops
from hdl_ref import runner
from hdl_ref.tb import vectors

pytestmark = pytest.mark.hdl


@pytest.fixture(scope="module", params=runner.SIMULATORS)
def blocks(request):
    sim = request.param
    reason = runner.missing_reason(sim)
    if reason:
        pytest.skip(reason)
    bdir, banks = vectors.build_blocks(sim)
    return sim, bdir, banks


def _run(blocks, bank):
    sim, bdir, banks = blocks
    return runner.run(sim, bdir, "tb_blocks", "hdl_ref.tb.tb_blocks", banks[bank][1], testcase=bank, tag=bank)


def _check_ports(vec, res):
    n = 0
    for inst in vec["instances"]:
        for port, (_, _, exp) in inst["outputs"].items():
            got = res[inst["name"]][port]
            assert len(got) == len(exp), inst["desc"]
            bad = [k for k, (a, b) in enumerate(zip(got, exp)) if a != b]
            assert not bad, f"{inst['desc']} {port}: {len(bad)} mismatches, first at {bad[0]}: rtl {got[bad[0]]} model {exp[bad[0]]}"
            n += len(got)
    return n


def test_vectors_discriminate():
    """The comb vectors tell every rounding and overflow mode apart, and saturate: an RTL with
    the wrong mode or no saturation would mismatch."""
    _, vec = vectors.comb_bank()
    by_desc = {i["desc"]: i for i in vec["instances"]}
    ys = [tuple(by_desc[f"resize s3.6->s1.3 {ops.RND_NAMES[r]} sat"]["outputs"]["y"][2]) for r in range(ops.N_RND)]
    assert len(set(ys)) == ops.N_RND
    for r in range(ops.N_RND):
        sat = by_desc[f"resize s3.6->s1.3 {ops.RND_NAMES[r]} sat"]["outputs"]
        wrap = by_desc[f"resize s3.6->s1.3 {ops.RND_NAMES[r]} wrap"]["outputs"]
        assert sat["y"][2] != wrap["y"][2] and sum(sat["ovf"][2]) > 0
    muls = [i for i in vec["instances"] if i["desc"].startswith("mul")]
    assert all(sum(i["outputs"]["ovf"][2]) > 0 for i in muls)


def test_fx_resize_and_mul(blocks):
    _, _, banks = blocks
    vec = banks["comb"][1]
    res = _run(blocks, "comb")
    assert _check_ports(vec, res) >= 36 * 1024


def test_gauss_mu(blocks):
    _, _, banks = blocks
    vec = banks["pipe"][1]
    res = _run(blocks, "pipe")
    assert _check_ports(vec, res) == len(vec["instances"]) * vec["steps"]
    # PIPE = 0, 1, afsmc_top's PIPE = PIPE_IN = PIPE_RD = 1 and force_top's PIPE_AD = 1 on top
    assert {i["latency"] for i in vec["instances"]} == {2, 3, 5, 6}
    for inst in vec["instances"]:  # both branches exercised: interpolated and beyond d_max
        mu = inst["outputs"]["mu"][2]
        assert 0 in mu and len(set(mu)) > 100


def test_recip(blocks):
    _, _, banks = blocks
    vec = banks["seq"][1]
    res = _run(blocks, "seq")
    _check_ports(vec, res)
    for inst in vec["instances"]:
        assert set(res["_cycles"][inst["name"]]) == {inst["cycles"]}
        assert 1 in inst["outputs"]["div_zero"][2]  # x == 0 is in every set
    assert any(1 in i["outputs"]["ovf"][2] for i in vec["instances"])


def test_sqrt_fx(blocks):
    """sqrt_fx against lut.sqrt_fx: exhaustive small formats in every rounding mode, a signed
    input (negatives flag bad input and count as 0), overflowing outputs (sat, checked, wrap) and
    the force loop's rad -> sq at full width; y, ovf, bad and the latency compared."""
    _, _, banks = blocks
    vec = banks["sqrt"][1]
    res = _run(blocks, "sqrt")
    assert _check_ports(vec, res) == 3 * len(vec["instances"]) * vec["steps"]
    by = {i["desc"]: i for i in vec["instances"]}
    for inst in vec["instances"]:
        assert set(res["_cycles"][inst["name"]]) == {inst["cycles"]}, inst["desc"]
    # the vectors tell the modes apart: floor and nearest differ, each overflow mode fires
    near, flo = (by[f"sqrt u4.4->u2.4 {m} sat"]["outputs"]["y"][2] for m in ("half_up", "floor"))
    assert near != flo
    assert all(1 in by[d]["outputs"]["ovf"][2] for d in by if d.startswith("sqrt u6.0"))
    assert 1 in by["sqrt s3.4->u2.3 half_up checked"]["outputs"]["bad"][2]
    assert 1 in by["sqrt u2.20->u1.20 half_up checked"]["outputs"]["ovf"][2]  # sqrt(4 - 2^-20) rounds to 2


def test_gl_mac(blocks):
    _, _, banks = blocks
    vec = banks["gl"][1]
    res = _run(blocks, "gl")
    for inst in vec["instances"]:
        assert res[inst["name"]] == inst["expected"], inst["desc"]
        assert res["_cycles"][inst["name"]] == [inst["cycles"]]
        flat = [v for row in inst["expected"] for b in row for v in b]
        assert len(set(flat)) > len(flat) // 4  # not a constant output
    ya = [v for row in vec["instances"][0]["expected"] for b in row for v in b]
    hi = (1 << (vec["instances"][0]["y_bits"] - 1)) - 1
    assert hi in ya and -hi - 1 in ya  # the full-scale stretch saturates the narrow output


def test_gl_mac_pair(blocks):
    """afsmc_top's GL unit: one ring, two lanes with their own weight row; the split MAC with fin
    at every alignment against the end of the older samples' reads, and full MACs."""
    _, _, banks = blocks
    vec = banks["glp"][1]
    res = _run(blocks, "glp")
    for inst in vec["instances"]:
        assert res[inst["name"]]["y"] == inst["expected"], inst["desc"]
        assert res[inst["name"]]["cycles"] == inst["cycles"], inst["desc"]
        for lane in range(2):
            ys = [y[lane] for y in inst["expected"]]
            assert len(set(ys)) > len(ys) // 2, (inst["desc"], lane)  # not a constant output
        L = int(inst["desc"].split("L=")[1].split()[0])
        assert {d for m, d in inst["modes"] if m == "pre"} >= set(range(L + 4))
        assert ["full", 0] in inst["modes"]


def test_committed_stage_rtl_is_current():
    """hdl_ref/rtl/<stage>.v are what hdl_ref.stages makes from today's format table and program."""
    from hdl_ref import stages

    for name, m in stages.modules().items():
        assert stages.path_of(name).read_text() == m.verilog, f"{name}: run python -m hdl_ref.stages"


def test_stage_modules(blocks):
    """xi_sq, sliding_surface, desired_force, phi_update, force_error, fopid against the numba stage
    functions of the same names: every closed-loop row of three roads (default gains) and random
    full-format rows for three gain sets; outputs, the checked-overflow flag and every saturating
    point's flag compared bit for bit."""
    _, _, banks = blocks
    vec = banks["stages"][1]
    res = _run(blocks, "stages")
    assert _check_ports(vec, res) >= 6 * vec["steps"]
    n_loop = 3 * 300 * 4  # the closed-loop rows come first: the firmware never overflows there
    for inst in vec["instances"]:
        out = inst["outputs"]
        assert not any(out["ovf"][2][:n_loop]), inst["desc"]
        if "sat" in out:  # each saturating point both clamps and passes
            for b in range(out["sat"][0]):
                flags = [(v >> b) & 1 for v in out["sat"][2]]
                assert 0 < sum(flags) < len(flags), (inst["desc"], b)
    assert any(any(i["outputs"]["ovf"][2]) for i in vec["instances"])  # the random rows reach a checked overflow
