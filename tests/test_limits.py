"""Travel and contact limits (issue 14): plant.limits' counts from a recorded run, the batch
evaluator's bump-stop / lift-off columns, the CLI's warning line, and the cases that used to run
away (iso8608:H at 100 m/s) now bounded. The plant's physics itself: tests/test_model.py."""

from __future__ import annotations

import json

import numpy as np
import pytest

from afsmc_cli.main import main
from plant import limits
from plant.params import VehicleParams
from plant.sim import SimResult, make_excitation, simulate

V = VehicleParams()


def synthetic(travel, W, W_dot):
    """A SimResult holding the given travel Z - W, wheel positions and rates on a flat road."""
    n = travel.shape[0]
    x = np.zeros((n, 22))
    x[:, 3:7], x[:, 10:14] = W, W_dot
    y = np.zeros((n, 15))
    y[:, 3:7] = travel + W  # Z
    return SimResult(1e-3, x, y, np.zeros((n, 4)), np.zeros((n, 4)), np.zeros((n, 4)))


def test_counts_samples_and_events_per_corner():
    n = 12
    travel, W, Wd = np.zeros((n, 4)), np.zeros((n, 4)), np.zeros((n, 4))
    travel[2:5, 0] = 0.1001  # FL on the rebound stop for 3 samples,
    travel[8, 0] = -0.12  # then on the bump stop: 2 events, 4 samples
    travel[0:2, 2] = -0.1000001  # RR from the first sample on: an event at the start counts
    travel[5, 1] = 0.1  # exactly at the contact travel: not in contact (the kernel's strict test)
    y0 = V.static_tyre_loads_n()[3] / V.tyre_stiffness_n_per_m  # RL's static tyre deflection
    W[6:9, 3] = y0 + 1e-4  # RL above its contact height: in the air for 3 samples
    W[10, 3] = y0 - 1e-4  # just below it, at rest: on the ground
    W[11, 3], Wd[11, 3] = y0 - 1e-5, 2.0  # below it but leaving at 2 m/s: the damping share lifts it
    ev = limits.limit_events(synthetic(travel, W, Wd), V)
    assert ev.stop_samples == (4, 0, 2, 0) and ev.stop_events == (2, 0, 1, 0)
    assert ev.liftoff_samples == (0, 0, 0, 4) and ev.liftoff_events == (0, 0, 0, 2)
    assert ev.stop_any_samples == 6 and ev.liftoff_any_samples == 4 and ev.n_samples == 12 and ev.any
    d = ev.as_dict()
    assert d["bumpstop_samples_FL"] == 4 and d["liftoff_events_RL"] == 2 and d["bumpstop_samples"] == 6
    assert limits.limit_warning(ev) == (
        "warning: bump stop hit on FL (4 samples), RR (2 samples); tyre lift-off on RL (4 samples)")
    assert limits.limit_warning(ev, "passive (HIL)").startswith("warning (passive (HIL)): bump stop hit on FL")
    quiet = limits.limit_events(synthetic(np.zeros((5, 4)), np.zeros((5, 4)), np.zeros((5, 4))), V)
    assert not quiet.any and limits.limit_warning(quiet) is None
    # the applied dynamic load: capped at the static load where the tyre is off the ground
    load = V.static_tyre_loads_n()
    applied = limits.applied_dynamic_tyre_loads_n(W, Wd, np.zeros((n, 4)), np.zeros((n, 4)), V)
    assert np.all(applied[6:9, 3] == load[3]) and applied[10, 3] < load[3]


def test_iso8608_H_at_100_mps_is_bounded_and_counted():
    # Issue 14: the passive car on iso8608:H at 100 m/s ran to 1.05 m of travel and a tyre load
    # ratio of 16.7 (a tyre in tension). Now the stops hold the travel and a lifted tyre carries
    # nothing: the dynamic load it applies is at most its static load on the lift side.
    exc = make_excitation("iso8608:H", None, duration_s=3.0, speed_mps=100.0, seed=0, vehicle=V)
    res = simulate(V, exc)
    ev = limits.limit_events(res, V)
    assert min(ev.stop_samples) > 0 and min(ev.liftoff_samples) > 0  # every corner hits both
    travel = np.abs(res.Z - res.W).max()
    assert 0.10 < travel < TRAVEL_BOUND_M, travel
    applied = limits.applied_dynamic_tyre_loads_n(res.W, res.x[:, 10:14], res.road_m, res.road_rate_mps, V)
    ratio = applied / V.static_tyre_loads_n()
    assert -ratio.min() < TYRE_COMPRESSION_BOUND, -ratio.min()


# Bounds of the H / 100 m/s run, 3 s (docs/model.md, "Bump stops and tyre lift-off"). Measured:
# travel 0.180 m (before: 1.28 m), the tyre's compression peak 39.9 x static (before, with the tyre
# glued to the road, 61.7 x on either side). 0.2 m of travel is 0.1 m into a stop, where it pushes
# 510 kN, 100 x the corner's static load; the tyre has no such limit (linear in compression).
TRAVEL_BOUND_M = 0.2
TYRE_COMPRESSION_BOUND = 60.0


def test_evaluator_counts_what_the_recorded_run_shows():
    from closedloop.evaluate import EV_BUMPSTOP, EV_INDEX, EV_LIFTOFF, EV_TYRE_LOAD_MAX, evaluate_batch
    from closedloop.loop import run_closed_loop
    from firmware_model.gains import default_gains

    excs = [make_excitation("iso8608:H", None, duration_s=1.0, speed_mps=60.0, seed=1, vehicle=V),
            make_excitation("iso8608:C", "braking", duration_s=1.0, speed_mps=20.0, seed=1, vehicle=V)]
    assert EV_INDEX["bumpstop_samples"] == EV_BUMPSTOP and EV_INDEX["liftoff_samples"] == EV_LIFTOFF
    for ctrl, gains in (("passive", np.zeros((1, 4, 8))), ("afsmc", [default_gains("afsmc")])):
        batch = evaluate_batch(V, excs, ctrl, gains)
        for r, exc in enumerate(excs):
            res = run_closed_loop(V, exc, ctrl, gains=None if ctrl == "passive" else gains[0])
            ev = limits.limit_events(res, V)
            assert batch.bumpstop_samples[0, r] == ev.stop_any_samples
            assert batch.liftoff_samples[0, r] == ev.liftoff_any_samples
            applied = limits.applied_dynamic_tyre_loads_n(res.W, res.x[:, 10:14], res.road_m, res.road_rate_mps, V)
            want = np.max(np.abs(applied) / V.static_tyre_loads_n())
            assert batch.table[0, r, EV_TYRE_LOAD_MAX] == pytest.approx(want, rel=1e-12)
        assert batch.bumpstop_samples[0, 0] > 0 and batch.liftoff_samples[0, 0] > 0  # the rough road hits both
        assert batch.bumpstop_samples[0, 1] == 0 and batch.liftoff_samples[0, 1] == 0


def test_simulate_warns_once_when_a_run_hits_the_limits(capsys):
    assert main(["simulate", "--road", "iso8608:H", "--speed", "100", "--duration", "0.5", "--json"]) == 0
    cap = capsys.readouterr()
    json.loads(cap.out)  # stdout stays one JSON object
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("warning: bump stop hit on ") and "tyre lift-off on " in lines[0]
    assert main(["simulate", "--road", "iso8608:C", "--duration", "0.5", "--json"]) == 0
    assert "warning" not in capsys.readouterr().err


def test_hil_session_warns_when_the_run_hits_the_limits(tmp_path, capsys):
    rc = main(["hil", "session", "--controller", "passive", "--road", "iso8608:H", "--speed", "100",
               "--duration", "0.3", "--bus", "virtual:limits", "--out", str(tmp_path / "s"), "--json"])
    assert rc == 0
    cap = capsys.readouterr()
    lines = [ln for ln in cap.err.splitlines() if ln.startswith("warning")]
    assert len(lines) == 1 and "bump stop hit on" in lines[0]


@pytest.mark.slow
def test_demo_warns_per_run_that_hits_the_limits(tmp_path, capsys):
    assert main(["demo", "--road", "iso8608:H", "--speed", "100", "--duration", "0.3", "--out", str(tmp_path)]) == 0
    warnings = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("warning")]
    assert any(ln.startswith("warning (passive (HIL)): bump stop hit on") for ln in warnings)
    runs = [ln.split("):")[0] for ln in warnings]
    assert len(runs) == len(set(runs))  # at most one line per run
