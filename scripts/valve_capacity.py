"""Why afsmc-eq loses the flow-need+ combined corners: the valve cannot slew as fast as the road asks.

`python scripts/valve_capacity.py` (about 3 min): afsmc-eq with its installed gains on the class D
held-out roads (docs/tuning.md), the nominal car and the robustness corners that slow the valve.

The inner loop's feedforward asks the spool for xv_ref = sigma Ap dv / (gamma sqrt(Psup - |PL|))
(plus the demand's share), so the spool has to move at sigma Ap |dv'| / (gamma sqrt(Psup - |PL|)),
dv' the relative (body - wheel) acceleration. The valve's first-order lag moves it at most at
(Kc u_max - |xv|) / tau. The relative acceleration the valve can follow is their ratio,

    a_max = (Kc u_max - |xv|) gamma sqrt(Psup - |PL|) / (tau sigma Ap),

a property of the hardware, not of the controller. Printed per plant: a_max at rest (median over
the run), the 99th percentile of |dv'| the run meets, the share of samples with |dv'| above a_max
at that sample, the share of corner-samples with the command at the 10 V limit, and heave Wk
against passive (mean / max over the roads); then the same two figures with a zero demand
(Fd = 0) through the same inner loop and gains: what the actuator costs when the outer law asks
nothing; and LQR's demand through the same loop (its installed gains): its heave stays below
that zero demand's where the valve slews at its limit, its pitch (We) above passive everywhere.
"""

from __future__ import annotations

import numpy as np

from closedloop.force import robustness_corners, run_force_loop
from closedloop.loop import run_closed_loop
from closedloop.registry import resolve_gains
from plant.comfort import comfort_metrics
from plant.params import VehicleParams
from plant.sensors import S_WD, S_ZD
from studies.tuning.problem import COMFORT_VALIDATION

PLANTS = ("nominal", "valve_tau_s+10%", "valve_gain_m_per_v-10%", "supply_pressure_pa-10%", "flow-need+ body+15%",
          "flow-need+ body-15%", "flow-need- body+15%", "flow-need- body-15%")
U_MAX_V = 10.0


def capacity(v: VehicleParams, x: np.ndarray) -> np.ndarray:
    """(N, 4) relative acceleration the valve can follow at each sample's PL and xv, m/s^2."""
    pl = np.abs(x[:, 14:18])
    xv = np.abs(x[:, 18:22])
    head = np.sqrt(np.maximum(v.supply_pressure_pa - pl, 0.0))
    return (v.valve_gain_m_per_v * U_MAX_V - xv) * v.flow_gamma * head / (v.valve_tau_s * v.oil_sigma * v.piston_area_m2)


def main() -> None:
    v0 = VehicleParams()
    plants = {"nominal": v0, **dict(robustness_corners(v0))}
    roads = [c for c in COMFORT_VALIDATION if c.road == "iso8608:D"]
    gains = resolve_gains("afsmc-eq")
    print("plant | a_max at rest m/s^2 | |dv'| p99 m/s^2 | share |dv'| > a_max | command at 10 V | heave Wk / passive mean / max"
          " | Fd = 0: command at 10 V | Fd = 0: heave Wk / passive mean / max | lqr: command at 10 V | lqr: heave Wk / passive mean / max | lqr: pitch We / passive mean / max")
    for tag in PLANTS:
        v = plants[tag]
        a_rest, p99, above, sat, wk, sat0, wk0, satl, wkl, pil = [], [], [], [], [], [], [], [], [], []
        for case in roads:
            exc = case.excitation(v)
            act = run_closed_loop(v, exc, "afsmc-eq")
            pas = run_closed_loop(v, exc, "passive")
            dv = act.sensors[:, :, S_ZD] - act.sensors[:, :, S_WD]
            acc = np.abs(np.diff(dv, axis=0)) / act.dt_s
            amax = capacity(v, act.x[:-1])
            a_rest.append(np.median(amax))
            p99.append(np.quantile(acc, 0.99))
            above.append(np.mean(acc > amax))
            sat.append(np.mean(np.abs(act.u) >= U_MAX_V * (1 - 1e-9)))
            c_pas = comfort_metrics(pas, v)
            wk_pas = c_pas["heave_wk_rms"]
            wk.append(comfort_metrics(act, v)["heave_wk_rms"] / wk_pas)
            zero = run_force_loop(v, exc, "zero", gains=gains)
            sat0.append(np.mean(np.abs(zero.u) >= U_MAX_V * (1 - 1e-9)))
            wk0.append(comfort_metrics(zero, v)["heave_wk_rms"] / wk_pas)
            lqr = run_closed_loop(v, exc, "lqr")
            satl.append(np.mean(np.abs(lqr.u) >= U_MAX_V * (1 - 1e-9)))
            c_lqr = comfort_metrics(lqr, v)
            wkl.append(c_lqr["heave_wk_rms"] / wk_pas)
            pil.append(c_lqr["pitch_w_rms"] / c_pas["pitch_w_rms"])
        print(f"{tag} | {np.mean(a_rest):.0f} | {np.mean(p99):.0f} | {np.mean(above):.3f} | {np.mean(sat):.3f} | "
              f"{np.mean(wk):.3f} / {np.max(wk):.3f} | {np.mean(sat0):.3f} | {np.mean(wk0):.3f} / {np.max(wk0):.3f} | "
              f"{np.mean(satl):.3f} | {np.mean(wkl):.3f} / {np.max(wkl):.3f} | {np.mean(pil):.3f} / {np.max(pil):.3f}", flush=True)


if __name__ == "__main__":
    main()
