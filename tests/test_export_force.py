"""Gain tables of the inner force loop (`afsmc gains export --controller afsmc-force-fixed`, schema 2).

Independent references: the integer kernel itself (`fixed_force_step` run on the arrays assembled
from the file alone, against the same kernel on build_force_tables' arrays, every output and
internal signal every sample); gcc, a memh parser and Icarus (test_export.py's helpers) for the
header and the ROM files; the spec values of the constants are checked in test_table_spec.py.
"""

from __future__ import annotations

import copy
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from afsmc_cli.main import main
from firmware_model import export
from firmware_model.export import TableCheckError, check_document, load_firmware_tables
from firmware_model.fixed.force_tables import FULL_RAW_MAX, build_force_tables
from firmware_model.force_loop import InnerLoopConfig
from firmware_model.gains import GAINS_DIR, load_gains

import test_export as tx
from test_table_spec import OTHER_INNER, OTHER_SPEC, INNER_SPEC

FORCE = GAINS_DIR / "afsmc_force.json"  # the registry's default gain file for afsmc-force(-fixed)
#: the other set of test_table_spec as --set options (the non-nominal InnerLoopConfig) and its L
OTHER_SETS = [f"inner.{k}={v}" for k, v in OTHER_SPEC.items() if v != INNER_SPEC[k]] + ["trim_memory_len=48"]


def _other_gain_file(tmp_path) -> Path:
    data = json.loads((GAINS_DIR / "paper_table_iv.json").read_text())
    data["schema"] = "afsmc-gains/2"
    data["inner"] = dict(zip(("FL", "FR", "RR", "RL"), OTHER_INNER))
    p = tmp_path / "other.json"
    p.write_text(json.dumps(data))
    return p


@pytest.fixture(scope="module")
def exports(tmp_path_factory):
    """{case: (folder, document)} of the two CLI exports: the default gain file, and the other set
    (per-corner inner gains with the trim on, a non-nominal inner config, L = 48)."""
    root = tmp_path_factory.mktemp("fwf")
    out = {}
    for case, gfile, sets in (("default", FORCE, []), ("other", _other_gain_file(root), OTHER_SETS)):
        d = root / case
        argv = ["gains", "export", "--gains", str(gfile), "--controller", "afsmc-force-fixed", "--out", str(d)]
        assert main(argv + [a for s in sets for a in ("--set", s)]) == 0
        out[case] = d, json.loads((d / "afsmc_tables.json").read_text())
    return out


def _built(doc):
    """build_force_tables for what the document records (not read from the file's integers)."""
    p = doc["payload"]
    g = load_gains(FORCE) if p["source"]["gain_file"] == FORCE.name else None
    if g is None:
        from firmware_model.gains import GainSet
        g = GainSet.from_dict({"schema": "afsmc-gains/2", "controller": "afsmc", "corners": p["source"]["corners"],
                               "inner": p["source"]["inner"]})
    ic = InnerLoopConfig(**p["inner_config"])
    return build_force_tables(g, inner_config=ic, memory_len=p["build"]["trim_memory_len"])


# ---- what the export holds ---------------------------------------------------------------------------

@pytest.mark.parametrize("case", ["default", "other"])
def test_export_holds_every_inner_constant_by_name(exports, case, capsys):
    out, doc = exports[case]
    p = doc["payload"]
    assert (doc["schema_version"], p["controller"]) == (2, "afsmc-force-fixed")
    assert p["source"]["inner_loop_in_tables"] is True and p["source"]["inner_from"] == "gain file"
    ft = _built(doc)
    inner = [(export.INNER_PREFIX + n, f, a) for n, f, a in ft.items()]
    outer = {n: (f, a) for n, f, a in ft.outer.items()}
    assert p["table_order"] == list(export.FORCE_OUTER_TABLES) + [n for n, _, _ in inner]
    assert len(inner) == 34  # 10 per-corner, 22 global constants and limits, 2 trim weight tables
    for name, fmt, a in inner + [(n, *outer[n]) for n in export.FORCE_OUTER_TABLES]:
        t = p["tables"][name]
        assert t["format"] == fmt.name and t["shape"] == list(a.shape), name
        np.testing.assert_array_equal(np.asarray(t["raw"], dtype=np.int64), a, err_msg=name)
    assert p["tables"]["il_trim_w_int"]["shape"] == [4, p["build"]["trim_memory_len"]]
    assert p["inner_config"] == {k: getattr(ft.inner_config, k) for k in p["inner_config"]}
    if case == "other":
        assert p["build"]["trim_memory_len"] == 48 and p["inner_config"]["kff_max"] == 1.4
        assert p["source"]["inner"]["RR"]["Kp"] == 400.0
    assert main(["gains", "check", str(out / "afsmc_tables.json"), "--rebuild", "--files"]) == 0
    got = capsys.readouterr().out
    assert "afsmc-firmware-tables/2 afsmc-force-fixed" in got and f"{len(p['table_order']) + 2} header/memh" in got


@pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not installed")
def test_force_c_header_compiles_and_holds_the_json_values(exports, tmp_path):
    out, doc = exports["other"]
    tx.check_c_header(out, doc, tmp_path)
    h = (out / "afsmc_tables.h").read_text()
    assert '#define AFSMC_TABLES_CONTROLLER "afsmc-force-fixed"' in h and "#define AFSMC_TRIM_MEMORY_LEN 48" in h
    assert "AFSMC_MEMORY_LEN" not in h  # the legacy GL weights are not in this export


def test_force_memh_files_hold_the_json_integers(exports):
    tx.check_memh(*exports["other"])


@pytest.mark.skipif(shutil.which("iverilog") is None, reason="iverilog not installed")
def test_force_readmemh_in_icarus(exports, tmp_path):
    tx.check_readmemh_in_icarus(*exports["default"], tmp_path)


# ---- round trip: the kernel on the loaded tables -----------------------------------------------------

def _run(arrays, frames):
    """fixed_force_step over raw frames (N, 4, 7) from power-on; per sample (u, internals, fint,
    fstate, status) copies."""
    from firmware_model.fixed.force_loop import N_STATE, fixed_force_step
    from firmware_model.fixed.force_tables import N_FI, N_FS, N_FSTATUS
    from firmware_model.fixed.tables import N_INT

    a = arrays
    L = a["tw_int"].shape[1]
    state, internals = np.zeros((4, N_STATE), np.int64), np.zeros((4, N_INT), np.int64)
    fstate, thist, tpos = np.zeros((4, N_FS), np.int64), np.zeros((4, L), np.int64), np.zeros(1, np.int64)
    fint, status, u = np.zeros((4, N_FI), np.int64), np.zeros(N_FSTATUS, np.int64), np.zeros(4, np.int64)
    sfull = np.zeros((4, 7), np.int64)
    out = []
    for raw in frames:
        sfull[...] = raw
        fixed_force_step(sfull, a["fc"], a["kc"], a["pc"], a["gauss"], a["seed"], state, internals, a["ffc"],
                         a["fkc"], a["fpc"], a["tw_int"], a["tw_der"], fstate, thist, tpos, fint, u, status)
        out.append((u.copy(), internals.copy(), fint.copy(), fstate.copy(), status.copy()))
    return out


def _built_arrays(ft):
    o = ft.outer
    return {"fc": o.fc, "kc": o.kc, "pc": o.pc, "gauss": o.gauss, "seed": o.seed, "ffc": ft.ffc, "fkc": ft.fkc,
            "fpc": ft.fpc, "tw_int": ft.tw_int, "tw_der": ft.tw_der}


_PHYS = np.array([60000, 150000, 60000, 150000, 150000, 500000, 900000])  # physical raw scale per column


def _segment(seed: int, kind: int, n: int = 40) -> np.ndarray:
    """n raw (4, 7) frames: 0 small, 1 physical noise, 2 past the frame range (every clamp and the
    valve saturate), 3 smooth sines (the kff adaptation runs)."""
    rng = np.random.default_rng(seed)
    if kind == 3:
        t = np.arange(n)[:, None, None]
        amp = rng.uniform(0.05, 1.0, (1, 4, 7)) * _PHYS
        return np.round(amp * np.sin(rng.uniform(0.01, 0.3, (1, 4, 7)) * t + rng.uniform(0, 6.3, (1, 4, 7)))
                        ).astype(np.int64)
    m = {0: _PHYS // 100, 1: _PHYS, 2: np.array(FULL_RAW_MAX)}[kind]
    return rng.integers(-m, m + 1, size=(n, 4, 7))


@pytest.fixture(scope="module")
def loaded(exports):
    """{case: (kernel arrays from the file, build_force_tables' arrays)}"""
    out = {}
    for case, (d, doc) in exports.items():
        lt = load_firmware_tables(d / "afsmc_tables.json", rebuild=True)
        out[case] = lt.kernel_arrays(), _built_arrays(_built(doc))
    return out


def test_loaded_arrays_are_the_built_ones_where_the_kernel_reads_them(loaded):
    from firmware_model.fixed import tables as T

    for case, (got, ref) in loaded.items():
        for k in ("fc", "gauss", "seed", "ffc", "fkc", "fpc", "tw_int", "tw_der"):
            np.testing.assert_array_equal(got[k], ref[k], err_msg=f"{case} {k}")
        # the outer law's legacy FOPID entries are not in the file: 0 in the loaded arrays
        legacy = [T.K_KP, T.K_KI, T.K_KD]
        np.testing.assert_array_equal(np.delete(got["kc"], legacy, axis=1), np.delete(ref["kc"], legacy, axis=1))
        assert not got["kc"][:, legacy].any() and ref["kc"][:, legacy].any()
        unused = [T.P_KINVF, T.P_KF, T.P_ICLAMP, T.P_UMAX, T.P_E_LIM]
        assert not got["pc"][unused].any() and ref["pc"][unused].all()
        np.testing.assert_array_equal(np.delete(got["pc"], unused), np.delete(ref["pc"], unused))


# Sequences of 320 samples (eight 40-sample segments: the trim ring of 64 or 48 wraps five times or
# more), each segment drawn by its own seed and kind.
_segments = st.lists(st.tuples(st.integers(0, 2**32 - 1), st.integers(0, 3)), min_size=8, max_size=8)


@pytest.mark.parametrize("case", ["default", "other"])
@settings(max_examples=4, deadline=None)
@given(segments=_segments)
def test_loaded_tables_reproduce_fixed_force_step_bit_for_bit(loaded, case, segments):
    got, ref = loaded[case]
    frames = np.concatenate([_segment(sd, kind) for sd, kind in segments])
    names = ("u", "outer internals", "inner internals", "state", "status")
    for k, (a, b) in enumerate(zip(_run(got, frames), _run(ref, frames))):
        for name, x, y in zip(names, a, b):
            if not np.array_equal(x, y):
                pytest.fail(f"{case}, sample {k}: {name} differ: file {x.ravel()[:8]} built {y.ravel()[:8]}")
    assert b[4][0] == 0  # no overflow flag


def test_round_trip_exercises_the_saturating_points(loaded):
    """Deterministic: every kind of segment, so the loaded tables' limits are all reached."""
    from firmware_model.fixed.force_tables import FSAT_POINTS

    got, ref = loaded["other"]
    frames = np.concatenate([_segment(11 + i, i % 4) for i in range(16)])
    a, b = _run(got, frames), _run(ref, frames)
    for x, y in zip(a, b):
        assert all(np.array_equal(p, q) for p, q in zip(x, y))
    sat = dict(zip(FSAT_POINTS, b[-1][4][8:18]))
    for p in ("fd_max", "dv", "rad_floor", "xv", "u", "ui_t", "dvms_floor"):
        assert sat[p] > 0, (p, sat)


# ---- schema versions ---------------------------------------------------------------------------------

def _resign(doc):
    return tx.resign(doc)


def _v2_as_v1(doc):
    doc["schema_version"] = 1
    return doc


def _drop(path):
    def edit(doc):
        node = doc
        for k in path[:-1]:
            node = node[k]
        del node[path[-1]]
        return doc
    return edit


V2_CASES = {
    "version 2 relabelled 1": (_v2_as_v1, "payload has ['controller', 'inner_config'], which schema version 1 does not know"),
    "controller of version 1": (tx._set(["payload", "controller"], "afsmc-fixed"),
                                "payload.controller is 'afsmc-fixed'; schema version 2 is the export of 'afsmc-force-fixed'"),
    "inner config missing": (_drop(["payload", "inner_config"]), "payload: missing ['inner_config']"),
    "inner config field": (_drop(["payload", "inner_config", "kff_max"]), "payload.inner_config: missing ['kff_max']"),
    "inner gains missing": (_drop(["payload", "source", "inner"]), "payload.source.inner"),
    "trim length": (tx._set(["payload", "build", "trim_memory_len"], 32), "'il_trim_w_int': length [4, 64], expected [4, 32]"),
    "newton steps": (tx._set(["payload", "build", "recip_iterations"], 3), "payload.build 'recip_iterations' is 3"),
    "build not an object": (tx._set(["payload", "build"], 7), "payload.build must be an object"),
    "build key added": (tx._set(["payload", "build", "seed_bits"], 8), "payload.build 'seed_bits' is 8, the firmware is built with None"),
    "inner gain changed": (tx._set(["payload", "source", "inner", "FL", "kF"], 700.0), "'il_c_kf': raw[0]"),
    "inner config changed": (tx._set(["payload", "inner_config", "kff_max"], 1.4), "'il_kff_hi': raw[0]"),
    "outer table dropped": (lambda d: (d["payload"]["table_order"].remove("kx"), d["payload"]["tables"].pop("kx"), d)[-1],
                            "missing ['kx']"),
}


@pytest.mark.parametrize("case", list(V2_CASES))
def test_version_2_mismatches_are_refused_in_one_line(exports, tmp_path, capsys, case):
    edit, words = V2_CASES[case]
    _, doc = exports["default"]
    bad = _resign(edit(copy.deepcopy(doc)))
    path = tmp_path / "afsmc_tables.json"
    path.write_text(json.dumps(bad))
    assert main(["gains", "check", str(path), "--rebuild"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and words in err and str(path) in err, err
    with pytest.raises(TableCheckError, match=None):
        load_firmware_tables(path, rebuild=True)


def test_version_1_exports_still_check_and_load(tmp_path, capsys):
    """An afsmc-fixed export is written and read as before (version 1), also from a gain file with
    an inner block (recorded, not in its tables); its kernel arrays are build_tables' exactly."""
    from firmware_model.fixed.tables import build_tables

    out = tmp_path / "v1"
    assert main(["gains", "export", "--gains", str(FORCE), "--out", str(out)]) == 0
    assert "afsmc-fixed runs the legacy" in capsys.readouterr().out
    lt = load_firmware_tables(out / "afsmc_tables.json", rebuild=True)
    assert lt.document["schema_version"] == 1 and "controller" not in lt.document["payload"]
    assert lt.controller == "afsmc-fixed" and lt.inner_config is None
    assert lt.document["payload"]["source"]["inner_loop_in_tables"] is False
    ft = build_tables(load_gains(FORCE))
    ka = lt.kernel_arrays()
    for k in ("fc", "kc", "pc", "gauss", "seed", "w_int", "w_der"):
        np.testing.assert_array_equal(ka[k], getattr(ft, k), err_msg=k)
    assert main(["gains", "check", str(out / "afsmc_tables.json"), "--files"]) == 0
    assert "afsmc-firmware-tables/1 afsmc-fixed" in capsys.readouterr().out


def test_export_settings_of_the_inner_loop(tmp_path, capsys):
    base = ["gains", "export", "--gains", str(FORCE), "--out", str(tmp_path / "o")]
    force = base + ["--controller", "afsmc-force-fixed"]
    for argv, words in ((force + ["--set", "memory_len=32"], "trim_memory_len"),
                        (base + ["--set", "inner.kff_max=1.4"], "only the afsmc-force-fixed and afsmc-eq-fixed exports"),
                        (base + ["--set", "trim_memory_len=32"], "only the afsmc-force-fixed and afsmc-eq-fixed exports"),
                        (force + ["--set", "inner.h_s=0.002"], "unknown inner-loop setting 'inner.h_s'"),
                        (force + ["--set", "inner.kff_max=9"], "'kff_max' = 9.0 must be a number in"),
                        (force + ["--set", "trim_memory_len=1000"], "memory_len = 1000"),
                        (force + ["--set", "inner.leak_beta_per_s=2"], "c_leak")):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and words in err, (argv, err)
        assert not (tmp_path / "o").exists()
    # a gain file without an inner block: the default inner gains, said so and recorded
    assert main(["gains", "export", "--gains", str(GAINS_DIR / "paper_table_iv.json"), "--controller",
                 "afsmc-force-fixed", "--out", str(tmp_path / "d")]) == 0
    assert "default inner gains" in capsys.readouterr().out
    doc = load_firmware_tables(tmp_path / "d" / "afsmc_tables.json", rebuild=True).document
    assert doc["payload"]["source"]["inner_from"].startswith("defaults")
    assert doc["payload"]["source"]["inner"]["RL"]["kF"] == 600.0


def test_inner_gain_whose_constant_does_not_fit_is_named(tmp_path):
    from afsmc_common import ConfigError
    from firmware_model.fixed.formats import DEFAULT_TABLE

    toml = tmp_path / "f.toml"
    toml.write_text(Path(DEFAULT_TABLE).read_text().replace('[signals.c_ks]\nq = "u15.2"', '[signals.c_ks]\nq = "u13.4"'))
    with pytest.raises(ConfigError, match=r"corner FL: inner gain 'ks' gives a firmware constant"):
        export.export_gain_file(FORCE, tmp_path / "o", table_path=toml, controller="afsmc-force-fixed")


# ---- the files next to the JSON ----------------------------------------------------------------------

def _files(doc):
    p = doc["payload"]
    return ["afsmc_tables.h", "afsmc_tables.vh"] + [f"afsmc_{n}.memh" for n in p["table_order"]]


@pytest.mark.parametrize("fname", ["afsmc_tables.h", "afsmc_tables.vh"]
                         + [f"afsmc_{export.INNER_PREFIX}{n}.memh" for n in
                            ("c_kf", "kff0", "pred", "c_rate", "fd_max", "umax_acc", "dvms_floor", "trim_w_int",
                             "trim_w_der")])
def test_a_bit_flip_in_a_header_or_memh_file_is_refused(exports, tmp_path, capsys, fname):
    """Bit 0 of the last data character of the file (the RTL loads the memh files, a C build the
    header, neither reads the JSON: the check compares them with it)."""
    src, doc = exports["default"]
    d = tmp_path / "e"
    shutil.copytree(src, d)
    path = d / fname
    b = bytearray(path.read_bytes())
    b[-2] ^= 1  # the last character before the final newline
    path.write_bytes(bytes(b))
    assert main(["gains", "check", str(d / "afsmc_tables.json")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"file '{path}' differs from the JSON" in err, err


def test_every_new_memh_file_is_compared(exports, tmp_path):
    """One LSB in the last word of each of the 49 memh files (as a corrupted ROM image): each refused."""
    src, doc = exports["other"]
    d = tmp_path / "e"
    shutil.copytree(src, d)
    for name in doc["payload"]["table_order"]:
        path = d / f"afsmc_{name}.memh"
        text = path.read_text()
        lines = text.splitlines()
        w = lines[-1]
        lines[-1] = w[:-1] + format(int(w[-1], 16) ^ 1, "x")
        path.write_text("\n".join(lines) + "\n")
        problems, _ = export.check_files(doc, d)
        assert len(problems) == 1 and path.name in problems[0], (name, problems)
        path.write_text(text)
    assert export.check_files(doc, d) == ([], len(_files(doc)))


def test_missing_files_only_with_files(exports, tmp_path, capsys):
    src, doc = exports["default"]
    d = tmp_path / "e"
    d.mkdir()
    shutil.copy(src / "afsmc_tables.json", d / "afsmc_tables.json")
    assert main(["gains", "check", str(d / "afsmc_tables.json")]) == 0
    assert "0 header/memh files" in capsys.readouterr().out
    assert main(["gains", "check", str(d / "afsmc_tables.json"), "--files"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "afsmc_tables.h' is missing" in err and "(+50 more)" in err, err


def test_check_document_of_the_built_document(exports):
    """build_document (no file in between) gives the document the CLI wrote (but for provenance)."""
    _, doc = exports["default"]
    d, _ = export.build_document(load_gains(FORCE), controller="afsmc-force-fixed")
    assert check_document(d, rebuild=True) == []
    assert d["payload"]["tables"] == doc["payload"]["tables"] and d["payload"]["data_crc32"] == doc["payload"]["data_crc32"]
