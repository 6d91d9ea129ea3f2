"""Gain tables for the firmware: the integer constants the fixed-point controller loads, exported
from a float gain file as a versioned, CRC-protected JSON, a C header and Verilog $readmemh files.

File formats, the CRC definition (byte for byte) and the check: docs/firmware_tables.md.

- `export_gain_file(gains_path, out_dir, config=None, table=None) -> ExportResult` writes
  `afsmc_tables.json`, `afsmc_tables.h`, `afsmc_tables.vh` and one `afsmc_<name>.memh` per table.
- `load_firmware_tables(path, table=None) -> LoadedTables` reads the JSON back, refusing it (one-line
  ConfigError) unless schema, CRC, formats, ranges and lengths all check; `.arrays[name]` are int64.
- `check_document(doc, table=None, rebuild=False) -> list[str]`: every problem, one line each.

The integers are exactly `build_tables(gains, config, table).items()`; nothing here rounds.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import zlib
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from firmware_model.config import ControllerConfig
from firmware_model.errors import ConfigError
from firmware_model.fixed.formats import DEFAULT_TABLE, FormatTable, Fmt, load_table
from firmware_model.gains import CORNER_NAMES, GainSet, load_gains

SCHEMA_NAME = "afsmc-firmware-tables"
SCHEMA_VERSION = 1
JSON_NAME = "afsmc_tables.json"
C_HEADER_NAME = "afsmc_tables.h"
VERILOG_INCLUDE_NAME = "afsmc_tables.vh"
MEMH_PATTERN = "afsmc_{name}.memh"
C_PREFIX = "AFSMC_"
TOP_KEYS = ("schema", "schema_version", "payload", "crc32")
PAYLOAD_KEYS = ("code_version", "source", "format_table", "config", "build", "table_order", "tables",
                "data_crc32")
TABLE_KEYS = ("format", "signed", "int_bits", "frac_bits", "total_bits", "short", "shape", "raw", "value")

# Which gain a per-corner constant is computed from (tables.build_tables), for error messages.
_CONST_GAIN = {"cz": "c", "kcz": "c", "kmu": "mu", "g2h": "gamma", "m2h": "mu",
               "kp": "Kp", "ki": "Ki", "kd": "Kd"}
_FIRMWARE_ROOT = Path(__file__).resolve().parent


class TableCheckError(ConfigError):
    """An exported table file that fails its check (tampered, mismatched, malformed)."""


# ---------------------------------------------------------------------------------------------
# canonical serialisation and CRC
# ---------------------------------------------------------------------------------------------

def canonical_bytes(obj) -> bytes:
    """The byte string the CRC is computed over: compact JSON, keys sorted, ASCII only
    (docs/firmware_tables.md, "CRC")."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=True,
                      allow_nan=False).encode("ascii")


def document_crc(doc: dict) -> int:
    """CRC-32 (IEEE 802.3, zlib.crc32) of the canonical serialisation of `doc` without "crc32"."""
    return zlib.crc32(canonical_bytes({k: v for k, v in doc.items() if k != "crc32"})) & 0xFFFFFFFF


def data_crc(arrays) -> int:
    """CRC-32 of every element of every table, in table order, each as 8 bytes little-endian two's
    complement (what a firmware computes over its compiled-in arrays at boot)."""
    crc = 0
    for a in arrays:
        crc = zlib.crc32(np.ascontiguousarray(np.asarray(a, dtype="<i8")).tobytes(), crc)
    return crc & 0xFFFFFFFF


def crc_hex(crc: int) -> str:
    return f"0x{crc:08x}"


# ---------------------------------------------------------------------------------------------
# building the document
# ---------------------------------------------------------------------------------------------

def code_version() -> str:
    """Package version + the first 12 hex digits of sha256 over firmware_model's sources."""
    try:
        from importlib.metadata import PackageNotFoundError, version
        try:
            v = version("afsmc")
        except PackageNotFoundError:
            v = "unknown"
    except ImportError:  # pragma: no cover
        v = "unknown"
    h = hashlib.sha256()
    for p in sorted(_FIRMWARE_ROOT.rglob("*")):
        if p.suffix in (".py", ".toml") and "__pycache__" not in p.parts:
            h.update(p.relative_to(_FIRMWARE_ROOT).as_posix().encode())
            h.update(b"\0")
            h.update(p.read_bytes())
    return f"{v}+fm.{h.hexdigest()[:12]}"


def config_to_json(config: ControllerConfig) -> dict:
    out = {}
    for f in fields(config):
        v = getattr(config, f.name)
        out[f.name] = "inf" if isinstance(v, float) and math.isinf(v) else v
    return out


def config_from_json(data) -> ControllerConfig:
    if not isinstance(data, dict):
        raise ConfigError("payload.config must be an object")
    names = {f.name for f in fields(ControllerConfig)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"payload.config: unknown setting {unknown[0]!r}")
    kw = {k: (math.inf if v == "inf" else v) for k, v in data.items()}
    return ControllerConfig(**kw)


def _nested(a: np.ndarray, conv):
    if a.ndim == 1:
        return [conv(v) for v in a]
    return [_nested(row, conv) for row in a]


def _fmt_fields(fmt: Fmt) -> dict:
    return {"format": fmt.name, "signed": int(fmt.signed), "int_bits": fmt.int_bits,
            "frac_bits": fmt.frac_bits, "total_bits": fmt.total_bits, "short": fmt.short}


def _gain_error(gains: GainSet, config, table, exc: ConfigError) -> ConfigError:
    """Name the gain and corner behind a build_tables failure, where one is to blame."""
    from firmware_model.fixed.tables import build_tables

    msg = str(exc)
    m = re.search(r"constant (\w+) \(corner (\w+)\)", msg)
    if m and m.group(1) in _CONST_GAIN:
        return ConfigError(f"corner {m.group(2)}: gain '{_CONST_GAIN[m.group(1)]}' gives a firmware "
                           f"constant that does not fit: {msg}")
    keys = type(gains.corners[0]).keys()
    dicts = [g.to_dict() for g in gains.corners]

    def builds(d) -> bool:
        try:
            build_tables(GainSet.uniform(gains.controller, d), config, table)
            return True
        except ConfigError:
            return False

    ok = [builds(d) for d in dicts]
    if all(ok) or not any(ok):
        return exc  # not one corner's gains: a config or format table problem
    bad = ok.index(False)
    good = dicts[ok.index(True)]
    for k in keys:
        trial = dict(good, **{k: dicts[bad][k]})
        if not builds(trial):
            return ConfigError(f"corner {CORNER_NAMES[bad]}: gain '{k}' = {dicts[bad][k]!r} does not fit the "
                               f"firmware formats: {msg}")
    return ConfigError(f"corner {CORNER_NAMES[bad]}: gains do not fit the firmware formats: {msg}")


def build_document(gains: GainSet, config: ControllerConfig | None = None, table: FormatTable | None = None,
                   *, gain_file: str = "", gain_sha256: str = "", table_file: str = "",
                   table_sha256: str = "") -> tuple[dict, list]:
    """(document, items) for `gains`: the JSON object (CRC filled in) and build_tables' items."""
    from firmware_model.fixed.tables import build_tables

    config = ControllerConfig() if config is None else config
    table = load_table() if table is None else table
    try:
        ft = build_tables(gains, config, table)
    except ConfigError as exc:
        raise _gain_error(gains, config, table, exc) from None
    items = [(n, f, np.asarray(a, dtype=np.int64)) for n, f, a in ft.items()]
    tables = {}
    for name, fmt, a in items:
        if name in tables:
            raise ConfigError(f"build_tables yields table {name!r} twice")
        entry = _fmt_fields(fmt)
        entry["shape"] = list(a.shape)
        entry["raw"] = _nested(a, int)
        entry["value"] = _nested(a, lambda r, fb=fmt.frac_bits: math.ldexp(float(r), -fb))
        tables[name] = entry
    build = {"corners": list(CORNER_NAMES)}
    if getattr(ft, "gauss_lut", None) is not None:
        build.update(gauss_log2_step=int(ft.gauss_lut.log2_step), gauss_d_max=float(ft.gauss_lut.d_max),
                     gauss_shift=int(ft.gauss_lut.shift))
    if getattr(ft, "recip_lut", None) is not None:
        build.update(recip_seed_bits=int(ft.recip_lut.seed_bits), recip_iterations=int(ft.recip_lut.iterations))
    source = {"gain_file": gain_file, "sha256": gain_sha256, "controller": gains.controller,
              "corners": {n: g.to_dict() for n, g in zip(CORNER_NAMES, gains.corners)}}
    if getattr(gains, "inner", None) is not None:
        # carried for the record: the fixed-point tables implement the legacy FOPID loop only
        # until issue 13 ports the inner force loop (docs/controller.md, "Inner force loop")
        source["inner"] = {n: g.to_dict() for n, g in zip(CORNER_NAMES, gains.inner)}
        source["inner_loop_in_tables"] = False
    payload = {
        "code_version": code_version(),
        "source": source,
        "format_table": {"file": table_file, "sha256": table_sha256},
        "config": config_to_json(config),
        "build": build,
        "table_order": [n for n, _, _ in items],
        "tables": tables,
        "data_crc32": data_crc(a for _, _, a in items),
    }
    doc = {"schema": SCHEMA_NAME, "schema_version": SCHEMA_VERSION, "payload": payload}
    doc["crc32"] = crc_hex(document_crc(doc))
    return doc, items


# ---------------------------------------------------------------------------------------------
# C header, Verilog include, memh
# ---------------------------------------------------------------------------------------------

def c_ident(name: str) -> str:
    return C_PREFIX + re.sub(r"\W", "_", name).upper()


def c_type(signed: bool, total_bits: int) -> str:
    """Narrowest of int16_t / int32_t / int64_t holding every raw of the format."""
    need = total_bits if signed else total_bits + 1
    for bits in (16, 32, 64):
        if need <= bits:
            return f"int{bits}_t"
    raise ConfigError(f"a {total_bits}-bit format does not fit int64_t")


def _c_literal(v: int, ctype: str) -> str:
    if ctype == "int64_t":
        return f"(INT64_C({v + 1}) - 1)" if v == -(1 << 63) else f"INT64_C({v})"
    if ctype == "int32_t" and v == -(1 << 31):  # 2147483648 is not an int literal
        return "(-2147483647 - 1)"
    return str(v)


def _c_int(v: int) -> str:
    return f"({v})" if v < 0 else str(v)


def to_c_header(doc: dict) -> str:
    p = doc["payload"]
    crc = doc["crc32"]
    src = p["source"]
    lines = [
        f"/* {C_HEADER_NAME}: generated by `afsmc gains export`; do not edit.",
        f" * schema {doc['schema']}/{doc['schema_version']}, JSON crc32 {crc}, data crc32 {crc_hex(p['data_crc32'])}",
        f" * source gain file {src['gain_file']} sha256 {src['sha256']}",
        f" * code version {p['code_version']}",
        " * value = raw * 2^-FRAC_BITS; TOTAL_BITS = SIGNED + INT_BITS + FRAC_BITS (sign bit not in INT_BITS).",
        " * Per-corner arrays are indexed FL, FR, RR, RL; [4][L] arrays are corner-major. */",
        "#ifndef AFSMC_TABLES_H",
        "#define AFSMC_TABLES_H",
        "",
        "#include <stdint.h>",
        "",
        f"#define AFSMC_TABLES_SCHEMA \"{doc['schema']}\"",
        f"#define AFSMC_TABLES_SCHEMA_VERSION {doc['schema_version']}",
        f"#define AFSMC_TABLES_CRC32 UINT32_C({crc})",
        f"#define AFSMC_TABLES_DATA_CRC32 UINT32_C({crc_hex(p['data_crc32'])})",
        f"#define AFSMC_TABLES_COUNT {len(p['table_order'])}",
        f"#define AFSMC_N_CORNERS {len(p['build']['corners'])}",
        f"#define AFSMC_MEMORY_LEN {int(p['config']['memory_len'])}",
        f"#define AFSMC_H_S {float(p['config']['h_s'])!r}",
    ]
    for k in ("gauss_log2_step", "gauss_shift", "recip_seed_bits", "recip_iterations"):
        if k in p["build"]:
            lines.append(f"#define {c_ident(k)} {_c_int(int(p['build'][k]))}")
    for name in p["table_order"]:
        t = p["tables"][name]
        n = c_ident(name)
        ctype = c_type(bool(t["signed"]), t["total_bits"])
        shape = t["shape"]
        lines += ["", f"/* {name}: format {t['format']} {t['short']}, shape {'x'.join(map(str, shape))} */",
                  f"#define {n}_SIGNED {t['signed']}", f"#define {n}_INT_BITS {_c_int(t['int_bits'])}",
                  f"#define {n}_FRAC_BITS {_c_int(t['frac_bits'])}", f"#define {n}_TOTAL_BITS {t['total_bits']}",
                  f"#define {n}_LEN {int(np.prod(shape))}"]
        flat = np.asarray(t["raw"], dtype=np.int64)
        if len(shape) == 2:
            lines += [f"#define {n}_ROWS {shape[0]}", f"#define {n}_COLS {shape[1]}"]
            rows = []
            for row in flat:
                rows.append("    {" + ", ".join(_c_literal(int(v), ctype) for v in row) + "}")
            lines.append(f"static const {ctype} {n.lower()}[{n}_ROWS][{n}_COLS] = {{\n" + ",\n".join(rows) + "\n};")
        elif len(shape) == 1:
            body = _wrap([_c_literal(int(v), ctype) for v in flat])
            lines.append(f"static const {ctype} {n.lower()}[{n}_LEN] = {{\n{body}\n}};")
        else:
            raise ConfigError(f"table {name!r}: shape {shape} (only 1-D and 2-D tables are exported)")
    lines += ["", "#endif /* AFSMC_TABLES_H */", ""]
    return "\n".join(lines)


def _wrap(items, per_line=12) -> str:
    return ",\n".join("    " + ", ".join(items[i:i + per_line]) for i in range(0, len(items), per_line))


def memh_text(doc: dict, name: str) -> str:
    """$readmemh file of one table: a // comment header, then one two's-complement hex word per
    line, ceil(TOTAL_BITS / 4) digits, row-major."""
    p = doc["payload"]
    t = p["tables"][name]
    w = t["total_bits"]
    digits = (w + 3) // 4
    flat = np.asarray(t["raw"], dtype=np.int64).ravel()
    mask = (1 << w) - 1
    layout = "x".join(map(str, t["shape"]))
    head = [
        f"// afsmc firmware table '{name}': schema {doc['schema']}/{doc['schema_version']}, JSON crc32 {doc['crc32']}",
        f"// format {t['format']} {t['short']}: signed {t['signed']}, int_bits {t['int_bits']}, "
        f"frac_bits {t['frac_bits']}, total_bits {w}; value = raw * 2^-{t['frac_bits']}",
        f"// {flat.size} words of {w} bits ({digits} hex digits, two's complement), shape {layout} row-major"
        + (" (rows = corners FL, FR, RR, RL)" if len(t["shape"]) == 2 else ""),
        f"// source {p['source']['gain_file']} sha256 {p['source']['sha256']}",
    ]
    return "\n".join(head) + "\n" + "".join(f"{int(v) & mask:0{digits}x}\n" for v in flat)


def to_verilog_include(doc: dict) -> str:
    p = doc["payload"]
    lines = [f"// {VERILOG_INCLUDE_NAME}: generated by `afsmc gains export`; do not edit. Include inside a module.",
             f"// schema {doc['schema']}/{doc['schema_version']}; memories are loaded with "
             f"$readmemh(\"{MEMH_PATTERN.format(name='<name>')}\", mem), mem[0:DEPTH-1] of WIDTH bits.",
             f"localparam integer AFSMC_TABLES_SCHEMA_VERSION = {doc['schema_version']};",
             f"localparam [31:0] AFSMC_TABLES_CRC32 = 32'h{doc['crc32'][2:]};",
             f"localparam [31:0] AFSMC_TABLES_DATA_CRC32 = 32'h{p['data_crc32']:08x};",
             f"localparam integer AFSMC_MEMORY_LEN = {int(p['config']['memory_len'])};"]
    for name in p["table_order"]:
        t = p["tables"][name]
        n = c_ident(name)
        lines += [f"localparam integer {n}_DEPTH = {int(np.prod(t['shape']))};",
                  f"localparam integer {n}_WIDTH = {t['total_bits']};",
                  f"localparam integer {n}_SIGNED = {t['signed']};",
                  f"localparam integer {n}_INT_BITS = {t['int_bits']};",
                  f"localparam integer {n}_FRAC_BITS = {t['frac_bits']};"]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------
# export
# ---------------------------------------------------------------------------------------------

@dataclass
class ExportResult:
    document: dict
    json_path: Path
    header_path: Path
    verilog_include_path: Path
    memh_paths: dict  # table name -> Path

    @property
    def crc32(self) -> str:
        return self.document["crc32"]


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def export_gain_file(gains_path, out_dir, config: ControllerConfig | None = None,
                     table_path=None) -> ExportResult:
    """Read a float gain file and write every firmware table file into `out_dir`."""
    gains_path = Path(gains_path)
    gains = load_gains(gains_path)  # names file, corner and gain of any out-of-range gain
    table_path = Path(DEFAULT_TABLE if table_path is None else table_path)
    table = load_table(table_path)
    try:
        doc, _ = build_document(gains, config, table, gain_file=gains_path.name,
                                gain_sha256=_sha256(gains_path), table_file=table_path.name,
                                table_sha256=_sha256(table_path))
    except ConfigError as exc:
        raise ConfigError(f"gain file '{gains_path}': {exc}") from None
    return write_document(doc, out_dir)


def write_document(doc: dict, out_dir) -> ExportResult:
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out '{out}' cannot be created: {exc.strerror}") from None
    if not out.is_dir():
        raise ConfigError(f"--out '{out}' is not a folder")
    jp = out / JSON_NAME
    jp.write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n")
    hp = out / C_HEADER_NAME
    hp.write_text(to_c_header(doc))
    vp = out / VERILOG_INCLUDE_NAME
    vp.write_text(to_verilog_include(doc))
    memh = {}
    for name in doc["payload"]["table_order"]:
        mp = out / MEMH_PATTERN.format(name=name)
        mp.write_text(memh_text(doc, name))
        memh[name] = mp
    return ExportResult(doc, jp, hp, vp, memh)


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
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise TableCheckError(f"table file '{path}' is not valid JSON: {exc.msg} at line {exc.lineno}") from None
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
    if doc.get("schema_version") != SCHEMA_VERSION:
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
        expected = {k: v for k, v in _fmt_fields(fmt).items() if k != "format"}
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
                            f"{int(a.ravel()[i])} (exported by {p['code_version']}, this is {code_version()})")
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
