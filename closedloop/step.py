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
compile time through `kernels_of_class`); the fields of the other families are None. A passive run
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

from afsmc_common import ConfigError
from canframes.kernels import quantize_into
from firmware_model import reference as ref
from plant import model
from plant.model import ACT_FORCE, N_X, STATUS_OK
from plant.sensors import N_ACT_SENSORS, N_SENSORS, S_F, read_actuator_sensors, read_sensors

# The controller half of the step (re-exported: it is one step; the ECU imports it without the plant).
from .control import (  # noqa: F401
    KERNELS_OF_CLASS, Controller, ControllerFixed, ControllerFixedGen, ControllerFloat, ControllerFloatOrForce,
    ControllerForce, ControllerForceFixed, ControllerForceFixedGen, ControllerHeld, FixedCtrl, FixedInner, FloatCtrl,
    ForceCtrl, Io, controller_step, family_step, fixed_controller, fixed_force_controller, fixed_reset,
    float_controller, float_or_force_reset, float_or_force_step, float_reset, float_step, force_controller,
    force_fixed_reset, force_reset, force_step, held_controller, held_reset, held_step, kernels_of_class,
    reset_controller)

#: Columns of the full sensor row the inner force loop reads: the corner sensors, then PL, xv.
N_FULL = N_SENSORS + N_ACT_SENSORS


Plant = namedtuple("Plant", ["x", "p", "mode", "work", "dx"])  # mode: plant.model.ACT_*
Exo = namedtuple("Exo", ["road", "rate", "torque", "n_sub", "h_sub"])
# s_*: the sensor frame's corner sensors (20,); c_*: the command frame's valves (4,); a_*: the
# actuator-sensor frame's PL and xv (4, N_ACT_SENSORS), one row per corner.
CanQuant = namedtuple("CanQuant", ["enabled", "s_scale", "s_offset", "s_min", "s_max",
                                   "c_scale", "c_offset", "c_min", "c_max",
                                   "a_scale", "a_offset", "a_min", "a_max"])
SensorModel = namedtuple("SensorModel", ["noise", "delay"])  # noise (n or 0, 4, N_FULL); delay bool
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
    `quant.enabled`): an offline run without CAN does not build the DBC (cantools, python-can).
    Both sets of tables are read-only C arrays: numba types an array's writability, so tables
    writable in one set and not in the other would compile every loop twice for a controller
    run both with and without CAN (afsmc demo: afsmc-eq offline and its lockstep check, ~5 s CPU
    on an empty cache)."""
    global _NO_QUANT, _QUANT
    if not enabled:
        if _NO_QUANT is None:
            shapes = ((N_SENSORS * 4,),) * 4 + ((4,),) * 4 + ((4, N_ACT_SENSORS),) * 4
            _NO_QUANT = CanQuant(False, *(_readonly_table(np.zeros(sh)) for sh in shapes))
        return _NO_QUANT
    if _QUANT is None:
        from canframes.codec import ACT_SENSOR_QUANT, COMMAND_QUANT, SENSOR_QUANT

        sens = tuple(_readonly_table(t.reshape(-1)) for t in SENSOR_QUANT)
        cmd = tuple(_readonly_table(t) for t in COMMAND_QUANT)
        act = tuple(_readonly_table(t.reshape(4, N_ACT_SENSORS)) for t in ACT_SENSOR_QUANT)
        _QUANT = CanQuant(True, *sens, *cmd, *act)
    return _QUANT


def _readonly_table(a: np.ndarray) -> np.ndarray:
    """A read-only C-contiguous float64 copy of `a` (can_quant's tables all type alike)."""
    out = np.array(a, dtype=np.float64, order="C", copy=True)
    out.setflags(write=False)
    return out
