"""Gain tables for the firmware: the integer constants the fixed-point controller loads, exported
from a float gain file as a versioned, CRC-protected JSON, a C header and Verilog $readmemh files.
File formats, the CRC definition (byte for byte) and the check: docs/firmware_tables.md.

One responsibility per module:
- `schema`: file names, keys, `TableCheckError`;
- `crc`: the canonical serialisation and the document / data CRC-32s;
- `document`: `build_document(gains, config, table)`, the JSON of one gain set;
- `emitters`: the C header, the Verilog include, the $readmemh files;
- `writer`: `export_gain_file(gains_path, out_dir)` and `write_document(doc, out_dir)`;
- `checker`: `read_document`, `check_document(doc, table, rebuild) -> [problems]`,
  `load_firmware_tables(path) -> LoadedTables` (refuses a file that does not check).

The integers are exactly `build_tables(gains, config, table).items()`; nothing here rounds.
"""

from .checker import LoadedTables, check_document, load_firmware_tables, read_document
from .crc import canonical_bytes, crc_hex, data_crc, document_crc
from .document import build_document, config_from_json, config_to_json
from .emitters import memh_text, to_c_header, to_verilog_include
from .schema import (C_HEADER_NAME, C_PREFIX, JSON_NAME, MEMH_PATTERN, SCHEMA_NAME, SCHEMA_VERSION,
                     VERILOG_INCLUDE_NAME, TableCheckError)
from .writer import ExportResult, export_gain_file, write_document

__all__ = [
    "C_HEADER_NAME", "C_PREFIX", "JSON_NAME", "MEMH_PATTERN", "SCHEMA_NAME", "SCHEMA_VERSION",
    "VERILOG_INCLUDE_NAME", "ExportResult", "LoadedTables", "TableCheckError", "build_document",
    "canonical_bytes", "check_document", "config_from_json", "config_to_json", "crc_hex", "data_crc",
    "document_crc", "export_gain_file", "load_firmware_tables", "memh_text", "read_document",
    "to_c_header", "to_verilog_include", "write_document",
]
