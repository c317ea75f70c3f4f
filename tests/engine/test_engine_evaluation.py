"""Evaluation: the share of labelled BEV cells that no voxel of camera 0's view covers; one encoder pass
for a batch's BEV and depth predictions."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from letsmap.data.batch import Batch
from letsmap.engine.evaluation import evaluate, unseen_labelled_cells
from letsmap.engine.precision import MixedPrecision
from letsmap.geometry import VoxelGridSpec, intrinsics_matrix
from letsmap.model import build_model
from letsmap.plugin_manager import load_plugins
from letsmap.recipe import load_recipe

TINY_RECIPE = Path(__file__).parent / "tiny_real.toml"

GRID = VoxelGridSpec(voxel_size=2.0, nx=8, ny=2, nz=8, x_min=-8.0, y_min=-2.0, z_min=0.0)


def test_unseen_share_counts_labelled_cells_outside_camera_0s_frustum() -> None:
    k = intrinsics_matrix(10.0, 10.0, 4.5, 4.5)  # 10 x 10 image: seen where |x| <= z / 2 and |y| <= z / 2
    bev = torch.zeros(1, 16, 16, dtype=torch.int64)  # labels at 1 m: 2 x 2 cells per voxel column
    bev[0, :, 0] = 255  # the leftmost label column is void: not counted
    batch = Batch(
        images=torch.zeros(1, 1, 2, 3, 10, 10),
        intrinsics=k.expand(1, 2, 3, 3).clone(),
        cam_to_ego=torch.eye(4).expand(1, 2, 4, 4).clone(),
        ego_poses=torch.eye(4, dtype=torch.float64).expand(1, 1, 2, 4, 4).clone(),
        sample_ids=["a;0000000000"],
        bev=bev,
    )
    centres = GRID.centres()[0]  # [Z, X, 3]; heights y = -1, 1
    x, z = centres[..., 0], centres[..., 2]
    seen = ((x.abs() <= z / 2) & (z >= 2)).flip(0)  # row 0 farthest
    seen = seen.repeat_interleave(2, 0).repeat_interleave(2, 1)  # [16, 16]
    labelled = bev[0] != 255
    unseen, total = unseen_labelled_cells(GRID, batch).tolist()
    assert total == labelled.sum().item() == 240
    assert unseen == (labelled & ~seen).sum().item()
    assert 0 < unseen < total


def test_a_batch_with_bev_labels_and_depth_truth_is_encoded_once(monkeypatch: pytest.MonkeyPatch) -> None:
    plugins = load_plugins(autoload=False)
    recipe = load_recipe(TINY_RECIPE, plugins.registry).recipe
    torch.manual_seed(0)
    model = build_model(recipe.model, plugins.registry)
    model.set_mode("finetune")
    k = intrinsics_matrix(60.0, 60.0, 47.5, 31.5)  # the tiny recipe's 64 x 96 images
    batch = Batch(
        images=torch.rand(2, 1, 1, 3, 64, 96),
        intrinsics=k.expand(2, 1, 3, 3).clone(),
        cam_to_ego=torch.eye(4).expand(2, 1, 4, 4).clone(),
        ego_poses=torch.eye(4, dtype=torch.float64).expand(2, 1, 1, 4, 4).clone(),
        sample_ids=["a;0000000000", "a;0000000001"],
        bev=torch.randint(0, 8, (2, 16, 16)),
        depth=torch.full((2, 1, 1, 64, 96), 8.0),
    )
    model.eval()
    bev, depth = model.predict_bev(batch).logits, model.predict_depth(batch)
    passes, encoder_maps = [], model.backbone.encoder_maps
    monkeypatch.setattr(model.backbone, "encoder_maps", lambda *args: passes.append(1) or encoder_maps(*args))
    both = model.predict_bev_and_depth(batch)
    assert torch.allclose(both[0].logits, bev, atol=1e-6) and torch.allclose(both[1], depth, atol=1e-5)
    passes.clear()
    result = evaluate(model, [], [batch], torch.device("cpu"), MixedPrecision("fp32", torch.device("cpu")),
                      semantic=True, keep_pictures=False)  # fmt: skip
    assert len(passes) == 1
    assert "miou" in result.metrics and "depth/abs_rel" in result.metrics
