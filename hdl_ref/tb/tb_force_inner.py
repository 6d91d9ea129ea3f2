"""cocotb side of force_inner's test: one start per sample with that sample's sensors and Fd, every
output read at done and written to $AFSMC_HDL_RESULTS (the pytest side compares; no model code)."""

import cocotb
from cocotb.clock import Clock
from cocotb.triggers import ReadOnly, RisingEdge, Timer, with_timeout
from cocotb.utils import get_sim_time

from hdl_ref.tb.exchange import load_vectors, save_results

PERIOD_NS = 10


def _signed(u, w):
    return u - (1 << w) if u >> (w - 1) else u


@cocotb.test()
async def inner(dut):
    vec = load_vectors()
    cocotb.start_soon(Clock(dut.clk, PERIOD_NS, unit="ns").start())
    for n, v in vec["consts"].items():
        getattr(dut, n).value = v
    dut.start.value = 0
    dut.rst.value = 1
    for _ in range(3):
        await RisingEdge(dut.clk)
    dut.rst.value = 0
    await RisingEdge(dut.clk)
    res = {"u": [], "state": [], "sat": [], "err": [], "cycles": []}
    ub = vec["u_bits"]
    for k in range(len(vec["sin"])):
        dut.sin.value = vec["sin"][k]
        dut.fd_in.value = vec["fd_in"][k]
        dut.start.value = 1
        await RisingEdge(dut.clk)
        t0 = get_sim_time(unit="ns")
        dut.start.value = 0
        await with_timeout(RisingEdge(dut.done), 5000 * PERIOD_NS, timeout_unit="ns")
        await ReadOnly()
        res["cycles"].append(round((get_sim_time(unit="ns") - t0) / PERIOD_NS))
        u = int(dut.u.value)
        res["u"].append([_signed((u >> (c * ub)) & ((1 << ub) - 1), ub) for c in range(4)])
        st = int(dut.state.value)
        rows = []
        for c in range(4):
            base = st >> (c * vec["st_w"])
            rows.append([_signed((base >> off) & ((1 << w) - 1), w) if s else (base >> off) & ((1 << w) - 1)
                         for _, off, w, s in vec["st_layout"]])
        res["state"].append(rows)
        sc = int(dut.sat_cnt.value)
        res["sat"].append([(sc >> (32 * i)) & 0xFFFFFFFF for i in range(vec["n_sat"])])
        res["err"].append(int(dut.err.value))
        await Timer(1, unit="ns")
    save_results(res)
    exp = vec["expected"]
    bad = [k for k in range(len(exp["u"])) if res["u"][k] != exp["u"][k] or res["state"][k] != exp["state"][k]
           or res["sat"][k] != exp["sat"][k]]
    assert not bad, f"{len(bad)} samples differ, first {bad[0]}: rtl u {res['u'][bad[0]]} model {exp['u'][bad[0]]}"
    assert not any(res["err"])
