"""Repository text files name paths relative to the repository (or beside it), never one machine's layout."""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
TEXT_SUFFIXES = {".md", ".toml", ".py", ".txt", ".json", ".cfg", ".ini", ".yaml", ".yml"}
SKIPPED = {".venv", ".git", ".cache", "runs", "build", "__pycache__", "letsmap.egg-info"}
ABSOLUTE = re.compile(r"(?<![\w.~])/(?:work|home|Users|root|mnt|scratch)/[\w.-]+")


def test_no_repository_file_names_an_absolute_machine_path() -> None:
    hits = []
    for path in REPO.rglob("*"):
        if path.suffix not in TEXT_SUFFIXES or SKIPPED & set(path.relative_to(REPO).parts) or not path.is_file():
            continue
        for number, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
            if ABSOLUTE.search(line) and path.name != Path(__file__).name:
                hits.append(f"{path.relative_to(REPO)}:{number}: {line.strip()}")
    assert not hits, "\n".join(hits)
