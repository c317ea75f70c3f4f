"""What a user installs: the wheel holds one top-level package, ``letsmap`` (the built-ins as
``letsmap.builtins``), so a ``plugins/`` folder in the working directory shadows nothing."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from letsmap.plugin_manager import load_plugins

REPO = Path(__file__).resolve().parents[2]
BUILTIN_KINDS = [(entry.slot, entry.spec.kind) for entry in load_plugins(autoload=False).registry]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``pip wheel`` of a copy of the sources (so no build/ folder lands in the repository)."""
    source, out = tmp_path_factory.mktemp("source"), tmp_path_factory.mktemp("wheel")
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(REPO / name, source / name)
    for name in ("letsmap", "plugins"):
        shutil.copytree(REPO / name, source / name, ignore=shutil.ignore_patterns("__pycache__"))
    command = [sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation", "-w", str(out)]
    built = subprocess.run([*command, str(source)], capture_output=True, text=True, timeout=300)
    assert built.returncode == 0, built.stderr
    return next(out.glob("letsmap-*.whl"))


@pytest.mark.slow
def test_the_wheel_installs_only_letsmap_with_every_source_file(wheel: Path) -> None:
    names = zipfile.ZipFile(wheel).namelist()
    assert {name.split("/")[0] for name in names} == {"letsmap", "letsmap-0.1.0.dist-info"}
    installed_as = {"letsmap": "letsmap", "plugins": "letsmap/builtins"}
    sources = {f"{installed_as[top]}/{p.relative_to(REPO / top).as_posix()}" for top in installed_as
               for p in (REPO / top).rglob("*.py")}  # fmt: skip
    assert sources - set(names) == set()  # a package missing from pyproject's list would be missing here
    entry_points = zipfile.ZipFile(wheel).read("letsmap-0.1.0.dist-info/entry_points.txt").decode()
    modules = [line.split(" = ")[1] for line in entry_points.splitlines() if line.startswith(("backbones", "heads"))]
    assert modules and all(module.startswith("letsmap.builtins.") for module in modules)


def _plugins_table(cwd: Path, env: dict[str, str]) -> str:
    """``letsmap plugins`` from ``cwd``, which holds a ``plugins/`` package of the user's own."""
    (cwd / "plugins").mkdir()
    (cwd / "plugins" / "__init__.py").write_text("")
    command = [sys.executable, "-m", "letsmap.cli", "--no-plugins", "plugins"]
    listed = subprocess.run(command, cwd=cwd, capture_output=True, text=True, env=env, timeout=120)
    assert listed.returncode == 0, listed.stderr
    return listed.stdout


def _missing_kinds(table: str) -> list[tuple[str, str]]:
    rows = [[cell.strip() for cell in line.split("│")] for line in table.splitlines()]
    return [(slot, kind) for slot, kind in BUILTIN_KINDS if not any(row[1:3] == [slot, kind] for row in rows)]


@pytest.mark.slow
def test_a_plugins_folder_in_the_working_directory_shadows_no_builtin_of_the_installed_wheel(
    wheel: Path, tmp_path: Path
) -> None:
    site, work = tmp_path / "site", tmp_path / "work"
    command = [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--target", str(site), str(wheel)]
    installed = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert installed.returncode == 0, installed.stderr
    work.mkdir()
    env = {**os.environ, "PYTHONPATH": str(site), "OMP_NUM_THREADS": "1"}
    where = subprocess.run([sys.executable, "-c", "import letsmap; print(letsmap.__file__)"], cwd=work, env=env,
                           capture_output=True, text=True)  # fmt: skip
    assert Path(where.stdout.strip()).is_relative_to(site)  # the wheel's letsmap, not the checkout's
    assert _missing_kinds(_plugins_table(work, env)) == []


@pytest.mark.slow
def test_a_plugins_folder_in_the_working_directory_shadows_no_builtin_of_the_checkout(tmp_path: Path) -> None:
    """The same with the installation the tests run on (an editable one, in development)."""
    assert len(BUILTIN_KINDS) >= 20
    assert _missing_kinds(_plugins_table(tmp_path, {**os.environ, "OMP_NUM_THREADS": "1"})) == []
