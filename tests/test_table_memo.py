"""The memo of the integer table builds (firmware_model/fixed/table_memo.py; issue 13, "Speed").

The reference is the build itself without its memo (`build_force_tables_uncached`,
`build_tables_uncached`, whose integers test_table_spec checks against exact arithmetic): for
every input the builders read, a build whose only difference is that input must give that input's
own tables (the memo missed), not the previous build's. Each variant is checked to change the
tables at all, so dropping its input from the key fails here. Hits return copies holding the
caller's objects, and the memo stays within its bound.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import firmware_model.fixed.force_tables as FT
import firmware_model.fixed.tables as T
from afsmc_common import ConfigError
from firmware_model.config import ControllerConfig
from firmware_model.fixed import table_memo
from firmware_model.fixed.formats import DEFAULT_TABLE, load_table
from firmware_model.force_loop import InnerLoopConfig
from firmware_model.gains import GAINS_DIR, GainSet, load_gains, paper_table_iv

EQ_GAINS = load_gains(GAINS_DIR / "afsmc_eq.json")  # afsmc-eq-fixed's default (inner + equivalent blocks)


def _same(a, b, path="tables") -> None:
    """a and b equal in every field, recursively (arrays: dtype, shape and every element)."""
    if isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype and np.array_equal(a, b), path
    elif isinstance(a, (list, tuple)):
        assert type(a) is type(b) and len(a) == len(b), path
        for k, (x, y) in enumerate(zip(a, b)):
            _same(x, y, f"{path}[{k}]")
    elif dataclasses.is_dataclass(a) and not isinstance(a, type):
        assert type(a) is type(b), path
        for f in dataclasses.fields(a):
            _same(getattr(a, f.name), getattr(b, f.name), f"{path}.{f.name}")
    else:
        assert a == b, path


def _differs(a, b) -> bool:
    """Whether the integer tables differ (some array), not only the input objects they hold."""
    xa, xb = _arrays(a), _arrays(b)
    return len(xa) != len(xb) or any(x.shape != y.shape or not np.array_equal(x, y) for x, y in zip(xa, xb))


def _arrays(obj, out=None) -> list:
    out = [] if out is None else out
    if isinstance(obj, np.ndarray):
        out.append(obj)
    elif isinstance(obj, (list, tuple)):
        for x in obj:
            _arrays(x, out)
    elif dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        for f in dataclasses.fields(obj):
            _arrays(getattr(obj, f.name), out)
    return out


@pytest.fixture(autouse=True)
def fresh_memo():
    for m in (FT.FORCE_TABLES_MEMO, T.TABLES_MEMO, table_memo.FILE_TABLES):
        m.clear()
    yield
    for m in (FT.FORCE_TABLES_MEMO, T.TABLES_MEMO, table_memo.FILE_TABLES):
        m.clear()


def _with_corner(gains: GainSet, **change) -> GainSet:
    corners = (dataclasses.replace(gains.corners[0], **change),) + gains.corners[1:]
    return GainSet(gains.controller, corners, dict(gains.provenance), gains.inner, gains.equivalent)


def _changed_table():
    t = load_table()
    t.signals["xi2p"] = dataclasses.replace(t.signals["xi2p"], frac_bits=t.signals["xi2p"].frac_bits + 1)
    return t


def _force_variants():
    """(what, kwargs of build_force_tables) one input changed from the base (EQ_GAINS, defaults)."""
    g = EQ_GAINS
    inner = (dataclasses.replace(g.inner[0], kf=g.inner[0].kf * 1.25),) + g.inner[1:]
    eq = (dataclasses.replace(g.equivalent[0], k_rel=g.equivalent[0].k_rel * 0.5 + 1.0),) + g.equivalent[1:]
    ig = g.inner_array().copy()
    ig[2, 0] *= 1.1
    return [
        ("outer gain", {"gains": _with_corner(g, mu=g.corners[0].mu * 1.5)}),
        # 1e-5 relative: the smallest change of c that moves a constant (1e-6 does not)
        ("outer gain, 1e-5", {"gains": _with_corner(g, c=g.corners[0].c * (1 + 1e-5))}),
        ("inner block", {"gains": GainSet(g.controller, g.corners, {}, inner, g.equivalent)}),
        ("equivalent block", {"gains": GainSet(g.controller, g.corners, {}, g.inner, eq)}),
        ("no equivalent block", {"gains": GainSet(g.controller, g.corners, {}, g.inner, None)}),
        ("controller config", {"gains": g, "config": ControllerConfig(msj_kg=300.0)}),
        ("inner config", {"gains": g, "inner_config": InnerLoopConfig(kff_max=1.4)}),
        ("inner gains override", {"gains": g, "inner_gains": ig}),
        ("memory length", {"gains": g, "memory_len": 32}),
        ("format table", {"gains": g, "table": _changed_table()}),
    ]


def test_force_memo_misses_on_every_input():
    """Each variant gets its own tables (equal to its uncached build, different from the base's);
    the base's second build is a hit equal to its uncached build."""
    memo = FT.FORCE_TABLES_MEMO
    base = FT.build_force_tables_uncached(EQ_GAINS)
    _same(FT.build_force_tables(EQ_GAINS), base)
    _same(FT.build_force_tables(EQ_GAINS), base)
    assert (memo.hits, memo.misses) == (1, 1)
    for what, kw in _force_variants():
        want = FT.build_force_tables_uncached(**kw)
        assert _differs(want, base), f"variant {what!r} does not change the tables: it tests nothing"
        misses = memo.misses
        _same(FT.build_force_tables(**kw), want, what)
        assert memo.misses == misses + 1, what
        _same(FT.build_force_tables(**kw), want, what)  # and its own entry hits
    assert memo.hits == 1 + len(_force_variants())


def test_key_values_are_exact_bits():
    """The key tells apart values one ulp apart, -0.0 from 0.0, an array from its one-ulp neighbour,
    and equal values of equal inputs are equal keys."""
    x = 0.1
    assert table_memo.exact(x) != table_memo.exact(np.nextafter(x, 1.0))
    assert table_memo.exact(0.0) != table_memo.exact(-0.0)
    a = np.array([1.0, 2.0, 3.0])
    b = a.copy()
    b[1] = np.nextafter(2.0, 3.0)
    assert table_memo.exact(a) != table_memo.exact(b) and table_memo.exact(a) == table_memo.exact(a.copy())
    assert table_memo.exact(ControllerConfig()) == table_memo.exact(ControllerConfig())
    assert table_memo.exact(ControllerConfig(fuzzy_clip=np.nextafter(1.5, 2.0))) != table_memo.exact(ControllerConfig())
    assert table_memo.exact(1) != table_memo.exact(1.0) and table_memo.exact(True) != table_memo.exact(1)


def test_force_memo_misses_when_a_table_changes_in_place():
    """The same FormatTable object changed after a build is a new key (its content, not its id)."""
    t = load_table()
    first = FT.build_force_tables(EQ_GAINS, table=t)
    t.signals["xi2p"] = dataclasses.replace(t.signals["xi2p"], frac_bits=t.signals["xi2p"].frac_bits + 1)
    second = FT.build_force_tables(EQ_GAINS, table=t)
    want = FT.build_force_tables_uncached(EQ_GAINS, table=_changed_table())
    assert _differs(first, want)
    _same(second, want)


def test_force_memo_reads_the_default_table_file_each_time(tmp_path, monkeypatch):
    """table=None is keyed on formats.toml's bytes, read at every call: an edit on disk misses."""
    path = tmp_path / "formats.toml"
    text = DEFAULT_TABLE.read_text()
    path.write_text(text)
    monkeypatch.setattr(FT, "DEFAULT_TABLE", path)
    first = FT.build_force_tables(EQ_GAINS)
    _same(first, FT.build_force_tables_uncached(EQ_GAINS, table=load_table(path)))
    xi = load_table().signals["xi2p"]
    old = f'[signals.xi2p]\nq = "u{xi.int_bits}.{xi.frac_bits}"'
    assert old in text, "formats.toml's xi2p entry is not written as q = '...' under its header"
    path.write_text(text.replace(old, f'[signals.xi2p]\nq = "u{xi.int_bits}.{xi.frac_bits + 1}"', 1))
    changed = _changed_table()
    assert load_table(path).signals["xi2p"] == changed.signals["xi2p"]
    second = FT.build_force_tables(EQ_GAINS)
    want = FT.build_force_tables_uncached(EQ_GAINS, table=changed)
    assert _differs(first, want)
    _same(second, want)


def test_force_memo_misses_when_a_module_constant_changes(monkeypatch):
    """The DBC-derived constants the builder reads are part of the key (a patched LSB misses)."""
    base = FT.build_force_tables(EQ_GAINS)
    monkeypatch.setattr(FT, "IN_LSB", tuple(FT.IN_LSB[:4]) + (FT.IN_LSB[4] * 1.25,))
    want = FT.build_force_tables_uncached(EQ_GAINS)
    assert _differs(base, want)
    _same(FT.build_force_tables(EQ_GAINS), want)


def test_force_memo_hits_are_independent_copies_holding_the_callers_objects():
    """A hit shares no array with the memo or another hit (changing one changes nothing else), and
    holds the caller's gain set (its provenance too), configs and table, as a fresh build does."""
    first = FT.build_force_tables(EQ_GAINS)
    want = FT.build_force_tables_uncached(EQ_GAINS)
    for a in _arrays(first):
        a[...] = 7  # a caller scribbling over everything it was given
    first.table.signals.clear()
    first.outer.table.signals.clear()
    g = GainSet(EQ_GAINS.controller, EQ_GAINS.corners, {"source": "a tuner"}, EQ_GAINS.inner, EQ_GAINS.equivalent)
    cfg, ic, t = ControllerConfig(), InnerLoopConfig(), load_table()
    second = FT.build_force_tables(g, cfg, ic, table=t)
    third = FT.build_force_tables(g, cfg, ic, table=t)
    assert FT.FORCE_TABLES_MEMO.hits == 1  # second missed (a table passed in), third hit
    for ft in (second, third):
        _same(ft, FT.build_force_tables_uncached(g, cfg, ic, table=t))
        assert ft.outer.gains is g and ft.outer.gains.provenance == {"source": "a tuner"}
        assert ft.outer.config is cfg and ft.inner_config is ic and ft.table is t and ft.outer.table is t
    _same(FT.build_force_tables(EQ_GAINS), want)
    assert not any(np.shares_memory(a, b) for a in _arrays(second) for b in _arrays(third))
    # table=None: each hit gets its own table object (dicts), equal to a freshly loaded one
    h1, h2 = FT.build_force_tables(EQ_GAINS), FT.build_force_tables(EQ_GAINS)
    assert h1.table is not h2.table and h1.table.signals is not h2.table.signals
    assert h1.table is h1.outer.table and h1.table.signals == load_table().signals


def test_force_memo_is_bounded(monkeypatch):
    """At most max_entries kept, the least recently used dropped (the tuner builds many gain sets)."""
    memo = FT.FORCE_TABLES_MEMO
    monkeypatch.setattr(memo, "max_entries", 3)
    for n in (8, 9, 10, 11, 12):
        FT.build_force_tables(EQ_GAINS, memory_len=n)
    assert len(memo) == 3 and memo.misses == 5
    FT.build_force_tables(EQ_GAINS, memory_len=12)  # kept
    FT.build_force_tables(EQ_GAINS, memory_len=8)   # dropped: built again
    assert (memo.hits, memo.misses, len(memo)) == (1, 6, 3)
    assert table_memo.MAX_ENTRIES >= 8


def test_force_memo_keeps_the_builders_errors():
    """Inputs the key cannot read, or that do not build, raise as before (and are not stored)."""
    with pytest.raises(ConfigError, match="GainSet"):
        FT.build_force_tables("not a gain set")
    with pytest.raises(ConfigError, match="memory_len"):
        FT.build_force_tables(EQ_GAINS, memory_len=0)
    with pytest.raises(ConfigError, match="memory_len"):
        FT.build_force_tables(EQ_GAINS, memory_len=0)
    assert len(FT.FORCE_TABLES_MEMO) == 0


def test_tables_memo_misses_on_every_input(monkeypatch):
    """build_tables (afsmc-fixed) likewise: gains, config, table, a module constant."""
    memo = T.TABLES_MEMO
    g = paper_table_iv()
    base = T.build_tables_uncached(g)
    _same(T.build_tables(g), base)
    _same(T.build_tables(g), base)
    assert (memo.hits, memo.misses) == (1, 1)
    variants = [("gain", (_with_corner(g, c=g.corners[0].c * 1.2),), {}),
                ("config", (g,), {"config": ControllerConfig(memory_len=128)}),
                ("table", (g,), {"table": _changed_table()})]
    for what, args, kw in variants:
        want = T.build_tables_uncached(*args, **kw)
        assert _differs(want, base), what
        _same(T.build_tables(*args, **kw), want, what)
    monkeypatch.setattr(T, "GAUSS_LOG2_STEP", T.GAUSS_LOG2_STEP - 1)
    want = T.build_tables_uncached(g)
    assert _differs(want, base)
    _same(T.build_tables(g), want)
    monkeypatch.undo()
    first = T.build_tables(g)
    for a in _arrays(first):
        a[...] = 3
    _same(T.build_tables(g), base)


def test_new_gains_reuse_the_parsed_default_table():
    """A miss with table=None (a new gain set) takes formats.toml's parse from FILE_TABLES: a new
    FormatTable equal to load_table()'s, not shared with the memo or another build."""
    files = table_memo.FILE_TABLES
    a = FT.build_force_tables(EQ_GAINS)
    b = FT.build_force_tables(EQ_GAINS, memory_len=32)  # a force-memo miss
    assert (files.misses, files.hits) == (1, 1)
    assert b.table == load_table() and b.table is not a.table and b.table.signals is not a.table.signals
    _same(b, FT.build_force_tables_uncached(EQ_GAINS, memory_len=32))
    b.table.signals.clear()
    _same(FT.build_force_tables(EQ_GAINS, memory_len=16), FT.build_force_tables_uncached(EQ_GAINS, memory_len=16))
