"""The fused closed loop of the inner force loop (firmware_model.force_loop) or the ideal actuator.

Same sample semantics as hil.loop._run_float (sensors at t = k dt, command held over the
interval), plus the actuator's transducers (PL, xv), optional additive sensor noise (a table
drawn up front from a seed, so runs are reproducible) and an optional one-sample sensor delay.
With the ideal actuator the plant applies u as a force in N (plant.model.ACT_FORCE) and the
force sensor reads the force applied over the last interval.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from firmware_model import force_loop as fl
from firmware_model import reference as ref
from firmware_model.config import ControllerConfig
from firmware_model.gains import CORNER_NAMES, N_GAINS, GainSet, InnerGains, default_gains, default_inner_gains
from hil.loop import LoopResult, _read_sensors, _record_and_advance
from plant import model
from plant.model import N_SAMPLE_OUT, N_X, STATUS_OK
from plant.params import ConfigError, VehicleParams
from plant.sim import Excitation, raise_diverged, substeps_per_sample
from plant.transducers import N_ACT_SENSORS, read_actuator_sensors

ACTUATORS = ("hydraulic", "ideal")


class InnerLoopResult(LoopResult):
    """LoopResult of an inner-loop run: its diagnostics columns are force_loop.DIAG_COLUMNS."""

    def arrays(self) -> dict[str, np.ndarray]:
        out = super().arrays()
        for name in ref.DIAG_COLUMNS:
            out.pop(name, None)
        for name, col in fl.DIAG_COLUMNS.items():
            out[name] = self.diag[:, :, col]
        return out
N_LEGACY = 5


@njit(cache=True)
def _run_inner(
    x, p, road, rate, torque, n_sub, h_sub, n, kind, ideal, delay, noise,
    gains, cfg, cstate, extra, ig, icfg, gl_w, istate, hist, pos,
    x_out, y_out, u_out, diag_out, sensors_out, work, dx, legacy, act, sens, sens_prev, scratch, u,
):
    mode = model.ACT_FORCE if ideal else model.ACT_HYDRAULIC
    for k in range(n):
        _read_sensors(x, p, True, legacy)
        read_actuator_sensors(x, mode, act)
        for j in range(4):
            for i in range(N_LEGACY):
                sens[j, i] = legacy[j, i]
            for i in range(N_ACT_SENSORS):
                sens[j, N_LEGACY + i] = act[j, i]
            if ideal:
                sens[j, fl.S_F] = u[j]  # the force applied over the last interval
            for i in range(fl.N_INNER_SENSORS):
                sens[j, i] += noise[k, j, i]
        if delay:
            for j in range(4):
                for i in range(fl.N_INNER_SENSORS):
                    t = sens[j, i]
                    sens[j, i] = sens_prev[j, i] if k > 0 else t
                    sens_prev[j, i] = t
        fl.step_inner(kind, ideal, sens, gains, cfg, cstate, extra, ig, icfg, gl_w, istate, hist, pos, scratch, u, diag_out[k])
        status = _record_and_advance(
            k, x, u, sens, p, mode, road, rate, torque, n_sub, h_sub,
            x_out, y_out, u_out, sensors_out, work, dx,
        )
        if status != STATUS_OK:
            return status, k
    return STATUS_OK, n


def run_force_loop(
    vehicle: VehicleParams,
    excitation: Excitation,
    outer: str = "afsmc",
    *,
    inner_gains: np.ndarray | None = None,
    inner_config: fl.InnerLoopConfig | None = None,
    gains: GainSet | None = None,
    config: ControllerConfig | None = None,
    actuator: str = "hydraulic",
    c_sky_ns_per_m: float = 0.0,
    sine_amp_n: float = 0.0,
    sine_freq_hz: float = 0.0,
    sensor_noise: dict | None = None,
    sensor_delay: bool = False,
    noise_seed: int = 0,
    memory_len: int = 64,
    dt_s: float = 1e-3,
) -> LoopResult:
    """One closed-loop run: outer law `outer` (fl.OUTER_KINDS) through the inner force loop, or
    with `actuator="ideal"` straight onto an ideal force actuator. Measurement laws: "zero"
    (Fd = 0), "sky-simple" (Fd = -c_sky_ns_per_m Zj'), "sine" (Fd = sine_amp_n sin(2 pi f t)).

    inner_gains: (4, fl.N_INNER_GAINS) or (N_INNER_GAINS,) for all corners (None: `gains.inner`
    if the gain set has an inner block, else `DEFAULT_INNER_GAINS`). sensor_noise: standard deviations by channel
    name ("Z", "Zd", "W", "Wd", "F", "PL", "xv"), white, drawn from `noise_seed`.
    """
    if outer not in fl.OUTER_KINDS:
        raise ConfigError(f"outer law '{outer}' must be one of {', '.join(fl.OUTER_KINDS)}")
    if actuator not in ACTUATORS:
        raise ConfigError(f"actuator '{actuator}' must be one of {', '.join(ACTUATORS)}")
    n_sub = substeps_per_sample(dt_s, excitation.dt_sub_s)
    n = excitation.n_sub_steps // n_sub
    kind = fl.OUTER_KINDS[outer]
    config = ControllerConfig() if config is None else config
    if outer in ("smc", "afsmc"):
        gains = default_gains(outer) if gains is None else gains
        if gains.controller != outer:
            raise ConfigError(f"gains are for controller '{gains.controller}', but the outer law is '{outer}'")
        g = gains.to_array()
    else:
        g = np.zeros((4, N_GAINS))
    if inner_gains is None:
        inner_gains = gains.inner_array() if gains is not None and gains.inner is not None else DEFAULT_INNER_GAINS
    ig = np.array(inner_gains, dtype=np.float64)
    if ig.shape == (fl.N_INNER_GAINS,):
        ig = np.tile(ig, (4, 1))
    if ig.shape != (4, fl.N_INNER_GAINS):
        raise ConfigError(f"inner gains must have shape (4, {fl.N_INNER_GAINS}), got {ig.shape}")
    for name, row in zip(CORNER_NAMES, ig):
        InnerGains.from_dict(dict(zip(InnerGains.keys(), (float(v) for v in row))), name)  # bounds
    icfg = (inner_config or fl.InnerLoopConfig(h_s=dt_s)).to_array()
    noise = np.zeros((n, 4, fl.N_INNER_SENSORS))
    if sensor_noise:
        rng = np.random.default_rng(noise_seed)
        names = ("Z", "Zd", "W", "Wd", "F", "PL", "xv")
        for key, sd in sensor_noise.items():
            if key not in names:
                raise ConfigError(f"sensor noise channel '{key}' must be one of {', '.join(names)}")
            noise[:, :, names.index(key)] = rng.normal(0.0, float(sd), size=(n, 4))
    x = np.zeros(N_X)
    x_out = np.zeros((n, N_X))
    y_out = np.zeros((n, N_SAMPLE_OUT))
    u_out = np.zeros((n, 4))
    diag_out = np.zeros((n, 4, ref.N_DIAG))
    sensors_out = np.zeros((n, 4, fl.N_INNER_SENSORS))
    status, k = _run_inner(
        x, vehicle.to_array(), excitation.road_m, excitation.road_rate_mps, excitation.torque_nm,
        n_sub, excitation.dt_sub_s, n, kind, actuator == "ideal", bool(sensor_delay), noise,
        g, config.to_array(), np.zeros((4, ref.N_STATE)), np.array([float(c_sky_ns_per_m), float(sine_amp_n), float(sine_freq_hz), 0.0]),
        ig, icfg, fl.trim_weights(ig, memory_len, dt_s), np.zeros((4, fl.N_ISTATE)),
        np.zeros((4, memory_len)), np.zeros(1, dtype=np.int64),
        x_out, y_out, u_out, diag_out, sensors_out, model.new_work(), np.zeros(N_X),
        np.zeros((4, N_LEGACY)), np.zeros((4, N_ACT_SENSORS)), np.zeros((4, fl.N_INNER_SENSORS)),
        np.zeros((4, fl.N_INNER_SENSORS)), np.zeros(4), np.zeros(4),
    )
    if status != STATUS_OK:
        raise_diverged(status, k, x, dt_s)
    step = 2 * n_sub
    return InnerLoopResult(
        dt_s, x_out, y_out, u_out,
        excitation.road_m[::step][:n].copy(), excitation.road_rate_mps[::step][:n].copy(),
        controller=f"{outer}+{'ideal' if actuator == 'ideal' else 'force-loop'}", diag=diag_out, sensors=sensors_out,
    )


#: (N_INNER_GAINS,) the default inner gains (firmware_model.gains.DEFAULT_INNER), IG_* order.
DEFAULT_INNER_GAINS = default_inner_gains()[0].to_tuple()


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
