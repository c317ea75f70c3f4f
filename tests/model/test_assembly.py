"""Recipe-level swaps (lifting, backbone, pathways) and which modules receive gradients."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest
import torch

from letsmap.data.batch import Batch
from letsmap.engine.checkpoint import Checkpoint
from letsmap.engine.preflight import RecipeRunError
from letsmap.engine.runner import load_model_keys
from letsmap.model import LetsMapModel, build_model, build_pretexts
from letsmap.parts import run_pretexts
from letsmap.recipe import VoxelGridConfig
from letsmap.registry import Registry
from tests.model.scene import street_batch
from tests.model.tiny import model_section, pretext_config

PRETRAIN = [{"kind": "photometric", "num_patches": 8}, {"kind": "tmae", "mask_patch": 32}]
FINETUNE = [{"kind": "bev_ce"}]


def _run(model: LetsMapModel, batch: Batch, registry: Registry, pretexts: list[dict[str, Any]]) -> torch.Tensor:
    tasks = build_pretexts([pretext_config(registry, p) for p in pretexts], registry)
    loss = sum(out.loss for out in run_pretexts(model, tasks, batch))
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


def test_the_recipe_names_the_heads_that_train_in_finetuning(registry: Registry) -> None:
    model = build_model(model_section(registry, finetune_heads=["rgb", "bev"]), registry)
    assert model.default_trainable("finetune")[-2:] == ["heads.rgb", "heads.bev"]
    assert not any(prefix.startswith("heads.") for prefix in model.default_trainable("pretrain"))


GEOMETRY_ONLY = {"semantic": None, "lifting": None, "voxel_grid": None, "heads": {}}


def test_a_geometry_only_model_needs_no_lifting_nor_voxel_grid(registry: Registry, street: Batch) -> None:
    model = build_model(model_section(registry, **GEOMETRY_ONLY), registry)
    assert model.lifting is None and model.grid is None and not model.heads
    assert "lifting" not in model.default_trainable("pretrain")
    assert torch.isfinite(_run(model, street, registry, [PRETRAIN[0]]))  # photometric: the field alone
    assert model.predict_depth(street).shape == (1, 64, 192)
    with pytest.raises(ValueError, match=r"no lifting .*model\.lifting"):
        model.predict_bev(street)


@pytest.mark.parametrize(
    ("changes", "needs"),
    [
        ({"heads": {"rgb": {"kind": "rgb"}}}, "model.heads.rgb"),
        ({"semantic": {"adapter": {"kind": "masked_conv", "width": 16}}}, "model.semantic"),
        ({"voxel_grid": {"voxel_size": 1.0}}, "model.voxel_grid"),
    ],
)
def test_without_lifting_what_reads_voxels_is_a_recipe_error(registry: Registry, changes: dict, needs: str) -> None:
    with pytest.raises(ValueError, match=rf"model\.lifting is not set, but {re.escape(needs)} need it"):
        model_section(registry, **{**GEOMETRY_ONLY, **changes})


def test_a_lifting_without_a_voxel_grid_takes_the_default_grid(registry: Registry) -> None:
    assert model_section(registry, voxel_grid=None).voxel_grid == VoxelGridConfig()


@pytest.mark.parametrize(("routing", "reaches_field"), [("semantic_only", False), ("both_pathways", True)])
def test_tmae_trains_the_density_field_only_when_the_pathways_share_gradients(
    registry: Registry, street: Batch, routing: str, reaches_field: bool
) -> None:
    model = build_model(model_section(registry, pretrain_lifting_gradient=routing), registry)
    model.set_mode("pretrain")
    (tmae,) = build_pretexts([pretext_config(registry, {"kind": "tmae", "mask_patch": 32})], registry)
    run_pretexts(model, [tmae], street)[0].loss.backward()
    field_grads = [p.grad for p in model.geometric.field.parameters()]
    assert any(g is not None and g.abs().sum() > 0 for g in field_grads) == reaches_field
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.semantic.parameters())


@pytest.mark.parametrize(("routing", "tmae_reaches_encoder"), [("both_pathways", True), ("geometric_only", False)])
def test_a_trainable_encoder_learns_from_tmae_only_when_both_pathways_train_it(
    registry: Registry, street: Batch, routing: str, tmae_reaches_encoder: bool
) -> None:
    backbone = {"kind": "resnet", "variant": "tiny", "frozen": False}
    model = build_model(model_section(registry, backbone=backbone, pretrain_encoder_gradient=routing), registry)
    model.set_mode("pretrain")
    photometric, tmae = build_pretexts([pretext_config(registry, p) for p in PRETRAIN], registry)
    run_pretexts(model, [tmae], street)[0].loss.backward()
    grads = _grads(model)
    assert _module_has_grad(grads, "backbone.encoder") == tmae_reaches_encoder
    assert _module_has_grad(grads, "semantic.adapter")  # T-MAE still trains its own pathway
    assert not model.backbone.held and model.backbone.encoder.training
    model.zero_grad(set_to_none=True)
    run_pretexts(model, [photometric, tmae], street)[0].loss.backward()
    assert _module_has_grad(_grads(model), "backbone.encoder")  # the geometric pathway trains it either way


def test_a_semantic_encoder_of_its_own_learns_from_tmae_and_the_geometric_one_from_the_photometric_loss(
    registry: Registry, street: Batch
) -> None:
    backbone = {"kind": "resnet", "variant": "tiny", "frozen": False}
    model = build_model(model_section(registry, backbone=backbone, pathway_encoders="per_pathway"), registry)
    assert model.semantic.backbone is not None and model.semantic.backbone is not model.backbone
    model.set_mode("pretrain")
    photometric, tmae = build_pretexts([pretext_config(registry, p) for p in PRETRAIN], registry)
    run_pretexts(model, [tmae], street)[0].loss.backward()
    grads = _grads(model)
    assert _module_has_grad(grads, "semantic.backbone.encoder") and _module_has_grad(grads, "semantic.adapter")
    assert not _module_has_grad(grads, "backbone.encoder")
    model.zero_grad(set_to_none=True)
    run_pretexts(model, [photometric], street)[0].loss.backward()
    grads = _grads(model)
    assert _module_has_grad(grads, "backbone.encoder") and not _module_has_grad(grads, "semantic.backbone.encoder")
    model.set_mode("finetune")
    model.zero_grad(set_to_none=True)
    bev = build_pretexts([pretext_config(registry, p) for p in FINETUNE], registry)
    run_pretexts(model, bev, street)[0].loss.backward()
    assert _module_has_grad(_grads(model), "semantic.backbone.encoder")  # the BEV labels reach the semantic copy
    images = street.images[:, 0, 0]
    before = model.pathway_features(images)
    with torch.no_grad():  # the probe reads the semantic copy: only the semantic features follow its weights
        for parameter in model.semantic.backbone.parameters():
            parameter.add_(torch.randn_like(parameter))
    after = model.pathway_features(images)
    assert torch.equal(before["geometric"], after["geometric"])
    assert not torch.allclose(before["semantic"], after["semantic"])


def test_a_semantic_encoder_of_its_own_is_refused_a_checkpoint_without_one(registry: Registry, tmp_path: Path) -> None:
    backbone = {"kind": "resnet", "variant": "tiny", "frozen": False}
    shared = build_model(model_section(registry, backbone=backbone), registry)
    own = build_model(model_section(registry, backbone=backbone, pathway_encoders="per_pathway"), registry)
    checkpoint = Checkpoint(path=tmp_path / "shared.safetensors", model=shared.state_dict(), meta={})
    with pytest.raises(RecipeRunError, match=r"model.pathway_encoders = 'per_pathway'.*would stay untrained"):
        load_model_keys(own, checkpoint, [])
    taken = load_model_keys(own, Checkpoint(path=tmp_path / "own.safetensors", model=own.state_dict(), meta={}), [])
    assert any(key.startswith("semantic.backbone.") for key in taken)


@pytest.mark.parametrize(
    ("changes", "needs"),
    [({"backbone": {"kind": "resnet", "variant": "tiny", "frozen": True}}, "frozen = false"),
     ({"backbone": {"kind": "resnet", "variant": "tiny", "frozen": False}, "geometric": None}, "model.geometric")],
    ids=["frozen-backbone", "no-geometric-pathway"],
)
def test_a_semantic_encoder_of_its_own_needs_a_trainable_backbone_and_both_pathways(
    registry: Registry, changes: dict, needs: str
) -> None:
    with pytest.raises(ValueError, match=re.escape(needs)):
        model_section(registry, pathway_encoders="per_pathway", **changes)


def test_a_held_encoder_pass_builds_no_graph_and_leaves_batchnorm_statistics_alone(
    registry: Registry, street: Batch
) -> None:
    backbone = registry.build("backbone", registry.spec("backbone", "resnet").config(variant="tiny", frozen=False))
    images = street.images[:, 0, 0]
    mask = torch.arange(2 * 6).reshape(1, 2, 6).expand(images.shape[0], -1, -1) % 4 != 0  # 3 of 4 cells masked
    statistics = {n: b.clone() for n, b in backbone.encoder.named_buffers()}
    with backbone.held_encoder():
        maps = backbone(images, mask)
    assert all(m.grad_fn is None for m in maps)
    assert all(torch.equal(b, statistics[n]) for n, b in backbone.encoder.named_buffers())
    assert backbone.encoder.training and not backbone.held
    maps = backbone(images, mask)  # outside the block: a trainable encoder's ordinary pass
    assert all(m.grad_fn is not None for m in maps)
    assert any(not torch.equal(b, statistics[n]) for n, b in backbone.encoder.named_buffers())


@pytest.mark.parametrize("necks", ["per_pathway", "shared"])
def test_each_pathway_trains_only_its_own_neck_on_a_frozen_encoder(registry: Registry, necks: str) -> None:
    torch.manual_seed(0)  # 4 random patches can all miss the next frame (about 1 draw in 12): no gradient at all
    batch = street_batch(height=224, width=224, steps=2, cameras=1)
    backbone = {"kind": "dinov2", "variant": "tiny"}
    model = build_model(model_section(registry, backbone=backbone, pathway_necks=necks), registry)
    model.set_mode("pretrain")
    assert (model.semantic.neck is not None) == (necks == "per_pathway")
    pretexts = ({"kind": "photometric", "num_patches": 4}, {"kind": "tmae", "mask_patch": 28})
    photometric, tmae = build_pretexts([pretext_config(registry, p) for p in pretexts], registry)
    run_pretexts(model, [tmae], batch)[0].loss.backward()
    grads = _grads(model)
    assert _module_has_grad(grads, "semantic.adapter")
    assert _module_has_grad(grads, "backbone.neck") == (necks == "shared")  # T-MAE reaches the shared neck only
    if necks == "per_pathway":
        assert _module_has_grad(grads, "semantic.neck")
        model.zero_grad(set_to_none=True)
        run_pretexts(model, [photometric], batch)[0].loss.backward()
        grads = _grads(model)
        assert _module_has_grad(grads, "backbone.neck") and not _module_has_grad(grads, "semantic.neck")


def test_an_unmasked_lift_runs_the_frozen_encoder_once_for_both_necks(registry: Registry) -> None:
    batch = street_batch(height=224, width=224, steps=1, cameras=1)
    backbone = {"kind": "dinov2", "variant": "tiny"}
    model = build_model(model_section(registry, backbone=backbone, pathway_necks="per_pathway"), registry)
    model.set_mode("finetune")
    calls = []
    model.backbone.encoder.register_forward_hook(lambda *_: calls.append(1))
    model.predict_bev(batch)
    assert len(calls) == 1


@pytest.mark.parametrize("necks", ["per_pathway", "shared"])
def test_a_pretraining_step_runs_the_backbone_twice_and_each_adapter_once(registry: Registry, necks: str) -> None:
    """Photometric, supervised depth and T-MAE from one forward: the encoder unmasked and masked, one pass of each
    adapter and of the lifting, however many tasks read the geometric features."""
    batch = street_batch(height=224, width=224, steps=2, cameras=1)
    backbone = {"kind": "dinov2", "variant": "tiny"}
    model = build_model(model_section(registry, backbone=backbone, pathway_necks=necks), registry)
    model.set_mode("pretrain")
    calls: dict[str, int] = {}
    for name in ("backbone.encoder", "geometric.adapter", "semantic.adapter", "lifting"):
        calls[name] = 0
        model.get_submodule(name).register_forward_hook(lambda *_, name=name: calls.__setitem__(name, calls[name] + 1))
    pretexts = [{"kind": "photometric", "num_patches": 4}, {"kind": "depth_supervised"}]
    loss = _run(model, batch, registry, [*pretexts, {"kind": "tmae", "mask_patch": 28}])
    assert torch.isfinite(loss)
    assert calls == {"backbone.encoder": 2, "geometric.adapter": 1, "semantic.adapter": 1, "lifting": 1}


def test_in_finetuning_the_photometric_loss_trains_the_geometric_pathway_beside_the_bev_labels(
    registry: Registry, street: Batch
) -> None:
    backbone = {"kind": "resnet", "variant": "tiny", "frozen": False}
    model = build_model(model_section(registry, backbone=backbone), registry)
    model.set_mode("finetune")
    bev, photometric = build_pretexts([pretext_config(registry, p) for p in (*FINETUNE, PRETRAIN[0])], registry)
    outputs = run_pretexts(model, [bev, photometric], street)  # one forward for both, as a finetuning step runs
    assert all(torch.isfinite(out.loss) for out in outputs)
    for out, other_head in ((outputs[0], None), (outputs[1], "heads.bev")):
        model.zero_grad(set_to_none=True)
        out.loss.backward(retain_graph=True)
        grads = _grads(model)
        assert _module_has_grad(grads, "geometric.field") and _module_has_grad(grads, "backbone.encoder")
        if other_head is not None:
            assert not _module_has_grad(grads, other_head)  # the photometric loss reaches geometry only
