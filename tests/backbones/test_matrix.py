"""The registry is the test matrix: every registered backbone kind passes the same contract tests.

Each kind is built at its ``tiny`` variant (part of the contract in ``letsmap.backbone``).
"""

from __future__ import annotations

import pytest
import torch

from letsmap.backbone import Backbone
from letsmap.plugin_manager import load_plugins

REGISTRY = load_plugins(autoload=False).registry
KINDS = REGISTRY.kinds("backbone")


def build(kind: str, frozen: bool = False) -> Backbone:
    spec = REGISTRY.spec("backbone", kind)
    return REGISTRY.build("backbone", spec.config(variant="tiny", frozen=frozen))


def inputs(backbone: Backbone, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Two non-square images ``[2, 3, m, 2m]`` and a mask with about half of its cells set."""
    m, g = backbone.input_multiple, backbone.mask_granularity
    generator = torch.Generator().manual_seed(seed)
    images = torch.rand(2, 3, m, 2 * m, generator=generator)
    mask = torch.rand(2, m // g, 2 * m // g, generator=generator) < 0.5
    return images, mask


def test_builtin_backbones_are_registered() -> None:
    assert {"dinov2", "resnet", "efficientnet"} <= set(KINDS)


@pytest.mark.parametrize("kind", KINDS)
def test_shapes_match_contract_and_capabilities(kind: str) -> None:
    backbone = build(kind).eval()
    caps = REGISTRY.spec("backbone", kind).capabilities
    images, mask = inputs(backbone)
    features = backbone(images, mask)
    n, _, h, w = images.shape
    assert tuple(caps["strides"]) == backbone.strides == (8, 16, 32)
    assert tuple(caps["channels_by_variant"]["tiny"]) == backbone.channels
    assert caps["mask_granularity"] == backbone.mask_granularity
    assert [tuple(f.shape) for f in features] == [
        (n, c, h // s, w // s) for c, s in zip(backbone.channels, backbone.strides, strict=True)
    ]
    assert all(torch.isfinite(f).all() for f in features)


@pytest.mark.parametrize("kind", KINDS)
def test_every_parameter_gets_a_gradient_when_unfrozen(kind: str) -> None:
    torch.manual_seed(0)
    backbone = build(kind, frozen=False).train()
    images, mask = inputs(backbone)
    sum(f.square().mean() for f in backbone(images, mask)).backward()
    # a ViT that drops the masked patches (dinov2's default) never reads its mask token (kept for checkpoints)
    unused = {"encoder.mask_token"} if getattr(backbone, "masked_patches", None) == "dropped" else set()
    for name, param in backbone.named_parameters():
        if name in unused:
            continue
        assert param.grad is not None, name
        assert torch.isfinite(param.grad).all() and param.grad.abs().sum() > 0, name


@pytest.mark.parametrize("kind", KINDS)
def test_frozen_encoder_stays_frozen_and_in_eval(kind: str) -> None:
    backbone = build(kind, frozen=True)
    backbone.train()  # as a parent module would
    assert not any(m.training for m in backbone.encoder.modules())
    assert not any(p.requires_grad for p in backbone.encoder.parameters())
    images, mask = inputs(backbone)
    features = backbone(images, mask)
    trainable = [p for p in backbone.parameters() if p.requires_grad]
    if trainable:  # layers added on top of the encoder (e.g. a ViT's reassembly) still learn
        sum(f.mean() for f in features).backward()
        assert all(p.grad is not None for p in trainable)
    else:
        assert not any(f.requires_grad for f in features)
    assert all(p.grad is None for p in backbone.encoder.parameters())


@pytest.mark.parametrize("kind", KINDS)
def test_deterministic(kind: str) -> None:
    torch.manual_seed(3)
    first = build(kind).eval()
    torch.manual_seed(3)
    second = build(kind).eval()
    images, mask = inputs(first)
    with torch.no_grad():
        a, again, b = first(images, mask), first(images, mask), second(images, mask)
    assert all(torch.equal(x, y) for x, y in zip(a, again, strict=True))
    assert all(torch.equal(x, y) for x, y in zip(a, b, strict=True))


@pytest.mark.parametrize("kind", KINDS)
def test_mask_changes_features_and_empty_mask_does_not(kind: str) -> None:
    backbone = build(kind).eval()
    images, mask = inputs(backbone)
    with torch.no_grad():
        plain = backbone(images)
        empty = backbone(images, torch.zeros_like(mask))
        masked = backbone(images, mask)
    assert all(torch.equal(x, y) for x, y in zip(plain, empty, strict=True))
    assert all((x - y).abs().max() > 1e-3 * x.abs().max() for x, y in zip(plain, masked, strict=True))


@pytest.mark.parametrize("kind", KINDS)
def test_bad_inputs_are_refused_with_the_expected_shape(kind: str) -> None:
    backbone = build(kind).eval()
    images, mask = inputs(backbone)
    m = backbone.input_multiple
    with pytest.raises(ValueError, match=f"multiples of {m}"):
        backbone(images[..., : m - 2])
    with pytest.raises(ValueError, match="mask must be bool"):
        backbone(images, mask[:, :-1])
    with pytest.raises(ValueError, match="mask must be bool"):
        backbone(images, mask.float())
