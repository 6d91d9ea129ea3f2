"""The one sample step of every closed loop in the project.

Each closed loop (the fused float and fixed loops, the batch evaluator, the stepwise plant the
HIL plant node drives) advances a run one controller sample at a time through `sample_step`:

    controller (float reference, fixed-point firmware, or a command the caller holds)
    -> command quantisation as the CAN command frame carries it (optional)
    -> record row `row` (state, command, sensors, sample outputs, diagnostics)
    -> plant RK4 sub-steps over the sample with the command held
    -> sensors of the next sample (quantised as the CAN sensor frame carries them, optional)

`sense` reads the sensors of the first sample. The tables and buffers travel as a few named
tuples (numba compiles them as typed structures): `Plant` (state and scratch), `Exo` (road and
torque tables), `CanQuant` (the DBC's scaling), `Controller` (which controller and its arrays),
`Io` (this sample's sensors and command) and `Record` (output rows). A float run carries an empty
fixed-point controller and the other way round, so every loop compiles one specialisation.

Sample k records the state at t = k dt (what a sensor sampled at the start of interval k sees);
its command is computed from those sensors and held over [k dt, (k+1) dt).
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit

from canframes.kernels import quantize_into
from firmware_model import reference as ref
from firmware_model.fixed.controller import fixed_sample
from plant import model
from plant.model import N_X, STATUS_OK
from plant.sensors import N_SENSORS, read_sensors

from .registry import FAMILY_FIXED, FAMILY_FLOAT, FAMILY_HELD


Plant = namedtuple("Plant", ["x", "p", "actuated", "work", "dx"])
Exo = namedtuple("Exo", ["road", "rate", "torque", "n_sub", "h_sub"])
CanQuant = namedtuple("CanQuant", ["enabled", "s_scale", "s_offset", "s_min", "s_max",
                                   "c_scale", "c_offset", "c_min", "c_max"])
FloatCtrl = namedtuple("FloatCtrl", ["kind", "gains", "cfg", "gl_w", "state", "hist", "pos"])
FixedCtrl = namedtuple("FixedCtrl", ["in_lsb", "in_max", "sin", "fc", "kc", "pc", "gauss", "seed", "w_int",
                                     "w_der", "state", "hist", "pos", "internals", "status", "u_raw"])
Controller = namedtuple("Controller", ["family", "flt", "fix"])
Io = namedtuple("Io", ["sensors_flat", "sensors", "u"])
Record = namedtuple("Record", ["x", "y", "u", "diag", "sensors"])


@njit(cache=True)
def sense(plant, quant, io):
    """The sensors of plant.x into io.sensors, quantised as the sensor frame carries them."""
    read_sensors(plant.x, plant.p, plant.actuated, io.sensors)
    if quant.enabled:
        quantize_into(io.sensors_flat, quant.s_scale, quant.s_offset, quant.s_min, quant.s_max, io.sensors_flat)


@njit(cache=True)
def sample_step(k, row, ctrl, plant, exo, quant, io, rec):
    """Sample k of a run (see the module docstring); records into row `row` of rec. Returns the
    plant's status (STATUS_OK, or the code of a non-finite state after the sub-steps)."""
    diag = rec.diag[row]
    if ctrl.family == FAMILY_FLOAT:
        f = ctrl.flt
        ref.step_kernel(f.kind, io.sensors, f.gains, f.cfg, f.gl_w, f.state, f.hist, f.pos, io.u, diag)
    elif ctrl.family == FAMILY_FIXED:
        q = ctrl.fix
        fixed_sample(io.sensors, q.in_lsb, q.in_max, q.sin, q.fc, q.kc, q.pc, q.gauss, q.seed, q.w_int, q.w_der,
                     q.state, q.hist, q.pos, q.internals, q.status, q.u_raw, io.u, diag)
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
    model.sample_outputs(x, io.u, exo.road[ke], exo.rate[ke], exo.torque[ke], plant.p, plant.actuated, plant.dx,
                         rec.y[row])
    status = model.advance(x, io.u, exo.road, exo.rate, exo.torque, ke, exo.n_sub, plant.p, plant.actuated,
                           exo.h_sub, plant.work)
    if status == STATUS_OK:
        sense(plant, quant, io)
    return status


@njit(cache=True)
def run_samples(n, ctrl, plant, exo, quant, io, rec):
    """Samples 0..n-1 recorded in rows 0..n-1. Returns (status, sample reached)."""
    sense(plant, quant, io)
    for k in range(n):
        status = sample_step(k, k, ctrl, plant, exo, quant, io, rec)
        if status != STATUS_OK:
            return status, k
    return STATUS_OK, n


# ---- building the structures (Python side) ------------------------------------------------------

def new_plant(p: np.ndarray, actuated: bool) -> Plant:
    return Plant(np.zeros(N_X), np.ascontiguousarray(p, dtype=np.float64), bool(actuated), model.new_work(),
                 np.zeros(N_X))


def new_io() -> Io:
    flat = np.zeros(4 * N_SENSORS)
    return Io(flat, flat.reshape((4, N_SENSORS)), np.zeros(4))


def new_record(n_rows: int) -> Record:
    return Record(np.zeros((n_rows, N_X)), np.zeros((n_rows, model.N_SAMPLE_OUT)), np.zeros((n_rows, 4)),
                  np.zeros((n_rows, 4, ref.N_DIAG)), np.zeros((n_rows, 4, N_SENSORS)))


def exo_of(excitation, n_sub: int) -> Exo:
    return Exo(excitation.road_m, excitation.road_rate_mps, excitation.torque_nm, int(n_sub),
               float(excitation.dt_sub_s))


_NO_QUANT: CanQuant | None = None
_QUANT: CanQuant | None = None


def can_quant(enabled: bool) -> CanQuant:
    """The DBC's quantisation (canframes owns it) as flat tables: sensors (20,) in (corner,
    column) order, valve commands (4,). Disabled: the same tables, not applied."""
    global _NO_QUANT, _QUANT
    if _QUANT is None:
        from canframes.codec import COMMAND_QUANT, SENSOR_QUANT

        sens = tuple(np.ascontiguousarray(t.reshape(-1)) for t in SENSOR_QUANT)
        cmd = tuple(np.ascontiguousarray(t) for t in COMMAND_QUANT)
        _QUANT = CanQuant(True, *sens, *cmd)
        _NO_QUANT = _QUANT._replace(enabled=False)
    return _QUANT if enabled else _NO_QUANT


def _empty_like(a: np.ndarray) -> np.ndarray:
    return np.zeros((0,) * a.ndim, dtype=a.dtype)


_FLOAT_EMPTY: FloatCtrl | None = None
_FIXED_EMPTY: FixedCtrl | None = None


def _empties() -> tuple[FloatCtrl, FixedCtrl]:
    """Typed placeholders for the family a run does not use (same dtypes and ranks)."""
    global _FLOAT_EMPTY, _FIXED_EMPTY
    if _FLOAT_EMPTY is None:
        _FLOAT_EMPTY = FloatCtrl(np.int64(0), np.zeros((0, 0)), np.zeros(0), np.zeros((0, 0, 0)), np.zeros((0, 0)),
                                 np.zeros((0, 0)), np.zeros(0, dtype=np.int64))
        i1, i2 = np.zeros(0, dtype=np.int64), np.zeros((0, 0), dtype=np.int64)
        _FIXED_EMPTY = FixedCtrl(np.zeros(0), i1, i2, i1, i2, i1, i1, i1, i2, i2, i2, i2, i1, i2, i1, i1)
    return _FLOAT_EMPTY, _FIXED_EMPTY


def held_controller() -> Controller:
    flt, fix = _empties()
    return Controller(FAMILY_HELD, flt, fix)


def float_controller(kind: int, gains, cfg, gl_w, state, hist, pos) -> Controller:
    _, fix = _empties()
    return Controller(FAMILY_FLOAT, FloatCtrl(np.int64(kind), gains, cfg, gl_w, state, hist, pos), fix)


def fixed_controller(kernel_args: tuple, u_raw: np.ndarray) -> Controller:
    flt, _ = _empties()
    return Controller(FAMILY_FIXED, flt, FixedCtrl(*kernel_args, u_raw))
