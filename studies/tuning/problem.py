"""The suspension tuning problem: gains -> one normalised, penalised cost (docs/tuning.md).

`SuspensionProblem(controller, roads)` is the batch objective `f_batch(X (n, D)) -> (n,)` the ABC
(and its peers) minimise. Every call is ONE `closedloop.evaluate.evaluate_batch` over the n candidates x
the M roads, so a whole phase runs in parallel on all cores.

Per road r of candidate i (`road_scores`):

    diverged (or any non-finite cost):  s = DIVERGED_COST (a large finite number)
    otherwise:  s = (cost1 / cost1_passive + w2 * cost2 / cost2_passive) / (1 + w2)
                    + K_pen * [ max(0, travel_max / travel_limit_r - 1)
                              + max(0, saturation_fraction - sat_limit) / sat_limit
                              + max(0, pressure_ratio_max - pressure_limit) ]

with travel_limit_r = max(travel_limit_m, passive's travel_max on road r) (a rough road on which
passive itself exceeds 0.08 m allows the active suspension as much travel as passive uses), and
the objective is the mean of s over the roads, so passive scores exactly 1 on every road
(when it breaks no constraint) and each road weighs equally whatever its roughness.

With a `ComfortObjective` (studies/tuning/comfort_objective.py; protocol "comfort", issue 12) the
per-road score is the ISO 2631-1 comfort ratio to passive under hard constraints instead; the
paper's cost ratios are still reported next to it. The comfort protocol tunes the force family
(afsmc-force, skyhook, lqr: studies/tuning/force_params.py) through the hydraulic inner loop or
the ideal actuator.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from firmware_model.config import ControllerConfig
from firmware_model.gains import CORNER_NAMES, N_GAINS, GainSet, gain_bounds
from closedloop import registry
from closedloop.evaluate import (
    EV_COST1,
    EV_COST2,
    EV_DIVERGED,
    EV_INDEX,
    EV_PRESSURE_MAX,
    EV_SAT_FRAC,
    EV_TRAVEL_MAX,
    evaluate_batch,
    stack_excitations,
)
from afsmc_common import ConfigError
from plant.params import VehicleParams
from plant.sim import make_excitation

from .comfort_objective import ComfortObjective, columns, comfort_scores
from .force_params import PARAMETERISATIONS, ForceParams

MODES = ("per-corner", "shared")
#: Gain columns searched in log10 (their bounds span 2.7-3 decades): FOPID Kp, Ki, Kd; SMC Phi.
LOG_COLUMNS = {"afsmc": (0, 1, 2), "smc": (0, 1, 2, 7)}
# The tunable controllers: the float paper-structure laws with gain files (closedloop.registry);
# the force family is evaluated by the same batch evaluator but tuned with its own protocol.
CONTROLLERS = tuple(n for n, s in registry.CONTROLLERS.items()
                    if s.family == registry.FAMILY_FLOAT and s.gain_kind in ("afsmc", "smc"))
#: The force family the comfort protocol tunes (parameterisations: studies/tuning/force_params.py).
FORCE_CONTROLLERS = tuple(n for n in PARAMETERISATIONS if registry.get(n).family == registry.FAMILY_FORCE)
TUNABLE = CONTROLLERS + FORCE_CONTROLLERS


@dataclass(frozen=True)
class RoadCase:
    """One excitation of a road set: road spec, torque spec, duration, seed, speed."""

    road: str
    torque: str | None = None
    duration_s: float = 1.0
    seed: int = 0
    speed_mps: float = 20.0

    def label(self) -> str:
        t = f" + {self.torque}" if self.torque else ""
        return f"{self.road}{t} (seed {self.seed}, {self.duration_s:g} s, {self.speed_mps:g} m/s)"

    def excitation(self, vehicle: VehicleParams):
        return make_excitation(
            self.road, self.torque, duration_s=self.duration_s, speed_mps=self.speed_mps, seed=self.seed, vehicle=vehicle
        )


@dataclass(frozen=True)
class Objective:
    """Weights and limits of the objective (module docstring, docs/tuning.md)."""

    cost2_weight: float = 0.5  # w2: weight of normalised cost2 (suspension travel) vs cost1
    travel_limit_m: float = 0.08  # max |Z - W| allowed, m (or passive's on that road if larger)
    saturation_limit: float = 0.05  # allowed share of corner-samples with |u_unsat| > u_max
    pressure_limit: float = 1.0  # max |PL| / Psup
    penalty_weight: float = 10.0  # K_pen per unit of relative violation
    diverged_cost: float = 1.0e3  # score of a road whose run went non-finite

    def __post_init__(self) -> None:
        checks = (
            ("cost2_weight", self.cost2_weight, 0.0, 1e6),
            ("travel_limit_m", self.travel_limit_m, 1e-6, 1.0),
            ("saturation_limit", self.saturation_limit, 1e-6, 1.0),
            ("pressure_limit", self.pressure_limit, 1e-6, 10.0),
            ("penalty_weight", self.penalty_weight, 0.0, 1e9),
            ("diverged_cost", self.diverged_cost, 1.0, 1e12),
        )
        for name, v, lo, hi in checks:
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise ConfigError(f"objective {name} = {v!r} is out of range [{lo:g}, {hi:g}]")


@dataclass(frozen=True)
class Protocol:
    """A tuning protocol: ABC settings, training roads (seen) and validation roads (never seen)."""

    name: str
    n_food: int
    cycles: int
    training: tuple[RoadCase, ...]
    validation: tuple[RoadCase, ...]
    objective: Objective | ComfortObjective = field(default_factory=Objective)

    @property
    def report_objective(self) -> Objective | ComfortObjective:
        """The objective validation and reports use: the training one without its margin."""
        if isinstance(self.objective, ComfortObjective):
            return replace(self.objective, margin=0.0, rms_margin=None)
        return self.objective

    def describe(self) -> dict:
        return {
            "name": self.name,
            "n_food": self.n_food,
            "cycles": self.cycles,
            "training": [r.label() for r in self.training],
            "validation": [r.label() for r in self.validation],
            "objective": asdict(self.objective),
        }


# Training: three 2 s runs (seeds 101-103), random and ISO roads, one without torque, one with a
# short braking event, one with a short cornering event (both inside the 2 s), roughness up to
# random:0.06. A first protocol used 1 s runs up to random:0.05: with the roads' 5 m fade-in that
# left ~0.75 s of excitation, and its tuned gains (training J 0.77) saturated the valves on the
# rougher validation roads (validation J 12.6), so the runs were lengthened and roughened.
# Validation: other seeds (201-205), other classes/amplitudes, 3 s runs with the default 1 s-late
# torque events.
PAPER_TRAINING = (
    RoadCase("random:0.03", None, 2.0, 101),
    RoadCase("iso8608:C", "braking:0.5:0.5:0.1:0.4", 2.0, 102),
    RoadCase("random:0.06", "cornering:0.4:0.5:0.1:0.4", 2.0, 103),
)
PAPER_VALIDATION = (
    RoadCase("random:0.02", None, 3.0, 201),
    RoadCase("random:0.04", None, 3.0, 202),
    RoadCase("random:0.07", "braking", 3.0, 203),
    RoadCase("iso8608:B", None, 3.0, 204),
    RoadCase("iso8608:D", "cornering", 3.0, 205),
)
# Comfort protocol (issue 12). Training (seen): ISO 8608 B/C/D at 12/18/26 m/s, COMFORT_TRAIN_S
# runs, seeds 101-109, each class once without torque, once with a braking (0.5 g) and once with a
# cornering (0.4 g) event of 2 s inside the run. Validation (held out): the same classes at
# 10/20/30 m/s (unseen speeds), unseen seeds 201-218, 10 s, each without and with a braking +
# cornering sequence. The training objective tightens every constraint by COMFORT_MARGIN: peaks
# (travel, saturation) grow with the run length and are rarer on short runs, and optima on the
# constraint edges of the training set broke them on held-out roads. The comfort figure is ISO
# 2631-1's vibration total value (ComfortObjective.combine = "total", since the fifth session;
# the files tuned before used the weighted mean of the three ratios, docs/tuning.md).
COMFORT_TRAIN_S = 5.0
COMFORT_MARGIN = 0.15
COMFORT_RMS_MARGIN = 0.05  # the tyre-load limit's (an RMS ratio's) margin: comfort_objective.rms_margin
_TRAIN_TORQUES = (None, "braking:0.5:1.5:0.2:2.0", "cornering:0.4:1.5:0.2:2.0")
COMFORT_HELD_OUT_TORQUE = "braking:0.5:2.0:0.2:2.0+cornering:0.4:6.0:0.2:2.0"
# The envelope's edge: class D at 33 m/s (seed 110), the roughest road and speed of the
# envelope, where the valve runs out of opening first. Without it the training set ends at 26 m/s
# and a law that spends the valve's authority on comfort passes training and saturates on the
# held-out 30 m/s runs (afsmc-eq: 7 % of samples at 10 V; 4 % with the edge in training).
COMFORT_TRAINING = tuple(
    RoadCase(f"iso8608:{c}", _TRAIN_TORQUES[(i + j) % 3], COMFORT_TRAIN_S, 101 + 3 * i + j, s)
    for i, c in enumerate("BCD") for j, s in enumerate((12.0, 18.0, 26.0))
) + (RoadCase("iso8608:D", None, COMFORT_TRAIN_S, 110, 33.0),)  # fmt: skip
COMFORT_VALIDATION = tuple(
    RoadCase(f"iso8608:{c}", tq, 10.0, 201 + 2 * (3 * i + j) + t, s)
    for i, c in enumerate("BCD") for j, s in enumerate((10.0, 20.0, 30.0))
    for t, tq in enumerate((None, COMFORT_HELD_OUT_TORQUE))
)  # fmt: skip
PROTOCOLS = {
    "paper": Protocol("paper", n_food=50, cycles=50, training=PAPER_TRAINING, validation=PAPER_VALIDATION),
    "comfort": Protocol("comfort", n_food=10, cycles=15, training=COMFORT_TRAINING, validation=COMFORT_VALIDATION,
                        objective=ComfortObjective(margin=COMFORT_MARGIN, rms_margin=COMFORT_RMS_MARGIN)),
    "comfort-quick": Protocol(  # tests only: the comfort objective on a tiny budget
        "comfort-quick", n_food=3, cycles=1,
        training=(RoadCase("iso8608:C", None, 0.6, 101, 18.0), RoadCase("iso8608:D", "braking:0.5:0.1:0.05:0.2", 0.6, 102, 26.0)),
        validation=(RoadCase("iso8608:B", None, 0.8, 201, 10.0), RoadCase("iso8608:D", COMFORT_HELD_OUT_TORQUE, 0.8, 202, 30.0)),
        objective=ComfortObjective(margin=COMFORT_MARGIN),
    ),
    "quick": Protocol(
        "quick",
        n_food=3,
        cycles=2,
        training=(RoadCase("random:0.03", None, 0.15, 101), RoadCase("iso8608:C", "braking:0.5:0.05:0.02:0.03", 0.15, 102)),
        validation=(RoadCase("random:0.05", None, 0.25, 201), RoadCase("iso8608:D", "cornering:0.4:0.05:0.02:0.05", 0.25, 202)),
    ),
}


def get_protocol(name: str) -> Protocol:
    if name not in PROTOCOLS:
        raise ConfigError(f"protocol '{name}' must be one of {', '.join(PROTOCOLS)}")
    return PROTOCOLS[name]


@dataclass
class RoadBreakdown:
    """Per-road parts of the score of n candidates (arrays (n, M))."""

    score: np.ndarray
    cost1_n: np.ndarray  # cost1 / passive cost1
    cost2_n: np.ndarray  # cost2 / passive cost2
    penalty: np.ndarray
    diverged: np.ndarray  # bool


def road_scores(table: np.ndarray, passive: np.ndarray, objective: Objective | ComfortObjective):
    """Scores of an evaluate_batch table (n, M, N_EV) against passive's rows (M, N_EV): a
    RoadBreakdown, or a comfort_objective.ComfortBreakdown for a ComfortObjective."""
    if isinstance(objective, ComfortObjective):
        return comfort_scores(columns(table, EV_INDEX), columns(passive, EV_INDEX), objective)
    t = np.asarray(table, dtype=np.float64)
    p = np.asarray(passive, dtype=np.float64)
    ob = objective
    c1 = t[:, :, EV_COST1] / p[None, :, EV_COST1]
    c2 = t[:, :, EV_COST2] / p[None, :, EV_COST2]
    with np.errstate(invalid="ignore"):
        travel_lim = np.maximum(ob.travel_limit_m, p[None, :, EV_TRAVEL_MAX])
        pen = (
            np.maximum(0.0, t[:, :, EV_TRAVEL_MAX] / travel_lim - 1.0)
            + np.maximum(0.0, t[:, :, EV_SAT_FRAC] - ob.saturation_limit) / ob.saturation_limit
            + np.maximum(0.0, t[:, :, EV_PRESSURE_MAX] - ob.pressure_limit)
        )
        score = (c1 + ob.cost2_weight * c2) / (1.0 + ob.cost2_weight) + ob.penalty_weight * pen
    bad = (t[:, :, EV_DIVERGED] > 0.5) | ~np.isfinite(score)
    score = np.where(bad, ob.diverged_cost, score)
    return RoadBreakdown(score, c1, c2, pen, bad)


class RoadSet:
    """Excitations of a road set and passive's results on them (the normalisation)."""

    def __init__(self, cases, vehicle: VehicleParams, config: ControllerConfig):
        cases = tuple(cases)
        if not cases:
            raise ConfigError("a road set needs at least one road")
        if len({c.duration_s for c in cases}) != 1:
            raise ConfigError("all roads of a set must have the same duration_s (one batch call)")
        self.cases = cases
        self.vehicle = vehicle
        self.config = config
        # Stacked once: every evaluation reads the same tables (the runs are views of them).
        self.batch = stack_excitations([c.excitation(vehicle) for c in cases])
        self.excitations = self.batch.runs()
        self.passive = evaluate_batch(vehicle, self.batch, "passive", np.zeros((1, 4, N_GAINS)), config=config).table[0]
        if not np.all(np.isfinite(self.passive)) or np.any(self.passive[:, [EV_COST1, EV_COST2]] <= 0.0):
            raise ConfigError("passive run on a road of the set is not finite/positive; cannot normalise")

    def evaluate(self, controller: str, gains, objective, *, validate: bool = False, actuator: str = "hydraulic",
                 inner_gains=None, law=None):
        """(table (n, M, N_EV), breakdown). Force family: `inner_gains` (n, 4, N_INNER) gives each
        candidate its own inner loop (one batch call per distinct inner set), or None."""
        kw = {"actuator": actuator} if registry.get(controller).family == registry.FAMILY_FORCE else {}
        lw = None if law is None else np.atleast_2d(np.asarray(law, dtype=np.float64))
        if inner_gains is None:
            table = evaluate_batch(self.vehicle, self.batch, controller, gains, config=self.config,
                                   validate=validate, law=lw, **kw).table
        else:
            inner = np.asarray(inner_gains, dtype=np.float64)
            g = np.asarray(gains)
            table = np.empty((inner.shape[0], len(self.excitations), self.passive.shape[-1]))
            uniq, inv = np.unique(inner.reshape(inner.shape[0], -1), axis=0, return_inverse=True)
            for u in range(uniq.shape[0]):
                rows = np.flatnonzero(inv.reshape(-1) == u)
                table[rows] = evaluate_batch(self.vehicle, self.batch, controller, np.ascontiguousarray(g[rows]),
                                             config=self.config, validate=validate, inner_gains=inner[rows[0]],
                                             law=None if lw is None else lw[rows if lw.shape[0] > 1 else [0]],
                                             **kw).table  # fmt: skip
        return table, road_scores(table, self.passive, objective)


class SuspensionProblem:
    """Batch objective over the gains of `controller` on the training roads of a protocol."""

    def __init__(
        self,
        controller: str,
        roads,
        *,
        mode: str = "per-corner",
        objective: Objective | ComfortObjective | None = None,
        vehicle: VehicleParams | None = None,
        config: ControllerConfig | None = None,
        actuator: str = "hydraulic",
    ):
        if controller not in TUNABLE:
            raise ConfigError(f"controller '{controller}' must be one of {', '.join(TUNABLE)}")
        if mode not in MODES:
            raise ConfigError(f"mode '{mode}' must be one of {', '.join(MODES)}")
        if actuator not in registry.ACTUATORS:
            raise ConfigError(f"actuator '{actuator}' must be one of {', '.join(registry.ACTUATORS)}")
        if actuator != "hydraulic" and controller not in FORCE_CONTROLLERS:
            raise ConfigError(f"controller '{controller}' drives the valve itself; an ideal actuator takes one of "
                              f"{', '.join(FORCE_CONTROLLERS)}")
        self.controller = controller
        self.mode = mode
        self.actuator = actuator
        self.objective = objective or Objective()
        self.vehicle = vehicle or VehicleParams()
        self.config = config or ControllerConfig()
        self.roads = roads if isinstance(roads, RoadSet) else RoadSet(roads, self.vehicle, self.config)
        self.n_evals = 0
        self.n_calls = 0
        self.sim_s = 0.0  # wall time inside evaluate_batch
        self.force = controller in FORCE_CONTROLLERS
        if self.force:
            # The force family's own parameterisation (physical ranges, log10 where they span
            # decades); `mode` does not apply (its per-axle / modal structure is in the coords).
            self.params = ForceParams(controller, self.vehicle)
            self.lower, self.upper, self.dim = self.params.lower.copy(), self.params.upper.copy(), self.params.dim
            return
        b = gain_bounds(controller)
        reps = 4 if mode == "per-corner" else 1
        # Search coordinates: log10 for the gains whose bounds span decades (LOG_COLUMNS), linear
        # otherwise; the box is gain_bounds in those coordinates.
        self.log_columns = np.zeros(N_GAINS, dtype=bool)
        self.log_columns[list(LOG_COLUMNS[controller])] = True
        lo, hi = b[:, 0].copy(), b[:, 1].copy()
        lo[self.log_columns] = np.log10(lo[self.log_columns])
        hi[self.log_columns] = np.log10(hi[self.log_columns])
        self._log = np.tile(self.log_columns, reps)
        self.lower = np.tile(lo, reps)
        self.upper = np.tile(hi, reps)
        self.dim = self.lower.size

    def to_gains(self, X) -> np.ndarray:
        """(n, D) points -> (n, 4, 8) gain arrays (clipped to the bounds)."""
        X = np.atleast_2d(np.asarray(X, dtype=np.float64))
        if X.shape[1] != self.dim:
            raise ConfigError(f"points must have {self.dim} columns ({self.mode}), got {X.shape[1]}")
        X = np.clip(X, self.lower, self.upper)
        glo, ghi = self._gain_box()
        # 10 ** log10(b) can miss b by an ulp: a point on the box's face is exactly the bound.
        X = np.where(X >= self.upper, ghi, np.where(X <= self.lower, glo, np.where(self._log, 10.0 ** X, X)))
        if self.mode == "shared":
            return np.ascontiguousarray(np.repeat(X[:, None, :], 4, axis=1))
        return np.ascontiguousarray(X.reshape(X.shape[0], 4, N_GAINS))

    def _gain_box(self):
        b = gain_bounds(self.controller)
        reps = self.dim // N_GAINS
        return np.tile(b[:, 0], reps), np.tile(b[:, 1], reps)

    def from_gains(self, gains) -> np.ndarray:
        """A GainSet or (4, 8) array -> a point in search coordinates (corner 0 in shared mode)."""
        a = gains.to_array() if isinstance(gains, GainSet) else np.asarray(gains, dtype=np.float64).reshape(4, N_GAINS)
        x = a[0].copy() if self.mode == "shared" else a.reshape(-1).copy()
        x[self._log] = np.log10(x[self._log])
        return x

    def gain_set(self, x, provenance: dict | None = None):
        """The gain document of point x: a GainSet (afsmc, smc, afsmc-force with its inner block)
        or a skyhook / LQR gain dict (force_params.ForceParams.document)."""
        if self.force:
            return self.params.document(x, dict(provenance or {}))
        return GainSet.from_array(self.controller, self.to_gains(x)[0], provenance)

    def evaluate(self, X) -> RoadBreakdown:
        t0 = time.perf_counter()
        if self.force:
            g, inner, law = self.params.candidates(X)
            _, br = self.roads.evaluate(self.controller, g, self.objective, actuator=self.actuator, inner_gains=inner,
                                        law=law)
        else:
            g = self.to_gains(X)
            _, br = self.roads.evaluate(self.controller, g, self.objective)
        self.sim_s += time.perf_counter() - t0
        self.n_evals += g.shape[0]
        self.n_calls += 1
        return br

    def __call__(self, X) -> np.ndarray:
        return self.evaluate(X).score.mean(axis=1)


def arm_inputs(controller: str, gains):
    """(gains (1, ...) for evaluate_batch, inner gains (1, 4, N_INNER) or None, equivalent
    control (1, N_EQ) or None) of one arm: a GainSet, a (4, 8) array, a law parameter vector, a
    skyhook / LQR gain dict or a gain file."""
    if controller == "passive":
        return np.zeros((1, 4, N_GAINS)), None, None
    spec = registry.get(controller)
    if spec.gain_kind in ("skyhook", "lqr"):
        if isinstance(gains, dict):
            from firmware_model import outer_laws as ol

            law = ol.lqr_params_from_dict(gains) if spec.gain_kind == "lqr" else ol.skyhook_params_from_dict(gains)
        else:
            law = registry.resolve_gains(controller, gains)
        return np.asarray(law, dtype=np.float64)[None], None, None
    if spec.family == registry.FAMILY_FORCE:
        gs = registry.resolve_gains(controller, gains)
        return (gs.to_array()[None], (None if gs.inner is None else gs.inner_array()[None]),
                None if gs.equivalent is None else gs.equivalent_array()[None])
    g = gains.to_array() if isinstance(gains, GainSet) else np.asarray(gains, dtype=np.float64).reshape(4, N_GAINS)
    return g[None], None, None


def score_arm(roads: RoadSet, controller: str, gains, objective, *, actuator: str = "hydraulic") -> dict:
    """Objective and its parts for one gain set (or passive) on a road set; with a
    ComfortObjective also the mean comfort ratios, the worst tyre ratio and the feasible roads."""
    g, inner, law = arm_inputs(controller, gains)
    table, br = roads.evaluate(controller, g, objective, validate=controller != "passive",
                               actuator=actuator, inner_gains=inner, law=law)  # fmt: skip
    extra = {}
    if isinstance(objective, ComfortObjective):
        extra = {k: float(np.mean(getattr(br, k)[0])) for k in ("comfort", "heave_n", "roll_n", "pitch_n")}
        extra["tyre_n_max"] = float(np.max(br.tyre_n[0]))
        extra["feasible_roads"] = int(np.sum(br.feasible[0]))
        extra["roads"] = int(br.feasible.shape[1])
    return extra | {
        "cost": float(br.score[0].mean()),
        "cost1_n": float(np.mean(br.cost1_n[0])),
        "cost2_n": float(np.mean(br.cost2_n[0])),
        "penalty": float(np.mean(br.penalty[0])),
        "diverged_roads": int(np.sum(br.diverged[0])),
        "travel_max_m": float(np.max(table[0, :, EV_TRAVEL_MAX])),
        "saturation_max": float(np.max(table[0, :, EV_SAT_FRAC])),
        "pressure_ratio_max": float(np.max(table[0, :, EV_PRESSURE_MAX])),
        "per_road": [float(s) for s in br.score[0]],
    }


__all__ = [
    "COMFORT_TRAINING",
    "COMFORT_VALIDATION",
    "CONTROLLERS",
    "FORCE_CONTROLLERS",
    "TUNABLE",
    "ComfortObjective",
    "arm_inputs",
    "MODES",
    "PROTOCOLS",
    "Objective",
    "Protocol",
    "RoadBreakdown",
    "RoadCase",
    "RoadSet",
    "SuspensionProblem",
    "CORNER_NAMES",
    "get_protocol",
    "road_scores",
    "score_arm",
]
