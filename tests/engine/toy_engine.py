"""A toy model path for the engine tests: a procedural dataset, tiny parts and two pretext tasks.

Registered in-process with ``load_plugins(autoload=False, extra_modules=[toy_engine])``; the
toy ``build_model`` assembles the parts through ``registry.build`` with the submodule names of
the real ``LetsMapModel`` (backbone, geometric.adapter, geometric.field, lifting, heads.<name>).
"""

from __future__ import annotations

import copy
from collections.abc import Collection
from dataclasses import dataclass
from typing import Any, Literal

import torch
import torch.nn.functional as F
from pydantic import BaseModel, ConfigDict
from torch import Tensor, nn

from letsmap.data.batch import Batch, Sample
from letsmap.data.source import DatasetSource
from letsmap.engine.runner import ModelBuilders
from letsmap.hookspecs import hookimpl
from letsmap.parts import MODEL_OUTPUTS, BevPrediction, PretextOutput, PretextTask
from letsmap.registry import Registry
from letsmap.slots import PluginSpec

ROWS, COLS, CLASSES = 4, 4, 8
HEIGHT, WIDTH, STEPS, CAMERAS = 8, 12, 2, 1


class _Config(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ToyWindowsConfig(_Config):
    kind: Literal["toy_windows"] = "toy_windows"
    train_count: int = 16
    val_count: int = 6
    depth: bool = True


class ToyBackboneConfig(_Config):
    kind: Literal["toy_conv"] = "toy_conv"
    width: int = 4


class ToyAdapterConfig(_Config):
    kind: Literal["toy_adapter"] = "toy_adapter"
    width: int = 4
    batchnorm: bool = False  # a BatchNorm layer after the convolution (the SyncBatchNorm tests)


class ToyFieldConfig(_Config):
    kind: Literal["toy_field"] = "toy_field"
    near: float = 2.0  # the toy truth spans 1..10 m: evaluation scores the part within [near, far]
    far: float = 8.0


class ToyLiftingConfig(_Config):
    kind: Literal["toy_pool"] = "toy_pool"


class ToyHeadConfig(_Config):
    kind: Literal["toy_head"] = "toy_head"
    out: int = CLASSES


class ToyReconConfig(_Config):
    kind: Literal["toy_recon"] = "toy_recon"
    noise: float = 0.1  # random input noise, so the RNG state matters for exact resumption
    nan_after: int | None = None  # calls after which the loss turns NaN (failure tests)


class ToyBevConfig(_Config):
    kind: Literal["toy_bev_ce"] = "toy_bev_ce"


class ToyWindows(DatasetSource):
    """Windows generated from their index: smooth images, a BEV map with void cells, true depth."""

    def __init__(self, config: ToyWindowsConfig) -> None:
        self.config = config

    def ids(self, split: str) -> list[str]:
        count = self.config.train_count if split == "train" else self.config.val_count
        return [f"{split};{i:010d}" for i in range(count)]

    def labelled_ids(self, split: str) -> list[str]:
        return self.ids(split)

    def group(self, sample_id: str) -> str:
        return f"{sample_id.split(';')[0]}-{int(sample_id.split(';')[1]) % 2}"

    def fixed_split(self, name: str) -> list[str]:
        return self.ids("train")[:4]

    def window(self, sample_id: str) -> Sample:
        split, index = sample_id.split(";")
        g = torch.Generator().manual_seed(int(index) * 7 + (split == "val") * 1000)
        images = torch.rand(STEPS, CAMERAS, 3, HEIGHT, WIDTH, generator=g)
        bev = torch.randint(0, CLASSES, (ROWS, COLS), generator=g)
        bev[0, 0] = 255
        depth = 1.0 + 9.0 * torch.rand(STEPS, CAMERAS, HEIGHT, WIDTH, generator=g) if self.config.depth else None
        intrinsics = torch.tensor([[10.0, 0, WIDTH / 2 - 0.5], [0, 10.0, HEIGHT / 2 - 0.5], [0, 0, 1]])
        return Sample(
            images=images,
            intrinsics=intrinsics[None].repeat(CAMERAS, 1, 1),
            cam_to_ego=torch.eye(4)[None].repeat(CAMERAS, 1, 1),
            ego_poses=torch.eye(4, dtype=torch.float64)[None, None].repeat(STEPS, CAMERAS, 1, 1),
            sample_id=sample_id,
            bev=bev,
            depth=depth,
        )


class Geometric(nn.Module):
    def __init__(self, adapter: nn.Module, field: nn.Module) -> None:
        super().__init__()
        self.adapter, self.field = adapter, field


@dataclass
class ToyOutputs:
    """What the toy model's forward gives its pretext tasks (the toy's ModelOutputs)."""

    reconstruction: Tensor | None = None  # [B, 3, H, W] in [0, 1]
    depth: Tensor | None = None  # [B, H, W]
    bev: BevPrediction | None = None


class ToyModel(nn.Module):
    """The LetsMapModel interface on a few convolutions."""

    mask_granularity = 1

    def __init__(self, backbone: nn.Module, geometric: Geometric, lifting: nn.Module, heads: nn.ModuleDict) -> None:
        super().__init__()
        self.backbone, self.geometric, self.lifting, self.heads = backbone, geometric, lifting, heads
        self.semantic = None
        self.mode = "pretrain"

    def forward(self, batch: Batch, mask: Tensor | None = None, wanted: Collection[str] = MODEL_OUTPUTS) -> ToyOutputs:
        features = torch.relu(self.backbone(batch.images[:, 0, 0]))  # [B, W, H, W]
        outputs = ToyOutputs()
        if "geometry" in wanted:
            geometry = self.geometric.adapter(features)
            outputs.reconstruction = torch.sigmoid(self.heads["rgb"](geometry))
            outputs.depth = 1.0 + F.softplus(self.geometric.field(geometry))[:, 0]
        if "voxels" in wanted:
            pooled = F.adaptive_avg_pool2d(self.lifting(features), (ROWS, COLS))
            outputs.bev = BevPrediction(logits=self.heads["bev"](pooled))  # [B, K, rows, cols]
        return outputs

    def predict_bev(self, batch: Batch) -> BevPrediction:
        return self(batch, wanted={"voxels"}).bev

    def predict_depth(self, batch: Batch) -> Tensor:
        return self(batch, wanted={"geometry"}).depth

    def predict_bev_and_depth(self, batch: Batch) -> tuple[BevPrediction, Tensor]:
        outputs = self(batch, wanted={"voxels", "geometry"})
        return outputs.bev, outputs.depth

    def default_trainable(self, mode: str) -> list[str]:
        return ["geometric", "heads.rgb"] if mode == "pretrain" else ["lifting", "heads.bev"]

    def set_mode(self, mode: str) -> None:
        self.mode = mode


class ToyRecon(PretextTask):
    """Reconstruct the image under random noise and regress depth: uses the backbone, adapter, field and rgb head."""

    reads = frozenset({"geometry"})

    def __init__(self, config: ToyReconConfig) -> None:
        super().__init__()
        self.kind, self.config, self.calls = config.kind, config, 0

    def forward(self, outputs: ToyOutputs, batch: Batch) -> PretextOutput:
        self.calls += 1
        image = batch.images[:, 0, 0]
        noisy = image + self.config.noise * torch.randn_like(image)
        loss = F.mse_loss(outputs.reconstruction, noisy) + 0.01 * outputs.depth.mean()
        if self.config.nan_after is not None and self.calls > self.config.nan_after:
            loss = loss * float("nan")
        visuals = {"masked_input": noisy.clamp(0, 1).detach(), "reconstruction": outputs.reconstruction.detach()}
        return PretextOutput(loss=loss, logs={"mse": float(loss.detach())}, visuals=visuals)


class ToyBevCE(PretextTask):
    reads = frozenset({"voxels"})

    def __init__(self, config: ToyBevConfig) -> None:
        super().__init__()
        self.kind = config.kind

    def forward(self, outputs: ToyOutputs, batch: Batch) -> PretextOutput:
        return PretextOutput(loss=F.cross_entropy(outputs.bev.logits, batch.bev, ignore_index=255))


def _conv(cin: int, cout: int) -> nn.Module:
    return nn.Conv2d(cin, cout, 3, padding=1)


def _toy_adapter(config: ToyAdapterConfig, width: int) -> nn.Module:
    conv = _conv(width, config.width)
    return nn.Sequential(conv, nn.BatchNorm2d(config.width)) if config.batchnorm else conv


def _toy_field(config: ToyFieldConfig, width: int) -> nn.Module:
    """A convolution to one depth channel that, like a density field, says its [near, far]."""
    field = _conv(width, 1)
    field.near, field.far = config.near, config.far
    return field


BUILT: list[ToyModel] = []  # every model built in this process, so tests can read the trained weights


def build_toy_model(cfg: Any, registry: Registry) -> ToyModel:
    width = cfg.backbone.width
    adapter = registry.build("adapter", cfg.geometric.adapter)(width)
    heads = nn.ModuleDict({name: registry.build("head", head)(width) for name, head in cfg.heads.items()})
    model = ToyModel(
        backbone=registry.build("backbone", cfg.backbone),
        geometric=Geometric(adapter, registry.build("field", cfg.geometric.field)(width)),
        lifting=registry.build("lifting", cfg.lifting)(width),
        heads=heads,
    )
    BUILT.append(model)
    return model


def build_toy_pretexts(cfgs: list[Any], registry: Registry) -> list[nn.Module]:
    return [registry.build("pretext", c) for c in cfgs]


TOY_BUILDERS = ModelBuilders(build_model=build_toy_model, build_pretexts=build_toy_pretexts)


def _spec(config: type[BaseModel], factory: Any) -> PluginSpec:
    return PluginSpec(kind=config.model_fields["kind"].default, config=config, factory=factory)


@hookimpl
def letsmap_datasets() -> list[PluginSpec]:
    return [_spec(ToyWindowsConfig, ToyWindows)]


@hookimpl
def letsmap_backbones() -> list[PluginSpec]:
    return [_spec(ToyBackboneConfig, lambda c: _conv(3, c.width))]


@hookimpl
def letsmap_adapters() -> list[PluginSpec]:
    return [_spec(ToyAdapterConfig, lambda c: lambda width: _toy_adapter(c, width))]


@hookimpl
def letsmap_fields() -> list[PluginSpec]:
    return [_spec(ToyFieldConfig, lambda c: lambda width: _toy_field(c, width))]


@hookimpl
def letsmap_liftings() -> list[PluginSpec]:
    return [_spec(ToyLiftingConfig, lambda c: lambda width: nn.Conv2d(width, width, 1))]


@hookimpl
def letsmap_heads() -> list[PluginSpec]:
    return [_spec(ToyHeadConfig, lambda c: lambda width: nn.Conv2d(width, c.out, 1))]


@hookimpl
def letsmap_pretexts() -> list[PluginSpec]:
    return [_spec(ToyReconConfig, ToyRecon), _spec(ToyBevConfig, ToyBevCE)]


TOY_RECIPE: dict[str, Any] = {
    "name": "toy-engine",
    "seed": 3,
    "data": {"kind": "toy_windows"},
    "model": {
        "backbone": {"kind": "toy_conv"},
        "geometric": {"adapter": {"kind": "toy_adapter"}, "field": {"kind": "toy_field"}},
        "lifting": {"kind": "toy_pool"},
        "heads": {"rgb": {"kind": "toy_head", "out": 3}, "bev": {"kind": "toy_head"}},
    },
    "stages": [
        {
            "name": "pretrain",
            "mode": "pretrain",
            "pretext": [{"kind": "toy_recon"}],
            "steps": 6,
            "batch_size": 4,
            "optimizer": {"lr": 0.05},
            "schedule": {"name": "multistep", "milestones": [0.5], "factors": [0.5]},
            "log_every": 2,
        },
        {
            "name": "finetune",
            "mode": "finetune",
            "pretext": [{"kind": "toy_bev_ce"}],
            "labels": {"mode": "fraction", "fraction": 0.5},
            "init_from": "pretrain",
            "epochs": 2,
            "batch_size": 4,
            "optimizer": {"lr": 0.1},
            "eval_every": 2,
        },
    ],
}


def toy_recipe() -> dict[str, Any]:
    return copy.deepcopy(TOY_RECIPE)
