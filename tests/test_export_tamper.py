"""Tamper tests of the firmware gain-table file, table by table (`afsmc gains check`).

Three documents: the afsmc-fixed export of Table IV (schema 1, 25 tables), the afsmc-force-fixed
export (schema 2, 49 tables: the 15 outer-law tables it reads and the 34 inner-loop ones) of the
other gain set of test_table_spec.py (Table IV outside, per-corner inner gains with the trim on, so
no inner table is all zeros) and the afsmc-eq-fixed export of gains/afsmc_eq.json (schema 3, 61
tables: those 49 and stage E's 14, none of them zero; its 14 are tested here). For every table of each, on its largest-magnitude element (where a one-LSB change is the
smallest relative change, < 1 % wherever the raw exceeds 100, so a checker that compares with a
tolerance lets it through):

- one LSB, CRC left: refused by the file CRC;
- one bit flipped in the file's bytes (the last digit of that integer, bit 0: the JSON stays valid):
  refused by the file CRC;
- one LSB with the float view left, both CRCs re-signed: refused by the value check;
- the stored word's bit 0 and its top bit flipped (a flash bit flip: view updated), the JSON CRC
  re-signed but not the data CRC: refused by the data CRC;
- one LSB and each bit flip forged consistently (view and both CRCs re-signed): only a rebuild can
  tell, and `--rebuild` must refuse it.

The CRCs are recomputed here with zlib over our own canonical JSON and int64 serialisation (not the
module's functions), so a forgery is as good as a careless tool would make it.
"""

from __future__ import annotations

import copy
import json
import zlib

import numpy as np
import pytest

from firmware_model.export import INNER_PREFIX, FORCE_OUTER_TABLES, TableCheckError, build_document, load_firmware_tables
from firmware_model.export.checker import check_document
from firmware_model.fixed.force_tables import EQ_NAMES, FK_NAMES, FP_FMT, FP_NAMES
from firmware_model.fixed.tables import build_tables
from firmware_model.gains import paper_table_iv
from afsmc_cli.main import main

NAMES = [n for n, _, _ in build_tables(paper_table_iv()).items()]
#: the force export's load order (layout.items_for; the `docs` fixture checks it against the file)
#: (stage E's constants are not in an afsmc-force-fixed export: force_tables.EQ_NAMES)
FORCE_NAMES = (list(FORCE_OUTER_TABLES) + [INNER_PREFIX + n for n in FK_NAMES if n not in EQ_NAMES]
               + [INNER_PREFIX + n for k, n in enumerate(FP_NAMES) if FP_FMT[k] is not None and n not in EQ_NAMES]
               + [INNER_PREFIX + "trim_w_int", INNER_PREFIX + "trim_w_der"])
#: stage E's tables, in the afsmc-eq-fixed export only (schema 3)
EQ_TABLES = [INNER_PREFIX + n for n in EQ_NAMES]
#: every table of the schema-1 file; of the schema-2 file every inner-loop table and two of the outer
#: law's (the other 13 are the schema-1 tables' names, formats and code path); of the schema-3 file
#: stage E's 14 tables (the others are the schema-2 tables' names, formats and code path)
CASES = ([("afsmc-fixed", n) for n in NAMES] + [("afsmc-force-fixed", n) for n in ("kx", "gauss_table")]
         + [("afsmc-force-fixed", n) for n in FORCE_NAMES if n.startswith(INNER_PREFIX)]
         + [("afsmc-eq-fixed", n) for n in EQ_TABLES])
CLI_CASES = {("afsmc-fixed", "kx"), ("afsmc-fixed", "gauss_table"), ("afsmc-fixed", "w_der"),
             ("afsmc-force-fixed", "il_c_kf"), ("afsmc-force-fixed", "il_fd_max"),
             ("afsmc-force-fixed", "il_trim_w_der"), ("afsmc-eq-fixed", "il_eq_k_rel"), ("afsmc-eq-fixed", "il_eq_on")}


@pytest.fixture(scope="module", autouse=True)
def memo_build_tables():
    """The checker rebuilds the tables for every file it checks (0.3 s each, ~1000 checks here):
    memoise build_tables and build_force_tables on their arguments. They are only read; their own
    tests are elsewhere."""
    import firmware_model.fixed.force_tables as FT
    import firmware_model.fixed.tables as T

    real, real_force, memo = T.build_tables, FT.build_force_tables, {}

    def tkey(table):
        return None if table is None else repr(sorted(table.signals.items()))

    def cached(gains=None, config=None, table=None):
        key = ("outer", gains, config, tkey(table))
        if key not in memo:
            memo[key] = real(gains, config, table)
        return memo[key]

    def cached_force(gains=None, config=None, inner_config=None, inner_gains=None, memory_len=64, table=None):
        assert inner_gains is None
        key = ("force", gains, config, inner_config, memory_len, tkey(table))
        if key not in memo:
            memo[key] = real_force(gains, config, inner_config, inner_gains, memory_len, table)
        return memo[key]

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(T, "build_tables", cached)
        mp.setattr(FT, "build_force_tables", cached_force)
        yield


@pytest.fixture(scope="module")
def docs():
    from test_table_spec import _inner_case

    g, ic, _, n = _inner_case("other")
    ge, ice, _, ne = _inner_case("eq")  # gains/afsmc_eq.json: no stage-E table is zero
    out = {}
    for controller, d in (("afsmc-fixed", build_document(paper_table_iv())[0]),
                          ("afsmc-force-fixed", build_document(g, controller="afsmc-force-fixed", inner_config=ic,
                                                               trim_memory_len=n)[0]),
                          ("afsmc-eq-fixed", build_document(ge, controller="afsmc-eq-fixed", inner_config=ice,
                                                            trim_memory_len=ne)[0])):
        assert check_document(d, rebuild=True) == []
        out[controller] = json.loads(json.dumps(d))  # as read from a file
    assert out["afsmc-force-fixed"]["payload"]["table_order"] == FORCE_NAMES
    assert set(EQ_TABLES) <= set(out["afsmc-eq-fixed"]["payload"]["table_order"])
    return out


def canonical_crc(d) -> str:
    body = {k: v for k, v in d.items() if k != "crc32"}
    return f"0x{zlib.crc32(json.dumps(body, sort_keys=True, separators=(',', ':'), ensure_ascii=True).encode('ascii')):08x}"


def sign_json(d):
    d["crc32"] = canonical_crc(d)
    return d


def sign_data(d):
    p = d["payload"]
    crc = 0
    for n in p["table_order"]:
        for v in np.asarray(p["tables"][n]["raw"], dtype=np.int64).ravel():
            crc = zlib.crc32(int(v).to_bytes(8, "little", signed=True), crc)
    p["data_crc32"] = crc
    return d


def target(d, name):
    """(index tuple, raw) of the table's largest-magnitude element."""
    a = np.asarray(d["payload"]["tables"][name]["raw"], dtype=np.int64)
    idx = np.unravel_index(int(np.argmax(np.abs(a))), a.shape)
    return tuple(int(i) for i in idx), int(a[idx])


def set_raw(d, name, idx, raw, view=True):
    t = d["payload"]["tables"][name]
    node_r, node_v = t["raw"], t["value"]
    for i in idx[:-1]:
        node_r, node_v = node_r[i], node_v[i]
    node_r[idx[-1]] = raw
    if view:
        node_v[idx[-1]] = raw * 2.0 ** -t["frac_bits"]
    return d


def lsb_change(d, name):
    t = d["payload"]["tables"][name]
    idx, r = target(d, name)
    hi = (1 << (t["total_bits"] - t["signed"])) - 1
    return idx, r + 1 if r < hi else r - 1


def bit_flip(d, name, bit):
    """The element's stored word (total_bits, two's complement if signed) with one bit flipped."""
    t = d["payload"]["tables"][name]
    idx, r = target(d, name)
    n = t["total_bits"]
    w = (r & ((1 << n) - 1)) ^ (1 << bit)
    if t["signed"] and w >> (n - 1):
        w -= 1 << n
    return idx, w


def refused(d, tmp_path, words, rebuild=False, capsys=None):
    problems = check_document(d, rebuild=rebuild)
    assert problems and words in problems[0], problems
    if capsys is not None:  # the command line: exit 1 and one line naming the problem
        path = tmp_path / "afsmc_tables.json"
        path.write_text(json.dumps(d, indent=1))
        assert main(["gains", "check", str(path)] + (["--rebuild"] if rebuild else [])) == 1
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and words in err, err
        with pytest.raises(TableCheckError):
            load_firmware_tables(path, rebuild=rebuild)


@pytest.mark.parametrize("controller, name", CASES)
def test_one_lsb_and_bit_flips_are_refused(docs, controller, name, tmp_path, capsys):
    doc = docs[controller]
    cli = capsys if (controller, name) in CLI_CASES else None  # the CLI path on a few
    t = doc["payload"]["tables"][name]
    idx, r = target(doc, name)
    assert r != 0, name
    changes = {"lsb": lsb_change(doc, name)[1], "bit0": bit_flip(doc, name, 0)[1],
               "top bit": bit_flip(doc, name, t["total_bits"] - 1)[1]}
    for what, raw in changes.items():
        assert raw != r
        # CRC left
        refused(set_raw(copy.deepcopy(doc), name, idx, raw), tmp_path, "CRC mismatch", capsys=cli)
        # the JSON re-signed, the data CRC (the firmware's boot check) not
        bad = sign_json(set_raw(copy.deepcopy(doc), name, idx, raw))
        refused(bad, tmp_path, "data_crc32", capsys=cli)
        # fully forged: consistent view and both CRCs; only the rebuild sees it
        forged = sign_json(sign_data(set_raw(copy.deepcopy(doc), name, idx, raw)))
        if what == "lsb":  # every flipped word is a valid word: without the rebuild the file checks
            assert check_document(forged) == []
        refused(forged, tmp_path, f"table '{name}': raw[", rebuild=True, capsys=cli)
    # one LSB with the float view left as it was, re-signed: the value check
    stale = sign_json(sign_data(set_raw(copy.deepcopy(doc), name, idx, changes["lsb"], view=False)))
    refused(stale, tmp_path, "value (the float view)", capsys=cli)


@pytest.mark.parametrize("controller, name", CASES)
def test_a_bit_flip_in_the_file_bytes_is_refused(docs, controller, name, tmp_path):
    """Bit 0 of the last digit of the table's largest integer, in the file as written (a digit
    stays a digit: the JSON parses, so the CRC has to catch it)."""
    doc = docs[controller]
    idx, r = target(doc, name)
    marker = "\"@@TARGET@@\""
    probe = set_raw(copy.deepcopy(doc), name, idx, "@@TARGET@@", view=False)
    text, ptext = json.dumps(doc, indent=1), json.dumps(probe, indent=1)
    at = ptext.index(marker)
    assert text[:at] == ptext[:at] and text[at:at + len(str(r))] == str(r)
    last = at + len(str(r)) - 1
    flipped = text[:last] + chr(ord(text[last]) ^ 1) + text[last + 1:]
    path = tmp_path / "afsmc_tables.json"
    path.write_text(flipped)
    d = json.loads(flipped)
    got = np.asarray(d["payload"]["tables"][name]["raw"], dtype=np.int64)[idx]
    assert abs(abs(int(got)) - abs(r)) == 1  # one integer, one unit
    with pytest.raises(TableCheckError, match="CRC mismatch"):
        load_firmware_tables(path)
    assert main(["gains", "check", str(path)]) == 1


def test_relative_change_is_below_one_percent_on_most_tables(docs):
    """So a checker comparing with a 1 % tolerance would let the one-LSB forgeries through."""
    small = [n for n in NAMES if abs(target(docs["afsmc-fixed"], n)[1]) > 100]
    assert len(small) >= 20, small  # measured: all but inv_w (raw 4)
    big = [n for n in FORCE_NAMES if abs(target(docs["afsmc-force-fixed"], n)[1]) > 100]
    assert sorted(set(FORCE_NAMES) - set(big)) == ["inv_w"]  # measured: every inner-loop table
    eq = [n for n in EQ_TABLES if abs(target(docs["afsmc-eq-fixed"], n)[1]) > 100]
    assert sorted(set(EQ_TABLES) - set(eq)) == ["il_eq_on"]  # measured: all but the flag (raw 1)
