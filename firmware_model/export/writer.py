"""Writing a document's files into a folder (export), from a gain file or a built document."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

from afsmc_common import ConfigError
from firmware_model.config import ControllerConfig
from firmware_model.fixed.formats import DEFAULT_TABLE, load_table
from firmware_model.gains import load_gains

from .document import build_document
from .emitters import memh_text, to_c_header, to_verilog_include
from .schema import C_HEADER_NAME, JSON_NAME, MEMH_PATTERN, VERILOG_INCLUDE_NAME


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
