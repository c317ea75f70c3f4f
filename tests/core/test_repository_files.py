"""Repository text files name paths relative to the repository (or beside it), never one machine's layout."""

from __future__ import annotations

import os
import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
TEXT_SUFFIXES = {".md", ".toml", ".py", ".txt", ".json", ".cfg", ".ini", ".yaml", ".yml"}
SKIPPED = {".venv", ".git", ".cache", "runs", "build", "__pycache__", "letsmap.egg-info"}
ABSOLUTE = re.compile(r"(?<![\w.~])/(?:work|home|Users|root|mnt|scratch)/[\w.-]+")


def text_files() -> list[Path]:
    files = []
    for folder, subfolders, names in os.walk(REPO):
        subfolders[:] = [name for name in subfolders if name not in SKIPPED]
        files += [Path(folder) / name for name in names if Path(name).suffix in TEXT_SUFFIXES]
    return files


def test_no_repository_file_names_an_absolute_machine_path() -> None:
    hits = []
    for path in text_files():
        if path.name == Path(__file__).name:
            continue
        for number, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
            if ABSOLUTE.search(line):
                hits.append(f"{path.relative_to(REPO)}:{number}: {line.strip()}")
    assert not hits, "\n".join(hits)
