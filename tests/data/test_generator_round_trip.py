"""A generator's in-memory world written with the documented mapping reads back exactly.

This is the path the synthetic world takes: pinhole K per camera, camera-to-rig transforms,
rig-to-world poses and BEV maps -> KITTI-360 + KITTI-360-BEV files -> kitti360 plugin.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from letsmap.builtins.datasets import formats
from letsmap.builtins.datasets.formats import kitti360_layout
from letsmap.builtins.datasets.kitti360 import Kitti360Config, build_kitti360

SEQUENCE = "2013_05_28_drive_0000_sync"
HEIGHT, WIDTH, FRAMES = 12, 20, 5


def test_world_written_with_the_formats_reads_back_exactly(tmp_path: Path) -> None:
    rng = np.random.default_rng(11)
    k = np.array([[17.3, 0, (WIDTH - 1) / 2], [0, 17.3, (HEIGHT - 1) / 2], [0, 0, 1]])
    cam_to_ego = {}
    for index, name in enumerate(kitti360_layout.CAMERAS):
        angle = 0.4 * index
        t = np.eye(4)
        t[:3, :3] = [[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]]
        t[:3, 3] = rng.normal(size=3)
        cam_to_ego[name] = t
    images = rng.integers(0, 256, size=(FRAMES, 4, HEIGHT, WIDTH, 3), dtype=np.uint8)
    poses = {}
    for frame in range(FRAMES):
        pose = np.eye(4)
        pose[:3, 3] = rng.normal(size=3) * 10
        poses[frame] = pose
    bev = {f: rng.choice([0, 3, 7, 255], size=(9, 7)) for f in range(FRAMES)}

    root, bev_root = tmp_path / "raw", tmp_path / "bev"
    rectified = formats.RectifiedCamera(np.hstack([k, np.zeros((3, 1))]), np.eye(3), (WIDTH, HEIGHT))
    formats.write_perspective(kitti360_layout.perspective_path(root), {"image_00": rectified, "image_01": rectified})
    formats.write_cam_to_pose(kitti360_layout.cam_to_pose_path(root), cam_to_ego)
    for name in kitti360_layout.FISHEYE_CAMERAS:
        formats.write_mei_yaml(kitti360_layout.fisheye_yaml_path(root, name),
                               formats.pinhole_as_mei(name, k, WIDTH, HEIGHT))
    formats.write_poses(kitti360_layout.poses_path(root, SEQUENCE), poses)
    ortho = formats.LabelMetadata()
    for frame in range(FRAMES):
        for index, name in enumerate(kitti360_layout.CAMERAS):
            formats.write_rgb(kitti360_layout.image_path(root, SEQUENCE, name, frame), images[frame, index])
        sample_id = kitti360_layout.sample_id_of(SEQUENCE, frame)
        ortho.images[sample_id] = formats.write_bev_label(bev_root, sample_id, bev[frame])
    formats.write_metadata(bev_root, "ortho", ortho)

    source = build_kitti360(Kitti360Config(
        root=root, bev_root=bev_root, cameras=list(kitti360_layout.CAMERAS), timesteps=[0, 1, 2, 3],
        image_size=(HEIGHT, WIDTH), fit="stretch", val_sequences=[], fisheye_rotation_deg=(0.0, 0.0),
    ))
    assert source.ids("train") == [kitti360_layout.sample_id_of(SEQUENCE, f) for f in (0, 1)]
    sample = source.window(kitti360_layout.sample_id_of(SEQUENCE, 1))
    expected_images = torch.from_numpy(images[1:5]).permute(0, 1, 4, 2, 3).float() / 255
    torch.testing.assert_close(sample.images, expected_images, rtol=0, atol=0)
    torch.testing.assert_close(sample.intrinsics, torch.tensor(np.stack([k] * 4), dtype=torch.float32), rtol=0, atol=0)
    expected_cam_to_ego = torch.tensor(np.stack([cam_to_ego[n] for n in kitti360_layout.CAMERAS]), dtype=torch.float32)
    torch.testing.assert_close(sample.cam_to_ego, expected_cam_to_ego, rtol=0, atol=0)
    expected_poses = torch.tensor(np.stack([[poses[f]] * 4 for f in range(1, 5)]))  # [T, C, 4, 4]
    torch.testing.assert_close(sample.ego_poses, expected_poses, rtol=0, atol=0)
    np.testing.assert_array_equal(sample.bev.numpy(), bev[1])
