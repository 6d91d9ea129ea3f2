"""Fault specs and the injector, on a fake send path checked by an independent E2E receiver."""

import numpy as np
import pytest

from hil.faults import FaultInjector, kill_time_s, parse_fault, parse_faults
from canframes import CommandFrame, E2EStatus, SensorFrame
from hil.nodes import FailsafeMonitor
from afsmc_common import ConfigError


def _sensor_stream(n):
    tx = SensorFrame()
    rng = np.random.default_rng(1)
    return [tx.message(tx.encode(k, rng.normal(0, 0.01, (4, 5)), k)) for k in range(n)]


def _inject(specs, n=400, seed=7, side="plant"):
    sent = []
    inj = FaultInjector(parse_faults(specs), side, seed, sent.append)
    for k, msg in enumerate(_sensor_stream(n)):
        inj.send(msg, k * 1e-3)
    return inj, sent


def _receive(sent):
    rx = SensorFrame().receiver()
    for m in sent:
        rx.check(m.arbitration_id, m.data)
    return rx


@pytest.mark.parametrize("text, field", [
    ("drop:1.5", "probability"), ("drop", "drop:P"), ("smash:0.1", "kind"), ("drop:0.1@moon", "side"),
    ("delay:5:5", "burst_ms"), ("delay:1:0", "every_ms"), ("counter-jump:0.1:1", "jump"),
    ("kill-ecu:-1", "t_s"), ("corrupt:nan", "finite"), ("reorder:x", "not a number"),
])
def test_bad_fault_specs_name_the_field(text, field):
    with pytest.raises(ConfigError, match=field):
        parse_fault(text)


def test_fault_spec_fields_and_sides():
    f = parse_fault("delay:5:100@ecu")
    assert (f.kind, f.burst_ms, f.every_ms, f.side) == ("delay", 5.0, 100.0, "ecu")
    assert f.applies_to("ecu") and not f.applies_to("plant")
    assert parse_fault("counter-jump:0.2:40").jump == 40
    assert kill_time_s(parse_faults(["drop:0.1", "kill-ecu:2.5"])) == 2.5
    with pytest.raises(ConfigError, match="once"):
        parse_faults(["kill-ecu:1", "kill-ecu:2"])


def test_corrupt_every_frame_is_a_bad_crc_at_the_receiver():
    inj, sent = _inject(["corrupt:1.0"], n=100)
    assert inj.counts["corrupt"] == 100 and len(sent) == 100
    assert _receive(sent).counts[E2EStatus.BAD_CRC] == 100


def test_duplicates_are_repeated_at_the_receiver():
    inj, sent = _inject(["duplicate:0.1"])
    assert 20 < inj.counts["duplicate"] < 60
    assert len(sent) == 400 + inj.counts["duplicate"]
    rx = _receive(sent)
    assert rx.counts[E2EStatus.REPEATED] == inj.counts["duplicate"]
    assert rx.counts[E2EStatus.OK] == 400


def test_drops_are_jumps_once_per_run_of_lost_frames():
    inj, sent = _inject(["drop:0.1"])
    dropped = sorted(n for kind, n in inj.events if kind == "drop")
    runs = sum(1 for i, n in enumerate(dropped) if i == 0 or n != dropped[i - 1] + 1)
    if dropped and dropped[-1] == 399:
        runs -= 1  # a run at the very end has no successor to be judged
    assert len(sent) == 400 - len(dropped)
    assert _receive(sent).counts[E2EStatus.JUMPED] == runs


def test_counter_jumps_keep_a_valid_crc_and_shift_the_stream():
    inj, sent = _inject(["counter-jump:0.05"])
    rx = _receive(sent)
    assert inj.counts["counter-jump"] > 5
    assert rx.counts[E2EStatus.BAD_CRC] == 0
    assert rx.counts[E2EStatus.JUMPED] == inj.counts["counter-jump"]


def test_reorder_sends_a_held_frame_right_after_the_next_one():
    inj, sent = _inject(["reorder:0.05"], seed=3)
    held_ids = {n for kind, n in inj.events if kind == "reorder"}
    assert len(held_ids) > 5
    want, held = [], []
    for n in range(400):
        if n in held_ids:
            held.append(n)
        else:
            want += [n, *held]
            held = []
    assert [SensorFrame().decode(m.data)[0] for m in sent] == want
    assert inj.n_discarded == 0
    inj.close()
    assert inj.n_discarded == len(held)  # frames still held at the end are dropped, and counted


def test_delay_holds_the_burst_and_releases_it_in_order():
    inj, sent = _inject(["delay:5:100"], n=250)
    held = [n for kind, n in inj.events if kind == "delay"]
    assert held == [*range(0, 5), *range(100, 105), *range(200, 205)]
    order = [SensorFrame().decode(m.data)[0] for m in sent]
    assert order == list(range(250))  # released before frame 5, 105, 205: order kept
    assert _receive(sent).counts[E2EStatus.OK] == 250


def test_same_seed_same_faults_other_seed_other_faults():
    a, _ = _inject(["drop:0.1", "duplicate:0.1"], seed=11)
    b, _ = _inject(["drop:0.1", "duplicate:0.1"], seed=11)
    c, _ = _inject(["drop:0.1", "duplicate:0.1"], seed=12)
    assert a.events == b.events and a.events != c.events


def test_faults_spare_the_session_and_diag_frames():
    sent = []
    inj = FaultInjector(parse_faults(["drop:1.0"]), "ecu", 0, sent.append)
    cmd = CommandFrame()
    inj.send(cmd.message(cmd.encode(0, np.zeros(4), 0)), 0.0)
    from canframes import DiagFrame

    d = DiagFrame()
    inj.send(d.message(d.encode(0, 0, kind="afsmc", fd_n=np.zeros(4), s=np.zeros(4), phi_hat=np.zeros(4))), 0.0)
    assert [m.arbitration_id for m in sent] == [d.frame_id]
    assert inj.counts["drop"] == 1


def test_failsafe_monitor_cycle_counts():
    m = FailsafeMonitor(3, 5)
    states = [m.update(v) for v in [True, False, False, False, False, True, True, True, True, True, True]]
    assert states == [False, False, False, True, True, True, True, True, True, False, False]
    assert (m.entries, m.exits, m.entered_at) == (1, 1, [3])
    m.reset()
    assert [m.update(v) for v in [False, False, True, False, False]] == [False] * 5  # a valid one breaks the run
