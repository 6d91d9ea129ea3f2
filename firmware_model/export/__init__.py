"""Gain tables for the firmware: the integer constants the fixed-point controller loads, exported
from a float gain file as a versioned, CRC-protected JSON, a C header and Verilog $readmemh files.
File formats, the CRC definition (byte for byte) and the check: docs/firmware_tables.md.

One responsibility per module:
- `schema`: file names, keys, `TableCheckError`;
- `crc`: the canonical serialisation and the document / data CRC-32s;
- `layout`: which tables a controller's export holds (afsmc-fixed: version 1, afsmc-force-fixed:
  version 2, afsmc-eq-fixed: version 3) and `kernel_arrays`, the kernel's arrays assembled back from them;
- `document`: `build_document(gains, config, table, controller=...)`, the JSON of one gain set;
- `emitters`: the C header, the Verilog include, the $readmemh files;
- `writer`: `export_gain_file(gains_path, out_dir)` and `write_document(doc, out_dir)`;
- `checker`: `read_document`, `check_document(doc, table, rebuild) -> [problems]`,
  `check_files(doc, folder)` (the header, include and memh files against the JSON),
  `load_firmware_tables(path) -> LoadedTables` (refuses a file that does not check).

The integers are exactly the builders' (`build_tables(...).items()`, `build_force_tables(...)`
through `layout.items_for`); nothing here rounds.
"""

from .checker import LoadedTables, check_document, check_files, load_firmware_tables, read_document
from .crc import canonical_bytes, crc_hex, data_crc, document_crc
from .document import build_document, config_from_json, config_to_json, inner_config_from_json, inner_config_to_json
from .emitters import memh_text, to_c_header, to_verilog_include
from .layout import (CONTROLLER_EQ, CONTROLLER_FIXED, CONTROLLER_FORCE, CONTROLLER_SCHEMA, DEFAULT_TRIM_MEMORY_LEN,
                     FORCE_OUTER_TABLES, INNER_LOOP_CONTROLLERS, INNER_PREFIX, items_for, kernel_arrays)
from .schema import (C_HEADER_NAME, C_PREFIX, JSON_NAME, MEMH_PATTERN, SCHEMA_NAME, SCHEMA_VERSION,
                     SCHEMA_VERSIONS, VERILOG_INCLUDE_NAME, TableCheckError)
from .writer import ExportResult, export_gain_file, write_document

__all__ = [
    "CONTROLLER_EQ", "CONTROLLER_FIXED", "CONTROLLER_FORCE", "CONTROLLER_SCHEMA", "C_HEADER_NAME", "C_PREFIX",
    "DEFAULT_TRIM_MEMORY_LEN", "FORCE_OUTER_TABLES", "INNER_LOOP_CONTROLLERS", "INNER_PREFIX", "JSON_NAME", "MEMH_PATTERN",
    "SCHEMA_NAME", "SCHEMA_VERSION", "SCHEMA_VERSIONS", "VERILOG_INCLUDE_NAME", "ExportResult",
    "LoadedTables", "TableCheckError", "build_document", "canonical_bytes", "check_document",
    "check_files", "config_from_json", "config_to_json", "crc_hex", "data_crc", "document_crc",
    "export_gain_file", "inner_config_from_json", "inner_config_to_json", "items_for", "kernel_arrays",
    "load_firmware_tables", "memh_text", "read_document", "to_c_header", "to_verilog_include",
    "write_document",
]
