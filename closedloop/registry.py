"""The one controller registry and the one gain resolver.

Every place that takes a controller by name (the CLI, the fused loops, the batch evaluator, the
HIL's ECU node, the studies) looks it up here. This module imports the firmware model only, not
the plant, so the ECU process stays free of plant code.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from afsmc_common import ConfigError
from firmware_model import reference as ref

#: Controller families the one sample step (closedloop.step) dispatches on.
FAMILY_HELD = 0  # the caller holds the command (the HIL: it came over the bus)
FAMILY_FLOAT = 1  # firmware_model.reference.step_kernel
FAMILY_FIXED = 2  # firmware_model.fixed.controller.fixed_sample


@dataclass(frozen=True)
class ControllerSpec:
    """One controller the project can run."""

    name: str
    family: int  # FAMILY_FLOAT or FAMILY_FIXED
    kind: int  # firmware_model.reference KIND_* (the law the fixed model implements, for fixed)
    gain_kind: str | None  # which gain files it takes ("afsmc", "smc"); None: takes none
    description: str

    @property
    def actuated(self) -> bool:
        """Whether the car has an actuator to command (passive: springs and dampers only)."""
        return self.kind != ref.KIND_PASSIVE

    @property
    def batchable(self) -> bool:
        """Whether the batch evaluator runs it (float controllers, gain sets as arrays)."""
        return self.family == FAMILY_FLOAT


_SPECS = (
    ControllerSpec("passive", FAMILY_FLOAT, ref.KIND_PASSIVE, None, "springs and dampers, valve closed"),
    ControllerSpec("smc", FAMILY_FLOAT, ref.KIND_SMC, "smc", "sliding-mode law + FOPID force loop, float"),
    ControllerSpec("afsmc", FAMILY_FLOAT, ref.KIND_AFSMC, "afsmc", "adaptive fuzzy SMC + FOPID force loop, float"),
    ControllerSpec("afsmc-fixed", FAMILY_FIXED, ref.KIND_AFSMC, "afsmc", "the AFSMC as integer-only firmware"),
)

#: name -> spec, in the order the CLI lists them.
CONTROLLERS: dict[str, ControllerSpec] = {s.name: s for s in _SPECS}
CONTROLLER_NAMES: tuple[str, ...] = tuple(CONTROLLERS)


def get(name: str) -> ControllerSpec:
    """The spec of `name`, or a ConfigError listing the allowed names."""
    try:
        return CONTROLLERS[name]
    except (KeyError, TypeError):
        raise ConfigError(f"controller '{name}' is not one of {', '.join(CONTROLLER_NAMES)}") from None


def resolve_gains(name: str, gains=None):
    """The GainSet controller `name` runs: `gains` as a GainSet or a gain-file path, or None for
    the controller's default file. Passive takes none: returns None, and refuses given gains
    rather than ignoring them."""
    from firmware_model.gains import GainSet, default_gains, load_gains

    spec = get(name)
    if spec.gain_kind is None:
        if gains is not None:
            raise ConfigError(f"controller '{name}' takes no gains (got {gains if isinstance(gains, (str, Path)) else 'a gain set'})")
        return None
    if gains is None:
        return default_gains(spec.gain_kind)
    g = load_gains(gains) if isinstance(gains, (str, Path)) else gains
    if not isinstance(g, GainSet):
        raise ConfigError(f"gains must be a GainSet or a gain file, got {type(gains).__name__}")
    if g.controller != spec.gain_kind:
        raise ConfigError(f"gain set is for '{g.controller}', but controller '{name}' takes '{spec.gain_kind}' gains")
    return g


def make_controller(name: str, gains=None, config=None):
    """The controller object for `name` (ReferenceController or FixedController), with
    `resolve_gains(name, gains)`; it has `step(sensors) -> u`, `diag`, `reset()`, `kernel_args()`."""
    spec = get(name)
    g = resolve_gains(name, gains)
    if spec.family == FAMILY_FIXED:
        from firmware_model.fixed.controller import FixedController

        return FixedController(g, config=config)
    return ref.ReferenceController(g, kind=spec.kind, config=config)
