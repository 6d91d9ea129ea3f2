"""Controller configuration: the constants the firmware is built with (docs/controller.md).

`ControllerConfig` is the validated, frozen description; `to_array()` packs it into the flat
float64 vector `cfg` the kernel reads at the `C_*` indices. Reciprocals (1/Fref, 1/scale) are
packed rather than the values themselves because the firmware multiplies by a precomputed
constant instead of dividing, and the reference must round the same way.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, fields

import numpy as np

from afsmc_common import SAMPLE_PERIOD_S, ConfigError

# Indices into the packed cfg vector.
C_H = 0  # controller sample period h, s
C_MSJ = 1  # per-corner sprung mass Msj, kg
C_INV_FREF = 2  # 1 / Fref, 1/N
C_UMAX = 3  # valve command limit, V
C_ICLAMP = 4  # limit on the integral term Ki D^-lambda e, V
C_INV_SCALE = 5  # 4 entries, sensor column order: 1/Z scale, 1/Z' scale, 1/W scale, 1/W' scale
C_CLIP = 9  # scaled fuzzy inputs are clipped to [-clip, clip]
N_CFG = 10

#: Ap * Psup (paper Table I: 3.35e-4 m^2 * 10342500 Pa). A constant here because the firmware
#: cannot read the plant; `tests/test_reference.py` cross-checks it against `plant.params`.
FREF_N = 3.35e-4 * 10342500.0

# Allowed ranges, (low, high), inclusive. Chosen so every value the kernel can be built with
# keeps the Euler update of phi_hat contractive (2 mu h <= 0.2 with mu <= 10) and the fuzzy
# memberships far from underflow (clip <= 2 gives memberships >= exp(-16) at the grid edge).
_RANGES = {
    "h_s": (1e-5, 1e-2),
    "msj_kg": (1.0, 5000.0),
    "fref_n": (1.0, 1e6),
    "u_max_v": (1e-3, 100.0),
    "integral_clamp_v": (1e-3, math.inf),
    "memory_len": (1, 100_000),
    "z_scale_m": (1e-4, 1.0),
    "zd_scale_mps": (1e-3, 10.0),
    "w_scale_m": (1e-4, 1.0),
    "wd_scale_mps": (1e-3, 10.0),
    "fuzzy_clip": (1.0, 2.0),
}


@dataclass(frozen=True)
class ControllerConfig:
    """Build-time constants of the controller. Defaults: docs/controller.md, "Configuration"."""

    h_s: float = SAMPLE_PERIOD_S  # the DBC cycle time; the loops refuse any other
    msj_kg: float = 290.0
    fref_n: float = FREF_N
    u_max_v: float = 10.0
    #: None means "equal to u_max_v"; math.inf disables the clamp.
    integral_clamp_v: float | None = None
    memory_len: int = 256
    z_scale_m: float = 0.05
    zd_scale_mps: float = 0.5
    w_scale_m: float = 0.05
    wd_scale_mps: float = 1.0
    fuzzy_clip: float = 1.5

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "integral_clamp_v" and value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, numbers.Real):
                raise ConfigError(
                    f"controller setting '{f.name}' must be a number, got {type(value).__name__} {value!r}"
                )
            lo, hi = _RANGES[f.name]
            if f.name == "memory_len":
                if not isinstance(value, numbers.Integral):
                    if not (math.isfinite(value) and float(value).is_integer()):
                        raise ConfigError(f"controller setting 'memory_len' must be an integer in [{lo}, {hi}], got {value!r}")
                value = int(value)
            else:
                value = float(value)
            if math.isnan(value) or not (lo <= value <= hi):
                raise ConfigError(f"controller setting '{f.name}' = {value!r} is out of range [{lo:g}, {hi:g}]")
            object.__setattr__(self, f.name, value)

    @property
    def integral_limit_v(self) -> float:
        """The clamp on |Ki D^-lambda e| the kernel applies."""
        return self.u_max_v if self.integral_clamp_v is None else self.integral_clamp_v

    @property
    def fuzzy_scales(self) -> tuple[float, float, float, float]:
        """Physical value that maps to 1.0 on the membership axis, in sensor column order."""
        return (self.z_scale_m, self.zd_scale_mps, self.w_scale_m, self.wd_scale_mps)

    def to_array(self) -> np.ndarray:
        c = np.zeros(N_CFG, dtype=np.float64)
        c[C_H] = self.h_s
        c[C_MSJ] = self.msj_kg
        c[C_INV_FREF] = 1.0 / self.fref_n
        c[C_UMAX] = self.u_max_v
        c[C_ICLAMP] = self.integral_limit_v
        for i, scale in enumerate(self.fuzzy_scales):
            c[C_INV_SCALE + i] = 1.0 / scale
        c[C_CLIP] = self.fuzzy_clip
        return c

    @staticmethod
    def allowed_range(name: str) -> tuple[float, float]:
        if name not in _RANGES:
            raise ConfigError(f"unknown controller setting '{name}' (allowed: {', '.join(_RANGES)})")
        return _RANGES[name]
