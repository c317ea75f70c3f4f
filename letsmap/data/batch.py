"""One sample type and one batch type flow through every stage.

A sample is a temporal window: timestep 0 is the frame the model maps, timesteps 1..T-1 are the
future frames that supervise it. Cameras are ordered as the recipe lists them; camera 0 is the
reference camera whose frame the BEV map and voxel grid live in. Each image carries the ego pose
of its own frame (a dataset may take a camera at a frame offset, e.g. KITTI-360's side fisheyes
10 frames later), so poses are per (timestep, camera). Conventions: see
``letsmap.geometry`` (camera x right, y down, z forward; poses are X-to-world 4x4).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields

import torch
from torch import Tensor


@dataclass
class Sample:
    """One temporal window from a dataset (no batch dimension)."""

    images: Tensor  # [T, C, 3, H, W] float32 in [0, 1]
    intrinsics: Tensor  # [C, 3, 3] float32, pixels of the (resized/cropped) image
    cam_to_ego: Tensor  # [C, 4, 4] float32, camera-to-ego (rig) transform
    ego_poses: Tensor  # [T, C, 4, 4] float64, ego-to-world at the frame of each image
    sample_id: str  # dataset-specific id of timestep 0, e.g. "<seq>;<%010d frame>"
    bev: Tensor | None = None  # [rows, cols] int64 classes at t0 (row 0 farthest, cols lateral), 255 = ignore
    depth: Tensor | None = None  # [T, C, H, W] float32 metres, 0 = invalid (evaluation only)
    fv_semantics: Tensor | None = None  # [C, H, W] int64 FV classes at t0, 255 = ignore
    bev_visibility: Tensor | None = None  # [rows, cols] int64 0 visible, 1 occluded, 2 outside camera 0's frustum
    # [T, H, W] uint8 FV classes of camera 0 at every timestep (uint8 keeps a long window small), 255 = ignore
    fv_window: Tensor | None = None

    def cam_to_world(self) -> Tensor:
        """Camera-to-world poses ``[T, C, 4, 4]`` (float64)."""
        return self.ego_poses @ self.cam_to_ego.to(torch.float64)[None]


@dataclass
class Batch:
    """Samples stacked along a leading batch dimension B; same fields and meaning as Sample."""

    images: Tensor  # [B, T, C, 3, H, W]
    intrinsics: Tensor  # [B, C, 3, 3]
    cam_to_ego: Tensor  # [B, C, 4, 4]
    ego_poses: Tensor  # [B, T, C, 4, 4] float64
    sample_ids: list[str]
    bev: Tensor | None = None  # [B, rows, cols]
    depth: Tensor | None = None  # [B, T, C, H, W]
    fv_semantics: Tensor | None = None  # [B, C, H, W]
    bev_visibility: Tensor | None = None  # [B, rows, cols]
    fv_window: Tensor | None = None  # [B, T, H, W] uint8

    @property
    def shape(self) -> tuple[int, int, int, int, int]:
        """(B, T, C, H, W)."""
        b, t, c, _, h, w = self.images.shape
        return b, t, c, h, w

    def cam_to_world(self) -> Tensor:
        """Camera-to-world poses ``[B, T, C, 4, 4]`` (float64)."""
        return self.ego_poses @ self.cam_to_ego.to(torch.float64)[:, None]

    def to(self, device: torch.device | str, non_blocking: bool = False) -> Batch:
        """The same batch with every tensor moved to ``device``."""
        return self._map_tensors(lambda tensor: tensor.to(device, non_blocking=non_blocking))

    def pin_memory(self) -> Batch:
        """Pinned copy, so the DataLoader's ``pin_memory=True`` works with this custom type."""
        return self._map_tensors(Tensor.pin_memory)

    def _map_tensors(self, fn: Callable[[Tensor], Tensor]) -> Batch:
        """A new batch with ``fn`` applied to every tensor field (optional ones left None, ids kept)."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        return Batch(**{name: fn(v) if isinstance(v, Tensor) else v for name, v in values.items()})


def _stack_optional(samples: list[Sample], name: str) -> Tensor | None:
    values = [getattr(s, name) for s in samples]
    present = [v is not None for v in values]
    if not any(present):
        return None
    if not all(present):
        missing = [s.sample_id for s, p in zip(samples, present, strict=True) if not p]
        raise ValueError(f"collate: field '{name}' is missing in samples {missing} but present in others")
    return torch.stack(values)


def collate(samples: list[Sample]) -> Batch:
    """Stack samples into a Batch; optional fields must be present in all or none."""
    if not samples:
        raise ValueError("collate: empty list of samples")
    for s in samples:
        if s.ego_poses.shape != (*s.images.shape[:2], 4, 4):
            raise ValueError(f"collate: sample {s.sample_id} has ego_poses {tuple(s.ego_poses.shape)}, expected "
                             f"one pose per (timestep, camera) {(*s.images.shape[:2], 4, 4)}")
    return Batch(
        images=torch.stack([s.images for s in samples]),
        intrinsics=torch.stack([s.intrinsics for s in samples]),
        cam_to_ego=torch.stack([s.cam_to_ego for s in samples]),
        ego_poses=torch.stack([s.ego_poses for s in samples]),
        sample_ids=[s.sample_id for s in samples],
        bev=_stack_optional(samples, "bev"),
        depth=_stack_optional(samples, "depth"),
        fv_semantics=_stack_optional(samples, "fv_semantics"),
        bev_visibility=_stack_optional(samples, "bev_visibility"),
        fv_window=_stack_optional(samples, "fv_window"),
    )
