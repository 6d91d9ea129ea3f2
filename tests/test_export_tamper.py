"""Tamper tests of the firmware gain-table file, table by table (`afsmc gains check`).

For every one of the 25 tables, on its largest-magnitude element (where a one-LSB change is the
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

from firmware_model.export import TableCheckError, build_document, load_firmware_tables
from firmware_model.export.checker import check_document
from firmware_model.fixed.tables import build_tables
from firmware_model.gains import paper_table_iv
from afsmc_cli.main import main

NAMES = [n for n, _, _ in build_tables(paper_table_iv()).items()]


@pytest.fixture(scope="module", autouse=True)
def memo_build_tables():
    """The checker rebuilds the tables for every file it checks (0.3 s each, ~200 checks here):
    memoise build_tables on its arguments. It is only read; its own tests are elsewhere."""
    import firmware_model.fixed.tables as T

    real, memo = T.build_tables, {}

    def cached(gains=None, config=None, table=None):
        key = (gains, config, None if table is None else repr(sorted(table.signals.items())))
        if key not in memo:
            memo[key] = real(gains, config, table)
        return memo[key]

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(T, "build_tables", cached)
        yield


@pytest.fixture(scope="module")
def doc():
    d, _ = build_document(paper_table_iv())
    assert check_document(d, rebuild=True) == []
    return json.loads(json.dumps(d))  # as read from a file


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


@pytest.mark.parametrize("name", NAMES)
def test_one_lsb_and_bit_flips_are_refused(doc, name, tmp_path, capsys):
    cli = capsys if name in ("kx", "gauss_table", "w_der") else None  # the CLI path on a few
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


@pytest.mark.parametrize("name", NAMES)
def test_a_bit_flip_in_the_file_bytes_is_refused(doc, name, tmp_path):
    """Bit 0 of the last digit of the table's largest integer, in the file as written (a digit
    stays a digit: the JSON parses, so the CRC has to catch it)."""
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


def test_relative_change_is_below_one_percent_on_most_tables(doc):
    """So a checker comparing with a 1 % tolerance would let the one-LSB forgeries through."""
    small = [n for n in NAMES if abs(target(doc, n)[1]) > 100]
    assert len(small) >= 20, small  # measured: all but inv_w (raw 4)
