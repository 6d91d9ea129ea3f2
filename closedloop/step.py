"""The one sample step of every closed loop in the project.

Each closed loop (the fused float and fixed loops, the batch evaluator, the stepwise plant the
HIL plant node drives) advances a run one controller sample at a time through `sample_step`:

    controller (float reference, fixed-point firmware, an outer law through the inner force loop
    or onto an ideal force actuator, or a command the caller holds)
    -> command quantisation as the CAN command frame carries it (optional)
    -> record row `row` (state, command, sensors, sample outputs, diagnostics)
    -> plant RK4 sub-steps over the sample with the command held
    -> sensors of the next sample: the corner sensors and the actuator's transducers (PL, xv),
       optional white noise from a table and a one-sample delay, then the CAN quantisation
       (optional): the corner sensors as the sensor frame carries them, PL and xv as the
       actuator-sensor frame does

`sense` reads the sensors of the first sample. The tables and buffers travel as a few named
tuples (numba compiles them as typed structures): `Plant` (state and scratch), `Exo` (road and
torque tables), `CanQuant` (the DBC's scaling), `SensorModel` (noise table, delay), `Controller`
(which controller and its arrays), `Io` (this sample's sensors and command) and `Record` (output
rows).

`Controller` has one subclass per family (and per fixed-point step: generated or generic), and
numba types a named tuple by its class: a loop compiles one specialisation per class it is called
with, holding that family's controller only (`controller_step` picks the family's kernel at
compile time from `KERNELS_OF_CLASS`); the fields of the other families are None. A passive run
or the HIL's stepwise plant (ControllerHeld) compiles no controller at all, a float run no
fixed-point step; the tuner's batch kernel takes ControllerFloatOrForce, whose two families it
selects per run. (Before, one class held every family behind run-time branches: every first run
of any controller compiled all of them, ~150 s of CPU on an empty cache.)

`sense`, `sample_step`, `controller_step` and `plant_step` are inlined (numba `inline="always"`)
into every compiled loop that calls them. Passed to a compiled call, a named tuple costs one
reference-count increment and decrement per array it holds: measured ~0.45 us per call when
the Controller held every family's ~60 arrays. Inlined, numba prunes those pairs. The family's
kernel itself is one call (an overload: numba's typed inlining of overloads loses stores, see
`family_step`), paying that cost for its own arrays only. Called from Python (the HIL's stepwise
plant) the layers compile as ordinary functions.

Sample k records the state at t = k dt (what a sensor sampled at the start of interval k sees);
its command is computed from those sensors and held over [k dt, (k+1) dt).
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit
from numba.extending import overload

from afsmc_common import ConfigError
from canframes.kernels import quantize_into
from firmware_model import force_loop as fl
from firmware_model import reference as ref
from firmware_model.fixed.controller import fixed_sample
from firmware_model.fixed.force_loop import fixed_force_sample
from firmware_model.fixed import step_gen
from plant import model
from plant.model import ACT_FORCE, N_X, STATUS_OK
from plant.sensors import N_ACT_SENSORS, N_SENSORS, S_F, read_actuator_sensors, read_sensors

from .registry import FAMILY_FIXED, FAMILY_FLOAT, FAMILY_FORCE, FAMILY_FORCE_FIXED, FAMILY_HELD

#: Columns of the full sensor row the inner force loop reads: the corner sensors, then PL, xv.
N_FULL = N_SENSORS + N_ACT_SENSORS


Plant = namedtuple("Plant", ["x", "p", "mode", "work", "dx"])  # mode: plant.model.ACT_*
Exo = namedtuple("Exo", ["road", "rate", "torque", "n_sub", "h_sub"])
# s_*: the sensor frame's corner sensors (20,); c_*: the command frame's valves (4,); a_*: the
# actuator-sensor frame's PL and xv (4, N_ACT_SENSORS), one row per corner.
CanQuant = namedtuple("CanQuant", ["enabled", "s_scale", "s_offset", "s_min", "s_max",
                                   "c_scale", "c_offset", "c_min", "c_max",
                                   "a_scale", "a_offset", "a_min", "a_max"])
FloatCtrl = namedtuple("FloatCtrl", ["kind", "gains", "cfg", "gl_w", "state", "hist", "pos"])
FixedCtrl = namedtuple("FixedCtrl", ["in_lsb", "in_max", "sin", "fc", "kc", "pc", "gauss", "seed", "w_int",
                                     "w_der", "state", "hist", "pos", "internals", "status", "u_raw", "inner"])
#: The fixed inner force loop's own arrays (FAMILY_FORCE_FIXED; None for the legacy fixed family),
#: carried inside FixedCtrl: its outer law uses FixedCtrl's fc .. seed, state, internals, status.
FixedInner = namedtuple("FixedInner", ["in_lsb", "in_max", "sfull", "ffc", "fkc", "fpc", "tw_int", "tw_der",
                                       "fstate", "thist", "tpos", "fint"])
ForceCtrl = namedtuple("ForceCtrl", ["kind", "ideal", "gains", "cfg", "state", "extra", "law", "law_state",
                                     "law_scratch", "fd_buf", "ig", "icfg", "gl_w", "istate", "hist", "pos",
                                     "scratch"])
Controller = namedtuple("Controller", ["family", "flt", "fix", "frc"])


# One class per family (see the module docstring): the class, not `family`, selects the compiled
# step; `family` stays the registry's number for Python-side readers.
class ControllerHeld(Controller):
    """FAMILY_HELD: the command is the caller's (io.u as set)."""
    __slots__ = ()


class ControllerFloat(Controller):
    """FAMILY_FLOAT: the float reference controller (firmware_model.reference)."""
    __slots__ = ()


class ControllerFixed(Controller):
    """FAMILY_FIXED, the generic fixed-point step (firmware_model.fixed.controller)."""
    __slots__ = ()


class ControllerFixedGen(Controller):
    """FAMILY_FIXED, the step generated for its tables (firmware_model.fixed.step_gen)."""
    __slots__ = ()


class ControllerForceFixed(Controller):
    """FAMILY_FORCE_FIXED, the generic fixed-point step (firmware_model.fixed.force_loop)."""
    __slots__ = ()


class ControllerForceFixedGen(Controller):
    """FAMILY_FORCE_FIXED, the step generated for its tables (firmware_model.fixed.step_gen)."""
    __slots__ = ()


class ControllerForce(Controller):
    """FAMILY_FORCE: an outer law through the inner force loop (firmware_model.force_loop)."""
    __slots__ = ()


class ControllerFloatOrForce(Controller):
    """FAMILY_FLOAT or FAMILY_FORCE chosen by `family` at run time (closedloop.evaluate.run_costs:
    one batch kernel for the tuner's two families)."""
    __slots__ = ()
SensorModel = namedtuple("SensorModel", ["noise", "delay"])  # noise (n or 0, 4, N_FULL); delay bool
Io = namedtuple("Io", ["sensors_flat", "sensors", "full", "act", "prev", "u"])
Record = namedtuple("Record", ["x", "y", "u", "diag", "sensors"])


@njit(cache=True, inline="always")
def sense(k, plant, quant, smodel, io):
    """Sample k's sensors of plant.x: io.full (4, N_FULL) and io.sensors (4, 5); with quant
    enabled the corner sensors quantised as the sensor frame carries them and io.full's PL, xv
    as the actuator-sensor frame does. With the ideal force actuator the force
    sensor reads the force applied over the last interval (io.u)."""
    read_sensors(plant.x, plant.p, plant.mode, io.sensors)
    if plant.mode == ACT_FORCE:
        for j in range(4):
            io.sensors[j, S_F] = io.u[j]
    read_actuator_sensors(plant.x, plant.mode, io.act)
    full = io.full
    for j in range(4):
        for c in range(N_SENSORS):
            full[j, c] = io.sensors[j, c]
        for c in range(N_ACT_SENSORS):
            full[j, N_SENSORS + c] = io.act[j, c]
    noisy = smodel.noise.shape[0] > k
    if noisy:
        for j in range(4):
            for c in range(N_FULL):
                full[j, c] += smodel.noise[k, j, c]
    if smodel.delay:
        for j in range(4):
            for c in range(N_FULL):
                t = full[j, c]
                if k > 0:
                    full[j, c] = io.prev[j, c]
                io.prev[j, c] = t
    if noisy or smodel.delay:
        for j in range(4):
            for c in range(N_SENSORS):
                io.sensors[j, c] = full[j, c]
    if quant.enabled:
        quantize_into(io.sensors_flat, quant.s_scale, quant.s_offset, quant.s_min, quant.s_max, io.sensors_flat)
        for j in range(4):
            for c in range(N_SENSORS):
                full[j, c] = io.sensors[j, c]
            # PL and xv as the actuator-sensor frame carries them (what the HIL's ECU decodes)
            act = full[j, N_SENSORS:]
            quantize_into(act, quant.a_scale[j], quant.a_offset[j], quant.a_min[j], quant.a_max[j], act)


@njit(cache=True, inline="always")
def sample_step(k, row, ctrl, plant, exo, quant, smodel, io, rec):
    """Sample k of a run (see the module docstring); records into row `row` of rec. Returns the
    plant's status (STATUS_OK, or the code of a non-finite state after the sub-steps)."""
    controller_step(ctrl, io, rec.diag[row])
    return plant_step(k, row, plant, exo, quant, smodel, io, rec)


@njit(cache=True, inline="always")
def controller_step(ctrl, io, diag):
    """The controller's command for io's sensors into io.u, its diagnostics into diag (4, N_DIAG);
    ControllerHeld leaves io.u as the caller set it. The first half of sample_step, public for
    loops that decide per sample whether the plant gets this command (closedloop.frame_faults).
    The family's step is chosen at compile time from ctrl's class (`family_step`)."""
    family_step(ctrl, io, diag)


@njit(cache=True, inline="always")
def float_step(ctrl, io, diag):
    f = ctrl.flt
    ref.step_kernel(f.kind, io.sensors, f.gains, f.cfg, f.gl_w, f.state, f.hist, f.pos, io.u, diag)


@njit(cache=True, inline="always")
def fixed_step(ctrl, io, diag):
    q = ctrl.fix
    fixed_sample(io.sensors, q.in_lsb, q.in_max, q.sin, q.fc, q.kc, q.pc, q.gauss, q.seed, q.w_int, q.w_der, q.state,
                 q.hist, q.pos, q.internals, q.status, q.u_raw, io.u, diag)


@njit(cache=True, inline="always")
def fixed_gen_step(ctrl, io, diag):
    q = ctrl.fix
    step_gen.fixed_sample(io.sensors, q.in_lsb, q.in_max, q.sin, q.fc, q.kc, q.pc, q.gauss, q.seed, q.w_int,
                          q.w_der, q.state, q.hist, q.pos, q.internals, q.status, q.u_raw, io.u, diag)


@njit(cache=True, inline="always")
def force_fixed_step(ctrl, io, diag):
    q = ctrl.fix
    r = q.inner
    fixed_force_sample(io.full, r.in_lsb, r.in_max, r.sfull, q.fc, q.kc, q.pc, q.gauss, q.seed, q.state, q.internals,
                       r.ffc, r.fkc, r.fpc, r.tw_int, r.tw_der, r.fstate, r.thist, r.tpos, r.fint, q.status, q.u_raw,
                       io.u, diag)


@njit(cache=True, inline="always")
def force_fixed_gen_step(ctrl, io, diag):
    q = ctrl.fix
    r = q.inner
    step_gen.fixed_force_sample(io.full, r.in_lsb, r.in_max, r.sfull, q.fc, q.kc, q.pc, q.gauss, q.seed, q.state,
                                q.internals, r.ffc, r.fkc, r.fpc, r.tw_int, r.tw_der, r.fstate, r.thist, r.tpos,
                                r.fint, q.status, q.u_raw, io.u, diag)


@njit(cache=True, inline="always")
def force_step(ctrl, io, diag):
    g = ctrl.frc
    fl.step_inner(g.kind, g.ideal, io.full, g.gains, g.cfg, g.state, g.extra, g.law, g.law_state, g.law_scratch,
                  g.fd_buf, g.ig, g.icfg, g.gl_w, g.istate, g.hist, g.pos, g.scratch, io.u, diag)


@njit(cache=True, inline="always")
def held_step(ctrl, io, diag):
    pass


@njit(cache=True, inline="always")
def float_or_force_step(ctrl, io, diag):
    if ctrl.family == FAMILY_FORCE:
        force_step(ctrl, io, diag)
    else:
        float_step(ctrl, io, diag)


# ---- the controller's power-on state (closedloop.frame_faults: the ECU's failsafe entry) ----------

@njit(cache=True, inline="always")
def float_reset(ctrl):
    f = ctrl.flt
    f.state[:] = 0.0
    f.hist[:] = 0.0
    f.pos[:] = 0


@njit(cache=True, inline="always")
def fixed_reset(ctrl):
    q = ctrl.fix
    q.state[:] = 0
    q.hist[:] = 0
    q.pos[:] = 0
    q.internals[:] = 0
    q.status[:] = 0
    q.u_raw[:] = 0


@njit(cache=True, inline="always")
def force_fixed_reset(ctrl):
    q = ctrl.fix
    q.state[:] = 0
    q.internals[:] = 0
    q.status[:] = 0
    q.u_raw[:] = 0
    r = q.inner
    r.fstate[:] = 0
    r.thist[:] = 0
    r.tpos[:] = 0
    r.fint[:] = 0


@njit(cache=True, inline="always")
def force_reset(ctrl):
    g = ctrl.frc
    g.state[:] = 0.0
    g.extra[fl.X_PHASE] = 0.0
    g.law_state[:] = 0.0
    g.law_scratch[:] = 0.0
    g.fd_buf[:] = 0.0
    g.istate[:] = 0.0
    g.hist[:] = 0.0
    g.pos[:] = 0
    g.scratch[:] = 0.0


@njit(cache=True, inline="always")
def held_reset(ctrl):
    pass


@njit(cache=True, inline="always")
def float_or_force_reset(ctrl):
    if ctrl.family == FAMILY_FORCE:
        force_reset(ctrl)
    else:
        float_reset(ctrl)


#: Each Controller class's compiled (step, power-on reset).
KERNELS_OF_CLASS = {
    ControllerHeld: (held_step, held_reset),
    ControllerFloat: (float_step, float_reset),
    ControllerFixed: (fixed_step, fixed_reset),
    ControllerFixedGen: (fixed_gen_step, fixed_reset),
    ControllerForceFixed: (force_fixed_step, force_fixed_reset),
    ControllerForceFixedGen: (force_fixed_gen_step, force_fixed_reset),
    ControllerForce: (force_step, force_reset),
    ControllerFloatOrForce: (float_or_force_step, float_or_force_reset),
}


def _kernel_of(ctrl, which: int):
    """The Python source of ctrl's class's kernel (numba compiles it as the overload below; its
    own calls are inlined into it). None: not a Controller subclass (numba's no-match error)."""
    kernels = KERNELS_OF_CLASS.get(getattr(ctrl, "instance_class", None))
    return None if kernels is None else kernels[which].py_func


def family_step(ctrl, io, diag):
    """controller_step's compile-time choice (the overload below); compiled code only."""
    raise TypeError("family_step runs inside compiled code only (closedloop.step.controller_step)")


def reset_controller(ctrl):
    """The controller's power-on state, as its object's reset() leaves it: ReferenceController,
    FixedController (all state, history and ring positions zero), ForceLoopController (its arrays
    back to their initial values: the registry's controllers start from zeros, the sine phase
    too), FixedForceController (zeros). Compiled code only (closedloop.frame_faults, the ECU's
    failsafe entry); tests/test_campaign_faults.py checks each against reset()."""
    raise TypeError("reset_controller runs inside compiled code only")


# Not inline="always": numba's typed inlining of an overload drops later stores into arrays held
# in named tuples (numba issue #10037; seen here as an all-zero Record). As a call, the family's
# arrays are reference-counted once per sample: the others are None in each class.
@overload(family_step)
def _family_step_typed(ctrl, io, diag):
    return _kernel_of(ctrl, 0)


@overload(reset_controller)
def _reset_controller_typed(ctrl):
    return _kernel_of(ctrl, 1)


@njit(cache=True, inline="always")
def plant_step(k, row, plant, exo, quant, smodel, io, rec):
    """The second half of sample_step: io.u (quantised as the command frame carries it) recorded
    and held over sample k, then the sensors of sample k + 1. Returns the plant's status."""
    if quant.enabled:
        quantize_into(io.u, quant.c_scale, quant.c_offset, quant.c_min, quant.c_max, io.u)
    x = plant.x
    ke = 2 * exo.n_sub * k
    for i in range(N_X):
        rec.x[row, i] = x[i]
    for j in range(4):
        rec.u[row, j] = io.u[j]
        for c in range(N_SENSORS):
            rec.sensors[row, j, c] = io.sensors[j, c]
    model.sample_outputs(x, io.u, exo.road[ke], exo.rate[ke], exo.torque[ke], plant.p, plant.mode, plant.dx,
                         rec.y[row])
    status = model.advance(x, io.u, exo.road, exo.rate, exo.torque, ke, exo.n_sub, plant.p, plant.mode,
                           exo.h_sub, plant.work)
    if status == STATUS_OK:
        sense(k + 1, plant, quant, smodel, io)
    return status


@njit(cache=True)
def run_samples(n, ctrl, plant, exo, quant, smodel, io, rec):
    """Samples 0..n-1 recorded in rows 0..n-1. Returns (status, sample reached)."""
    sense(0, plant, quant, smodel, io)
    for k in range(n):
        status = sample_step(k, k, ctrl, plant, exo, quant, smodel, io, rec)
        if status != STATUS_OK:
            return status, k
    return STATUS_OK, n


# ---- building the structures (Python side) ------------------------------------------------------

def new_plant(p: np.ndarray, mode: int) -> Plant:
    """A plant at rest; mode: plant.model.ACT_NONE / ACT_HYDRAULIC / ACT_FORCE (a bool: none or
    hydraulic) or ACT_BYPASS."""
    if int(mode) not in (model.ACT_NONE, model.ACT_HYDRAULIC, model.ACT_FORCE, model.ACT_BYPASS):
        raise ConfigError(f"actuator mode {mode!r} must be one of plant.model.ACT_NONE/HYDRAULIC/FORCE/BYPASS (0-3)")
    return Plant(np.zeros(N_X), np.ascontiguousarray(p, dtype=np.float64), np.int64(int(mode)), model.new_work(),
                 np.zeros(N_X))


def new_io() -> Io:
    flat = np.zeros(4 * N_SENSORS)
    return Io(flat, flat.reshape((4, N_SENSORS)), np.zeros((4, N_FULL)), np.zeros((4, N_ACT_SENSORS)),
              np.zeros((4, N_FULL)), np.zeros(4))


#: Exact sensors (no noise, no delay).
EXACT_SENSORS = SensorModel(np.zeros((0, 4, N_FULL)), False)


def sensor_model(n: int, noise_sd: dict | None = None, delay: bool = False, seed: int = 0) -> SensorModel:
    """White sensor noise (standard deviation per channel name, plant.sensors.SENSOR_NAMES + PL,
    xv; drawn up front from `seed`, so a run is reproducible) and a one-sample delay."""
    from afsmc_common import ConfigError

    names = ("Z", "Zd", "W", "Wd", "F", "PL", "xv")
    if not noise_sd:
        return SensorModel(EXACT_SENSORS.noise, bool(delay))
    table = np.zeros((n, 4, N_FULL))
    rng = np.random.default_rng(seed)
    for key, sd in noise_sd.items():
        if key not in names:
            raise ConfigError(f"sensor noise channel '{key}' must be one of {', '.join(names)}")
        if not (float(sd) >= 0.0):
            raise ConfigError(f"sensor noise of '{key}' = {sd!r} must be >= 0")
        table[:, :, names.index(key)] = rng.normal(0.0, float(sd), size=(n, 4))
    return SensorModel(table, bool(delay))


def new_record(n_rows: int) -> Record:
    return Record(np.zeros((n_rows, N_X)), np.zeros((n_rows, model.N_SAMPLE_OUT)), np.zeros((n_rows, 4)),
                  np.zeros((n_rows, 4, ref.N_DIAG)), np.zeros((n_rows, 4, N_SENSORS)))


def exo_of(excitation, n_sub: int) -> Exo:
    return Exo(excitation.road_m, excitation.road_rate_mps, excitation.torque_nm, int(n_sub),
               float(excitation.dt_sub_s))


_NO_QUANT: CanQuant | None = None
_QUANT: CanQuant | None = None


def can_quant(enabled: bool) -> CanQuant:
    """The DBC's quantisation (canframes owns it) as tables: sensors (20,) in (corner, column)
    order, valve commands (4,), actuator sensors (4, N_ACT_SENSORS). Disabled: tables of the same
    shapes and dtypes (the same compiled step), zeros, never read (every use is under
    `quant.enabled`): an offline run without CAN does not build the DBC (cantools, python-can)."""
    global _NO_QUANT, _QUANT
    if not enabled:
        if _NO_QUANT is None:
            shapes = ((N_SENSORS * 4,),) * 4 + ((4,),) * 4 + ((4, N_ACT_SENSORS),) * 4
            _NO_QUANT = CanQuant(False, *(np.zeros(sh) for sh in shapes))
        return _NO_QUANT
    if _QUANT is None:
        from canframes.codec import ACT_SENSOR_QUANT, COMMAND_QUANT, SENSOR_QUANT

        sens = tuple(np.ascontiguousarray(t.reshape(-1)) for t in SENSOR_QUANT)
        cmd = tuple(np.ascontiguousarray(t) for t in COMMAND_QUANT)
        act = tuple(np.ascontiguousarray(t.reshape(4, N_ACT_SENSORS)) for t in ACT_SENSOR_QUANT)
        _QUANT = CanQuant(True, *sens, *cmd, *act)
    return _QUANT


def held_controller() -> Controller:
    return ControllerHeld(FAMILY_HELD, None, None, None)


def float_controller(kind: int, gains, cfg, gl_w, state, hist, pos) -> Controller:
    return ControllerFloat(FAMILY_FLOAT, FloatCtrl(np.int64(kind), gains, cfg, gl_w, state, hist, pos), None, None)


def fixed_controller(kernel_args: tuple, u_raw: np.ndarray, generated: bool = False) -> Controller:
    """kernel_args: FixedController.kernel_args(); generated: its `generated` (the step generated for
    its tables runs: ControllerFixedGen, else ControllerFixed). The legacy family has no inner loop
    (FixedCtrl.inner None)."""
    cls = ControllerFixedGen if generated else ControllerFixed
    return cls(FAMILY_FIXED, None, FixedCtrl(*kernel_args, u_raw, None), None)


def fixed_force_controller(kernel_args: tuple, u_raw: np.ndarray, generated: bool = False) -> Controller:
    """kernel_args: firmware_model.fixed.force_loop.FixedForceController.kernel_args() (the arrays of
    fixed_force_sample in order); the outer law's arrays go into FixedCtrl, the inner loop's into
    FixedCtrl.inner; the legacy FOPID's (in_lsb, in_max, sin, w_int, w_der, hist, pos) are None.
    generated: the controller's `generated` (its tables are the ones fixed/step_gen.py was generated
    for: ControllerForceFixedGen, else ControllerForceFixed)."""
    (in_lsb, in_max, sfull, fc, kc, pc, gauss, seed, state, internals, ffc, fkc, fpc, tw_int, tw_der, fstate, thist,
     tpos, fint, status) = kernel_args
    fix = FixedCtrl(None, None, None, fc, kc, pc, gauss, seed, None, None, state, None, None, internals, status, u_raw,
                    FixedInner(in_lsb, in_max, sfull, ffc, fkc, fpc, tw_int, tw_der, fstate, thist, tpos, fint))
    cls = ControllerForceFixedGen if generated else ControllerForceFixed
    return cls(FAMILY_FORCE_FIXED, None, fix, None)


def force_controller(kernel_args: tuple) -> Controller:
    """kernel_args: ForceCtrl's fields in order (firmware_model.force_loop.ForceLoopController)."""
    return ControllerForce(FAMILY_FORCE, None, None, ForceCtrl(*kernel_args))
