"""letsmap's pytest plugin (entry point group ``pytest11``): every test taking ``letsmap_kind`` runs once per
registered kind of the providers its class names (``KindConformance.providers``), every test taking
``letsmap_backbone_path`` once per backbone kind of them and path the model takes (``BACKBONE_PATHS``)."""

from __future__ import annotations

from functools import cache
from typing import TYPE_CHECKING

import pytest

if TYPE_CHECKING:
    from letsmap.plugin_manager import LoadedPlugins
    from letsmap.registry import Registry

NO_KIND = "letsmap_no_kind"  # the marker of a test left without parameters: deselected, not skipped


@cache
def loaded() -> LoadedPlugins:
    """Every plugin the environment autoloads, loaded on first use: a test run without conformance tests
    (any project's, since this plugin loads wherever letsmap is installed) never imports torch."""
    from letsmap.plugin_manager import load_plugins

    return load_plugins()


def registered() -> Registry:
    return loaded().registry


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", f"{NO_KIND}: a letsmap conformance test with no kind to run on (deselected)")


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    providers = getattr(metafunc.cls, "providers", None)
    if "letsmap_kind" in metafunc.fixturenames:
        kinds = [entry for entry in registered() if providers is None or entry.provider in providers]
        metafunc.parametrize("letsmap_kind", kinds, ids=[f"{entry.slot}-{entry.spec.kind}" for entry in kinds])
    if "letsmap_backbone_path" in metafunc.fixturenames:
        from letsmap.testing.backbone_paths import BACKBONE_PATHS

        backbones = [e for e in registered() if e.slot == "backbone" and (providers is None or e.provider in providers)]
        params = [pytest.param((entry, path), id=f"{entry.spec.kind}-{path}")
                  for entry in backbones for path in BACKBONE_PATHS]  # fmt: skip
        # a package without backbones: no test at all rather than one skipped for an empty parameter set
        metafunc.parametrize("letsmap_backbone_path", params or [pytest.param(None, marks=pytest.mark.letsmap_no_kind)])


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    left = [item for item in items if item.get_closest_marker(NO_KIND) is not None]
    if left:
        config.hook.pytest_deselected(items=left)
        items[:] = [item for item in items if item.get_closest_marker(NO_KIND) is None]
