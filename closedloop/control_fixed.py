"""The fixed-point families' steps of the one sample step (closedloop.control's
`controller_step` picks them for the fixed Controller classes through `kernels_of_class`).

Their own module so that only a loop compiled for a fixed-point class imports the fixed-point
model (its generated step module alone takes ~0.1 s to import); closedloop.control holds the
classes, the float and force steps and every family's reset.
"""

from __future__ import annotations

from numba import njit

from firmware_model.fixed import step_gen
from firmware_model.fixed.controller import fixed_sample
from firmware_model.fixed.force_loop import fixed_force_sample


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
