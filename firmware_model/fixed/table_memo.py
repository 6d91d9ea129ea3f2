"""Memo of the integer table builds (`tables.build_tables`, `force_tables.build_force_tables`).

Every `run_closed_loop` of a fixed-point controller builds its tables first (`make_controller`):
exact quantisation of ~2700 constants and GL weights, ~18 ms until the eleventh session (1.8 us a
sample over a 10 s run, the largest item after the step itself), ~6 ms since (issue 13, "Speed";
docs/performance.md, "The fixed-point step"). The builds are pure functions of their inputs, so a
second build of the same inputs is answered from here (~0.6 ms).

The key is the *value* of everything a build reads, never an object's identity:

- the gain set as the exact bits of what the builders take from it (`controller`, `to_array()`,
  `inner_array()`, `equivalent_array()`; its provenance is not read);
- the configs (`ControllerConfig`, `InnerLoopConfig`) field by field, floats by their bits
  (`float.hex`, so -0.0 and 0.0 differ), and the type's name;
- the inner gains override as exact float64 bits and shape, the memory length;
- the format table: a table passed in by the content of every signal, product and accumulator (in
  the table's order; a table changed in place after a build is a new key), the default table
  (`table=None`) by the sha256 of formats.toml's bytes, read on each call;
- the module constants the builders read (the DBC's LSBs and raw limits, the LUT design).

A build that misses with `table=None` (new gains) takes formats.toml's parse from `FILE_TABLES`
(keyed likewise on the file's bytes; a copy), not from the parser (~8 ms).

A hit returns a copy: new arrays, new table objects around the same frozen formats, and the
caller's own gain set, configs and format table (as a fresh build would hold them); a miss stores a
private copy, so no caller can change an entry. An input the key cannot read exactly (not a
`GainSet`, an unknown type) is not memoised: the build runs and raises what it raises. The memo is
bounded (`MAX_ENTRIES` per builder, least recently used dropped: the tuner and the campaigns build
many gain sets, each used once or a few times) and thread-safe (one lock).
"""

from __future__ import annotations

import dataclasses
import hashlib
import threading
from collections import OrderedDict
from pathlib import Path

import numpy as np

#: entries kept per builder; an entry is a few hundred kB at most (the weight tables and the copy
#: of the format table's dicts)
MAX_ENTRIES = 32


class Unkeyable(Exception):
    """An input whose value the key cannot capture exactly: the build runs unmemoised."""


class TableMemo:
    """A bounded LRU map key -> entry with hit/miss counts (the entries are private copies)."""

    def __init__(self, max_entries: int = MAX_ENTRIES):
        self.max_entries = int(max_entries)
        self._entries: OrderedDict = OrderedDict()
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    def get(self, key):
        with self._lock:
            entry = self._entries.get(key)
            if entry is None:
                self.misses += 1
                return None
            self._entries.move_to_end(key)
            self.hits += 1
            return entry

    def put(self, key, entry) -> None:
        with self._lock:
            self._entries[key] = entry
            self._entries.move_to_end(key)
            while len(self._entries) > self.max_entries:
                self._entries.popitem(last=False)

    def clear(self) -> None:
        with self._lock:
            self._entries.clear()
            self.hits = self.misses = 0

    def __len__(self) -> int:
        return len(self._entries)


_FIELDS: dict = {}  # dataclass type -> its field names


def exact(v):
    """A hashable value that equals another's exactly when the two inputs are the same bits."""
    if v is None or isinstance(v, str):
        return v
    if isinstance(v, (bool, np.bool_)):
        return ("b", bool(v))
    if isinstance(v, (int, np.integer)):
        return ("i", int(v))
    if isinstance(v, (float, np.floating)):
        return ("f", float(v).hex())
    if isinstance(v, np.ndarray):
        return ("a", v.dtype.str, v.shape, np.ascontiguousarray(v).tobytes())
    if isinstance(v, (tuple, list)):
        return (type(v).__name__,) + tuple(exact(x) for x in v)
    if isinstance(v, dict):
        return ("d",) + tuple((exact(k), exact(x)) for k, x in v.items())
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        t = type(v)
        names = _FIELDS.get(t)
        if names is None:
            names = _FIELDS[t] = tuple(f.name for f in dataclasses.fields(t))
        return (t.__module__, t.__qualname__) + tuple((n, exact(getattr(v, n))) for n in names)
    raise Unkeyable(f"no exact key for a {type(v).__name__}")


def gains_key(gains) -> tuple:
    """What the builders read of a gain set, exactly."""
    from firmware_model.gains import GainSet

    if not isinstance(gains, GainSet):
        raise Unkeyable("not a GainSet")
    return ("gains", gains.controller, exact(gains.to_array()), exact(gains.inner_array()),
            exact(gains.equivalent_array()))


def file_key(path, data: bytes) -> tuple:
    """A format-table file by its bytes (read at each call: an edit on disk is a new key)."""
    return ("file", str(Path(path).resolve()), hashlib.sha256(data).hexdigest())


def table_key(table, default_path) -> tuple:
    """The format table: `None` -> the default file's bytes, else the table's content."""
    if table is None:
        return file_key(default_path, Path(default_path).read_bytes())
    return ("table", exact(table))


#: parsed format-table files by file_key: a build that misses (a new gain set) with table=None
#: would otherwise parse formats.toml (~8 ms of a ~19 ms build)
FILE_TABLES = TableMemo(max_entries=4)


def default_table(key: tuple, path):
    """The FormatTable of the file whose table_key is `key` (what load_table(path) gives for those
    bytes): a copy of the memoised parse; else the file parsed and, if its bytes still have that
    key, memoised."""
    hit = FILE_TABLES.get(key)
    if hit is not None:
        return copy_format_table(hit)
    from firmware_model.fixed.formats import load_table

    data = Path(path).read_bytes()
    table = load_table(path)
    if file_key(path, data) == key and file_key(path, Path(path).read_bytes()) == key:
        FILE_TABLES.put(key, copy_format_table(table))  # unchanged while it was parsed
    return table


def copy_format_table(table):
    """A new FormatTable with new dicts around the same (frozen) formats, products, accumulators."""
    return dataclasses.replace(table, **{f.name: dict(getattr(table, f.name)) for f in dataclasses.fields(table)})


def copy_arrays(obj, **changes):
    """A copy of the dataclass obj with every ndarray in it new (in its fields, in lists in its
    fields, in dataclasses in its fields, recursively); `changes` replace fields. Other values
    (formats, configs: frozen) are shared. Made without __init__ (obj is a valid instance already):
    a hit is a copy, and costs ~0.1 ms rather than the build's ~20."""
    unknown = set(changes) - set(obj.__dict__)
    if unknown:
        raise TypeError(f"{type(obj).__name__} has no fields {sorted(unknown)}")
    new = object.__new__(type(obj))
    d = new.__dict__
    for k, v in obj.__dict__.items():
        if k in changes:
            v = changes[k]
        elif isinstance(v, np.ndarray):
            v = v.copy()
        elif isinstance(v, list):
            v = [copy_arrays(x) if _is_instance(x) else x for x in v]
        elif _is_instance(v) and _has_arrays(v):
            v = copy_arrays(v)
        d[k] = v
    return new


def _is_instance(v) -> bool:
    return hasattr(type(v), "__dataclass_fields__") and not isinstance(v, type)


def _has_arrays(obj) -> bool:
    return any(isinstance(v, np.ndarray) for v in obj.__dict__.values())
