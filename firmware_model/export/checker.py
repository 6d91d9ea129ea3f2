"""Reading a table file back and checking it: schema, CRCs, formats, ranges, lengths, and optionally a rebuild."""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from afsmc_common import ConfigError, check_sample_period, code_version
from firmware_model.config import ControllerConfig
from firmware_model.fixed.formats import FormatTable, load_table
from firmware_model.gains import GainSet

from .crc import crc_hex, data_crc, document_crc
from .document import config_from_json, format_fields, inner_config_from_json
from .emitters import memh_text, to_c_header, to_verilog_include
from .layout import (CONTROLLER_EQ, CONTROLLER_SCHEMA, INNER_LOOP_CONTROLLERS, SCHEMA_CONTROLLER, build_for,
                     build_params, items_for, kernel_arrays)
from .schema import (C_HEADER_NAME, MEMH_PATTERN, PAYLOAD_KEYS, PAYLOAD_KEYS_V2, SCHEMA_NAME, SCHEMA_VERSIONS,
                     TABLE_KEYS, TOP_KEYS, VERILOG_INCLUDE_NAME, TableCheckError)


# ---------------------------------------------------------------------------------------------
# load and check
# ---------------------------------------------------------------------------------------------

def read_document(path) -> dict:
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"table file '{path}' does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"table file '{path}' cannot be read: {exc}") from None
    # Not JSON at all (empty, truncated, binary) is not a table file: a usage error (exit 2) like a
    # missing file; TableCheckError (exit 1) is for a JSON document that fails the checks.
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"table file '{path}' is not valid JSON: {exc.msg} at line {exc.lineno}") from None
    except RecursionError:
        raise ConfigError(f"table file '{path}' is nested too deeply to be a table file") from None
    return doc


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _as_int_array(name, raw, problems):
    """raw (nested lists of ints) -> int64 array, or None with a problem."""
    def flat(x, depth):
        if isinstance(x, list):
            if depth > 2:
                raise ValueError("more than 2 dimensions")
            out = []
            for y in x:
                out.extend(flat(y, depth + 1))
            return out
        if not _is_int(x):
            raise ValueError(f"element {x!r} is not an integer")
        return [x]
    try:
        values = flat(raw, 1)
        if any(not -(1 << 63) <= v < (1 << 63) for v in values):
            raise ValueError("element beyond int64")
        a = np.asarray(raw, dtype=np.int64) if values else np.zeros(0, dtype=np.int64)
    except (ValueError, TypeError) as exc:
        problems.append(f"table {name!r}: raw: {exc}")
        return None
    if a.dtype == object or a.size != len(values):
        problems.append(f"table {name!r}: raw is a ragged array")
        return None
    return a


def check_document(doc, table: FormatTable | None = None, rebuild: bool = False) -> list[str]:
    """Every problem with an exported document, one line each ([] = it checks).

    Schema name and version; CRC; for every table the format fields against the format table
    (`table`, default formats.toml) and against themselves (total = signed + int + frac); the
    shape against the raw array and against what build_tables gives for the recorded gains and
    config (names and lengths: per-corner 4, LUT sizes, L); every raw inside its format; the
    float view equal to raw * 2^-frac; the data CRC; payload.build equal to the code's. Version 1
    is the afsmc-fixed export (build_tables), version 2 names its controller (afsmc-force-fixed:
    layout.items_for, rebuilt with the recorded inner gains, inner_config and trim_memory_len),
    version 3 too (afsmc-eq-fixed: also rebuilt with the recorded equivalent gains).
    `rebuild`: also require every integer to equal the builder's (catches a stale file after a
    code change)."""
    if not isinstance(doc, dict):
        return ["the table file must hold a JSON object"]
    if doc.get("schema") != SCHEMA_NAME:
        return [f"schema is {doc.get('schema')!r}, expected {SCHEMA_NAME!r}"]
    version = doc.get("schema_version")
    if not _is_int(version) or version not in SCHEMA_VERSIONS:  # not True, not 1.0
        known = ", ".join(f"{v} ({SCHEMA_CONTROLLER[v]})" for v in SCHEMA_VERSIONS)
        return [f"schema_version is {version!r}, this code reads versions {known}"]
    unknown = sorted(set(doc) - set(TOP_KEYS))
    missing = [k for k in TOP_KEYS if k not in doc]
    if unknown or missing:
        return [f"top-level keys: missing {missing}, unknown {unknown}"]
    crc = doc["crc32"]
    if not (isinstance(crc, str) and re.fullmatch(r"0x[0-9a-f]{8}", crc)):
        return [f"crc32 {crc!r} must be a string like '0x1234abcd'"]
    try:
        actual = crc_hex(document_crc(doc))
    except (TypeError, ValueError) as exc:
        return [f"content cannot be serialised canonically: {exc}"]
    if actual != crc:
        return [f"CRC mismatch: file says crc32 {crc}, content gives {actual} (modified after export)"]

    # From here the content is what the exporter wrote (or was re-signed): check it for consistency.
    p = doc["payload"]
    if not isinstance(p, dict):
        return ["payload must be an object"]
    keys = PAYLOAD_KEYS + (PAYLOAD_KEYS_V2 if version >= 2 else ())
    missing = [k for k in keys if k not in p]
    if missing:
        return [f"payload: missing {missing} (schema version {version})"]
    if version < 2 and any(k in p for k in PAYLOAD_KEYS_V2):
        return [f"payload has {[k for k in PAYLOAD_KEYS_V2 if k in p]}, which schema version {version} does not know"]
    if not isinstance(p["build"], dict):
        return ["payload.build must be an object"]
    controller = p["controller"] if version >= 2 else SCHEMA_CONTROLLER[1]
    if CONTROLLER_SCHEMA.get(controller) != version:
        return [f"payload.controller is {controller!r}; schema version {version} is the export of "
                f"{SCHEMA_CONTROLLER[version]!r}"]
    problems: list[str] = []
    table = load_table() if table is None else table
    order, tables = p["table_order"], p["tables"]
    if not (isinstance(order, list) and isinstance(tables, dict) and sorted(order) == sorted(tables)
            and len(set(order)) == len(order)):
        return ["payload.table_order must list each key of payload.tables once"]
    arrays = {}
    for name in order:
        t = tables[name]
        if not isinstance(t, dict) or sorted(t) != sorted(TABLE_KEYS):
            problems.append(f"table {name!r}: keys must be {list(TABLE_KEYS)}")
            continue
        fname = t["format"]
        if fname not in table:
            problems.append(f"table {name!r}: format {fname!r} is not in the format table")
            continue
        fmt = table[fname]
        declared = {k: t[k] for k in ("signed", "int_bits", "frac_bits", "total_bits", "short")}
        expected = {k: v for k, v in format_fields(fmt).items() if k != "format"}
        bad = [k for k in expected if declared[k] != expected[k] or isinstance(declared[k], bool)]
        if bad:
            k = bad[0]
            problems.append(f"table {name!r}: format {fname!r} {k} is {declared[k]!r}, the format table says "
                            f"{expected[k]!r} ({fmt.short})")
            continue
        a = _as_int_array(name, t["raw"], problems)
        if a is None:
            continue
        if not (isinstance(t["shape"], list) and all(_is_int(s) for s in t["shape"])) or list(a.shape) != t["shape"]:
            problems.append(f"table {name!r}: shape {t['shape']!r} but raw has shape {list(a.shape)}")
            continue
        out = np.flatnonzero((a.ravel() < fmt.min_raw) | (a.ravel() > fmt.max_raw))
        if out.size:
            i = int(out[0])
            problems.append(f"table {name!r}: raw[{i}] = {int(a.ravel()[i])} is outside {fmt.short} "
                            f"[{fmt.min_raw}, {fmt.max_raw}]")
            continue
        try:
            vals = np.asarray(t["value"], dtype=np.float64)
        except (ValueError, TypeError):
            vals = None
        want = np.ldexp(a.astype(np.float64), -fmt.frac_bits)
        if vals is None or vals.shape != a.shape or not np.array_equal(vals, want):
            problems.append(f"table {name!r}: value (the float view) is not raw * 2^-{fmt.frac_bits}")
            continue
        arrays[name] = a
    if problems:
        return problems
    if data_crc(arrays[n] for n in order) != p["data_crc32"]:
        problems.append(f"data_crc32 {p['data_crc32']!r} does not match the integers "
                        f"({crc_hex(data_crc(arrays[n] for n in order))})")

    # names and lengths against what the current code builds for the recorded gains and config
    try:
        config = config_from_json(p["config"])
        check_sample_period(config.h_s, "payload.config.h_s")
        src = p["source"]
        gd = {"schema": "afsmc-gains/1", "controller": src.get("controller"), "corners": src.get("corners")}
        inner_config, trim_len = None, None
        if controller in INNER_LOOP_CONTROLLERS:
            if not isinstance(src.get("inner"), dict):
                raise ConfigError("payload.source.inner (the inner gains the tables are built from) is missing")
            gd.update(schema="afsmc-gains/2", inner=src.get("inner"))
            if controller == CONTROLLER_EQ:
                if not isinstance(src.get("equivalent"), dict):
                    raise ConfigError("payload.source.equivalent (the equivalent-control gains stage E's tables "
                                      "are built from) is missing")
                gd["equivalent"] = src["equivalent"]
            elif "equivalent" in src:
                raise ConfigError(f"payload.source has an 'equivalent' block, which the {controller} tables do "
                                  f"not carry (schema version {CONTROLLER_SCHEMA[CONTROLLER_EQ]} is {CONTROLLER_EQ})")
            inner_config = inner_config_from_json(p["inner_config"])
            trim_len = p["build"].get("trim_memory_len")
            if not _is_int(trim_len):
                raise ConfigError(f"payload.build.trim_memory_len {trim_len!r} must be an integer")
        gains = GainSet.from_dict(gd)
        built = build_for(controller, gains, config, table, inner_config, trim_len)
        ref = items_for(controller, built)
        ref_build = build_params(controller, built)
    except (ConfigError, AttributeError, TypeError) as exc:
        problems.append(f"recorded gains/config cannot be rebuilt: {exc}")
        return problems
    ref_names = [n for n, _, _ in ref]
    if ref_names != order:
        extra = sorted(set(order) - set(ref_names))
        lack = sorted(set(ref_names) - set(order))
        problems.append(f"tables differ from what the {controller} firmware loads: missing {lack}, unexpected {extra}"
                        if extra or lack else "tables are not in the firmware's load order")
        return problems
    if p["build"] != ref_build:  # the kernel's parameters besides the tables (LUT shift, Newton steps, L)
        bad = sorted(k for k in set(ref_build) | set(p["build"]) if p["build"].get(k) != ref_build.get(k))
        problems.append(f"payload.build {bad[0]!r} is {p['build'].get(bad[0])!r}, the firmware is built with "
                        f"{ref_build.get(bad[0])!r}")
        return problems
    memory = (f"trim_memory_len {trim_len}" if controller in INNER_LOOP_CONTROLLERS
              else f"memory_len {config.memory_len}")
    for n, f, a in ref:
        if tables[n]["format"] != f.name:
            problems.append(f"table {n!r}: format {tables[n]['format']!r}, the firmware loads it as {f.name!r}")
        elif arrays[n].shape != a.shape:
            problems.append(f"table {n!r}: length {list(arrays[n].shape)}, expected {list(a.shape)} ({memory})")
        elif rebuild and not np.array_equal(arrays[n], a):
            i = int(np.flatnonzero(arrays[n].ravel() != a.ravel())[0])
            problems.append(f"table {n!r}: raw[{i}] = {int(arrays[n].ravel()[i])}, this code builds "
                            f"{int(a.ravel()[i])} (exported by {p['code_version']}, this is {code_version()['firmware']})")
    return problems


def check_files(doc: dict, folder, require: bool = False) -> tuple[list[str], int]:
    """(problems, files compared): the C header, the Verilog include and every $readmemh file next to
    a checked document must be byte for byte what the document gives (the RTL loads the memh files,
    a C build the header: neither reads the JSON). A file that is absent is a problem only if
    `require`."""
    folder = Path(folder)
    p = doc["payload"]
    want = {C_HEADER_NAME: lambda: to_c_header(doc), VERILOG_INCLUDE_NAME: lambda: to_verilog_include(doc)}
    for name in p["table_order"]:
        want[MEMH_PATTERN.format(name=name)] = lambda name=name: memh_text(doc, name)
    problems, seen = [], 0
    for fname, text in want.items():
        path = folder / fname
        if not path.exists():
            if require:
                problems.append(f"file '{path}' is missing")
            continue
        seen += 1
        try:
            got = path.read_bytes()
        except OSError as exc:
            problems.append(f"file '{path}' cannot be read: {exc.strerror}")
            continue
        exp = text().encode("ascii")
        if got != exp:
            lines_got, lines_exp = got.split(b"\n"), exp.split(b"\n")
            k = next((i for i, (a, b) in enumerate(zip(lines_got, lines_exp)) if a != b),
                     min(len(lines_got), len(lines_exp)))
            problems.append(f"file '{path}' differs from the JSON at line {k + 1} (edited, corrupted or from "
                            f"another export)")
    return problems, seen


@dataclass
class LoadedTables:
    document: dict
    arrays: dict     # name -> int64 array (shape as exported)
    formats: dict    # name -> Fmt (from the format table)
    table: FormatTable | None = None  # the format table the file was checked against

    @property
    def config(self) -> ControllerConfig:
        return config_from_json(self.document["payload"]["config"])

    @property
    def controller(self) -> str:
        return self.document["payload"].get("controller", SCHEMA_CONTROLLER[1])

    @property
    def inner_config(self):
        """The InnerLoopConfig an afsmc-force-fixed or afsmc-eq-fixed export was built with (None for afsmc-fixed)."""
        ic = self.document["payload"].get("inner_config")
        return None if ic is None else inner_config_from_json(ic)

    def kernel_arrays(self) -> dict:
        """The integer kernel's constant arrays assembled from the file's integers alone
        (layout.kernel_arrays: fixed_step's or fixed_force_step's, stage E's constants for afsmc-eq-fixed)."""
        table = load_table() if self.table is None else self.table
        return kernel_arrays(self.controller, self.arrays, self.document["payload"]["build"], table)


def load_firmware_tables(path, table: FormatTable | None = None, rebuild: bool = False) -> LoadedTables:
    """Read an exported JSON; raise TableCheckError (one line, naming the file) unless it checks."""
    doc = read_document(path)
    table = load_table() if table is None else table
    problems = check_document(doc, table, rebuild)
    if problems:
        more = f" (+{len(problems) - 1} more)" if len(problems) > 1 else ""
        raise TableCheckError(f"table file '{path}': {problems[0]}{more}")
    p = doc["payload"]
    arrays = {n: np.asarray(p["tables"][n]["raw"], dtype=np.int64) for n in p["table_order"]}
    formats = {n: table[p["tables"][n]["format"]] for n in p["table_order"]}
    return LoadedTables(doc, arrays, formats, table)
