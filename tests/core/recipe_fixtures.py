"""A valid toy recipe (as a dict) and a registry that knows the toy kinds."""

from __future__ import annotations

import copy
from typing import Any

from letsmap.plugin_manager import LoadedPlugins, load_plugins
from tests.core import toy_plugins

TOY_RECIPE: dict[str, Any] = {
    "name": "toy",
    "data": {"kind": "toy_dataset"},
    "model": {
        "backbone": {"kind": "toy_backbone", "depth": 2},
        "geometric": {"adapter": {"kind": "toy_adapter"}, "field": {"kind": "toy_field"}},
        "lifting": {"kind": "toy_lifting"},
        "heads": {"bev": {"kind": "toy_head"}},
    },
    "stages": [{"name": "pretrain", "mode": "pretrain", "pretext": [{"kind": "toy_pretext"}]}],
}


def toy_recipe() -> dict[str, Any]:
    return copy.deepcopy(TOY_RECIPE)


def toy_plugins_loaded() -> LoadedPlugins:
    return load_plugins(autoload=False, extra_modules=[toy_plugins])
