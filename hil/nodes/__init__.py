"""The HIL's two CAN nodes: the plant (`plant_node`) and the controller ECU (`ecu_node`).

They share nothing but CAN frames (canframes); this module holds the rules both obey: frame IDs,
the controller kinds the frames carry, and the failsafe state machine (docs/hil.md).
"""

from __future__ import annotations

import enum
import os

import numpy as np

from afsmc_common import DBC_PATH, SAMPLE_PERIOD_S, ConfigError
from afsmc_common.timing import cycle_times_ms
from canframes import (FAILSAFE_AFTER_MISSES, RECOVER_AFTER_VALID, ActSensorFrame, CommandFrame, ControllerKind,
                       DiagFrame, SensorFrame, SessionFrame)
from canframes.e2e import FailsafeMonitor  # noqa: F401 (re-exported: the nodes and tests import it from here)
from closedloop import registry

SESSION_ID = SessionFrame().frame_id
SENSOR_ID = SensorFrame().frame_id
ACT_SENSOR_ID = ActSensorFrame().frame_id
COMMAND_ID = CommandFrame().frame_id
DIAG_ID = DiagFrame().frame_id

#: The sample period (the DBC's cycle time of the sensor and command frames).
DT_S = SAMPLE_PERIOD_S
#: FAILSAFE_AFTER_MISSES / RECOVER_AFTER_VALID and FailsafeMonitor (imported above): the failsafe rule, defined once in
#: canframes.e2e (what a node then commands: `FAILSAFE_ACTION`, `failsafe_command`).
#: Lockstep: after this many consecutive misses the ECU is taken for gone and the plant waits at
#: most 1 ms per sample (instead of the full timeout) until a valid command arrives again.
DEAD_AFTER_MISSES = 10
#: The diagnostic frame goes out every DIAG_EVERY_SAMPLES samples (the DBC's cycle time of
#: AFSMC_Diag over the sample period: 10 ms / 1 ms) ...
DIAG_EVERY_SAMPLES = round(cycle_times_ms(DBC_PATH)["AFSMC_Diag"] * 1e-3 / SAMPLE_PERIOD_S)
#: ... in real-time mode only while at least this long remains before the next sensor frame
#: (docs/can.md: a 64-byte FD frame occupies the bus 405.5 us; sent later it would delay the
#: next sensor frame). Otherwise it waits for the next millisecond.
DIAG_MIN_SLACK_S = 405.5e-6

#: What each registered controller puts in the frames' Kind field (the registry's frame_kind: a
#: fixed-point model carries its law's: afsmc-fixed AFSMC, afsmc-force-fixed AFSMC_FORCE); only
#: controllers that have one run over CAN.
CONTROLLER_KINDS = {name: ControllerKind[spec.frame_kind.upper()] for name, spec in registry.CONTROLLERS.items()
                    if spec.frames_capable}
#: The controllers whose ECU needs the actuator-sensor frame (PL, xv) of every sample as well.
READS_ACT_SENSORS = frozenset(name for name in CONTROLLER_KINDS if registry.CONTROLLERS[name].reads_actuator_sensors)
MODES = ("lockstep", "realtime")


def check_controller_name(name: str) -> str:
    spec = registry.CONTROLLERS.get(name)
    if spec is not None and not spec.frames_capable:
        raise ConfigError(f"controller '{name}' has no frame kind (closedloop.registry), so it cannot run over the "
                          f"CAN frames; the HIL runs {', '.join(CONTROLLER_KINDS)}")
    if name not in CONTROLLER_KINDS:
        raise ConfigError(f"controller '{name}' must be one of {', '.join(CONTROLLER_KINDS)}")
    return name


def check_mode(mode: str) -> str:
    if mode not in MODES:
        raise ConfigError(f"mode '{mode}' must be one of {', '.join(MODES)}")
    return mode


#: The fixed-point firmware models the ECU can run: controller -> (module, class).
FIXED_MODELS = {"afsmc-fixed": ("firmware_model.fixed.controller", "FixedController"),
                "afsmc-force-fixed": ("firmware_model.fixed.force_loop", "FixedForceController"),
                "afsmc-eq-fixed": ("firmware_model.fixed.force_loop", "FixedForceController")}


def fixed_model_error(controller: str = "afsmc-fixed") -> str | None:
    """Why the fixed-point firmware model of `controller` (FIXED_MODELS) cannot be used, or None when it can."""
    import importlib

    module, cls = FIXED_MODELS[controller]
    path = module.replace(".", "/") + ".py"
    try:
        mod = importlib.import_module(module)
    except ImportError as exc:
        return f"the fixed-point model ({path}, {cls}) is not importable: {exc}"
    if not hasattr(mod, cls):
        return f"{path} has no {cls}"
    return None


def make_node_controller(name: str, gains=None):
    """`closedloop.registry.make_controller` with a fixed model's absence turned into a ConfigError."""
    from closedloop.registry import make_controller

    check_controller_name(name)
    if name in FIXED_MODELS:
        why = fixed_model_error(name)
        if why:
            raise ConfigError(f"controller '{name}': {why}")
    return make_controller(name, gains)


class FailsafeAction(enum.Enum):
    """What a node commands while in failsafe. The one place both nodes take it from.

    BYPASS (the default): valves 0 V and the failsafe bypass valve across the actuator's chambers
    open (plant.model.ACT_BYPASS), as a real hydraulic active suspension does on a fault, so that
    the passive spring and damper carry the car. The bypass is a plant-side valve driven by the
    node that declared the failsafe; the command frame carries the ECU's failsafe bit, which the
    plant node honours the same way.
    ZERO_VOLTS: valves 0 V only. This is NOT the passive car: with the servo valve centred the
    chambers are shut and the strut is stiff (9.8 kN at u = 0 measured before the bypass existed:
    heave Wk 2.56 vs 0.43 m/s^2 for passive). Kept to show why the bypass is needed."""

    BYPASS = "bypass"
    ZERO_VOLTS = "zero-volts"


#: The failsafe behaviour of both nodes (see FailsafeAction).
FAILSAFE_ACTION = FailsafeAction.BYPASS


def failsafe_command(out: np.ndarray, action: FailsafeAction = FAILSAFE_ACTION) -> bool:
    """Write the failsafe valve command into `out` (4,) in place; returns the bypass request
    (False for every action there is today). No allocation: the real-time loops call it."""
    if action is FailsafeAction.ZERO_VOLTS:
        out[:] = 0.0
        return False
    if action is FailsafeAction.BYPASS:
        out[:] = 0.0
        return True
    raise ConfigError(f"failsafe action {action!r} is not implemented")


#: Real-time waits: a blocking wait (select / futex) ends this long before the target time and the
#: rest is spent polling on perf_counter. A wake-up from a blocking wait overshoots by 50-100 us
#: for a normally scheduled thread (the kernel's default 50 us timer slack plus the scheduler);
#: 200 us of spinning absorbs that (and, at <= 20 % of a core, stays clear of the kernel's
#: real-time throttling, sched_rt_runtime_us = 95 %).
SPIN_S = 200e-6
#: Real-time: the plant's first tick comes this long after its START frame (the ECU sets its
#: session up first); the ECU expects the first sensor frame then.
START_LEAD_S = 20e-3
#: Real-time, process transports, SCHED_FIFO: how long a node busy-polls for a frame it expects
#: before it falls back to a blocking wait (`may_spin`): the plant after each sensor frame (for
#: its command; a dead ECU then costs 40 % of a core, below the kernel's 95 % real-time limit),
#: the ECU from ECU_SPIN_EARLY_S before the next sensor frame is due to ECU_SPIN_LATE_S after.
PLANT_SPIN_S = 400e-6
ECU_SPIN_EARLY_S = 150e-6
ECU_SPIN_LATE_S = 250e-6


def may_spin(in_process_bus: bool) -> bool:
    """Whether the calling thread should busy-poll for frames it expects: only under SCHED_FIFO
    (a normally scheduled thread that spins just loses its time slice sooner) and only between
    processes (on the in-process virtual bus the other node is a thread of this interpreter: a
    spinning node would hold the GIL the other needs to answer)."""
    if in_process_bus:
        return False
    try:
        return os.sched_getscheduler(0) == os.SCHED_FIFO
    except (AttributeError, OSError):
        return False

_PR_SET_TIMERSLACK = 29


def set_timer_slack_ns(ns: int = 1) -> bool:
    """The calling thread's timer slack (Linux prctl PR_SET_TIMERSLACK): how late the kernel may
    end a sleep to merge wake-ups; default 50 us for normal threads. False where unsupported."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(ns), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


_MCL_CURRENT = 1


def lock_memory() -> bool:
    """mlockall(MCL_CURRENT): the pages mapped now stay resident, so a paced node never waits for
    a page to come back from disk (the interpreter's and numba's code pages are file-backed and
    reclaimable). Later allocations are not locked (the loops allocate nothing per sample).
    False where not permitted (needs CAP_IPC_LOCK or a large enough RLIMIT_MEMLOCK)."""
    try:
        import ctypes

        return ctypes.CDLL(None, use_errno=True).mlockall(_MCL_CURRENT) == 0
    except (OSError, AttributeError):
        return False


def check_cpu(cpu, what: str = "cpu") -> int | None:
    if cpu is None:
        return None
    n = os.cpu_count() or 1
    if isinstance(cpu, bool) or not isinstance(cpu, int) or not 0 <= cpu < n:
        raise ConfigError(f"{what} {cpu!r} must be an integer in 0..{n - 1} (this machine's CPUs)")
    return cpu  # (not checked against this thread's affinity: a pinned plant starts the ECU)


def pin_to_cpu(cpu: int | None):
    """Pin the calling thread (Linux: pid 0 is the calling thread) to one CPU; returns the old
    CPU set for `unpin`, or None when `cpu` is None."""
    if cpu is None:
        return None
    old = os.sched_getaffinity(0)
    try:
        os.sched_setaffinity(0, {cpu})
    except (OSError, ValueError) as exc:
        raise ConfigError(f"cannot pin to cpu {cpu!r}: {exc}") from None
    return old


def unpin(old) -> None:
    if old is not None:
        os.sched_setaffinity(0, old)


class RealtimeThread:
    """Context for the calling thread of a paced node: SCHED_FIFO at `priority` (None: normal
    scheduling), pinned to `cpu` (None: anywhere), timer slack 1 ns. Undone on exit."""

    def __init__(self, priority: int | None = None, cpu: int | None = None):
        self.priority = priority
        self.cpu = cpu

    def __enter__(self):
        self._affinity = pin_to_cpu(self.cpu)
        try:
            self._sched = set_rt_priority(self.priority)
        except BaseException:
            unpin(self._affinity)
            raise
        set_timer_slack_ns(1)
        if self.priority is not None:
            lock_memory()
        return self

    def __exit__(self, *exc):
        try:
            restore_scheduling(self._sched)
        finally:
            unpin(self._affinity)


def set_rt_priority(priority: int | None):
    """Run the calling thread under SCHED_FIFO at `priority` (1..99); returns what to pass to
    `restore_scheduling`. None: leave the scheduling alone. A paced 1 kHz node on a busy machine
    otherwise waits behind other processes' time slices (several ms)."""
    import os

    if priority is None:
        return None
    if not (isinstance(priority, int) and 1 <= priority <= 99):
        raise ConfigError(f"rt priority {priority!r} must be an integer in 1..99 (SCHED_FIFO)")
    old = (os.sched_getscheduler(0), os.sched_getparam(0))
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        raise ConfigError("rt priority needs permission to use SCHED_FIFO (root or CAP_SYS_NICE)") from None
    return old


class NoGC:
    """Context: the cyclic garbage collector off (objects so far frozen) for a paced run. A full
    collection over the ~10^6 objects numba and cantools leave behind takes tens of ms, i.e. tens
    of missed samples; the loops themselves make no reference cycles worth collecting."""

    def __init__(self, enabled: bool = True, collect: bool = True):
        self.enabled = enabled
        self.collect = collect

    def __enter__(self):
        import gc

        self._was = gc.isenabled()
        if self.enabled:
            if self.collect:
                collect_and_freeze()
            gc.disable()
        return self

    def __exit__(self, *exc):
        import gc

        if self.enabled:
            gc.unfreeze()
            if self._was:
                gc.enable()


def collect_and_freeze() -> None:
    """A full collection now, and everything alive moved out of the collector's sight: the next
    collections are cheap. Nodes call it before a session starts (the ECU when it answers RESET),
    never between START and the first ticks: a collection over ~10^6 objects takes 0.1-0.5 s."""
    import gc

    gc.collect()
    gc.freeze()


def restore_scheduling(old) -> None:
    import os

    if old is not None:
        os.sched_setscheduler(0, old[0], old[1])


def e2e_counts(receiver) -> dict[str, int]:
    """An E2EReceiver's counters by status name (lower case), plus the frames it saw lost."""
    out = {s.name.lower(): int(n) for s, n in receiver.counts.items()}
    out["lost"] = int(receiver.lost)
    return out


def percentiles_us(values_s, qs=(50.0, 99.0, 99.9)) -> dict[str, float]:
    """{'p50': .., 'p99': .., 'p99.9': .., 'max': .., 'n': ..} in microseconds over finite values."""
    v = np.asarray(values_s, dtype=np.float64)
    v = v[np.isfinite(v)]
    out: dict[str, float] = {"n": int(v.size)}
    for q in qs:
        out[f"p{q:g}"] = float(np.percentile(v, q) * 1e6) if v.size else float("nan")
    out["max"] = float(v.max() * 1e6) if v.size else float("nan")
    return out
