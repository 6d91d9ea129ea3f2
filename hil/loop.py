"""The offline closed loop: plant RK4 sub-steps inside each 1 ms controller sample.

Two implementations with the same semantics, tested bit-identical:

- `_run_float`, one fused `@njit` loop (fast: what experiments and the tuner use);
- `PlantStepper` + any controller object with `step(sensors) -> u`, a Python-level loop advancing
  one sample at a time (what the HIL plant node reuses).

Sample k: read the sensors from the state at t = k dt (optionally quantised as the CAN sensor
frame would carry them), run the controller, record, then hold its command over the interval.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit

from firmware_model import reference as ref
from hil.frames._kernels import quantize_into
from plant import model
from plant.model import N_SAMPLE_OUT, N_X, STATUS_OK
from plant.params import ConfigError, VehicleParams
from plant.sim import Excitation, SimResult, raise_diverged, substeps_per_sample

CONTROLLERS = ("passive", "smc", "afsmc", "afsmc-fixed")
_FLOAT_KIND = {"passive": ref.KIND_PASSIVE, "smc": ref.KIND_SMC, "afsmc": ref.KIND_AFSMC}
N_SENSORS = 5


@njit(cache=True)
def _read_sensors(x, p, actuated, out):
    """What the corner sensors measure: [Zj, Zj', Wj, Wj', Fj] (Fj = 0 without an actuator)."""
    for j in range(4):
        z, zd, _, dv, _, _ = model.corner_kinematics(x, p, j)
        out[j, 0] = z
        out[j, 1] = zd
        out[j, 2] = x[model.X_W + j]
        out[j, 3] = x[model.X_WD + j]
        out[j, 4] = model.actuator_force(x, p, j, dv) if actuated else 0.0


@njit(cache=True)
def _run_float(
    x, p, road, rate, torque, n_sub, h_sub, n,
    kind, gains, cfg, gl_w, cstate, hist, pos,
    quantize, qs_scale, qs_offset, qs_min, qs_max, qc_scale, qc_offset, qc_min, qc_max,
    x_out, y_out, u_out, diag_out, sensors_out, work, dx, sensors_flat, u,
):
    """Fused loop for the float controllers. Returns (status, sample reached).

    With `quantize`, the controller sees the sensors and the plant the command as the CAN
    frames carry them (hil.frames: round half to even, saturate), as in a lockstep HIL session.
    """
    actuated = kind != ref.KIND_PASSIVE
    sensors = sensors_flat.reshape((4, N_SENSORS))
    for k in range(n):
        _read_sensors(x, p, actuated, sensors)
        if quantize:
            quantize_into(sensors_flat, qs_scale, qs_offset, qs_min, qs_max, sensors_flat)
        ref._step(kind, sensors, gains, cfg, gl_w, cstate, hist, pos, u, diag_out[k])
        if quantize:
            quantize_into(u, qc_scale, qc_offset, qc_min, qc_max, u)
        status = _record_and_advance(
            k, x, u, sensors, p, actuated, road, rate, torque, n_sub, h_sub,
            x_out, y_out, u_out, sensors_out, work, dx,
        )
        if status != STATUS_OK:
            return status, k
    return STATUS_OK, n


@njit(cache=True)
def _record_and_advance(
    k, x, u, sensors, p, actuated, road, rate, torque, n_sub, h_sub,
    x_out, y_out, u_out, sensors_out, work, dx,
):
    """The plant half of fused sample k (shared by the float and fixed loops): record what the
    sample saw and said, then hold u over the interval. Returns the plant's status."""
    ke = 2 * n_sub * k
    for i in range(N_X):
        x_out[k, i] = x[i]
    for j in range(4):
        u_out[k, j] = u[j]
        for c in range(N_SENSORS):
            sensors_out[k, j, c] = sensors[j, c]
    model._sample_outputs(x, u, road[ke], rate[ke], torque[ke], p, actuated, dx, y_out[k])
    return model._advance(x, u, road, rate, torque, ke, n_sub, p, actuated, h_sub, work)


@dataclass
class LoopResult(SimResult):
    """A closed-loop run: the plant's SimResult plus what the controller saw and said."""

    controller: str = "passive"
    diag: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, ref.N_DIAG)))  # (N, 4, N_DIAG)
    sensors: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, N_SENSORS)))

    def arrays(self) -> dict[str, np.ndarray]:
        out = super().arrays()
        out["controller"] = np.array(self.controller)
        out["sensors"] = self.sensors
        for name, col in ref.DIAG_COLUMNS.items():
            out[name] = self.diag[:, :, col]
        return out


@dataclass(frozen=True)
class CanQuantization:
    """The DBC's quantisation as flat float64 tables for the fused kernels (hil.frames owns it):
    sensors (20,) in (corner, column) order and valve commands (4,)."""

    sensor: tuple
    command: tuple

    @staticmethod
    def tables(enabled: bool) -> tuple:
        """(enabled, 4 sensor tables, 4 command tables) as the kernels take them."""
        from hil.frames.codec import COMMAND_QUANT, SENSOR_QUANT

        sens = tuple(np.ascontiguousarray(t.reshape(-1)) for t in SENSOR_QUANT)
        cmd = tuple(np.ascontiguousarray(t) for t in COMMAND_QUANT)
        return (bool(enabled),) + sens + cmd


def make_controller(name: str, gains=None, config=None):
    """The controller object for `name` (validated), for the stepwise loop and the HIL."""
    if name not in CONTROLLERS:
        raise ConfigError(f"controller '{name}' is not one of {', '.join(CONTROLLERS)}")
    if name == "afsmc-fixed":
        from firmware_model.fixed import controller as fixed

        return fixed.FixedController(gains, config=config)
    return ref.ReferenceController(gains, kind=_FLOAT_KIND[name], config=config)


def run_closed_loop(
    vehicle: VehicleParams,
    excitation: Excitation,
    controller: str = "afsmc",
    *,
    gains=None,
    config=None,
    can_quantization: bool = False,
    dt_s: float = 1e-3,
    actuator: str = "hydraulic",
    inner_loop: bool | dict | None = None,
) -> LoopResult:
    """The fused closed loop for one run (with `can_quantization`, through the DBC's scaling).

    The inner force loop (hil.force_loop_run, issue 12) runs instead of the legacy FOPID when
    `inner_loop` is True or a dict of run_force_loop options, when the gain set carries an inner
    block (schema 2), or with `actuator="ideal"` (the command is the force, in N).
    """
    if controller != "passive" and (
        inner_loop or actuator != "hydraulic" or getattr(gains, "inner", None) is not None
    ):
        from hil.force_loop_run import run_force_loop

        if can_quantization or controller == "afsmc-fixed":
            raise ConfigError("the inner force loop runs in float only (no CAN quantisation, no afsmc-fixed yet)")
        opts = dict(inner_loop) if isinstance(inner_loop, dict) else {}
        return run_force_loop(vehicle, excitation, controller, gains=gains, config=config, actuator=actuator, dt_s=dt_s, **opts)
    substeps_per_sample(dt_s, excitation.dt_sub_s)  # validate before building a controller
    ctrl = make_controller(controller, gains, config)
    if controller == "afsmc-fixed":
        return _run_fixed(vehicle, excitation, ctrl, can_quantization, dt_s)
    kind = _FLOAT_KIND[controller]
    return _fused(
        _run_float, (kind, *ctrl.kernel_args()), (np.zeros(4),), vehicle, excitation, can_quantization, dt_s, controller
    )


def _fused(kernel, ctrl_args, u_scratch, vehicle, excitation, can_quantization, dt_s, controller) -> LoopResult:
    """Run one fused closed-loop kernel: output buffers in, LoopResult out (both loops share the
    argument layout; `ctrl_args` and `u_scratch` are the controller-specific part)."""
    n_sub = substeps_per_sample(dt_s, excitation.dt_sub_s)
    n = excitation.n_sub_steps // n_sub
    x = np.zeros(N_X)
    x_out = np.zeros((n, N_X))
    y_out = np.zeros((n, N_SAMPLE_OUT))
    u_out = np.zeros((n, 4))
    diag_out = np.zeros((n, 4, ref.N_DIAG))
    sensors_out = np.zeros((n, 4, N_SENSORS))
    status, k = kernel(
        x, vehicle.to_array(), excitation.road_m, excitation.road_rate_mps, excitation.torque_nm,
        n_sub, excitation.dt_sub_s, n,
        *ctrl_args,
        *CanQuantization.tables(can_quantization),
        x_out, y_out, u_out, diag_out, sensors_out,
        model.new_work(), np.zeros(N_X), np.zeros(4 * N_SENSORS), *u_scratch,
    )
    if status != STATUS_OK:
        raise_diverged(status, k, x, dt_s)
    step = 2 * n_sub
    return LoopResult(
        dt_s, x_out, y_out, u_out,
        excitation.road_m[::step][:n].copy(), excitation.road_rate_mps[::step][:n].copy(),
        controller=controller, diag=diag_out, sensors=sensors_out,
    )


def _run_fixed(vehicle, excitation, ctrl, can_quantization, dt_s):
    """The fixed-point firmware model in a fused loop (hil/fixed_loop.py); bit-identical to
    run_stepwise with the same FixedController (tests/test_fixed_controller.py)."""
    from hil.fixed_loop import _run_fixed_fused

    u_scratch = (np.zeros(4, dtype=np.int64), np.zeros(4))  # raw command, volts
    return _fused(
        _run_fixed_fused, ctrl.kernel_args(), u_scratch, vehicle, excitation, can_quantization, dt_s, "afsmc-fixed"
    )


class PlantStepper:
    """The plant advanced one controller sample at a time (the HIL plant node uses this)."""

    def __init__(self, vehicle: VehicleParams, excitation: Excitation, *, actuated: bool, dt_s: float = 1e-3):
        self.vehicle = vehicle
        self.excitation = excitation
        self.actuated = bool(actuated)
        self.dt_s = dt_s
        self.n_sub = substeps_per_sample(dt_s, excitation.dt_sub_s)
        self.n_samples = excitation.n_sub_steps // self.n_sub
        self._p = vehicle.to_array()
        self._work = model.new_work()
        self._dx = np.zeros(N_X)
        self._sensors = np.zeros((4, N_SENSORS))
        self.x = np.zeros(N_X)
        self.k = 0
        self.x_out = np.zeros((self.n_samples, N_X))
        self.y_out = np.zeros((self.n_samples, N_SAMPLE_OUT))
        self.u_out = np.zeros((self.n_samples, 4))

    @property
    def done(self) -> bool:
        return self.k >= self.n_samples

    def sensors(self) -> np.ndarray:
        """The sensor values at the current sample (a fresh array)."""
        _read_sensors(self.x, self._p, self.actuated, self._sensors)
        return self._sensors.copy()

    def step(self, u_v: np.ndarray) -> None:
        """Record sample k with command u held over it, then advance to sample k + 1."""
        if self.done:
            raise ConfigError(f"the run has {self.n_samples} samples; it is over")
        u = np.ascontiguousarray(u_v, dtype=np.float64) if self.actuated else np.zeros(4)
        k, e = self.k, self.excitation
        ke = 2 * self.n_sub * k
        self.x_out[k] = self.x
        self.u_out[k] = u
        model._sample_outputs(self.x, u, e.road_m[ke], e.road_rate_mps[ke], e.torque_nm[ke], self._p, self.actuated, self._dx, self.y_out[k])
        status = model._advance(self.x, u, e.road_m, e.road_rate_mps, e.torque_nm, ke, self.n_sub, self._p, self.actuated, e.dt_sub_s, self._work)
        if status != STATUS_OK:
            raise_diverged(status, k, self.x, self.dt_s)
        self.k += 1

    def result(self, controller: str = "passive", diag=None, sensors=None) -> LoopResult:
        n, step = self.k, 2 * self.n_sub
        e = self.excitation
        return LoopResult(
            self.dt_s, self.x_out[:n].copy(), self.y_out[:n].copy(), self.u_out[:n].copy(),
            e.road_m[::step][:n].copy(), e.road_rate_mps[::step][:n].copy(),
            controller=controller,
            diag=np.zeros((n, 4, ref.N_DIAG)) if diag is None else diag,
            sensors=np.zeros((n, 4, N_SENSORS)) if sensors is None else sensors,
        )


def run_stepwise(vehicle, excitation, ctrl, *, can_quantization=False, dt_s=1e-3, name=None) -> LoopResult:
    """Python-level loop: plant step + controller step per sample (the HIL's semantics)."""
    if can_quantization:
        from hil.frames.codec import quantize_command, quantize_sensors
    name = name or getattr(ctrl, "name", "controller")
    plant = PlantStepper(vehicle, excitation, actuated=name != "passive", dt_s=dt_s)
    n = plant.n_samples
    diag = np.zeros((n, 4, ref.N_DIAG))
    sensors_rec = np.zeros((n, 4, N_SENSORS))
    while not plant.done:
        s = plant.sensors()
        if can_quantization:
            s = quantize_sensors(s)
        u = ctrl.step(s)
        if can_quantization:
            u = quantize_command(u)
        k = plant.k
        sensors_rec[k] = s
        d = getattr(ctrl, "diag", None)
        if d is not None:
            diag[k, :, : d.shape[1]] = d[:, : ref.N_DIAG]
        plant.step(u)
    return plant.result(name, diag, sensors_rec)
