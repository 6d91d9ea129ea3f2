"""The `afsmc` command line. Each subcommand is a thin layer over a package function.

User mistakes (a ConfigError / ValueError from validation) print one line and exit 2; no traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

EXIT_USAGE = 2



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


def _excitation(args, vehicle):
    from plant.sim import make_excitation

    return make_excitation(
        args.road, args.torque, duration_s=args.duration, speed_mps=args.speed, seed=args.seed, vehicle=vehicle
    )


def print_metrics_table(rows: dict[str, dict[str, float]], title: str) -> None:
    """rows: column name -> metrics dict. Prints a rich table; ratios vs the first column."""
    from rich.console import Console
    from rich.table import Table

    from plant.metrics import METRIC_LABELS

    names = list(rows)
    table = Table(title=title)
    table.add_column("metric")
    table.add_column("unit")
    for n in names:
        table.add_column(n, justify="right")
    if len(names) > 1:
        for n in names[1:]:
            table.add_column(f"{n}/{names[0]}", justify="right")
    keys = [k for k in METRIC_LABELS if k in rows[names[0]]]
    for key in keys:
        label, _, unit = METRIC_LABELS[key]
        vals = [rows[n].get(key, float("nan")) for n in names]
        cells = [f"{v:.4g}" for v in vals]
        if len(names) > 1:
            base = vals[0]
            cells += [f"{v / base:.3f}" if base else "-" for v in vals[1:]]
        table.add_row(label, unit, *cells)
    import shutil

    # Piped output (CI logs, `| tee`) gets a width that fits the table instead of rich's 80.
    width = None if sys.stdout.isatty() else max(140, shutil.get_terminal_size((140, 24)).columns)
    Console(width=width).print(table)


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

    check_scenario(args)
    # Output paths are checked before the run: a bad one costs nothing and writes nothing.
    out = check_npz_path(args.out) if args.out else None
    plot = check_plot_path(args.plot) if args.plot else None
    vehicle = load_vehicle_arg(args.vehicle)
    exc = _excitation(args, vehicle)
    from closedloop.registry import resolve_gains

    gains = resolve_gains(args.controller, args.gains)
    res = run_closed_loop(vehicle, exc, args.controller, gains=gains)
    m = metrics.ride_metrics(res, vehicle)
    if out:
        def write_npz(tmp):
            with open(tmp, "wb") as f:  # a file object: numpy adds no suffix
                np.savez_compressed(f, **res.arrays())

        atomic_write(out, write_npz)
    if plot:
        from plant.plots import plot_run

        atomic_write(plot, lambda tmp: plot_run(res, tmp, title=f"{args.controller} on {args.road} at {args.speed:g} m/s"),
                     "--plot")
    if args.json:
        from afsmc_common.outputs import dumps_strict

        print(dumps_strict({k: float(v) for k, v in m.items()}))
    else:
        print_metrics_table({args.controller: m}, f"{args.controller}, road {args.road}, {args.duration:g} s")
        if out:
            print(f"wrote {out}")
        if plot:
            print(f"wrote {plot}")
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
    p.set_defaults(func=cmd_simulate)

    _register_optional(sub)
    return parser


def _register_optional(sub) -> None:
    """Subcommands whose modules register themselves (`register(subparsers)`)."""
    import importlib

    for module in ("afsmc_cli.experiment_cmd", "afsmc_cli.tune_cmd", "afsmc_cli.accuracy_cmd", "afsmc_cli.gains_cmd", "afsmc_cli.hil_cmds", "afsmc_cli.hdl_cmd"):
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


def _sigterm(signum, frame):
    # SIGTERM ends a command through the same path as Ctrl-C: logs closed, folders committed or
    # marked interrupted (the handlers' finally blocks), exit 130.
    raise KeyboardInterrupt()


def main(argv: list[str] | None = None) -> int:
    """The CLI's one boundary for user errors: any of them prints `afsmc <cmd>: error: ...` on one
    line and exits 2 (EXIT_USAGE); an interrupt exits 130."""
    import signal
    import threading

    parser = build_parser()
    args = parser.parse_args(argv)
    if threading.current_thread() is threading.main_thread():
        old = signal.signal(signal.SIGTERM, _sigterm)
    else:
        old = None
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
        if old is not None:
            signal.signal(signal.SIGTERM, old)


if __name__ == "__main__":
    sys.exit(main())
