"""The comfort objective (issue 12): ISO 2631-1 comfort normalised by passive on the same road.

Pure functions on named per-run values (plant.comfort.COMFORT_KEYS plus the paper's costs and the
saturation share); no plant, no controller. The batch evaluator (closedloop/evaluate.py, EV_INDEX columns,
hydraulic or ideal actuator) produces them; `columns` turns its table into the dict these
functions take.

Per road r of candidate i:

    ratios      heave = Wk heave RMS / passive's, roll / pitch = weighted (We x 0.63 / 0.40 m/rad)
                RMS / passive's (passive's floored at COMFORT_FLOOR_MPS2, so a road that hardly
                excites a mode cannot make its ratio explode)
    comfort     combine = "total" (the default): the ratio of ISO 2631-1's vibration total value
                (clause 8.2.3, the rotational axes with their multiplying factors, 8.2.2.2)
                    c = a_v / a_v,passive,  a_v = sqrt(heave_wk^2 + roll_w^2 + pitch_w^2)
                (roll_w, pitch_w already carry 0.63 / 0.40 m/rad), so each axis weighs by its share
                of the ride the occupant feels (measured on the training roads: heave 0.4-0.84,
                roll 0.12-0.59, pitch 0.00-0.09 of passive's a_v^2);
                combine = "weighted": c = (w_h heave + w_r roll + w_p pitch) / (w_h + w_r + w_p), a
                mean of the three ratios, in which the multiplying factors cancel (the files tuned
                before the fifth session used it with 0.5 / 0.25 / 0.25: pitch, ~1 % of a_v^2,
                weighed as much as roll)
    constraints peak travel <= max(travel_limit_m, passive's on r)   (a road on which passive
                    itself needs more travel allows as much as passive uses)
                tyre load RMS (worst corner) <= tyre_ratio_limit x passive's
                saturation share <= saturation_limit
                command power above 50 Hz <= hf_limit (no limit cycle; issue 12 gate c)
                each limit x (1 - margin) when training with a margin
    score       s = c + K_pen * sum of relative violations; DIVERGED -> diverged_cost

The objective is the mean of s over the roads: passive scores exactly 1. No term rewards travel
or body displacement. The paper's cost1 / cost2 ratios are carried along for reporting only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from plant.params import ConfigError

#: Passive comfort values below this are floored before dividing (m/s^2). ISO 2631-1 Annex C
#: calls < 0.315 m/s^2 "not uncomfortable"; 1e-3 is far below any road of interest.
COMFORT_FLOOR_MPS2 = 1e-3

#: How the three axes combine into one comfort figure (ComfortObjective.combine).
COMBINE_MODES = ("total", "weighted")

KEYS = (
    "heave_wk_rms", "roll_w_rms", "pitch_w_rms", "heave_rms", "roll_rms", "pitch_rms",
    "tyre_load_rms_n", "travel_max_m", "command_hf_fraction", "saturation_fraction",
    "cost1", "cost2", "diverged",
)  # fmt: skip


@dataclass(frozen=True)
class ComfortObjective:
    """Weights and limits of the comfort objective (module docstring)."""

    #: "total": ISO 2631-1's vibration total value ratio; "weighted": the weights below.
    combine: str = "total"
    heave_weight: float = 0.5
    roll_weight: float = 0.25
    pitch_weight: float = 0.25
    travel_limit_m: float = 0.08
    tyre_ratio_limit: float = 1.2
    saturation_limit: float = 0.05
    hf_limit: float = 0.05
    penalty_weight: float = 10.0
    diverged_cost: float = 1.0e3
    #: Tightens the peak constraints (travel, saturation, command HF) by this share (training
    #: with margin, so that held-out runs, whose peaks are larger and rarer, stay feasible):
    #: limit x (1 - margin).
    margin: float = 0.0
    #: The same for the tyre load limit, an RMS ratio: it moves little between a 5 s training run
    #: and a 10 s held-out one (afsmc-force: max 1.024 training, 1.028 held out), so the peaks'
    #: margin would spend comfort on a constraint that is not at risk (15 % turns 1.2 into 1.02).
    #: None: `margin`.
    rms_margin: float | None = None

    def __post_init__(self) -> None:
        checks = (
            ("heave_weight", 0.0, 1e6), ("roll_weight", 0.0, 1e6), ("pitch_weight", 0.0, 1e6),
            ("travel_limit_m", 1e-6, 1.0), ("tyre_ratio_limit", 1e-3, 100.0),
            ("saturation_limit", 1e-6, 1.0), ("hf_limit", 1e-6, 1.0),
            ("penalty_weight", 0.0, 1e9), ("diverged_cost", 1.0, 1e12), ("margin", 0.0, 0.5),
        ) + ((("rms_margin", 0.0, 0.5),) if self.rms_margin is not None else ())  # fmt: skip
        for name, lo, hi in checks:
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise ConfigError(f"comfort objective {name} = {v!r} is out of range [{lo:g}, {hi:g}]")
        if self.combine not in COMBINE_MODES:
            raise ConfigError(f"comfort objective combine = {self.combine!r} must be one of {', '.join(COMBINE_MODES)}")
        if self.heave_weight + self.roll_weight + self.pitch_weight <= 0.0:
            raise ConfigError("comfort objective weights must not all be zero")


@dataclass
class ComfortBreakdown:
    """Per-road parts of the score of n candidates (arrays (n, M))."""

    score: np.ndarray
    comfort: np.ndarray  # the comfort ratio (vibration total value or weighted mean of the three)
    heave_n: np.ndarray  # Wk heave / passive
    roll_n: np.ndarray
    pitch_n: np.ndarray
    tyre_n: np.ndarray  # tyre load RMS / passive
    penalty: np.ndarray
    feasible: np.ndarray  # bool: every constraint met
    diverged: np.ndarray  # bool
    cost1_n: np.ndarray  # paper's cost1 / passive (reported, not scored)
    cost2_n: np.ndarray


def columns(table: np.ndarray, index: dict[str, int]) -> dict[str, np.ndarray]:
    """Named views of a result table (..., n_columns) given {key: column} (missing keys skipped)."""
    t = np.asarray(table, dtype=np.float64)
    return {k: t[..., c] for k, c in index.items() if k in KEYS}


def _ratio(a, p, floor=0.0):
    with np.errstate(divide="ignore", invalid="ignore"):
        return a / np.maximum(p, floor)[None, :]


def comfort_scores(active: dict, passive: dict, objective: ComfortObjective) -> ComfortBreakdown:
    """Scores of n candidates on M roads: active values (n, M), passive's (M,), by key."""
    for k in ("heave_wk_rms", "roll_w_rms", "pitch_w_rms", "tyre_load_rms_n", "travel_max_m"):
        if k not in active or k not in passive:
            raise ConfigError(f"comfort objective needs '{k}' for the candidates and for passive")
    a = {k: np.atleast_2d(np.asarray(v, dtype=np.float64)) for k, v in active.items()}
    p = {k: np.atleast_1d(np.asarray(v, dtype=np.float64)) for k, v in passive.items()}
    ob = objective
    shape = a["heave_wk_rms"].shape
    zeros = np.zeros(shape)
    heave = _ratio(a["heave_wk_rms"], p["heave_wk_rms"], COMFORT_FLOOR_MPS2)
    roll = _ratio(a["roll_w_rms"], p["roll_w_rms"], COMFORT_FLOOR_MPS2)
    pitch = _ratio(a["pitch_w_rms"], p["pitch_w_rms"], COMFORT_FLOOR_MPS2)
    if ob.combine == "total":
        a_v = np.sqrt(a["heave_wk_rms"] ** 2 + a["roll_w_rms"] ** 2 + a["pitch_w_rms"] ** 2)
        p_v = np.sqrt(p["heave_wk_rms"] ** 2 + p["roll_w_rms"] ** 2 + p["pitch_w_rms"] ** 2)
        comfort = _ratio(a_v, p_v, COMFORT_FLOOR_MPS2)
    else:
        wsum = ob.heave_weight + ob.roll_weight + ob.pitch_weight
        comfort = (ob.heave_weight * heave + ob.roll_weight * roll + ob.pitch_weight * pitch) / wsum
    tyre = _ratio(a["tyre_load_rms_n"], p["tyre_load_rms_n"], 1e-9)
    keep = 1.0 - ob.margin
    travel_lim = keep * np.maximum(ob.travel_limit_m, p["travel_max_m"])[None, :]
    sat_lim, hf_lim = keep * ob.saturation_limit, keep * ob.hf_limit
    with np.errstate(invalid="ignore"):
        v_travel = np.maximum(0.0, a["travel_max_m"] / travel_lim - 1.0)
        keep_rms = 1.0 - (ob.margin if ob.rms_margin is None else ob.rms_margin)
        v_tyre = np.maximum(0.0, tyre / (keep_rms * ob.tyre_ratio_limit) - 1.0)
        v_sat = np.maximum(0.0, a.get("saturation_fraction", zeros) - sat_lim) / sat_lim
        v_hf = np.maximum(0.0, a.get("command_hf_fraction", zeros) - hf_lim) / hf_lim
        pen = v_travel + v_tyre + v_sat + v_hf
        score = comfort + ob.penalty_weight * pen
    bad = (a.get("diverged", zeros) > 0.5) | ~np.isfinite(score)
    score = np.where(bad, ob.diverged_cost, score)
    nan = np.full(shape, np.nan)
    c1 = _ratio(a["cost1"], p["cost1"]) if "cost1" in a and "cost1" in p else nan
    c2 = _ratio(a["cost2"], p["cost2"]) if "cost2" in a and "cost2" in p else nan
    return ComfortBreakdown(score, comfort, heave, roll, pitch, tyre, pen, (pen == 0.0) & ~bad, bad, c1, c2)
