"""SkyEye's pretraining (Gosala et al., CVPR 2023): FV semantics of future frames from the t0 voxel grid.

For each frame t of the window (t0 included), the t0 voxel grid V_0 is warped with the relative pose
of camera 0, T_{t->0} = inv(pose_0) @ pose_t, and resampled into frame t's perspective frustum: the
rays of an h x w feature image at the FV head's stride, sampled at ``depth_samples`` depths (default:
one per Z slice of the grid, at the slice centres), each sample mapped into the t0 grid and read
trilinearly (zero outside it). The warp and the frustum resampling are one trilinear read, not two.
The FV head (role ``fv_semantics``, SkyEye's: mean over depth, 1x1 conv) predicts frame t's FV
classes, trained against ``batch.fv_window[:, t]`` with ``ignore_classes`` set to ignore (SkyEye's
sky and vegetation: the BEV cannot hold them), class-weighted CE with OHEM. Frame losses are weighted
``linspace(window_weights[0], window_weights[1], n)`` over the n frames and averaged (sum / n), so
the far future counts least; a frame without a labelled pixel adds zero and still counts in n.
"""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F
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
    resize_intrinsics,
    spec,
    transform_points,
)

from .bev_ce import IGNORE, resolve_weights, weighted_cross_entropy

# SkyEye's kitti_defaults.ini fv_class_weights, in the order of its 10 FV classes (road ... truck)
FV_CLASS_WEIGHT_PRESETS = {
    "skyeye_kitti360": (2.5539, 3.8968, 1.9405, 1.7729, 5.6612, 3.6329, 29.7894, 24.0978, 3.7109, 8.2586),
}


class SkyEyeFvConfig(BaseModel):
    """SkyEye's kitti_fv.ini: a window of frames t0, t0+2, ..., t0+10 (the recipe's timesteps), OHEM 0.25."""

    model_config = ConfigDict(extra="forbid")
    kind: Literal["skyeye_fv"] = "skyeye_fv"
    head: str = "fv"
    timesteps: int | None = Field(None, ge=1, description="supervise the first n timesteps; None: the window")
    window_weights: tuple[float, float] = Field((1.0, 0.2), description="weights of the first and last frame")
    ignore_classes: list[int] = Field(
        default_factory=lambda: [3, 5], description="FV classes set to ignore (SkyEye's set: vegetation 3, sky 5; "
        "as train ids: 8 and 10)",
    )
    class_weights: list[float] | Literal["skyeye_kitti360"] | None = None  # one per FV class, or a preset name
    ohem: float | None = Field(None, gt=0, le=1)  # share of the hardest labelled pixels kept (SkyEye: 0.25)
    depth_samples: int | None = Field(None, ge=2, description="depths per ray; None: one per Z slice of the grid")

    def weights(self) -> list[float] | None:
        return resolve_weights(self.class_weights, FV_CLASS_WEIGHT_PRESETS)


def window_weights(first: float, last: float, frames: int) -> Tensor:
    """Per-frame loss weights ``[n]``: linear from ``first`` (t0) to ``last`` (SkyEye: linspace(1, 0.2, n))."""
    return torch.linspace(first, last, frames, dtype=torch.float64)


def frustum_depths(grid: VoxelGridSpec, samples: int | None, device: torch.device) -> Tensor:
    """Camera-frame z ``[D]`` of the frustum's samples: the Z slice centres, or ``samples`` spread over them."""
    first, last = grid.z_min + grid.voxel_size / 2, grid.z_max - grid.voxel_size / 2
    return torch.linspace(first, last, samples or grid.nz, device=device)


def frustum_features(
    volume: Tensor,
    grid: VoxelGridSpec,
    intrinsics: Tensor,
    camera_to_grid: Tensor,
    feature_size: tuple[int, int],
    depths: Tensor,
) -> Tensor:
    """The grid ``[B, F, Y, Z, X]`` resampled into a camera's frustum: ``[B, F, D, h, w]``.

    Sample (d, v, u) is the point at camera-frame z ``depths[d]`` on the ray through feature pixel (u, v)
    (intrinsics ``[B, 3, 3]`` of the h x w feature image), mapped into the grid's frame by
    ``camera_to_grid [B, 4, 4]`` and read trilinearly (zero outside the grid).
    """
    batch = volume.shape[0]
    height, width = feature_size
    uv = pixel_grid(height, width, device=volume.device).reshape(1, -1, 2)  # [1, hw, 2]
    rays = backproject(uv, torch.ones_like(uv[..., 0]), intrinsics).expand(batch, -1, -1)  # [B, hw, 3], z = 1
    points = rays[:, None] * depths.to(rays.dtype)[None, :, None, None]  # [B, D, hw, 3]
    points = transform_points(camera_to_grid, points.reshape(batch, -1, 3))  # [B, D * hw, 3] in the grid frame
    coords = grid.normalise(points).reshape(batch, len(depths), height, width, 3)  # grid_sample's (x, z, y)
    sampled = F.grid_sample(volume.float(), coords.float(), mode="bilinear", padding_mode="zeros", align_corners=False)
    return sampled.to(volume.dtype)  # [B, F, D, h, w]


class SkyEyeFrontView(PretextTask):
    """Reads the forward's ``voxels`` (V_0), the grid, the FV head and ``batch.fv_window``."""

    kind = "skyeye_fv"
    reads = frozenset({"voxels"})

    def __init__(self, config: SkyEyeFvConfig) -> None:
        super().__init__()
        self.config = config
        weights = config.weights()
        self.register_buffer("class_weights", None if weights is None else torch.tensor(weights), persistent=False)
        self.register_buffer("ignored", torch.tensor(config.ignore_classes, dtype=torch.long), persistent=False)

    def frame_logits(self, outputs: ModelOutputs, batch: Batch, t: int) -> Tensor:
        """FV logits ``[B, K, H, W]`` of camera 0 at timestep ``t`` from V_0 warped to it."""
        _, _, _, height, width = batch.shape
        head = outputs.head(self.config.head)
        feature_size = (height // head.stride, width // head.stride)
        intrinsics = resize_intrinsics(batch.intrinsics[:, 0], (height, width), feature_size)
        poses = batch.cam_to_world()[:, :, 0]  # [B, T, 4, 4] camera 0
        depths = frustum_depths(outputs.grid, self.config.depth_samples, batch.images.device)
        frustum = frustum_features(
            outputs.voxels.features, outputs.grid, intrinsics, relative_pose(poses[:, t], poses[:, 0]),
            feature_size, depths,
        )
        return head(frustum, (height, width))

    def forward(self, outputs: ModelOutputs, batch: Batch) -> PretextOutput:
        config = self.config
        if batch.fv_window is None:
            raise ValueError(f"skyeye_fv: batch {batch.sample_ids[:3]}... has no FV classes per frame "
                             "(batch.fv_window is None: set data.fv_window = true)")
        steps = min(batch.shape[1], config.timesteps or batch.shape[1])
        weights = window_weights(*config.window_weights, steps)
        terms, logs = [], {}
        for t in range(steps):
            logits = self.frame_logits(outputs, batch, t)  # [B, K, H, W]
            target = batch.fv_window[:, t].long()  # [B, H, W]
            target = target.masked_fill(torch.isin(target, self.ignored), IGNORE)
            term = weighted_cross_entropy(logits, target, self.class_weights, config.ohem, self.kind,
                                          "data.fv_window_classes and the head's classes differ?")
            terms.append(weights[t].item() * term)
            logs[f"fv_t{t}"] = term.item()
            logs[f"fv_t{t}_labelled"] = (target != IGNORE).float().mean().item()  # share of pixels supervised
        loss = torch.stack(terms).sum() / steps
        logs["fv"] = loss.item()
        return PretextOutput(loss=loss, logs=logs)


def build_skyeye_fv(config: SkyEyeFvConfig) -> SkyEyeFrontView:
    return SkyEyeFrontView(config)


def skyeye_fv_requires(config: SkyEyeFvConfig) -> Requires:
    """The FV head it names, pretraining, and FV classes of every window frame."""
    return Requires(heads={config.head: "fv_semantics"}, stage="pretrain", truth=("fv_window",))


@hookimpl
def letsmap_pretexts() -> list[PluginSpec]:
    return [
        spec(
            SkyEyeFvConfig,
            build_skyeye_fv,
            "SkyEye pretraining: t0 voxel grid warped to each window frame -> FV semantics, weights 1 -> 0.2",
            requires=skyeye_fv_requires,
        )
    ]
