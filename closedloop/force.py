"""Runs of the inner force loop (issue 12) for the gates and studies: any outer law (including
the measurement laws: Fd = 0, a simple skyhook, a sine demand) through the inner loop or onto
the ideal force actuator, with sensor noise and delay; and the robustness corners the loop must
survive. Every run goes through the one sample step (closedloop.step), like all loops.
"""

from __future__ import annotations

import numpy as np

from afsmc_common import SAMPLE_PERIOD_S, ConfigError
from firmware_model import force_loop as fl
from firmware_model.config import ControllerConfig
from firmware_model.gains import GainSet, default_gains, default_inner_gains
from plant.params import VehicleParams
from plant.sim import Excitation

from . import registry
from .loop import LoopResult, run_controller

ACTUATORS = registry.ACTUATORS

#: (N_INNER_GAINS,) the default inner gains (firmware_model.gains.DEFAULT_INNER), IG_* order.
DEFAULT_INNER_GAINS = default_inner_gains()[0].to_tuple()


def run_force_loop(
    vehicle: VehicleParams,
    excitation: Excitation,
    outer: str = "afsmc",
    *,
    inner_gains: np.ndarray | None = None,
    inner_config: fl.InnerLoopConfig | None = None,
    gains: GainSet | None = None,
    law: np.ndarray | None = None,
    config: ControllerConfig | None = None,
    actuator: str = "hydraulic",
    c_sky_ns_per_m: float = 0.0,
    sine_amp_n: float = 0.0,
    sine_freq_hz: float = 0.0,
    sensor_noise: dict | None = None,
    sensor_delay: bool = False,
    noise_seed: int = 0,
    memory_len: int = 64,
    dt_s: float = SAMPLE_PERIOD_S,
) -> LoopResult:
    """One closed-loop run: outer law `outer` (force_loop.OUTER_KINDS) through the inner force
    loop, or with `actuator="ideal"` straight onto an ideal force actuator. Measurement laws:
    "zero" (Fd = 0), "sky-simple" (Fd = -c_sky_ns_per_m Zj'), "sine" (Fd = sine_amp_n sin(2 pi f
    t)). inner_gains: (4, N_INNER_GAINS) or (N_INNER_GAINS,) (None: `gains.inner` if the gain set
    has an inner block, else the defaults). sensor_noise: standard deviations by channel name
    ("Z", "Zd", "W", "Wd", "F", "PL", "xv"), white, drawn from `noise_seed`."""
    if outer not in fl.OUTER_KINDS:
        raise ConfigError(f"outer law '{outer}' must be one of {', '.join(fl.OUTER_KINDS)}")
    if actuator not in ACTUATORS:
        raise ConfigError(f"actuator '{actuator}' must be one of {', '.join(ACTUATORS)}")
    kind = fl.OUTER_KINDS[outer]
    if outer in ("smc", "afsmc"):
        gains = default_gains(outer) if gains is None else gains
        if gains.controller != outer:
            raise ConfigError(f"gains are for controller '{gains.controller}', but the outer law is '{outer}'")
    if outer in ("skyhook", "lqr") and law is None:
        law = registry.resolve_gains(outer)
    ctrl = fl.ForceLoopController(kind, gains=gains, law=law, config=config, ideal=actuator == "ideal",
                                  inner_gains=inner_gains, inner_config=inner_config, memory_len=memory_len,
                                  c_sky_ns_per_m=c_sky_ns_per_m, sine_amp_n=sine_amp_n, sine_freq_hz=sine_freq_hz,
                                  name=outer)
    # Any force-family registry name runs the same kernel; the controller object carries the law.
    res = run_controller(vehicle, excitation, ctrl, "afsmc-force", dt_s=dt_s, sensor_noise=sensor_noise,
                         sensor_delay=sensor_delay, noise_seed=noise_seed)
    res.controller = f"{outer}+{'ideal' if actuator == 'ideal' else 'force-loop'}"
    return res


def robustness_corners(vehicle: VehicleParams | None = None) -> list[tuple[str, VehicleParams]]:
    """The plants the inner loop must survive with its nominal model (issue 12): each actuator
    parameter the loop's model uses +-10 % on its own, body mass and inertias +-15 %, and four
    combined corners (the errors that all raise, or all lower, the piston-flow feedforward the
    plant needs, each with the heavier and the lighter body)."""
    v = vehicle or VehicleParams()
    act = ("oil_sigma", "piston_area_m2", "flow_gamma", "valve_gain_m_per_v", "valve_tau_s", "supply_pressure_pa")
    out = []
    for name in act:
        for s in (0.1, -0.1):
            out.append((f"{name}{s:+.0%}", v.replace(**{name: getattr(v, name) * (1 + s)})))

    def body(s):
        return {"sprung_mass_kg": v.sprung_mass_kg * (1 + s), "roll_inertia_kgm2": v.roll_inertia_kgm2 * (1 + s),
                "pitch_inertia_kgm2": v.pitch_inertia_kgm2 * (1 + s)}

    for s in (0.15, -0.15):
        out.append((f"body{s:+.0%}", v.replace(**body(s))))
    # the plant needs more feedforward flow per dv: more sigma Ap, less gamma sqrt(Psup) (and a
    # slower, weaker valve); then the opposite
    more = {"oil_sigma": 1.1, "piston_area_m2": 1.1, "flow_gamma": 0.9, "supply_pressure_pa": 0.9,
            "valve_gain_m_per_v": 0.9, "valve_tau_s": 1.1}
    less = {k: 2.0 - f for k, f in more.items()}
    for tag, fac in (("flow-need+", more), ("flow-need-", less)):
        for s in (0.15, -0.15):
            ch = {k: getattr(v, k) * f for k, f in fac.items()}
            ch.update(body(s))
            out.append((f"{tag} body{s:+.0%}", v.replace(**ch)))
    return out
