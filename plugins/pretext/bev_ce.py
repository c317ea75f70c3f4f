"""BEV cross-entropy (finetuning): pixelwise CE against ``batch.bev``, 255 ignored.

Options: per-class weights (a list, or ``"skyeye_kitti360"``: SkyEye's ``bev_class_weights`` for
the 8 KITTI-360-BEV classes) and online hard example mining (keep the hardest ``ohem`` share of
the labelled pixels, SkyEye uses 0.25). Logits are resized (bilinear) to the label raster when the
head predicts at another resolution.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Literal

import torch
import torch.nn.functional as F
from pydantic import BaseModel, ConfigDict, Field
from torch import Tensor

from letsmap.api import Batch, ModelOutputs, PluginSpec, PretextOutput, PretextTask, Requires, hookimpl, spec

IGNORE = 255
CLASS_WEIGHT_PRESETS = {  # SkyEye's kitti_defaults.ini, in the order road ... truck of BEV_CLASSES
    "skyeye_kitti360": (2.5539, 3.8968, 1.9405, 5.6612, 29.7894, 24.0978, 3.7109, 8.2586),
}


def resolve_weights(value: list[float] | str | None, presets: Mapping[str, Sequence[float]]) -> list[float] | None:
    """A config's class weights: its own list, a preset's by name, or None (unweighted)."""
    return list(presets[value]) if isinstance(value, str) else value


def weighted_cross_entropy(
    logits: Tensor, target: Tensor, weights: Tensor | None, ohem: float | None, kind: str,
    mismatch: str = "the labels and the head's classes differ?",
) -> Tensor:
    """Mean class-weighted CE of ``logits [B, K, ...]`` over the labelled pixels of ``target [B, ...]`` (255
    ignored), or over the hardest ``ohem`` share of them; a graph-keeping zero when none is labelled. A weight
    count other than K, or a label of no class, is a ValueError naming the pretext ``kind`` (and ``mismatch``,
    the likely cause)."""
    classes = logits.shape[1]
    if weights is not None and weights.numel() != classes:
        raise ValueError(f"{kind}: {weights.numel()} class weights for {classes} classes")
    if ((target != IGNORE) & ((target < 0) | (target >= classes))).any():
        found = sorted(set(target[(target != IGNORE) & ((target < 0) | (target >= classes))].tolist()))[:5]
        raise ValueError(f"{kind}: labels {found} are no class of the head's {classes} ({mismatch})")
    losses = F.cross_entropy(logits, target, weight=weights, ignore_index=IGNORE, reduction="none")
    losses = losses[target != IGNORE]  # [M]
    if losses.numel() == 0:
        return logits.sum() * 0.0
    if ohem is not None:
        return losses.topk(max(1, int(ohem * losses.numel()))).values.mean()
    return losses.mean()


class BevCrossEntropyConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    kind: Literal["bev_ce"] = "bev_ce"
    class_weights: list[float] | Literal["skyeye_kitti360"] | None = None  # one per class, or a preset name
    ohem: float | None = Field(None, gt=0, le=1)  # share of the hardest labelled pixels kept
    head: str = "bev"  # the head (a name in model.heads) whose BEV logits the loss reads

    def weights(self) -> list[float] | None:
        return resolve_weights(self.class_weights, CLASS_WEIGHT_PRESETS)


class BevCrossEntropy(PretextTask):
    """Applies the configured BEV head (``head``, default ``bev``) to the forward's voxels."""

    kind = "bev_ce"
    reads = frozenset({"voxels"})

    def __init__(self, config: BevCrossEntropyConfig) -> None:
        super().__init__()
        self.ohem, self.head = config.ohem, config.head
        weights = config.weights()
        weights = None if weights is None else torch.tensor(weights)
        self.register_buffer("class_weights", weights, persistent=False)

    def forward(self, outputs: ModelOutputs, batch: Batch) -> PretextOutput:
        if batch.bev is None:
            raise ValueError(f"bev_ce: batch {batch.sample_ids[:3]}... has no BEV labels (batch.bev is None)")
        logits = outputs.head(self.head)(outputs.voxels).logits  # [B, K, rows, cols]
        target = batch.bev.long()  # [B, rows', cols']
        if logits.shape[-2:] != target.shape[-2:]:
            logits = F.interpolate(logits, size=target.shape[-2:], mode="bilinear", align_corners=False)
        loss = weighted_cross_entropy(logits, target, self.class_weights, self.ohem, self.kind)
        labelled = target != IGNORE
        prediction = logits.argmax(dim=1)
        accuracy = (prediction == target)[labelled].float().mean().item() if labelled.any() else float("nan")
        return PretextOutput(
            loss=loss,
            logs={"bev_ce": loss.item(), "bev_pixel_accuracy": accuracy},
            visuals={"bev_prediction": prediction.detach()},
        )


def build_bev_ce(config: BevCrossEntropyConfig) -> BevCrossEntropy:
    return BevCrossEntropy(config)


@hookimpl
def letsmap_pretexts() -> list[PluginSpec]:
    return [
        spec(
            BevCrossEntropyConfig,
            build_bev_ce,
            "BEV cross-entropy with ignore 255, optional class weights and OHEM",
            requires=lambda config: Requires(heads={config.head: "bev"}, stage="finetune", truth=("bev",)),
        )
    ]
