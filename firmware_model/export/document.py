"""The JSON document of one gain set: every integer a controller's firmware loads (layout.items_for),
with formats, source and CRCs."""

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
from .layout import (CONTROLLER_EQ, CONTROLLER_FIXED, CONTROLLER_SCHEMA, DEFAULT_TRIM_MEMORY_LEN,
                     INNER_LOOP_CONTROLLERS, build_for, build_params, check_controller, check_equivalent, items_for)
from .schema import CONST_GAIN, CONST_INNER_GAIN, SCHEMA_NAME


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


def inner_config_to_json(ic) -> dict:
    return {f.name: getattr(ic, f.name) for f in fields(ic)}


def inner_config_from_json(data):
    """payload.inner_config -> InnerLoopConfig (every field present, no other; ranges as the class)."""
    from firmware_model.force_loop import InnerLoopConfig

    if not isinstance(data, dict):
        raise ConfigError("payload.inner_config must be an object")
    names = [f.name for f in fields(InnerLoopConfig)]
    unknown, missing = sorted(set(data) - set(names)), [n for n in names if n not in data]
    if unknown or missing:
        raise ConfigError(f"payload.inner_config: missing {missing}, unknown {unknown}")
    return InnerLoopConfig(**data)


def _gain_error(gains: GainSet, config, table, exc: ConfigError, controller=CONTROLLER_FIXED,
                inner_config=None, trim_memory_len=DEFAULT_TRIM_MEMORY_LEN) -> ConfigError:
    """Name the gain and corner behind a build failure, where one is to blame."""
    msg = str(exc)
    m = re.search(r"inner-loop constant (\w+) \(corner (\w+)[,)]", msg)
    if m and m.group(1) in CONST_INNER_GAIN:
        # stage E's constants come from the equivalent block, the others from the inner block
        what = "equivalent-control gain" if m.group(1).startswith("eq_") else "inner gain"
        return ConfigError(f"corner {m.group(2)}: {what} '{CONST_INNER_GAIN[m.group(1)]}' gives a firmware "
                           f"constant that does not fit: {msg}")
    m = re.search(r"(?<!inner-loop )constant (\w+) \(corner (\w+)\)", msg)
    if m and m.group(1) in CONST_GAIN:
        return ConfigError(f"corner {m.group(2)}: gain '{CONST_GAIN[m.group(1)]}' gives a firmware "
                           f"constant that does not fit: {msg}")
    if controller != CONTROLLER_FIXED:
        return exc  # the inner loop's GL weights and limits: the message names the constant
    keys = type(gains.corners[0]).keys()
    dicts = [g.to_dict() for g in gains.corners]

    def builds(d) -> bool:
        try:
            build_for(controller, GainSet.uniform(gains.controller, d), config, table, inner_config, trim_memory_len)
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
                   *, controller: str = CONTROLLER_FIXED, inner_config=None,
                   trim_memory_len: int = DEFAULT_TRIM_MEMORY_LEN, gain_file: str = "", gain_sha256: str = "",
                   table_file: str = "", table_sha256: str = "") -> tuple[dict, list]:
    """(document, items) for `gains`: the JSON object (CRC filled in) and the exported items
    (layout.items_for). controller "afsmc-fixed" (version 1, the default), "afsmc-force-fixed"
    (version 2; inner_config None: the nominal InnerLoopConfig at config.h_s; the inner gains from
    the gain set's inner block, else the defaults, recorded either way; trim_memory_len the trim's L)
    or "afsmc-eq-fixed" (version 3: afsmc-force-fixed's tables and stage E's, from the gain set's
    equivalent block, recorded as source.equivalent). A gain set with an equivalent block is refused
    by the other two, one without it by afsmc-eq-fixed (layout.check_equivalent)."""
    check_controller(controller)
    config = ControllerConfig() if config is None else config
    # The firmware runs at the DBC's sample period; a table built for another h_s would be wrong.
    check_sample_period(config.h_s, "config h_s")
    table = load_table() if table is None else table
    inner_from = None
    check_equivalent(controller, gains)
    inner_loop = controller in INNER_LOOP_CONTROLLERS
    if inner_loop:
        from firmware_model.force_loop import InnerLoopConfig

        inner_config = InnerLoopConfig(h_s=config.h_s) if inner_config is None else inner_config
        inner_from = "gain file" if getattr(gains, "inner", None) is not None else "defaults (no inner block)"
        if gains.inner is None:
            gains = gains.with_inner()
    try:
        built = build_for(controller, gains, config, table, inner_config, trim_memory_len)
    except ConfigError as exc:
        raise _gain_error(gains, config, table, exc, controller, inner_config, trim_memory_len) from None
    items = items_for(controller, built)
    tables = {}
    for name, fmt, a in items:
        if name in tables:
            raise ConfigError(f"the {controller} export yields table {name!r} twice")
        entry = format_fields(fmt)
        entry["shape"] = list(a.shape)
        entry["raw"] = _nested(a, int)
        entry["value"] = _nested(a, lambda r, fb=fmt.frac_bits: math.ldexp(float(r), -fb))
        tables[name] = entry
    source = {"gain_file": gain_file, "sha256": gain_sha256, "controller": gains.controller,
              "corners": {n: g.to_dict() for n, g in zip(CORNER_NAMES, gains.corners)}}
    if getattr(gains, "inner", None) is not None:
        source["inner"] = {n: g.to_dict() for n, g in zip(CORNER_NAMES, gains.inner)}
        # afsmc-fixed runs the legacy FOPID loop: the inner block is carried for the record only
        source["inner_loop_in_tables"] = inner_loop
    if inner_from is not None:
        source["inner_from"] = inner_from
    if controller == CONTROLLER_EQ:  # what stage E's tables are built from
        source["equivalent"] = {n: g.to_dict() for n, g in zip(CORNER_NAMES, gains.equivalent)}
    payload = {"code_version": code_version()["firmware"]}
    if inner_loop:
        payload["controller"] = controller
    payload.update({
        "source": source,
        "format_table": {"file": table_file, "sha256": table_sha256},
        "config": config_to_json(config),
    })
    if inner_loop:
        payload["inner_config"] = inner_config_to_json(built.inner_config)
    payload.update({
        "build": build_params(controller, built),
        "table_order": [n for n, _, _ in items],
        "tables": tables,
        "data_crc32": data_crc(a for _, _, a in items),
    })
    doc = {"schema": SCHEMA_NAME, "schema_version": CONTROLLER_SCHEMA[controller], "payload": payload}
    doc["crc32"] = crc_hex(document_crc(doc))
    return doc, items
