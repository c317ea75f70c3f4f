"""Errors a user can act on when a dataset on disk is missing or malformed.

Both name the path that was expected or read and say what it should contain, so a message
alone tells the user which download or conversion step went wrong.
"""

from __future__ import annotations

from pathlib import Path

from letsmap.errors import LetsMapError


class MissingDataError(LetsMapError, FileNotFoundError):
    """An expected file or folder of a dataset is absent."""

    def __init__(self, path: Path | str, expected: str) -> None:
        self.path = Path(path)
        self.expected = expected
        super().__init__(f"missing {self.path}: expected {expected}")


class DataFormatError(LetsMapError, ValueError):
    """A dataset file exists but its content cannot be read as the documented format."""

    def __init__(self, path: Path | str, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"cannot read {self.path}: {problem}")


def require_file(path: Path, expected: str) -> Path:
    """``path`` if it is a file, else a MissingDataError saying what it should hold."""
    if not path.is_file():
        raise MissingDataError(path, expected)
    return path


def require_dir(path: Path, expected: str) -> Path:
    """``path`` if it is a folder, else a MissingDataError saying what it should hold."""
    if not path.is_dir():
        raise MissingDataError(path, expected)
    return path
