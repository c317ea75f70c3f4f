"""Recipe-level swaps (lifting, backbone, pathways) and which modules receive gradients."""

from __future__ import annotations

from typing import Any

import pytest
import torch
from scene import street_batch
from tiny import model_section, pretext_config

from letsmap.data.batch import Batch
from letsmap.model import LetsMapModel, build_model, build_pretexts
from letsmap.registry import Registry

PRETRAIN = [{"kind": "photometric", "num_patches": 8}, {"kind": "tmae", "mask_patch": 32}]
FINETUNE = [{"kind": "bev_ce"}]


def _run(model: LetsMapModel, batch: Batch, registry: Registry, pretexts: list[dict[str, Any]]) -> torch.Tensor:
    tasks = build_pretexts([pretext_config(registry, p) for p in pretexts], registry)
    loss = sum(task(model, batch).loss for task in tasks)
    loss.backward()
    return loss


def _grads(model: LetsMapModel) -> dict[str, bool]:
    """Parameter name -> whether it received a non-zero gradient."""
    return {n: p.grad is not None and bool(p.grad.abs().sum() > 0) for n, p in model.named_parameters()}


def _module_has_grad(grads: dict[str, bool], prefix: str) -> bool:
    return any(g for n, g in grads.items() if n.startswith(prefix + "."))


@pytest.mark.parametrize(
    ("changes", "pretexts"),
    [
        ({}, PRETRAIN + FINETUNE),
        ({"lifting": {"kind": "depth_distribution", "bins": 16}}, PRETRAIN + FINETUNE),
        ({"semantic": None}, [PRETRAIN[0], *FINETUNE]),  # L2: geometric pathway only, lifts its features
        ({"geometric": None}, [PRETRAIN[1], *FINETUNE]),  # semantic pathway only: no density
        ({"heads": {"bev": {"kind": "bev", "collapse": "conv", "hidden": 16}}}, FINETUNE),
    ],
    ids=["paper", "depth-distribution-lifting", "no-semantic-pathway", "no-geometric-pathway", "conv-height-collapse"],
)
def test_recipe_variants_build_and_train(registry: Registry, street: Batch, changes: dict, pretexts: list) -> None:
    model = build_model(model_section(registry, **changes), registry)
    loss = _run(model, street, registry, pretexts)
    assert torch.isfinite(loss)
    assert model.predict_bev(street).logits.shape == (1, 8, 16, 16)
    if model.geometric is not None:
        depth = model.predict_depth(street)
        assert depth.shape == (1, 64, 192) and torch.isfinite(depth).all()


def test_dinov2_backbone_is_a_recipe_change(registry: Registry) -> None:
    batch = street_batch(height=224, width=224, steps=2, cameras=1)
    backbone = {"kind": "dinov2", "variant": "tiny"}
    model = build_model(model_section(registry, backbone=backbone), registry)
    assert model.backbone.mask_granularity == 14
    loss = _run(model, batch, registry, [{"kind": "photometric", "num_patches": 4}, {"kind": "tmae", "mask_patch": 28}])
    assert torch.isfinite(loss)


def test_pretraining_reaches_both_pathways_and_never_the_frozen_encoder(registry: Registry, street: Batch) -> None:
    model = build_model(model_section(registry), registry)
    _run(model, street, registry, PRETRAIN)
    grads = _grads(model)
    assert not any(p.requires_grad for p in model.backbone.encoder.parameters())
    assert not _module_has_grad(grads, "backbone.encoder")
    for prefix in ("geometric.adapter", "geometric.field", "semantic.adapter", "heads.rgb"):
        assert _module_has_grad(grads, prefix), prefix
    assert not _module_has_grad(grads, "heads.bev")
    assert model.default_trainable("pretrain") == ["geometric", "semantic", "lifting", "heads.rgb"]


@pytest.mark.parametrize("trainable", [None, ["semantic", "heads.bev"], ["heads.bev"]])
def test_finetuning_updates_exactly_the_trainable_modules(
    registry: Registry, street: Batch, trainable: list[str] | None
) -> None:
    model = build_model(model_section(registry), registry)
    model.set_mode("finetune")
    prefixes = trainable or model.default_trainable("finetune")
    for name, parameter in model.named_parameters():  # what the engine does with a stage's `trainable`
        parameter.requires_grad_(any(name.startswith(p + ".") for p in prefixes))
    _run(model, street, registry, FINETUNE)
    grads = _grads(model)
    for name, has_grad in grads.items():
        assert has_grad == any(name.startswith(p + ".") for p in prefixes) or _unused(name), name


def _unused(name: str) -> bool:
    """Parameters that no BEV forward reads: the RGB head and the (unmasked) semantic mask token."""
    return name.startswith("heads.rgb.") or name == "semantic.adapter.mask_token"
