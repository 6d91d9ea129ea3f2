"""Travel and contact limits of a recorded run: bump-stop contacts and tyre lift-off per corner.

The plant (plant/model.py `_corner`) has bump stops `bump_stop_jounce_m` / `bump_stop_rebound_m`
either side of static and a tyre that cannot pull (total force = static load + dynamic term
>= 0); this module counts, from a recorded `plant.sim.SimResult` (or a closed loop's
`LoopResult`), the samples at which a corner was in either regime, with the same expressions
the kernel branches on, and formats the one-line warning the CLI prints.

A sample is the state at t = k dt_s (1 kHz): a contact shorter than one sample, between two
samples, is not seen (a stop contact or a wheel's flight lasts tens of ms).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from afsmc_common import CORNERS

from . import comfort
from .model import X_W, X_WD
from .params import ConfigError, VehicleParams


@dataclass(frozen=True)
class LimitEvents:
    """Per corner (FL, FR, RR, RL): samples in contact with a stop / with the tyre off the ground,
    and events (runs of consecutive such samples). `n_samples` is the run's length."""

    n_samples: int
    stop_samples: tuple[int, int, int, int]
    stop_events: tuple[int, int, int, int]
    liftoff_samples: tuple[int, int, int, int]
    liftoff_events: tuple[int, int, int, int]
    stop_any_samples: int  # samples with a stop contact at any corner
    liftoff_any_samples: int  # samples with a lift-off at any corner

    @property
    def any(self) -> bool:
        return self.stop_any_samples > 0 or self.liftoff_any_samples > 0

    def as_dict(self) -> dict:
        out = {"samples": self.n_samples, "bumpstop_samples": self.stop_any_samples,
               "liftoff_samples": self.liftoff_any_samples}
        for j, c in enumerate(CORNERS):
            out[f"bumpstop_samples_{c}"] = self.stop_samples[j]
            out[f"bumpstop_events_{c}"] = self.stop_events[j]
            out[f"liftoff_samples_{c}"] = self.liftoff_samples[j]
            out[f"liftoff_events_{c}"] = self.liftoff_events[j]
        return out


def stop_contact(travel_m: np.ndarray, vehicle: VehicleParams) -> np.ndarray:
    """Boolean array: travel Z - W past a stop (the kernel's `dl > rebound or dl < -jounce`)."""
    travel_m = np.asarray(travel_m, dtype=np.float64)
    return (travel_m > vehicle.bump_stop_rebound_m) | (travel_m < -vehicle.bump_stop_jounce_m)


def tyre_force_dynamic_n(W, W_dot, road_m, road_rate_mps, vehicle: VehicleParams) -> np.ndarray:
    """The unclamped dynamic tyre force on each wheel, -Kt (W - r) - Ct (W' - r'), (N, 4), N
    (upwards; the kernel's expression, term for term, so the comparison below is the kernel's)."""
    kt, ct = vehicle.tyre_stiffness_n_per_m, vehicle.tyre_damping_ns_per_m
    return -kt * (np.asarray(W) - road_m) - ct * (np.asarray(W_dot) - road_rate_mps)


def lifted(W, W_dot, road_m, road_rate_mps, vehicle: VehicleParams) -> np.ndarray:
    """Boolean (N, 4): the tyre's total force static load + dynamic term would be tensile, so the
    plant holds it at 0 (the wheel is off the ground)."""
    return tyre_force_dynamic_n(W, W_dot, road_m, road_rate_mps, vehicle) < -vehicle.static_tyre_loads_n()


def applied_dynamic_tyre_loads_n(W, W_dot, road_m, road_rate_mps, vehicle: VehicleParams) -> np.ndarray:
    """The dynamic tyre load the plant applies, Kt (W - r) + Ct (W' - r') capped at the static
    load (a wheel in the air has lost its static load and no more), (N, 4), N."""
    return comfort.dynamic_tyre_loads_n(W, W_dot, road_m, road_rate_mps, vehicle)


def _events(flags: np.ndarray) -> np.ndarray:
    """Runs of True per column of an (N, 4) boolean array."""
    if flags.shape[0] == 0:
        return np.zeros(flags.shape[1], dtype=np.int64)
    starts = flags[1:] & ~flags[:-1]
    return starts.sum(axis=0) + flags[0]


def limit_events(result, vehicle: VehicleParams) -> LimitEvents:
    """Stop contacts and lift-offs of a SimResult / LoopResult recorded on `vehicle`."""
    if not isinstance(vehicle, VehicleParams):
        raise ConfigError(f"limit_events needs the run's VehicleParams, got {type(vehicle).__name__}")
    x = np.asarray(result.x)
    n = x.shape[0]
    stop = stop_contact(result.Z - result.W, vehicle)
    lift = lifted(x[:, X_W : X_W + 4], x[:, X_WD : X_WD + 4], result.road_m, result.road_rate_mps, vehicle)

    def four(a):
        return tuple(int(v) for v in a)

    return LimitEvents(n, four(stop.sum(axis=0)), four(_events(stop)), four(lift.sum(axis=0)), four(_events(lift)),
                       int(np.any(stop, axis=1).sum()), int(np.any(lift, axis=1).sum()))


def limit_warning(events: LimitEvents, label: str = "") -> str | None:
    """One line naming the corners that hit a stop or lifted off, or None for a run that did not:
    `warning: bump stop hit on FL (80 samples), RR (43 samples); tyre lift-off on FL (4 samples)`."""
    parts = []
    for what, counts in (("bump stop hit on", events.stop_samples), ("tyre lift-off on", events.liftoff_samples)):
        hit = [f"{c} ({k} sample{'s' if k != 1 else ''})" for c, k in zip(CORNERS, counts) if k]
        if hit:
            parts.append(f"{what} {', '.join(hit)}")
    if not parts:
        return None
    where = f" ({label})" if label else ""
    return f"warning{where}: {'; '.join(parts)}"


def run_warning(result, vehicle: VehicleParams, label: str = "") -> str | None:
    """limit_warning of a recorded run (what `afsmc simulate`, `demo` and `hil session` print)."""
    return limit_warning(limit_events(result, vehicle), label)
