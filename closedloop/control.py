"""The controller half of the one sample step (closedloop.step): the `Controller` named tuples
of each family, `controller_step` (the family's compiled step chosen at compile time from the
tuple's class), `reset_controller` (its power-on state) and their constructors.

Its own module because it reads no plant: the HIL's ECU (hil/nodes/ecu_fast.py) calls
`controller_step` on its controller's arrays without importing the plant
(tests/test_layering.py). closedloop.step re-exports every name here; its docstring explains the
design (one class per family, the overload, the inlining).
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit
from numba.extending import overload

from firmware_model import force_loop as fl
from firmware_model import reference as ref

from . import registry
from .registry import FAMILY_FIXED, FAMILY_FLOAT, FAMILY_FORCE, FAMILY_FORCE_FIXED, FAMILY_HELD

#: A sample's sensors and command: the corner sensors (sensors_flat (20,) and its (4, 5) view
#: sensors), the inner force loop's row full (4, 7: the corner sensors, then PL, xv), the
#: actuator sensors act (4, 2), the previous sample's row prev (a one-sample delay), u (4,).
Io = namedtuple("Io", ["sensors_flat", "sensors", "full", "act", "prev", "u"])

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


#: Each Controller class's compiled (step, power-on reset). The fixed-point steps are in
#: closedloop.control_fixed, imported when a loop for one of their classes is compiled (a float or
#: passive run, whose loops load from the cache, then never imports the fixed-point model: ~0.1 s
#: of a short `afsmc simulate`).
KERNELS_OF_CLASS = {
    ControllerHeld: (held_step, held_reset),
    ControllerFloat: (float_step, float_reset),
    ControllerForce: (force_step, force_reset),
    ControllerFloatOrForce: (float_or_force_step, float_or_force_reset),
}
#: The fixed-point classes: (name of their step in closedloop.control_fixed, power-on reset).
FIXED_KERNELS_OF_CLASS = {
    ControllerFixed: ("fixed_step", fixed_reset),
    ControllerFixedGen: ("fixed_gen_step", fixed_reset),
    ControllerForceFixed: ("force_fixed_step", force_fixed_reset),
    ControllerForceFixedGen: ("force_fixed_gen_step", force_fixed_reset),
}


def kernels_of_class(cls):
    """(step, reset) compiled for a Controller class; None for any other class."""
    if cls in KERNELS_OF_CLASS:
        return KERNELS_OF_CLASS[cls]
    if cls in FIXED_KERNELS_OF_CLASS:
        from . import control_fixed

        name, reset = FIXED_KERNELS_OF_CLASS[cls]
        return getattr(control_fixed, name), reset
    return None


def _kernel_of(ctrl, which: int):
    """The Python source of ctrl's class's kernel (numba compiles it as the overload below; its
    own calls are inlined into it). None: not a Controller subclass (numba's no-match error)."""
    kernels = kernels_of_class(getattr(ctrl, "instance_class", None))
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


def controller_struct(ctrl, spec: registry.ControllerSpec) -> Controller:
    """The kernel structure of a controller object (its own arrays: the loop mutates them)."""
    if spec.family == registry.FAMILY_FIXED:
        return fixed_controller(ctrl.kernel_args(), np.zeros(4, dtype=np.int64), getattr(ctrl, "generated", False))
    if spec.family == registry.FAMILY_FORCE:
        return force_controller(ctrl.kernel_args())
    if spec.family == registry.FAMILY_FORCE_FIXED:
        return fixed_force_controller(ctrl.kernel_args(), np.zeros(4, dtype=np.int64),
                                      getattr(ctrl, "generated", False))
    return float_controller(spec.kind, *ctrl.kernel_args())
