"""The failsafe rides like the passive car (issue 14): on a fault the plant opens the bypass valve
across the actuator's chambers (plant.model.ACT_BYPASS), so the passive spring and damper carry
the car. Compared with the passive plant (an independent run with no actuator at all) on comfort
and travel; the old failsafe (valves 0 V, chambers shut) is shown to fail the same check."""

from __future__ import annotations

import numpy as np
import pytest

from closedloop.loop import run_closed_loop
from closedloop.stepper import PlantStepper
from hil.nodes import FAILSAFE_ACTION, FailsafeAction, failsafe_command
from hil.session import SessionConfig, run_session
from plant.metrics import ride_metrics
from plant.params import VehicleParams
from plant.sim import make_excitation

V = VehicleParams()
KEYS = ("heave_acc_wk_rms", "heave_acc_rms", "pitch_acc_rms", "roll_acc_rms", "susp_travel_max", "susp_travel_rms")


def _ratios(res, passive):
    m, p = ride_metrics(res, V), ride_metrics(passive, V)
    return {k: m[k] / p[k] for k in KEYS}


def _stepper_run(ex, bypass):
    st = PlantStepper(V, ex, actuated=True)
    u = np.zeros(4)
    while not st.done:
        st.step(u, bypass=bypass)
    return st.result("failsafe")


@pytest.mark.parametrize("road, speed, torque", [("iso8608:C", 20.0, None), ("iso8608:D", 12.0, "braking")])
def test_bypass_failsafe_is_within_ten_percent_of_passive(road, speed, torque):
    ex = make_excitation(road, torque, duration_s=4.0, speed_mps=speed, seed=5, vehicle=V)
    passive = run_closed_loop(V, ex, "passive")
    r = _ratios(_stepper_run(ex, bypass=True), passive)
    assert all(abs(v - 1.0) <= 0.10 for v in r.values()), r


def test_zero_volts_failsafe_is_not_the_passive_car():
    # the failsafe before the bypass existed: valve centred, chambers shut, the strut stiff
    ex = make_excitation("iso8608:C", None, duration_s=4.0, speed_mps=20.0, seed=5, vehicle=V)
    passive = run_closed_loop(V, ex, "passive")
    r = _ratios(_stepper_run(ex, bypass=False), passive)
    assert r["heave_acc_wk_rms"] > 1.5, r


def test_failsafe_command_opens_the_bypass():
    u = np.full(4, 3.0)
    assert FAILSAFE_ACTION is FailsafeAction.BYPASS
    assert failsafe_command(u) is True and np.all(u == 0.0)
    assert failsafe_command(u, FailsafeAction.ZERO_VOLTS) is False


def test_a_hil_session_in_failsafe_rides_like_passive(tmp_path):
    """Every frame corrupted: both nodes go to failsafe at cycle 2 and stay there; the plant
    opens the bypass, so the run is within 10 % of the passive session on the same road."""
    kw = dict(bus="virtual:test-failsafe", road="iso8608:C", speed_mps=20.0, duration_s=1.5, seed=2)
    s = run_session(SessionConfig(controller="afsmc", out_dir=tmp_path / "fs", faults=("corrupt:1.0",),
                                  timeout_s=0.02, **kw))
    assert s.hil["hil_failsafe"][2:].all()
    p = run_session(SessionConfig(controller="passive", out_dir=tmp_path / "passive", **kw))
    r = _ratios(s.result, p.result)
    assert all(abs(v - 1.0) <= 0.10 for v in r.values()), r
