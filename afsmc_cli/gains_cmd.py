"""`afsmc gains export|check`: the integer gain tables the firmware loads (docs/firmware_tables.md).

`afsmc_cli.main` calls `register(subparsers)`. Handlers take the argparse namespace and return an exit
code: 0 ok, 1 `check` found the file invalid (one line on stderr). User mistakes (a missing or
invalid gain file, an unknown --set) raise ConfigError, which `afsmc_cli.main` prints as one line, exit 2.
"""

from __future__ import annotations

import sys

DEFAULT_OUT = "build/firmware"
EXIT_INVALID = 1
#: firmware_model.export.CONTROLLER_SCHEMA's keys, written out so the parser imports no firmware code
#: (tests/test_export_eq.py checks they agree)
EXPORT_CONTROLLERS = ("afsmc-fixed", "afsmc-force-fixed", "afsmc-eq-fixed")
INNER_LOOP_EXPORTS = ("afsmc-force-fixed", "afsmc-eq-fixed")


def register(subparsers) -> None:
    p = subparsers.add_parser("gains", help="firmware gain tables: export from a gain file, check an export")
    sub = p.add_subparsers(dest="gains_command", required=True, metavar="{export,check}")

    e = sub.add_parser("export", help="write the JSON, C header and $readmemh tables of a gain file",
                       description="Quantise a float AFSMC gain file into the integer tables the firmware "
                                   "loads: afsmc_tables.json (CRC-32), afsmc_tables.h, afsmc_tables.vh, "
                                   "afsmc_<table>.memh.")
    e.add_argument("--gains", default=None, metavar="FILE",
                   help="AFSMC gain file (gains/*.json; default: the controller's registry default, e.g. "
                        "gains/afsmc_eq.json for afsmc-eq-fixed)")
    e.add_argument("--controller", default="afsmc-fixed", choices=EXPORT_CONTROLLERS,
                   help="firmware the tables are for: afsmc-fixed (legacy FOPID loop, schema version 1, the "
                        "default), afsmc-force-fixed (the inner force loop, version 2; its inner gains from "
                        "the gain file's inner block, else the defaults) or afsmc-eq-fixed (the inner force "
                        "loop with the equivalent control, version 3; the gain file needs an equivalent block)")
    e.add_argument("--out", default=DEFAULT_OUT, metavar="DIR", help=f"output folder (default {DEFAULT_OUT})")
    e.add_argument("--formats", default=None, metavar="TOML",
                   help="format table (default firmware_model/fixed/formats.toml)")
    e.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="controller setting (ControllerConfig field, e.g. memory_len=128; for afsmc-force-fixed "
                        "and afsmc-eq-fixed also inner.FIELD=VALUE, an InnerLoopConfig field, and trim_memory_len=N); repeatable")
    e.add_argument("--force", action="store_true", help="replace an existing non-empty --out folder")
    e.set_defaults(func=cmd_export)

    c = sub.add_parser("check", help="verify an exported afsmc_tables.json",
                       description="Check schema version, CRC, formats against the format table, value "
                                   "ranges and array lengths; exit 1 with one line if anything is wrong.")
    c.add_argument("file", metavar="FILE", help="an exported afsmc_tables.json")
    c.add_argument("--formats", default=None, metavar="TOML",
                   help="format table to check against (default firmware_model/fixed/formats.toml)")
    c.add_argument("--rebuild", action="store_true",
                   help="also require every integer to equal what this code builds from the recorded gains")
    c.add_argument("--files", action="store_true",
                   help="also require the header, the Verilog include and every memh file next to FILE (those "
                        "present are always compared with the JSON)")
    c.set_defaults(func=cmd_check)


def parse_settings(items, controller: str = "afsmc-fixed") -> tuple[dict, dict, dict]:
    """['memory_len=128', 'inner.kff_max=1.4', 'trim_memory_len=32'] -> (ControllerConfig keyword
    arguments, InnerLoopConfig keyword arguments, {'trim_memory_len': N}) (values validated later)."""
    from dataclasses import fields

    from afsmc_common import ConfigError
    from firmware_model.config import ControllerConfig
    from firmware_model.force_loop import InnerLoopConfig

    force = controller in INNER_LOOP_EXPORTS
    names = [f.name for f in fields(ControllerConfig)]
    inner_names = [f.name for f in fields(InnerLoopConfig) if f.name != "h_s"]  # h_s is the controller's
    config, inner, extra = {}, {}, {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep:
            raise ConfigError(f"--set {item!r} must be NAME=VALUE")
        if force and name == "memory_len":
            raise ConfigError(f"--set memory_len: the {controller} tables hold no legacy GL weights; "
                              "the inner loop's trim memory is trim_memory_len")
        if name.startswith("inner.") or name == "trim_memory_len":
            if not force:
                raise ConfigError(f"--set {name}: only the afsmc-force-fixed and afsmc-eq-fixed exports have "
                                  f"inner-loop settings (--controller afsmc-force-fixed)")
            if name != "trim_memory_len" and name[6:] not in inner_names:
                raise ConfigError(f"--set: unknown inner-loop setting '{name}' (allowed: "
                                  f"{', '.join('inner.' + n for n in inner_names)})")
        elif name not in names:
            allowed = names + (["inner.FIELD", "trim_memory_len"] if force else [])
            raise ConfigError(f"--set: unknown controller setting '{name}' (allowed: {', '.join(allowed)})")
        try:
            v = int(value) if name in ("memory_len", "trim_memory_len") else float(value)
        except ValueError:
            raise ConfigError(f"--set {name}: {value!r} is not a number") from None
        if name == "trim_memory_len":
            extra[name] = v
        elif name.startswith("inner."):
            inner[name[6:]] = v
        else:
            config[name] = v
    return config, inner, extra


def cmd_export(args) -> int:
    from firmware_model.config import ControllerConfig
    from firmware_model.export import export_gain_file
    from firmware_model.force_loop import InnerLoopConfig

    from closedloop.registry import default_gain_file

    settings, inner, extra = parse_settings(args.set, args.controller)
    config = ControllerConfig(**settings)
    kw = {}
    if args.controller in INNER_LOOP_EXPORTS:
        kw = dict(inner_config=InnerLoopConfig(h_s=config.h_s, **inner), **extra)
    if args.gains is None:  # the file the registry runs this controller with
        args.gains = str(default_gain_file(args.controller))
    res = export_gain_file(args.gains, args.out, config, args.formats, force=args.force, controller=args.controller,
                           **kw)
    p = res.document["payload"]
    memory = (f"trim_memory_len {p['build']['trim_memory_len']}" if "controller" in p
              else f"memory_len {p['config']['memory_len']}")
    print(f"exported {len(p['table_order'])} {args.controller} tables from {args.gains} (schema version "
          f"{res.document['schema_version']}, crc32 {res.crc32}, {memory})")
    if p["source"].get("inner_from", "").startswith("defaults"):
        print("note: the gain file has no inner block: the inner loop's tables use the default inner gains")
    elif p["source"].get("inner_loop_in_tables") is False:
        print("note: the gain file's inner block is recorded, not in the tables: afsmc-fixed runs the legacy "
              "FOPID loop (--controller afsmc-force-fixed exports the inner force loop)")
    if "equivalent" in p["source"]:
        print("note: stage E (the equivalent control) is on: its constants are the il_eq_* tables")
    for path in (res.json_path, res.header_path, res.verilog_include_path):
        print(f"wrote {path}")
    print(f"wrote {len(res.memh_paths)} $readmemh files {res.json_path.parent}/afsmc_*.memh")
    return 0


def cmd_check(args) -> int:
    from pathlib import Path

    from firmware_model.export import TableCheckError, check_files, load_firmware_tables
    from firmware_model.fixed.formats import load_table

    table = load_table(args.formats) if args.formats else load_table()
    try:
        loaded = load_firmware_tables(args.file, table, rebuild=args.rebuild)
    except TableCheckError as exc:
        print(f"afsmc gains check: FAIL: {exc}", file=sys.stderr)
        return EXIT_INVALID
    doc = loaded.document
    problems, n_files = check_files(doc, Path(args.file).parent, require=args.files)
    if problems:
        more = f" (+{len(problems) - 1} more)" if len(problems) > 1 else ""
        print(f"afsmc gains check: FAIL: {problems[0]}{more}", file=sys.stderr)
        return EXIT_INVALID
    n = sum(a.size for a in loaded.arrays.values())
    print(f"{args.file}: OK ({doc['schema']}/{doc['schema_version']} {loaded.controller}, crc32 {doc['crc32']}, "
          f"{len(loaded.arrays)} tables, {n} integers; {n_files} header/memh files next to it match)")
    return 0
