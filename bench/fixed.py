"""Cost of the fixed-point firmware models (`python -m bench.fixed`), printed as JSON (issue 13, "Speed").

    python -m bench.fixed [--steps 20000] [--repeats 3] [--duration 10] [--out FILE]

Every figure is the best of `--repeats` after a warm-up (compile), wall and thread CPU time, with
the 1-min load average read next to it (bench.perf.best_of); ratios compare figures of this run.

- `step_paper`: the paper controller, ns per 4-corner step: the float reference
  (`reference.step_kernel`, afsmc) against afsmc-fixed, raw (`controller.fixed_step` on int64
  raws) and with the float boundary (`fixed_sample`: quantise in, scale out), generic and
  generated (`step_gen.fixed_step` / `fixed_sample`), in njit driver loops on bench.controller's
  synthetic sensor sequence.
- `step_eq`: the shipped controller, the same for afsmc-eq (float, `force_loop.step_inner`)
  against afsmc-eq-fixed, generic (`force_loop.fixed_force_step` raw, `fixed_force_sample` with
  the boundary) and generated for formats.toml (`step_gen.fixed_force_step` / `fixed_force_sample`,
  what the controller runs), on the sensor rows (corner sensors, PL, xv) of a recorded afsmc-eq
  closed loop (iso8608:C, 20 m/s); ratios against the float step and against the generic step.
- `controller_build`: `make_controller` of afsmc-fixed, afsmc-eq-fixed and afsmc-eq, ms (what
  each `run_closed_loop` pays first: the fixed models build their integer tables; repeated, i.e. a
  memo hit, and `ms_uncached` with the memos emptied).
- `closed_loop`: `run_closed_loop` of `--duration` s on iso8608:C at 20 m/s (excitation built
  outside the timing), default gains, one core: passive, afsmc, afsmc-fixed, afsmc-eq,
  afsmc-eq-fixed (the generated step) and afsmc-eq-fixed-generic (the same with the generic step),
  in simulated s per wall s (and per CPU s), and without the controller's table build
  (`real_time_factor_no_build`: the run's wall time less `controller_build`'s). Every run but the
  first of a gain set finds its tables memoised; `real_time_factor_uncached` is the run with the
  memos emptied before it (the first run of a gain set: the tuner's, a campaign's).
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
from numba import njit

from bench.controller import drive, sensor_sequence
from bench.perf import best_of, load
from firmware_model import reference as ref
from firmware_model.fixed import step_gen
from firmware_model.fixed.controller import FixedController, fixed_sample, fixed_step, quantise_inputs
from firmware_model.fixed.force_loop import fixed_force_sample, fixed_force_step, quantise_full
from firmware_model.force_loop import step_inner

#: The closed loop of the speed target: iso8608:C at 20 m/s (bench.perf's closed-loop road).
ROAD, SPEED_MPS = "iso8608:C", 20.0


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


@njit(cache=True)
def _drive_float_force(seq, kind, ideal, gains, cfg, state, extra, law, law_state, law_scratch, fd_buf, ig, icfg,
                       gl_w, istate, hist, pos, scratch, u, diag):
    acc = 0.0
    for k in range(seq.shape[0]):
        step_inner(kind, ideal, seq[k], gains, cfg, state, extra, law, law_state, law_scratch, fd_buf, ig, icfg,
                   gl_w, istate, hist, pos, scratch, u, diag)
        acc += u[0]
    return acc


@njit(cache=True)
def _drive_force_fixed(seq, in_lsb, in_max, sfull, fc, kc, pc, gauss, seed, state, internals, ffc, fkc, fpc,
                       tw_int, tw_der, fstate, thist, tpos, fint, status, u_raw, u, diag):
    acc = 0.0
    for k in range(seq.shape[0]):
        fixed_force_sample(seq[k], in_lsb, in_max, sfull, fc, kc, pc, gauss, seed, state, internals, ffc, fkc, fpc,
                           tw_int, tw_der, fstate, thist, tpos, fint, status, u_raw, u, diag)
        acc += u[0]
    return acc


@njit(cache=True)
def _drive_force_fixed_raw(raw_seq, fc, kc, pc, gauss, seed, state, internals, ffc, fkc, fpc, tw_int, tw_der,
                           fstate, thist, tpos, fint, u_raw, status):
    acc = 0
    for k in range(raw_seq.shape[0]):
        fixed_force_step(raw_seq[k], fc, kc, pc, gauss, seed, state, internals, ffc, fkc, fpc, tw_int, tw_der,
                         fstate, thist, tpos, fint, u_raw, status)
        acc += u_raw[0]
    return acc


@njit(cache=True)
def _drive_gen_legacy(seq, in_lsb, in_max, sin, fc, kc, pc, gauss, seed, w_int, w_der, state, hist, pos, internals,
                      status, u_raw, u, diag):
    acc = 0.0
    for k in range(seq.shape[0]):
        step_gen.fixed_sample(seq[k], in_lsb, in_max, sin, fc, kc, pc, gauss, seed, w_int, w_der, state, hist, pos,
                              internals, status, u_raw, u, diag)
        acc += u[0]
    return acc


@njit(cache=True)
def _drive_gen_legacy_raw(raw_seq, fc, kc, pc, gauss, seed, w_int, w_der, state, hist, pos, u_raw, internals,
                          status):
    acc = 0
    for k in range(raw_seq.shape[0]):
        step_gen.fixed_step(raw_seq[k], fc, kc, pc, gauss, seed, w_int, w_der, state, hist, pos, u_raw, internals,
                            status)
        acc += u_raw[0]
    return acc


@njit(cache=True)
def _drive_gen_fixed(seq, in_lsb, in_max, sfull, fc, kc, pc, gauss, seed, state, internals, ffc, fkc, fpc,
                     tw_int, tw_der, fstate, thist, tpos, fint, status, u_raw, u, diag):
    acc = 0.0
    for k in range(seq.shape[0]):
        step_gen.fixed_force_sample(seq[k], in_lsb, in_max, sfull, fc, kc, pc, gauss, seed, state, internals, ffc,
                                    fkc, fpc, tw_int, tw_der, fstate, thist, tpos, fint, status, u_raw, u, diag)
        acc += u[0]
    return acc


@njit(cache=True)
def _drive_gen_raw(raw_seq, fc, kc, pc, gauss, seed, state, internals, ffc, fkc, fpc, tw_int, tw_der,
                   fstate, thist, tpos, fint, u_raw, status):
    acc = 0
    for k in range(raw_seq.shape[0]):
        step_gen.fixed_force_step(raw_seq[k], fc, kc, pc, gauss, seed, state, internals, ffc, fkc, fpc, tw_int,
                                  tw_der, fstate, thist, tpos, fint, u_raw, status)
        acc += u_raw[0]
    return acc


def _per_step(r: dict, n: int) -> dict:
    return {**r, "ns_per_step": r["wall_s"] / n * 1e9, "ns_per_step_cpu": r["cpu_s"] / n * 1e9}


def step_paper(n_steps: int, repeats: int) -> dict:
    """afsmc (float reference) against afsmc-fixed, raw and with the boundary."""
    from closedloop.registry import resolve_gains

    seq = sensor_sequence(n_steps)
    fr = ref.ReferenceController(resolve_gains("afsmc"), kind="afsmc")
    fx = FixedController(resolve_gains("afsmc-fixed"))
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
    _drive_gen_legacy(seq[:10], *a, u_raw, uf, dfx)
    _drive_gen_legacy_raw(raw[:10], *consts, *st, u_raw, internals, status)

    def run_float():
        fr.reset()
        drive(fr.kind_code, seq, *fr.kernel_args(), u, diag)

    def run_fixed():
        fx.reset()
        _drive_fixed(seq, *a, u_raw, uf, dfx)

    def run_raw():
        fx.reset()
        _drive_fixed_raw(raw, *consts, *st, u_raw, internals, status)

    def run_gen():
        fx.reset()
        _drive_gen_legacy(seq, *a, u_raw, uf, dfx)

    def run_gen_raw():
        fx.reset()
        _drive_gen_legacy_raw(raw, *consts, *st, u_raw, internals, status)

    return _interleaved({"float_afsmc": run_float, "fixed_sample": run_fixed, "fixed_step_raw": run_raw,
                         "gen_sample": run_gen, "gen_step_raw": run_gen_raw}, repeats, n_steps, "float_afsmc")


def _interleaved(runs: dict, repeats: int, n: int, float_key: str) -> dict:
    """Best of `repeats` of each run, the runs interleaved (each repeat times them all, so the ratios
    see the same machine load); ratios against the float run and of the generated against the generic."""
    best = {}
    for _ in range(repeats):
        for key, fn in runs.items():
            r = best_of(fn, 1)
            if key not in best or r["wall_s"] < best[key]["wall_s"]:
                best[key] = r
    out = {key: _per_step(r, n) for key, r in best.items()}
    out = _ratios(out, float_key, ("fixed_sample", "fixed_step_raw", "gen_sample", "gen_step_raw"))
    for gen, generic in (("gen_sample", "fixed_sample"), ("gen_step_raw", "fixed_step_raw")):
        out[f"ratio_{gen}_over_{generic}"] = out[gen]["wall_s"] / out[generic]["wall_s"]
        out[f"ratio_{gen}_over_{generic}_cpu"] = out[gen]["cpu_s"] / out[generic]["cpu_s"]
    return out


def _ratios(out: dict, float_key: str, keys=("fixed_sample", "fixed_step_raw")) -> dict:
    f = out[float_key]
    for key in keys:
        out[f"ratio_{key}_over_float"] = out[key]["wall_s"] / f["wall_s"]
        out[f"ratio_{key}_over_float_cpu"] = out[key]["cpu_s"] / f["cpu_s"]
    return out


def eq_sensor_trace(duration_s: float) -> np.ndarray:
    """(n, 4, 7) sensor rows [Z, Z', W, W', F, PL, xv] of a recorded afsmc-eq closed loop (what
    the controllers read in the timed loop; built outside any timing)."""
    from closedloop.loop import run_closed_loop
    from plant.model import X_PL, X_XV
    from plant.params import VehicleParams
    from plant.sim import make_excitation

    v = VehicleParams()
    ex = make_excitation(ROAD, None, duration_s=duration_s, speed_mps=SPEED_MPS, seed=0, vehicle=v)
    r = run_closed_loop(v, ex, "afsmc-eq")
    n = r.sensors.shape[0]
    seq = np.zeros((n, 4, 7))
    seq[:, :, :5] = r.sensors
    seq[:, :, 5] = r.x[:, X_PL:X_PL + 4]
    seq[:, :, 6] = r.x[:, X_XV:X_XV + 4]
    return np.ascontiguousarray(seq)


def step_eq(duration_s: float, repeats: int) -> dict:
    """afsmc-eq (float) against afsmc-eq-fixed, raw and with the boundary, on one recorded trace."""
    from closedloop.registry import make_controller

    seq = eq_sensor_trace(duration_s)
    n = seq.shape[0]
    fl = make_controller("afsmc-eq")
    fx = make_controller("afsmc-eq-fixed")
    fa = fl.kernel_args()
    a = fx.kernel_args()
    u, diag = np.zeros(4), np.zeros((4, ref.N_DIAG))
    u_raw, uf, dfx = np.zeros(4, dtype=np.int64), np.zeros(4), np.zeros((4, ref.N_DIAG))
    raw = np.zeros((n, 4, 7), dtype=np.int64)
    for k in range(n):
        quantise_full(seq[k], a[0], a[1], raw[k])
    step_args = a[3:]  # fc .. status, the order of fixed_force_step after sfull (less u_out)
    (fc, kc, pc, gauss, seed, state, internals, ffc, fkc, fpc, tw_int, tw_der, fstate, thist, tpos, fint,
     status) = step_args
    raw_args = (fc, kc, pc, gauss, seed, state, internals, ffc, fkc, fpc, tw_int, tw_der, fstate, thist, tpos, fint)
    _drive_float_force(seq[:10], *fa, u, diag)
    _drive_force_fixed(seq[:10], *a, u_raw, uf, dfx)
    _drive_force_fixed_raw(raw[:10], *raw_args, u_raw, status)
    _drive_gen_fixed(seq[:10], *a, u_raw, uf, dfx)
    _drive_gen_raw(raw[:10], *raw_args, u_raw, status)
    if not fx.generated:
        raise RuntimeError("afsmc-eq-fixed does not select the generated step: step_gen.py is stale")

    def run_float():
        fl.reset()
        _drive_float_force(seq, *fa, u, diag)

    def run_fixed():
        fx.reset()
        _drive_force_fixed(seq, *a, u_raw, uf, dfx)

    def run_raw():
        fx.reset()
        _drive_force_fixed_raw(raw, *raw_args, u_raw, status)

    def run_gen():
        fx.reset()
        _drive_gen_fixed(seq, *a, u_raw, uf, dfx)

    def run_gen_raw():
        fx.reset()
        _drive_gen_raw(raw, *raw_args, u_raw, status)

    return {"steps": n, **_interleaved({"float_afsmc_eq": run_float, "fixed_sample": run_fixed, "fixed_step_raw": run_raw,
                                         "gen_sample": run_gen, "gen_step_raw": run_gen_raw}, repeats, n,
                                        "float_afsmc_eq")}


def clear_table_memos() -> None:
    """Empty the table builds' memos (firmware_model/fixed/table_memo.py; a checkout without them:
    nothing to do), so the next make_controller of a fixed model builds its tables, as for a new
    gain set (formats.toml's parse, `table_memo.FILE_TABLES`, is kept: it does not change then)."""
    from firmware_model.fixed import force_tables, tables

    for memo in (getattr(tables, "TABLES_MEMO", None), getattr(force_tables, "FORCE_TABLES_MEMO", None)):
        if memo is not None:
            memo.clear()


def controller_builds(repeats: int) -> dict:
    """What run_closed_loop pays before its first sample: make_controller (the fixed models build
    their integer tables: exact constants, the GL weights, the Gaussian LUT). `ms`: a repeated
    build (the gains of the previous run: a memo hit where the tables are memoised), `ms_uncached`:
    with the memos emptied first (the first run of a gain set)."""
    from closedloop.registry import make_controller

    out = {}
    for name in ("afsmc-fixed", "afsmc-eq-fixed", "afsmc-eq"):
        make_controller(name)
        r = best_of(lambda: make_controller(name), repeats)
        c = best_of(lambda: (clear_table_memos(), make_controller(name)), repeats)
        out[name] = {**r, "ms": r["wall_s"] * 1e3, "ms_cpu": r["cpu_s"] * 1e3, "ms_uncached": c["wall_s"] * 1e3,
                     "ms_uncached_cpu": c["cpu_s"] * 1e3}
    return out


def loop_rtf(duration_s: float, repeats: int) -> dict:
    from closedloop.loop import run_closed_loop
    from closedloop.registry import resolve_gains
    from plant.params import VehicleParams
    from plant.sim import make_excitation

    v = VehicleParams()
    ex = make_excitation(ROAD, None, duration_s=duration_s, speed_mps=SPEED_MPS, seed=0, vehicle=v)
    short = make_excitation(ROAD, None, duration_s=0.05, speed_mps=SPEED_MPS, seed=0, vehicle=v)
    from closedloop.registry import make_controller

    def generic(name):
        """run_closed_loop of name with step_gen.matches forced False: the generic fixed step."""
        def run(*a, **kw):
            orig = step_gen.matches
            step_gen.matches = lambda *x, **y: False
            try:
                return run_closed_loop(*a, **kw)
            finally:
                step_gen.matches = orig
        return run

    out = {}
    cases = {"passive": "passive", "afsmc": "afsmc", "afsmc-fixed": "afsmc-fixed", "afsmc-eq": "afsmc-eq",
             "afsmc-eq-fixed": "afsmc-eq-fixed", "afsmc-eq-fixed-generic": "afsmc-eq-fixed"}
    for key, name in cases.items():
        g = resolve_gains(name, None)
        run = generic(name) if key.endswith("-generic") else run_closed_loop
        run(v, short, name, gains=g)
        make_controller(name, g)
        build = best_of(lambda: make_controller(name, g), repeats)["wall_s"]
        r = best_of(lambda: run(v, ex, name, gains=g), repeats)
        u = best_of(lambda: (clear_table_memos(), run(v, ex, name, gains=g)), repeats)
        out[key] = {**r, "real_time_factor": duration_s / r["wall_s"], "real_time_factor_cpu": duration_s / r["cpu_s"],
                    "build_s": build, "real_time_factor_no_build": duration_s / (r["wall_s"] - build),
                    "real_time_factor_uncached": duration_s / u["wall_s"],
                    "real_time_factor_uncached_cpu": duration_s / u["cpu_s"]}
    out["rtf_ratio_afsmc-eq-fixed_over_generic"] = (out["afsmc-eq-fixed"]["real_time_factor"]
                                                    / out["afsmc-eq-fixed-generic"]["real_time_factor"])
    for fixed, flt in (("afsmc-fixed", "afsmc"), ("afsmc-eq-fixed", "afsmc-eq"), ("afsmc-eq-fixed", "passive")):
        out[f"rtf_ratio_{fixed}_over_{flt}"] = out[fixed]["real_time_factor"] / out[flt]["real_time_factor"]
        out[f"rtf_ratio_{fixed}_over_{flt}_cpu"] = out[fixed]["real_time_factor_cpu"] / out[flt]["real_time_factor_cpu"]
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000, help="steps of the paper controllers' synthetic sequence")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--duration", type=float, default=10.0, help="closed-loop run (and the eq trace), s")
    ap.add_argument("--out", help="also write the JSON here")
    args = ap.parse_args(argv)
    res = {"bench": "fixed", "date": time.strftime("%Y-%m-%d %H:%M:%S"), "cpu_count": os.cpu_count(),
           "load_start": [round(x, 2) for x in os.getloadavg()], "road": ROAD, "speed_mps": SPEED_MPS,
           "step_paper": {"steps": args.steps, **step_paper(args.steps, args.repeats)},
           "step_eq": step_eq(args.duration, args.repeats),
           "controller_build": controller_builds(args.repeats),
           "closed_loop": {"duration_s": args.duration, **loop_rtf(args.duration, args.repeats)},
           "load_end": load()}
    text = json.dumps(res, indent=1)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
