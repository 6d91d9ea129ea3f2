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
rows). A run carries empty arrays for the families it does not use, so every loop compiles one
specialisation.

`sense`, `sample_step`, `controller_step` and `plant_step` are inlined (numba `inline="always"`)
into every compiled loop that calls them. Passed to a compiled call, a named tuple costs one
reference-count increment and decrement per array it holds (the Controller alone holds ~60):
measured ~0.45 us per `controller_step` call, ~1 us per sample in all, against a 1.7 us float
controller step. Inlined, numba prunes those pairs. Called from Python (the HIL's stepwise plant)
they compile as ordinary functions.

Sample k records the state at t = k dt (what a sensor sampled at the start of interval k sees);
its command is computed from those sensors and held over [k dt, (k+1) dt).
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit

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
#: The fixed inner force loop's own arrays (FAMILY_FORCE_FIXED; empty for the legacy fixed family),
#: carried inside FixedCtrl: its outer law uses FixedCtrl's fc .. seed, state, internals, status.
#: generated (both fixed families): run firmware_model.fixed.step_gen's step (the controller's
#: `generated`: its tables are the ones that step was generated for), else the generic one.
FixedInner = namedtuple("FixedInner", ["in_lsb", "in_max", "sfull", "ffc", "fkc", "fpc", "tw_int", "tw_der",
                                       "fstate", "thist", "tpos", "fint", "generated"])
ForceCtrl = namedtuple("ForceCtrl", ["kind", "ideal", "gains", "cfg", "state", "extra", "law", "law_state",
                                     "law_scratch", "fd_buf", "ig", "icfg", "gl_w", "istate", "hist", "pos",
                                     "scratch"])
Controller = namedtuple("Controller", ["family", "flt", "fix", "frc"])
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
    FAMILY_HELD leaves io.u as the caller set it. The first half of sample_step, public for
    loops that decide per sample whether the plant gets this command (closedloop.frame_faults)."""
    if ctrl.family == FAMILY_FLOAT:
        f = ctrl.flt
        ref.step_kernel(f.kind, io.sensors, f.gains, f.cfg, f.gl_w, f.state, f.hist, f.pos, io.u, diag)
    elif ctrl.family == FAMILY_FIXED:
        q = ctrl.fix
        if q.inner.generated:  # the step generated for these tables (FixedController.generated)
            step_gen.fixed_sample(io.sensors, q.in_lsb, q.in_max, q.sin, q.fc, q.kc, q.pc, q.gauss, q.seed, q.w_int,
                                  q.w_der, q.state, q.hist, q.pos, q.internals, q.status, q.u_raw, io.u, diag)
        else:
            fixed_sample(io.sensors, q.in_lsb, q.in_max, q.sin, q.fc, q.kc, q.pc, q.gauss, q.seed, q.w_int,
                         q.w_der, q.state, q.hist, q.pos, q.internals, q.status, q.u_raw, io.u, diag)
    elif ctrl.family == FAMILY_FORCE_FIXED:
        q = ctrl.fix
        r = q.inner
        if r.generated:  # the step generated for these tables (FixedForceController.generated)
            step_gen.fixed_force_sample(io.full, r.in_lsb, r.in_max, r.sfull, q.fc, q.kc, q.pc, q.gauss, q.seed,
                                        q.state, q.internals, r.ffc, r.fkc, r.fpc, r.tw_int, r.tw_der, r.fstate,
                                        r.thist, r.tpos, r.fint, q.status, q.u_raw, io.u, diag)
        else:
            fixed_force_sample(io.full, r.in_lsb, r.in_max, r.sfull, q.fc, q.kc, q.pc, q.gauss, q.seed, q.state,
                               q.internals, r.ffc, r.fkc, r.fpc, r.tw_int, r.tw_der, r.fstate, r.thist, r.tpos,
                               r.fint, q.status, q.u_raw, io.u, diag)
    elif ctrl.family == FAMILY_FORCE:
        g = ctrl.frc
        fl.step_inner(g.kind, g.ideal, io.full, g.gains, g.cfg, g.state, g.extra, g.law, g.law_state, g.law_scratch,
                      g.fd_buf, g.ig, g.icfg, g.gl_w, g.istate, g.hist, g.pos, g.scratch, io.u, diag)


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


def _empty_like(a: np.ndarray) -> np.ndarray:
    return np.zeros((0,) * a.ndim, dtype=a.dtype)


_EMPTY: tuple | None = None


def empties() -> tuple[FloatCtrl, FixedCtrl, ForceCtrl]:
    """Typed placeholders for the families a run does not use (same dtypes and ranks)."""
    global _EMPTY
    if _EMPTY is None:
        f1, f2, f3 = np.zeros(0), np.zeros((0, 0)), np.zeros((0, 0, 0))
        i1, i2 = np.zeros(0, dtype=np.int64), np.zeros((0, 0), dtype=np.int64)
        _EMPTY = (
            FloatCtrl(np.int64(0), f2, f1, f3, f2, f2, i1),
            FixedCtrl(f1, i1, i2, i1, i2, i1, i1, i1, i2, i2, i2, i2, i1, i2, i1, i1, empty_fixed_inner()),
            ForceCtrl(np.int64(0), False, f2, f1, f2, f1, f1, f1, f1, f1, f2, f1, f3, f2, f2, i1, f1),
        )
    return _EMPTY


def empty_fixed_inner() -> FixedInner:
    """The typed placeholder of FixedCtrl.inner (the legacy fixed family has no inner loop)."""
    f1 = np.zeros(0)
    i1, i2 = np.zeros(0, dtype=np.int64), np.zeros((0, 0), dtype=np.int64)
    return FixedInner(f1, i1, i2, i1, i2, i1, i2, i2, i2, i2, i1, i2, False)


def held_controller() -> Controller:
    flt, fix, frc = empties()
    return Controller(FAMILY_HELD, flt, fix, frc)


def float_controller(kind: int, gains, cfg, gl_w, state, hist, pos) -> Controller:
    _, fix, frc = empties()
    return Controller(FAMILY_FLOAT, FloatCtrl(np.int64(kind), gains, cfg, gl_w, state, hist, pos), fix, frc)


def fixed_controller(kernel_args: tuple, u_raw: np.ndarray, generated: bool = False) -> Controller:
    """kernel_args: FixedController.kernel_args(); generated: its `generated` (the step generated for
    its tables runs: FixedCtrl.inner.generated, the inner loop's arrays staying empty)."""
    flt, _, frc = empties()
    inner = empty_fixed_inner()._replace(generated=bool(generated))
    return Controller(FAMILY_FIXED, flt, FixedCtrl(*kernel_args, u_raw, inner), frc)


def fixed_force_controller(kernel_args: tuple, u_raw: np.ndarray, generated: bool = False) -> Controller:
    """kernel_args: firmware_model.fixed.force_loop.FixedForceController.kernel_args() (the arrays of
    fixed_force_sample in order); the outer law's arrays go into FixedCtrl, the inner loop's into
    FixedCtrl.inner; the legacy FOPID's (w_int, w_der, hist, pos, sin) stay empty. generated: the
    controller's `generated` (its tables are the ones fixed/step_gen.py was generated for)."""
    (in_lsb, in_max, sfull, fc, kc, pc, gauss, seed, state, internals, ffc, fkc, fpc, tw_int, tw_der, fstate, thist,
     tpos, fint, status) = kernel_args
    flt, fix0, frc = empties()
    fix = FixedCtrl(fix0.in_lsb, fix0.in_max, fix0.sin, fc, kc, pc, gauss, seed, fix0.w_int, fix0.w_der, state,
                    fix0.hist, fix0.pos, internals, status, u_raw,
                    FixedInner(in_lsb, in_max, sfull, ffc, fkc, fpc, tw_int, tw_der, fstate, thist, tpos, fint,
                               bool(generated)))
    return Controller(FAMILY_FORCE_FIXED, flt, fix, frc)


def force_controller(kernel_args: tuple) -> Controller:
    """kernel_args: ForceCtrl's fields in order (firmware_model.force_loop.ForceLoopController)."""
    flt, fix, _ = empties()
    return Controller(FAMILY_FORCE, flt, fix, ForceCtrl(*kernel_args))
