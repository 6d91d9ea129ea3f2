"""The `afsmc` command line. Each subcommand is a thin layer over a package function.

User mistakes (a ConfigError / ValueError from validation) print one line and exit 2; no traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

EXIT_USAGE = 2
#: The reader of the output went away (`afsmc ... | head`): exit 1 quietly, as rich's console (the
#: tables) and Python's documentation ("Note on SIGPIPE") do.
EXIT_PIPE = 1



class UsageError(ValueError):
    pass


def add_scenario_args(p: argparse.ArgumentParser, *, duration: float = 10.0) -> None:
    p.add_argument("--road", default="iso8608:C", help="road spec: iso8608:A..H, bump:H[:L], pothole:D, step:H, sine:A:F, random:A, zero")
    p.add_argument("--speed", type=float, default=20.0, help="vehicle speed, m/s (default 20)")
    p.add_argument("--duration", type=float, default=duration, help=f"simulated time, s (default {duration:g})")
    p.add_argument("--seed", type=int, default=0, help="road seed (default 0)")
    p.add_argument("--torque", default=None, help="body torque: none, braking, cornering (or a parameterised spec)")
    p.add_argument("--vehicle", default=None, help="TOML file overriding vehicle parameters")


def _add_controller_args(p: argparse.ArgumentParser, default: str = "afsmc") -> None:
    from closedloop.registry import CONTROLLER_NAMES as CONTROLLERS

    p.add_argument("--controller", default=default, choices=CONTROLLERS, help=f"default {default}")
    p.add_argument("--gains", default=None, help="gain file (JSON); default: the project's default gains for the controller")


def load_vehicle_arg(path):
    from plant.params import VehicleParams, load_vehicle

    return load_vehicle(path) if path else VehicleParams()


def check_scenario(args) -> None:
    if not (0.0 < args.duration <= 3600.0):
        raise UsageError(f"--duration {args.duration:g} s is out of range (0, 3600]")
    if not (0.0 < args.speed <= 100.0):
        raise UsageError(f"--speed {args.speed:g} m/s is out of range (0, 100]")
    if args.seed < 0:
        raise UsageError(f"--seed {args.seed} must be >= 0")
    # The road and torque specs are parsed here too (pure Python, no tables built), so that a
    # mistyped spec stops a command before it starts sessions or workers, not after.
    from plant.roads import parse_road
    from plant.torques import parse_torque

    parse_road(args.road)
    parse_torque(getattr(args, "torque", None))


def _excitation(args, vehicle):
    from plant.sim import make_excitation

    return make_excitation(
        args.road, args.torque, duration_s=args.duration, speed_mps=args.speed, seed=args.seed, vehicle=vehicle
    )


#: ride_metrics keys that are the same quantity as a comfort key (shown once when both are there)
_SAME_AS_COMFORT = {"heave_acc_wk_rms": "heave_wk_rms", "heave_acc_rms": "heave_rms", "roll_acc_rms": "roll_rms",
                    "pitch_acc_rms": "pitch_rms", "susp_travel_max": "travel_max_m"}


def metric_rows(metrics: dict[str, float]) -> list[tuple[str, str, str]]:
    """(key, label, unit) of the metrics a table shows for `metrics`, in order: the ISO 2631-1
    comfort metrics (plant.comfort) first, then the paper's costs and the other ride metrics."""
    from plant.comfort import COMFORT_LABELS
    from plant.metrics import METRIC_LABELS

    out = [(k, label, unit) for k, (label, unit) in COMFORT_LABELS.items() if k in metrics]
    out += [(k, label, unit) for k, (label, _, unit) in METRIC_LABELS.items()
            if k in metrics and _SAME_AS_COMFORT.get(k) not in metrics]
    return out


def _console():
    import shutil

    from rich.console import Console

    # Piped output (CI logs, `| tee`) gets a width that fits the table instead of rich's 80.
    width = None if sys.stdout.isatty() else max(140, shutil.get_terminal_size((140, 24)).columns)
    return Console(width=width)


def print_ratio_table(rows: dict[str, dict[str, float]], title: str, note: str | None = None) -> None:
    """rows: column name -> metrics dict, the first the reference (passive): its values, then
    every other column as a ratio to it; where the reference is 0 (a passive car's command) the
    value itself is shown, marked '='."""
    from rich.table import Table

    names = list(rows)
    base = rows[names[0]]
    table = Table(title=title, caption=note)
    table.add_column("metric", no_wrap=True)
    table.add_column("unit", no_wrap=True)
    table.add_column(names[0], justify="right")
    for n in names[1:]:
        table.add_column(n, justify="right", min_width=11)  # a registry name (afsmc-force) unbroken
    for key, label, unit in metric_rows(base):
        b = base[key]
        cells = [f"{b:.4g}"]
        for n in names[1:]:
            v = rows[n].get(key, float("nan"))
            cells.append(f"{v / b:.3f}" if b else f"= {v:.3g}")
        table.add_row(label, unit, *cells)
    _console().print(table)


def print_metrics_table(rows: dict[str, dict[str, float]], title: str) -> None:
    """rows: column name -> metrics dict. Prints a rich table; ratios vs the first column."""
    from rich.table import Table

    names = list(rows)
    table = Table(title=title)
    table.add_column("metric")
    table.add_column("unit")
    for n in names:
        table.add_column(n, justify="right")
    if len(names) > 1:
        for n in names[1:]:
            table.add_column(f"{n}/{names[0]}", justify="right")
    for key, label, unit in metric_rows(rows[names[0]]):
        vals = [rows[n].get(key, float("nan")) for n in names]
        cells = [f"{v:.4g}" for v in vals]
        if len(names) > 1:
            base = vals[0]
            cells += [f"{v / base:.3f}" if base else "-" for v in vals[1:]]
        table.add_row(label, unit, *cells)
    _console().print(table)


#: Units of the channels --sensor-noise takes (closedloop.step.sensor_model's names: the corner
#: sensors of the CAN frame, plant.sensors.SENSOR_NAMES, then the actuator's own transducers,
#: which only the force-loop controllers read).
NOISE_UNITS = {"Z": "m", "Zd": "m/s", "W": "m", "Wd": "m/s", "F": "N", "PL": "Pa", "xv": "m"}


def parse_sensor_noise(text: str | None) -> dict[str, float] | None:
    """`CH=SD[,CH=SD...]` -> {channel: standard deviation}; a one-line UsageError otherwise."""
    import math

    if text is None:
        return None
    from plant.sensors import SENSOR_NAMES

    channels = (*SENSOR_NAMES, "PL", "xv")
    allowed = ", ".join(f"{c} ({NOISE_UNITS[c]})" for c in channels)
    out: dict[str, float] = {}
    for item in text.split(","):
        ch, sep, sd = item.strip().partition("=")
        ch = ch.strip()
        if not sep:
            raise UsageError(f"--sensor-noise item '{item.strip()}' must be CH=SD, CH one of {allowed}")
        if ch not in channels:
            raise UsageError(f"--sensor-noise channel '{ch}' must be one of {allowed}")
        if ch in out:
            raise UsageError(f"--sensor-noise channel '{ch}' is given twice")
        try:
            v = float(sd)
        except ValueError:
            v = math.nan
        if not (math.isfinite(v) and v >= 0.0):
            raise UsageError(f"--sensor-noise {ch}={sd.strip()}: the standard deviation must be a finite number >= 0 "
                             f"({NOISE_UNITS[ch]})")
        out[ch] = v
    return out


def check_actuator(controller: str, actuator: str) -> None:
    """--actuator ideal is the force family's bound; the paper's loop drives the valve itself."""
    from closedloop.registry import ACTUATORS, CONTROLLERS, FAMILY_FORCE

    if actuator not in ACTUATORS:
        raise UsageError(f"--actuator '{actuator}' must be one of {', '.join(ACTUATORS)}")
    if actuator != "hydraulic" and CONTROLLERS[controller].family != FAMILY_FORCE:
        force = ", ".join(n for n, s in CONTROLLERS.items() if s.family == FAMILY_FORCE)
        raise UsageError(f"--actuator {actuator} applies to the force-loop controllers ({force}); "
                         f"'{controller}' drives the valve itself (use --actuator hydraulic)")


PLOT_SUFFIXES = (".png", ".pdf", ".svg")


def check_plot_path(path, what: str = "--plot") -> Path:
    """A plot file output: a suffix matplotlib writes, not a folder, a creatable parent."""
    from afsmc_common import ConfigError
    from afsmc_common.outputs import writable_file

    path = Path(path)
    if path.suffix.lower() not in PLOT_SUFFIXES:
        raise ConfigError(f"{what} '{path}' must end in {', '.join(PLOT_SUFFIXES)}")
    return writable_file(path, what)


def check_npz_path(path, what: str = "--out") -> Path:
    """An NPZ file output. numpy appends '.npz' to any other name, so the file written would not
    be the one named: other suffixes are refused."""
    from afsmc_common import ConfigError
    from afsmc_common.outputs import writable_file

    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"{what} '{path}' is a folder; give a file name ending in .npz")
    if path.suffix.lower() != ".npz":
        raise ConfigError(f"{what} '{path}' must end in .npz (numpy would write '{path}.npz')")
    return writable_file(path, what)


def cmd_simulate(args) -> int:
    import numpy as np

    from afsmc_common.outputs import atomic_write
    from closedloop.loop import run_closed_loop
    from plant import metrics
    from plant.comfort import comfort_metrics

    check_scenario(args)
    check_actuator(args.controller, args.actuator)
    noise = parse_sensor_noise(args.sensor_noise)
    if args.noise_seed < 0:
        raise UsageError(f"--noise-seed {args.noise_seed} must be >= 0")
    # Output paths are checked before the run: a bad one costs nothing and writes nothing.
    out = check_npz_path(args.out) if args.out else None
    plot = check_plot_path(args.plot) if args.plot else None
    vehicle = load_vehicle_arg(args.vehicle)
    exc = _excitation(args, vehicle)
    from closedloop.registry import resolve_gains

    gains = resolve_gains(args.controller, args.gains)
    res = run_closed_loop(vehicle, exc, args.controller, gains=gains, actuator=args.actuator, sensor_noise=noise,
                          sensor_delay=args.sensor_delay, noise_seed=args.noise_seed)
    m = {**metrics.ride_metrics(res, vehicle), **comfort_metrics(res, vehicle)}
    if out:
        def write_npz(tmp):
            with open(tmp, "wb") as f:  # a file object: numpy adds no suffix
                np.savez_compressed(f, **res.arrays())

        atomic_write(out, write_npz)
    if plot:
        from plant.plots import plot_run

        atomic_write(plot, lambda tmp: plot_run(res, tmp, title=f"{res.controller} on {args.road} at {args.speed:g} m/s"),
                     "--plot")
    if args.json:
        from afsmc_common.outputs import dumps_strict

        print(dumps_strict({k: float(v) for k, v in m.items()}))
    else:
        extras = [f"{args.actuator} actuator"] if args.actuator != "hydraulic" else []
        if noise:
            extras.append("sensor noise " + ", ".join(f"{k}={v:g} {NOISE_UNITS[k]}" for k, v in noise.items()))
        if args.sensor_delay:
            extras.append("sensors one sample late")
        title = f"{args.controller}, road {args.road}, {args.speed:g} m/s, {args.duration:g} s"
        print_metrics_table({args.controller: m}, ", ".join([title, *extras]))
        if out:
            print(f"wrote {out}")
        if plot:
            print(f"wrote {plot}")
    from plant.limits import run_warning

    warning = run_warning(res, vehicle)  # bump stops, tyre lift-off (stderr: --json stays JSON)
    if warning:
        print(warning, file=sys.stderr)
    return 0




def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="afsmc", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("simulate", help="simulate one run offline and print its ride metrics")
    _add_controller_args(p, default="passive")
    add_scenario_args(p)
    p.add_argument("--out", default=None, help="write the run as NPZ")
    p.add_argument("--plot", default=None, help="write a PNG of the run")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.add_argument("--actuator", default="hydraulic",
                   help="hydraulic (default) or ideal: the outer law's force applied exactly, the bound "
                        "(force-loop controllers only: afsmc-force, smc-force, skyhook, lqr)")
    p.add_argument("--sensor-noise", default=None, metavar="CH=SD[,CH=SD...]",
                   help="white sensor noise, standard deviation per channel: Z, W (m), Zd, Wd (m/s), F (N), "
                        "PL (Pa), xv (m); e.g. Z=1e-4,F=20")
    p.add_argument("--sensor-delay", action="store_true", help="every sensor reaches the controller one sample late")
    p.add_argument("--noise-seed", type=int, default=0, help="seed of the sensor noise (default 0)")
    p.set_defaults(func=cmd_simulate)

    _register_optional(sub)
    return parser


def _register_optional(sub) -> None:
    """Subcommands whose modules register themselves (`register(subparsers)`)."""
    import importlib

    for module in ("afsmc_cli.experiment_cmd", "afsmc_cli.tune_cmd", "afsmc_cli.accuracy_cmd", "afsmc_cli.gains_cmd", "afsmc_cli.hil_cmds", "afsmc_cli.hdl_cmd", "afsmc_cli.campaign_cmd"):
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name and module.startswith(exc.name):
                continue
            raise
        mod.register(sub)


def _input_files(args) -> list[tuple[str, Path]]:
    """(option, path) of every command-line value naming an existing file (the inputs)."""
    out = []
    for key, val in sorted(vars(args).items()):
        vals = val if isinstance(val, list) else [val]
        for v in vals:
            if isinstance(v, str) and v and len(v) < 4096:
                try:
                    if Path(v).is_file():
                        out.append((key, Path(v)))
                except OSError:
                    pass
    return out


def _blame(args, exc: BaseException) -> str:
    """Which input file a decode error came from (the exception does not say): the first input
    that fails the same decoding when read again here."""
    for key, path in _input_files(args):
        opt = "--" + key.replace("_", "-") if key not in ("file", "log") else key.upper()
        try:
            data = path.read_bytes()
            if isinstance(exc, UnicodeDecodeError):
                data.decode("utf-8")
            elif isinstance(exc, (json.JSONDecodeError, RecursionError)) and path.suffix.lower() == ".json":
                json.loads(data)
            else:
                continue
        except (UnicodeDecodeError, json.JSONDecodeError, RecursionError):
            return f"{opt} '{path}'"
        except OSError:
            continue
    return "an input file"


def user_error_message(args, exc: BaseException) -> str | None:
    """One line for a user-caused exception, or None when `exc` is a bug (a traceback then)."""
    import zlib

    from afsmc_common import ConfigError

    if isinstance(exc, (ConfigError, UsageError)):
        return str(exc)
    if isinstance(exc, OSError) and not isinstance(exc, (BlockingIOError, ConnectionError)):
        what = f"'{exc.filename}'" if exc.filename is not None else ""
        if getattr(exc, "filename2", None):
            what += f" -> '{exc.filename2}'"
        reason = exc.strerror or str(exc)
        return f"{what}: {reason}" if what else reason
    if isinstance(exc, UnicodeDecodeError):
        return f"{_blame(args, exc)} is not UTF-8 text (byte {exc.start}: {exc.reason}); a binary file?"
    if isinstance(exc, RecursionError):
        return f"{_blame(args, exc)} is nested too deeply to read"
    if isinstance(exc, json.JSONDecodeError):
        return f"{_blame(args, exc)} is not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}"
    if isinstance(exc, zlib.error):
        return f"damaged compressed data ({exc}) in {_blame_log(args)}"
    try:
        from can.io.blf import BLFParseError

        if isinstance(exc, BLFParseError):
            return f"damaged BLF file {_blame_log(args)}: {exc}"
    except ImportError:
        pass
    try:
        from plant.sim import SimulationDiverged

        if isinstance(exc, SimulationDiverged):
            return f"the simulation diverged: {exc}"
    except ImportError:
        pass
    return None


def _blame_log(args) -> str:
    files = [f"'{p}'" for _, p in _input_files(args)]
    return ", ".join(files) or "an input file"


def main(argv: list[str] | None = None) -> int:
    """The CLI's one boundary for user errors: any of them prints `afsmc <cmd>: error: ...` on one
    line and exits 2 (EXIT_USAGE); an interrupt exits 130; a closed output pipe ends the command
    quietly with EXIT_PIPE."""
    import os

    try:
        code = run(argv)
        sys.stdout.flush()  # here, not at the interpreter's exit, where a closed pipe is an ignored error
        return code
    except BrokenPipeError:
        # Python ignores SIGPIPE, so a write to a pipe whose reader has gone raises instead of
        # killing the process. Stop as a shell tool would; stdout onto /dev/null, or the
        # interpreter's final flush fails again. A session's folder was already committed or
        # marked interrupted by its own handlers, which this exception passed through.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        return EXIT_PIPE


def run(argv: list[str] | None = None) -> int:
    """Parse argv and run the command (main's body, without the pipe handling)."""
    from afsmc_common import interrupts

    parser = build_parser()
    args = parser.parse_args(argv)
    # SIGTERM ends a command through the same path as Ctrl-C (logs closed, folders committed or
    # marked interrupted by the handlers' finally blocks, exit 130); inside a HIL node's sample
    # loop both are honoured at the next sample, not wherever the signal lands (interrupts.py).
    old = interrupts.install()
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print(f"afsmc {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        msg = user_error_message(args, exc)
        if msg is None:
            raise
        msg = " ".join(str(msg).split())  # one line, whatever the message held
        print(f"afsmc {args.command}: error: {msg}", file=sys.stderr)
        return EXIT_USAGE
    finally:
        interrupts.restore(old)


if __name__ == "__main__":
    sys.exit(main())
