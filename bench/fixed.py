"""Cost of the fixed-point firmware model (`python -m bench.fixed`), printed as JSON.

ns per 4-corner step of the integer step (`controller.fixed_step` on raws, and `fixed_sample`
with the float boundary) and of the float reference (`reference.step_kernel`) inside njit driver loops,
in the same run (ratio); then the closed-loop real-time factor (simulated s per wall s) of the
fused fixed loop (hil/fixed_loop.py) against the fused float loop (hil/loop.py).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from numba import njit

from bench.controller import drive, sensor_sequence
from firmware_model import reference as ref
from firmware_model.fixed.controller import FixedController, fixed_step, fixed_sample, quantise_inputs
from studies.accuracy import MODERATE


@njit(cache=True)
def _drive_fixed_raw(raw_seq, fc, kc, pc, gauss, seed, w_int, w_der, state, hist, pos, u_raw, internals, status):
    acc = 0
    for k in range(raw_seq.shape[0]):
        fixed_step(raw_seq[k], fc, kc, pc, gauss, seed, w_int, w_der, state, hist, pos, u_raw, internals, status)
        acc += u_raw[0]
    return acc


@njit(cache=True)
def _drive_fixed(seq, in_lsb, in_max, sin, fc, kc, pc, gauss, seed, w_int, w_der, state, hist, pos, internals,
                 status, u_raw, u, diag):
    acc = 0.0
    for k in range(seq.shape[0]):
        fixed_sample(seq[k], in_lsb, in_max, sin, fc, kc, pc, gauss, seed, w_int, w_der, state, hist, pos,
                     internals, status, u_raw, u, diag)
        acc += u[0]
    return acc


def _best(fn, repeats):
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def step_costs(n_steps: int, repeats: int) -> dict:
    seq = sensor_sequence(n_steps)
    fr = ref.ReferenceController(MODERATE, kind="afsmc")
    fx = FixedController(MODERATE)
    u, diag = np.zeros(4), np.zeros((4, ref.N_DIAG))
    u_raw, uf, dfx = np.zeros(4, dtype=np.int64), np.zeros(4), np.zeros((4, ref.N_DIAG))
    raw = np.zeros((n_steps, 4, 5), dtype=np.int64)
    a = fx.kernel_args()
    for k in range(n_steps):
        quantise_inputs(seq[k], a[0], a[1], raw[k])
    consts = a[3:10]
    st = a[10:13]  # state, hist, pos
    internals, status = a[13], a[14]
    drive(fr.kind_code, seq[:10], *fr.kernel_args(), u, diag)
    _drive_fixed(seq[:10], *a, u_raw, uf, dfx)
    _drive_fixed_raw(raw[:10], *consts, *st, u_raw, internals, status)
    t_ref = _best(lambda: (fr.reset(), drive(fr.kind_code, seq, *fr.kernel_args(), u, diag)), repeats)
    t_fix = _best(lambda: (fx.reset(), _drive_fixed(seq, *a, u_raw, uf, dfx)), repeats)
    t_raw = _best(lambda: (fx.reset(), _drive_fixed_raw(raw, *consts, *st, u_raw, internals, status)), repeats)
    ns = lambda t: t / n_steps * 1e9  # noqa: E731
    return {"float_reference_ns": ns(t_ref), "fixed_sample_ns": ns(t_fix), "fixed_step_raw_ns": ns(t_raw),
            "ratio_fixed_over_float": t_fix / t_ref, "ratio_raw_over_float": t_raw / t_ref}


def loop_rtf(duration_s: float, repeats: int) -> dict:
    from closedloop.loop import run_closed_loop
    from plant.params import VehicleParams
    from plant.sim import make_excitation

    v = VehicleParams()
    ex = make_excitation("iso8608:C", "braking", duration_s=duration_s, seed=1, vehicle=v)
    out = {}
    for name in ("afsmc", "afsmc-fixed"):
        run_closed_loop(v, make_excitation("iso8608:C", "braking", duration_s=0.05, vehicle=v), name, gains=MODERATE)
        t = _best(lambda: run_closed_loop(v, ex, name, gains=MODERATE, can_quantization=True), repeats)
        out[name] = {"wall_s": t, "real_time_factor": duration_s / t}
    out["rtf_ratio_fixed_over_float"] = out["afsmc-fixed"]["real_time_factor"] / out["afsmc"]["real_time_factor"]
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--duration", type=float, default=5.0, help="closed-loop run, s")
    args = ap.parse_args(argv)
    res = {"bench": "fixed", "memory_len": 256, "steps": args.steps, "step": step_costs(args.steps, args.repeats),
           "closed_loop": {"duration_s": args.duration, **loop_rtf(args.duration, args.repeats)}}
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
