"""Every recipe and sweep file under ``recipes/``, told apart by name, and the run command each must begin with.

Sweeps are the files named ``*.sweep.toml`` / ``*.sweep.json`` (the convention of every recipe folder);
every other ``.toml`` / ``.json`` file under ``recipes/`` is a recipe.
"""

from __future__ import annotations

from pathlib import Path

from letsmap.recipe import RECIPE_SUFFIXES

REPO = Path(__file__).resolve().parents[2]
RECIPES = REPO / "recipes"
PAPER = RECIPES / "paper"
SWEEP_MARK = ".sweep"


def is_sweep(path: Path) -> bool:
    """``labels.sweep.toml`` is a sweep, ``labels.toml`` a recipe."""
    return Path(path.stem).suffix == SWEEP_MARK


def files_under(folder: Path) -> list[Path]:
    """Recipe and sweep files below ``folder`` (recursive), sorted."""
    return sorted(p for suffix in RECIPE_SUFFIXES for p in folder.rglob(f"*{suffix}") if p.is_file())


def recipe_files(folder: Path = RECIPES) -> list[Path]:
    return [p for p in files_under(folder) if not is_sweep(p)]


def sweep_files(folder: Path = RECIPES) -> list[Path]:
    return [p for p in files_under(folder) if is_sweep(p)]


def run_command(path: Path) -> str:
    """The command a file's first line must give: ``letsmap recipe run`` or ``letsmap experiment run`` + its path."""
    verb = "experiment run" if is_sweep(path) else "recipe run"
    return f"letsmap {verb} {path.relative_to(REPO).as_posix()}"


def label(path: Path) -> str:
    """Test id: the path below the repository root."""
    return path.relative_to(REPO).as_posix()
