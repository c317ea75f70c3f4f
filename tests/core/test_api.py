"""The public plugin API: built-ins import only ``letsmap.api`` from the core; ``spec`` writes the kind once."""

from __future__ import annotations

import ast
from pathlib import Path
from typing import Literal

import pytest
from pydantic import BaseModel

import letsmap.api as api
from letsmap.registry import RegistryBuilder, RegistryError

PLUGINS = Path(__file__).parents[2] / "plugins"


def core_imports(source: str) -> list[tuple[int, str]]:
    """(line, module) of every absolute import of a ``letsmap`` module, at any depth of the code."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module is not None:
            modules = [f"letsmap.{a.name}" for a in node.names] if node.module == "letsmap" else [node.module]
            found += [(node.lineno, module) for module in modules]
    return [(line, m) for line, m in found if m == "letsmap" or m.startswith("letsmap.")]


def test_the_walker_sees_every_form_of_core_import() -> None:
    source = (
        "import letsmap.model\nfrom letsmap import parts, api\nfrom . import sibling\n"
        "def f():\n    from letsmap.geometry.voxels import lift_uniform\n"
        "if True:\n    import torch, letsmap\n"
    )
    assert core_imports(source) == [
        (1, "letsmap.model"), (2, "letsmap.parts"), (2, "letsmap.api"), (5, "letsmap.geometry.voxels"), (7, "letsmap"),
    ]  # fmt: skip


def test_every_builtin_imports_only_the_api_from_the_core() -> None:
    modules = sorted(PLUGINS.rglob("*.py"))
    assert len(modules) > 20
    offending = [
        f"{path.relative_to(PLUGINS.parent)}:{line}: {module}"
        for path in modules
        for line, module in core_imports(path.read_text(encoding="utf-8"))
        if module != "letsmap.api"
    ]
    assert not offending, "built-ins import only letsmap.api from the core:\n" + "\n".join(offending)


def test_no_core_module_imports_a_builtin_plugin() -> None:
    """The core names slots and roles; the built-ins register through entry points like any other package."""
    core = PLUGINS.parent / "letsmap"
    modules = sorted(core.rglob("*.py"))
    assert len(modules) > 50
    offending = [
        f"{path.relative_to(core.parent)}:{line}: {module}"
        for path in modules
        for line, module in core_imports(path.read_text(encoding="utf-8"))
        if module == "letsmap.builtins" or module.startswith("letsmap.builtins.")
    ]
    assert not offending, "the core imports no built-in plugin:\n" + "\n".join(offending)


def test_every_exported_name_resolves() -> None:
    assert len(set(api.__all__)) == len(api.__all__)
    assert all(hasattr(api, name) for name in api.__all__)


class _Config(BaseModel):
    kind: Literal["toy_api"] = "toy_api"


class _NoLiteral(BaseModel):
    kind: str = "toy_api"


class _TwoKinds(BaseModel):
    kind: Literal["toy_a", "toy_b"] = "toy_a"


class _NoKind(BaseModel):
    name: str = "toy_api"


def test_spec_reads_the_kind_from_the_config_literal() -> None:
    made = api.spec(_Config, dict, "a toy", provides=api.Provides(head_role="bev"), capabilities={"k": 1})
    assert (made.kind, made.config, made.factory, made.summary, dict(made.capabilities)) == (
        "toy_api", _Config, dict, "a toy", {"k": 1}
    )
    assert made.provides.head_role == "bev" and made.requirements(_Config()) == api.Requires()


@pytest.mark.parametrize("config", [_NoLiteral, _TwoKinds, _NoKind])
def test_spec_refuses_a_config_without_one_kind_literal(config: type[BaseModel]) -> None:
    with pytest.raises(api.SpecError, match=f"config {config.__name__} needs a field kind: Literal"):
        api.spec(config, dict)


def test_requires_may_be_a_function_of_the_config() -> None:
    made = api.spec(_Config, dict, requires=lambda config: api.Requires(heads={config.kind: "rgb"}))
    assert made.requirements(_Config()).heads == {"toy_api": "rgb"}


def test_a_misspelled_capability_is_an_error_when_the_plugin_declares_it() -> None:
    with pytest.raises(ValueError, match="masks"):
        api.Requires(masks=True)
    with pytest.raises(ValueError, match="head_role"):  # roles are an open set of names, but names
        api.Provides(head_role="Semantic BEV")
    assert api.Provides(head_role="semantic").head_role == "semantic"  # a role of a plugin's own


def test_registration_refuses_requires_that_are_not_typed() -> None:
    malformed = api.PluginSpec("toy_api", _Config, dict, requires={"masking": True})  # type: ignore[arg-type]
    with pytest.raises(RegistryError, match="needs requires = Requires"):
        RegistryBuilder().add("pretext", malformed, "dist-a")
