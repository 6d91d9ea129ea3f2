"""Ride ratios to passive of outer laws through the inner force loop and with an ideal actuator
(issue 12, item 4; the numbers in docs/controller.md, "Inner force loop").

Roads iso8608:B/C/D at 10/20/30 m/s, with and without a braking pitch torque, 5 s, seeds
31.. (not the seeds the inner gains were picked on). Outer laws: the simple skyhook
(Fd = -c_sky Zj', c_sky = 2500 N s/m) and the AFSMC with the default (tuned, legacy) gains.

    PYTHONPATH=. python scripts/force_loop_campaign.py [--quick] [--json out.json]
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time

import numpy as np

from firmware_model.force_loop import InnerLoopConfig
from firmware_model.gains import default_inner_gains
from closedloop.force import robustness_corners, run_force_loop
from closedloop.loop import run_closed_loop
from plant.metrics import ride_metrics
from plant.params import VehicleParams
from plant.sim import make_excitation, simulate

KEYS = ("heave_acc_wk_rms", "heave_acc_rms", "pitch_acc_rms", "roll_acc_rms", "tyre_load_rms_ratio")
SHORT = ("Wk", "heave", "pitch", "roll", "tyre")
C_SKY = 2500.0


def ratios(v, res, passive):
    a, b = ride_metrics(res, v), ride_metrics(passive, v)
    out = {k: a[k] / b[k] for k in KEYS}
    out["travel_m"] = a["susp_travel_max"]
    out["hf"] = float("nan")
    return out


def hf_share(u):
    spec = np.abs(np.fft.rfft(u - u.mean(axis=0), axis=0)) ** 2
    f = np.fft.rfftfreq(u.shape[0], 1e-3)
    return float(spec[f > 50.0].sum() / spec.sum())


def scenarios(quick):
    roads = ("iso8608:B", "iso8608:C", "iso8608:D")
    speeds = (10.0, 20.0, 30.0)
    torques = (None, "braking")
    out = []
    for i, (road, speed, tq) in enumerate(itertools.product(roads, speeds, torques)):
        if quick and (speed != 20.0 or road == "iso8608:B"):
            continue
        out.append((road, speed, tq, 31 + i))
    return out


def run(v, ex, outer, mode, **kw):
    kw = dict(kw)
    if outer == "sky-simple":
        kw["c_sky_ns_per_m"] = C_SKY
    if mode == "legacy":
        return run_closed_loop(v, ex, outer)
    return run_force_loop(v, ex, outer, actuator="ideal" if mode == "ideal" else "hydraulic", **kw)


def summarise(rows):
    a = {k: np.array([r[k] for r in rows]) for k in rows[0]}
    return {k: (float(np.mean(x)), float(np.max(x))) for k, x in a.items()}


def fmt(s):
    cells = [f"{s[k][0]:.3f} / {s[k][1]:.3f}" for k in KEYS] + [f"{s['travel_m'][1]:.3f}"]
    if "hf" in s:
        cells.append(f"{s['hf'][1]:.3f}")
    if "sat" in s:
        cells.append(f"{s['sat'][1]:.3f}")
    return " | ".join(cells)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json")
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--no-corners", action="store_true")
    args = ap.parse_args(argv)
    v0 = VehicleParams()
    corners = [("nominal", v0)] + ([] if args.no_corners else robustness_corners(v0))
    table = {}
    t0 = time.time()
    noise = {"Z": 1e-4, "Zd": 2e-3, "W": 1e-4, "Wd": 5e-3, "F": 10.0, "PL": 3e4, "xv": 2e-6}
    # a one-sample sensor delay needs the loop told: predict 1.5 samples, spool gain 5 (measured)
    delayed = dict(sensor_delay=True, inner_config=InnerLoopConfig(predict_samples=1.5),
                   inner_gains=default_inner_gains()[0].to_tuple()[:1] + (5.0,) + default_inner_gains()[0].to_tuple()[2:])
    extra = {"noise": dict(sensor_noise=noise), "delay": delayed, "noise+delay": dict(delayed, sensor_noise=noise)}
    for road, speed, tq, seed in scenarios(args.quick):
        for cname, v in corners:
            ex = make_excitation(road, tq, duration_s=args.duration, speed_mps=speed, seed=seed, vehicle=v)
            passive = simulate(v, ex)
            for outer in ("sky-simple", "afsmc"):
                modes = ("force-loop", "ideal") + (("legacy",) if cname == "nominal" and outer == "afsmc" else ())
                for mode in modes:
                    if mode == "ideal" and not (cname == "nominal" or cname.startswith("body")):
                        continue  # the ideal actuator has no actuator parameters to be wrong about
                    res = run(v, ex, outer, mode)
                    r = ratios(v, res, passive)
                    if mode != "ideal":
                        r["hf"] = hf_share(res.u)
                        r["sat"] = float(np.mean(np.abs(res.u) >= 10.0 - 1e-9))
                    table.setdefault((outer, mode, cname), []).append(r)
                if cname == "nominal":
                    for tag, kw in extra.items():
                        res = run(v, ex, outer, "force-loop", **kw)
                        r = ratios(v, res, passive)
                        r["hf"] = hf_share(res.u)
                        r["sat"] = float(np.mean(np.abs(res.u) >= 10.0 - 1e-9))
                        table.setdefault((outer, tag, cname), []).append(r)
            r0 = ratios(v, run_force_loop(v, ex, "zero"), passive)
            table.setdefault(("zero", "force-loop", cname), []).append(r0)
        print(f"# {road} {speed} {tq} done at {time.time() - t0:.0f} s", file=sys.stderr, flush=True)
    print("| outer | actuator | plant | " + " | ".join(f"{s} mean / max" for s in SHORT) + " | travel max m | hf>50Hz max | sat max |")
    print("|---" * 11 + "|")
    out = {}
    for (outer, mode, cname), rows in table.items():
        s = summarise(rows)
        out[f"{outer}|{mode}|{cname}"] = s
        print(f"| {outer} | {mode} | {cname} | {fmt(s)} |")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()
