"""HIL sessions on the in-process virtual bus (lockstep: the ECU inline, driven by the plant's
thread; real time: the ECU in a thread).

Lockstep results are compared with the offline loop with CAN quantisation (an independent
implementation of the same sample semantics); logs are decoded with python-can's LogReader and
cantools; fault counts are compared across the two nodes and with what the injectors report.
"""

import numpy as np
import pytest

from firmware_model import reference as ref
from firmware_model.gains import load_gains
from closedloop.loop import run_closed_loop
from closedloop.registry import make_controller
from closedloop.stepper import run_stepwise
from hil.nodes import fixed_model_error
from hil.replay import read_log
from hil.session import SessionConfig, run_session
from plant.params import VehicleParams
from plant.sim import make_excitation

VEHICLE = VehicleParams()
D_S = 0.5


def _offline(controller, duration_s=D_S, session=None):
    # With a session: the gains it ran (saved in its folder), so that a default gain file edited
    # meanwhile cannot make a difference.
    gains = load_gains(session.out_dir / "gains.json") if session is not None and controller != "passive" else None
    exc = make_excitation("iso8608:C", None, duration_s=duration_s, speed_mps=20.0, seed=0, vehicle=VEHICLE)
    return run_closed_loop(VEHICLE, exc, controller, gains=gains, can_quantization=True)


def _run(tmp_path_factory, controller="afsmc", **kw):
    kw.setdefault("duration_s", D_S)
    out = tmp_path_factory.mktemp(controller)
    return run_session(SessionConfig(controller=controller, bus="virtual:test-session", out_dir=out, **kw))


@pytest.fixture(scope="module")
def afsmc_session(tmp_path_factory):
    return _run(tmp_path_factory, "afsmc")


def _assert_same_run(hil, off):
    assert np.array_equal(hil.x, off.x)
    assert np.array_equal(hil.y, off.y)
    assert np.array_equal(hil.u, off.u)
    assert np.array_equal(hil.sensors, off.sensors)


def test_lockstep_afsmc_is_bit_identical_to_the_offline_loop(afsmc_session):
    _assert_same_run(afsmc_session.result, _offline("afsmc", session=afsmc_session))
    assert afsmc_session.hil["hil_cmd_valid"].all()
    assert afsmc_session.summary["plant"]["command_rx"]["ok"] == 500


def test_lockstep_smc_is_bit_identical_to_the_offline_loop(tmp_path_factory):
    s = _run(tmp_path_factory, "smc")
    _assert_same_run(s.result, _offline("smc", session=s))
    assert s.ecu_placement == "inline" and s.summary["ecu"] == "inline"


def _is_reset_or_its_answer(fid, data):
    """A session RESET frame, or the Diag frame answering one (sample 0, no exec time). The host
    repeats RESET every 50 ms until an answer comes; a thread ECU busy with its first garbage
    collection when the first one comes answers two."""
    from canframes import DiagFrame, SessionCommand, SessionFrame
    from hil.nodes import DIAG_ID, SESSION_ID

    if fid == SESSION_ID:
        return SessionFrame().decode(data).command == SessionCommand.RESET
    if fid == DIAG_ID:
        d = DiagFrame().decode(data)
        return d.sample == 0 and d.exec_time_us == 0
    return False


def _wire_frames(path):
    """(ID, data, direction) of every frame of a log, in order (the times are the wall clock's),
    RESETs and their answers left out; a session frame as its command and sample count, a Diag
    frame as its content (their alive counters count the RESETs and answers before them)."""
    import can

    from canframes import DiagFrame, SessionFrame
    from hil.nodes import DIAG_ID, SESSION_ID

    out = []
    for m in can.LogReader(str(path)):
        fid, data = m.arbitration_id, bytes(m.data)
        if _is_reset_or_its_answer(fid, data):
            continue
        if fid == SESSION_ID:
            c = SessionFrame().decode(data)
            data = (c.command, c.n_samples)
        elif fid == DIAG_ID:  # its content; not its alive counter (the RESET answers count) nor exec time
            d = DiagFrame().decode(data)
            data = (d.sample, d.kind, d.ok, d.sensor_stale, d.failsafe, d.fd_n.tobytes(), d.s.tobytes(),
                    d.phi_hat.tobytes(), tuple(sorted(d.rx.items())))
        out.append((fid, data, m.is_rx))
    return out


def _without_times(report):
    """An ECU report without its timings (exec time percentiles: wall-clock figures)."""
    return {k: v for k, v in report.items() if k != "exec_time_us"}


@pytest.mark.parametrize("controller, faults, duration_s", [
    ("afsmc", (), 0.3),
    ("afsmc-eq", (), 0.3),  # the force family: two sensor-side frames a sample
    # every fault the injectors know, on both streams (their draws are seeded, so both placements
    # meet the same faults): duplicates, drops (misses), corruption, counter jumps, reordering
    ("afsmc-eq", ("duplicate:0.03", "drop:0.01", "corrupt:0.01", "counter-jump:0.01", "reorder:0.01"), 0.4),
    ("afsmc", ("delay:4:100", "kill-ecu:0.25"), 0.3),
])
def test_inline_ecu_is_the_thread_ecu_frame_for_frame(tmp_path_factory, controller, faults, duration_s):
    """The lockstep scheduler (the ECU driven inline from the plant's thread) against the ECU in
    its own thread, the placement the inline one replaced: the same run, the same frames in the
    same order on the plant's wire view and in the ECU's own log, the same HIL records and E2E
    counts on both nodes, the same ECU report."""
    runs = {}
    for ecu in ("thread", "inline"):
        out = tmp_path_factory.mktemp(f"{controller}-{ecu}")
        runs[ecu] = run_session(SessionConfig(controller=controller, bus=f"virtual:test-{ecu}", out_dir=out, ecu=ecu,
                                              duration_s=duration_s, faults=faults, timeout_s=0.05, seed=3,
                                              ecu_log=True))
    t, i = runs["thread"], runs["inline"]
    assert (t.ecu_placement, i.ecu_placement) == ("thread", "inline")
    _assert_same_run(i.result, t.result)
    periodic = {}  # the Diag frames the plant recorded, RESET answers left out (see _wire_frames)
    for name, r in runs.items():
        periodic[name] = ~((r.hil["diag_sample"] == 0) & (r.hil["diag_exec_time_us"] == 0))
    for key in t.hil:
        if key in ("hil_t_send_s", "hil_rtt_s", "diag_exec_time_us"):  # wall-clock records
            continue
        a, b = i.hil[key], t.hil[key]
        if key.startswith("diag_"):
            a, b = a[periodic["inline"]], b[periodic["thread"]]
        assert np.array_equal(a, b, equal_nan=True), key
    for key in ("samples", "command_rx", "usable_commands", "misses", "rejected_commands", "late_commands",
                "other_sample_commands", "failsafe", "faults", "faults_act", "killed_at_sample"):
        assert i.summary["plant"][key] == t.summary["plant"][key], key
    if "kill-ecu:0.25" in faults:
        assert i.ecu_report is None and t.ecu_report is None  # it died mid-session: no report
        assert i.summary["plant"]["misses"] > 0
    else:
        assert _without_times(i.ecu_report) == _without_times(t.ecu_report)
    if faults:
        assert sum(i.summary["plant"]["faults"]["counts"].values()) > 0
    # The ECU's own log too, but not around a kill: the thread's last read before it stops dead
    # may be its 50 ms poll rather than the next frame (a race the inline ECU does not have).
    for node in ("plant",) if "kill-ecu:0.25" in faults else ("plant", "ecu"):
        ft, fi = _wire_frames(t.out_dir / f"{node}.blf"), _wire_frames(i.out_dir / f"{node}.blf")
        assert len(fi) > 2 * 100 * duration_s and ft == fi, node


def test_lockstep_fixed_point_firmware_is_bit_identical_to_its_offline_loop(tmp_path_factory):
    why = fixed_model_error()
    if why:
        pytest.skip(why)
    s = _run(tmp_path_factory, "afsmc-fixed", duration_s=0.2)
    off = _offline("afsmc-fixed", 0.2, session=s)
    for key in ("x", "u", "sensors"):
        assert np.array_equal(getattr(s.result, key), getattr(off, key)), key
    # The plant's recorded outputs are PlantStepper's, i.e. run_stepwise's (the fixed model's fused
    # loop, hil/fixed_loop.py, differs from it by an ulp in y; reported to its owner).
    exc = make_excitation("iso8608:C", None, duration_s=0.2, speed_mps=20.0, seed=0, vehicle=VEHICLE)
    ctrl = make_controller("afsmc-fixed", load_gains(s.out_dir / "gains.json"))
    step = run_stepwise(VEHICLE, exc, ctrl, can_quantization=True, name="afsmc-fixed")
    assert np.array_equal(s.result.y, step.y)


def test_lockstep_fixed_point_over_a_ring_wrap_with_the_command_saturating(tmp_path_factory):
    """>= 1000 samples (the 256-sample GL ring wraps four times) on a bump road, where the fixed-point
    command saturates at the DBC limit both ways and the frames carry it: bit-identical to the
    offline fixed loop with the CAN quantisation (trajectory, commands, sensors)."""
    why = fixed_model_error()
    if why:
        pytest.skip(why)
    d_s, road = 1.2, "bump:0.05"
    s = run_session(SessionConfig(controller="afsmc-fixed", bus="virtual:test-fixed-bump", road=road,
                                  duration_s=d_s, out_dir=tmp_path_factory.mktemp("fixed-bump")))
    exc = make_excitation(road, None, duration_s=d_s, speed_mps=20.0, seed=0, vehicle=VEHICLE)
    off = run_closed_loop(VEHICLE, exc, "afsmc-fixed", gains=load_gains(s.out_dir / "gains.json"),
                          can_quantization=True)
    for key in ("x", "u", "sensors"):
        assert np.array_equal(getattr(s.result, key), getattr(off, key)), key
    u = s.result.u
    assert u.shape[0] >= 1000 and s.hil["hil_cmd_valid"].all()
    assert s.summary["plant"]["command_rx"]["ok"] == u.shape[0]
    # the commands the plant received over the bus hit the DBC range both ways (measured: ~430
    # corner-samples at +10 V and ~430 at -10 V)
    assert (u == 10.0).sum() > 100 and (u == -10.0).sum() > 100


@pytest.mark.parametrize("fmt", ["blf", "asc", "log"])
def test_decoded_log_reproduces_the_recorded_signals(afsmc_session, fmt):
    dec = read_log(afsmc_session.plant_log[fmt])
    npz = np.load(afsmc_session.out_dir / "plant.npz")
    n = npz["u"].shape[0]
    assert np.array_equal(dec.sensor_sample, np.arange(n))
    assert np.array_equal(dec.sensors, npz["sensors"])
    assert np.array_equal(dec.command_sample, np.arange(n))
    assert np.array_equal(dec.volts, npz["u"])
    assert dec.command_status[:, 0].all() and not dec.command_status[:, 1:].any()
    assert all(v == 0 for name in dec.e2e for k, v in dec.e2e[name].items() if k not in ("ok", "ok_some_lost"))


def test_diag_frames_carry_the_controller_internals_every_10_ms(afsmc_session):
    dec = read_log(afsmc_session.plant_log["blf"])
    off = _offline("afsmc", session=afsmc_session)
    # Leading frames answer the host's RESETs (re-sent every 50 ms until one is answered, so a
    # slow first compile can give more than one, all at sample 0); the last answers STOP.
    n_periodic = 50
    lead = dec.diag_sample[: -n_periodic - 1]
    assert lead.size >= 1 and np.all(lead == 0)
    rows = slice(-n_periodic - 1, -1)
    periodic = dec.diag_sample[rows]
    assert np.array_equal(periodic, np.arange(0, 500, 10))
    want = off.diag[periodic]
    assert np.all(np.abs(dec.diag_fd_n[rows] - want[:, :, ref.D_FD]) <= 0.01 + 1e-9)  # Fd: 0.02 N steps
    assert np.array_equal(dec.diag_s[rows], want[:, :, ref.D_S].astype(np.float32).astype(np.float64))
    assert np.array_equal(dec.diag_phi_hat[rows], want[:, :, ref.D_PHI].astype(np.float32).astype(np.float64))


def test_corrupting_every_frame_gives_bad_crcs_and_failsafe_on_both_sides(tmp_path_factory):
    s = _run(tmp_path_factory, duration_s=0.1, faults=("corrupt:1.0",), timeout_s=0.05)
    p, e = s.summary["plant"], s.ecu_report
    assert p["faults"]["counts"]["corrupt"] == 100 == e["sensor_rx"]["bad_crc"]
    assert e["faults"]["counts"]["corrupt"] == 100 == p["command_rx"]["bad_crc"]
    assert p["failsafe"]["entered_at_cycle"] == [2] and e["failsafe"]["entered_at_cycle"] == [2]
    assert np.all(s.result.u == 0.0) and s.hil["hil_failsafe"][2:].all() and not s.hil["hil_failsafe"][:2].any()
    dec = read_log(s.plant_log["blf"])  # the log holds the wire view: the corrupted frames as they went
    assert dec.e2e["AFSMC_Sensor"]["bad_crc"] == 100 and dec.e2e["AFSMC_Command"]["bad_crc"] == 100


def test_duplicates_are_counted_as_repeated_and_change_nothing(tmp_path_factory):
    s = _run(tmp_path_factory, faults=("duplicate:0.05",))
    p, e = s.summary["plant"], s.ecu_report
    assert p["faults"]["counts"]["duplicate"] > 5 and e["faults"]["counts"]["duplicate"] > 5
    assert e["sensor_rx"]["repeated"] == p["faults"]["counts"]["duplicate"]
    assert p["command_rx"]["repeated"] == e["faults"]["counts"]["duplicate"]
    _assert_same_run(s.result, _offline("afsmc", session=s))


def _runs(events, kind):
    """(frame indices hit, [(start, length)] of consecutive runs)."""
    ns = sorted(n for k, n in events if k == kind)
    runs = []
    for n in ns:
        if runs and n == runs[-1][0] + runs[-1][1]:
            runs[-1][1] += 1
        else:
            runs.append([n, 1])
    return ns, runs


def test_dropped_sensor_frames_make_stale_cycles_and_misses(tmp_path_factory):
    n = 400
    s = _run(tmp_path_factory, duration_s=n * 1e-3, faults=("drop:0.015@plant",), timeout_s=0.2, seed=1)
    p, e = s.summary["plant"], s.ecu_report
    ns, runs = _runs(p["faults"]["events"], "drop")
    assert ns and ns[-1] < n - 1
    # The frame after a run of drops has jumped its counter: rejected, a stale cycle at the ECU,
    # answered with a stale command for the wrong sample; so a run of L drops costs L + 1 samples.
    assert e["sensor_rx"]["jumped"] == len(runs) == e["stale_cycles"]
    assert p["misses"] == len(ns) + len(runs)
    assert p["failsafe"]["entries"] == sum(1 for _, length in runs if length + 1 >= 3)
    assert not s.hil["hil_cmd_valid"][ns].any()


def test_counter_jumps_are_rejected_as_jumped_by_the_other_node(tmp_path_factory):
    s = _run(tmp_path_factory, duration_s=0.4, faults=("counter-jump:0.01",), timeout_s=0.2, seed=2)
    p, e = s.summary["plant"], s.ecu_report
    jp, je = p["faults"]["counts"]["counter-jump"], e["faults"]["counts"]["counter-jump"]
    assert jp > 0 and je > 0
    assert e["sensor_rx"]["jumped"] == jp == e["stale_cycles"]
    assert p["command_rx"]["jumped"] == je
    # A jumped sensor frame is answered by a stale command for the right sample (no miss); a jumped
    # command is a miss.
    assert int(s.hil["hil_cmd_sensor_stale"].sum()) == jp
    assert p["misses"] == je


def test_a_reordered_command_costs_three_jumps_and_enters_failsafe(tmp_path_factory):
    s = _run(tmp_path_factory, duration_s=0.3, faults=("reorder:0.01@ecu",), timeout_s=0.1, seed=5)
    p, e = s.summary["plant"], s.ecu_report
    events = sorted(n for k, n in e["faults"]["events"] if k == "reorder")
    assert events and all(b - a > 8 for a, b in zip(events, events[1:]))  # isolated: the rule below holds
    # Profile 5 with max delta 1: k+1 arrives first (gap 2: jumped), then k (backwards: jumped),
    # then k+2 (gap 2 from k: jumped); k+3 is ok again. Three samples without a command: failsafe.
    assert p["command_rx"]["jumped"] == 3 * len(events)
    assert p["failsafe"]["entries"] == len(events)


def test_delay_bursts_hold_both_streams_and_trip_the_failsafe(tmp_path_factory):
    s = _run(tmp_path_factory, duration_s=0.15, faults=("delay:4:100",), timeout_s=0.2)
    p, e = s.summary["plant"], s.ecu_report
    assert p["faults"]["counts"]["delay"] == 8 == e["faults"]["counts"]["delay"]
    # Sensor frames 0..3 are held until frame 4 goes; the ECU's answers to 0..3 are held in turn
    # until its answer to 4: four samples without a command, failsafe at the third.
    assert p["misses"] == 8 and p["failsafe"]["entered_at_cycle"] == [2, 102]
    fs = s.hil["hil_failsafe"]
    assert fs[2:8].all() and not fs[8:102].any()  # recovered on the 5th valid command, sample 8
    assert np.all(s.result.u[2:8] == 0.0)
    assert p["command_rx"]["ok"] == 150  # held, not lost: every command arrives, in order


def test_killed_ecu_thread_means_failsafe_within_three_cycles(tmp_path_factory):
    s = _run(tmp_path_factory, duration_s=0.3, faults=("kill-ecu:0.1",), timeout_s=0.1)
    p = s.summary["plant"]
    assert p["killed_at_sample"] == 100 and p["failsafe"]["entered_at_cycle"] == [102]
    u = s.result.u
    assert np.all(u[100:102] == u[99]) and np.any(u[99] != 0)  # held for two samples ...
    assert np.all(u[102:] == 0.0)  # ... then 0 V
    dec = read_log(s.plant_log["asc"])
    assert np.array_equal(dec.sensor_sample, np.arange(300))  # the plant's log runs to the end
    assert dec.sessions[-1]["command"] == 2  # and closes with the STOP frame


def _fifo_priority():
    """20 where this process may use SCHED_FIFO (root or CAP_SYS_NICE), else None."""
    import os

    try:
        old = (os.sched_getscheduler(0), os.sched_getparam(0))
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(20))
        os.sched_setscheduler(0, old[0], old[1])
        return 20
    except (AttributeError, PermissionError, OSError):
        return None


def test_realtime_session_is_paced_by_the_plant_clock(tmp_path_factory):
    # 1 s under SCHED_FIFO where the test may use it: on a loaded 2-core VM (load 4-9, 8-11 %
    # hypervisor steal) every one of 300, then of 1000, normally scheduled real-time samples was
    # late or in failsafe, leaving no applied command to check below (the failsafe clears after
    # 5 valid commands in a row). The properties checked are the same under either scheduling.
    s = _run(tmp_path_factory, duration_s=1.0, mode="realtime", rt_priority=_fifo_priority())
    h, p = s.hil, s.summary["plant"]
    assert np.all(h["hil_lateness_s"] >= 0.0)  # no sample leaves before its tick
    assert p["wall_s"] >= 0.999
    valid = h["hil_cmd_valid"]
    assert np.all(h["hil_lateness_s"][valid] + h["hil_rtt_s"][valid] <= 0.8e-3)  # by tick + deadline
    assert p["misses"] == int((~valid).sum())
    dec = read_log(s.plant_log["blf"])
    frames = {(k, a): v for k, a, v in zip(dec.command_sample.tolist(), dec.command_alive.tolist(), dec.volts)}
    applied = np.flatnonzero(valid & ~h["hil_failsafe"])
    assert applied.size > 0
    for k in applied:  # the command frame that answered k, as cantools decodes it from the log
        assert h["hil_cmd_sample"][k] == k
        assert np.array_equal(s.result.u[k], frames[(k, int(h["hil_cmd_alive"][k]))])
    rtt = h["hil_rtt_s"][np.isfinite(h["hil_rtt_s"])]
    assert p["rtt_us"]["p50"] == pytest.approx(np.percentile(rtt, 50) * 1e6)


# ------------------------------------------------- the force family: two sensor frames per sample

FORCE_ROAD = "iso8608:D"  # rough: the inner loop works (valve swings of volts, PL of MPa)


def _force_session(tmp_path_factory, controller, duration_s, road=FORCE_ROAD, speed_mps=25.0, **kw):
    out = tmp_path_factory.mktemp(controller)
    return run_session(SessionConfig(controller=controller, bus=f"virtual:test-{controller}", road=road,
                                     speed_mps=speed_mps, duration_s=duration_s, out_dir=out, **kw))


def _force_offline(session, road=FORCE_ROAD, speed_mps=25.0):
    """The fused offline loop with the CAN quantisation, with the gains the session's ECU ran."""
    from closedloop.registry import resolve_gains

    c = session.config
    exc = make_excitation(road, None, duration_s=c.duration_s, speed_mps=speed_mps, seed=c.seed, vehicle=VEHICLE)
    gains = resolve_gains(c.controller, session.out_dir / "gains.json")
    return run_closed_loop(VEHICLE, exc, c.controller, gains=gains, can_quantization=True)


def _cantools_quantised(x):
    """PL and xv of the recorded states as cantools encodes and decodes them (not our codec)."""
    import cantools

    from afsmc_common import CORNERS, DBC_PATH
    from plant.model import X_PL, X_XV

    msg = cantools.database.load_file(str(DBC_PATH)).get_message_by_name("AFSMC_ActSensor")
    out = np.empty((x.shape[0], 4, 2))
    for j, c in enumerate(CORNERS):
        for col, (name, i0) in enumerate((("PL", X_PL), ("XV", X_XV))):
            conv = msg.get_signal_by_name(f"{name}_{c}").conversion
            out[:, j, col] = [conv.raw_to_scaled(conv.numeric_scaled_to_raw(v)) for v in x[:, i0 + j]]
    return out


def _assert_force_lockstep(s, n):
    off = _force_offline(s)
    _assert_same_run(s.result, off)
    assert s.result.u.shape[0] == n and s.hil["hil_cmd_valid"].all()
    assert s.summary["plant"]["misses"] == 0 and s.ecu_report["stale_cycles"] == 0
    assert s.ecu_report["valid_cycles"] == n and s.ecu_report["act_sensor_rx"]["ok"] == n
    # what the actuator frames carried: the state's PL and xv through cantools' conversion
    act = s.hil["hil_act_sensors"]
    assert np.array_equal(act, _cantools_quantised(s.result.x))
    # the inner loop is exercised: the load pressure swings by MPa and the valve by volts
    assert np.ptp(act[:, :, 0]) > 1e6 and np.abs(s.result.u).max() > 1.0
    return off


@pytest.fixture(scope="module")
def force_session(tmp_path_factory):
    return _force_session(tmp_path_factory, "afsmc-force", 1.0)


def test_lockstep_afsmc_force_over_both_frames_is_bit_identical_to_the_offline_loop(force_session):
    """1000 samples of the AFSMC law through the inner force loop, its ECU reading the sensor and the
    actuator-sensor frame of every sample: trajectory, outputs, commands and sensors equal the
    offline loop with the CAN quantisation bit for bit. (Mutation: ActSensorFrame's PL_FL scale
    changed in the codec only -> the ECU decodes another PL -> this fails at the first sample.)"""
    s = force_session
    _assert_force_lockstep(s, 1000)
    assert s.ecu_report["kind"] == "afsmc_force" and s.summary["plant"]["faults_act"]["frames"] == 0


def test_without_the_actuator_frame_quantisation_the_offline_loop_differs(force_session, monkeypatch):
    """The identity above rests on step.py quantising PL and xv as the actuator frame does: the
    offline loop fed them exact (a scale of 2^-1000 and no limits round-trips every value it meets
    exactly) leaves the HIL run."""
    from closedloop import step

    def table(like, value):  # read-only as the real tables: the same compiled loop runs
        a = np.full_like(like, value)
        a.setflags(write=False)
        return a

    q = step.can_quant(True)
    exact = q._replace(a_scale=table(q.a_scale, 2.0 ** -1000), a_min=table(q.a_min, -np.inf),
                       a_max=table(q.a_max, np.inf))
    monkeypatch.setattr(step, "can_quant", lambda enabled: exact if enabled else q._replace(enabled=False))
    off = _force_offline(force_session)
    assert not np.array_equal(off.u, force_session.result.u)
    assert np.array_equal(off.u[0], force_session.result.u[0])  # sample 0: at rest, PL = xv = 0 either way


def test_decoded_force_log_carries_the_actuator_frames(force_session):
    dec = read_log(force_session.plant_log["blf"])
    npz = np.load(force_session.out_dir / "plant.npz")
    n = npz["u"].shape[0]
    assert np.array_equal(dec.act_sample, np.arange(n)) and np.array_equal(dec.sensor_sample, np.arange(n))
    assert np.array_equal(dec.act_sensors, npz["hil_act_sensors"])
    assert dec.frames["AFSMC_ActSensor"]["tx"] == n and dec.e2e["AFSMC_ActSensor"]["ok"] == n
    assert {s["kind"] for s in dec.sessions} == {4}  # afsmc_force in the Session frames
    assert dec.summary()["act_sensor_samples"] == [0, n - 1]


# ----------------------------------------- the shipping firmware: the fixed-point inner force loop


@pytest.fixture(scope="module")
def fixed_force_session(tmp_path_factory):
    why = fixed_model_error("afsmc-force-fixed")
    if why:
        pytest.skip(why)
    return _force_session(tmp_path_factory, "afsmc-force-fixed", 1.0)


def test_lockstep_fixed_force_firmware_is_bit_identical_to_the_offline_loop(fixed_force_session, force_session):
    """1000 samples of afsmc-force-fixed (the integer AFSMC + inner force loop) on the rough road, its
    ECU reading both frames of every sample: trajectory, outputs, commands and sensors equal the
    offline loop with the CAN quantisation bit for bit; it is the fixed model that ran (its commands
    are not the float afsmc-force's on the same road), flag-free."""
    s = fixed_force_session
    off = _assert_force_lockstep(s, 1000)
    assert s.ecu_report["kind"] == "afsmc_force" and s.ecu_report["controller"] == "afsmc-force-fixed"
    assert {d["kind"] for d in read_log(s.plant_log["blf"]).sessions} == {4}
    assert not np.array_equal(s.result.u, force_session.result.u)
    du = np.abs(s.result.u - force_session.result.u).max()
    assert 0 < du < 0.5, du  # the fixed firmware stays near the float design (docs/fixed_point.md 8.4)
    assert off.controller == "afsmc-force-fixed"


def test_lockstep_fixed_eq_firmware_is_bit_identical_to_the_offline_loop(tmp_path_factory, fixed_force_session):
    """1000 samples of afsmc-eq-fixed (the integer AFSMC + stage E, the equivalent control, + the
    inner force loop) over both frames: bit for bit with the offline loop with the CAN quantisation,
    its Session kind afsmc_eq; stage E ran (the commands are not afsmc-force-fixed's on this road)."""
    why = fixed_model_error("afsmc-eq-fixed")
    if why:
        pytest.skip(why)
    s = _force_session(tmp_path_factory, "afsmc-eq-fixed", 1.0)
    off = _assert_force_lockstep(s, 1000)
    assert s.ecu_report["kind"] == "afsmc_eq" and s.ecu_report["controller"] == "afsmc-eq-fixed"
    assert off.controller == "afsmc-eq-fixed" and not np.array_equal(s.result.u, fixed_force_session.result.u)


def test_fixed_force_input_boundary_is_the_actuator_frame(fixed_force_session, monkeypatch):
    """The fixed loop's PL and xv LSBs are the DBC's (force_tables, from the DBC): so its own input
    boundary (round to the LSB) reproduces the frame's quantisation, and the offline loop fed PL and
    xv exact (no actuator-frame quantisation) still equals the HIL run bit for bit. (For afsmc-force,
    float, the same change makes the runs differ: test above.) Mutation: force_tables.PL_LSB_PA
    changed in that one place (2.5 Pa -> 2.5 (1 + 2^-20)): this fails, and test_dbc_contract does."""
    from closedloop import step

    def table(like, value):
        a = np.full_like(like, value)
        a.setflags(write=False)
        return a

    q = step.can_quant(True)
    exact = q._replace(a_scale=table(q.a_scale, 2.0 ** -1000), a_min=table(q.a_min, -np.inf),
                       a_max=table(q.a_max, np.inf))
    monkeypatch.setattr(step, "can_quant", lambda enabled: exact if enabled else q._replace(enabled=False))
    off = _force_offline(fixed_force_session)
    _assert_same_run(fixed_force_session.result, off)
    # and the recorded PL really was off the frame's grid offline (the exact state), on it over CAN
    act = fixed_force_session.hil["hil_act_sensors"]
    from plant.model import X_PL

    assert not np.array_equal(act[:, :, 0], fixed_force_session.result.x[:, X_PL:X_PL + 4])


def test_paper_sessions_send_no_actuator_frame(afsmc_session):
    dec = read_log(afsmc_session.plant_log["blf"])
    assert dec.frames["AFSMC_ActSensor"] == {"tx": 0, "rx": 0} and dec.act_sensors.shape == (0, 4, 2)
    assert "hil_act_sensors" not in afsmc_session.hil


def test_force_session_with_every_frame_corrupted_enters_failsafe_on_both_sides(tmp_path_factory):
    s = _force_session(tmp_path_factory, "afsmc-force", 0.1, faults=("corrupt:1.0",), timeout_s=0.05)
    p, e = s.summary["plant"], s.ecu_report
    assert p["faults"]["counts"]["corrupt"] == 100 == e["sensor_rx"]["bad_crc"]
    assert p["faults_act"]["counts"]["corrupt"] == 100 == e["act_sensor_rx"]["bad_crc"]
    # one stale cycle per sample (the bad sensor frame's), not two: its bad partner adds none
    assert e["stale_cycles"] == 100 and e["incomplete_cycles"] == 0
    assert p["failsafe"]["entered_at_cycle"] == [2] and e["failsafe"]["entered_at_cycle"] == [2]


def _frames():
    from canframes import ActSensorFrame, CommandFrame, SensorFrame, SessionFrame

    return SessionFrame(), SensorFrame(), ActSensorFrame(), CommandFrame()


def _scripted_force_ecu(tmp_path, chan: str):
    """An afsmc-force ECU node serving one session on its own thread, and the host's side of the
    virtual bus: (host bus, node, thread, recv(frame_id) -> the next frame of that id)."""
    import threading

    import can

    from hil.bus import Link
    from hil.nodes import COMMAND_ID, DIAG_ID
    from hil.nodes.ecu_node import EcuNode

    ecu_link = Link(can.Bus(interface="virtual", channel=chan, fd=True), None, own_ids=(COMMAND_ID, DIAG_ID))
    host = can.Bus(interface="virtual", channel=chan, fd=True)
    node = EcuNode(ecu_link, "afsmc-force", report_dir=tmp_path)
    th = threading.Thread(target=node.serve, args=(1,), daemon=True)
    th.start()

    def recv(fid, timeout=30.0):
        while True:
            m = host.recv(timeout)
            assert m is not None, f"no frame {fid:#x}"
            if m.arbitration_id == fid:
                return m

    return host, node, th, recv


def test_force_ecu_needs_both_frames_of_a_sample(tmp_path):
    """An ECU running afsmc-force against a scripted plant: a corrupt or missing actuator frame
    makes its sample's cycle stale as a bad sensor frame does (and, with max delta counter 1, the
    next actuator frame's counter gap makes one more), three in a row enter failsafe, five valid
    samples leave it; valid samples are answered with the controller's command for the (4, 7) row
    of both frames."""
    from canframes import CommandFrame, DiagFrame, quantize_act_sensors, quantize_sensors
    from closedloop.registry import make_controller
    from hil.nodes import COMMAND_ID

    host, node, th, recv = _scripted_force_ecu(tmp_path, "test-force-ecu")
    sess, sens, act, cmd = _frames()

    n = 24
    host.send(sess.message(sess.encode(0, "reset", kind="afsmc_force")))
    recv(DiagFrame().frame_id)
    host.send(sess.message(sess.encode(1, "start", kind="afsmc_force", n_samples=n)))
    rng = np.random.default_rng(1)
    rows = []
    bad_act, no_act = {3}, {6, 10, 11, 12}
    got = {}
    for k in range(n):
        s = rng.normal(0.0, [0.01, 0.1, 0.01, 0.3, 300.0], size=(4, 5))
        a = np.column_stack([rng.normal(0.0, 1e6, 4), rng.normal(0.0, 1e-3, 4)])
        rows.append(np.hstack([quantize_sensors(s), quantize_act_sensors(a)]))
        host.send(sens.message(sens.encode(k, s, k)))
        if k in bad_act:
            data = bytearray(act.encode(k, a, k))
            data[9] ^= 0x10
            host.send(act.message(bytes(data)))
        elif k not in no_act:
            host.send(act.message(act.encode(k, a, k)))
        # lockstep: a sample whose actuator frame is missing is answered only once the next
        # sensor frame shows it will not come
        while len(got) < k + (0 if k in no_act else 1):
            sample, volts, bits = cmd.decode(recv(COMMAND_ID).data)
            got[sample] = (volts, bits)
    host.send(sess.message(sess.encode(2, "stop")))
    th.join(30)
    host.shutdown()
    # E2E on the actuator stream: 3 BAD_CRC, 4 JUMPED (gap 2), 6 missing, 7 JUMPED, 10-12
    # missing, 13 JUMPED: stale 3, 4, 6, 7, 10, 11, 12, 13; failsafe at 12 (third in a row),
    # left at 18 (the fifth valid sample 14..18).
    stale = {3, 4, 6, 7, 10, 11, 12, 13}
    failsafe = set(range(12, 18))
    assert sorted(got) == list(range(n))
    for k, (volts, bits) in got.items():
        assert bits.sensor_stale == (k in stale), k
        assert bits.failsafe == (k in failsafe), k
        assert bits.ok == (k not in stale and k not in failsafe), k
    rep = node.reports[-1]
    assert rep["incomplete_cycles"] == 8 == rep["stale_cycles"]
    assert rep["act_sensor_rx"]["bad_crc"] == 1 and rep["act_sensor_rx"]["jumped"] == 3
    assert rep["failsafe"]["entered_at_cycle"] == [12]
    # the commands of valid samples are the controller's on the (4, 7) rows, stale ones repeat
    ref_ctrl = make_controller("afsmc-force")
    for k in (0, 1, 2):
        assert np.array_equal(got[k][0], CommandFrame().decode(CommandFrame().encode(k, ref_ctrl.step(rows[k]), 0))[1])
    assert np.array_equal(got[3][0], got[2][0]) and np.array_equal(got[4][0], got[2][0])


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["skyhook", "lqr", "smc-force", "afsmc-eq"])
def test_lockstep_force_family_over_both_frames_is_bit_identical(tmp_path_factory, controller):
    """Every force-family controller over the bus, 2000 samples on the rough road."""
    s = _force_session(tmp_path_factory, controller, 2.0)
    _assert_force_lockstep(s, 2000)
    assert s.ecu_report["kind"] == controller.replace("-", "_")


@pytest.mark.slow
def test_force_realtime_session_and_dropped_actuator_frames(tmp_path_factory):
    """Real-time pacing with two sensor frames a sample; and dropped frames on both plant streams in
    lockstep: each run of dropped sensor or actuator frames costs its samples plus one (the counter
    gap), as the sensor frames alone did."""
    s = _force_session(tmp_path_factory, "afsmc-force", 0.3, mode="realtime")
    assert s.summary["samples"] == 300 and s.ecu_report["valid_cycles"] > 0
    d = _force_session(tmp_path_factory, "afsmc-force", 0.4, faults=("drop:0.01@plant",), timeout_s=0.1, seed=3)
    p, e = d.summary["plant"], d.ecu_report
    lost = {n for kind, n in p["faults"]["events"] + p["faults_act"]["events"] if kind == "drop"}
    assert p["faults"]["counts"]["drop"] > 0 and p["faults_act"]["counts"]["drop"] > 0
    assert not d.hil["hil_cmd_valid"][sorted(lost)].any()
    assert e["sensor_rx"]["jumped"] + e["act_sensor_rx"]["jumped"] > 0


def test_force_ecu_pairs_each_sample_with_its_own_actuator_frame(tmp_path):
    """An actuator frame arriving ahead of its sensor frame waits; another sample completed in the
    meantime (its sensor frame, then its actuator frame) must not overwrite the waiting values:
    sample 1's act frame, then sample 0's sensor and act frames, then sample 1's sensor frame.
    The counters are valid for E2E in that order (the scripted plant sets them), so only the
    pairing decides which PL / xv each sample's controller step reads."""
    from canframes import CommandFrame, DiagFrame, quantize_act_sensors, quantize_sensors
    from closedloop.registry import make_controller
    from hil.nodes import COMMAND_ID

    host, node, th, recv = _scripted_force_ecu(tmp_path, "test-force-ecu-pairing")
    sess, sens, act, cmd = _frames()

    host.send(sess.message(sess.encode(0, "reset", kind="afsmc_force")))
    recv(DiagFrame().frame_id)
    host.send(sess.message(sess.encode(1, "start", kind="afsmc_force", n_samples=2)))
    rng = np.random.default_rng(7)
    s = [rng.normal(0.0, [0.01, 0.1, 0.01, 0.3, 300.0], size=(4, 5)) for _ in range(2)]
    a = [np.column_stack([rng.normal(0.0, 1e6, 4), rng.normal(0.0, 1e-3, 4)]) for _ in range(2)]
    host.send(act.message(act.encode(1, a[1], 0)))   # sample 1's actuator frame first: it waits
    host.send(sens.message(sens.encode(0, s[0], 0)))  # sample 0 ...
    host.send(act.message(act.encode(0, a[0], 1)))    # ... completed by its own actuator frame
    got = {}
    sample, volts, _ = cmd.decode(recv(COMMAND_ID).data)
    got[sample] = volts
    host.send(sens.message(sens.encode(1, s[1], 1)))  # sample 1 meets its waiting actuator frame
    sample, volts, _ = cmd.decode(recv(COMMAND_ID).data)
    got[sample] = volts
    host.send(sess.message(sess.encode(2, "stop")))
    th.join(30)
    host.shutdown()
    assert sorted(got) == [0, 1]
    ref_ctrl = make_controller("afsmc-force")
    for k in (0, 1):
        row = np.hstack([quantize_sensors(s[k]), quantize_act_sensors(a[k])])
        want = CommandFrame().decode(CommandFrame().encode(k, ref_ctrl.step(row), 0))[1]
        assert np.array_equal(got[k], want), k
    assert node.reports[-1]["stale_cycles"] == 0
