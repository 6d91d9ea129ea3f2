"""Names, keys and the error type of the exported table files (docs/firmware_tables.md)."""

from __future__ import annotations

from afsmc_common import ConfigError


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
CONST_GAIN = {"cz": "c", "kcz": "c", "kmu": "mu", "g2h": "gamma", "m2h": "mu",
               "kp": "Kp", "ki": "Ki", "kd": "Kd"}


class TableCheckError(ConfigError):
    """An exported table file that fails its check (tampered, mismatched, malformed)."""
