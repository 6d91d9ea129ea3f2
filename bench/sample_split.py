"""Where one closed-loop sample's time goes (`python -m bench.sample_split`), printed as JSON.

    python -m bench.sample_split [--controllers passive,afsmc,afsmc-eq] [--repeat 5] [--out FILE]

For each controller, one 10 s run on iso8608:C at 20 m/s (the closed_loop figure of bench.perf)
is recorded, then the same trajectory is timed with pieces taken away, in njit driver loops that
call the project's own kernels (thread CPU, best of `--repeat`, us per 1 ms sample):

- `loop`: `closedloop.step.run_samples`' body (`sense` once, then `sample_step` per sample: what
  `run_closed_loop` runs);
- `plant`: `model.advance` alone with the run's recorded commands (the same sub-steps and pairs);
- `plant_outputs`: the same plus `model.sample_outputs` (the recorded accelerations: one rhs and
  the parameter constants per sample);
- `controller`: `controller_step` alone on the run's recorded sensor rows (the rows copied into
  the Io tables first, as `sense` does; `copy_only` is that copy with the held controller, whose
  step does nothing: subtract it for the controller's own cost);
- `no_record`: the loop without the record stores (nothing reads them back: the same
  trajectory); for passive only (its held controller reads no sensor, so the trajectory stays the
  same), `no_sense` and `no_controller`: the loop without `sense` / without the controller step's
  call, which for the held controller does nothing but the call.

`rest_us` = loop - plant_outputs - (controller - copy_only): the per-sample work that is neither
the plant nor the controller (sensing, recording, the calls between them).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from numba import njit

from bench.perf import load
from closedloop import registry, step
from closedloop.control import controller_step, controller_struct
from closedloop.loop import run_closed_loop
from plant import model
from plant.params import VehicleParams
from plant.sensors import N_ACT_SENSORS, N_SENSORS, read_actuator_sensors, read_sensors
from plant.sim import make_excitation

DURATION_S = 10.0


@njit(cache=True)
def loop_parts(n, ctrl, plant, exo, quant, smodel, io, rec, do_ctrl, do_record, do_sense):
    """sample_step's body (closedloop.step.plant_step, command quantisation off), each part optional."""
    step.sense(0, plant, quant, smodel, io)
    x = plant.x
    for k in range(n):
        if do_ctrl:
            controller_step(ctrl, io, rec.diag[k])
        ke = 2 * exo.n_sub * k
        if do_record:
            for i in range(model.N_X):
                rec.x[k, i] = x[i]
            for j in range(4):
                rec.u[k, j] = io.u[j]
                for c in range(N_SENSORS):
                    rec.sensors[k, j, c] = io.sensors[j, c]
        model.sample_outputs(x, io.u, exo.road[ke], exo.rate[ke], exo.torque[ke], plant.p, plant.mode, plant.dx,
                             rec.y[k])
        model.advance(x, io.u, exo.road, exo.rate, exo.torque, ke, exo.n_sub, plant.p, plant.mode, exo.h_sub,
                      plant.work)
        if do_sense:
            step.sense(k + 1, plant, quant, smodel, io)


@njit(cache=True)
def plant_replay(n, x, u_rec, exo, p, mode, work, dx, y, outputs):
    """The recorded commands through the plant alone (with or without the sample outputs)."""
    for k in range(n):
        ke = 2 * exo.n_sub * k
        if outputs:
            model.sample_outputs(x, u_rec[k], exo.road[ke], exo.rate[ke], exo.torque[ke], p, mode, dx, y[k])
        model.advance(x, u_rec[k], exo.road, exo.rate, exo.torque, ke, exo.n_sub, p, mode, exo.h_sub, work)


@njit(cache=True)
def controller_replay(n, ctrl, io, rows, diag):
    """The controller alone on recorded full sensor rows (4, N_FULL) per sample."""
    for k in range(n):
        for j in range(4):
            for c in range(rows.shape[2]):
                io.full[j, c] = rows[k, j, c]
            for c in range(N_SENSORS):
                io.sensors[j, c] = rows[k, j, c]
        controller_step(ctrl, io, diag[k])


def split(name: str, repeat: int) -> dict:
    v = VehicleParams()
    p = v.to_array()
    ex = make_excitation("iso8608:C", None, duration_s=DURATION_S, speed_mps=20.0, seed=0, vehicle=v)
    spec = registry.get(name)
    res = run_closed_loop(v, ex, name)
    n = res.u.shape[0]
    n_sub = int(round(res.dt_s / ex.dt_sub_s))
    mode = model.ACT_HYDRAULIC if spec.actuated else model.ACT_NONE
    u_rec = np.ascontiguousarray(res.u)
    rows = np.zeros((n, 4, step.N_FULL))
    s, a = np.zeros((4, N_SENSORS)), np.zeros((4, N_ACT_SENSORS))
    for k in range(n):
        read_sensors(res.x[k], p, mode, s)
        read_actuator_sensors(res.x[k], mode, a)
        rows[k, :, :N_SENSORS], rows[k, :, N_SENSORS:] = s, a
    exo = step.exo_of(ex, n_sub)
    quant, smodel = step.can_quant(False), step.EXACT_SENSORS

    def fresh_ctrl(held=False):
        if held:
            return controller_struct(registry.make_controller("passive", None, None), registry.get("passive"))
        return controller_struct(registry.make_controller(name, None, None), spec)

    def loop(do_ctrl=True, do_record=True, do_sense=True):
        return lambda: loop_parts(n, fresh_ctrl(), step.new_plant(p, mode), exo, quant, smodel, step.new_io(),
                                  step.new_record(n), do_ctrl, do_record, do_sense)

    def replay(outputs):
        return lambda: plant_replay(n, np.zeros(model.N_X), u_rec, exo, p, mode, model.new_work(), np.zeros(model.N_X),
                                    np.zeros((n, model.N_SAMPLE_OUT)), outputs)

    def ctrl_only(held=False):
        return lambda: controller_replay(n, fresh_ctrl(held), step.new_io(), rows, np.zeros((n, 4, 10)))

    cases = {"loop": loop(), "plant": replay(False), "plant_outputs": replay(True), "controller": ctrl_only(),
             "copy_only": ctrl_only(True), "no_record": loop(do_record=False)}
    if not spec.actuated:
        cases.update(no_sense=loop(do_sense=False), no_controller=loop(do_ctrl=False))
    out = {}
    for label, make in cases.items():
        best = np.inf
        for _ in range(repeat + 1):  # the first call compiles or loads
            t0 = time.thread_time()
            make()
            best = min(best, time.thread_time() - t0)
        out[label] = round(best / n * 1e6, 4)
    out["rest_us"] = round(out["loop"] - out["plant_outputs"] - (out["controller"] - out["copy_only"]), 4)
    out["load_1min"] = load()
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.sample_split", description=__doc__.split("\n\n")[0])
    ap.add_argument("--controllers", default="passive,afsmc,afsmc-eq")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    res = {"load_start": load(), "us_per_sample": {c: split(c, a.repeat) for c in a.controllers.split(",")}}
    text = json.dumps(res, indent=1)
    print(text)
    if a.out:
        with open(a.out, "w") as f:
            f.write(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
