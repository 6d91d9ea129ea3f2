"""Gain tables of afsmc-eq-fixed (`afsmc gains export --controller afsmc-eq-fixed`, schema 3): the
inner force loop's tables (as afsmc-force-fixed) and stage E's, the equivalent control.

Independent references: the integer kernel itself (`fixed_force_step` on the arrays assembled from
the file alone against the same kernel on build_force_tables' arrays, every output, internal,
state and saturation count every sample, on frames swept through both fades); the afsmc-force-fixed
export of the same gains without the block (every table but stage E's equal); gcc, a memh parser
and Icarus (test_export.py's helpers) for the header and the ROM files. The stage-E values against
the spec (fractions.Fraction) are in test_table_spec.py (case "eq"), the per-table one-LSB and bit
flips in test_export_tamper.py.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import shutil

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from afsmc_cli.main import main
from firmware_model import export
from firmware_model.export import TableCheckError, check_document, load_firmware_tables
from firmware_model.fixed import force_tables as FT
from firmware_model.gains import GAINS_DIR, load_gains

import test_export as tx
from test_export_force import _built_arrays, _run, _segment

EQ = GAINS_DIR / "afsmc_eq.json"  # the registry's default gain file for afsmc-eq(-fixed)
GAINS = load_gains(EQ)
#: stage E's tables in the export (force_tables.EQ_NAMES, prefixed)
EQ_TABLES = [export.INNER_PREFIX + n for n in FT.EQ_NAMES]


@pytest.fixture(scope="module")
def eq_export(tmp_path_factory):
    """(folder, document) of `afsmc gains export --controller afsmc-eq-fixed` with no --gains
    (the registry's default file)."""
    d = tmp_path_factory.mktemp("fwe") / "eq"
    assert main(["gains", "export", "--controller", "afsmc-eq-fixed", "--out", str(d)]) == 0
    return d, json.loads((d / "afsmc_tables.json").read_text())


def test_the_cli_lists_the_exports_of_the_layout():
    from afsmc_cli import gains_cmd

    assert gains_cmd.EXPORT_CONTROLLERS == tuple(export.CONTROLLER_SCHEMA)
    assert gains_cmd.INNER_LOOP_EXPORTS == export.INNER_LOOP_CONTROLLERS
    assert export.CONTROLLER_SCHEMA["afsmc-eq-fixed"] == 3 == export.SCHEMA_VERSION


def test_default_export_holds_the_force_tables_and_stage_e(eq_export, capsys):
    out, doc = eq_export
    p = doc["payload"]
    assert (doc["schema_version"], p["controller"]) == (3, "afsmc-eq-fixed")
    assert p["source"]["gain_file"] == EQ.name and p["source"]["inner_from"] == "gain file"
    assert p["source"]["equivalent"] == {n: e.to_dict() for n, e in zip(("FL", "FR", "RR", "RL"), GAINS.equivalent)}
    # the load order: the 15 outer-law tables, the per-corner inner constants with stage E's after
    # kff0, the globals with stage E's after dvms_floor, the trim weights
    inner = ([n for n in FT.FK_NAMES] + [n for k, n in enumerate(FT.FP_NAMES) if FT.FP_FMT[k] is not None]
             + ["trim_w_int", "trim_w_der"])
    assert p["table_order"] == list(export.FORCE_OUTER_TABLES) + [export.INNER_PREFIX + n for n in inner]
    assert len(EQ_TABLES) == 14 and set(EQ_TABLES) <= set(p["table_order"]) and len(p["table_order"]) == 63
    # stage E's integers are the kernel's (fkc / fpc columns of build_force_tables), the flag on
    ft = FT.build_force_tables(GAINS)
    for k, n in enumerate(FT.FK_NAMES):
        if n in FT.EQ_NAMES:
            assert p["tables"][export.INNER_PREFIX + n]["raw"] == ft.fkc[:, k].tolist(), n
    for k, n in enumerate(FT.FP_NAMES):
        if n in FT.EQ_NAMES:
            assert p["tables"][export.INNER_PREFIX + n]["raw"] == [int(ft.fpc[k])], n
    assert p["tables"]["il_eq_on"]["raw"] == [1] and p["tables"]["il_eq_on"]["short"] == "u1.0"
    assert main(["gains", "check", str(out / "afsmc_tables.json"), "--rebuild", "--files"]) == 0
    got = capsys.readouterr().out
    assert "afsmc-firmware-tables/3 afsmc-eq-fixed" in got and "65 header/memh files" in got, got


def test_stage_e_adds_tables_and_changes_none_of_the_force_export(eq_export):
    """The same gains without the equivalent block, exported as afsmc-force-fixed: every table of
    that export is in the afsmc-eq-fixed export with the same format and integers; the eq export
    has exactly stage E's 14 tables more."""
    _, doc = eq_export
    force, _ = export.build_document(dataclasses.replace(GAINS, equivalent=None), controller="afsmc-force-fixed")
    fp, ep = force["payload"], doc["payload"]
    assert [n for n in ep["table_order"] if n not in EQ_TABLES] == fp["table_order"]
    for n in fp["table_order"]:
        assert ep["tables"][n] == fp["tables"][n], n
    assert (ep["inner_config"], ep["build"]) == (fp["inner_config"], fp["build"])


def test_equivalent_block_and_controller_must_match_one_line(tmp_path, capsys):
    """afsmc-eq-fixed without an equivalent block, afsmc-force-fixed and afsmc-fixed with one: exit
    2, one line naming the block and the controller, nothing written."""
    cases = ((GAINS_DIR / "afsmc_force.json", "afsmc-eq-fixed", "needs a gain set with an 'equivalent' block"),
             (GAINS_DIR / "paper_table_iv.json", "afsmc-eq-fixed", "needs a gain set with an 'equivalent' block"),
             (EQ, "afsmc-force-fixed", "has an 'equivalent' block (afsmc-eq-fixed), which the afsmc-force-fixed "
                                       "export does not carry; export it with --controller afsmc-eq-fixed"),
             (EQ, "afsmc-fixed", "which the afsmc-fixed export does not carry"))
    for gfile, controller, words in cases:
        o = tmp_path / "o"
        assert main(["gains", "export", "--gains", str(gfile), "--controller", controller, "--out", str(o)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "Traceback" not in err and words in err and gfile.name in err, err
        assert not o.exists()


@pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not installed")
def test_eq_c_header_compiles_and_holds_the_json_values(eq_export, tmp_path):
    tx.check_c_header(*eq_export, tmp_path)
    h = (eq_export[0] / "afsmc_tables.h").read_text()
    assert '#define AFSMC_TABLES_CONTROLLER "afsmc-eq-fixed"' in h and "#define AFSMC_TABLES_SCHEMA_VERSION 3" in h
    assert "static const int16_t afsmc_il_eq_on[AFSMC_IL_EQ_ON_LEN] = {\n    1\n};" in h


def test_eq_memh_files_hold_the_json_integers(eq_export):
    tx.check_memh(*eq_export)


@pytest.mark.skipif(shutil.which("iverilog") is None, reason="iverilog not installed")
def test_eq_readmemh_in_icarus(eq_export, tmp_path):
    tx.check_readmemh_in_icarus(*eq_export, tmp_path)


def test_one_lsb_in_each_stage_e_memh_file_is_refused(eq_export, tmp_path):
    """The last word of each of stage E's 14 ROM files one LSB off: check_files names it."""
    src, doc = eq_export
    d = tmp_path / "e"
    shutil.copytree(src, d)
    for name in EQ_TABLES:
        path = d / f"afsmc_{name}.memh"
        text = path.read_text()
        lines = text.splitlines()
        lines[-1] = lines[-1][:-1] + format(int(lines[-1][-1], 16) ^ 1, "x")
        path.write_text("\n".join(lines) + "\n")
        problems, _ = export.check_files(doc, d)
        assert len(problems) == 1 and path.name in problems[0], (name, problems)
        path.write_text(text)
    assert export.check_files(doc, d)[0] == []


# ---- round trip: the kernel on the loaded tables -----------------------------------------------------

@pytest.fixture(scope="module")
def loaded(eq_export):
    """(kernel arrays from the exported file, build_force_tables' arrays of the gain file)"""
    lt = load_firmware_tables(eq_export[0] / "afsmc_tables.json", rebuild=True)
    assert lt.controller == "afsmc-eq-fixed"
    return lt.kernel_arrays(), _built_arrays(FT.build_force_tables(GAINS, inner_config=lt.inner_config))


def test_loaded_kernel_arrays_are_the_built_ones(loaded):
    got, ref = loaded
    for k in ("fc", "gauss", "seed", "ffc", "fkc", "fpc", "tw_int", "tw_der"):
        np.testing.assert_array_equal(got[k], ref[k], err_msg=k)
    assert got["fpc"][FT.FP_EQ_ON] == 1 and np.all(got["fkc"][:, FT.FK_EQ_KFD] > 0)


def _same_run(got, ref, frames, what):
    names = ("u", "outer internals", "inner internals", "state", "status")
    a, b = _run(got, frames), _run(ref, frames)
    for k, (x, y) in enumerate(zip(a, b)):
        for name, p, q in zip(names, x, y):
            if not np.array_equal(p, q):
                pytest.fail(f"{what}, sample {k}: {name} differ: file {p.ravel()[:8]} built {q.ravel()[:8]}")
    return b


def test_loaded_tables_reproduce_the_controller_bit_for_bit(loaded):
    """400 frames swept through both fades of every corner (both signs, the grid ends of the
    limits), then 160 past the frame range (the clamps, stage E's guard): every integer command,
    internal and counter equal sample by sample, and stage E acted (the trim ring of 64 wraps 8 times)."""
    from test_fixed_equivalent import _sweep_frames

    got, ref = loaded
    frames = np.concatenate([_sweep_frames(GAINS, n=400, seed=7), *(_segment(31 + i, 2) for i in range(4))])
    out = _same_run(got, ref, frames, "swept")
    from firmware_model.fixed.tables import I_FD

    moved = sum(int(np.count_nonzero(fint[:, FT.FI_EQ_FD] != oi[:, I_FD])) for _, oi, fint, _, _ in out)
    status = out[-1][4]
    # stage E moved Fd on most corner-samples; its guard fired on the past-the-range frames; no flag
    assert moved > frames.shape[0] and status[FT.FSC_EQ_FD] > 0 and status[0] == 0, (moved, status)
    # the fades were inside (0, 1) on some samples: the slopes were used, not only the clamps
    inside = sum(int(np.count_nonzero((fint[:, FT.FI_EQ_FADE] > 0) & (fint[:, FT.FI_EQ_FADE] < 1 << 16)))
                 for _, _, fint, _, _ in out)
    assert inside > 100, inside


_segments = st.lists(st.tuples(st.integers(0, 2**32 - 1), st.integers(0, 3)), min_size=10, max_size=10)


@pytest.mark.slow
@settings(max_examples=20, deadline=None)
@given(sweep_seed=st.integers(0, 2**32 - 1), segments=_segments)
def test_loaded_tables_reproduce_the_controller_on_random_sequences(loaded, sweep_seed, segments):
    from test_fixed_equivalent import _sweep_frames

    got, ref = loaded
    frames = np.concatenate([_sweep_frames(GAINS, n=300, seed=sweep_seed % 2**31)]
                            + [_segment(sd, kind) for sd, kind in segments])
    _same_run(got, ref, frames, f"seed {sweep_seed}")


def test_kernel_arrays_need_every_stage_e_table(loaded, eq_export):
    from afsmc_common import ConfigError

    lt = load_firmware_tables(eq_export[0] / "afsmc_tables.json")
    arrays = dict(lt.arrays)
    del arrays["il_eq_kfv"]
    with pytest.raises(ConfigError, match=r"afsmc-eq-fixed kernel reads tables \['il_eq_kfv'\]"):
        export.kernel_arrays("afsmc-eq-fixed", arrays, lt.document["payload"]["build"], lt.table)
    # the afsmc-force-fixed kernel never reads them: stage E off
    ka = export.kernel_arrays("afsmc-force-fixed", lt.arrays, lt.document["payload"]["build"], lt.table)
    assert ka["fpc"][FT.FP_EQ_ON] == 0 and not ka["fkc"][:, [FT.FK_NAMES.index(n) for n in FT.FK_NAMES
                                                             if n in FT.EQ_NAMES]].any()


# ---- schema version 3 --------------------------------------------------------------------------------

def _drop(path):
    def edit(doc):
        node = doc
        for k in path[:-1]:
            node = node[k]
        del node[path[-1]]
        return doc
    return edit


def _drop_table(name):
    def edit(doc):
        doc["payload"]["table_order"].remove(name)
        del doc["payload"]["tables"][name]
        return doc
    return edit


V3_CASES = {
    "relabelled 2": (tx._set(["schema_version"], 2),
                     "payload.controller is 'afsmc-eq-fixed'; schema version 2 is the export of 'afsmc-force-fixed'"),
    "controller of version 2": (tx._set(["payload", "controller"], "afsmc-force-fixed"),
                                "payload.controller is 'afsmc-force-fixed'; schema version 3 is the export of 'afsmc-eq-fixed'"),
    "equivalent gains missing": (_drop(["payload", "source", "equivalent"]), "payload.source.equivalent"),
    "equivalent gain changed": (tx._set(["payload", "source", "equivalent", "RR", "c_gnd_ns_per_m"], 80.0),
                                "'il_eq_c_gnd': raw[2]"),
    "equivalent fade changed": (tx._set(["payload", "source", "equivalent", "FL", "d_off_m"], 0.08), "'il_eq_d_off': raw[0]"),
    "stage E table dropped": (_drop_table("il_eq_kfd"), "missing ['il_eq_kfd']"),
    "flag dropped": (_drop_table("il_eq_on"), "missing ['il_eq_on']"),
    "inner config changed": (tx._set(["payload", "inner_config", "kff_max"], 1.4), "'il_kff_hi': raw[0]"),
}


@pytest.mark.parametrize("case", list(V3_CASES))
def test_version_3_mismatches_are_refused_in_one_line(eq_export, tmp_path, capsys, case):
    edit, words = V3_CASES[case]
    bad = tx.resign(edit(copy.deepcopy(eq_export[1])))
    path = tmp_path / "afsmc_tables.json"
    path.write_text(json.dumps(bad))
    assert main(["gains", "check", str(path), "--rebuild"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and words in err and str(path) in err, err
    with pytest.raises(TableCheckError):
        load_firmware_tables(path, rebuild=True)


def test_a_force_export_with_stage_e_smuggled_in_is_refused():
    """An afsmc-force-fixed document given an equivalent block and stage E's tables (re-signed):
    its kernel would run stage E under the wrong name; the check refuses it."""
    force, _ = export.build_document(dataclasses.replace(GAINS, equivalent=None), controller="afsmc-force-fixed")
    eq, _ = export.build_document(GAINS, controller="afsmc-eq-fixed")
    bad = copy.deepcopy(force)
    bad["payload"]["source"]["equivalent"] = eq["payload"]["source"]["equivalent"]
    bad["payload"]["table_order"] = eq["payload"]["table_order"]
    bad["payload"]["tables"] = eq["payload"]["tables"]
    problems = check_document(tx.resign(bad))
    assert problems and "payload.source has an 'equivalent' block" in problems[0], problems
    del bad["payload"]["source"]["equivalent"]
    problems = check_document(tx.resign(bad))
    assert problems and "unexpected ['il_eq_c_gnd'" in problems[0], problems


def test_equivalent_gain_whose_constant_does_not_fit_is_named(tmp_path, capsys):
    """k_rel of FL set to 5000 N/m (x 1 um: 5.0e-3 N per raw; the other corners' and every other
    value the default file's) in a format table whose eq_k_rel holds only +-2^-8 = 3.9e-3: the
    corner and the equivalent gain named."""
    import json
    from firmware_model.fixed.formats import DEFAULT_TABLE
    from firmware_model.gains import GAINS_DIR
    from pathlib import Path

    doc = json.loads((GAINS_DIR / "afsmc_eq.json").read_text())
    doc["equivalent"]["FL"]["k_rel_n_per_m"] = 5000.0
    assert all(abs(doc["equivalent"][c]["k_rel_n_per_m"]) < 3.9e-3 * 1e6 for c in ("FR", "RR", "RL"))
    gains = tmp_path / "g.json"
    gains.write_text(json.dumps(doc))

    old = '[signals.eq_k_rel]\nq = "s-5.22"\nrange = [-0.02, 0.02]'
    text = Path(DEFAULT_TABLE).read_text()
    assert text.count(old) == 1
    toml = tmp_path / "f.toml"
    toml.write_text(text.replace(old, '[signals.eq_k_rel]\nq = "s-8.25"\nrange = [-0.0039, 0.0039]'))
    assert main(["gains", "export", "--controller", "afsmc-eq-fixed", "--gains", str(gains), "--formats", str(toml),
                 "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "corner FL: equivalent-control gain 'k_rel_n_per_m' gives a firmware constant" in err, err
