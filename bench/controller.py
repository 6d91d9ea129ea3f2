"""Cost of one 4-corner controller sample (`python -m bench.controller`), printed as JSON.

Times `reference.step_kernel` inside an njit driver loop (what the fused closed loop pays, no Python
overhead) for afsmc, smc and the 625-rule brute-force afsmc; then the memory length L sweep used
to choose the default: ns per step and the measured GL truncation error (relative error of the
bounded-memory frequency response against the infinite-memory GL one, docs/controller.md).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from numba import njit

from firmware_model import reference as ref
from firmware_model.config import ControllerConfig
from firmware_model.fractional import binomial_weights
from firmware_model.gains import default_gains


@njit(cache=True)
def drive(kind, sensors_seq, gains, cfg, gl_w, state, hist, pos, u, diag):
    acc = 0.0
    for k in range(sensors_seq.shape[0]):
        ref.step_kernel(kind, sensors_seq[k], gains, cfg, gl_w, state, hist, pos, u, diag)
        acc += u[0]
    return acc


def sensor_sequence(n: int, seed: int = 0) -> np.ndarray:
    """Plausible corner signals: body 1.2 Hz, wheel 11 Hz, noise; force about 500 N."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 1e-3
    seq = np.zeros((n, 4, 5))
    for c in range(4):
        ph = rng.uniform(0, 2 * np.pi, 3)
        w1, w2 = 2 * np.pi * 1.2, 2 * np.pi * 11.0
        seq[:, c, 0] = 0.02 * np.sin(w1 * t + ph[0])
        seq[:, c, 1] = 0.02 * w1 * np.cos(w1 * t + ph[0])
        seq[:, c, 2] = 0.01 * np.sin(w2 * t + ph[1])
        seq[:, c, 3] = 0.01 * w2 * np.cos(w2 * t + ph[1])
        seq[:, c, 4] = 500.0 * np.sin(w1 * t + ph[2]) + rng.normal(0, 5.0, n)
    return seq


def time_kind(kind: str, memory_len: int, n_steps: int, repeats: int) -> float:
    """Best-of-`repeats` ns per 4-corner step."""
    gains = default_gains("smc" if kind == "smc" else "afsmc")
    ctrl = ref.ReferenceController(gains, kind=kind, config=ControllerConfig(memory_len=memory_len))
    seq = sensor_sequence(n_steps)
    u = np.zeros(4)
    diag = np.zeros((4, ref.N_DIAG))
    drive(ctrl.kind_code, seq[:10], *ctrl.kernel_args(), u, diag)  # compile / warm
    best = np.inf
    for _ in range(repeats):
        ctrl.reset()
        t0 = time.perf_counter()
        drive(ctrl.kind_code, seq, *ctrl.kernel_args(), u, diag)
        best = min(best, time.perf_counter() - t0)
    return best / n_steps * 1e9


def truncation_error(order: float, memory_len: int, freq_hz: float, h_s: float = 1e-3) -> float:
    """|H_L - H_inf| / |H_inf| at freq_hz; H_inf = ((1 - z) / h)^a is the full-memory GL."""
    z = np.exp(-1j * 2 * np.pi * freq_hz * h_s)
    w = binomial_weights(order, memory_len) * h_s ** (-order)
    h_l = np.sum(w * z ** np.arange(memory_len))
    h_inf = ((1 - z) / h_s) ** order
    return float(abs(h_l - h_inf) / abs(h_inf))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--sweep", type=int, nargs="*", default=[64, 128, 256, 512, 1024, 2048, 4096])
    args = ap.parse_args(argv)
    default_l = ControllerConfig().memory_len
    ns = {k: time_kind(k, default_l, args.steps, args.repeats) for k in ("afsmc", "smc", "afsmc-brute", "passive")}
    sweep = []
    for n_mem in args.sweep:
        ns_step = time_kind("afsmc", n_mem, args.steps // 2, args.repeats)
        row = {"L": n_mem, "memory_s": n_mem * 1e-3, "afsmc_ns_per_step": ns_step}
        for order in (-0.88, -0.47, 0.3, 0.75, 0.97):
            for f in (1.0, 11.0):
                row[f"rel_err_a{order:+.2f}_{f:g}Hz"] = truncation_error(order, n_mem, f)
        sweep.append(row)
    print(json.dumps({
        "memory_len": default_l,
        "ns_per_step": ns,
        "brute_over_factorised": ns["afsmc-brute"] / ns["afsmc"],
        "memory_sweep": sweep,
    }, indent=2))


if __name__ == "__main__":
    main()
