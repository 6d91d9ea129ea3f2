"""The one controller registry and the one gain resolver.

Every place that takes a controller by name (the CLI, the fused loops, the batch evaluator, the
HIL's ECU node, the studies) looks it up here.

One table, two weights: the table itself (`CONTROLLERS`: each controller's name, family, law
name, gain kind, description and the flags derived from them) imports nothing but afsmc_common,
so the CLI builds its argument choices from it without loading numba or a kernel. What runs a
controller hangs off the same rows and imports the firmware model on first use: `spec.kind` (the
law's code in the firmware kernels, looked up by its law name), `resolve_gains`,
`make_controller`. This module imports the firmware model only, not the plant, so the ECU process
stays free of plant code.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from afsmc_common import ConfigError

#: Controller families the one sample step (closedloop.step) dispatches on.
FAMILY_HELD = 0  # the caller holds the command (the HIL: it came over the bus)
FAMILY_FLOAT = 1  # firmware_model.reference.step_kernel
FAMILY_FIXED = 2  # firmware_model.fixed.controller.fixed_sample
FAMILY_FORCE = 3  # firmware_model.force_loop.step_inner: an outer law through the inner force loop
FAMILY_FORCE_FIXED = 4  # firmware_model.fixed.force_loop.fixed_force_sample: the AFSMC through it, integer

#: Actuators a force-family controller can drive: the hydraulic cylinder (through the inner force
#: loop) or an ideal force actuator (the outer law's force applied exactly: the bound).
ACTUATORS = ("hydraulic", "ideal")


@dataclass(frozen=True)
class ControllerSpec:
    """One controller the project can run."""

    name: str
    family: int  # FAMILY_FLOAT, FAMILY_FIXED, FAMILY_FORCE or FAMILY_FORCE_FIXED
    law: str  # the law by its firmware name: reference.KIND_NAMES (float, fixed), force_loop.OUTER_KINDS (force)
    gain_kind: str | None  # which gain files it takes ("afsmc", "smc", "skyhook", "lqr"); None: takes none
    description: str
    default_gains: str | None = None  # gain file (in gains/) when it is not the gain kind's default
    #: What the Session and Diag frames call it (a DBC value-table name of Session_Kind: a
    #: canframes.ControllerKind member, lower case); None: not runnable over the CAN frames.
    frame_kind: str | None = None

    @property
    def kind(self) -> int:
        """The law's code in the firmware kernels (for the fixed family: the law the fixed model
        implements). Imports the family's firmware module (numba) on first use."""
        if self.family in (FAMILY_FORCE, FAMILY_FORCE_FIXED):
            from firmware_model.force_loop import OUTER_KINDS

            return OUTER_KINDS[self.law]
        from firmware_model.reference import KIND_NAMES

        return KIND_NAMES[self.law]

    @property
    def actuated(self) -> bool:
        """Whether the car has an actuator to command (passive: springs and dampers only)."""
        return self.law != "passive"

    @property
    def batchable(self) -> bool:
        """Whether the batch evaluator runs it (float controllers, gain sets as arrays)."""
        return self.family in (FAMILY_FLOAT, FAMILY_FORCE)

    @property
    def frames_capable(self) -> bool:
        """Whether it can run over the CAN frames (the HIL): it has a frame kind."""
        return self.frame_kind is not None

    @property
    def inner_loop(self) -> bool:
        """Whether it runs the inner force loop (float or fixed): it reads PL and xv (over CAN: the
        actuator-sensor frame of each sample besides the sensor frame), and takes gain sets with
        an inner block."""
        return self.family in (FAMILY_FORCE, FAMILY_FORCE_FIXED)

    @property
    def reads_actuator_sensors(self) -> bool:
        """Over CAN it needs the actuator-sensor frame (the same set as `inner_loop`)."""
        return self.inner_loop


_SPECS = (
    ControllerSpec("passive", FAMILY_FLOAT, "passive", None, "springs and dampers, valve closed",
                   frame_kind="passive"),
    ControllerSpec("smc", FAMILY_FLOAT, "smc", "smc", "sliding-mode law + FOPID force loop, float",
                   frame_kind="smc"),
    ControllerSpec("afsmc", FAMILY_FLOAT, "afsmc", "afsmc", "adaptive fuzzy SMC + FOPID force loop, float",
                   frame_kind="afsmc"),
    # The fixed-point model carries the kind of the law it implements.
    ControllerSpec("afsmc-fixed", FAMILY_FIXED, "afsmc", "afsmc", "the AFSMC as integer-only firmware",
                   frame_kind="afsmc"),
    # The redesign (issue 12): outer laws through the inner force loop (feedforward + feedback).
    ControllerSpec("afsmc-force", FAMILY_FORCE, "afsmc", "afsmc",
                   "AFSMC law through the inner force loop, float", "afsmc_force.json", frame_kind="afsmc_force"),
    # The fixed-point model of afsmc-force carries its kind (as afsmc-fixed carries afsmc's).
    ControllerSpec("afsmc-force-fixed", FAMILY_FORCE_FIXED, "afsmc", "afsmc",
                   "AFSMC law through the inner force loop, integer-only firmware model", "afsmc_force.json",
                   frame_kind="afsmc_force"),
    ControllerSpec("afsmc-eq", FAMILY_FORCE, "afsmc-eq", "afsmc",
                   "AFSMC law + nominal-model equivalent control through the inner force loop, float",
                   "afsmc_eq.json", frame_kind="afsmc_eq"),
    # The fixed-point model of afsmc-eq: afsmc-force-fixed with stage E (its tables switch it on).
    ControllerSpec("afsmc-eq-fixed", FAMILY_FORCE_FIXED, "afsmc-eq", "afsmc",
                   "AFSMC law + equivalent control through the inner force loop, integer-only firmware model",
                   "afsmc_eq.json", frame_kind="afsmc_eq"),
    ControllerSpec("smc-force", FAMILY_FORCE, "smc", "smc", "SMC law through the inner force loop, float",
                   frame_kind="smc_force"),
    ControllerSpec("skyhook", FAMILY_FORCE, "skyhook", "skyhook",
                   "modal skyhook + groundhook through the inner force loop, float", "skyhook.json",
                   frame_kind="skyhook"),
    ControllerSpec("lqr", FAMILY_FORCE, "lqr", "lqr",
                   "LQR of the linearised full car through the inner force loop, float", "lqr.json",
                   frame_kind="lqr"),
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


def default_gain_file(name: str) -> Path | None:
    """The gain file controller `name` runs when given none, as resolve_gains loads it (its
    registry row's, else the gain kind's default, gains.DEFAULT_FILES); None for passive."""
    from firmware_model.gains import DEFAULT_FILES, GAINS_DIR

    spec = get(name)
    if spec.gain_kind is None:
        return None
    return GAINS_DIR / (spec.default_gains or DEFAULT_FILES[spec.gain_kind])


def resolve_gains(name: str, gains=None):
    """What controller `name` runs: a GainSet (AFSMC/SMC laws) or a law parameter vector
    (skyhook, LQR), from `gains` (a GainSet, a parameter array, or a gain-file path) or None for
    the controller's default file. Passive takes none: returns None, and refuses given gains
    rather than ignoring them."""
    from firmware_model.gains import GAINS_DIR, GainSet, default_gains, load_gains

    spec = get(name)
    if spec.gain_kind is None:
        if gains is not None:
            raise ConfigError(f"controller '{name}' takes no gains (got {gains if isinstance(gains, (str, Path)) else 'a gain set'})")
        return None
    if spec.gain_kind in ("skyhook", "lqr"):
        return _law_params(spec, GAINS_DIR / spec.default_gains if gains is None else gains)
    if gains is None:
        return load_gains(GAINS_DIR / spec.default_gains) if spec.default_gains else default_gains(spec.gain_kind)
    g = load_gains(gains) if isinstance(gains, (str, Path)) else gains
    if not isinstance(g, GainSet):
        raise ConfigError(f"gains must be a GainSet or a gain file, got {type(gains).__name__}")
    if g.controller != spec.gain_kind:
        raise ConfigError(f"gain set is for '{g.controller}', but controller '{name}' takes '{spec.gain_kind}' gains")
    if spec.law == "afsmc-eq" and g.equivalent is None:
        raise ConfigError(f"controller '{name}' needs a gain set with an 'equivalent' block (gains/{spec.default_gains})")
    if g.equivalent is not None and spec.law != "afsmc-eq":
        eq = next(n for n, s in CONTROLLERS.items() if s.law == "afsmc-eq")
        raise ConfigError(f"the gain set has an 'equivalent' block, which controller '{name}' would ignore; run it with '{eq}'")
    if getattr(g, "inner", None) is not None and not spec.inner_loop:
        force = next(n for n, s in CONTROLLERS.items() if s.family == FAMILY_FORCE and s.gain_kind == spec.gain_kind)
        raise ConfigError(f"the gain set has an inner force-loop block, which controller '{name}' (the paper's FOPID "
                          f"loop) would ignore; run it with '{force}'")
    return g


def _law_params(spec: ControllerSpec, gains):
    import numpy as np

    from firmware_model import outer_laws as ol

    if isinstance(gains, np.ndarray):
        return np.ascontiguousarray(gains, dtype=np.float64)
    if not isinstance(gains, (str, Path)):
        raise ConfigError(f"controller '{spec.name}' takes a {spec.gain_kind} gain file, got {type(gains).__name__}")
    if spec.gain_kind == "lqr":
        return ol.lqr_params_from_gain_file(gains)
    return ol.skyhook_params_from_file(gains)


def make_controller(name: str, gains=None, config=None, *, actuator: str = "hydraulic", inner_gains=None):
    """The controller object for `name` (ReferenceController, FixedController, ForceLoopController
    or FixedForceController), with `resolve_gains(name, gains)`; it has `step(sensors) -> u`, `diag`,
    `reset()`, `kernel_args()`. `actuator` (force family only): "hydraulic" or "ideal"."""
    spec = get(name)
    if actuator not in ACTUATORS:
        raise ConfigError(f"actuator '{actuator}' must be one of {', '.join(ACTUATORS)}")
    if actuator != "hydraulic" and spec.family != FAMILY_FORCE:
        force = [n for n, s in CONTROLLERS.items() if s.family == FAMILY_FORCE]
        raise ConfigError(f"controller '{name}' drives the valve itself; an ideal actuator takes one of {', '.join(force)}")
    g = resolve_gains(name, gains)
    if spec.family == FAMILY_FIXED:
        from firmware_model.fixed.controller import FixedController

        return FixedController(g, config=config)
    if spec.family == FAMILY_FORCE_FIXED:
        from firmware_model.fixed.force_loop import FixedForceController

        return FixedForceController(g, config=config, inner_gains=inner_gains)
    if spec.family == FAMILY_FORCE:
        from firmware_model.force_loop import ForceLoopController

        law = g if spec.gain_kind in ("skyhook", "lqr") else None
        gs = None if law is not None else g
        if gs is not None and gs.equivalent is not None:
            law = gs.equivalent_array()
        return ForceLoopController(spec.kind, gains=gs, law=law, config=config, ideal=actuator == "ideal",
                                   inner_gains=inner_gains, name=name)
    from firmware_model.reference import ReferenceController

    return ReferenceController(g, kind=spec.kind, config=config)
