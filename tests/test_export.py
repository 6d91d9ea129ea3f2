"""Firmware gain tables (firmware_model/export.py, `afsmc gains export|check`).

Independent references: gcc compiles the header and a C program prints every element and its own
bitwise CRC-32; memh files are re-parsed here (and read by Icarus `$readmemh` when installed); the
JSON CRC is recomputed with zlib.crc32 over a canonical JSON written out here, not by the module.
"""

from __future__ import annotations

import copy
import json
import re
import shutil
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest

from firmware_model.config import ControllerConfig
from afsmc_common import ConfigError
from firmware_model.export import TableCheckError, export_gain_file, load_firmware_tables
from firmware_model.fixed.formats import DEFAULT_TABLE, load_table
from firmware_model.fixed.tables import build_tables
from firmware_model.gains import load_gains
from afsmc_cli.main import main

ROOT = Path(__file__).resolve().parents[1]
GAINS = ROOT / "gains" / "paper_table_iv.json"


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("fw")
    assert main(["gains", "export", "--gains", str(GAINS), "--out", str(out)]) == 0
    doc = json.loads((out / "afsmc_tables.json").read_text())
    return out, doc


@pytest.fixture(scope="module")
def reference():
    return [(n, f, np.asarray(a, dtype=np.int64)) for n, f, a in build_tables(load_gains(GAINS)).items()]


def ident(name):
    return "AFSMC_" + name.upper()


def flat_raw(doc, name):
    return np.asarray(doc["payload"]["tables"][name]["raw"], dtype=np.int64).ravel()


def canonical_crc(doc) -> str:
    body = {k: v for k, v in doc.items() if k != "crc32"}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    return f"0x{zlib.crc32(text.encode('ascii')):08x}"


def resign(doc):
    """Re-compute both CRCs after an edit, as a careless tool would (so the CRC check passes and the
    content checks must catch the edit)."""
    p = doc["payload"]
    crc = 0
    for n in p["table_order"]:
        for v in flat_raw(doc, n):
            crc = zlib.crc32(int(v).to_bytes(8, "little", signed=True), crc)
    p["data_crc32"] = crc
    doc["crc32"] = canonical_crc(doc)
    return doc


# ---- round trip and CRC ---------------------------------------------------------------------------

def test_round_trip_equals_build_tables(exported, reference):
    out, doc = exported
    loaded = load_firmware_tables(out / "afsmc_tables.json")
    assert list(loaded.arrays) == [n for n, _, _ in reference]
    table = load_table()
    for name, fmt, a in reference:
        assert loaded.arrays[name].dtype == np.int64
        np.testing.assert_array_equal(loaded.arrays[name], a, err_msg=name)
        assert loaded.formats[name] == fmt == table[fmt.name]
        t = doc["payload"]["tables"][name]
        assert (t["signed"], t["int_bits"], t["frac_bits"], t["total_bits"]) == (
            int(fmt.signed), fmt.int_bits, fmt.frac_bits, fmt.total_bits)
        np.testing.assert_array_equal(np.asarray(t["value"]), a * 2.0 ** -fmt.frac_bits)
    assert loaded.arrays["w_int"].shape == (4, ControllerConfig().memory_len)


def test_provenance_and_config(exported):
    _, doc = exported
    p = doc["payload"]
    assert (doc["schema"], doc["schema_version"]) == ("afsmc-firmware-tables", 1)
    import hashlib
    assert p["source"]["gain_file"] == GAINS.name
    assert p["source"]["sha256"] == hashlib.sha256(GAINS.read_bytes()).hexdigest()
    assert p["source"]["corners"] == load_gains(GAINS).to_dict()["corners"]
    assert p["format_table"]["sha256"] == hashlib.sha256(Path(DEFAULT_TABLE).read_bytes()).hexdigest()
    assert p["config"]["memory_len"] == 256 and p["config"]["h_s"] == 1e-3
    assert re.fullmatch(r"\d+\.\d+\.\d+\+fm\.[0-9a-f]{12}", p["code_version"])


def test_crc_is_zlib_over_canonical_json(exported):
    _, doc = exported
    assert re.fullmatch(r"0x[0-9a-f]{8}", doc["crc32"])
    assert doc["crc32"] == canonical_crc(doc)
    assert resign(copy.deepcopy(doc))["payload"]["data_crc32"] == doc["payload"]["data_crc32"]
    # the documented canonical form, byte for byte
    from firmware_model.export import canonical_bytes
    assert canonical_bytes({"b": [1, -2], "a": {"y": 0.001, "x": "\u00e9"}}) == \
        b'{"a":{"x":"\\u00e9","y":0.001},"b":[1,-2]}'


# ---- C header --------------------------------------------------------------------------------------

C_CRC = r"""
static uint32_t crc = 0xFFFFFFFFu;
static void crc_i64(int64_t v) {
    uint64_t u = (uint64_t)v;
    int k, b;
    for (k = 0; k < 8; k++) {
        crc ^= (uint32_t)((u >> (8 * k)) & 0xFFu);
        for (b = 0; b < 8; b++) crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
    }
}
"""


@pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not installed")
def test_c_header_compiles_and_holds_the_json_values(exported, tmp_path):
    check_c_header(*exported, tmp_path)


def check_c_header(out, doc, tmp_path):
    """gcc compiles the export's header strictly; a C program prints every element, its formats and
    its own bitwise CRC-32: all equal the JSON (also used by test_export_force.py)."""
    p = doc["payload"]
    version2 = "controller" in p  # versions 2 and 3 have the trim's L instead of the legacy memory_len
    mem_name, mem = (("AFSMC_TRIM_MEMORY_LEN", p["build"]["trim_memory_len"]) if version2
                     else ("AFSMC_MEMORY_LEN", p["config"]["memory_len"]))
    body = []
    for name in p["table_order"]:
        n, t = ident(name), p["tables"][name]
        first = f"{n.lower()}[0][0]" if len(t["shape"]) == 2 else f"{n.lower()}[0]"
        body.append(f"""    {{ const {_ctype(t)} *q = &{first}; int i;
      if (sizeof({n.lower()}) / sizeof({first}) != {n}_LEN) return 1;
      printf("fmt {name} %d %d %d %d %d %d\\n", {n}_SIGNED, {n}_INT_BITS, {n}_FRAC_BITS, {n}_TOTAL_BITS,
             {n}_LEN, (int)(8 * sizeof({first})));
      for (i = 0; i < {n}_LEN; i++) {{ printf("v {name} %d %lld\\n", i, (long long)q[i]); crc_i64(q[i]); }} }}""")
    prog = ("#include <stdio.h>\n#include <inttypes.h>\n#include \"afsmc_tables.h\"\n" + C_CRC
            + "int main(void) {\n" + "\n".join(body)
            + '\n    printf("crc %08lx %08lx %08lx %d %d\\n", (unsigned long)(crc ^ 0xFFFFFFFFu),'
              ' (unsigned long)AFSMC_TABLES_DATA_CRC32, (unsigned long)AFSMC_TABLES_CRC32,'
              f' AFSMC_TABLES_SCHEMA_VERSION, {mem_name});\n    return 0;\n}}\n')
    src = tmp_path / "dump.c"
    src.write_text(prog)
    exe = tmp_path / "dump"
    flags = ["-Wall", "-Werror", "-Wextra", "-Wconversion", "-pedantic", "-std=c99", f"-I{out}"]
    r = subprocess.run(["gcc", *flags, str(src), "-o", str(exe)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    # a unit that includes the header and uses nothing must not warn either
    empty = tmp_path / "empty.c"
    empty.write_text('#include "afsmc_tables.h"\nint main(void) { return 0; }\n')
    r = subprocess.run(["gcc", *flags, "-c", str(empty), "-o", str(tmp_path / "empty.o")],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr

    lines = subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout.splitlines()
    values, fmts = {}, {}
    for line in lines:
        w = line.split()
        if w[0] == "v":
            values.setdefault(w[1], []).append((int(w[2]), int(w[3])))
        elif w[0] == "fmt":
            fmts[w[1]] = [int(x) for x in w[2:]]
    assert list(values) == p["table_order"]
    for name in p["table_order"]:
        t = p["tables"][name]
        got = values[name]
        assert [i for i, _ in got] == list(range(len(got)))
        np.testing.assert_array_equal(np.array([v for _, v in got], dtype=np.int64), flat_raw(doc, name),
                                      err_msg=name)
        signed, ib, fb, tb, n, ctype_bits = fmts[name]
        assert [signed, ib, fb, tb, n] == [t["signed"], t["int_bits"], t["frac_bits"], t["total_bits"],
                                           int(np.prod(t["shape"]))]
        assert tb + (1 - signed) <= ctype_bits  # the C type holds every raw of the format
        assert ctype_bits == 16 or tb + (1 - signed) > ctype_bits // 2  # and is the narrowest one
    crc_c, data_crc, json_crc, version, mem_c = lines[-1].split()[1:]
    assert int(crc_c, 16) == int(data_crc, 16) == p["data_crc32"]
    assert f"0x{json_crc}" == doc["crc32"]
    version_of = {None: 1, "afsmc-force-fixed": 2, "afsmc-eq-fixed": 3}  # docs/firmware_tables.md
    assert int(version) == doc["schema_version"] == version_of[p.get("controller")] and int(mem_c) == mem
    assert any((flat_raw(doc, n) < 0).any() for n in p["table_order"])  # negative values exercised


def _ctype(t):
    need = t["total_bits"] + (0 if t["signed"] else 1)
    return next(f"int{b}_t" for b in (16, 32, 64) if need <= b)


# ---- memh ------------------------------------------------------------------------------------------

def parse_memh(path: Path, width: int, signed: bool) -> np.ndarray:
    words = []
    for line in path.read_text().splitlines():
        if line.startswith("//"):
            continue
        assert re.fullmatch(r"[0-9a-f]+", line), line
        assert len(line) == (width + 3) // 4, line
        u = int(line, 16)
        assert u < (1 << width)
        words.append(u - (1 << width) if signed and u >> (width - 1) else u)
    return np.array(words, dtype=np.int64)


def test_memh_files_hold_the_json_integers(exported):
    check_memh(*exported)


def check_memh(out, doc):
    p = doc["payload"]
    vh = (out / "afsmc_tables.vh").read_text()
    params = {m[0]: int(m[1]) for m in re.findall(r"localparam integer (\w+) = (-?\d+);", vh)}
    negatives = 0
    for name in p["table_order"]:
        t = p["tables"][name]
        path = out / f"afsmc_{name}.memh"
        assert path.read_text().startswith("// afsmc firmware table")
        got = parse_memh(path, t["total_bits"], bool(t["signed"]))
        np.testing.assert_array_equal(got, flat_raw(doc, name), err_msg=name)
        negatives += int((got < 0).sum())
        n = ident(name)
        assert params[f"{n}_DEPTH"] == got.size and params[f"{n}_WIDTH"] == t["total_bits"]
        assert (params[f"{n}_SIGNED"], params[f"{n}_INT_BITS"], params[f"{n}_FRAC_BITS"]) == (
            t["signed"], t["int_bits"], t["frac_bits"])
    assert negatives > 0
    assert f"32'h{doc['crc32'][2:]}" in vh


@pytest.mark.skipif(shutil.which("iverilog") is None, reason="iverilog not installed")
def test_readmemh_in_icarus(exported, tmp_path):
    check_readmemh_in_icarus(*exported, tmp_path)


def check_readmemh_in_icarus(out, doc, tmp_path):
    p = doc["payload"]
    decl = []
    for name in p["table_order"]:
        n = ident(name)
        s = f"$signed(m_{name}[i_{name}])" if p["tables"][name]["signed"] else f"m_{name}[i_{name}]"
        decl.append(f"  reg [{n}_WIDTH-1:0] m_{name} [0:{n}_DEPTH-1];\n  integer i_{name};\n"
                    f"  initial begin $readmemh(\"{out}/afsmc_{name}.memh\", m_{name});\n"
                    f"    for (i_{name} = 0; i_{name} < {n}_DEPTH; i_{name} = i_{name} + 1) "
                    f"$display(\"{name} %0d\", {s}); end")
    tb = tmp_path / "tb.v"
    tb.write_text("module tb;\n  `include \"afsmc_tables.vh\"\n" + "\n".join(decl) + "\nendmodule\n")
    exe = tmp_path / "tb.vvp"
    r = subprocess.run(["iverilog", "-g2005", f"-I{out}", "-o", str(exe), str(tb)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    r = subprocess.run(["vvp", "-n", str(exe)], capture_output=True, text=True)
    assert r.returncode == 0 and "WARNING" not in r.stdout + r.stderr, r.stdout + r.stderr
    got = {}
    for line in r.stdout.splitlines():
        name, v = line.split()
        got.setdefault(name, []).append(int(v))
    for name in p["table_order"]:
        np.testing.assert_array_equal(np.array(got[name], dtype=np.int64), flat_raw(doc, name), err_msg=name)


# ---- check: accepted, tampered, mismatched ---------------------------------------------------------

def test_check_accepts_the_export(exported, capsys):
    out, _ = exported
    assert main(["gains", "check", str(out / "afsmc_tables.json"), "--rebuild"]) == 0
    assert "OK" in capsys.readouterr().out


def _tamper_integer(doc):
    doc["payload"]["tables"]["w_der"]["raw"][2][100] += 1
    return doc


def _forge_integer(doc):
    """Change one integer and its float view consistently (a forgery only a rebuild can see)."""
    t = _tamper_integer(doc)["payload"]["tables"]["w_der"]
    t["value"][2][100] = t["raw"][2][100] * 2.0 ** -t["frac_bits"]
    return doc


def _set(path, value):
    def edit(doc):
        node = doc
        for k in path[:-1]:
            node = node[k]
        node[path[-1]] = value
        return doc
    return edit


def _truncate_w_int(doc):
    t = doc["payload"]["tables"]["w_int"]
    t["raw"] = [row[:-1] for row in t["raw"]]
    t["value"] = [row[:-1] for row in t["value"]]
    t["shape"] = [4, len(t["raw"][0])]
    return doc


def _raw_beyond_format(doc):
    t = doc["payload"]["tables"]["clip"]
    t["raw"] = [1 << 15]
    t["value"] = [2.0]
    return doc


def _drop_table(doc):
    p = doc["payload"]
    p["table_order"].remove("kd")
    del p["tables"]["kd"]
    return doc


CASES = {
    # edit, re-sign the CRC?, expected words in the one-line error
    "one integer changed, CRC left": (_tamper_integer, False, "CRC mismatch"),
    "float view changed, CRC left": (_set(["payload", "tables", "kp", "value", 0], 1.0), False, "CRC mismatch"),
    "crc field malformed": (_set(["crc32"], "d5f72337"), False, "crc32"),
    "schema version": (_set(["schema_version"], 4), True, "schema_version is 4, this code reads versions 1 (afsmc-fixed), 2"),
    "version 1 relabelled 2": (_set(["schema_version"], 2), True, "payload: missing ['controller', 'inner_config'] (schema version 2)"),
    "schema name": (_set(["schema"], "afsmc-gains/1"), True, "schema is 'afsmc-gains/1'"),
    "frac bits changed": (_set(["payload", "tables", "kp", "frac_bits"], 14), True, "'kp': format 'kp' frac_bits"),
    "format name changed": (_set(["payload", "tables", "clip", "format"], "e"), True, "'clip': format 'e'"),
    "one integer changed, float view not": (_tamper_integer, True, "'w_der': value (the float view)"),
    "one integer forged, CRC re-signed": (_forge_integer, True, "'w_der': raw[612]"),
    "array length": (_truncate_w_int, True, "'w_int': length [4, 255], expected [4, 256]"),
    "value outside format": (_raw_beyond_format, True, "raw[0] = 32768 is outside s1.14"),
    "table missing": (_drop_table, True, "missing ['kd']"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_check_rejects(exported, tmp_path, capsys, case):
    edit, sign, words = CASES[case]
    out, doc = exported
    bad = edit(copy.deepcopy(doc))
    if sign:
        resign(bad)
    path = tmp_path / "afsmc_tables.json"
    path.write_text(json.dumps(bad))
    rebuild = case == "one integer forged, CRC re-signed"  # only a rebuild can tell a re-signed edit
    assert main(["gains", "check", str(path)] + (["--rebuild"] if rebuild else [])) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert words in err and str(path) in err, err
    with pytest.raises(TableCheckError, match=re.escape(words)):
        load_firmware_tables(path, rebuild=rebuild)


def test_check_against_a_different_format_table(exported, tmp_path, capsys):
    out, _ = exported
    toml = tmp_path / "formats.toml"
    toml.write_text(Path(DEFAULT_TABLE).read_text().replace('[signals.kd]\nq = "u9.8"', '[signals.kd]\nq = "u9.7"'))
    assert main(["gains", "check", str(out / "afsmc_tables.json"), "--formats", str(toml)]) == 1
    err = capsys.readouterr().err
    assert "'kd': format 'kd' frac_bits is 8, the format table says 7 (u9.7)" in err, err


def test_check_missing_file_is_a_usage_error(tmp_path, capsys):
    assert main(["gains", "check", str(tmp_path / "nope.json")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "does not exist" in err


# ---- export errors and options ---------------------------------------------------------------------

def _gain_file(tmp_path, **changes):
    data = json.loads(GAINS.read_text())
    for corner, (key, value) in changes.items():
        data["corners"][corner][key] = value
    path = tmp_path / "g.json"
    path.write_text(json.dumps(data))
    return path


def test_export_rejects_out_of_range_gain_in_one_line(tmp_path):
    path = _gain_file(tmp_path, RR=("Kp", 600.0))
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "afsmc_cli.main", "gains", "export", "--gains", str(path), "--out", str(out)],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr, r.stderr
    assert "corner RR" in r.stderr and "'Kp'" in r.stderr and "600" in r.stderr, r.stderr
    assert not out.exists()


def test_export_names_gain_whose_constant_does_not_fit_the_formats(tmp_path):
    base = Path(DEFAULT_TABLE).read_text()
    # Kp 339 (FL) does not fit u7.15 (<= 128): the constant's message is mapped back to the gain
    t1 = tmp_path / "kp.toml"
    t1.write_text(base.replace('[signals.kp]\nq = "u9.15"', '[signals.kp]\nq = "u7.15"'))
    with pytest.raises(ConfigError, match=r"corner FL: gain 'Kp'"):
        export_gain_file(GAINS, tmp_path / "o1", ControllerConfig(memory_len=16), t1)
    # w_der s9.14 holds |w| < 512 = h^-eta for eta < 0.903: only FL (eta 0.97) fails, in the GL builder,
    # whose message names neither; the exporter isolates corner and gain
    t2 = tmp_path / "wder.toml"
    t2.write_text(base.replace('[signals.w_der]\nq = "s10.13"', '[signals.w_der]\nq = "s9.14"'))
    with pytest.raises(ConfigError, match=r"corner FL: gain 'eta' = 0\.97"):
        export_gain_file(GAINS, tmp_path / "o2", ControllerConfig(memory_len=16), t2)


def test_export_settings_and_smc_refused(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["gains", "export", "--gains", str(GAINS), "--out", str(out), "--set", "memory_len=32"]) == 0
    loaded = load_firmware_tables(out / "afsmc_tables.json", rebuild=True)
    assert loaded.arrays["w_int"].shape == loaded.arrays["w_der"].shape == (4, 32)
    assert "#define AFSMC_W_INT_COLS 32" in (out / "afsmc_tables.h").read_text()
    assert main(["gains", "check", str(out / "afsmc_tables.json")]) == 0
    capsys.readouterr()
    assert main(["gains", "export", "--gains", str(GAINS), "--out", str(out), "--set", "bogus=1"]) == 2
    assert "unknown controller setting 'bogus'" in capsys.readouterr().err
    assert main(["gains", "export", "--gains", str(GAINS), "--out", str(out), "--set", "memory_len=0"]) == 2
    assert "memory_len" in capsys.readouterr().err
    # --force: past the folder check (out holds the export above), to the refusal of SMC gains
    assert main(["gains", "export", "--gains", str(ROOT / "gains" / "smc_default.json"), "--out", str(out),
                 "--force"]) == 2
    assert "AFSMC" in capsys.readouterr().err
    assert load_firmware_tables(out / "afsmc_tables.json", rebuild=True).arrays["w_int"].shape == (4, 32)  # kept
