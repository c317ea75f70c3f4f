"""letsmap's pytest plugin (entry point group ``pytest11``): every test taking ``letsmap_kind`` runs once per
registered kind of the providers its class names (``KindConformance.providers``)."""

from __future__ import annotations

from functools import cache
from typing import TYPE_CHECKING

import pytest

if TYPE_CHECKING:
    from letsmap.registry import Registry


@cache
def registered() -> Registry:
    """Every plugin the environment autoloads, loaded on first use: a test run without conformance tests
    (any project's, since this plugin loads wherever letsmap is installed) never imports torch."""
    from letsmap.plugin_manager import load_plugins

    return load_plugins().registry


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    if "letsmap_kind" not in metafunc.fixturenames:
        return
    providers = getattr(metafunc.cls, "providers", None)
    kinds = [entry for entry in registered() if providers is None or entry.provider in providers]
    metafunc.parametrize("letsmap_kind", kinds, ids=[f"{entry.slot}-{entry.spec.kind}" for entry in kinds])
