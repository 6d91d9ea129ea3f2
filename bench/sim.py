"""Plant speed: real-time factor, ns per RK4 sub-step, batch throughput, and the plain-Python plant.

    python -m bench.sim [--repeat 5] [--python-span 0.2] [--batch 8]

Prints one JSON object. Everything is measured in this run, after a warm-up (compilation), as
the best of `--repeat` timings. Wall-clock and thread CPU time are both reported: the machine is
shared, and CPU time is the part another process's load does not inflate (it still pays for
cache pollution). Ratios compare numbers taken in this same run.

- `passive`, `actuated`: `plant.sim.simulate` of a 10 s full-car run at 1 ms samples and 0.1 ms
  RK4 sub-steps on one core (sine roads, a 1 kHz piecewise-constant valve command when actuated),
  outputs recorded every sample. Real-time factor = simulated s / wall s.
- `kernel`: the same sub-steps through `model.advance` alone (no per-sample outputs).
- `batch`: `simulate_batch` of `--batch` such runs on all cores (numba prange), in simulated s
  per wall s, and against the same runs one after another.
- `python_rk4`: the same model written the plain way (a numpy right-hand side, a Python RK4 loop
  at the same 0.1 ms step), timed on `--python-span` s and scaled to 10 s (it is linear in the
  step count); `scipy_rk45`: `solve_ivp(RK45, max_step=0.1 ms)` with that right-hand side on the
  same span, also scaled. The ratios are their wall time over the numba run's.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time

import numpy as np
from numba import get_num_threads, njit

from plant import model
from plant.params import VehicleParams
from plant.sim import Excitation, simulate, simulate_batch

DT_SUB = 1e-4
DT = 1e-3
DURATION = 10.0


def excitation(duration: float, seed: int = 0) -> Excitation:
    t = Excitation.grid(duration, DT_SUB)
    rng = np.random.default_rng(seed)
    f = rng.uniform(0.8, 3.0, size=4)
    amp = rng.uniform(0.005, 0.02, size=4)
    w = 2 * np.pi * f
    road = amp * np.sin(w * t[:, None])
    rate = amp * w * np.cos(w * t[:, None])
    torque = np.stack([300.0 * np.sin(2 * np.pi * 0.5 * t), 600.0 * np.sin(2 * np.pi * 0.3 * t)], axis=1)
    return Excitation(DT_SUB, road, rate, torque)


def valve(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    k = np.arange(n)[:, None] * DT
    return 0.5 * np.sin(2 * np.pi * 2.0 * k + np.arange(4)) + 0.1 * rng.normal(size=(n, 4))


def best_of(fn, repeat: int) -> tuple[float, float]:
    """(best wall s, best thread-CPU s) of `repeat` calls."""
    wall, cpu = math.inf, math.inf
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.thread_time()
        fn()
        cpu = min(cpu, time.thread_time() - c0)
        wall = min(wall, time.perf_counter() - w0)
    return wall, cpu


def run_entry(wall: float, cpu: float, simulated_s: float, n_sub: int) -> dict:
    return {
        "wall_s": wall,
        "cpu_s": cpu,
        "real_time_factor": simulated_s / wall,
        "real_time_factor_cpu": simulated_s / cpu,
        "ns_per_substep": wall / n_sub * 1e9,
        "ns_per_substep_cpu": cpu / n_sub * 1e9,
    }


@njit(cache=True)
def _advance_only(x, u, road, rate, torque, p, actuated, n_sub, work):
    for k in range(u.shape[0]):
        st = model.advance(x, u[k], road, rate, torque, 2 * n_sub * k, n_sub, p, actuated, DT_SUB, work)
        if st != 0:
            return st
    return 0


# ---------------------------------------------------------------- the plant written plainly
class PlainPlant:
    """MODEL.md section 1 with numpy, as one would write it without numba."""

    def __init__(self, v: VehicleParams):
        h = 0.5 * v.track_width_m
        a, b = v.cg_to_front_m, v.cg_to_rear_m
        self.T = np.array([[1.0, -h, a], [1.0, h, a], [1.0, h, -b], [1.0, -h, -b]])
        self.minv = 1.0 / np.array([v.sprung_mass_kg, v.roll_inertia_kgm2, v.pitch_inertia_kgm2])
        self.ks = v.corner_values(v.spring_front_n_per_m, v.spring_rear_n_per_m)
        self.cs = v.corner_values(v.damper_front_ns_per_m, v.damper_rear_ns_per_m)
        self.mu = v.corner_values(v.unsprung_front_kg, v.unsprung_rear_kg)
        self.v = v

    def rhs(self, x, u, r, rd, tq, actuated):
        v = self.v
        q, w, qd, wd, pl, xv = x[0:3], x[3:7], x[7:10], x[10:14], x[14:18], x[18:22]
        dl = self.T @ q - w
        dv = self.T @ qd - wd
        fk = self.ks * dl * (1.0 + v.nonlinearity * dl * dl)
        fc = self.cs * dv * (1.0 + v.nonlinearity * np.abs(dv))
        dx = np.zeros(22)
        if actuated:
            s = np.clip(dv / v.friction_smoothing_mps, -1.0, 1.0)
            F = v.piston_area_m2 * pl - v.friction_n * np.sin(0.5 * np.pi * s)
            rad = np.maximum(v.supply_pressure_pa - np.sign(xv) * pl, 0.0)
            dx[14:18] = -v.oil_sigma * v.piston_area_m2 * dv - v.leak_beta_per_s * pl + v.flow_gamma * xv * np.sqrt(rad)
            dx[18:22] = (v.valve_gain_m_per_v * u - xv) / v.valve_tau_s
        else:
            F = 0.0
        fs = F - fk - fc
        dx[0:3] = qd
        dx[3:7] = wd
        dx[7:10] = self.minv * (self.T.T @ fs + np.array([0.0, tq[0], tq[1]]))
        dx[10:14] = (-v.tyre_stiffness_n_per_m * (w - r) - v.tyre_damping_ns_per_m * (wd - rd) - fs) / self.mu
        return dx

    def rk4(self, exc: Excitation, u: np.ndarray, n_steps: int, actuated: bool) -> np.ndarray:
        x = np.zeros(22)
        h = exc.dt_sub_s
        n_sub = int(round(DT / h))
        for i in range(n_steps):
            k = 2 * i
            uk = u[i // n_sub]
            r, rd, tq = exc.road_m, exc.road_rate_mps, exc.torque_nm
            k1 = self.rhs(x, uk, r[k], rd[k], tq[k], actuated)
            k2 = self.rhs(x + 0.5 * h * k1, uk, r[k + 1], rd[k + 1], tq[k + 1], actuated)
            k3 = self.rhs(x + 0.5 * h * k2, uk, r[k + 1], rd[k + 1], tq[k + 1], actuated)
            k4 = self.rhs(x + h * k3, uk, r[k + 2], rd[k + 2], tq[k + 2], actuated)
            x = x + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return x


def scipy_rk45(plant: PlainPlant, exc: Excitation, u: np.ndarray, span: float, actuated: bool):
    from scipy.integrate import solve_ivp

    t_tab = exc.time_s()

    def f(t, x):
        k = min(int(round(t / (0.5 * DT_SUB))), t_tab.size - 1)
        return plant.rhs(x, u[min(int(t / DT), u.shape[0] - 1)], exc.road_m[k], exc.road_rate_mps[k], exc.torque_nm[k], actuated)

    return solve_ivp(f, (0.0, span), np.zeros(22), method="RK45", max_step=DT_SUB)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=15)
    ap.add_argument("--python-span", type=float, default=0.2, help="seconds simulated by the plain-Python versions")
    ap.add_argument("--batch", type=int, default=8, help="runs in the batch measurement")
    args = ap.parse_args(argv)

    v = VehicleParams()
    n = int(round(DURATION / DT))
    n_sub_total = int(round(DURATION / DT_SUB))
    exc = excitation(DURATION)
    u = valve(n)
    out: dict = {
        "machine": {
            "cpus": os.cpu_count(),
            "numba_threads": get_num_threads(),
            "loadavg_1min_before": os.getloadavg()[0],
        },
        "duration_s": DURATION,
        "dt_s": DT,
        "dt_sub_s": DT_SUB,
        "repeat": args.repeat,
    }

    # warm-up: compile (or load) every kernel used below
    simulate(v, excitation(0.01))
    simulate(v, excitation(0.01), u_v=valve(10))
    p = v.to_array()
    work = model.new_work()
    _advance_only(np.zeros(22), u[:1], exc.road_m, exc.road_rate_mps, exc.torque_nm, p, True, 10, work)
    simulate_batch([v, v], [excitation(0.01, 1), excitation(0.01, 2)])

    res = {}
    for name, kw in (("passive", {}), ("actuated", {"u_v": u})):
        wall, cpu = best_of(lambda: simulate(v, exc, **kw), args.repeat)
        out[name] = run_entry(wall, cpu, DURATION, n_sub_total)
        res[name] = simulate(v, exc, **kw)
    out["kernel"] = {}
    for name, actuated in (("passive", False), ("actuated", True)):
        uu = u if actuated else np.zeros_like(u)

        def go():
            _advance_only(np.zeros(22), uu, exc.road_m, exc.road_rate_mps, exc.torque_nm, p, actuated, 10, work)

        wall, cpu = best_of(go, args.repeat)
        out["kernel"][name] = {"ns_per_substep": wall / n_sub_total * 1e9, "ns_per_substep_cpu": cpu / n_sub_total * 1e9}

    # batch over all cores
    r = args.batch
    excs = [excitation(DURATION, seed=s) for s in range(r)]
    vehicles = [v] * r
    def timed(fn):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        return time.perf_counter() - w0, time.process_time() - c0

    reps = max(3, args.repeat // 3)
    batch_t = min((timed(lambda: simulate_batch(vehicles, excs)) for _ in range(reps)), key=lambda wc: wc[0])
    serial_t = min((timed(lambda: [simulate(vv, e) for vv, e in zip(vehicles, excs)]) for _ in range(reps)), key=lambda wc: wc[0])
    out["batch"] = {
        "runs": r,
        "kind": "passive",
        "simulated_s": r * DURATION,
        "wall_s": batch_t[0],
        "process_cpu_s": batch_t[1],  # all threads: equal to serial's when the batch adds no work
        "sim_s_per_wall_s": r * DURATION / batch_t[0],
        "same_runs_serial_wall_s": serial_t[0],
        "same_runs_serial_process_cpu_s": serial_t[1],
        "speedup_vs_serial": serial_t[0] / batch_t[0],
    }

    # the plain way, on a shorter span, scaled to 10 s
    span = args.python_span
    steps = int(round(span / DT_SUB))
    plain = PlainPlant(v)
    out["python_rk4"] = {"span_s": span, "scaled_to_s": DURATION, "note": "timed on span_s, scaled linearly in steps"}
    for name, actuated in (("passive", False), ("actuated", True)):
        uu = u if actuated else np.zeros_like(u)
        wall, cpu = best_of(lambda: plain.rk4(exc, uu, steps, actuated), 2)
        x_plain = plain.rk4(exc, uu, steps, actuated)
        x_numba = res[name].x[int(round(span / DT))]
        scale = DURATION / span
        out["python_rk4"][name] = {
            "wall_s_scaled": wall * scale,
            "cpu_s_scaled": cpu * scale,
            "ratio_vs_numba": wall * scale / out[name]["wall_s"],
            "ratio_vs_numba_cpu": cpu * scale / out[name]["cpu_s"],
            # the plain loop takes every 0.1 ms sub-step, the kernel pairs the smooth ones into 0.2 ms
            # steps (plant.model, issue 15): agreement to RK4's own error (~1e-8 here, not round-off)
            # says it is the same plant
            "max_rel_diff_vs_numba": float(np.max(np.abs(x_plain - x_numba)) / max(np.max(np.abs(x_numba)), 1e-300)),
        }
    out["scipy_rk45"] = {"span_s": span, "max_step_s": DT_SUB, "rtol": 1e-3, "scaled_to_s": DURATION}
    for name, actuated in (("passive", False), ("actuated", True)):
        uu = u if actuated else np.zeros_like(u)
        sol_box = []
        wall, cpu = best_of(lambda: sol_box.append(scipy_rk45(plain, exc, uu, span, actuated)), 2)
        scale = DURATION / span
        out["scipy_rk45"][name] = {
            "nfev": int(sol_box[-1].nfev),
            "wall_s_scaled": wall * scale,
            "cpu_s_scaled": cpu * scale,
            "ratio_vs_numba": wall * scale / out[name]["wall_s"],
            "ratio_vs_numba_cpu": cpu * scale / out[name]["cpu_s"],
        }

    out["targets"] = {
        "real_time_factor_one_core": 1000,
        "ratio_vs_scipy": 200,
        "met": {
            "passive_rtf": out["passive"]["real_time_factor"] >= 1000,
            "actuated_rtf": out["actuated"]["real_time_factor"] >= 1000,
            "scipy_ratio_passive": out["scipy_rk45"]["passive"]["ratio_vs_numba"] >= 200,
            "scipy_ratio_actuated": out["scipy_rk45"]["actuated"]["ratio_vs_numba"] >= 200,
        },
    }
    out["machine"]["loadavg_1min_after"] = os.getloadavg()[0]
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
