"""Sample -> Batch: collate stacks every field, optional fields all-or-none, Batch.to keeps the rest."""

from __future__ import annotations

import pytest
import torch

from letsmap.data.batch import Sample, collate
from letsmap.geometry.se3 import make_pose


def _sample(sample_id: str, with_bev: bool = True) -> Sample:
    cam_to_ego = make_pose(torch.eye(3), torch.tensor([0.0, 0.0, 1.5]))[None]  # [C=1, 4, 4]
    ego_poses = torch.stack([make_pose(torch.eye(3), torch.tensor([t, 0.0, 0.0])) for t in (0.0, 2.0)])
    return Sample(
        images=torch.rand(2, 1, 3, 4, 6),
        intrinsics=torch.eye(3)[None],
        cam_to_ego=cam_to_ego,
        ego_poses=ego_poses.to(torch.float64)[:, None],  # [T, C=1, 4, 4]
        sample_id=sample_id,
        bev=torch.zeros(5, 3, dtype=torch.int64) if with_bev else None,
    )


def test_collate_stacks_fields_and_keeps_absent_optionals_none() -> None:
    batch = collate([_sample("a;0000000000"), _sample("a;0000000001")])
    assert batch.shape == (2, 2, 1, 4, 6) and batch.bev.shape == (2, 5, 3)
    assert batch.depth is None and batch.fv_semantics is None
    assert batch.sample_ids == ["a;0000000000", "a;0000000001"]
    # camera-to-world = ego-to-world @ camera-to-ego: timestep 1 is 2 m along x, 1.5 m up
    torch.testing.assert_close(batch.cam_to_world()[0, 1, 0, :3, 3], torch.tensor([2.0, 0.0, 1.5], dtype=torch.float64))


def test_collate_refuses_an_optional_field_present_in_only_some_samples() -> None:
    with pytest.raises(ValueError, match=r"'bev' is missing in samples \['a;0000000001'\]"):
        collate([_sample("a;0000000000"), _sample("a;0000000001", with_bev=False)])


def test_batch_to_moves_tensors_and_keeps_ids_and_none_fields() -> None:
    batch = collate([_sample("a;0000000000")])
    moved = batch.to("meta")
    assert moved.images.device.type == "meta" and moved.bev.device.type == "meta"
    assert moved.ego_poses.dtype == torch.float64 and moved.depth is None
    assert moved.sample_ids == batch.sample_ids and batch.images.device.type == "cpu"
