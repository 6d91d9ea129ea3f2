"""The plant advanced one controller sample at a time, for a controller outside the compiled
loop: a Python controller object (`run_stepwise`) or an ECU across a CAN bus (the HIL plant
node). Each `step(u)` is one call of closedloop.step.sample_step with the command held, so the
stepwise and fused loops are the same computation (tested bit-identical).
"""

from __future__ import annotations

import numpy as np

from afsmc_common import SAMPLE_PERIOD_S, ConfigError, check_sample_period
from afsmc_common.jit import compiled_entry_point
from firmware_model import reference as ref
from plant import model
from plant.params import VehicleParams
from plant.sensors import N_SENSORS
from plant.sim import Excitation, check_sub_step, raise_diverged, substeps_per_sample

from . import step
from .loop import LoopResult, result_from_record


class PlantStepper:
    """`sensors()` of the current sample, then `step(u)` to hold u over it and move on."""

    def __init__(self, vehicle: VehicleParams, excitation: Excitation, *, actuated: bool,
                 dt_s: float = SAMPLE_PERIOD_S):
        self.vehicle = vehicle
        self.excitation = excitation
        self.actuated = bool(actuated)
        self.dt_s = check_sample_period(dt_s)
        self.n_sub = substeps_per_sample(dt_s, excitation.dt_sub_s)
        self.n_samples = excitation.n_sub_steps // self.n_sub
        check_sub_step(vehicle.to_array(), excitation.dt_sub_s, model.ACT_HYDRAULIC if self.actuated else model.ACT_NONE,
                       bypass=self.actuated)  # the HIL's failsafe opens the bypass
        self._plant = step.new_plant(vehicle.to_array(), self.actuated)  # bool: none or hydraulic
        # The same plant (shared arrays) with the failsafe bypass valve open (plant.model.ACT_BYPASS).
        self._plant_bypass = self._plant._replace(mode=np.int64(model.ACT_BYPASS)) if self.actuated else self._plant
        self._exo = step.exo_of(excitation, self.n_sub)
        self._quant = step.can_quant(False)  # the HIL's frames quantise; the stepper does not
        self._io = step.new_io()
        self._ctrl = step.held_controller()
        self._rec = step.new_record(self.n_samples)
        self.k = 0
        self._smodel = step.EXACT_SENSORS
        # step.sample_step per plant variant (bypass False / True): the dispatcher at the first
        # call, then its compiled entry point (afsmc_common.jit: no per-call typing, ~9 us a sample)
        self._calls = {False: step.sample_step, True: step.sample_step}
        step.sense(0, self._plant, self._quant, self._smodel, self._io)

    @property
    def x(self) -> np.ndarray:
        """The plant state at the current sample (the stepper's own array)."""
        return self._plant.x

    @property
    def done(self) -> bool:
        return self.k >= self.n_samples

    def sensors(self) -> np.ndarray:
        """The sensor values at the current sample (a fresh array)."""
        return self._io.sensors.copy()

    def actuator_sensors(self) -> np.ndarray:
        """The actuator's transducers at the current sample, [PL Pa, xv m] per corner (4, 2), a
        fresh array (what the HIL's actuator-sensor frame carries; zeros without an actuator)."""
        return self._io.full[:, N_SENSORS:].copy()

    def step(self, u_v: np.ndarray, bypass: bool = False) -> None:
        """Record sample k with command u held over it, then advance to sample k + 1. `bypass`:
        the failsafe valve connects the actuator's chambers over this sample (the HIL's failsafe)."""
        if self.done:
            raise ConfigError(f"the run has {self.n_samples} samples; it is over")
        if self.actuated:
            self._io.u[:] = np.asarray(u_v, dtype=np.float64)
        else:
            self._io.u[:] = 0.0
        k = self.k
        plant = self._plant_bypass if bypass else self._plant
        call = self._calls[bypass]
        status = call(k, k, self._ctrl, plant, self._exo, self._quant, self._smodel, self._io, self._rec)
        if call is step.sample_step:  # the first call: compiled or loaded; the next ones skip the typing
            self._calls[bypass] = compiled_entry_point(
                step.sample_step, (k, k, self._ctrl, plant, self._exo, self._quant, self._smodel, self._io, self._rec))
        if status != 0:
            raise_diverged(status, k, self._plant.x, self.dt_s)
        self.k += 1

    def result(self, controller: str = "passive", diag=None, sensors=None) -> LoopResult:
        n = self.k
        res = result_from_record(self._rec, n, self.excitation, self.n_sub, self.dt_s, controller,
                                 sensors=sensors)
        res.x, res.y, res.u = res.x.copy(), res.y.copy(), res.u.copy()
        res.diag = np.zeros((n, 4, ref.N_DIAG)) if diag is None else diag
        if sensors is None:
            res.sensors = res.sensors.copy()
        return res


def run_stepwise(vehicle, excitation, ctrl, *, can_quantization=False, dt_s=SAMPLE_PERIOD_S, name=None) -> LoopResult:
    """Python-level loop: controller object `ctrl.step(sensors) -> u` per sample, with the frames'
    quantisation done by the CAN codec (the HIL's semantics). A force-family controller (registry
    `inner_loop`) reads the corner sensors and then the actuator's PL and xv, (4, 7), as its ECU
    does from the sensor and actuator-sensor frames."""
    from . import registry

    if can_quantization:
        from canframes.codec import quantize_act_sensors, quantize_command, quantize_sensors
    name = name or getattr(ctrl, "name", "controller")
    inner = name in registry.CONTROLLERS and registry.get(name).inner_loop
    if inner and getattr(ctrl, "ideal", False):
        raise ConfigError(f"run_stepwise drives the hydraulic actuator; '{name}' was built for the ideal one")
    plant = PlantStepper(vehicle, excitation, actuated=name != "passive", dt_s=dt_s)
    n = plant.n_samples
    diag = np.zeros((n, 4, ref.N_DIAG))
    sensors_rec = np.zeros((n, 4, N_SENSORS))
    while not plant.done:
        s = plant.sensors()
        if can_quantization:
            s = quantize_sensors(s)
        k = plant.k
        sensors_rec[k] = s
        if inner:
            a = plant.actuator_sensors()
            s = np.concatenate([s, quantize_act_sensors(a) if can_quantization else a], axis=1)
        u = ctrl.step(s)
        if can_quantization:
            u = quantize_command(u)
        d = getattr(ctrl, "diag", None)
        if d is not None:
            diag[k, :, : d.shape[1]] = d[:, : ref.N_DIAG]
        plant.step(u)
    return plant.result(name, diag, sensors_rec)
