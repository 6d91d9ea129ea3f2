"""Which code produced a result: one record, used by gain files, exported tables and reports."""

from __future__ import annotations

import hashlib
import subprocess
from pathlib import Path

_ROOT = Path(__file__).resolve().parents[1]
_FIRMWARE_ROOT = _ROOT / "firmware_model"


def package_version() -> str:
    try:
        from importlib.metadata import PackageNotFoundError, version
    except ImportError:  # pragma: no cover
        return "unknown"
    try:
        return version("afsmc")
    except PackageNotFoundError:
        return "unknown"


def firmware_digest() -> str:
    """First 12 hex digits of sha256 over firmware_model's sources (.py and .toml)."""
    h = hashlib.sha256()
    for p in sorted(_FIRMWARE_ROOT.rglob("*")):
        if p.suffix in (".py", ".toml") and "__pycache__" not in p.parts:
            h.update(p.relative_to(_FIRMWARE_ROOT).as_posix().encode())
            h.update(b"\0")
            h.update(p.read_bytes())
    return h.hexdigest()[:12]


def _git(*args: str) -> str | None:
    try:
        r = subprocess.run(["git", "--no-optional-locks", *args], cwd=_ROOT, capture_output=True, text=True,
                           timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return r.stdout.strip() if r.returncode == 0 else None


def code_version() -> dict:
    """{"package", "firmware" ("<version>+fm.<digest of firmware_model>"), "source_digest" (all
    packages: what the numba cache is keyed on), and where known "git_commit", "git_dirty"}."""
    import _afsmc_cache

    v = package_version()
    info: dict = {
        "package": v,
        "firmware": f"{v}+fm.{firmware_digest()}",
        "source_digest": _afsmc_cache.source_digest(_ROOT),
    }
    head = _git("rev-parse", "HEAD")
    if head:
        info["git_commit"] = head
        info["git_dirty"] = bool(_git("status", "--porcelain", "--untracked-files=no", "--", *_afsmc_cache.PACKAGES))
    return info


def describe(info: dict) -> str:
    """One line for a report: 'sources <digest>, git <short> [+ uncommitted changes]'."""
    text = f"sources {info['source_digest']}"
    if "git_commit" in info:
        text += f", git {info['git_commit'][:7]}" + (" + uncommitted changes" if info.get("git_dirty") else "")
    return text
