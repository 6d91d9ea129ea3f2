"""What the paper experiments run: Table V amplitudes and the paper's printed values, the Fig. 7-10
scenarios, the controller arms and their gains, and the validated run configuration."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path


from firmware_model.config import ControllerConfig
from firmware_model.gains import GAINS_DIR, DEFAULT_FILES, GainSet, load_gains
from plant.params import ConfigError
from plant.roads import parse_road


AMPLITUDES_M = (0.01, 0.02, 0.03, 0.04, 0.05, 0.06, 0.07)
QUICK_AMPLITUDES_M = (0.01, 0.07)

#: The paper's Table V exactly as printed (strings, so the report can quote them verbatim).
PAPER_TABLE_V = {
    "passive": ("0.00085", "0.0394", "0.0998", "0.1967", "0.3462", "0.5882", "1.0235"),
    "smc": ("0.0011", "0.0054", "0.0128", "0.0241", "0.0403", "0.0631", "0.0956"),
    "afsmc": ("1.875e-04", "7.6328e-04", "0.00018", "0.0039", "0.0117", "0.0321", "0.0816"),
}
PAPER_LABELS = {"passive": "passive", "smc": "SMC", "afsmc": "AFSMC"}

DEFAULT_DURATION_S = 10.0
# Long enough that the torque events (on at 1 s, off at 2.4 s) are inside the run.
QUICK_DURATION_S = 3.0
DEFAULT_SPEED_MPS = 20.0
# The middle of Table V's amplitude range, so Fig. 7-10 show a typical Table V road.
DEFAULT_ROAD = "random:0.04"
DURATION_RANGE_S = (0.1, 3600.0)
SPEED_RANGE_MPS = (0.0, 100.0)
TABLE_V_ROAD = "random:{a:g}"
MAX_EXTRA_SEEDS = 50
DEFAULT_EXTRA_SEEDS = 4

ProgressFn = Callable[[str], None]


@dataclass(frozen=True)
class Scenario:
    name: str
    torque: str | None
    paper: str
    displacement_png: str
    acceleration_png: str
    caption: str


SCENARIOS = (
    Scenario("random", None, "Fig. 7 / Fig. 8", "fig07_random_displacements.png",
             "fig08_random_accelerations.png", "no body torque"),
    Scenario("cornering", "cornering", "Fig. 9", "fig09_cornering_displacements.png",
             "fig09_cornering_accelerations.png", "cornering (bending) torque"),
    Scenario("braking", "braking", "Fig. 10", "fig10_braking_displacements.png",
             "fig10_braking_accelerations.png", "braking torque"),
)
COST_PNG = "tableV_cost.png"

#: The redesign (issue 12) in the comfort table next to Table V: (label, registry name, actuator).
#: Each runs its default gain file; "ideal" is the same outer law on an ideal force actuator
#: (the bound the inner force loop can at best reach).
COMFORT_REDESIGN = (
    ("AFSMC-force", "afsmc-force", "hydraulic"),
    ("AFSMC-eq", "afsmc-eq", "hydraulic"),
    ("SMC-force", "smc-force", "hydraulic"),
    ("skyhook", "skyhook", "hydraulic"),
    ("LQR", "lqr", "hydraulic"),
    ("AFSMC-force ideal", "afsmc-force", "ideal"),
    ("AFSMC-eq ideal", "afsmc-eq", "ideal"),
    ("skyhook ideal", "skyhook", "ideal"),
    ("LQR ideal", "lqr", "ideal"),
)
#: The comfort table's columns (plant.comfort keys) and the paper's costs kept beside them.
COMFORT_COLUMNS = ("heave_wk_rms", "roll_w_rms", "pitch_w_rms", "heave_rms", "tyre_load_rms_n", "travel_max_m")
COMFORT_COST_COLUMNS = ("cost_tableV", "cost1")
COMFORT_PNG = "tableV_comfort_travel.png"


@dataclass(frozen=True)
class Arm:
    """One controller column of every table and figure."""

    label: str
    controller: str  # "passive" | "smc" | "afsmc"
    gains: GainSet | None
    source: str  # where the gains came from, for the report


def _load_arm_gains(path, controller: str, option: str) -> tuple[GainSet, str]:
    if path is None:
        p = GAINS_DIR / DEFAULT_FILES[controller]
        return load_gains(p), f"{p.parent.name}/{p.name} (default)"
    g = load_gains(path)
    if g.controller != controller:
        raise ConfigError(f"{option} '{path}' holds '{g.controller}' gains; it must be a '{controller}' gain file")
    return g, str(path)


def make_arms(gains_afsmc=None, gains_smc=None, compare_with=None) -> tuple[Arm, ...]:
    """passive, SMC, AFSMC (and a second AFSMC column when `compare_with` names a gain file)."""
    smc, smc_src = _load_arm_gains(gains_smc, "smc", "--gains-smc")
    afsmc, afsmc_src = _load_arm_gains(gains_afsmc, "afsmc", "--gains-afsmc")
    arms = [Arm("passive", "passive", None, "-"), Arm("SMC", "smc", smc, smc_src)]
    if compare_with is None:
        arms.append(Arm("AFSMC", "afsmc", afsmc, afsmc_src))
        return tuple(arms)
    other, other_src = _load_arm_gains(compare_with, "afsmc", "--compare-with")
    a = Path(str(gains_afsmc or DEFAULT_FILES["afsmc"])).stem
    b = Path(str(compare_with)).stem
    if a == b:
        a, b = f"{a}#1", f"{b}#2"
    arms.append(Arm(f"AFSMC[{a}]", "afsmc", afsmc, afsmc_src))
    arms.append(Arm(f"AFSMC[{b}]", "afsmc", other, other_src))
    return tuple(arms)


@dataclass(frozen=True)
class PaperConfig:
    out_dir: Path = Path("out/paper")
    duration_s: float = DEFAULT_DURATION_S
    speed_mps: float = DEFAULT_SPEED_MPS
    seed: int = 0
    road: str = DEFAULT_ROAD
    amplitudes_m: tuple[float, ...] = AMPLITUDES_M
    arms: tuple[Arm, ...] = field(default_factory=make_arms)
    quick: bool = False
    command: str = ""
    # Seeds seed+1 .. seed+extra_seeds rerun Table V's costs only: how much of a Table V cell is the
    # particular road rather than the controller.
    extra_seeds: int = 0

    def __post_init__(self) -> None:
        lo, hi = DURATION_RANGE_S
        if not isinstance(self.duration_s, (int, float)) or not (lo <= self.duration_s <= hi):
            raise ConfigError(f"--duration {self.duration_s!r} s is out of range [{lo:g}, {hi:g}]")
        lo, hi = SPEED_RANGE_MPS
        if not isinstance(self.speed_mps, (int, float)) or not (lo < self.speed_mps <= hi):
            raise ConfigError(f"--speed {self.speed_mps!r} m/s is out of range ({lo:g}, {hi:g}]")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"--seed {self.seed!r} must be an integer >= 0")
        parse_road(self.road)
        amps = tuple(float(a) for a in self.amplitudes_m)
        if not amps or len(set(amps)) != len(amps) or list(amps) != sorted(amps):
            raise ConfigError(f"amplitudes {amps!r} must be distinct and ascending")
        for a in amps:
            parse_road(TABLE_V_ROAD.format(a=a))
        object.__setattr__(self, "amplitudes_m", amps)
        kinds = [a.controller for a in self.arms]
        if not kinds or kinds[0] != "passive" or kinds.count("smc") != 1 or "afsmc" not in kinds:
            raise ConfigError(f"arms {kinds} must be passive first, one smc and at least one afsmc")
        if len({a.label for a in self.arms}) != len(self.arms):
            raise ConfigError("arm labels must be distinct")
        if isinstance(self.extra_seeds, bool) or not isinstance(self.extra_seeds, int) or not (
                0 <= self.extra_seeds <= MAX_EXTRA_SEEDS):
            raise ConfigError(f"--extra-seeds {self.extra_seeds!r} is out of range [0, {MAX_EXTRA_SEEDS}]")
        out = Path(self.out_dir)
        if out.exists() and not out.is_dir():
            raise ConfigError(f"--out '{out}' exists and is not a directory")
        object.__setattr__(self, "out_dir", out)

    @property
    def n_samples(self) -> int:
        return int(round(self.duration_s / ControllerConfig().h_s))
