"""Search parameterisations of the force-family controllers for the comfort protocol (issue 12).

Each controller's tunable parameters are a short list of `Coord`s: a name, a physical range and
whether the search runs in log10 (ranges spanning a decade or more). `ForceParams` maps points in
those search coordinates to what `closedloop.evaluate.evaluate_batch` takes and back to a gain
document. Ranges (docs/tuning.md, "Comfort protocol"), from the physics of the paper's car
(sprung mass 1160 kg, Msj = M/4 = 290 kg per corner, corner springs 17.5-20 kN/m, tyre 175.5 kN/m,
unsprung 35.5-40 kg, actuator peak force Ap Psup = 3465 N):

afsmc-force (the AFSMC law through the inner force loop). The law is
`Fd = Msj (-(c + mu) Z' - c mu Z - a)` (a: the fuzzy term), i.e. a skyhook damper Msj (c + mu) and a
spring to absolute height Msj c mu. c, mu in [1, 10] 1/s (the gain file's bounds; the skyhook
damping then spans 580-5800 N s/m, 0.03-0.3 of the body's critical heave damping 2 sqrt(4 ks M)
~ 18.8 kN s/m... up to 5800 N s/m per corner = 1.2 x critical for the whole body), per axle because
front and rear corners carry different loads and springs; gamma in [0, 1] (the adaptation gain,
shared: nearly inert, docs/controller.md); the inner loop's bandwidth kF in [300, 900] 1/s (the
loop analysis: phase margin 73-42 deg; kF sets how well the demand is tracked and how much a
piston-flow error leaves as damping). The other inner gains stay at the loop-analysis defaults.

skyhook (modal skyhook + groundhook): c_heave 10^2..10^4.7 N s/m (up to 2.7 x the critical heave
damping), c_roll 10^1..10^4.5 N m s/rad, c_pitch 10^2..10^5 N m s/rad (the same fractions of the
roll and pitch critical dampings 2 sqrt(k_theta I)), c_rel in [-1500, 1500] N s/m (partial
cancellation of the passive damper, 1290-1620 N s/m, or more of it), c_ground in [0, 4000] N s/m
(wheel damping; the wheel's critical damping 2 sqrt(kt mu) is ~5300 N s/m).

lqr (LQR of the linearised full car, studies.design.lqr_design): log10 weights rho_travel
10^-2..10^2, rho_tyre 10^-2..10^3, rho_force 10^-4..10^0 (relative to the comfort terms, which are
ISO-weighted accelerations), roll and pitch 10^-1..10^1.5, and the tyre-deflection estimate's low
pass 10^0.7..10^2.3 Hz (5-200 Hz: from below the wheel hop to transparent).

What is not a coordinate comes from a base gain file into every candidate and into the written
file (`ForceParams.carried`, recorded in the file's provenance as `carried`): afsmc-force's from
gains/afsmc_force.json, afsmc-eq's from gains/afsmc_eq.json (its FOPID columns, the inner gains
other than kF, e.g. ks 20, and the soft end stop d_end / k_end per corner). The end stop is
carried, not tuned: the comfort objective's travel limit is max(0.08 m, passive's travel) per
road, so on the roads where the stop acts (class D, where passive needs 0.09-0.11 m) the
objective does not ask for it: at the installed law every stop raises the training J, and three
300-evaluation runs with the stop as coordinates ended with a stop that acts late or not at all
and held-out peaks of 0.091-0.095 m (docs/tuning.md, "afsmc-eq: the end stop in a retune"). The
stop is chosen on its own set by scripts/end_stop_sweep.py and set with scripts/set_end_stop.py.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from afsmc_common import ConfigError
from firmware_model.gains import (CORNER_NAMES, G_C, G_GAMMA, G_MU, N_GAINS, EquivalentGains, GainSet, InnerGains,
                                  default_inner_gains)
from plant.params import VehicleParams

#: Index of kF in an InnerGains row (firmware_model.force_loop IG_* order).
IG_KF = 0


@dataclass(frozen=True)
class Coord:
    name: str
    lo: float  # physical bounds
    hi: float
    log: bool  # search in log10 of the value


AFSMC_FORCE = (
    Coord("c_front", 1.0, 10.0, True), Coord("c_rear", 1.0, 10.0, True),
    Coord("mu_front", 1.0, 10.0, True), Coord("mu_rear", 1.0, 10.0, True),
    Coord("gamma", 0.0, 1.0, False), Coord("kF", 300.0, 900.0, False),
)  # fmt: skip
SKYHOOK = (
    Coord("c_heave_ns_per_m", 1e2, 10**4.7, True), Coord("c_roll_nms_per_rad", 1e1, 10**4.5, True),
    Coord("c_pitch_nms_per_rad", 1e2, 1e5, True), Coord("c_rel_ns_per_m", -1500.0, 1500.0, False),
    Coord("c_ground_ns_per_m", 0.0, 4000.0, False),
)  # fmt: skip
LQR = (
    Coord("rho_travel", 1e-2, 1e2, True), Coord("rho_tyre", 1e-2, 1e3, True), Coord("rho_force", 1e-4, 1.0, True),
    Coord("roll", 1e-1, 10**1.5, True), Coord("pitch", 1e-1, 10**1.5, True),
    Coord("tyre_lowpass_hz", 10**0.7, 10**2.3, True),
)  # fmt: skip
#: afsmc-eq: the afsmc-force coordinates and its equivalent control per axle (gains.EquivalentGains):
#: k_rel from adding 30 % to the passive spring to cancelling 60 % of it, c_rel from adding 50 % to
#: the passive damper to cancelling 90 % of it, a groundhook up to 0.75 of the wheel's critical
#: damping, the travel fade starting 5-80 mm from static over 2-50 mm, the speed fade starting at
#: 0.05-1.5 m/s over 0.02-1.5 m/s (the same fades front and rear: one physics, the stops and the
#: valve, shared by the axles).
AFSMC_EQ = AFSMC_FORCE + (
    Coord("k_rel_share_front", -0.3, 0.6, False), Coord("k_rel_share_rear", -0.3, 0.6, False),
    Coord("c_rel_share_front", -0.5, 0.9, False), Coord("c_rel_share_rear", -0.5, 0.9, False),
    Coord("c_gnd_front_ns_per_m", 0.0, 4000.0, False), Coord("c_gnd_rear_ns_per_m", 0.0, 4000.0, False),
    Coord("d_on_m", 0.005, 0.08, False), Coord("d_gap_m", 0.002, 0.05, False),
    Coord("v_on_mps", 0.05, 1.5, False), Coord("v_gap_mps", 0.02, 1.5, False),
)  # fmt: skip
PARAMETERISATIONS = {"afsmc-force": AFSMC_FORCE, "afsmc-eq": AFSMC_EQ, "skyhook": SKYHOOK, "lqr": LQR}
FRONT = (0, 1)  # corner indices FL, FR (afsmc_common.CORNERS); RR, RL are the rear


class ForceParams:
    """Points in search coordinates <-> the evaluator's inputs for one force-family controller."""

    def __init__(self, controller: str, vehicle: VehicleParams | None = None, base_gains: GainSet | None = None):
        if controller not in PARAMETERISATIONS:
            raise ConfigError(f"controller '{controller}' must be one of {', '.join(PARAMETERISATIONS)} for the comfort protocol")
        self.controller = controller
        self.coords = PARAMETERISATIONS[controller]
        self.vehicle = vehicle or VehicleParams()
        self.log = np.array([c.log for c in self.coords])
        lo = np.array([c.lo for c in self.coords])
        hi = np.array([c.hi for c in self.coords])
        self.phys_lo, self.phys_hi = lo, hi
        self.lower = np.where(self.log, np.log10(np.where(self.log, lo, 1.0)), lo)
        self.upper = np.where(self.log, np.log10(np.where(self.log, hi, 1.0)), hi)
        self.dim = len(self.coords)
        if controller in ("afsmc-force", "afsmc-eq"):
            from closedloop import registry

            # The base: what the coordinates leave alone, from the controller's own installed
            # file (afsmc-eq's, not afsmc-force's: its inner ks and its end stop differ).
            self.base = base_gains or registry.resolve_gains(controller)
            self.base_source = (f"gains/{registry.get(controller).default_gains} (the installed {controller} file)"
                                if base_gains is None else "the base gain set given to ForceParams")
            self.base_inner = (self.base.inner_array() if self.base.inner is not None
                               else np.array([g.to_tuple() for g in default_inner_gains()]))  # fmt: skip
        if controller == "afsmc-eq":  # its first six coordinates are afsmc-force's
            self.force_part = ForceParams("afsmc-force", self.vehicle, self.base)
            # The soft end stop per corner, carried (module docstring); a base without an
            # equivalent block has none (EquivalentGains' defaults: k_end 0).
            none = (EquivalentGains.OPTIONAL["d_end_m"], EquivalentGains.OPTIONAL["k_end_n_per_m"])
            self.end_stop = tuple((g.d_end, g.k_end) for g in self.base.equivalent) if self.base.equivalent else (none,) * 4

    def physical(self, x) -> np.ndarray:
        """(n, D) search points -> (n, D) physical values (clipped; a face of the box is the bound)."""
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        if x.shape[1] != self.dim:
            raise ConfigError(f"points must have {self.dim} columns for {self.controller}, got {x.shape[1]}")
        x = np.clip(x, self.lower, self.upper)
        v = np.where(self.log, 10.0 ** np.where(self.log, x, 0.0), x)
        return np.where(x >= self.upper, self.phys_hi, np.where(x <= self.lower, self.phys_lo, v))

    def from_physical(self, values) -> np.ndarray:
        v = np.asarray(values, dtype=np.float64)
        return np.where(self.log, np.log10(np.where(self.log, v, 1.0)), v)

    def decode(self, x) -> dict:
        return {c.name: float(v) for c, v in zip(self.coords, self.physical(x)[0])}

    def candidates(self, X):
        """(gains for evaluate_batch, inner gains (n, 4, N_INNER) or None, equivalent-control
        vectors (n, N_EQ) or None) of n points."""
        P = self.physical(X)
        if self.controller == "afsmc-eq":
            fp = self.force_part
            g, inner, _ = fp.candidates(fp.from_physical(P[:, :len(AFSMC_FORCE)]))
            return g, inner, np.stack([self._eq(row) for row in P])
        if self.controller == "afsmc-force":
            g = np.repeat(self.base.to_array()[None], P.shape[0], axis=0)
            inner = np.repeat(self.base_inner[None], P.shape[0], axis=0)
            front = np.zeros(4, dtype=bool)
            front[list(FRONT)] = True
            for i, (cf, cr, mf, mr, gam, kf) in enumerate(P):
                g[i, :, G_C] = np.where(front, cf, cr)
                g[i, :, G_MU] = np.where(front, mf, mr)
                g[i, :, G_GAMMA] = gam
                inner[i, :, IG_KF] = kf
            return np.ascontiguousarray(g), np.ascontiguousarray(inner), None
        if self.controller == "skyhook":
            return np.stack([self._sky(dict(zip([c.name for c in self.coords], row))) for row in P]), None, None
        return np.stack([self._lqr(dict(zip([c.name for c in self.coords], row)))[0] for row in P]), None, None

    def equivalent_dicts(self, row) -> list[dict]:
        """Per corner, the gain file's equivalent-control fields of a physical afsmc-eq row."""
        prm = dict(zip([c.name for c in self.coords], row))
        v = self.vehicle
        out = []
        for corner in range(4):
            axle = "front" if corner in FRONT else "rear"
            ks = v.spring_front_n_per_m if axle == "front" else v.spring_rear_n_per_m
            cs = v.damper_front_ns_per_m if axle == "front" else v.damper_rear_ns_per_m
            out.append({"k_rel_n_per_m": prm[f"k_rel_share_{axle}"] * ks, "c_rel_ns_per_m": prm[f"c_rel_share_{axle}"] * cs,
                        "c_gnd_ns_per_m": prm[f"c_gnd_{axle}_ns_per_m"], "d_on_m": prm["d_on_m"],
                        "d_off_m": prm["d_on_m"] + prm["d_gap_m"], "v_on_mps": prm["v_on_mps"],
                        "v_off_mps": prm["v_on_mps"] + prm["v_gap_mps"], "d_end_m": self.end_stop[corner][0],
                        "k_end_n_per_m": self.end_stop[corner][1]})  # fmt: skip
        return out

    def carried(self) -> dict | None:
        """What every candidate takes from the base rather than from the coordinates (for the
        written file's provenance), or None for the laws without a base (skyhook, lqr)."""
        if self.controller not in ("afsmc-force", "afsmc-eq"):
            return None
        inner_keys = InnerGains.keys()
        out = {"from": self.base_source,
               "corners (all but c, mu, gamma)": {n: {k: v for k, v in g.to_dict().items() if k not in ("c", "mu", "gamma")}
                                                   for n, g in zip(CORNER_NAMES, self.base.corners)},
               "inner (all but kF)": {n: dict(zip(inner_keys[1:], map(float, row[1:])))
                                      for n, row in zip(CORNER_NAMES, self.base_inner)}}  # fmt: skip
        if self.controller == "afsmc-eq":
            stops = {n: {"d_end_m": d, "k_end_n_per_m": k} for n, (d, k) in zip(CORNER_NAMES, self.end_stop)}
            out["end stop"] = {
                "corners": stops,
                "state": ("carried from the base into every candidate and this file, not tuned (the objective's travel "
                          "limit relaxes to passive's where the stop acts; docs/tuning.md): it was chosen for the base's "
                          "law, so check the retuned law's peak travel (scripts/end_stop_sweep.py) before installing"
                          if any(k > 0 for _, k in self.end_stop)
                          else "none: the base has no end stop (k_end 0), so neither has this file"),
            }  # fmt: skip
        return out

    def _eq(self, row) -> np.ndarray:
        from firmware_model.gains import EquivalentGains

        return np.array([x for d in self.equivalent_dicts(row) for x in EquivalentGains.from_dict(d).to_tuple()])

    def sky_dict(self, prm) -> dict:
        """The full skyhook parameter dict (law gains + this car's geometry and force limit)."""
        v = self.vehicle
        return {**prm, "f_max_n": v.peak_actuator_force_n, "half_track_m": 0.5 * v.track_width_m,
                "cg_to_front_m": v.cg_to_front_m, "cg_to_rear_m": v.cg_to_rear_m}  # fmt: skip

    def _sky(self, prm):
        from firmware_model import outer_laws as ol

        return ol.skyhook_params(**self.sky_dict(prm))

    def _lqr(self, prm):
        from firmware_model import outer_laws as ol
        from studies.design import lqr_design as L

        prm = dict(prm)
        lp = prm.pop("tyre_lowpass_hz")
        doc = L.design(self.vehicle, L.LqrWeights(**prm, iso_weighting=True), lp)
        return ol.lqr_params_from_dict(doc), doc

    def document(self, x, provenance: dict):
        """The gain document of point x: a GainSet (afsmc-force, with its inner block) or a JSON
        dict (skyhook, lqr) carrying `provenance`."""
        prm = self.decode(x)
        if self.controller in ("afsmc-force", "afsmc-eq"):
            g, inner, _ = self.candidates(x)
            gs = GainSet.from_array("afsmc", g[0], provenance)
            keys = InnerGains.keys()
            gs = gs.with_inner(tuple(InnerGains.from_dict(dict(zip(keys, map(float, row))), n)
                                     for n, row in zip(CORNER_NAMES, inner[0])))
            if self.controller == "afsmc-eq":
                gs = gs.with_equivalent(tuple(EquivalentGains.from_dict(d, n) for n, d in
                                              zip(CORNER_NAMES, self.equivalent_dicts(self.physical(x)[0]))))
            return gs
        if self.controller == "skyhook":
            from firmware_model import outer_laws as ol

            return {"schema": ol.SKYHOOK_SCHEMA, "params": self.sky_dict(prm), "provenance": provenance}
        doc = self._lqr(prm)[1]
        doc["provenance"] = {**doc.get("provenance", {}), **provenance}
        return doc


def save_document(doc, path) -> None:
    from pathlib import Path

    from firmware_model.gains import save_gains

    if isinstance(doc, GainSet):
        save_gains(doc, path)
    else:
        Path(path).write_text(json.dumps(doc, indent=1) + "\n")


__all__ = ["AFSMC_EQ", "AFSMC_FORCE", "LQR", "PARAMETERISATIONS", "SKYHOOK", "Coord", "ForceParams", "N_GAINS", "save_document"]
