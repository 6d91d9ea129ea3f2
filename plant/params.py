"""Vehicle and actuator parameters (paper Tables I and II, MODEL.md section 1).

`VehicleParams` is the user-facing, validated, frozen description; `VehicleParams.to_array()`
packs it into the flat float64 vector the numba kernels read, at the indices named `P_*` below
(numba folds module-level integer globals into constants, so the names cost nothing).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from afsmc_common import CORNERS, ConfigError  # noqa: F401  (re-exported: plant.params.CORNERS)

# Indices into the packed parameter vector.
P_MS = 0  # sprung mass, kg
P_JX = 1  # roll inertia, kg m^2
P_JY = 2  # pitch inertia, kg m^2
P_D = 3  # track width, m
P_A = 4  # CG to front axle, m
P_B = 5  # CG to rear axle, m
P_PSI = 6  # friction force amplitude, N
P_THETA = 7  # spring/damper nonlinearity, -
P_SIGMA = 8  # oil compressibility coefficient sigma, Pa/m^3
P_BETA = 9  # leakage coefficient beta, 1/s
P_HGAMMA = 10  # valve flow coefficient gamma, Pa/(m s sqrt(Pa))
P_PSUP = 11  # supply pressure, Pa
P_AP = 12  # piston area, m^2
P_KC = 13  # valve conversion gain, m/V
P_TAU = 14  # valve time constant, s
P_FRIC_V = 15  # friction smoothing velocity, m/s
P_KS = 16  # 4 corners: spring stiffness, N/m
P_CS = 20  # 4 corners: damper coefficient, N s/m
P_MU = 24  # 4 corners: unsprung mass, kg
P_KT = 28  # 4 corners: tyre stiffness, N/m
P_CT = 32  # 4 corners: tyre damping, N s/m
P_RELIEF = 36  # pressure-limiting (relief/cavitation) rate g, 1/s; 0 = unbounded (the paper's model)
P_RELIEF_BAND = 37  # width of the relief's smooth onset above Psup, Pa
P_STOP_JOUNCE = 38  # bump stop: compression travel from static to contact (Z - W = -this), m
P_STOP_REBOUND = 39  # rebound stop: extension travel from static to contact (Z - W = +this), m
P_STOP_K = 40  # stop stiffness at contact, N/m
P_STOP_K3 = 41  # stop's cubic (progressive) stiffness, N/m^3
P_STOP_C = 42  # stop damping per metre of penetration (force c e e'), N s/m^2
P_LOAD = 43  # 4 corners: static tyre load (derived from the masses and a, b; not a field), N
N_P = 47

#: Standard gravity, m/s^2 (the static loads here, the braking/cornering torques in plant.torques).
GRAVITY_MPS2 = 9.80665

FRONT = (0, 1)
REAR = (2, 3)


@dataclass(frozen=True)
class VehicleParams:
    """The full-car plant. Defaults are the paper's values; units are in the field names."""

    sprung_mass_kg: float = 1460.0
    roll_inertia_kgm2: float = 460.0
    pitch_inertia_kgm2: float = 2460.0
    track_width_m: float = 1.51
    cg_to_front_m: float = 1.011
    cg_to_rear_m: float = 1.803
    spring_front_n_per_m: float = 19960.0
    spring_rear_n_per_m: float = 17500.0
    damper_front_ns_per_m: float = 1290.0
    damper_rear_ns_per_m: float = 1620.0
    unsprung_front_kg: float = 40.0
    unsprung_rear_kg: float = 35.5
    tyre_stiffness_n_per_m: float = 175500.0
    tyre_damping_ns_per_m: float = 14.6
    friction_n: float = 0.1  # psi (eq. 10)
    nonlinearity: float = 0.1  # theta (eq. 4, 5)
    friction_smoothing_mps: float = 0.01  # below this |dv| the friction is a sine (eq. 10)
    # Hydraulic actuator (Table I).
    oil_sigma: float = 4.515e13
    leak_beta_per_s: float = 1.0
    flow_gamma: float = 1.545e9
    supply_pressure_pa: float = 10342500.0
    piston_area_m2: float = 3.35e-4
    valve_gain_m_per_v: float = 0.001
    valve_tau_s: float = 1.0 / 30.0
    # Pressure limiting (docs/model.md, "Bounded actuator"): past |PL| = Psup the cross-port
    # relief valves (equivalently the low chamber reaching tank pressure) bleed the load pressure
    # back at g (|PL| - Psup); g h = 1 at the 0.1 ms sub-step keeps RK4 accurate. 0 switches it off.
    relief_rate_per_s: float = 1.0e4
    relief_band_pa: float = 1.0e5
    # Travel limits (docs/model.md, "Bump stops and tyre lift-off"; not in the paper, whose model
    # has neither). Contact 0.10 m either side of static, beyond the tuning's 0.08 m design limit
    # (a constraint on the controller, not a stop). The stop is an elastomer (PU jounce bumper
    # class): F = k e + k3 e^3 + c e e' for penetration e > 0, never pulling: 1.5 kN at 10 mm,
    # 6 kN at 20 mm, 16.5 kN at 30 mm, 36 kN at 40 mm (near block). Its tangent stiffness stays
    # below 1.6e7 N/m up to 0.1 m of penetration: omega h < 0.07 on a wheel at the 0.1 ms sub-step.
    bump_stop_jounce_m: float = 0.10
    bump_stop_rebound_m: float = 0.10
    bump_stop_stiffness_n_per_m: float = 1.0e5
    bump_stop_cubic_n_per_m3: float = 5.0e8
    bump_stop_damping_ns_per_m2: float = 5.0e4

    # Fields that may be zero (a test switches damping, friction or nonlinearity off).
    _NON_NEGATIVE = frozenset(
        {
            "damper_front_ns_per_m",
            "damper_rear_ns_per_m",
            "tyre_damping_ns_per_m",
            "friction_n",
            "nonlinearity",
            "leak_beta_per_s",
            "relief_rate_per_s",
            "bump_stop_stiffness_n_per_m",
            "bump_stop_cubic_n_per_m3",
            "bump_stop_damping_ns_per_m2",
        }
    )

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            allowed = self.allowed_range(f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ConfigError(
                    f"vehicle parameter '{f.name}' must be a number {allowed}, "
                    f"got {type(value).__name__} {value!r}"
                )
            value = float(value)
            object.__setattr__(self, f.name, value)
            if not math.isfinite(value) or not (value >= 0.0 if f.name in self._NON_NEGATIVE else value > 0.0):
                raise ConfigError(f"vehicle parameter '{f.name}' = {value!r} must be finite and {allowed}")

    @classmethod
    def allowed_range(cls, name: str) -> str:
        return ">= 0" if name in cls._NON_NEGATIVE else "> 0"

    @property
    def wheelbase_m(self) -> float:
        return self.cg_to_front_m + self.cg_to_rear_m

    @property
    def peak_actuator_force_n(self) -> float:
        """Ap * Psup, the force at full supply pressure (about 3465 N)."""
        return self.piston_area_m2 * self.supply_pressure_pa

    def static_tyre_loads_n(self) -> np.ndarray:
        """Static vertical load on each tyre (FL, FR, RR, RL), N: the sprung weight split by the
        axle distances (front axle carries b / (a + b)), half per side, plus the wheel's own weight.

        The states are displacements from this equilibrium, so the tyre's total force on the wheel
        is this load plus the dynamic term, and it cannot become tensile (plant.model._corner).
        """
        a, b = self.cg_to_front_m, self.cg_to_rear_m
        ms_g = self.sprung_mass_kg * GRAVITY_MPS2
        front = ms_g * b / (2.0 * (a + b)) + self.unsprung_front_kg * GRAVITY_MPS2
        rear = ms_g * a / (2.0 * (a + b)) + self.unsprung_rear_kg * GRAVITY_MPS2
        return self.corner_values(front, rear)

    def corner_values(self, front: float, rear: float) -> np.ndarray:
        return np.array([front, front, rear, rear], dtype=np.float64)

    def corner_transform(self) -> np.ndarray:
        """T in Z = T q (MODEL.md section 1), rows = corners, columns = (heave, roll, pitch)."""
        h = 0.5 * self.track_width_m
        a, b = self.cg_to_front_m, self.cg_to_rear_m
        return np.array([[1.0, -h, a], [1.0, h, a], [1.0, h, -b], [1.0, -h, -b]])

    def to_array(self) -> np.ndarray:
        p = np.zeros(N_P, dtype=np.float64)
        p[P_MS] = self.sprung_mass_kg
        p[P_JX] = self.roll_inertia_kgm2
        p[P_JY] = self.pitch_inertia_kgm2
        p[P_D] = self.track_width_m
        p[P_A] = self.cg_to_front_m
        p[P_B] = self.cg_to_rear_m
        p[P_PSI] = self.friction_n
        p[P_THETA] = self.nonlinearity
        p[P_SIGMA] = self.oil_sigma
        p[P_BETA] = self.leak_beta_per_s
        p[P_HGAMMA] = self.flow_gamma
        p[P_PSUP] = self.supply_pressure_pa
        p[P_AP] = self.piston_area_m2
        p[P_KC] = self.valve_gain_m_per_v
        p[P_TAU] = self.valve_tau_s
        p[P_FRIC_V] = self.friction_smoothing_mps
        p[P_RELIEF] = self.relief_rate_per_s
        p[P_RELIEF_BAND] = self.relief_band_pa
        p[P_STOP_JOUNCE] = self.bump_stop_jounce_m
        p[P_STOP_REBOUND] = self.bump_stop_rebound_m
        p[P_STOP_K] = self.bump_stop_stiffness_n_per_m
        p[P_STOP_K3] = self.bump_stop_cubic_n_per_m3
        p[P_STOP_C] = self.bump_stop_damping_ns_per_m2
        p[P_LOAD : P_LOAD + 4] = self.static_tyre_loads_n()
        p[P_KS : P_KS + 4] = self.corner_values(self.spring_front_n_per_m, self.spring_rear_n_per_m)
        p[P_CS : P_CS + 4] = self.corner_values(self.damper_front_ns_per_m, self.damper_rear_ns_per_m)
        p[P_MU : P_MU + 4] = self.corner_values(self.unsprung_front_kg, self.unsprung_rear_kg)
        p[P_KT : P_KT + 4] = self.tyre_stiffness_n_per_m
        p[P_CT : P_CT + 4] = self.tyre_damping_ns_per_m
        return p

    def replace(self, **changes: float) -> "VehicleParams":
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            raise ConfigError(_unknown_message(sorted(unknown)[0]))
        return dataclasses.replace(self, **changes)


def _unknown_message(key: str) -> str:
    allowed = ", ".join(f.name for f in fields(VehicleParams))
    return f"unknown vehicle parameter '{key}' (allowed: {allowed})"


def load_vehicle(path: str | Path) -> VehicleParams:
    """Read a TOML file of overrides (flat keys, or under a `[vehicle]` table)."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"vehicle file '{path}' does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"vehicle file '{path}' is not valid TOML: {exc}") from None
    if "vehicle" in data and isinstance(data["vehicle"], dict):
        extra = set(data) - {"vehicle"}
        if extra:
            raise ConfigError(f"vehicle file '{path}': unexpected top-level key '{sorted(extra)[0]}'")
        data = data["vehicle"]
    known = {f.name for f in fields(VehicleParams)}
    for key, value in data.items():
        if key not in known:
            raise ConfigError(f"vehicle file '{path}': " + _unknown_message(key))
        if isinstance(value, dict):
            raise ConfigError(
                f"vehicle file '{path}': '{key}' must be a number {VehicleParams.allowed_range(key)}, got a table"
            )
    return VehicleParams(**data)
