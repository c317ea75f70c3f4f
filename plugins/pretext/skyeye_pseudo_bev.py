"""BEV pseudo-labels from FV semantics and depth (SkyEye's ``bev_plabel_dynamic`` idea), made on the fly.

SkyEye trains its BEV head on pseudo-labels it generated offline (the folder ``bev_plabel_dynamic`` its
released code reads; the generator is not released). This task builds them per batch instead: every
labelled pixel of camera 0 at each window frame t (``batch.fv_window[:, t]``, classes mapped to BEV
classes by ``fv_to_bev``) with its depth (``batch.depth[:, t, 0]``) is back-projected, moved into camera 0's
frame at t0 (T_{t->0} = inv(pose_0) @ pose_t) and dropped into the BEV cell under it, if it lies inside
the voxel grid; a cell takes the class with most votes, a cell without votes is ignored. Dynamic classes
(``dynamic``: person, 2-wheeler, car, truck) vote from t0 only, since they move between frames. The BEV
head is trained against them with class-weighted CE and OHEM, as ``bev_ce`` (a stage of mode finetune
that needs no BEV label).
"""

from __future__ import annotations

from typing import Literal

import torch
from pydantic import BaseModel, ConfigDict, Field
from torch import Tensor

from letsmap.api import (
    Batch,
    ModelOutputs,
    PluginSpec,
    PretextOutput,
    PretextTask,
    Requires,
    VoxelGridSpec,
    backproject,
    hookimpl,
    pixel_grid,
    relative_pose,
    spec,
    transform_points,
)

from .bev_ce import CLASS_WEIGHT_PRESETS, IGNORE, resolve_weights, weighted_cross_entropy

# FV class -> BEV class (255: none) for SkyEye's 10 FV classes (road, sidewalk, construction, vegetation, terrain,
# sky, person, 2-wheeler, car, truck) into KITTI-360-BEV's 8 (road, sidewalk, building, terrain, person, 2-wheeler,
# car, truck)
FV_TO_BEV_PRESETS = {"skyeye": (0, 1, 2, IGNORE, 3, IGNORE, 4, 5, 6, 7)}


class SkyEyePseudoBevConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    kind: Literal["skyeye_pseudo_bev"] = "skyeye_pseudo_bev"
    head: str = "bev"
    fv_to_bev: list[int] | Literal["skyeye"] = "skyeye"  # BEV class of each FV class (255: none), or a preset
    dynamic: list[int] = Field(default_factory=lambda: [4, 5, 6, 7], description="BEV classes voted from t0 only")
    timesteps: int | None = Field(None, ge=1, description="frames that vote: the first n; None: the window")
    class_weights: list[float] | Literal["skyeye_kitti360"] | None = None
    ohem: float | None = Field(None, gt=0, le=1)

    def lookup(self) -> list[int]:
        return list(FV_TO_BEV_PRESETS[self.fv_to_bev]) if isinstance(self.fv_to_bev, str) else self.fv_to_bev


def pseudo_labels(
    bev_classes: Tensor, depth: Tensor, intrinsics: Tensor, frame_to_reference: Tensor, grid: VoxelGridSpec,
    shape: tuple[int, int], classes: int, dynamic: Tensor,
) -> Tensor:
    """Majority-vote BEV classes ``[B, rows, cols]`` (255 without a vote) of the reference camera's grid footprint.

    ``bev_classes [B, T, H, W]`` (255 none) and ``depth [B, T, H, W]`` (metres, 0 none) of one camera at T frames,
    ``intrinsics [B, 3, 3]``, ``frame_to_reference [B, T, 4, 4]``; classes in ``dynamic`` vote from frame 0 only.
    """
    batch, steps, height, width = bev_classes.shape
    rows, cols = shape
    uv = pixel_grid(height, width, device=depth.device).reshape(1, -1, 2)
    votes = torch.zeros(batch, classes, rows * cols, device=depth.device)
    for t in range(steps):
        label = bev_classes[:, t].reshape(batch, -1).long()  # [B, HW]
        points = backproject(uv.expand(batch, -1, -1), depth[:, t].reshape(batch, -1).float(), intrinsics)
        points = transform_points(frame_to_reference[:, t], points)  # [B, HW, 3] in the reference camera
        col = ((points[..., 0] - grid.x_min) / (grid.x_max - grid.x_min) * cols).floor()
        row = ((grid.z_max - points[..., 2]) / (grid.z_max - grid.z_min) * rows).floor()
        inside = (col >= 0) & (col < cols) & (row >= 0) & (row < rows)
        inside &= (points[..., 1] >= grid.y_min) & (points[..., 1] < grid.y_max)
        usable = inside & (label != IGNORE) & (depth[:, t].reshape(batch, -1) > 0)
        if t > 0:
            usable &= ~torch.isin(label, dynamic)
        cell = (row.clamp(0, rows - 1) * cols + col.clamp(0, cols - 1)).long()
        index = label.clamp(0, classes - 1) * rows * cols + cell  # [B, HW] into votes.flatten(1)
        votes.view(batch, -1).scatter_add_(1, index, usable.float())
    best = votes.argmax(dim=1)  # [B, rows * cols]
    return torch.where(votes.sum(dim=1) > 0, best, IGNORE).reshape(batch, rows, cols)


class SkyEyePseudoBev(PretextTask):
    """Reads the forward's ``voxels`` and the BEV head, and ``batch.fv_window`` and ``batch.depth``."""

    kind = "skyeye_pseudo_bev"
    reads = frozenset({"voxels"})

    def __init__(self, config: SkyEyePseudoBevConfig) -> None:
        super().__init__()
        self.config = config
        weights = resolve_weights(config.class_weights, CLASS_WEIGHT_PRESETS)
        self.register_buffer("class_weights", None if weights is None else torch.tensor(weights), persistent=False)
        self.register_buffer("fv_to_bev", torch.tensor(config.lookup() + [IGNORE] * (256 - len(config.lookup()))),
                             persistent=False)
        self.register_buffer("dynamic", torch.tensor(config.dynamic, dtype=torch.long), persistent=False)

    def labels(self, batch: Batch, grid: VoxelGridSpec, shape: tuple[int, int], classes: int) -> Tensor:
        """The pseudo-labels ``[B, rows, cols]`` of the batch's windows."""
        if batch.fv_window is None or batch.depth is None:
            raise ValueError("skyeye_pseudo_bev: needs FV classes of every frame and depth (data.fv_window = true, "
                             "data.depth = true)")
        steps = min(batch.shape[1], self.config.timesteps or batch.shape[1])
        poses = batch.cam_to_world()[:, :steps, 0]  # [B, T, 4, 4] camera 0
        to_reference = relative_pose(poses, poses[:, :1])  # [B, T, 4, 4]
        beyond = sorted({v for v in self.config.lookup() if v != IGNORE and v >= classes})
        if beyond:
            raise ValueError(f"skyeye_pseudo_bev: its lookup maps FV classes to BEV classes {beyond[:5]}, beyond the "
                             f"head's {classes}")
        fv = batch.fv_window[:, :steps].long()
        unmapped = sorted(set(fv[(fv != IGNORE) & (fv >= len(self.config.lookup()))].tolist()))
        if unmapped:
            raise ValueError(f"skyeye_pseudo_bev: FV classes {unmapped[:5]} have no BEV class in its lookup "
                             f"({len(self.config.lookup())} entries; data.fv_window_classes and the lookup disagree?)")
        bev_classes = self.fv_to_bev[fv]
        return pseudo_labels(bev_classes, batch.depth[:, :steps, 0], batch.intrinsics[:, 0], to_reference, grid,
                             shape, classes, self.dynamic)

    def forward(self, outputs: ModelOutputs, batch: Batch) -> PretextOutput:
        logits = outputs.head(self.config.head)(outputs.voxels).logits  # [B, K, rows, cols]
        target = self.labels(batch, outputs.grid, tuple(logits.shape[-2:]), logits.shape[1])
        loss = weighted_cross_entropy(logits, target, self.class_weights, self.config.ohem, self.kind)
        labelled = (target != IGNORE).float().mean().item()
        return PretextOutput(loss=loss, logs={"pseudo_bev_ce": loss.item(), "pseudo_bev_labelled": labelled},
                             visuals={"pseudo_bev": target.detach()})


def build_skyeye_pseudo_bev(config: SkyEyePseudoBevConfig) -> SkyEyePseudoBev:
    return SkyEyePseudoBev(config)


@hookimpl
def letsmap_pretexts() -> list[PluginSpec]:
    return [
        spec(
            SkyEyePseudoBevConfig,
            build_skyeye_pseudo_bev,
            "SkyEye BEV pseudo-labels: FV classes + depth of the window's frames voted into BEV cells",
            requires=lambda config: Requires(heads={config.head: "bev"}, stage="finetune",
                                             truth=("fv_window", "depth")),
        )
    ]
