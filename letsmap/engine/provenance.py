"""Where a run came from: plugin versions and the git revision, written into checkpoint metadata."""

from __future__ import annotations

import subprocess
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import letsmap
from letsmap.registry import Registry


def plugin_versions(registry: Registry) -> dict[str, str]:
    """``{"<slot>:<kind>": "<provider> <version>"}`` for every registered kind."""
    out = {}
    for entry in registry:
        try:
            provided = f"{entry.provider} {version(entry.provider)}"
        except (PackageNotFoundError, ValueError):
            provided = f"{entry.provider} (not an installed distribution)"
        out[f"{entry.slot}:{entry.spec.kind}"] = provided
    return out


def git_revision() -> str:
    """The commit of the letsmap source tree (with ``-dirty`` for local changes), or 'unknown'."""
    where = Path(letsmap.__file__).resolve().parent
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=where, capture_output=True, text=True, check=True, timeout=10
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=where,
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return f"{rev}-dirty" if dirty else rev
