"""Sensor noise and delay, CAN frame faults and the modal baselines (skyhook, LQR) in campaigns.

The frame-fault path (closedloop.frame_faults) is checked against the HIL itself: a lockstep
session on the virtual bus with the same faults and seed must give the same trajectory bit for
bit and the same counts on both nodes; a protocol with the failsafe threshold off by one must not.
"""

from __future__ import annotations

import numpy as np
import pytest

from afsmc_common import ConfigError
from closedloop import frame_faults as ff
from plant.params import VehicleParams
from plant.sim import make_excitation
from studies.campaign import chunk as ch
from studies.campaign.spec import NOISE_CHANNELS, fault_texts, parse_spec, sample_inputs, sensor_options, vehicle_of

V = VehicleParams()

SPEC = """
[campaign]
seed = 5
samples = 4
chunk_samples = 2
duration_s = 0.3
controllers = {controllers}
[vehicle]
sprung_mass_kg = {{ uniform = [1300.0, 1700.0] }}
[road]
kind = "random"
amplitude_m = {{ uniform = [0.01, 0.07] }}
"""


# ---------------------------------------------------------------------------------------------
# The protocol model against the HIL's own pieces (no physics)


FAULT_SETS = [
    ("drop:0.05",), ("corrupt:0.05@ecu", "duplicate:0.1"), ("counter-jump:0.03:40", "corrupt:0.02@plant"),
    ("delay:3:50@plant",), ("reorder:0.03", "drop:0.02@ecu"), ("duplicate:0.05", "corrupt:0.05", "drop:0.02"),
]


@pytest.mark.parametrize("faults", FAULT_SETS)
@pytest.mark.parametrize("side", ["plant", "ecu"])
def test_injector_model_makes_the_hil_injectors_decisions(faults, side):
    """hil.faults.FaultInjector on real frames vs the model's injector on abstract ones: the same
    events, the same frames on the wire in the same order, and the same E2E verdicts."""
    from canframes import CommandFrame, SensorFrame
    from hil.faults import FaultInjector, parse_faults

    frame = SensorFrame() if side == "plant" else CommandFrame()
    sent = []
    real = FaultInjector(parse_faults(faults), side, 77, sent.append)
    model = ff.FrameInjector(ff.parse_frame_faults(faults), side, 77, frame.length)
    wire = []
    for k in range(300):
        data = frame.encode(k, np.zeros((4, 5)) if side == "plant" else np.zeros(4), k)
        real.send(frame.message(data), k * 1e-3)
        model.send(ff.Frame(k, k), k * 1e-3, wire)
    assert real.events == model.events and real.counts == model.counts
    rx, mrx = frame.receiver(), ff.CounterReceiver(frame.layout.max_delta_counter)
    assert len(sent) == len(wire)
    names = ("ok", "ok_some_lost", "repeated", "jumped", "bad_crc")
    for m, f in zip(sent, wire):
        st = names[mrx.check(f)]
        assert rx.check(m.arbitration_id, m.data).name.lower() == st
        if st != "bad_crc":  # (a flipped bit may sit in the sample field)
            assert frame.decode(m.data)[0] == f.addr


def test_fault_syntax_is_the_hils():
    from hil.faults import parse_fault

    for text in ("drop:0.1@plant", "delay:5:100@ecu", "counter-jump:0.2:40", "corrupt:1.0", "reorder:0.5@both"):
        a, b = ff.parse_frame_fault(text), parse_fault(text)
        assert (a.kind, a.side, a.p, a.burst_ms, a.every_ms, a.jump) == (b.kind, b.side, b.p, b.burst_ms, b.every_ms, b.jump)
    for bad, needle in (("drop:2", "probability"), ("kill-ecu:1", "HIL session"), ("smash:0.1", "kind")):
        with pytest.raises(ConfigError, match=needle):
            ff.parse_frame_fault(bad)


# ---------------------------------------------------------------------------------------------
# The faulted loop against a lockstep HIL session


#: Plant-side drops (runs of L drops cost L + 1 samples, so L = 2 trips the plant's failsafe) and
#: corrupt sensor frames (2 stale cycles each at the ECU; back to back: its failsafe and a reset),
#: corrupt and duplicated commands; seed 3 gives every one of these at least once in 400 samples
#: and no run of 10 misses (where the HIL's lockstep plant shortens its timeout to 1 ms, a race
#: the model does not have).
HIL_FAULTS = ("drop:0.03@plant", "corrupt:0.04@plant", "corrupt:0.02@ecu", "duplicate:0.03")
HIL_SEED = 3
HIL_N = 400


def _hil_session(tmp_path, controller, faults, seed, n):
    from hil.session import SessionConfig, run_session

    return run_session(SessionConfig(controller=controller, bus=f"virtual:test-cf-{controller}", road="iso8608:C",
                                     speed_mps=20.0, duration_s=n * 1e-3, seed=seed, faults=faults, timeout_s=0.2,
                                     out_dir=tmp_path / controller))


def _offline(controller, faults, seed, n, gains, **kw):
    exc = make_excitation("iso8608:C", None, duration_s=n * 1e-3, speed_mps=20.0, seed=seed, vehicle=V)
    proto = ff.lockstep_protocol(n, faults, seed, **kw)
    return proto, ff.run_with_frame_faults(V, exc, controller, proto, gains=gains)


def _longest_miss_run(valid):
    runs, n = [0], 0
    for v in valid:
        n = 0 if v else n + 1
        runs.append(n)
    return max(runs)


def _compare(s, proto, res):
    p, e = s.summary["plant"], s.ecu_report
    assert _longest_miss_run(proto.cmd_valid) < 10  # hil.nodes.DEAD_AFTER_MISSES: see HIL_FAULTS
    # counts first (they say what differs when the trajectories do)
    assert p["misses"] == proto.report["plant"]["misses"]
    assert p["failsafe"]["entered_at_cycle"] == proto.report["plant"]["failsafe"]["entered_at_cycle"]
    assert e["failsafe"]["entered_at_cycle"] == proto.report["ecu"]["failsafe"]["entered_at_cycle"]
    assert e["stale_cycles"] == proto.report["ecu"]["stale_cycles"]
    assert e["valid_cycles"] == proto.report["ecu"]["valid_cycles"]
    for key in ("ok", "repeated", "jumped", "bad_crc"):
        assert p["command_rx"][key] == proto.report["plant"]["command_rx"][key], key
        assert e["sensor_rx"][key] == proto.report["ecu"]["sensor_rx"][key], key
    assert [tuple(x) for x in p["faults"]["events"]] == proto.report["plant"]["faults"]["events"]
    assert [tuple(x) for x in e["faults"]["events"]] == proto.report["ecu"]["faults"]["events"]
    np.testing.assert_array_equal(s.hil["hil_cmd_valid"], proto.cmd_valid)
    np.testing.assert_array_equal(s.hil["hil_failsafe"], proto.plant_failsafe)
    for key in ("x", "y", "u", "sensors"):
        assert np.array_equal(getattr(s.result, key), getattr(res, key)), key


def test_faulted_loop_is_bit_identical_to_a_hil_lockstep_session(tmp_path):
    from firmware_model.gains import load_gains

    s = _hil_session(tmp_path, "afsmc", HIL_FAULTS, HIL_SEED, HIL_N)
    gains = load_gains(s.out_dir / "gains.json")
    proto, res = _offline("afsmc", HIL_FAULTS, HIL_SEED, HIL_N, gains)
    r = proto.report
    # the pattern exercises what it claims to: both failsafes (the ECU's with a controller reset),
    # misses from lost and from rejected commands, stale cycles
    assert r["plant"]["failsafe"]["entries"] >= 1 and r["ecu"]["failsafe"]["entries"] >= 1
    assert (proto.ev_frame == ff.EV_RESET).any() and proto.bypass.any()
    assert r["plant"]["rejected_commands"] > 0 and r["plant"]["misses"] > r["plant"]["rejected_commands"]
    _compare(s, proto, res)
    # the comparison can fail: the failsafe threshold off by one changes the run
    proto4, res4 = _offline("afsmc", HIL_FAULTS, HIL_SEED, HIL_N, gains, n_fail=ff.FAILSAFE_AFTER_MISSES + 1)
    assert not np.array_equal(res4.x, s.result.x)


@pytest.mark.slow
@pytest.mark.parametrize("controller, faults, seed", [
    ("afsmc-fixed", HIL_FAULTS, HIL_SEED),
    ("afsmc", ("delay:4:100", "reorder:0.01@ecu", "counter-jump:0.01@plant"), 2),
    ("smc", ("reorder:0.02@plant", "drop:0.02@ecu", "duplicate:0.05@plant"), 1),
])
def test_faulted_loop_equals_hil_for_the_fixed_firmware_and_held_frames(tmp_path, controller, faults, seed):
    """The fixed-point firmware (its own reset), and faults that make the ECU run its controller
    on frames held back (delay, reorder: several steps in one plant sample)."""
    from firmware_model.gains import load_gains

    s = _hil_session(tmp_path, controller, faults, seed, HIL_N)
    proto, res = _offline(controller, faults, seed, HIL_N, load_gains(s.out_dir / "gains.json"))
    if "delay:4:100" in faults:
        assert proto.report["ecu"]["late_steps"] > 0
    _compare(s, proto, res)


def test_frame_faults_refuse_the_force_family():
    with pytest.raises(ConfigError, match="plays out the sensor and command streams only"):
        ff.check_frames_capable("skyhook")
    text = SPEC.format(controllers='["passive", "afsmc-force"]') + "[can]\nquantization = true\nfaults = ['drop:0.01']\n"
    with pytest.raises(ConfigError, match="can.faults: controller 'afsmc-force': the offline frame-fault model plays out"):
        parse_spec(text)


# ---------------------------------------------------------------------------------------------
# The campaign path


FAULTED = """
[sensors]
noise_std = { Z = { uniform = [0.0, 0.002] }, F = 30.0 }
delay_samples = { choice = [0, 1] }
[can]
quantization = true
faults = ["drop:0.02@plant", { fault = "corrupt@ecu", p = { uniform = [0.0, 0.05] } }]
"""


@pytest.fixture(scope="module")
def faulted():
    spec = parse_spec(SPEC.format(controllers='["passive", "afsmc"]') + FAULTED)
    return spec, ch.evaluate_chunk(spec, 0, 4).to_pydict()


def test_campaign_rows_are_the_faulted_loops(faulted):
    """Every actuated row is run_with_frame_faults with the sample's faults, fault seed, noise
    and delay; the can_* columns are that protocol's counts; passive is the plain passive car."""
    spec, c = faulted
    inputs = sample_inputs(spec, 0, 4)
    assert len({i["fault_seed"] for i in inputs}) == 4 and len({i["noise_seed"] for i in inputs}) == 4
    assert {i["sensors.delay_samples"] for i in inputs} == {0.0, 1.0}
    for i, inp in enumerate(inputs):
        texts = fault_texts(spec, inp)
        assert texts[0] == "drop:0.02@plant" and texts[1] == f"corrupt:{inp['can.fault1.p']!r}@ecu"
        assert c["can.faults"][2 * i] == " ".join(texts)
        v = vehicle_of(inp)
        exc = ch.excitation_of(spec, inp, v)
        proto = ff.lockstep_protocol(300, texts, inp["fault_seed"])
        noise, delay = sensor_options(inp)
        assert noise["Z"] == inp["sensors.noise_Z"] and noise["F"] == 30.0
        res = ff.run_with_frame_faults(v, exc, "afsmc", proto, gains=spec.gains["afsmc"],
                                       sensor_noise=noise, sensor_delay=delay, noise_seed=inp["noise_seed"])
        lm = ch.loop_metrics(res, v)
        for k in ch.METRICS:
            assert c[k][2 * i + 1] == lm[k], k
        assert c["can_plant_misses"][2 * i + 1] == proto.report["plant"]["misses"] == c["can_plant_misses"][2 * i]
        assert c["can_ecu_stale_cycles"][2 * i] == proto.report["ecu"]["stale_cycles"]
    assert sum(c["can_plant_misses"]) > 0


def test_noise_delay_and_faults_change_the_rows_and_not_the_chunking(faulted):
    spec, c = faulted
    parts = {}
    for a, b in ((0, 1), (1, 3), (3, 4)):
        for k, v in ch.evaluate_chunk(spec, a, b).to_pydict().items():
            parts.setdefault(k, []).extend(v)
    assert parts == c
    # the same samples without noise, delay and faults (the batch evaluator, CAN quantisation on)
    for i, inp in enumerate(sample_inputs(spec, 0, 4)):
        v = vehicle_of(inp)
        exc = ch.excitation_of(spec, inp, v)
        clean = {c_: ch.batch_metrics(v, exc, c_, spec.gains.get(c_), True)["cost1"] for c_ in ("passive", "afsmc")}
        assert c["cost1"][2 * i] == clean["passive"]  # passive: no sensors read, nothing commanded
        assert c["cost1"][2 * i + 1] != clean["afsmc"]


def test_noise_alone_takes_the_fused_loop_with_the_samples_noise():
    from closedloop.loop import run_closed_loop

    spec = parse_spec(SPEC.format(controllers='["passive", "afsmc"]') + "[sensors]\nnoise_std = { Zd = 0.01 }\n")
    assert spec.noisy_sensors and not spec.frame_faults
    c = ch.evaluate_chunk(spec, 1, 2).to_pydict()
    inp = sample_inputs(spec, 1, 2)[0]
    v = vehicle_of(inp)
    res = run_closed_loop(v, ch.excitation_of(spec, inp, v), "afsmc", gains=spec.gains["afsmc"],
                          sensor_noise={k: 0.01 if k == "Zd" else 0.0 for k in NOISE_CHANNELS},
                          noise_seed=inp["noise_seed"])
    assert c["cost1"][1] == ch.loop_metrics(res, v)["cost1"]


def test_skyhook_and_lqr_take_their_default_gain_files():
    """The modal baselines' gains are law parameter vectors, resolved by the registry from
    gains/skyhook.json and gains/lqr.json; their rows are the batch evaluator's on that vector."""
    from closedloop.evaluate import EV_COST1, evaluate_batch
    from closedloop.registry import resolve_gains

    spec = parse_spec(SPEC.format(controllers='["passive", "skyhook", "lqr"]').replace("duration_s = 0.3", "duration_s = 0.1"))
    for name in ("skyhook", "lqr"):
        np.testing.assert_array_equal(spec.gains[name], resolve_gains(name))
    c = ch.evaluate_chunk(spec, 0, 1).to_pydict()
    inp = sample_inputs(spec, 0, 1)[0]
    v = vehicle_of(inp)
    exc = ch.excitation_of(spec, inp, v)
    for i, name in ((1, "skyhook"), (2, "lqr")):
        want = evaluate_batch(v, [exc], name, resolve_gains(name)[None]).table[0, 0, EV_COST1]
        assert c["controller"][i] == name and c["cost1"][i] == want and not c["diverged"][i]
    with pytest.raises(ConfigError, match="gains.skyhook"):
        parse_spec(SPEC.format(controllers='["passive", "skyhook"]') + '[gains]\nskyhook = "gains/tuned_afsmc.json"\n')


def test_report_has_the_bus_side_and_replayable_seeds(tmp_path, faulted):
    import pyarrow as pa

    from studies.campaign import engine, report

    spec, c = faulted
    engine.prepare_dir(spec, tmp_path)
    engine.write_chunk(tmp_path, engine.Chunk(0, 0, 4), pa.Table.from_pydict(c, schema=ch.schema(spec)))
    res = report.summarise(tmp_path)
    misses = np.array(c["can_plant_misses"][0::2])
    assert res["can"]["samples"] == 4 and res["can"]["plant_misses_max"] == misses.max()
    assert res["can"]["plant_failsafe_share"] == np.mean(np.array(c["can_plant_failsafe_entries"][0::2]) > 0)
    worst = res["controllers"]["afsmc"]["worst"][0]
    i = c["sample"].index(worst["sample"])
    assert worst["fault_seed"] == c["fault_seed"][i] and worst["can.faults"] == c["can.faults"][i]
    assert "## CAN faults (4 samples" in report.render_markdown(res)
