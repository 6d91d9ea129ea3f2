"""The offline closed loop: fused kernel vs stepwise loop vs open-loop plant, and the batch evaluator."""

import numpy as np
import pytest

from firmware_model.gains import default_gains, paper_table_iv
from firmware_model.reference import ReferenceController
from closedloop.evaluate import EV_COST1, EV_DIVERGED, EV_TABLEV, ExcitationBatch, evaluate_batch, stack_excitations
from closedloop.loop import run_closed_loop
from closedloop.registry import make_controller
from closedloop.stepper import run_stepwise
from plant import metrics
from plant.params import ConfigError, VehicleParams
from plant.sim import make_excitation, simulate

VEHICLE = VehicleParams()


@pytest.fixture(scope="module")
def exc():
    return make_excitation("iso8608:C", "braking", duration_s=2.0, speed_mps=20.0, seed=3, vehicle=VEHICLE)


@pytest.mark.parametrize("controller", ["passive", "smc", "afsmc"])
def test_fused_and_stepwise_loops_are_bit_identical(exc, controller):
    fused = run_closed_loop(VEHICLE, exc, controller)
    stepwise = run_stepwise(VEHICLE, exc, make_controller(controller), name=controller)
    assert np.array_equal(fused.x, stepwise.x)
    assert np.array_equal(fused.u, stepwise.u)
    assert np.array_equal(fused.y, stepwise.y)
    assert np.array_equal(fused.diag, stepwise.diag)


@pytest.mark.parametrize("controller", ["afsmc-force", "afsmc-force-fixed"])
@pytest.mark.parametrize("quant", [False, True], ids=["exact", "can"])
def test_force_family_stepwise_equals_fused(controller, quant):
    """The force family in the Python loop: the controller object fed (4, 7) sensors (corner
    sensors, then PL and xv, each through its frame's codec with quant) equals the one sample step."""
    short = make_excitation("iso8608:D", duration_s=0.4, speed_mps=25.0, seed=5, vehicle=VEHICLE)
    fused = run_closed_loop(VEHICLE, short, controller, can_quantization=quant)
    stepwise = run_stepwise(VEHICLE, short, make_controller(controller), name=controller, can_quantization=quant)
    assert np.abs(fused.u).max() > 0.1  # the inner loop really works the valve
    assert np.array_equal(fused.x, stepwise.x)
    assert np.array_equal(fused.u, stepwise.u)
    assert np.array_equal(fused.sensors, stepwise.sensors)
    assert np.array_equal(fused.diag, stepwise.diag)


def test_passive_loop_equals_open_loop_plant(exc):
    # An independent path: the open-loop simulator with no actuator.
    loop = run_closed_loop(VEHICLE, exc, "passive")
    plain = simulate(VEHICLE, exc)
    assert np.array_equal(loop.x, plain.x)
    assert np.all(loop.u == 0.0)


def test_controller_sees_what_the_sensors_carry(exc):
    # The recorded sensor vector is the corner kinematics of the recorded state.
    res = run_closed_loop(VEHICLE, exc, "afsmc")
    T = VEHICLE.corner_transform()
    z = res.x[:, 0:3] @ T.T
    zd = res.x[:, 7:10] @ T.T
    np.testing.assert_allclose(res.sensors[:, :, 0], z, rtol=0, atol=1e-15)
    np.testing.assert_allclose(res.sensors[:, :, 1], zd, rtol=0, atol=1e-14)
    np.testing.assert_array_equal(res.sensors[:, :, 2], res.x[:, 3:7])
    np.testing.assert_array_equal(res.sensors[:, :, 4], res.F)


def test_controller_output_is_its_own_step_on_recorded_sensors(exc):
    # Replaying the recorded sensors through a fresh controller reproduces the commands.
    res = run_closed_loop(VEHICLE, exc, "afsmc")
    ctrl = ReferenceController(default_gains("afsmc"), kind="afsmc")
    u = np.array([ctrl.step(s) for s in res.sensors])
    np.testing.assert_array_equal(u, res.u)


@pytest.mark.parametrize("controller", ["smc", "afsmc"])
def test_can_quantised_loops_agree_and_match_the_frame_codec(exc, controller):
    # The fused kernel's quantisation is canframes' (checked there against cantools); here the
    # fused and stepwise paths must agree bit for bit, and the recorded sensors must be exactly
    # what the sensor frame would carry.
    from canframes.codec import quantize_command, quantize_sensors

    fused = run_closed_loop(VEHICLE, exc, controller, can_quantization=True)
    stepwise = run_stepwise(VEHICLE, exc, make_controller(controller), name=controller, can_quantization=True)
    assert np.array_equal(fused.x, stepwise.x)
    assert np.array_equal(fused.u, stepwise.u)
    k = fused.x.shape[0] // 2
    assert np.array_equal(fused.sensors[k], quantize_sensors(fused.sensors[k]))
    assert np.array_equal(fused.u[k], quantize_command(fused.u[k]))
    plain = run_closed_loop(VEHICLE, exc, controller)
    assert not np.array_equal(plain.u, fused.u)  # quantisation is really applied


def test_batch_evaluator_matches_ride_metrics(exc):
    gains = [paper_table_iv(), default_gains("afsmc")]
    batch = evaluate_batch(VEHICLE, [exc, exc], "afsmc", gains)
    for i, g in enumerate(gains):
        res = run_closed_loop(VEHICLE, exc, "afsmc", gains=g)
        m = metrics.ride_metrics(res, VEHICLE)
        for r in range(2):
            assert batch.table[i, r, EV_COST1] == pytest.approx(m["cost1"], rel=1e-12)
            assert batch.table[i, r, EV_TABLEV] == pytest.approx(m["cost_tableV"], rel=1e-12)
            assert batch.table[i, r, EV_DIVERGED] == 0.0
        assert batch.travel_max_m[i, 0] == pytest.approx(m["susp_travel_max"], rel=1e-12)
    quant = evaluate_batch(VEHICLE, [exc], "afsmc", gains[:1], can_quantization=True)
    res_q = run_closed_loop(VEHICLE, exc, "afsmc", gains=gains[0], can_quantization=True)
    assert quant.table[0, 0, EV_COST1] == pytest.approx(metrics.ride_metrics(res_q, VEHICLE)["cost1"], rel=1e-12)


def test_a_stacked_batch_runs_as_its_list(exc):
    other = make_excitation("iso8608:B", None, duration_s=2.0, speed_mps=15.0, seed=8, vehicle=VEHICLE)
    batch = stack_excitations([exc, other])
    assert isinstance(batch, ExcitationBatch) and len(batch) == 2 and stack_excitations(batch) is batch
    for i, e in enumerate((exc, other)):
        assert np.array_equal(batch[i].road_m, e.road_m) and np.array_equal(batch[i].torque_nm, e.torque_nm)
        assert batch[i].n_sub_steps == e.n_sub_steps
    gains = [default_gains("afsmc")]
    from_list = evaluate_batch(VEHICLE, [exc, other], "afsmc", gains).table
    assert np.array_equal(evaluate_batch(VEHICLE, batch, "afsmc", gains).table, from_list)
    res = run_closed_loop(VEHICLE, other, "afsmc", gains=gains[0])  # the recorded loop, run on its own
    assert from_list[0, 1, EV_COST1] == pytest.approx(metrics.ride_metrics(res, VEHICLE)["cost1"], rel=1e-12)
    # A run is a view of the batch: a road edited through it is the road the batch runs.
    runs = batch.runs()
    assert np.shares_memory(runs[1].road_m, batch.road_m)
    runs[1].road_m[1000:, 0] = np.nan
    assert list(evaluate_batch(VEHICLE, batch, "afsmc", gains).table[0, :, EV_DIVERGED]) == [0.0, 1.0]


def test_stacking_rejects_mixed_or_empty_excitations(exc):
    short = make_excitation("iso8608:C", None, duration_s=1.0, speed_mps=20.0, seed=3, vehicle=VEHICLE)
    with pytest.raises(ConfigError, match="same length"):
        stack_excitations([exc, short])
    with pytest.raises(ConfigError, match="at least one"):
        stack_excitations([])
    with pytest.raises(ConfigError, match="Excitation"):
        stack_excitations([exc, exc.road_m])


def test_batch_evaluator_rejects_bad_input(exc):
    with pytest.raises(ConfigError, match="shape"):
        evaluate_batch(VEHICLE, [exc], "afsmc", np.zeros((2, 3, 8)))
    with pytest.raises(ConfigError, match="afsmc-fixed|runs"):
        evaluate_batch(VEHICLE, [exc], "afsmc-fixed", [paper_table_iv()])
    with pytest.raises(ConfigError, match="is for 'afsmc'"):
        evaluate_batch(VEHICLE, [exc], "smc", [paper_table_iv()])


def test_unknown_controller_is_a_config_error():
    with pytest.raises(ConfigError, match="not one of"):
        make_controller("h-infinity")


# The Controller class of each registry controller: the class, not `family`, chooses the kernel a
# loop compiles (closedloop.step), so a wrong class runs another family's step or the slow one.
EXPECTED_CLASS = {"passive": "ControllerFloat", "smc": "ControllerFloat", "afsmc": "ControllerFloat",
                  "afsmc-fixed": "ControllerFixedGen", "afsmc-force": "ControllerForce",
                  "afsmc-force-fixed": "ControllerForceFixedGen", "afsmc-eq": "ControllerForce",
                  "afsmc-eq-fixed": "ControllerForceFixedGen", "smc-force": "ControllerForce",
                  "skyhook": "ControllerForce", "lqr": "ControllerForce"}


@pytest.mark.parametrize("name", sorted(EXPECTED_CLASS))
def test_each_controller_compiles_as_its_own_family(name):
    """The shipped fixed-point models run the step generated for their tables; the unused families'
    fields are None (each class's loop compiles only its own kernel; their arrays are not passed).
    (Mutation: fixed_controller ignoring `generated` -> the fixed cases fail.)"""
    from closedloop import registry, step
    from closedloop.loop import controller_struct

    assert set(EXPECTED_CLASS) == set(registry.CONTROLLERS)  # a new controller gets a row here
    spec = registry.get(name)
    c = controller_struct(registry.make_controller(name), spec)
    assert type(c).__name__ == EXPECTED_CLASS[name] and step.kernels_of_class(type(c)) is not None
    used = {"ControllerFloat": "flt", "ControllerForce": "frc"}.get(type(c).__name__, "fix")
    assert all((getattr(c, f) is None) == (f != used) for f in ("flt", "fix", "frc")), c._fields
    assert c.family == spec.family


def test_a_generic_fixed_controller_gets_the_generic_class():
    from closedloop import registry, step
    from closedloop.loop import controller_struct
    from firmware_model.fixed.controller import FixedController
    from firmware_model.fixed.force_loop import FixedForceController

    assert type(controller_struct(FixedController(use_generated=False), registry.get("afsmc-fixed"))) \
        is step.ControllerFixed
    assert type(controller_struct(FixedForceController(use_generated=False), registry.get("afsmc-eq-fixed"))) \
        is step.ControllerForceFixed
