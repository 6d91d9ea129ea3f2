"""cocotb side of the force-loop stage module test: every case of $AFSMC_HDL_VECTORS driven into
all stage modules at once (combinational), every output and recorded port written to
$AFSMC_HDL_RESULTS, the outputs asserted equal to the model's. No model code runs here."""

import cocotb
from cocotb.triggers import Timer

from hdl_ref.tb.exchange import load_vectors, save_results
from hdl_ref.tb.tb_blocks import bits, compare, read_port


@cocotb.test()
async def force_stages(dut):
    vec = load_vectors()
    res = {i["name"]: {p: [] for p in list(i["outputs"]) + list(i.get("record", {}))} for i in vec["instances"]}
    ins = [(getattr(dut, f"{i['name']}_{p}"), w, vals) for i in vec["instances"] for p, (w, vals) in i["inputs"].items()]
    outs = [(res[i["name"]][p], getattr(dut, f"{i['name']}_{p}"), spec[0], spec[1])
            for i in vec["instances"] for p, spec in list(i["outputs"].items()) + list(i.get("record", {}).items())]
    for k in range(vec["steps"]):
        for h, w, vals in ins:
            h.value = bits(vals[k], w)
        await Timer(1, unit="ns")
        for lst, h, w, s in outs:
            lst.append(read_port(h, w, s))
    save_results(res)
    bad = compare(vec, res)
    assert not bad, "\n".join(bad[:20])
