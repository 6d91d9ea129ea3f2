"""Names, keys and the error type of the exported table files (docs/firmware_tables.md)."""

from __future__ import annotations

from afsmc_common import ConfigError


SCHEMA_NAME = "afsmc-firmware-tables"
#: the newest version; each controller's export is written at its own (layout.CONTROLLER_SCHEMA):
#: 1 the AFSMC with the legacy FOPID loop (afsmc-fixed), 2 the AFSMC through the inner force loop
#: (afsmc-force-fixed: payload.controller, payload.inner_config and the inner loop's tables added),
#: 3 the AFSMC with its equivalent control through the inner force loop (afsmc-eq-fixed: version 2's
#: members, payload.source.equivalent and stage E's tables added)
SCHEMA_VERSION = 3
SCHEMA_VERSIONS = (1, 2, 3)
JSON_NAME = "afsmc_tables.json"
C_HEADER_NAME = "afsmc_tables.h"
VERILOG_INCLUDE_NAME = "afsmc_tables.vh"
MEMH_PATTERN = "afsmc_{name}.memh"
C_PREFIX = "AFSMC_"
TOP_KEYS = ("schema", "schema_version", "payload", "crc32")
PAYLOAD_KEYS = ("code_version", "source", "format_table", "config", "build", "table_order", "tables",
                "data_crc32")
#: added in version 2 (and in version 3)
PAYLOAD_KEYS_V2 = ("controller", "inner_config")
TABLE_KEYS = ("format", "signed", "int_bits", "frac_bits", "total_bits", "short", "shape", "raw", "value")

# Which gain a per-corner constant is computed from (tables.build_tables), for error messages.
CONST_GAIN = {"cz": "c", "kcz": "c", "kmu": "mu", "g2h": "gamma", "m2h": "mu",
               "kp": "Kp", "ki": "Ki", "kd": "Kd"}
#: Which inner gain a per-corner inner-loop constant is computed from (force_tables.FK_NAMES).
CONST_INNER_GAIN = {"c_kf": "kF", "c_kf_f": "kF", "kp_t": "Kp", "ki_t": "Ki", "kd_t": "Kd", "c_lead": "lead",
                    "c_ks": "ks", "c_ksx": "ks", "g_ad": "ga", "kff0": "kff",
                    "eq_k_rel": "k_rel_n_per_m", "eq_c_rel": "c_rel_ns_per_m", "eq_c_gnd": "c_gnd_ns_per_m",
                    "eq_d_on": "d_on_m", "eq_d_off": "d_off_m", "eq_kfd": "d_off_m - d_on_m",
                    "eq_v_on": "v_on_mps", "eq_v_off": "v_off_mps", "eq_kfv": "v_off_mps - v_on_mps",
                    "eq_d_end": "d_end_m", "eq_k_end": "k_end_n_per_m"}


class TableCheckError(ConfigError):
    """An exported table file that fails its check (tampered, mismatched, malformed)."""
