"""The output folder of one run and its rules: never clobbered unless asked, resumable.

Layout under ``--out`` (default ``runs/<recipe name>``)::

    recipe.json            the resolved recipe (defaults filled in)
    labels/<stage>.json    the labelled ids a finetuning stage used, and how they were chosen
    checkpoints/<stage>/   step_<n>.safetensors (last K), best.safetensors (finetuning: highest mIoU;
                           pretraining: lowest validation pretext loss), final.safetensors
    metrics.jsonl          one JSON object per logged step and per evaluation
    eval/<stage>.json|md   every evaluation of the stage and the priors ("prior: ..." rows, see
                           letsmap.engine.priors), Markdown in the paper's table layout
    pictures/<stage>/step_<n>/   PNGs of each evaluation
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any


class RunFolderError(Exception):
    """The output folder cannot be used as asked (exists, or nothing to resume)."""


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

    def prepare(self, resolved_recipe: dict[str, Any], resume: bool, overwrite: bool) -> None:
        """Create the folder, or reuse it for ``resume``, or clear it for ``overwrite``."""
        if resume and overwrite:
            raise RunFolderError("--resume and --overwrite exclude each other")
        exists = self.root.exists() and any(self.root.iterdir())
        if resume:
            if not self.recipe.is_file():
                raise RunFolderError(f"{self.root}: nothing to resume (no recipe.json); run without --resume")
            saved = json.loads(self.recipe.read_text(encoding="utf-8"))
            if saved != resolved_recipe:
                changed = sorted(k for k in {*saved, *resolved_recipe} if saved.get(k) != resolved_recipe.get(k))
                raise RunFolderError(
                    f"{self.root}: the recipe differs from the one this run started with (sections: "
                    f"{', '.join(changed)}); resume with the same recipe, or use --overwrite or another --out"
                )
            return
        if exists and not overwrite:
            raise RunFolderError(f"{self.root} exists; pass --resume to continue it or --overwrite to replace it")
        if exists:
            if not self.recipe.is_file():
                raise RunFolderError(f"{self.root} is not empty and not a LetsMap run folder; refusing to delete it")
            shutil.rmtree(self.root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.recipe.write_text(json.dumps(resolved_recipe, indent=2, sort_keys=True) + "\n", encoding="utf-8")
