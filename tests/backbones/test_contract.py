"""The Backbone contract is enforced: where a class is defined, where it is built, by the kit and by validate."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import torch
from torch import Tensor, nn

from letsmap.backbone import Backbone, InputMaskedBackbone, output_problems
from letsmap.engine.preflight import run_problems
from letsmap.model import build_model
from letsmap.plugin_manager import load_plugins
from letsmap.recipe import load_recipe
from letsmap.testing.backbone_paths import BACKBONE_PATHS, BackboneMaker, ContractError
from tests.backbones import contract_plugins
from tests.engine.engine_fixtures import TINY_REAL

REGISTRY = load_plugins(autoload=False, extra_modules=[contract_plugins]).registry
PROVIDER = "tests.backbones.contract_plugins"


def maker(kind: str) -> BackboneMaker:
    return BackboneMaker(REGISTRY.get("backbone", kind), REGISTRY, {})


def test_a_subclass_defining_forward_is_refused_naming_the_class() -> None:
    with pytest.raises(TypeError, match="OwnForward defines forward, which only letsmap.api.Backbone may"):

        class OwnForward(InputMaskedBackbone):
            def forward(self, images: Tensor) -> list[Tensor]:
                return self.encoder(images)


def test_a_backbone_without_masked_encoding_cannot_be_built_and_the_error_names_the_method() -> None:
    with pytest.raises(TypeError, match="masked_encoder_maps"):
        contract_plugins.DocsOnlyBackbone(contract_plugins.TinyCnn((8, 16, 32)), (8, 16, 32), 32, False)


@pytest.mark.parametrize("path", BACKBONE_PATHS)
def test_the_docs_only_backbone_fails_every_path_of_the_kit_naming_masked_encoder_maps(path: str, tmp_path) -> None:
    with pytest.raises(ContractError, match=r"backbone 'docs_only' \(tests.backbones.contract_plugins\).*"
                                            "masked_encoder_maps"):  # fmt: skip
        BACKBONE_PATHS[path](maker("docs_only"), tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("kind", "message"),
    [("misdeclared", r"declare channels \[8, 16, 99\] \(channels_by_variant\['tiny'\]\) at strides \[8, 16, 32\], "
                     r"but it outputs channels \[8, 16, 32\]"),
     ("lying", r"map 2 \(stride 32\) is \[1, 24, 1, 1\], but channels \[8, 16, 32\]")],
)  # fmt: skip
def test_channels_other_than_declared_fail_validate_naming_the_plugin(kind: str, message: str, tmp_path: Path) -> None:
    recipe = load_recipe(TINY_REAL, REGISTRY, [f'model.backbone={{kind = "{kind}"}}']).recipe
    problems = run_problems(recipe, REGISTRY, build_model)
    found = [p for p in problems if p.startswith(f"model.backbone ('{kind}', plugin {PROVIDER}): ")]
    assert any(re.search(message, problem) for problem in found), problems
    with pytest.raises(ContractError, match=message):  # and the kit says the same
        BACKBONE_PATHS["builds"](maker(kind), tmp_path)


@pytest.mark.slow
def test_the_builtin_backbones_output_their_declared_channels_on_the_meta_device() -> None:
    """What validate checks, at each kind's defaults (DINOv2's ViT-B/14 too: shapes only, no memory)."""
    for kind in ("dinov2", "resnet", "efficientnet"):
        entry = REGISTRY.get("backbone", kind)
        config = entry.spec.config()
        with torch.device("meta"):
            backbone = REGISTRY.build("backbone", config)
        assert output_problems(backbone, entry.spec.capabilities, config) == [], kind


class Recording(nn.Module):
    """An encoder that keeps what it was given."""

    def forward(self, x: Tensor) -> list[Tensor]:
        self.seen = x
        return [x[:, :1, ::s, ::s].expand(-1, 2, -1, -1) for s in (8, 16, 32)]


def test_mean_and_std_are_the_backbones_own_and_applied_before_the_encoder() -> None:
    encoder = Recording()
    backbone = InputMaskedBackbone(encoder, (2, 2, 2), 32, False, mean=(0.5, 0.5, 0.5), std=(0.25, 0.25, 0.25))
    backbone(torch.full((1, 3, 32, 32), 0.75))
    assert torch.equal(encoder.seen, torch.ones(1, 3, 32, 32))  # (0.75 - 0.5) / 0.25
    assert "pixel_mean" not in backbone.state_dict()  # a property of the kind, not of its checkpoints
    with pytest.raises(ValueError, match="mean and std are 3 values"):
        InputMaskedBackbone(Recording(), (2, 2, 2), 32, False, std=(0.0, 1.0, 1.0))


def test_the_encoder_given_to_the_base_is_what_frozen_fixes() -> None:
    backbone: Backbone = InputMaskedBackbone(contract_plugins.TinyCnn((8, 16, 32)), (8, 16, 32), 32, True)
    assert backbone.frozen and not any(p.requires_grad for p in backbone.encoder.parameters())


def test_the_slot_probe_names_the_map_that_is_off() -> None:
    from letsmap.testing.probes import backbone as probe

    with pytest.raises(AssertionError, match=r"InputMaskedBackbone on images \[2, 3, 32, 64\]: map 2 \(stride 32\)"):
        probe(REGISTRY.build("backbone", contract_plugins.LyingConfig()))


def test_the_kit_says_why_a_package_whose_backbone_defines_forward_registers_nothing(tmp_path, monkeypatch) -> None:
    from letsmap.testing import conformance
    from tests.core.test_plugins import write_distribution

    source = (
        "from letsmap.api import InputMaskedBackbone\n"
        "class OwnForward(InputMaskedBackbone):\n"
        "    def forward(self, images):\n"
        "        return self.encoder(images)\n"
    )
    write_distribution(tmp_path, "own-forward", {"b": "own_forward"}, {"own_forward": source})
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.warns(Warning, match="own-forward"):
        loaded = load_plugins(autoload=True)
    monkeypatch.setattr(conformance, "loaded", lambda: loaded)
    monkeypatch.setattr(conformance, "registered", lambda: loaded.registry)
    kit = type("Kit", (conformance.KindConformance,), {"providers": ("own-forward",)})()
    with pytest.raises(AssertionError, match="no kinds registered by own-forward:\n.*OwnForward defines forward"):
        kit.test_every_provider_registers_kinds()
