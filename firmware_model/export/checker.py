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
from .document import config_from_json, format_fields
from .schema import PAYLOAD_KEYS, SCHEMA_NAME, SCHEMA_VERSION, TABLE_KEYS, TOP_KEYS, TableCheckError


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
    float view equal to raw * 2^-frac; the data CRC. `rebuild`: also require every integer to equal
    build_tables' (catches a stale file after a code change)."""
    if not isinstance(doc, dict):
        return ["the table file must hold a JSON object"]
    if doc.get("schema") != SCHEMA_NAME:
        return [f"schema is {doc.get('schema')!r}, expected {SCHEMA_NAME!r}"]
    if not _is_int(doc.get("schema_version")) or doc.get("schema_version") != SCHEMA_VERSION:  # not True, not 1.0
        return [f"schema_version is {doc.get('schema_version')!r}, this code reads version {SCHEMA_VERSION}"]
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
    missing = [k for k in PAYLOAD_KEYS if k not in p]
    if missing:
        return [f"payload: missing {missing}"]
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
        gains = GainSet.from_dict({"schema": "afsmc-gains/1", "controller": src.get("controller"),
                                   "corners": src.get("corners")})
        from firmware_model.fixed.tables import build_tables
        ref = [(n, f, np.asarray(a, dtype=np.int64)) for n, f, a in build_tables(gains, config, table).items()]
    except (ConfigError, AttributeError, TypeError) as exc:
        problems.append(f"recorded gains/config cannot be rebuilt: {exc}")
        return problems
    ref_names = [n for n, _, _ in ref]
    if ref_names != order:
        extra = sorted(set(order) - set(ref_names))
        lack = sorted(set(ref_names) - set(order))
        problems.append(f"tables differ from what the firmware loads: missing {lack}, unexpected {extra}"
                        if extra or lack else "tables are not in the firmware's load order")
        return problems
    for n, f, a in ref:
        if tables[n]["format"] != f.name:
            problems.append(f"table {n!r}: format {tables[n]['format']!r}, the firmware loads it as {f.name!r}")
        elif arrays[n].shape != a.shape:
            problems.append(f"table {n!r}: length {list(arrays[n].shape)}, expected {list(a.shape)} "
                            f"(memory_len {config.memory_len})")
        elif rebuild and not np.array_equal(arrays[n], a):
            i = int(np.flatnonzero(arrays[n].ravel() != a.ravel())[0])
            problems.append(f"table {n!r}: raw[{i}] = {int(arrays[n].ravel()[i])}, this code builds "
                            f"{int(a.ravel()[i])} (exported by {p['code_version']}, this is {code_version()['firmware']})")
    return problems


@dataclass
class LoadedTables:
    document: dict
    arrays: dict     # name -> int64 array (shape as exported)
    formats: dict    # name -> Fmt (from the format table)

    @property
    def config(self) -> ControllerConfig:
        return config_from_json(self.document["payload"]["config"])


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
    return LoadedTables(doc, arrays, formats)
