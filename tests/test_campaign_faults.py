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
@pytest.mark.parametrize("side, stream", [("plant", ""), ("ecu", ""), ("plant", "act")])
def test_injector_model_makes_the_hil_injectors_decisions(faults, side, stream):
    """hil.faults.FaultInjector on real frames vs the model's injector on abstract ones: the same
    events, the same frames on the wire in the same order, and the same E2E verdicts; for the
    plant's sensor frames, its actuator-sensor frames (stream "act": its own seed string, frame
    length and counter offset) and the ECU's command frames. (Mutation: the model's injector
    without the ":act" suffix in its seed -> the act cases fail.)"""
    from canframes import ActSensorFrame, CommandFrame, SensorFrame
    from hil.faults import ACT_FAULTED_IDS, FAULTED_IDS, FaultInjector, parse_faults

    frame = ActSensorFrame() if stream else SensorFrame() if side == "plant" else CommandFrame()
    values = np.zeros((4, 2)) if stream else np.zeros((4, 5)) if side == "plant" else np.zeros(4)
    sent = []
    real = FaultInjector(parse_faults(faults), side, 77, sent.append,
                         faulted_ids=ACT_FAULTED_IDS if stream else FAULTED_IDS, stream=stream)
    model = ff.FrameInjector(ff.parse_frame_faults(faults), side, 77, frame.length, stream=stream)
    wire = []
    for k in range(300):
        data = frame.encode(k, values, k)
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


def _error(parse, text) -> str:
    with pytest.raises(ConfigError) as exc:
        parse(text)
    return str(exc.value)


def test_one_fault_parser_two_wordings():
    """The HIL and the offline model parse with canframes.faultspec: the HIL's errors say
    `--fault`, the offline model's `fault`; kill-ecu is a HIL session's only."""
    from hil.faults import parse_fault, parse_faults

    f = ff.parse_frame_fault("counter-jump:0.2:40@plant")
    assert (f.kind, f.side, f.p, f.jump) == ("counter-jump", "plant", 0.2, 40) and f == parse_fault(f.text)
    assert _error(parse_fault, "drop:2") == "--fault 'drop:2': probability 2 must be in 0..1"
    assert _error(ff.parse_frame_fault, "drop:2") == "fault 'drop:2': probability 2 must be in 0..1"
    assert _error(ff.parse_frame_fault, "delay:5:5@ecu") == "fault 'delay:5:5@ecu': burst_ms 5 must be in (0, every_ms=5)"
    kinds = "drop, delay, duplicate, reorder, corrupt, counter-jump"
    assert _error(parse_fault, "smash:0.1") == f"--fault 'smash:0.1': kind 'smash' must be one of {kinds}, kill-ecu"
    assert _error(ff.parse_frame_fault, "smash:0.1") == f"fault 'smash:0.1': kind 'smash' must be one of {kinds}"
    assert parse_fault("kill-ecu:1").t_s == 1.0
    assert _error(ff.parse_frame_fault, "kill-ecu:1") == f"fault 'kill-ecu:1': {ff.KILL_ECU_REFUSED}"
    assert ff.KILL_ECU_REFUSED.startswith("kill-ecu needs a HIL session")
    with pytest.raises(ConfigError, match="kill-ecu needs a HIL session"):
        ff.parse_frame_faults([parse_faults(["kill-ecu:2"])[0]])  # a parsed HIL spec is refused too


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
    from closedloop.registry import get

    exc = make_excitation("iso8608:C", None, duration_s=n * 1e-3, speed_mps=20.0, seed=seed, vehicle=V)
    proto = ff.lockstep_protocol(n, faults, seed, act_stream=get(controller).reads_actuator_sensors, **kw)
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
    if proto.act_stream:  # the actuator-sensor stream: its injector, the ECU's receiver, its pairing
        assert [tuple(x) for x in p["faults_act"]["events"]] == proto.report["plant"]["faults_act"]["events"]
        model = proto.report["ecu"]["act_sensor_rx"]
        assert {k: e["act_sensor_rx"].get(k, 0) for k in model} == model
        assert not any(v for k, v in e["act_sensor_rx"].items() if k not in model)  # (wrong length, id, lost)
        assert e["incomplete_cycles"] == proto.report["ecu"]["incomplete_cycles"]
    else:
        assert "act_sensor_rx" not in e and p["faults_act"] is None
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


#: The force family: faults on both sides, corrupt / drop / reorder / delay on the plant's side
#: (its sensor and actuator-sensor frames, each stream with its own draws), corrupt commands and
#: duplicates everywhere; seed 149 hits the actuator-sensor stream with each of the four plant
#: faults, both failsafes (the ECU's with a reset), lost partners (incomplete cycles) and, out of
#: failsafe, a step on held frames (sample 275's pair, released by the delay at 276 while sensor
#: frame 276 was dropped) whose command the plant applies, with no run of 10 misses.
FORCE_FAULTS = ("drop:0.02@plant", "corrupt:0.015@plant", "reorder:0.008@plant", "delay:1:25@plant",
                "corrupt:0.02@ecu", "duplicate:0.02")
FORCE_SEED = 149


def _force_case(tmp_path, controller):
    from firmware_model.gains import load_gains

    s = _hil_session(tmp_path, controller, FORCE_FAULTS, FORCE_SEED, HIL_N)
    gains = load_gains(s.out_dir / "gains.json")
    proto, res = _offline(controller, FORCE_FAULTS, FORCE_SEED, HIL_N, gains)
    _compare(s, proto, res)
    # the pattern exercises what it claims to (checked after the comparison, which names a
    # mutation's first difference)
    r = proto.report
    assert proto.act_stream
    assert all(r["plant"]["faults_act"]["counts"][k] > 0 for k in ("drop", "corrupt", "reorder", "delay"))
    assert r["plant"]["failsafe"]["entries"] >= 1 and r["ecu"]["failsafe"]["entries"] >= 1
    assert (proto.ev_frame == ff.EV_RESET).any() and r["ecu"]["late_steps"] > 0
    late = [k for k in range(HIL_N) for e in range(proto.ev_ptr[k], proto.ev_ptr[k + 1])
            if 0 <= proto.ev_frame[e] < k and proto.src[k] == e and not proto.bypass[k - 8:k + 1].any()]
    assert late  # a step on held frames that the plant applies, the actuator working (no bypass)
    assert r["ecu"]["incomplete_cycles"] > 0 and r["ecu"]["act_sensor_rx"]["bad_crc"] > 0
    assert r["ecu"]["act_sensor_rx"]["jumped"] > 0
    return s, gains


def test_faulted_force_loop_is_bit_identical_to_a_hil_lockstep_session(tmp_path):
    """afsmc-force (the AFSMC law through the inner force loop: its ECU reads the sensor and the
    actuator-sensor frame of each sample) with faults on both sides and on both plant streams:
    the same trajectory, commands and sensors as the HIL session, and the same counts of both
    nodes, of both plant injectors and of the ECU's actuator-sensor receiver. The model without
    the plant-side faults is not that run. (Mutations, each fails this test at the comparison:
    the act injector's seed without ":act"; a bad actuator frame leaving the waiting sensor frame
    pending; a sensor frame not closing the cycle still waiting for its actuator frame; a step on
    held frames reading the current sample's PL, xv instead of the held actuator frame's.)"""
    s, gains = _force_case(tmp_path, "afsmc-force")
    clean = ff.lockstep_protocol(HIL_N, tuple(f for f in FORCE_FAULTS if not f.endswith("@plant")), FORCE_SEED,
                                 act_stream=True)
    exc = make_excitation("iso8608:C", None, duration_s=HIL_N * 1e-3, speed_mps=20.0, seed=FORCE_SEED, vehicle=V)
    assert not np.array_equal(ff.run_with_frame_faults(V, exc, "afsmc-force", clean, gains=gains).x, s.result.x)


@pytest.mark.slow
def test_faulted_fixed_force_firmware_is_bit_identical_to_a_hil_lockstep_session(tmp_path):
    """afsmc-force-fixed (the integer AFSMC + inner force loop, its own reset) under the same faults."""
    from hil.nodes import fixed_model_error

    if fixed_model_error("afsmc-force-fixed"):
        pytest.skip(fixed_model_error("afsmc-force-fixed"))
    _force_case(tmp_path, "afsmc-force-fixed")


@pytest.mark.parametrize("controller", ["afsmc", "afsmc-fixed", "afsmc-force", "afsmc-force-fixed", "skyhook"])
def test_reset_controller_is_the_controllers_reset(controller):
    """The faulted loop's reset (the ECU's failsafe entry) leaves every kernel array as the
    controller object's own reset() does (which the HIL's ECU calls), after steps that moved them.
    (Mutation: the force family's reset without `istate` -> afsmc-force and skyhook fail.)"""
    from numba import njit

    from closedloop import step
    from closedloop.loop import controller_struct
    from closedloop.registry import get, make_controller

    reset = njit(lambda c: step.reset_controller(c))  # the faulted loop's call, compiled

    spec = get(controller)
    a, b = make_controller(controller), make_controller(controller)
    rng = np.random.default_rng(4)
    scale = np.array([0.01, 0.1, 0.01, 0.1, 300.0, 2e5, 2e-4])[: 7 if spec.reads_actuator_sensors else 5]
    for _ in range(20):
        s = rng.normal(0.0, 1.0, (4, scale.size)) * scale
        a.step(s)
        b.step(s)
    before = [np.array(x, copy=True) for x in b.kernel_args() if isinstance(x, np.ndarray)]
    a.reset()
    reset(controller_struct(b, spec))
    after_a = [x for x in a.kernel_args() if isinstance(x, np.ndarray)]
    after_b = [x for x in b.kernel_args() if isinstance(x, np.ndarray)]
    assert any(not np.array_equal(x, y) for x, y in zip(before, after_b))  # the reset did something
    for i, (x, y) in enumerate(zip(after_a, after_b)):
        assert np.array_equal(x, y), i


def test_frame_faults_take_every_controller_with_a_frame_kind(monkeypatch):
    """The force family runs with faults offline now (its protocol with the act stream); a
    controller with no frame kind is refused, and so is a protocol of the wrong streams."""
    import dataclasses

    from closedloop import registry

    for name in ("afsmc-force", "afsmc-force-fixed", "smc-force", "skyhook", "lqr", "afsmc"):
        ff.check_frames_capable(name)
    spec = parse_spec(SPEC.format(controllers='["passive", "afsmc-force", "afsmc"]')
                      + "[can]\nquantization = true\nfaults = ['drop:0.01']\n")
    assert spec.frame_faults
    monkeypatch.setitem(registry.CONTROLLERS, "offline-only",
                        dataclasses.replace(registry.CONTROLLERS["afsmc"], name="offline-only", frame_kind=None))
    with pytest.raises(ConfigError, match="controller 'offline-only' has no frame kind"):
        ff.check_frames_capable("offline-only")
    exc = make_excitation("iso8608:C", None, duration_s=0.01, speed_mps=20.0, seed=1, vehicle=V)
    for name, act in (("afsmc-force", False), ("afsmc", True)):
        with pytest.raises(ConfigError, match=f"act_stream={not act}"):
            ff.run_with_frame_faults(V, exc, name, ff.lockstep_protocol(10, ["drop:0.1"], 1, act_stream=act))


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


def test_force_family_rows_run_the_protocol_with_the_actuator_frames():
    """A faulted campaign takes the force family: its rows are run_with_frame_faults on the
    sample's protocol played out with the actuator-sensor stream, and carry that protocol's
    counts (more stale cycles: its frames are faulted too); the AFSMC's rows of the same sample
    carry the protocol of the sensor and command frames. (Mutation: every row given the counts
    of the first protocol played out -> this fails.)"""
    text = (SPEC.format(controllers='["passive", "afsmc", "afsmc-force"]').replace("duration_s = 0.3", "duration_s = 0.2")
            + "[can]\nquantization = true\nfaults = ['corrupt:0.05@plant', 'drop:0.03']\n")
    spec = parse_spec(text)
    c = ch.evaluate_chunk(spec, 2, 3).to_pydict()
    inp = sample_inputs(spec, 2, 3)[0]
    v = vehicle_of(inp)
    exc = ch.excitation_of(spec, inp, v)
    texts = fault_texts(spec, inp)
    plain = ff.lockstep_protocol(200, texts, inp["fault_seed"])
    act = ff.lockstep_protocol(200, texts, inp["fault_seed"], act_stream=True)
    assert act.report["ecu"]["stale_cycles"] > plain.report["ecu"]["stale_cycles"]
    assert c["controller"] == ["passive", "afsmc", "afsmc-force"]
    for i, proto in ((0, plain), (1, plain), (2, act)):
        assert c["can_ecu_stale_cycles"][i] == proto.report["ecu"]["stale_cycles"]
        assert c["can_plant_misses"][i] == proto.report["plant"]["misses"]
    lm = ch.loop_metrics(ff.run_with_frame_faults(v, exc, "afsmc-force", act, gains=spec.gains["afsmc-force"]), v)
    for k in ch.METRICS:
        assert c[k][2] == lm[k], k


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
