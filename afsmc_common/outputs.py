"""Output folders and files that are either complete or absent: never half-written, never a mix
of a new run and an old one (issue 14).

`OutputFolder(final)`: everything is written into a fresh temporary sibling folder
(`.<name>.tmp-<pid>-<n>`, same file system, so the final step is one rename); `commit()` moves it
into place. An existing non-empty `final` is refused unless `force=True`, checked *before*
anything runs, so a typo in another option cannot wipe a finished result; with `force` the old
folder is replaced only at commit (moved aside, the new one renamed in, the old one deleted).
`abort()` deletes the temporary folder; `commit_interrupted()` keeps what an interrupted run
wrote: in `final` when that is free, else in `<final>.interrupted-<time>` (a finished result is
never replaced by an interrupted one).

`atomic_write(path, write)`: one file written to a temporary sibling, fsynced and `os.replace`d.

`writable_file(path)`: the checks a file output needs before a long run (not a folder, its parent
a folder or creatable).

`LOG_FLUSH_MS_DEFAULT`, `log_flush_period_s(ms)`: how often a HIL node hands its CAN logs to the
kernel (`--log-flush-ms`), which bounds what a SIGKILL of the node can lose (hil/bus.py NodeLog).
"""

from __future__ import annotations

import itertools
import os
import shutil
import time
from collections.abc import Callable
from pathlib import Path

from .errors import ConfigError

_SEQ = itertools.count()

#: A HIL node's CAN logs are written out every this many ms (hil.bus.NodeLog): a node killed with
#: SIGKILL loses at most the frames of the last period (plus the write in flight).
LOG_FLUSH_MS_DEFAULT = 100.0
LOG_FLUSH_MS_RANGE = (10.0, 10_000.0)


def log_flush_period_s(ms, what: str = "--log-flush-ms") -> float:
    """The log flush period in s from `ms` (0: the logs are written at exit only); one-line
    ConfigError for anything else than 0 or a number in LOG_FLUSH_MS_RANGE."""
    import math

    lo, hi = LOG_FLUSH_MS_RANGE
    ok = (isinstance(ms, (int, float)) and not isinstance(ms, bool) and math.isfinite(ms)
          and (ms == 0 or lo <= ms <= hi))
    if not ok:
        raise ConfigError(f"{what} {ms!r} must be 0 (logs written at exit only: a SIGKILL loses them) "
                          f"or {lo:g}..{hi:g} ms")
    return float(ms) * 1e-3


def _reason(exc: OSError) -> str:
    return exc.strerror or str(exc)


def _make_parent(path: Path, what: str) -> None:
    parent = path.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise ConfigError(f"{what} '{path}': '{_first_file(parent)}' is a file, not a folder") from None
    except OSError as exc:
        raise ConfigError(f"{what} '{path}': cannot create folder '{parent}': {_reason(exc)}") from None
    if not parent.is_dir():
        raise ConfigError(f"{what} '{path}': '{_first_file(parent)}' is a file, not a folder")


def _first_file(path: Path) -> Path:
    """The first component of `path` that exists and is not a folder (for the error message)."""
    for p in reversed([path, *path.parents]):
        if p.exists() and not p.is_dir():
            return p
    return path


def writable_file(path, what: str = "--out") -> Path:
    """`path` as a file output: refuse a folder, create the parent folder (ConfigError naming it)."""
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"{what} '{path}' is a folder; give a file name")
    _make_parent(path, what)
    return path


def atomic_write(path, write: Callable[[Path], None], what: str = "--out") -> Path:
    """Call `write(tmp)` to write a temporary sibling of `path`, then replace `path` with it."""
    path = writable_file(path, what)
    # The suffix stays last: writers that pick a format from it (matplotlib) see the real one.
    tmp = path.with_name(f".{path.stem}.tmp-{os.getpid()}-{next(_SEQ)}{path.suffix}")
    try:
        write(tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def atomic_write_text(path, text: str, what: str = "--out") -> Path:
    return atomic_write(path, lambda p: p.write_text(text), what)


def check_folder_free(final, *, force: bool = False, what: str = "--out") -> None:
    """ConfigError unless `final` may become an OutputFolder: not a file, and absent, empty or
    forced. OutputFolder checks it when it is made; a command that makes several folders later
    (the demo's sessions, in its workers) checks them all before it starts any."""
    f = Path(final)
    if f.exists() and not f.is_dir():
        raise ConfigError(f"{what} '{f}' is a file, not a folder")
    if f.is_dir() and any(f.iterdir()) and not force:
        raise ConfigError(f"{what} '{f}' exists and is not empty; pass --force to replace it "
                          "(or choose a new folder)")


class OutputFolder:
    """A folder written whole or not at all (see the module docstring). Use:

        out = OutputFolder(final, force=args.force)   # refuses a non-empty final now
        try:
            ... write into out.tmp ...
        except BaseException:
            out.abort(); raise
        out.commit()
    """

    def __init__(self, final, *, force: bool = False, what: str = "--out"):
        self.final = Path(final)
        self.what = what
        self.force = bool(force)
        f = self.final
        check_folder_free(f, force=self.force, what=what)
        _make_parent(f, what)
        self.tmp = f.with_name(f".{f.name}.tmp-{os.getpid()}-{next(_SEQ)}")
        try:
            self.tmp.mkdir()
        except OSError as exc:
            raise ConfigError(f"{what} '{f}': cannot create '{self.tmp}': {_reason(exc)}") from None
        self.done = False
        self.path: Path | None = None  # where the output ended up

    def commit(self) -> Path:
        """Move the finished folder into place (replacing an old one only when forced)."""
        if self.done:
            return self.path
        f = self.final
        old = None
        if f.is_dir() and any(f.iterdir()):
            if not self.force:  # appeared while we ran
                return self._elsewhere("exists")
            old = f.with_name(f".{f.name}.old-{os.getpid()}-{next(_SEQ)}")
            os.rename(f, old)
        elif f.is_dir():
            f.rmdir()
        os.rename(self.tmp, f)
        self.done = True
        self.path = f
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        return f

    def commit_interrupted(self) -> Path:
        """Keep an interrupted run's files: in `final` if free, else beside it."""
        if self.done:
            return self.path
        f = self.final
        if not f.exists() or (f.is_dir() and not any(f.iterdir())):
            if f.is_dir():
                f.rmdir()
            os.rename(self.tmp, f)
            self.done = True
            self.path = f
            return f
        return self._elsewhere("interrupted")

    def _elsewhere(self, tag: str) -> Path:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        for i in itertools.count():
            p = self.final.with_name(f"{self.final.name}.{tag}-{stamp}" + (f"-{i}" if i else ""))
            if not p.exists():
                break
        os.rename(self.tmp, p)
        self.done = True
        self.path = p
        return p

    def abort(self) -> None:
        """Delete the temporary folder (the final one is untouched)."""
        if not self.done:
            shutil.rmtree(self.tmp, ignore_errors=True)
            self.done = True


def json_clean(obj):
    """`obj` made strict JSON: NaN and +-inf -> None (null), numpy scalars and arrays -> Python,
    tuples -> lists, paths and other objects -> str. Dump with `json.dumps(..., allow_nan=False)`."""
    import math

    import numpy as np

    if isinstance(obj, dict):
        return {str(k): json_clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_clean(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if obj is None or isinstance(obj, str):
        return obj
    return str(obj)


def dumps_strict(obj, **kwargs) -> str:
    """json.dumps of `json_clean(obj)` with allow_nan=False: never a bare NaN in a file."""
    import json

    return json.dumps(json_clean(obj), allow_nan=False, **kwargs)
