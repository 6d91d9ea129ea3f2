"""How afsmc sets numba up for a process, before any kernel runs. Imported first by each package's
__init__, before any @njit function is defined; it does not import numba itself (``afsmc --help``
stays light).

1. The on-disk cache (`configure`). numba's `cache=True` keys a cached kernel on its own file only:
   a kernel in closedloop/loop.py that inlines plant/model.py keeps running the old plant after
   model.py changes. Keying the cache folder on a hash of every package source makes any edit
   start a fresh cache (the packages that define kernels: an edit of the CLI or the studies keeps it).
2. numba's BLAS probe, deferred (`defer_blas_probe`). When numba sets up its CPU target (the first
   call of any kernel, cached or not) it imports `numba.np.arraymath`, whose module body asks
   whether BLAS is there by importing `scipy.linalg.cython_blas`: all of scipy.linalg (and through
   scipy's array-API layer numpy.f2py and unittest), ~0.3 s CPU and ~0.5 s wall on every CLI
   start, for a check of a library no afsmc kernel calls (docs/performance.md, "Start-up").
   While that one module body runs, numba's `ensure_blas` is replaced by a check that scipy.linalg
   can be found (the same answer whenever scipy installs cleanly); the real one is put back before
   anything else runs, so a kernel that does use np.dot or np.linalg gets numba's full check
   (scipy.linalg imported, its LP64/ILP64 width compared) when it is compiled.
"""

from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

#: Every afsmc package (the numba cache key, and what code_version() digests).
PACKAGES = ("afsmc_common", "plant", "firmware_model", "canframes", "closedloop", "hil", "studies", "hdl_ref",
            "afsmc_cli")


#: The packages that define numba kernels (the cache key): the CLI and the studies define none
#: (tests/test_common.py checks), so editing them keeps the compiled kernels.
KERNEL_PACKAGES = tuple(p for p in PACKAGES if p not in ("studies", "afsmc_cli"))


def source_digest(root: Path, packages: tuple[str, ...] = PACKAGES) -> str:
    h = hashlib.sha1()
    for pkg in packages:
        for path in sorted((root / pkg).rglob("*.py")):
            h.update(str(path.relative_to(root)).encode())
            h.update(path.read_bytes())
    return h.hexdigest()[:16]


#: Set to the folder configure() chose, next to NUMBA_CACHE_DIR: a child process (a HIL node, a
#: dask worker, a bench run of another checkout) sees it and computes its own, rather than taking
#: an inherited NUMBA_CACHE_DIR for the user's choice.
AUTO_ENV = "AFSMC_NUMBA_CACHE_AUTO"


def configure() -> None:
    inherited = os.environ.get("NUMBA_CACHE_DIR")
    if inherited is not None and inherited != os.environ.get(AUTO_ENV):  # the user chose one: respect it
        return
    root = Path(__file__).resolve().parent
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "afsmc" / "numba"
    folder = str(base / source_digest(root, KERNEL_PACKAGES))
    # Through the environment, which numba reads when it is imported (and on every config
    # reload): importing a package does not import numba (~0.5 s), so `afsmc --help` and the CLI's
    # argument tables stay light. If numba is already loaded, its config is set directly as well.
    os.environ["NUMBA_CACHE_DIR"] = os.environ[AUTO_ENV] = folder
    numba = sys.modules.get("numba")
    if numba is not None:
        numba.config.CACHE_DIR = folder
    _prune(base, keep=8, min_age_s=3600.0)


def _prune(base: Path, *, keep: int, min_age_s: float) -> None:
    """Drop old cache folders so edits do not fill the disk (never ones in recent use)."""
    import shutil
    import time

    try:
        dirs = sorted((d for d in base.iterdir() if d.is_dir()), key=lambda d: d.stat().st_mtime, reverse=True)
    except OSError:
        return
    now = time.time()
    for d in dirs[keep:]:
        try:
            if now - d.stat().st_mtime > min_age_s:
                shutil.rmtree(d, ignore_errors=True)
        except OSError:
            pass


#: The module whose import runs numba's BLAS probe, and the probe's name in numba.np.linalg.
BLAS_PROBE_MODULE = "numba.np.arraymath"
BLAS_PROBE = "ensure_blas"


def _blas_findable() -> None:
    """numba's ensure_blas without the import: raises ImportError as it does if scipy.linalg is
    missing (numba then records that BLAS is absent)."""
    import importlib.util

    if importlib.util.find_spec("scipy") is None or importlib.util.find_spec("scipy.linalg") is None:
        raise ImportError("scipy 0.16+ is required for linear algebra")


class _DeferBlasProbe:
    """Meta-path finder: runs numba.np.arraymath's module body with the cheap probe, once."""

    def find_spec(self, name, path=None, target=None):
        if name != BLAS_PROBE_MODULE:
            return None
        import importlib.util

        sys.meta_path.remove(self)  # one shot; the real finders locate the module
        spec = importlib.util.find_spec(name)
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec
        real_exec = spec.loader.exec_module

        def exec_module(module):
            import numba.np.linalg as linalg

            real = getattr(linalg, BLAS_PROBE, None)
            if real is None:  # a numba without the probe: nothing to defer
                return real_exec(module)
            setattr(linalg, BLAS_PROBE, _blas_findable)
            try:
                real_exec(module)
            finally:
                setattr(linalg, BLAS_PROBE, real)

        spec.loader.exec_module = exec_module
        return spec


def defer_blas_probe() -> None:
    """Install the finder (no effect if numba's CPU target is already set up, or twice)."""
    if BLAS_PROBE_MODULE in sys.modules or any(isinstance(f, _DeferBlasProbe) for f in sys.meta_path):
        return
    sys.meta_path.insert(0, _DeferBlasProbe())


configure()
defer_blas_probe()
