"""Canonical serialisation and the two CRC-32s of a table file (docs/firmware_tables.md, "CRC")."""

from __future__ import annotations

import json
import zlib

import numpy as np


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
