"""Point numba's on-disk cache at a folder keyed by the source of all afsmc packages.

numba's `cache=True` keys a cached kernel on its own file only: a kernel in closedloop/loop.py that
inlines plant/model.py keeps running the old plant after model.py changes. Keying the cache
folder on a hash of every package source makes any edit start a fresh cache.
Imported first by each package's __init__, before any @njit function is defined.
"""

from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

#: Every afsmc package (the numba cache key, and what code_version() digests).
PACKAGES = ("afsmc_common", "plant", "firmware_model", "canframes", "closedloop", "hil", "studies", "hdl_ref",
            "afsmc_cli")


def source_digest(root: Path) -> str:
    h = hashlib.sha1()
    for pkg in PACKAGES:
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
    folder = str(base / source_digest(root))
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


configure()
