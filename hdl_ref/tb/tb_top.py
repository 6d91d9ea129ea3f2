"""cocotb side of afsmc_top: the recorded trace replayed sample by sample (``replay``) and the
RTL controller in the loop with the numba plant (``loop``). Python sleeps between start and done
(one wake-up per sample); the clock stays in the simulator. What the RTL produced goes to
$AFSMC_HDL_RESULTS; the pytest side compares it with the firmware model."""

import cocotb
from cocotb.clock import Clock
from cocotb.triggers import FallingEdge, ReadOnly, RisingEdge, Timer, with_timeout
from cocotb.utils import get_sim_time

from hdl_ref.tb.exchange import load_vectors, save_results

PERIOD_NS = 10
MAX_CYCLES = 5000


def _pack(vec, sin):
    """sin (4, 5) raws -> the sin bus: corner c at c * SIN_W, columns at their offsets."""
    v, w = 0, vec["sin_w"]
    for c in range(4):
        for j, (_, off, bits) in enumerate(vec["sin_layout"]):
            v |= (int(sin[c][j]) & ((1 << bits) - 1)) << (c * w + off)
    return v


async def _reset(dut, clock=True):
    """rst for 3 cycles, then wait while afsmc_top clears its GL history (busy high)."""
    if clock:
        cocotb.start_soon(Clock(dut.clk, PERIOD_NS, unit="ns").start())
    dut.start.value = 0
    dut.sin.value = 0
    dut.rst.value = 1
    for _ in range(3):
        await RisingEdge(dut.clk)
    dut.rst.value = 0
    await RisingEdge(dut.clk)
    await ReadOnly()
    if int(dut.busy.value):
        await with_timeout(FallingEdge(dut.busy), MAX_CYCLES * PERIOD_NS, timeout_unit="ns")
    await RisingEdge(dut.clk)


OUTPUTS = ("u", "phi", "pos", "sat_cnt", "err", "dbg")


async def _sample(dut, vec, sin, keys=OUTPUTS):
    """One controller sample: start -> done; returns (the outputs named in keys, cycles)."""
    dut.sin.value = _pack(vec, sin)
    dut.start.value = 1
    await RisingEdge(dut.clk)
    t0 = get_sim_time(unit="ns")
    dut.start.value = 0
    await with_timeout(RisingEdge(dut.done), MAX_CYCLES * PERIOD_NS, timeout_unit="ns")
    await ReadOnly()
    out = {k: int(getattr(dut, k).value) for k in keys}
    cyc = round((get_sim_time(unit="ns") - t0) / PERIOD_NS) + 1
    await Timer(1, unit="ns")
    return out, cyc


async def _read_counters(dut, n):
    """force_top's counter readout (COUNTER_FOLD), after done while busy is low: cnt_sel = i, cnt_q
    one cycle later, for i < n; packed as the sat_cnt bus was (counter i at bits 32 i)."""
    v = 0
    for i in range(n):
        dut.cnt_sel.value = i
        await RisingEdge(dut.clk)
        await ReadOnly()
        assert not int(dut.busy.value)
        v |= int(dut.cnt_q.value) << (32 * i)
        await Timer(1, unit="ns")
    return v


@cocotb.test()
async def replay(dut):
    vec = load_vectors()
    n_cnt = vec.get("cnt_read", 0)  # force_top: the counters by index, not a bus
    if n_cnt:
        dut.cnt_sel.value = 0
    await _reset(dut)
    cycles = set()
    resets = set(vec.get("reset_at", ()))
    keys = tuple(vec.get("outputs", OUTPUTS))  # force_top has a state output too
    res = {k: [] for k in keys}
    keys = tuple(k for k in keys if not (n_cnt and k == "sat_cnt"))
    for k, sin in enumerate(vec["sin"]):
        if k in resets:  # rst between samples: the model's reset() before sample k
            await _reset(dut, clock=False)
        out, cyc = await _sample(dut, vec, sin, keys)
        if n_cnt:
            out["sat_cnt"] = await _read_counters(dut, n_cnt)
        for k, v in out.items():
            res[k].append(str(v) if k == "dbg" else v)
        cycles.add(cyc)
    res["cycles"] = sorted(cycles)
    save_results(res)


@cocotb.test()
async def loop(dut):
    """The numba plant (closedloop.loop.PlantStepper) closed through the simulated RTL controller,
    with the CAN frames' quantisation and the firmware boundary (quantise_inputs) around it."""
    import numpy as np

    from firmware_model.fixed.controller import INPUT_LSB, INPUT_RAW_MAX, quantise_inputs
    from canframes.codec import quantize_command, quantize_sensors
    from closedloop.stepper import PlantStepper
    from plant.params import VehicleParams
    from plant.sim import make_excitation

    vec = load_vectors()
    lp = vec["loop"]
    v = VehicleParams()
    ex = make_excitation(lp["road"], lp["torque"], duration_s=lp["duration_s"], seed=lp["seed"], vehicle=v)
    plant = PlantStepper(v, ex, actuated=True)
    await _reset(dut)
    sin = np.zeros((4, 5), dtype=np.int64)
    ubits, ufrac = vec["u_bits"], vec["u_frac"]
    u_raws = []
    while not plant.done:
        s = quantize_sensors(plant.sensors())
        quantise_inputs(s, INPUT_LSB, INPUT_RAW_MAX, sin)
        out, _ = await _sample(dut, vec, sin.tolist(), keys=("u", "err"))  # the 8k-bit dbg bus costs ms
        raw = [(out["u"] >> (c * ubits)) & ((1 << ubits) - 1) for c in range(4)]
        raw = [r - (1 << ubits) if r >> (ubits - 1) else r for r in raw]
        u_raws.append(raw)
        plant.step(quantize_command(np.ldexp(np.array(raw, dtype=np.float64), -ufrac)))
    res = plant.result("afsmc-fixed")
    save_results({"u_raw": u_raws, "x": res.x.tolist(), "u": res.u.tolist(), "err": out["err"]})
