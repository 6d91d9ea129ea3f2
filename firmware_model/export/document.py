"""The JSON document of one gain set: every integer build_tables makes, with formats, source and CRCs."""

from __future__ import annotations

import math
import re
from dataclasses import fields

import numpy as np

from afsmc_common import ConfigError, check_sample_period, code_version
from firmware_model.config import ControllerConfig
from firmware_model.fixed.formats import FormatTable, Fmt, load_table
from firmware_model.gains import CORNER_NAMES, GainSet

from .crc import crc_hex, data_crc, document_crc
from .schema import CONST_GAIN, SCHEMA_NAME, SCHEMA_VERSION


# ---------------------------------------------------------------------------------------------
# building the document
# ---------------------------------------------------------------------------------------------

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


def format_fields(fmt: Fmt) -> dict:
    return {"format": fmt.name, "signed": int(fmt.signed), "int_bits": fmt.int_bits,
            "frac_bits": fmt.frac_bits, "total_bits": fmt.total_bits, "short": fmt.short}


def _gain_error(gains: GainSet, config, table, exc: ConfigError) -> ConfigError:
    """Name the gain and corner behind a build_tables failure, where one is to blame."""
    from firmware_model.fixed.tables import build_tables

    msg = str(exc)
    m = re.search(r"constant (\w+) \(corner (\w+)\)", msg)
    if m and m.group(1) in CONST_GAIN:
        return ConfigError(f"corner {m.group(2)}: gain '{CONST_GAIN[m.group(1)]}' gives a firmware "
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
    # The firmware runs at the DBC's sample period; a table built for another h_s would be wrong.
    check_sample_period(config.h_s, "config h_s")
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
        entry = format_fields(fmt)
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
        "code_version": code_version()["firmware"],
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
