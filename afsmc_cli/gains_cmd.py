"""`afsmc gains export|check`: the integer gain tables the firmware loads (docs/firmware_tables.md).

`afsmc_cli.main` calls `register(subparsers)`. Handlers take the argparse namespace and return an exit
code: 0 ok, 1 `check` found the file invalid (one line on stderr). User mistakes (a missing or
invalid gain file, an unknown --set) raise ConfigError, which `afsmc_cli.main` prints as one line, exit 2.
"""

from __future__ import annotations

import sys

DEFAULT_OUT = "build/firmware"
EXIT_INVALID = 1


def register(subparsers) -> None:
    p = subparsers.add_parser("gains", help="firmware gain tables: export from a gain file, check an export")
    sub = p.add_subparsers(dest="gains_command", required=True, metavar="{export,check}")

    e = sub.add_parser("export", help="write the JSON, C header and $readmemh tables of a gain file",
                       description="Quantise a float AFSMC gain file into the integer tables the firmware "
                                   "loads: afsmc_tables.json (CRC-32), afsmc_tables.h, afsmc_tables.vh, "
                                   "afsmc_<table>.memh.")
    e.add_argument("--gains", required=True, metavar="FILE", help="AFSMC gain file (gains/*.json)")
    e.add_argument("--out", default=DEFAULT_OUT, metavar="DIR", help=f"output folder (default {DEFAULT_OUT})")
    e.add_argument("--formats", default=None, metavar="TOML",
                   help="format table (default firmware_model/fixed/formats.toml)")
    e.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="controller setting (ControllerConfig field, e.g. memory_len=128); repeatable")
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
    c.set_defaults(func=cmd_check)


def parse_settings(items) -> dict:
    """['memory_len=128', 'h_s=0.002'] -> ControllerConfig keyword arguments (validated later)."""
    from dataclasses import fields

    from firmware_model.config import ControllerConfig
    from afsmc_common import ConfigError

    names = [f.name for f in fields(ControllerConfig)]
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep:
            raise ConfigError(f"--set {item!r} must be NAME=VALUE")
        if name not in names:
            raise ConfigError(f"--set: unknown controller setting '{name}' (allowed: {', '.join(names)})")
        try:
            v = int(value) if name == "memory_len" else float(value)
        except ValueError:
            raise ConfigError(f"--set {name}: {value!r} is not a number") from None
        out[name] = v
    return out


def cmd_export(args) -> int:
    from firmware_model.config import ControllerConfig
    from firmware_model.export import export_gain_file

    config = ControllerConfig(**parse_settings(args.set))
    res = export_gain_file(args.gains, args.out, config, args.formats, force=args.force)
    p = res.document["payload"]
    print(f"exported {len(p['table_order'])} tables from {args.gains} (crc32 {res.crc32}, "
          f"memory_len {p['config']['memory_len']})")
    for path in (res.json_path, res.header_path, res.verilog_include_path):
        print(f"wrote {path}")
    print(f"wrote {len(res.memh_paths)} $readmemh files {res.json_path.parent}/afsmc_*.memh")
    return 0


def cmd_check(args) -> int:
    from firmware_model.export import TableCheckError, load_firmware_tables
    from firmware_model.fixed.formats import load_table

    table = load_table(args.formats) if args.formats else load_table()
    try:
        loaded = load_firmware_tables(args.file, table, rebuild=args.rebuild)
    except TableCheckError as exc:
        print(f"afsmc gains check: FAIL: {exc}", file=sys.stderr)
        return EXIT_INVALID
    doc = loaded.document
    n = sum(a.size for a in loaded.arrays.values())
    print(f"{args.file}: OK ({doc['schema']}/{doc['schema_version']}, crc32 {doc['crc32']}, "
          f"{len(loaded.arrays)} tables, {n} integers)")
    return 0
