"""Where a deploy command may write: never over one of its inputs, never over a file it did not write.

``check_output`` runs before any work (an export takes seconds, a video minutes), so a refused
``--out`` costs nothing; the writers themselves write through a temporary file renamed into place.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from pathlib import Path

from letsmap.engine.run_folder import file_in_the_way
from letsmap.errors import LetsMapError


class OutputError(LetsMapError):
    """``--out`` would destroy an input or a file the command did not write."""


def same_file(a: Path, b: Path) -> bool:
    """Whether two paths name one file (through links and relative parts too)."""
    if a.exists() and b.exists():
        return os.path.samefile(a, b)
    return a.resolve() == b.resolve()


def check_output(out: Path, inputs: Iterable[Path], ours: Callable[[Path], bool], overwrite: bool) -> None:
    """Refuse ``out`` if it is one of ``inputs``, a folder, under a file, or an existing file that ``ours`` does not
    recognise as this command's earlier output (unless ``overwrite``)."""
    for source in inputs:
        if same_file(out, source):
            raise OutputError(f"--out {out}: is also an input of this command ({source}); write to another path")
    if out.is_dir():
        raise OutputError(f"--out {out}: is a folder; give a file path")
    above = file_in_the_way(out.parent)
    if above is not None:
        raise OutputError(f"--out {out}: {above} is a file, so nothing can be written under it; give another path")
    if out.exists() and not overwrite and not ours(out):
        raise OutputError(f"--out {out}: exists and was not written by this command; pass --overwrite to replace "
                          "it, or give another path")
