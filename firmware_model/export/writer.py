"""Writing a document's files into a folder (export), from a gain file or a built document."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

from afsmc_common import ConfigError
from afsmc_common.outputs import OutputFolder
from firmware_model.config import ControllerConfig
from firmware_model.fixed.formats import DEFAULT_TABLE, load_table
from firmware_model.gains import load_gains

from .document import build_document
from .emitters import memh_text, to_c_header, to_verilog_include
from .layout import CONTROLLER_FIXED, DEFAULT_TRIM_MEMORY_LEN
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
                     table_path=None, *, force: bool = False, controller: str = CONTROLLER_FIXED,
                     inner_config=None, trim_memory_len: int = DEFAULT_TRIM_MEMORY_LEN) -> ExportResult:
    """Read a float gain file and write every firmware table file of `controller` (afsmc-fixed,
    afsmc-force-fixed: build_document) into the folder `out_dir`, transactionally (see `_write`);
    an existing non-empty `out_dir` is refused before any work unless `force` (then replaced when
    the new export is complete)."""
    gains_path = Path(gains_path)
    folder = _open_folder(out_dir, force)  # refused before any work if it holds an earlier export
    try:
        gains = load_gains(gains_path)  # names file, corner and gain of any out-of-range gain
        table_path = Path(DEFAULT_TABLE if table_path is None else table_path)
        table = load_table(table_path)
        try:
            doc, _ = build_document(gains, config, table, controller=controller, inner_config=inner_config,
                                    trim_memory_len=trim_memory_len, gain_file=gains_path.name,
                                    gain_sha256=_sha256(gains_path), table_file=table_path.name,
                                    table_sha256=_sha256(table_path))
        except ConfigError as exc:
            raise ConfigError(f"gain file '{gains_path}': {exc}") from None
    except BaseException:
        folder.abort()
        raise
    return _write(doc, folder)


def _open_folder(out_dir, force: bool) -> OutputFolder:
    return OutputFolder(out_dir, force=force)


def write_document(doc: dict, out_dir) -> ExportResult:
    """Write the export's files into the folder `out_dir` (created; other files in it are left
    alone: the HDL flows write tables into their work folders). `afsmc gains export` goes through
    `export_gain_file`, which writes a whole folder transactionally instead."""
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out '{out}' cannot be created: {exc.strerror}") from None
    if not out.is_dir():
        raise ConfigError(f"--out '{out}' is not a folder")
    return _write_files(doc, out)


def _write_files(doc: dict, out: Path) -> ExportResult:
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


def _write(doc: dict, folder: OutputFolder) -> ExportResult:
    """The files into the folder's temporary sibling, then the folder moved into place: `out_dir`
    holds one export, whole, or is left as it was (a refused, failed or interrupted export)."""
    try:
        _write_files(doc, folder.tmp)
    except BaseException:
        folder.abort()
        raise
    out = folder.commit()
    memh = {name: out / MEMH_PATTERN.format(name=name) for name in doc["payload"]["table_order"]}
    return ExportResult(doc, out / JSON_NAME, out / C_HEADER_NAME, out / VERILOG_INCLUDE_NAME, memh)
