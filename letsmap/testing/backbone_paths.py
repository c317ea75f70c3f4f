"""Every path the model takes through a backbone, one probe each: the conformance kit's backbone matrix.

``KindConformance`` runs each probe of :data:`BACKBONE_PATHS` on every backbone kind, built at its
``tiny`` variant: a kind that passes them all runs in pretraining (the masked pass, both pathways, the
held encoder), in finetuning (frozen, through the feature cache), in ``predict_bev`` and from its own
weight files. A probe fails with a :class:`ContractError` naming the kind and the method to mend.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from pydantic import BaseModel, ValidationError
from torch import Tensor, nn

from letsmap.backbone import Backbone, map_problems, output_problems
from letsmap.engine.feature_cache import FeatureCache
from letsmap.geometry.voxels import VoxelGridSpec
from letsmap.model import GeometricPathway, LetsMapModel, SemanticPathway
from letsmap.parts import FeatureSpec, HeadInputs
from letsmap.registry import Registry
from letsmap.slots import PluginSpec, RegisteredPlugin

COMMON_FIELDS = ("variant", "weights", "strict", "frozen")  # every backbone config carries them
BATCH = 2
GRID = VoxelGridSpec(voxel_size=1.0, nx=4, ny=2, nz=4, x_min=-2.0, y_min=-1.0, z_min=2.0)


class ContractError(AssertionError):
    """A backbone kind breaks the contract the model relies on; the message says where and what to mend."""


class BackboneMaker:
    """Builds one backbone kind at its ``tiny`` variant (+ fields), seeded, and names it in errors."""

    def __init__(self, entry: RegisteredPlugin, registry: Registry, given: dict[str, Any]) -> None:
        self.entry, self.registry, self.given = entry, registry, given
        self.name = f"backbone '{entry.spec.kind}' ({entry.provider})"

    def config(self, **fields: Any) -> BaseModel:
        try:
            return self.entry.spec.config.model_validate({**self.given, "variant": "tiny", **fields})
        except ValidationError as error:
            raise self.error(
                f"its config does not validate at variant = 'tiny' with {fields or 'its defaults'} (every backbone "
                f"kind offers a tiny variant, for this kit and CPU experiments):\n{error}"
            ) from None

    def __call__(self, seed: int = 0, **fields: Any) -> Backbone:
        torch.manual_seed(seed)
        try:
            built = self.registry.build("backbone", self.config(**fields))
        except TypeError as error:  # e.g. "Can't instantiate abstract class X ... abstract method masked_encoder_maps"
            raise self.error(f"its factory failed: {error} (the contract: letsmap.api.Backbone)") from error
        if not isinstance(built, Backbone):
            raise self.error(f"its factory returns {type(built).__name__}, not a letsmap.api.Backbone subclass")
        return built

    def error(self, message: str) -> ContractError:
        return ContractError(f"{self.name}: {message}")


def inputs(backbone: Backbone, seed: int = 0) -> tuple[Tensor, Tensor]:
    """Two non-square images ``[2, 3, m, 2m]`` and a mask with about half of its cells set."""
    m, g = backbone.input_multiple, backbone.mask_granularity
    generator = torch.Generator().manual_seed(seed)
    images = torch.rand(BATCH, 3, m, 2 * m, generator=generator)
    mask = torch.rand(BATCH, m // g, 2 * m // g, generator=generator) < 0.5
    mask[:, 0, 0], mask[:, -1, -1] = True, False  # at least one masked and one visible cell per image
    return images, mask


def same(a: list[Tensor], b: list[Tensor]) -> bool:
    return all(torch.allclose(x, y, rtol=1e-4, atol=1e-5) for x, y in zip(a, b, strict=True))


def check_maps(make: BackboneMaker, backbone: Backbone, maps: list[Tensor], images: Tensor, method: str) -> None:
    problems = map_problems(backbone, maps, images)
    if problems:
        raise make.error(f"{method}: " + "; ".join(problems))
    if not all(torch.isfinite(m).all() for m in maps):
        raise make.error(f"{method} gives non-finite values")


def builds(make: BackboneMaker, tmp_path: Path) -> None:
    """The config carries the common fields; the factory returns a Backbone whose capabilities are its own."""
    config_fields = make.entry.spec.config.model_fields
    missing = [name for name in COMMON_FIELDS if name not in config_fields]
    if missing:
        raise make.error(f"its config has no field {', '.join(missing)} (every backbone has: {COMMON_FIELDS})")
    backbone = make()
    caps, config = make.entry.spec.capabilities, make.config()
    if "mask_granularity" in caps and caps["mask_granularity"] != backbone.mask_granularity:
        raise make.error(f"capabilities say mask_granularity {caps['mask_granularity']}, it has "
                         f"{backbone.mask_granularity}")  # fmt: skip
    if "variants" in caps and "tiny" not in caps["variants"]:
        raise make.error(f"capabilities list variants {list(caps['variants'])} without 'tiny'")
    default_frozen = config_fields["frozen"].default
    if "frozen_by_default" in caps and caps["frozen_by_default"] != default_frozen:
        raise make.error(f"capabilities say frozen_by_default {caps['frozen_by_default']}, the config {default_frozen}")
    if backbone.frozen != config.frozen:
        raise make.error(f"config frozen = {config.frozen} builds a backbone with frozen = {backbone.frozen}: pass "
                         "config.frozen to Backbone.__init__")  # fmt: skip
    problems = output_problems(backbone, caps, config)
    if problems:
        raise make.error("; ".join(problems))


def unmasked_pass(make: BackboneMaker, tmp_path: Path) -> None:
    """The geometric pathway's pass: one map per stride, of the declared channels, gradients to what trains."""
    backbone = make().train()
    images, _ = inputs(backbone)
    maps = backbone(images)
    check_maps(make, backbone, maps, images, "encoder_maps (and neck_maps)")
    sum(m.square().mean() for m in maps).backward()
    if not any(p.grad is not None and p.grad.abs().sum() > 0 for p in backbone.parameters() if p.requires_grad):
        raise make.error("no trainable parameter gets a gradient from its maps")


def masked_pass(make: BackboneMaker, tmp_path: Path) -> None:
    """T-MAE's semantic pass: a mask changes the maps, an empty one does not, the masked pixels never leak."""
    backbone = make().eval()
    images, mask = inputs(backbone)
    hidden = images.masked_fill(mask_pixels(mask, backbone), 0.5)  # the same images but in the masked cells
    with torch.no_grad():
        plain, masked = backbone(images), backbone(images, mask)
        empty, other = backbone(images, torch.zeros_like(mask)), backbone(hidden, mask)
    check_maps(make, backbone, masked, images, "masked_encoder_maps")
    if not same(plain, empty):
        raise make.error("masked_encoder_maps with no cell masked differs from encoder_maps")
    if same(plain, masked):
        raise make.error("masked_encoder_maps ignores its mask: the maps of a masked image are the unmasked ones")
    if not same(masked, other):
        raise make.error("masked_encoder_maps leaks the masked pixels: changing only them changes its maps")
    backbone.train()
    with backbone.held_encoder():  # the geometric_only encoder gradient: no graph through the encoder
        held = backbone(images, mask)
    if any(p.grad is not None for p in backbone.encoder.parameters()) or backbone.held:
        raise make.error("held_encoder leaves the encoder with gradients")
    if backbone.trainable_neck() is None and any(m.requires_grad for m in held):
        raise make.error("with the encoder held, masked_encoder_maps still builds an autograd graph")


def mask_pixels(mask: Tensor, backbone: Backbone) -> Tensor:
    g = backbone.mask_granularity
    return mask.repeat_interleave(g, 1).repeat_interleave(g, 2)[:, None].expand(-1, 3, -1, -1)


def both_pathways(make: BackboneMaker, tmp_path: Path) -> None:
    """One encoder pass for both pathways: the geometric maps through the own neck, the semantic ones through
    the pathway's copy of :meth:`Backbone.trainable_neck` (``model.pathway_necks = "per_pathway"``)."""
    backbone = make().eval()
    images, _ = inputs(backbone)
    neck = backbone.trainable_neck()
    with torch.no_grad():
        alone = backbone(images)
        if neck is None:
            first, second = backbone.forward_necks(images, (None, None))
            check_maps(make, backbone, second, images, "neck_maps")
            if not (same(alone, first) and same(alone, second)):
                raise make.error("forward_necks with two default necks differs from the forward")
            return
        encoder = {id(p) for p in backbone.encoder.parameters()}
        if any(id(p) in encoder for p in neck.parameters()):
            raise make.error("trainable_neck returns layers of the encoder: the neck lies on top of it")
        own = copy.deepcopy(neck)
        for parameter in own.parameters():
            parameter.add_(torch.randn_like(parameter))
        first, second = backbone.forward_necks(images, (None, own))
    check_maps(make, backbone, first, images, "neck_maps")
    check_maps(make, backbone, second, images, "neck_maps (a pathway's own neck)")
    if not same(alone, first):
        raise make.error("neck_maps with the backbone's own neck (None) differs from the forward")
    if same(first, second):
        raise make.error("neck_maps ignores the neck it is given: a pathway's own neck changes nothing")


def freezing(make: BackboneMaker, tmp_path: Path) -> None:
    """Frozen: the encoder stays without gradients and in eval mode under ``.train()``, added layers still
    train, and finetuning's feature cache gives the encoder's own maps; unfrozen, the encoder trains."""
    backbone = make(frozen=True).train()
    if any(p.requires_grad for p in backbone.encoder.parameters()) or any(
        m.training for m in backbone.encoder.modules()
    ):
        raise make.error("frozen = true leaves encoder parameters trainable or in train mode")
    images, _ = inputs(backbone)
    maps = backbone(images)
    trainable = [p for p in backbone.parameters() if p.requires_grad]
    if trainable:
        sum(m.mean() for m in maps).backward()
    if any(p.grad is not None for p in backbone.encoder.parameters()):
        raise make.error("frozen = true: gradients reach the encoder")
    with torch.no_grad():
        plain = backbone(images)
        cache = FeatureCache.for_encoder(tmp_path / "cache", {"kind": make.entry.spec.kind}, backbone.encoder, "fp32")
        with backbone.cached(cache):
            filled, read = backbone(images), backbone(images)
    if not (same(plain, filled) and same(plain, read)):
        raise make.error("through the feature cache (finetuning) its maps differ from the encoder's own")
    backbone.set_frozen(False)
    if not all(p.requires_grad for p in backbone.encoder.parameters()) or not backbone.train().encoder.training:
        raise make.error("set_frozen(False) leaves the encoder frozen")
    unfrozen = make(frozen=False).train()
    sum(m.square().mean() for m in unfrozen(images)).backward()
    if not any(p.grad is not None and p.grad.abs().sum() > 0 for p in unfrozen.encoder.parameters()):
        raise make.error("frozen = false: no gradient reaches the encoder (the maps must come from self.encoder)")


def checkpoint(make: BackboneMaker, tmp_path: Path) -> None:
    """``save_checkpoint`` and ``load_checkpoint`` round trip strictly, and the config's ``weights`` load them."""
    source, path = make(seed=0).eval(), tmp_path / "backbone.safetensors"
    source.save_checkpoint(path)
    target = make(seed=1).eval()
    report = target.load_checkpoint(path, strict=True)
    images, _ = inputs(source)
    from_config = make(seed=2, weights=path).eval()
    with torch.no_grad():
        expected = source(images)
        if not (report.ok and same(expected, target.eval()(images))):
            raise make.error(f"load_checkpoint of its own save_checkpoint does not give the same maps ({report})")
        if not same(expected, from_config(images)):
            raise make.error("config.weights is not loaded: the factory returns backbone.with_weights(config.weights, "
                             "config.strict)")  # fmt: skip


def in_the_model(make: BackboneMaker, tmp_path: Path) -> None:
    """The backbone in a model of the registry's parts for each role: a masked pretraining forward and its
    backward (the encoder shared, then held), then ``predict_bev`` in finetuning."""
    backbone = make(frozen=False)
    model = assembled(backbone, make.registry)
    images, mask = inputs(backbone)
    height, width = images.shape[-2:]
    intrinsics = torch.tensor([[width / 2, 0.0, width / 2], [0.0, width / 2, height / 2], [0.0, 0.0, 1.0]])
    intrinsics = intrinsics.expand(BATCH, 3, 3)
    model.set_mode("pretrain")
    for gradient in ("both_pathways", "geometric_only"):
        model.pretrain_encoder_gradient = gradient
        model.train().zero_grad()
        outputs = model.forward_reference(images, intrinsics, mask)
        (outputs.voxels.features.mean() + outputs.geometry.features.mean()).backward()
        if not any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.backbone.parameters()):
            raise make.error(f"in the model's masked pretraining forward ({gradient}) no gradient reaches it")
    model.set_mode("finetune")
    bev = model.eval().predict_bev_of(images, intrinsics).logits
    if bev.shape[0] != BATCH or not torch.isfinite(bev).all():
        raise make.error(f"predict_bev gives {list(bev.shape)} logits, not finite [{BATCH}, K, Z, X] ones")


def assembled(backbone: Backbone, registry: Registry) -> LetsMapModel:
    """A model around ``backbone`` with, per role, the first kind (built-ins first) that plays it."""
    features = FeatureSpec(strides=backbone.strides, channels=backbone.channels)
    geometric_adapter = part(registry, "adapter", lambda spec: True)(features)
    field = part(registry, "field", lambda spec: True)(geometric_adapter.out_channels)
    neck = backbone.trainable_neck()
    semantic_adapter = part(registry, "adapter", lambda spec: spec.provides.masking)(features)
    semantic = SemanticPathway(semantic_adapter, None if neck is None else copy.deepcopy(neck))
    lifting = part(registry, "lifting", lambda spec: spec.provides.visibility)(semantic_adapter.out_channels)
    head_inputs = HeadInputs(channels=lifting.out_channels, stride=semantic_adapter.out_stride, grid=GRID)
    head = part(registry, "head", lambda spec: spec.provides.head_role == "bev")(head_inputs)
    return LetsMapModel(backbone, GeometricPathway(geometric_adapter, field), semantic, lifting, {"bev": head}, GRID)


def part(registry: Registry, slot: str, plays: Callable[[PluginSpec], bool]) -> Callable[..., nn.Module]:
    """The builder of the first kind of ``slot`` (built-ins first) that ``plays`` the role, from its defaults."""
    entries = sorted((e for e in registry if e.slot == slot), key=lambda e: (e.provider != "letsmap", e.spec.kind))
    for entry in entries:
        if plays(entry.spec) and not any(f.is_required() for n, f in entry.spec.config.model_fields.items()
                                         if n != "kind"):  # fmt: skip
            return registry.build(slot, entry.spec.config())
    raise ContractError(f"no {slot} kind in this environment plays the role the model needs")


# path -> its probe: what the model does with a backbone, each run on every backbone kind
BACKBONE_PATHS: dict[str, Callable[[BackboneMaker, Path], None]] = {
    "builds": builds,
    "unmasked_pass": unmasked_pass,
    "masked_pass": masked_pass,
    "both_pathways": both_pathways,
    "freezing": freezing,
    "checkpoint": checkpoint,
    "in_the_model": in_the_model,
}
