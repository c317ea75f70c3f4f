"""Done-means 1: the synthetic world's KITTI-360-layout output, read by the kitti360 plugin,
gives back the generator's images, intrinsics, poses, BEV labels and visibility exactly (cells
outside the front camera's frustum are ignored, as in the paper's labels)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from letsmap.builtins.datasets.formats import OUTSIDE, VOID, kitti360_layout
from letsmap.builtins.datasets.kitti360 import Kitti360Config, build_kitti360
from letsmap.builtins.datasets.synthetic_world.bev import bev_truth
from letsmap.builtins.datasets.synthetic_world.options import BevOptions, SynthOptions
from letsmap.builtins.datasets.synthetic_world.raycast import render_view
from letsmap.builtins.datasets.synthetic_world.visibility import bev_visibility
from letsmap.builtins.datasets.synthetic_world.writer import build_sequence, dataset_roots, generate_dataset

OPTIONS = SynthOptions(sequences=1, frames=5, height=16, width=32, blocks=2, val_sequences=0,
                       bev=BevOptions(rows=10, cols=12, resolution=1.0))


@pytest.fixture(scope="module")
def generated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("synthetic")
    generate_dataset(out, OPTIONS)
    return out


def test_kitti360_plugin_reads_back_the_generated_world_exactly(generated: Path) -> None:
    root, bev_root = dataset_roots(generated)
    source = build_kitti360(Kitti360Config(
        root=root, bev_root=bev_root, cameras=list(kitti360_layout.CAMERAS), timesteps=[0, 1, 2],
        image_size=(OPTIONS.height, OPTIONS.width), fit="stretch", val_sequences=[], side_cameras="pinhole",
        depth=True, visibility=True,
    ))
    world = build_sequence(OPTIONS, 0)
    assert source.ids("train") == [kitti360_layout.sample_id_of(world.name, f) for f in (0, 1, 2)]
    assert source.labelled_ids("train") == source.ids("train")
    sample = source.window(kitti360_layout.sample_id_of(world.name, 1))  # frames 1, 2, 3

    torch.testing.assert_close(sample.intrinsics, torch.tensor(world.rig.intrinsics, dtype=torch.float32),
                               rtol=0, atol=0)
    torch.testing.assert_close(sample.cam_to_ego, torch.tensor(world.rig.cam_to_ego, dtype=torch.float32),
                               rtol=0, atol=0)
    every_camera = torch.tensor(world.poses[1:4])[:, None].expand(-1, len(kitti360_layout.CAMERAS), -1, -1)
    torch.testing.assert_close(sample.ego_poses, every_camera, rtol=0, atol=0)
    for t, frame in enumerate((1, 2, 3)):
        pose = world.poses[frame]
        prims = world.town.primitives_at(frame)
        candidates = world.town.primitives_near(pose[0, 3], pose[1, 3], OPTIONS.view_distance)
        for c in range(4):
            view = render_view(world.town, prims, candidates, pose @ world.rig.cam_to_ego[c],
                               world.rig.intrinsics[c], OPTIONS.height, OPTIONS.width)
            expected = torch.from_numpy(view.rgb).permute(2, 0, 1).float() / 255
            torch.testing.assert_close(sample.images[t, c], expected, rtol=0, atol=0)
            valid = (view.depth > 0) & (view.depth < 255)
            np.testing.assert_allclose(sample.depth[t, c].numpy()[valid], view.depth[valid], atol=1 / 512)
        if t == 0:
            front = render_view(world.town, prims, candidates, pose @ world.rig.cam_to_ego[0],
                                world.rig.intrinsics[0], OPTIONS.height, OPTIONS.width)
            visibility = bev_visibility(front.depth, world.rig.intrinsics[0], OPTIONS.bev, OPTIONS.rig.height)
            truth = bev_truth(world.town, prims, candidates, pose @ world.rig.cam_to_ego[0], OPTIONS.bev)
            truth[visibility == OUTSIDE] = VOID
            assert (truth != VOID).any()  # a real map, not an all-void one
            assert (visibility == OUTSIDE).any() and (visibility != OUTSIDE).any()
            np.testing.assert_array_equal(sample.bev.numpy(), truth)
            np.testing.assert_array_equal(sample.bev_visibility.numpy(), visibility)
