"""The offline closed loop: one fused compiled run per controller, plant RK4 sub-steps inside each
controller sample (the step itself is closedloop.step.sample_step, shared by every loop).

`run_closed_loop` runs a controller by name (the registry resolves its gains); `run_controller`
runs a controller object already built (a FixedController with another format table, say). With
`can_quantization`, the controller sees the sensors and the plant the command exactly as the CAN
frames carry them (round half to even, saturate), as in a lockstep HIL session.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from afsmc_common import SAMPLE_PERIOD_S, check_sample_period
from firmware_model import reference as ref
from plant import model
from plant.params import VehicleParams
from plant.sensors import N_SENSORS
from plant.sim import Excitation, SimResult, check_sub_step, raise_diverged, substeps_per_sample

from . import registry, step
from .control import controller_struct  # noqa: F401  (re-exported: callers of the loop use it)
from .registry import CONTROLLER_NAMES  # noqa: F401  (re-exported for callers of the loop)


@dataclass
class LoopResult(SimResult):
    """A closed-loop run: the plant's SimResult plus what the controller saw and said."""

    controller: str = "passive"
    diag: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, ref.N_DIAG)))  # (N, 4, N_DIAG)
    sensors: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, N_SENSORS)))
    #: names of the diag columns (the reference's, or the inner force loop's for the force family)
    diag_columns: dict = field(default_factory=lambda: dict(ref.DIAG_COLUMNS))

    def arrays(self) -> dict[str, np.ndarray]:
        out = super().arrays()
        out["controller"] = np.array(self.controller)
        out["sensors"] = self.sensors
        for name, col in self.diag_columns.items():
            out[name] = self.diag[:, :, col]
        return out


def result_from_record(rec: step.Record, n: int, excitation: Excitation, n_sub: int, dt_s: float,
                       controller: str, sensors: np.ndarray | None = None) -> LoopResult:
    """The first n rows of a Record as a LoopResult (road columns at the sample instants)."""
    stride = 2 * n_sub
    return LoopResult(
        dt_s, rec.x[:n], rec.y[:n], rec.u[:n],
        excitation.road_m[::stride][:n].copy(), excitation.road_rate_mps[::stride][:n].copy(),
        controller=controller, diag=rec.diag[:n], sensors=rec.sensors[:n] if sensors is None else sensors,
    )


def plant_mode(spec: registry.ControllerSpec, ctrl) -> int:
    """The plant's actuator for this controller: none (passive), the ideal force actuator (a
    force-family controller built with ideal=True) or the hydraulic cylinder."""
    if not spec.actuated:
        return model.ACT_NONE
    return model.ACT_FORCE if getattr(ctrl, "ideal", False) else model.ACT_HYDRAULIC


def run_controller(vehicle: VehicleParams, excitation: Excitation, ctrl, name: str, *,
                   can_quantization: bool = False, dt_s: float = SAMPLE_PERIOD_S,
                   sensor_noise: dict | None = None, sensor_delay: bool = False, noise_seed: int = 0) -> LoopResult:
    """The fused loop with a controller object built by the caller (`name` is its registry name).
    sensor_noise: white noise standard deviations by channel ("Z", "Zd", "W", "Wd", "F", "PL",
    "xv"), drawn from noise_seed; sensor_delay: every sensor one sample late."""
    check_sample_period(dt_s)
    spec = registry.get(name)
    config = getattr(ctrl, "config", None)
    if config is not None:
        check_sample_period(config.h_s, "controller config h_s")
    n_sub = substeps_per_sample(dt_s, excitation.dt_sub_s)
    n = excitation.n_sub_steps // n_sub
    mode = plant_mode(spec, ctrl)
    check_sub_step(vehicle.to_array(), excitation.dt_sub_s, mode)
    plant = step.new_plant(vehicle.to_array(), mode)
    rec = step.new_record(n)
    smodel = step.sensor_model(n + 1, sensor_noise, sensor_delay, noise_seed)
    status, k = step.run_samples(n, controller_struct(ctrl, spec), plant, step.exo_of(excitation, n_sub),
                                 step.can_quant(can_quantization), smodel, step.new_io(), rec)
    if status != 0:
        raise_diverged(status, k, plant.x, dt_s)
    res = result_from_record(rec, n, excitation, n_sub, dt_s, name)
    if spec.inner_loop:
        from firmware_model.force_loop import DIAG_COLUMNS

        res.diag_columns = dict(DIAG_COLUMNS)
        if getattr(ctrl, "ideal", False):
            res.controller = f"{name} (ideal actuator)"
    return res


def run_closed_loop(
    vehicle: VehicleParams,
    excitation: Excitation,
    controller: str = "afsmc",
    *,
    gains=None,
    config=None,
    can_quantization: bool = False,
    dt_s: float = SAMPLE_PERIOD_S,
    actuator: str = "hydraulic",
    inner_gains=None,
    sensor_noise: dict | None = None,
    sensor_delay: bool = False,
    noise_seed: int = 0,
) -> LoopResult:
    """The fused closed loop for one run of controller `controller` (a registry name); `gains`
    a GainSet, a gain-file path or None (the controller's defaults). `actuator` ("hydraulic" or
    "ideal") and `inner_gains` apply to the force family (the redesign: outer law through the
    inner force loop); sensor noise and delay to every controller."""
    check_sample_period(dt_s)
    substeps_per_sample(dt_s, excitation.dt_sub_s)  # validate before building a controller
    ctrl = registry.make_controller(controller, gains, config, actuator=actuator, inner_gains=inner_gains)
    return run_controller(vehicle, excitation, ctrl, controller, can_quantization=can_quantization, dt_s=dt_s,
                          sensor_noise=sensor_noise, sensor_delay=sensor_delay, noise_seed=noise_seed)


def warm_up(runs=(("passive", "hydraulic", False),)) -> None:
    """Load or compile the fused loop's kernel (`step.run_samples`) for the given (controller,
    actuator, CAN quantisation) runs: two samples each on a flat road. A caller that will need
    the offline loop later runs this in a second process while it does other work (`afsmc
    demo`: during its HIL sessions), so that on an empty numba cache the two compiles share the
    machine's cores instead of following each other; on a warm cache it only loads."""
    from plant.params import VehicleParams
    from plant.sim import make_excitation

    vehicle = VehicleParams()
    exc = make_excitation("zero", duration_s=2 * SAMPLE_PERIOD_S, vehicle=vehicle)
    for name, actuator, quantised in runs:
        run_closed_loop(vehicle, exc, name, actuator=actuator, can_quantization=quantised)
