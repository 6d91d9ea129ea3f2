"""What an offline run imports before its first sample (issue 15, "a cold start that does not
stall"; docs/performance.md, "Start-up"): no scipy.linalg (numba's BLAS probe is deferred by
_afsmc_cache) and no CAN stack (canframes loads its codec on first use). And the deferral must not
change what numba knows: BLAS is still found, numba's own probe is back in place, and a kernel
that does use BLAS compiles with the real check and gives numpy's answer."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _child(code: str, timeout_s: float = 600.0) -> str:
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=timeout_s)
    assert r.returncode == 0, r.stderr
    return r.stdout.strip().splitlines()[-1]


def test_an_offline_run_loads_neither_scipy_linalg_nor_the_can_stack():
    code = ("import sys; from afsmc_cli.main import main; "
            "rc = main(['simulate', '--road', 'zero', '--duration', '0.05', '--json']); "
            "print(rc, ' '.join(sorted(m for m in ('scipy.linalg', 'numpy.f2py', 'cantools', 'can', 'canframes.codec') "
            "if m in sys.modules)) or '-', 'numba.np.arraymath' in sys.modules)")
    # the last flag shows the run did set numba's CPU target up (so the probe was exercised)
    assert _child(code) == "0 - True"


def test_a_float_run_does_not_import_the_fixed_point_model_but_a_fixed_run_does():
    """The fixed-point steps are compiled (or loaded) only for a fixed-point class's loop
    (closedloop.control.kernels_of_class); their modules take ~0.1 s to import."""
    code = ("import sys; from afsmc_cli.main import main; "
            "rc = [main(['simulate', '--road', 'zero', '--duration', '0.05', '--json', '--controller', c]) "
            "for c in ('passive', 'afsmc-eq')]; "
            "print(rc, any(m.startswith('firmware_model.fixed') or m == 'closedloop.control_fixed' for m in sys.modules))")
    assert _child(code) == "[0, 0] False"
    code_fixed = code.replace("('passive', 'afsmc-eq')", "('afsmc-eq-fixed',)")
    assert _child(code_fixed) == "[0] True"


def test_the_deferred_probe_leaves_numba_knowing_blas_and_its_own_check():
    code = (
        "import numpy as np; import plant; from numba import njit\n"
        "import numba.np.linalg as la, numba.np.arraymath as am\n"
        "import _afsmc_cache as c, sys\n"
        "@njit(cache=False)\n"
        "def dot(a, b):\n"
        "    return np.dot(a, b)\n"
        "a = np.arange(6.0).reshape(2, 3); b = np.arange(3.0)\n"
        "ok = bool(np.array_equal(dot(a, b), a @ b))\n"
        "print(am._HAVE_BLAS, getattr(la, c.BLAS_PROBE).__module__ == 'numba.np.linalg',\n"
        "      'scipy.linalg' in sys.modules, ok, any(isinstance(f, c._DeferBlasProbe) for f in sys.meta_path))")
    # BLAS found; numba's probe restored (so compiling np.dot imported scipy.linalg for the real
    # LP64/ILP64 check); the dot product right; the finder gone after its one use
    assert _child(code) == "True True True True False"


def test_canframes_names_resolve_lazily_to_their_modules():
    import canframes
    from canframes import codec, e2e

    assert set(canframes.__all__) == set(canframes._MODULE_OF)
    for name, mod in canframes._MODULE_OF.items():
        assert getattr(canframes, name) is getattr({"codec": codec, "e2e": e2e}[mod], name), name
    try:
        canframes.not_a_name  # noqa: B018
    except AttributeError as e:
        assert "not_a_name" in str(e)
    else:
        raise AssertionError("an unknown name must raise AttributeError")
