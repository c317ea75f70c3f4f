"""The output folder of one run and its rules: never clobbered unless asked, resumable, one process at a time.

Layout under ``--out`` (default ``runs/<recipe name>``)::

    .letsmap-run           marks the folder as a run folder (holds the run id): only such a folder is
                           ever resumed or deleted by ``--overwrite``
    .letsmap-lock          locked (flock) by the process running it; holds that process's pid
    recipe.json            the resolved recipe (defaults filled in)
    labels/<stage>.json    the labelled ids a finetuning stage used, and how they were chosen
    checkpoints/<stage>/   step_<n>.safetensors (last K), best.safetensors (finetuning: highest mIoU;
                           pretraining: lowest validation pretext loss), final.safetensors
    metrics.jsonl          one JSON object per logged step and per evaluation (the ``jsonl`` logger)
    tb/                    TensorBoard events of the same records and pictures (the ``tensorboard`` logger)
    eval/<stage>.json|md   every evaluation of the stage and the priors ("prior: ..." rows, see
                           letsmap.engine.priors), Markdown in the paper's table layout
    pictures/<stage>/step_<n>/   PNGs of each evaluation
    feature_cache/         a frozen encoder's maps per image, for stages with ``feature_cache = true``
                           (letsmap.engine.feature_cache)
    result.json            written by ``letsmap experiment run`` when the run is done

``--overwrite`` deletes only a marked folder whose top level holds nothing but these entries, and
never the working directory or a folder containing it. The lock is the kernel's (``flock``): it is
released however the holder ends, even by SIGKILL, so a lock file left by a dead process is taken over.
"""

from __future__ import annotations

import fcntl
import json
import os
import re
import shutil
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from letsmap.errors import LetsMapError

MARKER, LOCK = ".letsmap-run", ".letsmap-lock"
RANK_CHECK = ".letsmap-rank-check"  # written by rank 0 and read by every rank at the start (one filesystem)
RUN_ENTRIES = frozenset(
    {MARKER, LOCK, RANK_CHECK, "recipe.json", "labels", "checkpoints", "metrics.jsonl", "eval", "pictures",
     "result.json", "tb", "feature_cache"}  # fmt: skip
)


def is_run_entry(name: str) -> bool:
    """Whether a run writes ``name`` at the top level: an entry of the layout, or a temporary file of
    one (``.<entry>.tmp-<pid>``, left when a process was killed while replacing it)."""
    if name.startswith(".") and ".tmp-" in name:
        name = name[1:].split(".tmp-")[0]
    return name in RUN_ENTRIES


PARTIAL_WRITES = ".*.tmp-*"  # the names temporary_path gives


def remove_partial_writes(folder: Path) -> list[Path]:
    """Delete the temporary files (``PARTIAL_WRITES``) in ``folder`` of writes a killed process never finished."""
    partial = sorted(folder.glob(PARTIAL_WRITES)) if folder.is_dir() else []
    for path in partial:
        path.unlink(missing_ok=True)
    return partial


def temporary_path(target: Path, keep_suffix: bool = False) -> Path:
    """Where ``target`` is written before it is renamed into place (hidden, named by the writing process);
    ``keep_suffix`` ends it in the target's suffix too, for writers that pick the format by the name."""
    name = f".{target.name}.tmp-{os.getpid()}"
    return target.with_name(name + target.suffix if keep_suffix else name)


def write_replacing(target: Path, write: Callable[[Path], object], keep_suffix: bool = False) -> None:
    """``write(partial)`` to ``temporary_path(target)``, then rename it over ``target``: a failure or a kill leaves
    the old file, or none, never a half-written one (the partial file is removed whatever happens)."""
    partial = temporary_path(target, keep_suffix)
    try:
        write(partial)
        os.replace(partial, target)
    finally:
        partial.unlink(missing_ok=True)


def file_in_the_way(path: Path) -> Path | None:
    """The file at ``path`` or at the nearest of its parents that exists, which stops a folder being made there
    (None: ``path`` is, or can become, a folder)."""
    existing = next(p for p in (path, *path.parents) if p.exists() or p == p.parent)
    return existing if existing.exists() and not existing.is_dir() else None


class RunFolderError(LetsMapError):
    """The output folder cannot be used as asked (exists, in use, not a run folder, nothing to resume)."""


class RunLock:
    """The exclusive lock of one run folder, held from ``acquire`` to ``release`` (or the process's end)."""

    def __init__(self, descriptor: int) -> None:
        self._descriptor: int | None = descriptor

    @classmethod
    def acquire(cls, path: Path) -> RunLock:
        """Lock ``path`` (created if missing) and write this process's pid into it; refuse naming the holder."""
        descriptor = -1
        try:
            descriptor = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
            fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(descriptor)
            holder = path.read_text(encoding="utf-8").strip() or "unknown"
            raise RunFolderError(
                f"{path.parent} is in use by process {holder} (lock {path}); wait for that run to end or stop it, "
                "or choose another --out"
            ) from None
        except OSError as error:  # not writable, or a network file system without locks
            if descriptor >= 0:
                os.close(descriptor)
            raise RunFolderError(f"{path}: cannot lock the run folder ({error})") from None
        os.ftruncate(descriptor, 0)
        os.write(descriptor, f"{os.getpid()}\n".encode())
        return cls(descriptor)

    def release(self) -> None:
        if self._descriptor is not None:
            fcntl.flock(self._descriptor, fcntl.LOCK_UN)
            os.close(self._descriptor)
            self._descriptor = None


_PICTURE_STEP = re.compile(r"step_(\d+)")  # pictures/<stage>/step_<n>/


@dataclass(frozen=True)
class RunFolder:
    root: Path

    @property
    def recipe(self) -> Path:
        return self.root / "recipe.json"

    @property
    def metrics(self) -> Path:
        return self.root / "metrics.jsonl"

    @property
    def eval_dir(self) -> Path:
        return self.root / "eval"

    def checkpoints(self, stage: str) -> Path:
        return self.root / "checkpoints" / stage

    def labels(self, stage: str) -> Path:
        return self.root / "labels" / f"{stage}.json"

    def pictures(self, stage: str, step: int) -> Path:
        return self.root / "pictures" / stage / f"step_{step:08d}"

    def picture_steps(self, stage: str) -> list[int]:
        """Steps whose evaluation pictures of ``stage`` are in the folder, ascending."""
        stage_pictures = self.root / "pictures" / stage
        if not stage_pictures.is_dir():
            return []
        return sorted(int(m.group(1)) for p in stage_pictures.iterdir() if (m := _PICTURE_STEP.fullmatch(p.name)))

    @property
    def feature_cache(self) -> Path:
        return self.root / "feature_cache"

    @property
    def marker(self) -> Path:
        return self.root / MARKER

    def prepare(self, resolved_recipe: dict[str, Any], resume: bool, overwrite: bool) -> RunLock:
        """Lock the folder for this run, then reuse it for ``resume``, empty it for ``overwrite``, or create it.

        The checks run once before anything is written (a refused folder gets no lock file) and again
        under the lock, since another run may have started on the same folder in between.
        """
        if resume and overwrite:
            raise RunFolderError("--resume and --overwrite exclude each other")
        self._check(resolved_recipe, resume, overwrite)
        self.root.mkdir(parents=True, exist_ok=True)
        lock = RunLock.acquire(self.root / LOCK)
        try:
            self._check(resolved_recipe, resume, overwrite)
            if resume:
                remove_partial_writes(self.root)  # e.g. metrics.jsonl's, killed while replaced
                return lock
            for name in self._entries():  # all of them run entries (checked): what --overwrite deletes
                entry = self.root / name
                if entry.is_dir():
                    shutil.rmtree(entry)
                else:
                    entry.unlink()
            self.marker.write_text(f"{uuid.uuid4().hex}\n", encoding="utf-8")
            self.recipe.write_text(json.dumps(resolved_recipe, indent=2, sort_keys=True) + "\n", encoding="utf-8")
        except BaseException:
            lock.release()
            raise
        return lock

    def _entries(self) -> list[str]:
        """Names at the top level of the folder, the lock file aside (empty when there is no folder)."""
        if not self.root.is_dir():
            return []
        return sorted(p.name for p in self.root.iterdir() if p.name != LOCK)

    def _check(self, resolved_recipe: dict[str, Any], resume: bool, overwrite: bool) -> None:
        """Raise RunFolderError when the folder cannot be used as asked; writes nothing."""
        if self.root.exists() and not self.root.is_dir():
            raise RunFolderError(f"{self.root} is a file, not a folder; choose another --out")
        if resume:
            if not self.marker.is_file():
                raise RunFolderError(
                    f"{self.root}: nothing to resume (no {MARKER}: not a LetsMap run folder); run without --resume"
                )
            try:
                saved = json.loads(self.recipe.read_text(encoding="utf-8")) if self.recipe.is_file() else {}
            except (json.JSONDecodeError, UnicodeDecodeError) as error:
                raise RunFolderError(
                    f"{self.recipe}: damaged ({error}), so the run's recipe is unknown; restore it, or start over "
                    "with --overwrite"
                ) from None
            if saved != resolved_recipe:
                changed = sorted(k for k in {*saved, *resolved_recipe} if saved.get(k) != resolved_recipe.get(k))
                raise RunFolderError(
                    f"{self.root}: the recipe differs from the one this run started with (sections: "
                    f"{', '.join(changed)}); resume with the same recipe, or use --overwrite or another --out"
                )
            return
        entries = self._entries()
        if not entries:
            return
        if not overwrite:
            raise RunFolderError(f"{self.root} exists; pass --resume to continue it or --overwrite to replace it")
        root, here = self.root.resolve(), Path.cwd().resolve()
        if root == here or root in here.parents:
            raise RunFolderError(f"{self.root} is the working directory or contains it; refusing to delete it")
        if not self.marker.is_file():
            raise RunFolderError(
                f"{self.root} is not empty and not a LetsMap run folder (no {MARKER}); refusing to delete it"
            )
        foreign = [name for name in entries if not is_run_entry(name) or (self.root / name).is_symlink()]
        if foreign:
            raise RunFolderError(
                f"{self.root} holds entries no run writes ({', '.join(foreign)}); refusing to delete it: "
                "move them away or choose another --out"
            )
