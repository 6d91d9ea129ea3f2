"""Fixed-step simulation of the plant: validated Python wrappers over the kernels in `model`.

Time grid: controller samples every `dt_s` (1 ms), `n_sub = dt_s / dt_sub_s` RK4 sub-steps
inside each (0.1 ms). Sample k records the state at t = k dt_s, i.e. what a sensor sampled at
the start of interval k sees, and the valve command u[k] is held over [k dt_s, (k+1) dt_s).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, prange
from numba.typed import List

from . import model
from .model import N_SAMPLE_OUT, N_WORK, N_X, STATE_NAMES, STATUS_OK
from afsmc_common import SAMPLE_PERIOD_S

from .params import ConfigError, VehicleParams


class SimulationDiverged(RuntimeError):
    """A state became NaN or infinite; the message says when and which state."""


class StepUnstable(SimulationDiverged):
    """Refused before the run: the RK4 sub-step is outside the stability region of one of the
    vehicle's modes (plant.stability), so the run would diverge or chatter. A SimulationDiverged,
    so every caller that records a diverged run (the campaign, the tuner) records this one too."""


#: The parameters that set the speed of a mode, by the state it lives in (for the message).
_MODE_FIELDS = {
    "W": "tyre_stiffness_n_per_m, tyre_damping_ns_per_m, unsprung_*_kg, spring_*/damper_*",
    "Zc": "sprung_mass_kg, spring_*/damper_*", "roll": "roll_inertia_kgm2, spring_*/damper_*, track_width_m",
    "pitch": "pitch_inertia_kgm2, spring_*/damper_*, cg_to_*_m",
    "PL": "oil_sigma, piston_area_m2, leak_beta_per_s, relief_rate_per_s", "xv": "valve_tau_s",
}


def check_sub_step(p: np.ndarray, dt_sub_s: float, mode: int, *, bypass: bool = False,
                   run: int | None = None) -> None:
    """Raise StepUnstable if RK4 at dt_sub_s would amplify a (non-growing) mode of the plant with
    parameter array p in actuator mode `mode`; `bypass`: the run may also switch to the failsafe's
    bypass valve (a HIL session, a faulted run), checked too. Cached per (p, dt_sub_s, mode)."""
    from . import stability

    modes = (mode, model.ACT_BYPASS) if bypass and mode != model.ACT_BYPASS else (mode,)
    # each mode at the sub-step, and (but the bypass, never paired) at the paired step 2 dt_sub
    # of plant.model's smooth stretches, which is taken only away from the relief valves
    checks = [(m, dt_sub_s, False) for m in modes] + [(m, 2.0 * dt_sub_s, True) for m in modes if m != model.ACT_BYPASS]
    for m, h_s, rest_only in checks:
        bad = stability.unstable_mode(p, m, h_s, rest_only=rest_only)
        if bad is None:
            continue
        mag, h_max, state = bad
        paired = " (its paired step 2 dt_sub_s, taken where the run is smooth)" if rest_only else ""
        if rest_only:
            h_max = 0.5 * h_max  # as a limit on dt_sub_s
        kind = next(k for k in _MODE_FIELDS if state.startswith(k))
        where = "" if run is None else f"batch run {run}: "
        raise StepUnstable(
            f"{where}vehicle: a mode of the plant in {state} ({mag:.3g} 1/s) is outside explicit RK4's stability "
            f"region at the sub-step dt_sub_s = {dt_sub_s:g} s{paired} (stable up to dt_sub_s = {h_max:.3g} s): the run would diverge "
            f"or chatter; check {_MODE_FIELDS[kind]}")


@dataclass(frozen=True)
class Excitation:
    """Road and torque tables sampled every half sub-step (row k: t = k * dt_sub_s / 2)."""

    dt_sub_s: float
    road_m: np.ndarray  # (K, 4) road height under each wheel
    road_rate_mps: np.ndarray  # (K, 4) its time derivative
    torque_nm: np.ndarray  # (K, 2) Tx (roll), Ty (pitch)

    def __post_init__(self) -> None:
        k = self.road_m.shape[0]
        if self.road_m.shape != (k, 4) or self.road_rate_mps.shape != (k, 4):
            raise ConfigError("excitation road tables must have shape (K, 4)")
        if self.torque_nm.shape != (k, 2):
            raise ConfigError("excitation torque table must have shape (K, 2)")
        if k < 3 or k % 2 == 0:
            raise ConfigError("excitation tables need an odd number of rows >= 3 (2 per sub-step + 1)")

    @property
    def n_sub_steps(self) -> int:
        return (self.road_m.shape[0] - 1) // 2

    @property
    def duration_s(self) -> float:
        return self.n_sub_steps * self.dt_sub_s

    def time_s(self) -> np.ndarray:
        return np.arange(self.road_m.shape[0]) * (0.5 * self.dt_sub_s)

    @staticmethod
    def grid(duration_s: float, dt_sub_s: float) -> np.ndarray:
        """The half-sub-step time grid an excitation of this duration is sampled on."""
        n_sub = int(round(duration_s / dt_sub_s))
        return np.arange(2 * n_sub + 1) * (0.5 * dt_sub_s)


def make_excitation(
    road: str | object = "zero",
    torque: str | object | None = None,
    *,
    duration_s: float,
    speed_mps: float = 20.0,
    seed: int = 0,
    vehicle: VehicleParams | None = None,
    dt_sub_s: float = 1e-4,
) -> Excitation:
    """Build the tables from road and torque specs (strings like 'iso8608:C', 'braking')."""
    from . import roads, torques

    vehicle = vehicle or VehicleParams()
    if not (duration_s > 0.0):
        raise ConfigError(f"duration {duration_s!r} s must be > 0")
    if not (speed_mps > 0.0):
        raise ConfigError(f"speed {speed_mps!r} m/s must be > 0")
    t = Excitation.grid(duration_s, dt_sub_s)
    r, rd = roads.road_tables(road, t, speed_mps=speed_mps, wheelbase_m=vehicle.wheelbase_m, seed=seed)
    tq = torques.torque_table(torque, t, vehicle=vehicle)
    return Excitation(dt_sub_s, np.ascontiguousarray(r), np.ascontiguousarray(rd), np.ascontiguousarray(tq))


def substeps_per_sample(dt_s: float, dt_sub_s: float) -> int:
    if not (0.0 < dt_sub_s < float("inf")) or not (0.0 < dt_s < float("inf")):
        raise ConfigError(f"plant sub-step {dt_sub_s!r} s must be > 0 and divide the sample time {dt_s!r} s")
    n = int(round(dt_s / dt_sub_s))
    if n < 1 or abs(n * dt_sub_s - dt_s) > 1e-12 * dt_s:
        raise ConfigError(f"plant sub-step {dt_sub_s!r} s must divide the sample time {dt_s!r} s")
    return n


@njit(cache=True, error_model="numpy")
def _simulate(x, u, road, rate, torque, p, actuated, n_sub, h_sub, x_out, y_out, work, dx):
    """Run len(u) samples from x (in place). Returns (status, failing sample).

    Per sample the same work as `model.sample_outputs` then `model.advance`, through their
    tuple-taking forms: no array view (so no reference count) is made per sample.
    """
    c = model.constants(p)
    n = u.shape[0]
    for k in range(n):
        ke = 2 * n_sub * k
        for i in range(N_X):
            x_out[k, i] = x[i]
        uv = (u[k, 0], u[k, 1], u[k, 2], u[k, 3])
        r, rd, tq = model.exo_row(road, rate, torque, ke)
        y = model.outputs_c(x, uv, r, rd, tq, c, actuated, p, dx)
        for i in range(N_SAMPLE_OUT):
            y_out[k, i] = y[i]
        status = model.advance_c(x, uv, road, rate, torque, ke, n_sub, c, actuated, h_sub, work)
        if status != STATUS_OK:
            return status, k
    return STATUS_OK, n


@njit(cache=True, parallel=True)
def _simulate_batch(x0, u, road, rate, torque, p, actuated, n_sub, h_sub, x_out, y_out, status):
    for r in prange(x0.shape[0]):
        x = x0[r]  # in place: a diverged run's last state is left for the error message
        work = np.zeros((N_WORK, N_X))
        dx = np.zeros(N_X)
        i = np.int64(r)  # prange's index is unsigned; typed-list indexing wants int64
        st, k = _simulate(x, u[r], road[i], rate[i], torque[i], p[r], actuated, n_sub, h_sub, x_out[r], y_out[r], work, dx)
        status[r, 0] = st
        status[r, 1] = k


@dataclass
class SimResult:
    """Samples at 1/dt_s. `y` columns: Zc'', roll'', pitch'', Z1..4, Z1''..4'', F1..4."""

    dt_s: float
    x: np.ndarray  # (N, 22)
    y: np.ndarray  # (N, 15)
    u: np.ndarray  # (N, 4) valve command held over each sample, V
    road_m: np.ndarray  # (N, 4) road under each wheel at the sample
    road_rate_mps: np.ndarray  # (N, 4) its rate

    @property
    def t(self) -> np.ndarray:
        return np.arange(self.x.shape[0]) * self.dt_s

    @property
    def Z(self) -> np.ndarray:
        return self.y[:, 3:7]

    @property
    def W(self) -> np.ndarray:
        return self.x[:, 3:7]

    @property
    def Z_dd(self) -> np.ndarray:
        return self.y[:, 7:11]

    @property
    def Zc_dd(self) -> np.ndarray:
        return self.y[:, 0]

    @property
    def roll_dd(self) -> np.ndarray:
        return self.y[:, 1]

    @property
    def pitch_dd(self) -> np.ndarray:
        return self.y[:, 2]

    @property
    def F(self) -> np.ndarray:
        return self.y[:, 11:15]

    def arrays(self) -> dict[str, np.ndarray]:
        """The NPZ payload (names documented in docs/model.md)."""
        return {
            "t": self.t,
            "x": self.x,
            "Z": self.Z,
            "W": self.W,
            "r": self.road_m,
            "r_rate": self.road_rate_mps,
            "Zc_dd": self.Zc_dd,
            "roll_dd": self.roll_dd,
            "pitch_dd": self.pitch_dd,
            "Z_dd": self.Z_dd,
            "F": self.F,
            "u": self.u,
            "state_names": np.array(STATE_NAMES),
        }


def raise_diverged(status: int, sample: int, x: np.ndarray, dt_s: float, *, run: int | None = None) -> None:
    """Raise SimulationDiverged for a kernel status; x is the state the kernel stopped at."""
    bad = [STATE_NAMES[i] for i in range(N_X) if not np.isfinite(x[i])]
    where = "" if run is None else f"batch run {run}: "
    raise SimulationDiverged(
        f"{where}simulation diverged at t = {sample * dt_s:.4f} s (during sample {sample}, "
        f"before t = {(sample + 1) * dt_s:.4f} s): non-finite state {', '.join(bad) or '?'} (status {status})"
    )


def actuator_mode(actuated) -> int:
    """The kernels' actuator mode: False/True -> model.ACT_NONE/ACT_HYDRAULIC, or an ACT_* code
    (model.ACT_FORCE: the command is a force in N applied directly, the ideal actuator)."""
    if isinstance(actuated, (bool, np.bool_)):
        return model.ACT_HYDRAULIC if actuated else model.ACT_NONE
    if isinstance(actuated, (int, np.integer)) and int(actuated) in (model.ACT_NONE, model.ACT_HYDRAULIC, model.ACT_FORCE):
        return int(actuated)
    raise ConfigError(f"actuated {actuated!r} must be a bool or one of model.ACT_NONE/ACT_HYDRAULIC/ACT_FORCE (0, 1, 2)")


def check_u(u: np.ndarray | None, n: int) -> np.ndarray:
    if u is None:
        return np.zeros((n, 4))
    u = np.ascontiguousarray(u, dtype=np.float64)
    if u.shape != (n, 4):
        raise ConfigError(f"valve command must have shape ({n}, 4), got {u.shape}")
    if not np.all(np.isfinite(u)):
        raise ConfigError("valve command contains NaN or inf")
    return u


def simulate(
    vehicle: VehicleParams,
    excitation: Excitation,
    *,
    u_v: np.ndarray | None = None,
    actuated: bool | None = None,
    x0: np.ndarray | None = None,
    dt_s: float = SAMPLE_PERIOD_S,
) -> SimResult:
    """Open-loop run. Without `u_v` the car is passive (actuator removed) unless actuated=True."""
    if actuated is None:
        actuated = u_v is not None
    n_sub = substeps_per_sample(dt_s, excitation.dt_sub_s)
    n = excitation.n_sub_steps // n_sub
    if n < 1:
        raise ConfigError("excitation is shorter than one sample")
    u = check_u(u_v, n)
    x = np.zeros(N_X) if x0 is None else np.array(x0, dtype=np.float64)
    if x.shape != (N_X,):
        raise ConfigError(f"initial state must have {N_X} entries, got {x.shape}")
    check_sub_step(vehicle.to_array(), excitation.dt_sub_s, actuator_mode(actuated))
    x_out = np.zeros((n, N_X))
    y_out = np.zeros((n, N_SAMPLE_OUT))
    status, k = _simulate(
        x, u, excitation.road_m, excitation.road_rate_mps, excitation.torque_nm,
        vehicle.to_array(), actuator_mode(actuated), n_sub, excitation.dt_sub_s,
        x_out, y_out, model.new_work(), np.zeros(N_X),
    )
    if status != STATUS_OK:
        raise_diverged(status, k, x, dt_s)
    step = 2 * n_sub
    return SimResult(
        dt_s, x_out, y_out, u,
        excitation.road_m[::step][:n].copy(), excitation.road_rate_mps[::step][:n].copy(),
    )


def simulate_batch(
    vehicles: list[VehicleParams],
    excitations: list[Excitation],
    *,
    u_v: np.ndarray | None = None,
    actuated: bool = False,
    dt_s: float = SAMPLE_PERIOD_S,
) -> list[SimResult]:
    """Many open-loop runs in one call, spread over all cores (numba prange).

    All excitations must share dt_sub_s and length. `u_v`: (R, N, 4) or None.
    """
    if len(vehicles) != len(excitations) or not vehicles:
        raise ConfigError("simulate_batch needs one vehicle per excitation (and at least one)")
    shapes = {e.road_m.shape for e in excitations}
    dts = {e.dt_sub_s for e in excitations}
    if len(shapes) != 1 or len(dts) != 1:
        raise ConfigError("all excitations of a batch must have the same length and sub-step")
    n_sub = substeps_per_sample(dt_s, excitations[0].dt_sub_s)
    n = excitations[0].n_sub_steps // n_sub
    r = len(vehicles)
    if u_v is None:
        u = np.zeros((r, n, 4))
    else:
        u = np.ascontiguousarray(u_v, dtype=np.float64)
        if u.shape != (r, n, 4):
            raise ConfigError(f"valve command must have shape ({r}, {n}, 4), got {u.shape}")
        if not np.all(np.isfinite(u)):
            raise ConfigError("valve command contains NaN or inf")
    # typed lists hold the excitations' own tables: stacking them copied ~16 MB per 10 s run,
    # which took longer than simulating it
    road, rate, torque = List(), List(), List()
    for e in excitations:
        road.append(np.ascontiguousarray(e.road_m, dtype=np.float64))
        rate.append(np.ascontiguousarray(e.road_rate_mps, dtype=np.float64))
        torque.append(np.ascontiguousarray(e.torque_nm, dtype=np.float64))
    p = np.stack([v.to_array() for v in vehicles])
    for i in range(r):
        check_sub_step(p[i], excitations[0].dt_sub_s, actuator_mode(actuated), run=i)
    x_out = np.zeros((r, n, N_X))
    y_out = np.zeros((r, n, N_SAMPLE_OUT))
    status = np.zeros((r, 2), dtype=np.int64)
    x_end = np.zeros((r, N_X))
    _simulate_batch(x_end, u, road, rate, torque, p, actuator_mode(actuated), n_sub, excitations[0].dt_sub_s, x_out, y_out, status)
    results = []
    for i in range(r):
        if status[i, 0] != STATUS_OK:
            raise_diverged(int(status[i, 0]), int(status[i, 1]), x_end[i], dt_s, run=i)
        step = 2 * n_sub
        e = excitations[i]
        results.append(
            SimResult(dt_s, x_out[i], y_out[i], u[i], e.road_m[::step][:n].copy(), e.road_rate_mps[::step][:n].copy())
        )
    return results
