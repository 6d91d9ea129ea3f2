"""The `afsmc` command line. Each subcommand is a thin layer over a package function.

User mistakes (a ConfigError / ValueError from validation) print one line and exit 2; no traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

EXIT_USAGE = 2

METRIC_LABELS = {
    "cost1": ("paper cost1  sum(Z^2 + Z''^2)", ""),
    "cost2": ("paper cost2  sum((Z - W)^2)", "m^2"),
    "cost_tableV": ("Table V cost  sum(Z^2)", "m^2"),
    "heave_acc_rms": ("heave acceleration RMS", "m/s^2"),
    "heave_acc_wk_rms": ("heave acceleration Wk RMS (ISO 2631)", "m/s^2"),
    "pitch_acc_rms": ("pitch acceleration RMS", "rad/s^2"),
    "roll_acc_rms": ("roll acceleration RMS", "rad/s^2"),
    "susp_travel_max": ("suspension travel peak", "m"),
    "susp_travel_rms": ("suspension travel RMS", "m"),
    "tyre_load_rms_ratio": ("dynamic tyre load RMS / static", ""),
    "actuator_energy_j": ("actuator energy", "J"),
}


class UsageError(ValueError):
    pass


def _add_scenario_args(p: argparse.ArgumentParser, *, duration: float = 10.0) -> None:
    p.add_argument("--road", default="iso8608:C", help="road spec: iso8608:A..H, bump:H[:L], pothole:D, step:H, sine:A:F, random:A, zero")
    p.add_argument("--speed", type=float, default=20.0, help="vehicle speed, m/s (default 20)")
    p.add_argument("--duration", type=float, default=duration, help=f"simulated time, s (default {duration:g})")
    p.add_argument("--seed", type=int, default=0, help="road seed (default 0)")
    p.add_argument("--torque", default=None, help="body torque: none, braking, cornering (or a parameterised spec)")
    p.add_argument("--vehicle", default=None, help="TOML file overriding vehicle parameters")


def _add_controller_args(p: argparse.ArgumentParser, default: str = "afsmc") -> None:
    from hil.loop import CONTROLLERS

    p.add_argument("--controller", default=default, choices=CONTROLLERS, help=f"default {default}")
    p.add_argument("--gains", default=None, help="gain file (JSON); default: the project's default gains for the controller")


def _load_vehicle(path):
    from plant.params import VehicleParams, load_vehicle

    return load_vehicle(path) if path else VehicleParams()


def _check_scenario(args) -> None:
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
        label, unit = METRIC_LABELS[key]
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


def cmd_simulate(args) -> int:
    import numpy as np

    from hil.loop import run_closed_loop
    from plant import metrics

    _check_scenario(args)
    vehicle = _load_vehicle(args.vehicle)
    exc = _excitation(args, vehicle)
    gains = _load_gains(args.gains, args.controller)
    res = run_closed_loop(vehicle, exc, args.controller, gains=gains)
    m = metrics.ride_metrics(res, vehicle)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(args.out, **res.arrays())
    if args.plot:
        from plant.plots import plot_run

        Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
        plot_run(res, args.plot, title=f"{args.controller} on {args.road} at {args.speed:g} m/s")
    if args.json:
        print(json.dumps({k: float(v) for k, v in m.items()}))
    else:
        print_metrics_table({args.controller: m}, f"{args.controller}, road {args.road}, {args.duration:g} s")
        if args.out:
            print(f"wrote {args.out}")
        if args.plot:
            print(f"wrote {args.plot}")
    return 0


def _load_gains(path, controller):
    if controller == "passive":
        return None
    from firmware_model import gains as g

    if path:
        return g.load_gains(path)
    return g.default_gains("smc" if controller == "smc" else "afsmc")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="afsmc", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("simulate", help="simulate one run offline and print its ride metrics")
    _add_controller_args(p, default="passive")
    _add_scenario_args(p)
    p.add_argument("--out", default=None, help="write the run as NPZ")
    p.add_argument("--plot", default=None, help="write a PNG of the run")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.set_defaults(func=cmd_simulate)

    _register_optional(sub)
    return parser


def _register_optional(sub) -> None:
    """Subcommands whose modules register themselves (`register(subparsers)`)."""
    import importlib

    for module in ("hil.experiments.cli", "hil.tuning.cli", "hil.accuracy_cli", "hil.gains_cli", "hil.session_cli", "hdl_ref.cli", "studies.campaign.cli"):
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name and module.startswith(exc.name):
                continue
            raise
        mod.register(sub)


def main(argv: list[str] | None = None) -> int:
    from plant.params import ConfigError

    user_errors: tuple[type[BaseException], ...] = (ConfigError, UsageError, FileNotFoundError)
    try:
        from firmware_model.errors import ConfigError as FirmwareConfigError

        user_errors += (FirmwareConfigError,)
    except ModuleNotFoundError:
        pass
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except user_errors as exc:
        print(f"afsmc {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
