"""Fixed vs float inner force loop (issue 13): afsmc-force-fixed against afsmc-force with the default
gains (gains/afsmc_force.json), and the range analysis of the new signals.

    python scripts/fixed_force_campaign.py compare [--duration 5]   # ISO 8608 B-D x 10/20/30 m/s x torques
    python scripts/fixed_force_campaign.py ranges  [--duration 5]   # peaks per signal, nominal + robustness corners
    python scripts/fixed_force_campaign.py eq-corners [--duration 4]  # afsmc-eq-fixed vs afsmc-eq at the corners

`compare` prints, per run, the relative difference of every comfort metric and cost1, the max
|u_fixed - u_float| over every sample and corner, and the saturation counts; `ranges` steps the
integer controller through the closed loop and records max |raw| of each inner-loop signal, with
its margin to the format's limit in bits. `eq-corners` runs afsmc-eq-fixed against afsmc-eq (default
gains gains/afsmc_eq.json, the controllers' nominal model) on the nominal car and the 18 robustness
corners (iso8608:D 30 m/s with braking + cornering): per plant the fixed/float ratio of every
comfort metric and cost1, max |u_fixed - u_float|, every saturation / guard counter of the integer
model against the float design's own clamps on the same run (u at u_max, Fd at fd_max, kff at its
bounds), and the peaks of stage E's signals with their margins (a second, stepwise run).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np

COMFORT = ("heave_wk_rms", "pitch_w_rms", "roll_w_rms", "tyre_load_rms_n", "travel_max_m")
ROADS = ("iso8608:B", "iso8608:C", "iso8608:D")
SPEEDS = (10.0, 20.0, 30.0)
TORQUES = (None, "braking:0.5:2.0:0.2:2.0+cornering:0.4:6.0:0.2:2.0")


def compare(duration_s: float) -> list[dict]:
    from closedloop.loop import run_closed_loop, run_controller
    from closedloop.registry import make_controller
    from firmware_model.force_loop import FD_XVREF
    from plant.comfort import comfort_metrics
    from plant.metrics import costs
    from plant.params import VehicleParams
    from plant.sim import make_excitation

    v = VehicleParams()
    rows = []
    for ir, road in enumerate(ROADS):
        for speed in SPEEDS:
            for it, torque in enumerate(TORQUES):
                seed = 500 + 10 * ir + int(speed) // 10 + 100 * it
                ex = make_excitation(road, torque, duration_s=duration_s, speed_mps=speed, seed=seed, vehicle=v)
                a = run_closed_loop(v, ex, "afsmc-force")
                ctrl = make_controller("afsmc-force-fixed")
                b = run_controller(v, ex, ctrl, "afsmc-force-fixed")
                ma, mb = comfort_metrics(a, v), comfort_metrics(b, v)
                rel = {k: mb[k] / ma[k] - 1.0 for k in COMFORT}
                rel["cost1"] = costs(b.Z, b.Z_dd, b.W)["cost1"] / costs(a.Z, a.Z_dd, a.W)["cost1"] - 1.0
                du = np.abs(a.u - b.u)
                k_worst = int(np.argmax(du.max(axis=1)))
                rows.append({
                    "road": road, "speed": speed, "torque": "none" if torque is None else "braking+cornering",
                    "seed": seed, "rel": rel, "du_max_v": float(du.max()), "du_rms_v": float(np.sqrt(np.mean(du ** 2))),
                    "du_worst_t_s": k_worst * 1e-3, "u_float_at_worst": a.u[k_worst].tolist(),
                    "float_u_sat": float(np.mean(np.abs(a.u) >= 10.0 - 1e-9)),
                    "fixed_u_sat": float(np.mean(np.abs(b.u) >= 10.0 - 1e-9)),
                    "float_xv_sat": float(np.mean(np.abs(a.diag[:, :, FD_XVREF]) >= 0.01 - 1e-12)),
                    "saturations": ctrl.saturations, "flags": ctrl.flags,
                })
                r = rows[-1]
                print(f"{road} {speed:4.0f} {r['torque']:17s} " + " ".join(f"{k}={x:+.2e}" for k, x in rel.items())
                      + f" du_max={r['du_max_v']:.4f} V flags={r['flags']} sat(u) float/fixed "
                      f"{r['float_u_sat']:.4f}/{r['fixed_u_sat']:.4f}", flush=True)
    worst = {k: max(abs(r["rel"][k]) for r in rows) for k in rows[0]["rel"]}
    print("max |rel diff|:", json.dumps({k: f"{x:.3e}" for k, x in worst.items()}))
    print(f"max |du| = {max(r['du_max_v'] for r in rows):.4f} V")
    return rows


def ranges(duration_s: float) -> dict:
    """Peaks of every inner-loop signal (raw and value) over the nominal car and the robustness
    corners, on two roads (the smallest and the largest signals)."""
    from closedloop.force import robustness_corners
    from closedloop.stepper import PlantStepper
    from firmware_model.fixed.force_loop import FixedForceController
    from firmware_model.fixed.force_tables import FI_FMT, FI_NAMES, FFMT_NAMES
    from firmware_model.gains import GAINS_DIR, load_gains
    from plant.model import X_PL, X_XV
    from plant.params import VehicleParams
    from plant.sim import make_excitation

    gains = load_gains(GAINS_DIR / "afsmc_force.json")
    ctrl = FixedForceController(gains)
    table = ctrl.tables.table
    peak = np.zeros(len(FI_NAMES))
    lo = np.full(len(FI_NAMES), np.inf)  # smallest positive value seen (dvms_f, inv_ms: the low end matters)
    sat_total: dict[str, int] = {}
    plants = [("nominal", VehicleParams())] + robustness_corners(VehicleParams())
    roads = (("iso8608:D", 30.0, TORQUES[1]), ("iso8608:B", 10.0, None))
    full = np.zeros((4, 7))
    for name, v in plants:
        for road, speed, torque in roads:
            ex = make_excitation(road, torque, duration_s=duration_s, speed_mps=speed, seed=77, vehicle=v)
            ctrl.reset()
            plant = PlantStepper(v, ex, actuated=True)
            while not plant.done:
                full[:, :5] = plant.sensors()
                full[:, 5] = plant.x[X_PL:X_PL + 4]
                full[:, 6] = plant.x[X_XV:X_XV + 4]
                u = ctrl.step(full)
                fi = np.abs(ctrl.inner_internals).max(axis=0)
                np.maximum(peak, fi, out=peak)
                pos = np.abs(ctrl.inner_internals).astype(float)
                pos[pos == 0] = np.inf
                np.minimum(lo, pos.min(axis=0), out=lo)
                plant.step(u)
            for k, n in ctrl.saturations.items():
                sat_total[k] = sat_total.get(k, 0) + n
            assert not (ctrl.status[0] & 0b111100), (name, road, ctrl.flags)
            print(f"{name:28s} {road} sat={ {k: n for k, n in ctrl.saturations.items() if n} }", flush=True)
    out = {}
    for j, n in enumerate(FI_NAMES):
        fi = FI_FMT[j]
        if fi is None:
            continue
        f = table[FFMT_NAMES[fi]]
        lim = max(-f.min_raw, f.max_raw)
        margin = math.log2(lim / peak[j]) if peak[j] > 0 else math.inf
        out[n] = {"format": f.short, "peak": float(peak[j]) * 2.0 ** -f.frac_bits, "limit": f.max_value,
                  "margin_bits": margin, "min_nonzero": float(lo[j]) * 2.0 ** -f.frac_bits if np.isfinite(lo[j]) else 0.0}
        print(f"{n:10s} {f.short:9s} peak {out[n]['peak']:.6g} limit {f.max_value:.6g} margin {margin:.2f} bits "
              f"min|x|>0 {out[n]['min_nonzero']:.3g}")
    print("saturation counts over all runs:", sat_total)
    return {"signals": out, "saturations": sat_total}


def eq_corner_case(v, duration_s: float, seed: int = 77, road: str = "iso8608:D", speed: float = 30.0,
                   torque=TORQUES[1], peaks: bool = True) -> dict:
    """afsmc-eq-fixed vs afsmc-eq on plant `v` (one road): ratios, command difference, the fixed
    model's counters, the float design's clamp counts, stage E's peaks (stepwise, if `peaks`)."""
    from closedloop.loop import run_closed_loop, run_controller
    from closedloop.registry import make_controller
    from closedloop.stepper import PlantStepper
    from firmware_model.force_loop import FD_FD, FD_KFF, FD_XVREF, InnerLoopConfig
    from firmware_model.fixed.force_tables import FI_FMT, FI_NAMES, FFMT_NAMES
    from plant.comfort import comfort_metrics
    from plant.metrics import costs
    from plant.model import X_PL, X_XV
    from plant.sim import make_excitation

    ex = make_excitation(road, torque, duration_s=duration_s, speed_mps=speed, seed=seed, vehicle=v)
    a = run_closed_loop(v, ex, "afsmc-eq")
    ctrl = make_controller("afsmc-eq-fixed")
    b = run_controller(v, ex, ctrl, "afsmc-eq-fixed")
    ma, mb = comfort_metrics(a, v), comfort_metrics(b, v)
    ratio = {k: mb[k] / ma[k] for k in COMFORT}
    ratio["cost1"] = costs(b.Z, b.Z_dd, b.W)["cost1"] / costs(a.Z, a.Z_dd, a.W)["cost1"]
    ic = InnerLoopConfig()  # the controllers' nominal model: its clamps are the float design's
    fd_max, xv_max = ic.fd_max_frac * ic.piston_area_m2 * ic.supply_pressure_pa, ic.valve_gain_m_per_v * ic.u_max_v
    eps = 1e-9
    float_clamps = {  # corner-samples where the float design sits on its clamp
        "u": int(np.sum(np.abs(a.u) >= ic.u_max_v * (1 - eps))),
        "fd_max": int(np.sum(np.abs(a.diag[:, :, FD_FD]) >= fd_max * (1 - eps))),
        "xv": int(np.sum(np.abs(a.diag[:, :, FD_XVREF]) >= xv_max * (1 - eps))),
        "kff": int(np.sum((a.diag[:, :, FD_KFF] <= ic.kff_min + eps) | (a.diag[:, :, FD_KFF] >= ic.kff_max - eps))),
    }
    fixed_u_sat = int(np.sum(np.abs(b.u) >= ic.u_max_v * (1 - eps)))
    out = {"ratio": ratio, "du_max_v": float(np.max(np.abs(a.u - b.u))),
           "du_rms_v": float(np.sqrt(np.mean((a.u - b.u) ** 2))), "fixed_counters": dict(ctrl.saturations),
           "flags": ctrl.flags, "status_18_19": [int(ctrl.status[18]), int(ctrl.status[19])],
           "float_clamps": float_clamps, "fixed_u_at_max": fixed_u_sat, "samples": int(a.u.shape[0] * 4)}
    k_w, c_w = np.unravel_index(int(np.argmax(np.abs(a.u - b.u))), a.u.shape)
    out["worst"] = {"t_s": float(k_w * 1e-3), "corner": int(c_w), "u_float": float(a.u[k_w, c_w]),
                    "u_fixed": float(b.u[k_w, c_w]), "pl_float_over_psup": float(a.x[k_w, X_PL + c_w] / ic.supply_pressure_pa)}
    if peaks:  # the same controller stepped through the plant: stage E's signals each sample
        from firmware_model.fixed.force_tables import FI_QV, FI_RAD, FP_RAD_MIN

        cols = [j for j, n in enumerate(FI_NAMES) if n.startswith("eq_") or n in ("fd_c", "u")]
        peak = np.zeros(len(FI_NAMES))
        ctrl.reset()
        plant = PlantStepper(v, ex, actuated=True)
        full = np.zeros((4, 7))
        rad_min_raw = int(ctrl.tables.fpc[FP_RAD_MIN])
        both = only_fixed = only_float = 0  # radicand floor: fixed model vs float design (same sample)
        u_step, rad_fixed = [], []
        k = 0
        while not plant.done:
            full[:, :5] = plant.sensors()
            full[:, 5] = plant.x[X_PL:X_PL + 4]
            full[:, 6] = plant.x[X_XV:X_XV + 4]
            u = ctrl.step(full)
            fint = ctrl.inner_internals
            np.maximum(peak, np.abs(fint).max(axis=0), out=peak)
            # the float design's radicand at this sample: its own PL (the float run), the flow's sign
            # from the fixed model (the float loop does not record q; the two agree to ~1e-4)
            fixed_floor = fint[:, FI_RAD] == rad_min_raw
            rad_float = 1.0 - np.sign(fint[:, FI_QV]) * a.x[k, X_PL:X_PL + 4] / ic.supply_pressure_pa
            float_floor = (rad_float < ic.radicand_min_frac) & (fint[:, FI_QV] != 0)
            both += int(np.sum(fixed_floor & float_floor))
            only_fixed += int(np.sum(fixed_floor & ~float_floor))
            only_float += int(np.sum(float_floor & ~fixed_floor))
            u_step.append(u)
            rad_fixed.append(fint[:, FI_RAD] * 2.0 ** -ctrl.tables.table["rad"].frac_bits)
            plant.step(u)
            k += 1
        out["rad_floor"] = {"both": both, "fixed_only": only_fixed, "float_only": only_float}
        out["stepwise_equals_fused"] = bool(np.array_equal(np.array(u_step), b.u))
        out["worst"]["rad_fixed"] = float(rad_fixed[k_w][c_w])
        t = ctrl.tables.table
        out["peaks"] = {}
        for j in cols:
            f = t[FFMT_NAMES[FI_FMT[j]]]
            lim = max(-f.min_raw, f.max_raw)
            out["peaks"][FI_NAMES[j]] = {"format": f.short, "peak": float(peak[j]) * 2.0 ** -f.frac_bits,
                                         "margin_bits": math.log2(lim / peak[j]) if peak[j] > 0 else math.inf}
        out["stepwise_counters"] = dict(ctrl.saturations)
    return out


def eq_corners(duration_s: float, peaks: bool = True) -> list[dict]:
    from closedloop.force import robustness_corners
    from plant.params import VehicleParams

    rows = []
    for name, v in [("nominal", VehicleParams())] + robustness_corners(VehicleParams()):
        t0 = time.time()
        r = eq_corner_case(v, duration_s, peaks=peaks)
        r["plant"] = name
        rows.append(r)
        sat = {k: n for k, n in r["fixed_counters"].items() if n}
        worst = max(abs(x - 1.0) for x in r["ratio"].values())
        print(f"{name:24s} max|ratio-1| {worst:.2e} du_max {r['du_max_v']:.4f} V flags {r['flags']} "
              f"eq(18,19) {r['status_18_19']} fixed {sat} float {r['float_clamps']} fixed_u@max {r['fixed_u_at_max']} "
              f"({time.time() - t0:.1f} s)", flush=True)
        print(f"   worst du: {r['worst']}" + (f" rad floor {r['rad_floor']} stepwise==fused {r['stepwise_equals_fused']}"
                                              if peaks else ""), flush=True)
        if peaks:
            print("   peaks: " + ", ".join(f"{k} {p['peak']:.4g} ({p['margin_bits']:.2f} b)" for k, p in r["peaks"].items()),
                  flush=True)
    worst = {k: max(abs(r["ratio"][k] - 1.0) for r in rows) for k in rows[0]["ratio"]}
    print("max |ratio - 1|:", json.dumps({k: f"{x:.3e}" for k, x in worst.items()}))
    print(f"max |du| = {max(r['du_max_v'] for r in rows):.4f} V")
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=("compare", "ranges", "eq-corners"))
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    t0 = time.time()
    res = {"compare": compare, "ranges": ranges, "eq-corners": eq_corners}[a.what](a.duration)
    print(f"wall {time.time() - t0:.1f} s")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(res, fh, indent=1, default=str)
    return 0


if __name__ == "__main__":
    sys.exit(main())
