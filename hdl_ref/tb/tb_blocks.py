"""cocotb side of the block tests: drives the vectors from $AFSMC_HDL_VECTORS into the generated
wrapper, records every RTL output to $AFSMC_HDL_RESULTS and asserts bit equality with the
model's outputs carried in the same file. No model code runs here."""

import cocotb
from cocotb.clock import Clock
from cocotb.triggers import ReadOnly, RisingEdge, Timer, with_timeout
from cocotb.utils import get_sim_time

from hdl_ref.tb.exchange import load_vectors, save_results

PERIOD_NS = 10


def bits(v, w):
    return int(v) & ((1 << w) - 1)


def read_port(handle, w, signed):
    u = int(handle.value)  # raises on X/Z: an unresolved output fails the test
    if signed and u >> (w - 1):
        u -= 1 << w
    return u


def compare(vec, res):
    """First mismatch per instance/port, as readable lines."""
    bad = []
    for inst in vec["instances"]:
        for port, (w, s, exp) in inst.get("outputs", {}).items():
            got = res[inst["name"]][port]
            if got != exp:
                k = next((i for i, (a, b) in enumerate(zip(got, exp)) if a != b), min(len(got), len(exp)))
                ins = {p: v[1][k] for p, v in inst["inputs"].items()} if k < len(exp) else {}
                bad.append(f"{inst['desc']}: {port}[{k}] rtl {got[k] if k < len(got) else None} "
                           f"model {exp[k] if k < len(exp) else None} inputs {ins} (lengths {len(got)}/{len(exp)})")
    return bad


async def _clock(dut):
    cocotb.start_soon(Clock(dut.clk, PERIOD_NS, unit="ns").start())
    dut.rst.value = 1
    for _ in range(3):
        await RisingEdge(dut.clk)
    dut.rst.value = 0


@cocotb.test()
async def comb(dut):
    """fx_resize / fx_mul: all instances driven in parallel, one vector per ns."""
    await _comb(dut)


@cocotb.test()
async def stages(dut):
    """The stage modules (xi_sq ... fopid), combinational like comb."""
    await _comb(dut)


async def _comb(dut):
    vec = load_vectors()
    dut.clk.value = 0
    dut.rst.value = 0
    res = {i["name"]: {p: [] for p in i["outputs"]} for i in vec["instances"]}
    ins = [(getattr(dut, f"{i['name']}_{p}"), w, vals) for i in vec["instances"] for p, (w, vals) in i["inputs"].items()]
    outs = [(res[i["name"]][p], getattr(dut, f"{i['name']}_{p}"), w, s)
            for i in vec["instances"] for p, (w, s, _) in i["outputs"].items()]
    for k in range(vec["steps"]):
        for h, w, vals in ins:
            h.value = bits(vals[k], w)
        await Timer(1, unit="ns")
        for lst, h, w, s in outs:
            lst.append(read_port(h, w, s))
    save_results(res)
    bad = compare(vec, res)
    assert not bad, "\n".join(bad[:20])


@cocotb.test()
async def pipe(dut):
    """gauss_mu: one input per cycle on every instance, outputs collected on out_valid; the
    latency is checked too."""
    vec = load_vectors()
    await _clock(dut)
    n, insts = vec["steps"], vec["instances"]
    lat = max(i["latency"] for i in insts)
    res = {i["name"]: {p: [] for p in i["outputs"]} for i in insts}
    lat_seen = {i["name"]: None for i in insts}
    for k in range(n + lat + 2):
        for i in insts:
            getattr(dut, f"{i['name']}_in_valid").value = 1 if k < n else 0
            for p, (w, vals) in i["inputs"].items():
                getattr(dut, f"{i['name']}_{p}").value = bits(vals[min(k, n - 1)], w)
        await RisingEdge(dut.clk)
        await ReadOnly()
        for i in insts:
            if int(getattr(dut, f"{i['name']}_out_valid").value):
                if lat_seen[i["name"]] is None:
                    lat_seen[i["name"]] = k + 1
                for p, (w, s, _) in i["outputs"].items():
                    res[i["name"]][p].append(read_port(getattr(dut, f"{i['name']}_{p}"), w, s))
        await Timer(1, unit="ns")  # leave the read-only phase before driving
    save_results(res)
    bad = compare(vec, res)
    want = {i["name"]: i["latency"] for i in insts}
    bad += [f"{nm}: latency {v}, expected {want[nm]}" for nm, v in lat_seen.items() if v != want[nm]]
    assert not bad, "\n".join(bad[:20])


async def _recip_seq(dut, inst, res, cyc):
    nm = inst["name"]
    start, x, done = (getattr(dut, f"{nm}_{p}") for p in ("start", "x", "done"))
    w, vals = inst["inputs"]["x"]
    for v in vals:
        x.value = bits(v, w)
        start.value = 1
        await RisingEdge(dut.clk)
        start.value = 0
        n = await _wait_done(dut, done, 100, inst["desc"])
        cyc.append(n)
        for p, (ow, s, _) in inst["outputs"].items():
            res[nm][p].append(read_port(getattr(dut, f"{nm}_{p}"), ow, s))
        await Timer(1, unit="ns")


@cocotb.test()
async def seq(dut):
    """recip: each instance runs its own start/done sequence concurrently; the start -> done
    latency must be the documented constant."""
    await _seq(dut)


@cocotb.test()
async def sqrt(dut):
    """sqrt_fx: as seq (start / done per input, every instance concurrently, latency checked)."""
    await _seq(dut)


async def _seq(dut):
    vec = load_vectors()
    for i in vec["instances"]:
        getattr(dut, f"{i['name']}_start").value = 0
    await _clock(dut)
    res = {i["name"]: {p: [] for p in i["outputs"]} for i in vec["instances"]}
    cycles = {i["name"]: [] for i in vec["instances"]}
    tasks = [cocotb.start_soon(_recip_seq(dut, i, res, cycles[i["name"]])) for i in vec["instances"]]
    for t in tasks:
        await t
    res["_cycles"] = cycles
    save_results(res)
    bad = compare(vec, res)
    bad += [f"{i['desc']}: latency {sorted(set(cycles[i['name']]))}, expected {i['cycles']}"
            for i in vec["instances"] if set(cycles[i["name"]]) != {i["cycles"]}]
    assert not bad, "\n".join(bad[:20])


async def _wait_done(dut, done, limit, what):
    """Cycles from the start edge to done, with Python asleep in between (waking it every
    clock would make the simulation 10x slower)."""
    t0 = get_sim_time(unit="ns")
    await with_timeout(RisingEdge(done), (limit + 2) * PERIOD_NS, timeout_unit="ns")
    await ReadOnly()
    return round((get_sim_time(unit="ns") - t0) / PERIOD_NS)


async def _pulse(dut, sig):
    sig.value = 1
    await RisingEdge(dut.clk)
    sig.value = 0


async def _gl_seq(dut, inst, res, cyc):
    nm = inst["name"]
    h = {p: getattr(dut, f"{nm}_{p}") for p in ("push", "start", "advance", "bank", "wsel", "e_in", "done", "y")}
    got = []
    for row in inst["e"]:
        out_row = []
        for b, e in enumerate(row):
            h["bank"].value = b
            h["e_in"].value = bits(e, inst["e_bits"])
            await _pulse(dut, h["push"])
            outs = []
            for s in range(inst["n_sets"]):
                h["wsel"].value = s
                await _pulse(dut, h["start"])
                n = await _wait_done(dut, h["done"], inst["cycles"] + 50, inst["desc"])
                cyc.add(n)
                outs.append(read_port(h["y"], inst["y_bits"], inst["y_signed"]))
                await Timer(1, unit="ns")
            out_row.append(outs)
        await _pulse(dut, h["advance"])
        got.append(out_row)
    res[nm] = got


@cocotb.test()
async def gl(dut):
    """gl_mac: per sample, push each bank's error, run every weight set, then advance the ring;
    compared with the model's gl_mac over the same ring for every sample, bank and set."""
    vec = load_vectors()
    for i in vec["instances"]:
        for p in ("push", "start", "advance", "bank", "wsel", "e_in"):
            getattr(dut, f"{i['name']}_{p}").value = 0
    await _clock(dut)
    res, cyc = {}, {i["name"]: set() for i in vec["instances"]}
    tasks = [cocotb.start_soon(_gl_seq(dut, i, res, cyc[i["name"]])) for i in vec["instances"]]
    for t in tasks:
        await t
    res["_cycles"] = {k: sorted(v) for k, v in cyc.items()}
    save_results(res)
    bad = []
    for i in vec["instances"]:
        got, exp = res[i["name"]], i["expected"]
        for t, (g, e) in enumerate(zip(got, exp)):
            if g != e:
                bad.append(f"{i['desc']}: sample {t} rtl {g} model {e}")
                break
        if len(got) != len(exp):
            bad.append(f"{i['desc']}: {len(got)} samples, expected {len(exp)}")
        if cyc[i["name"]] != {i["cycles"]}:
            bad.append(f"{i['desc']}: latency {sorted(cyc[i['name']])}, expected {i['cycles']}")
    assert not bad, "\n".join(bad[:20])


async def _glp_seq(dut, inst, res):
    nm = inst["name"]
    h = {p: getattr(dut, f"{nm}_{p}") for p in ("push", "start", "pre", "fin", "advance", "e_in", "done", "ya", "yb")}
    got, cyc = [], []
    for e, (mode, d) in zip(inst["e"], inst["modes"]):
        h["e_in"].value = bits(e, inst["e_bits"])
        if mode == "pre":
            await _pulse(dut, h["pre"])
            for _ in range(d):
                await RisingEdge(dut.clk)
            await _pulse(dut, h["fin"])
        else:
            await _pulse(dut, h["push"])
            await _pulse(dut, h["start"])
        cyc.append(await _wait_done(dut, h["done"], 4 * len(inst["e"]), inst["desc"]))
        got.append([read_port(h[y], w, s) for y, w, s in zip(("ya", "yb"), inst["y_bits"], inst["y_signed"])])
        await Timer(1, unit="ns")
        await _pulse(dut, h["advance"])
    res[nm] = {"y": got, "cycles": cyc}


@cocotb.test()
async def glp(dut):
    """gl_mac_pair: the split MAC (pre, fin after every delay) and the full one, both lanes, over a
    wrapping ring; outputs and fin / start -> done latencies compared with the model."""
    vec = load_vectors()
    for i in vec["instances"]:
        for p in ("push", "start", "pre", "fin", "advance", "e_in"):
            getattr(dut, f"{i['name']}_{p}").value = 0
    await _clock(dut)
    res = {}
    tasks = [cocotb.start_soon(_glp_seq(dut, i, res)) for i in vec["instances"]]
    for t in tasks:
        await t
    save_results(res)
    bad = []
    for i in vec["instances"]:
        got = res[i["name"]]
        for t, (g, e) in enumerate(zip(got["y"], i["expected"])):
            if g != e:
                bad.append(f"{i['desc']}: sample {t} ({i['modes'][t]}) rtl {g} model {e}")
                break
        for t, (g, e) in enumerate(zip(got["cycles"], i["cycles"])):
            if g != e:
                bad.append(f"{i['desc']}: sample {t} ({i['modes'][t]}) latency {g}, expected {e}")
                break
    assert not bad, "\n".join(bad[:20])
