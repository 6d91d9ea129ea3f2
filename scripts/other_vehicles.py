"""afsmc-eq with its installed gains on cars it was not tuned for (`python scripts/other_vehicles.py`, ~3 min).

One vehicle parameter at a time (springs, dampers, unsprung masses, tyre, CG, track, spring and
damper nonlinearity, seal friction) and two whole-car variants (a heavier, stiffer "SUV" and a
lighter, softer car), every third held-out road of docs/tuning.md (6 roads, B-D at 10-30 m/s,
with and without the held-out torques). The controller keeps the default car's model (its gains,
Msj, the inner loop's actuator model); passive is the varied car itself. Printed: heave Wk, pitch
and roll We (mean ratios to passive), the worst road's tyre-load ratio, saturation, peak travel.
"""

from __future__ import annotations

import numpy as np

from closedloop import registry
from closedloop.evaluate import EV_INDEX, evaluate_batch
from plant.params import VehicleParams
from studies.tuning.problem import COMFORT_VALIDATION

KEYS = ("heave_wk_rms", "pitch_w_rms", "roll_w_rms", "tyre_load_rms_n")
#: (parameter, relative step): each is run at 1 + step and 1 - step
ONE_AT_A_TIME = (("spring_front_n_per_m", 0.25), ("spring_rear_n_per_m", 0.25), ("damper_front_ns_per_m", 0.3),
                 ("damper_rear_ns_per_m", 0.3), ("unsprung_front_kg", 0.25), ("unsprung_rear_kg", 0.25),
                 ("tyre_stiffness_n_per_m", 0.25), ("cg_to_front_m", 0.15), ("track_width_m", 0.1),
                 ("nonlinearity", 1.0), ("friction_n", 9.0))  # fmt: skip


def cases(v0: VehicleParams) -> list[tuple[str, dict]]:
    out = [("nominal", {})]
    for name, step in ONE_AT_A_TIME:
        for sign in (1, -1):
            if 1 + sign * step >= 0:
                out.append((f"{name} {sign * step:+.0%}", {name: getattr(v0, name) * (1 + sign * step)}))

    def body(f):
        return {"sprung_mass_kg": v0.sprung_mass_kg * f, "roll_inertia_kgm2": v0.roll_inertia_kgm2 * f,
                "pitch_inertia_kgm2": v0.pitch_inertia_kgm2 * f}

    out.append(("SUV: body +40 %, springs +40 %, dampers +30 %", {
        **body(1.4), "spring_front_n_per_m": v0.spring_front_n_per_m * 1.4, "spring_rear_n_per_m": v0.spring_rear_n_per_m * 1.4,
        "damper_front_ns_per_m": v0.damper_front_ns_per_m * 1.3, "damper_rear_ns_per_m": v0.damper_rear_ns_per_m * 1.3}))
    out.append(("small car: body -25 %, springs -20 %", {
        **body(0.75), "spring_front_n_per_m": v0.spring_front_n_per_m * 0.8, "spring_rear_n_per_m": v0.spring_rear_n_per_m * 0.8}))
    return out


def main() -> None:
    v0 = VehicleParams()
    gains = registry.resolve_gains("afsmc-eq")
    roads = COMFORT_VALIDATION[::3]
    print("car | heave Wk mean / max | pitch We | roll We | tyre max | saturation max | travel max m")
    for tag, change in cases(v0):
        v = v0.replace(**change)
        exc = [c.excitation(v) for c in roads]
        p = evaluate_batch(v, exc, "passive", np.zeros((1, 4, 8))).table[0]
        a = evaluate_batch(v, exc, "afsmc-eq", [gains]).table[0]
        r = np.stack([a[:, EV_INDEX[k]] / p[:, EV_INDEX[k]] for k in KEYS], 1)
        print(f"{tag} | {r[:, 0].mean():.3f} / {r[:, 0].max():.3f} | {r[:, 1].mean():.3f} | {r[:, 2].mean():.3f} | "
              f"{r[:, 3].max():.3f} | {a[:, EV_INDEX['saturation_fraction']].max():.3f} | {a[:, EV_INDEX['travel_max_m']].max():.3f}",
              flush=True)


if __name__ == "__main__":
    main()
