"""Measure the tuned force-family controllers on the held-out roads (issue 12), through the
hydraulic inner loop and with the ideal actuator, nominal and at the robustness corners.

    python -m studies.design.baselines measure [--corners] [--json out.json]
    python -m studies.design.baselines tune-ideal CONTROLLER [--max-evals N]   (CMA-ES, ideal actuator)

Road set: studies.tuning.problem.COMFORT_VALIDATION (ISO 8608 B/C/D at 10/20/30 m/s, 10 s, seeds
201-218, each without and with a braking + cornering sequence): unseen speeds and seeds. Every
ratio is to the passive car (the same vehicle) on the same road; per metric the mean and the
max over the roads. Metrics: Wk heave RMS, heave / pitch / roll acceleration RMS (unweighted),
the ISO-weighted pitch and roll, the worst corner's dynamic tyre load RMS, and the absolute peak
travel (m), valve saturation share and command power above 50 Hz. Runs through
closedloop.evaluate.evaluate_batch (actuator "hydraulic" or "ideal").

The ideal-actuator tuning of the baselines (the bound) is `afsmc tune --protocol comfort
--actuator ideal --optimiser cma` (studies.tuning.run); `tune-ideal` is a shortcut for it.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass

import numpy as np

from closedloop.evaluate import EV_INDEX, evaluate_batch
from closedloop.force import robustness_corners
from plant.params import VehicleParams
from studies.tuning.problem import COMFORT_VALIDATION, arm_inputs

#: (label, EV_INDEX key, ratio to passive?) of the reported metrics.
METRICS = (
    ("Wk", "heave_wk_rms", True), ("heave", "heave_rms", True), ("pitch", "pitch_rms", True),
    ("roll", "roll_rms", True), ("w.pitch", "pitch_w_rms", True), ("w.roll", "roll_w_rms", True),
    ("tyre", "tyre_load_rms_n", True), ("travel m", "travel_max_m", False),
    ("sat", "saturation_fraction", False), ("hf", "command_hf_fraction", False),
)  # fmt: skip
RATIO_KEYS = tuple(k for _, k, r in METRICS if r)


@dataclass(frozen=True)
class Arm:
    label: str
    controller: str
    gains: object = None  # None: the controller's default file
    actuator: str = "hydraulic"


def default_arms() -> list[Arm]:
    """The tuned controllers (their default gain files), through the loop and on the ideal actuator."""
    return [Arm(f"{c} {a}", c, None, a) for c in ("afsmc-force", "afsmc-eq", "skyhook", "lqr")
            for a in ("hydraulic", "ideal")]


def held_out_excitations(vehicle: VehicleParams, cases=COMFORT_VALIDATION):
    return [c.excitation(vehicle) for c in cases]


def run_arms(arms, excitations, vehicle: VehicleParams) -> tuple[np.ndarray, np.ndarray]:
    """(passive table (M, N_EV), arm tables (A, M, N_EV)) on one vehicle."""
    passive = evaluate_batch(vehicle, excitations, "passive", np.zeros((1, 4, 8))).table[0]
    tabs = []
    for a in arms:
        g, inner, law = arm_inputs(a.controller, a.gains)
        ig = None if inner is None else inner[0]
        tabs.append(evaluate_batch(vehicle, excitations, a.controller, g, actuator=a.actuator, inner_gains=ig,
                                   law=law).table[0])
    return passive, np.stack(tabs)


def ratios(table: np.ndarray, passive: np.ndarray) -> dict[str, np.ndarray]:
    """Per-road values of each METRICS key: ratio to passive, or the raw value."""
    out = {}
    for _, k, r in METRICS:
        v = table[..., EV_INDEX[k]]
        out[k] = v / passive[..., EV_INDEX[k]] if r else v
    return out


def summary(per_road: dict[str, np.ndarray]) -> dict[str, tuple[float, float]]:
    return {k: (float(np.mean(v)), float(np.max(v))) for k, v in per_road.items()}


def measure(arms=None, *, corners: bool = False, vehicle: VehicleParams | None = None, corner_stride: int = 1) -> dict:
    """{arm label: {"nominal": summary, "corners": summary over all corner runs (if asked),
    "worst_corner": {key: (corner, mean)}}} on the held-out roads."""
    v = vehicle or VehicleParams()
    arms = arms or default_arms()
    ex = held_out_excitations(v)
    passive, tabs = run_arms(arms, ex, v)
    out = {a.label: {"nominal": summary(ratios(tabs[i], passive)), "per_road": {k: list(map(float, x)) for k, x in
                     ratios(tabs[i], passive).items()}} for i, a in enumerate(arms)}  # fmt: skip
    if corners:
        # the corners on a subset of the held-out roads (budget): with stride 2 one of the two torque
        # variants of each class and speed, alternating (COMFORT_VALIDATION's order)
        ex = [e for i, e in enumerate(ex) if corner_stride == 1 or (i // 2 + i % 2) % corner_stride == 0]
        pooled = {a.label: {k: [] for _, k, _ in METRICS} for a in arms}
        worst = {a.label: {} for a in arms}
        # The 14 one-at-a-time corners: each actuator parameter +-10 %, body mass and inertias +-15 %.
        for name, vc in robustness_corners(v)[:14]:
            hyd = [a for a in arms if a.actuator == "hydraulic" or name.startswith("body")]
            p_c, t_c = run_arms(hyd, ex, vc)
            for i, a in enumerate(hyd):
                rr = ratios(t_c[i], p_c)
                for k, x in rr.items():
                    pooled[a.label][k].append(x)
                    m = float(np.mean(x))
                    if k not in worst[a.label] or m > worst[a.label][k][1]:
                        worst[a.label][k] = (name, m)
            print(f"corner {name} done", file=sys.stderr, flush=True)
        for a in arms:
            if pooled[a.label]["heave_wk_rms"]:
                out[a.label]["corners"] = summary({k: np.concatenate(x) for k, x in pooled[a.label].items()})
                out[a.label]["worst_corner"] = worst[a.label]
    return out


def markdown(res: dict, which: str = "nominal") -> str:
    rows = ["| arm | " + " | ".join(lbl for lbl, _, _ in METRICS) + " |", "|---" * (len(METRICS) + 1) + "|"]
    for label, r in res.items():
        if which not in r:
            continue
        s = r[which]
        cells = []
        for _, k, is_ratio in METRICS:
            mean, mx = s[k]
            cells.append(f"{mean:.3f} / {mx:.3f}" if is_ratio else f"{mx:.3g}")
        rows.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m studies.design.baselines")
    sub = ap.add_subparsers(dest="cmd", required=True)
    m = sub.add_parser("measure", help="held-out roads: ratios to passive (mean / max)")
    m.add_argument("--corners", action="store_true", help="also the 14 one-at-a-time robustness corners")
    m.add_argument("--json", default=None, help="write the full result here")
    m.add_argument("--corner-stride", type=int, default=1, help="corners on every n-th held-out road (2: 9 of 18)")
    m.add_argument("--gains", nargs="*", default=[], metavar="CONTROLLER=FILE",
                   help="measure these gain files instead of the defaults (both actuators)")
    t = sub.add_parser("tune-ideal", help="CMA-ES on the comfort protocol with the ideal actuator")
    t.add_argument("controller", choices=("afsmc-force", "skyhook", "lqr"))
    t.add_argument("--max-evals", type=int, default=200)
    t.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    if args.cmd == "tune-ideal":
        from studies.tuning.run import run_tuning, write_outputs

        oc = run_tuning(args.controller, "comfort", optimiser="cma", max_evals=args.max_evals, actuator="ideal")
        write_outputs(oc, args.out)
        print(json.dumps({k: v["validation"]["cost"] for k, v in oc.arms.items()}, indent=1))
        return 0
    arms = None
    if args.gains:
        arms = []
        for spec in args.gains:
            c, f = spec.split("=", 1)
            arms += [Arm(f"{c} {a} ({f})", c, f, a) for a in ("hydraulic", "ideal")]
    res = measure(arms, corners=args.corners, corner_stride=args.corner_stride)
    print(markdown(res))
    if args.corners:
        print("\nrobustness corners (pooled over the 14 corners x roads):")
        print(markdown(res, "corners"))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
