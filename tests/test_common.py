"""The shared layer: the sample period comes from the DBC (read independently with cantools), and
everything with a dt_s or h_s refuses another; the one controller registry and gain resolver."""

from __future__ import annotations

import cantools
import numpy as np
import pytest

from afsmc_common import CORNERS, DBC_PATH, SAMPLE_PERIOD_S, ConfigError, check_sample_period, code_version
from afsmc_common.timing import cycle_times_ms, sample_period_from_dbc
from closedloop import registry


def test_sample_period_is_the_dbc_cycle_time_read_by_cantools():
    db = cantools.database.load_file(str(DBC_PATH))
    cycles = {m.name: m.cycle_time for m in db.messages}
    assert cycles["AFSMC_Sensor"] == cycles["AFSMC_Command"]
    assert SAMPLE_PERIOD_S == cycles["AFSMC_Sensor"] * 1e-3
    # cantools reports a cycle time of 0 (event frames) as None
    assert {k: v for k, v in cycle_times_ms(DBC_PATH).items() if v} == {k: v for k, v in cycles.items() if v}


def test_a_changed_dbc_cycle_time_changes_the_period_and_a_mismatch_is_refused(tmp_path):
    text = DBC_PATH.read_text()
    two_ms = tmp_path / "two.dbc"
    two_ms.write_text(text.replace('BA_ "GenMsgCycleTime" BO_ 256 1;', 'BA_ "GenMsgCycleTime" BO_ 256 2;')
                      .replace('BA_ "GenMsgCycleTime" BO_ 257 1;', 'BA_ "GenMsgCycleTime" BO_ 257 2;'))
    assert sample_period_from_dbc(two_ms) == 2e-3
    odd = tmp_path / "odd.dbc"
    odd.write_text(text.replace('BA_ "GenMsgCycleTime" BO_ 257 1;', 'BA_ "GenMsgCycleTime" BO_ 257 2;'))
    with pytest.raises(RuntimeError, match="share one cycle time"):
        sample_period_from_dbc(odd)


def test_check_sample_period_is_one_line():
    assert check_sample_period(1e-3) == SAMPLE_PERIOD_S
    with pytest.raises(ConfigError) as e:
        check_sample_period(2e-3, "h_s")
    msg = str(e.value)
    assert "\n" not in msg and "h_s = 0.002" in msg and "GenMsgCycleTime" in msg


@pytest.fixture(scope="module")
def short_run():
    from plant.params import VehicleParams
    from plant.sim import make_excitation

    v = VehicleParams()
    return v, make_excitation("bump:0.02", None, duration_s=0.02, vehicle=v)


def test_loops_evaluator_and_stepper_refuse_another_period(short_run):
    from closedloop.evaluate import evaluate_batch
    from closedloop.loop import run_closed_loop
    from closedloop.stepper import PlantStepper
    from firmware_model.config import ControllerConfig

    v, ex = short_run
    with pytest.raises(ConfigError, match="dt_s = 0.002"):
        run_closed_loop(v, ex, "passive", dt_s=2e-3)
    with pytest.raises(ConfigError, match="h_s = 0.002"):
        run_closed_loop(v, ex, "afsmc", config=ControllerConfig(h_s=2e-3))
    with pytest.raises(ConfigError, match="h_s = 0.002"):
        evaluate_batch(v, [ex], "afsmc", [registry.resolve_gains("afsmc")], config=ControllerConfig(h_s=2e-3))
    with pytest.raises(ConfigError, match="dt_s = 0.002"):
        PlantStepper(v, ex, actuated=False, dt_s=2e-3)


def test_gain_tables_for_another_period_are_refused():
    from firmware_model.config import ControllerConfig
    from firmware_model.export import build_document

    with pytest.raises(ConfigError, match="h_s = 0.002"):
        build_document(registry.resolve_gains("afsmc"), ControllerConfig(h_s=2e-3))


def test_hil_diag_cycle_is_derived_from_the_dbc():
    from hil.nodes import DIAG_EVERY_SAMPLES, DT_S

    db = cantools.database.load_file(str(DBC_PATH))
    assert DT_S == SAMPLE_PERIOD_S
    assert DIAG_EVERY_SAMPLES * DT_S == pytest.approx(db.get_message_by_name("AFSMC_Diag").cycle_time * 1e-3)


def test_registry_is_the_one_list():
    from afsmc_cli.main import build_parser
    from hil.nodes import CONTROLLER_KINDS
    from studies.tuning.problem import CONTROLLERS as TUNABLE

    assert registry.CONTROLLER_NAMES[:4] == ("passive", "smc", "afsmc", "afsmc-fixed")
    assert set(registry.CONTROLLER_NAMES[4:]) == {"afsmc-force", "afsmc-force-fixed", "afsmc-eq", "afsmc-eq-fixed",
                                                  "smc-force", "skyhook", "lqr"}
    assert tuple(CONTROLLER_KINDS) == tuple(n for n, s in registry.CONTROLLERS.items() if s.frames_capable)
    assert tuple(CONTROLLER_KINDS) == registry.CONTROLLER_NAMES  # every controller runs over CAN (issue 12)
    assert TUNABLE == ("smc", "afsmc")
    sim = build_parser()._subparsers._group_actions[0].choices["simulate"]
    choices = next(a.choices for a in sim._actions if a.dest == "controller")
    assert tuple(choices) == registry.CONTROLLER_NAMES
    with pytest.raises(ConfigError, match="not one of passive, smc, afsmc, afsmc-fixed, afsmc-force"):
        registry.get("lqr-typo")
    from hil.nodes import check_controller_name

    assert all(check_controller_name(n) == n for n in ("skyhook", "lqr", "afsmc-force", "smc-force", "afsmc-force-fixed",
                                                         "afsmc-eq-fixed"))
    with pytest.raises(ConfigError, match="must be one of passive, smc"):
        check_controller_name("lqr-typo")


def test_a_controller_without_a_frame_kind_is_refused_by_the_hil(monkeypatch):
    import dataclasses

    from hil.nodes import check_controller_name

    spec = dataclasses.replace(registry.CONTROLLERS["afsmc-force"], name="afsmc-force-fixed", frame_kind=None)
    monkeypatch.setitem(registry.CONTROLLERS, spec.name, spec)
    assert not spec.frames_capable and spec.reads_actuator_sensors
    with pytest.raises(ConfigError, match="'afsmc-force-fixed' has no frame kind"):
        check_controller_name(spec.name)


def test_gain_resolver(tmp_path):
    from firmware_model.gains import DEFAULT_FILES, GAINS_DIR, load_gains

    assert registry.resolve_gains("passive") is None
    with pytest.raises(ConfigError, match="takes no gains"):
        registry.resolve_gains("passive", GAINS_DIR / DEFAULT_FILES["afsmc"])
    g = registry.resolve_gains("afsmc-fixed")
    assert g.controller == "afsmc"
    assert np.array_equal(g.to_array(), load_gains(GAINS_DIR / DEFAULT_FILES["afsmc"]).to_array())
    with pytest.raises(ConfigError, match="takes 'smc' gains"):
        registry.resolve_gains("smc", GAINS_DIR / DEFAULT_FILES["afsmc"])
    ctrl = registry.make_controller("smc")
    assert ctrl.gains.controller == "smc"


def test_code_version_and_corners():
    v = code_version()
    assert v["firmware"].startswith(v["package"] + "+fm.") and len(v["source_digest"]) == 16
    assert CORNERS == ("FL", "FR", "RR", "RL")


def test_registry_rows_name_the_firmware_law_codes():
    """The table carries law names; `kind` is the firmware's code for them, looked up on use."""
    from firmware_model import force_loop as fl
    from firmware_model import reference as ref

    want = {"passive": ref.KIND_PASSIVE, "smc": ref.KIND_SMC, "afsmc": ref.KIND_AFSMC, "afsmc-fixed": ref.KIND_AFSMC,
            "afsmc-force": fl.KIND_AFSMC_OUTER, "afsmc-force-fixed": fl.KIND_AFSMC_OUTER, "smc-force": fl.KIND_SMC_OUTER, "skyhook": fl.KIND_SKYHOOK,
            "lqr": fl.KIND_LQR, "afsmc-eq": fl.KIND_AFSMC_EQ, "afsmc-eq-fixed": fl.KIND_AFSMC_EQ}
    assert {n: s.kind for n, s in registry.CONTROLLERS.items()} == want
    assert [n for n, s in registry.CONTROLLERS.items() if not s.actuated] == ["passive"]
    assert registry.make_controller("skyhook").kind == fl.KIND_SKYHOOK


def _child(code: str, env: dict) -> str:
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    full = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "AFSMC_NUMBA_CACHE_AUTO")}
    full.update(env, PYTHONPATH=str(root))
    r = subprocess.run([sys.executable, "-c", code], cwd=root, env=full, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return r.stdout.strip()


def test_the_numba_cache_folder_is_set_without_importing_numba(tmp_path):
    """Importing a package chooses the source-keyed cache folder through NUMBA_CACHE_DIR without
    loading numba; numba takes it when it loads. A folder the user set is kept; one an afsmc parent
    process set (marked) is recomputed, so a child of another checkout keys on its own sources."""
    from pathlib import Path

    import _afsmc_cache

    code = ("import sys, os, plant; assert 'numba' not in sys.modules; import numba; "
            "print(numba.config.CACHE_DIR == os.environ['NUMBA_CACHE_DIR'], os.environ['NUMBA_CACHE_DIR'])")
    ok, folder = _child(code, {"XDG_CACHE_HOME": str(tmp_path)}).split()
    root = Path(_afsmc_cache.__file__).parent
    assert ok == "True" and folder.endswith(_afsmc_cache.source_digest(root, _afsmc_cache.KERNEL_PACKAGES))
    assert folder.startswith(str(tmp_path))
    mine = str(tmp_path / "mine")
    assert _child(code, {"NUMBA_CACHE_DIR": mine}).split() == ["True", mine]
    assert _child(code, {"NUMBA_CACHE_DIR": mine, _afsmc_cache.AUTO_ENV: mine,
                         "XDG_CACHE_HOME": str(tmp_path)}).split() == ["True", folder]


def test_only_the_kernel_packages_define_kernels():
    """The numba cache is keyed on KERNEL_PACKAGES' sources only, so a package outside them must
    not define a kernel (numba would keep running its old machine code after an edit there)."""
    import re
    from pathlib import Path

    import _afsmc_cache

    root = Path(_afsmc_cache.__file__).parent
    kernel = re.compile(r"^\s*@(numba\.)?(njit|jit|vectorize|guvectorize|cfunc|generated_jit)\b|\b(njit|compiled_entry_point)\(",
                        re.M)
    outside = [p for p in _afsmc_cache.PACKAGES if p not in _afsmc_cache.KERNEL_PACKAGES]
    assert outside, "every package is in the key: nothing to check"
    for pkg in outside:
        for path in sorted((root / pkg).rglob("*.py")):
            hit = kernel.search(path.read_text())
            assert hit is None, f"{path.relative_to(root)} defines a kernel ({hit.group(0).strip()}): add {pkg} to KERNEL_PACKAGES"
    # and the pattern finds the kernels where they are
    assert kernel.search((root / "plant" / "model.py").read_text())
