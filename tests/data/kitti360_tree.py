"""Write a tiny KITTI-360 + KITTI-360-BEV tree with the format writers (test and bench fixture).

Every pixel encodes where it came from, so a reader's frame alignment can be checked:
perspective images hold ``R = 8 * frame mod 256``, ``G = column``, ``B = 40 * camera index``;
fisheye images hold ``R = 4 * column`` and ``G = 4 * row`` (a known pattern for resampling).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from letsmap.builtins.datasets import formats
from letsmap.builtins.datasets.formats import kitti360_layout

SEQUENCES = ("2013_05_28_drive_0000_sync", "2013_05_28_drive_0010_sync")


@dataclass
class Kitti360Tree:
    """What was written, for the tests to compare against."""

    root: Path
    bev_root: Path
    poses: dict[str, dict[int, np.ndarray]] = field(default_factory=dict)
    cam_to_pose: dict[str, np.ndarray] = field(default_factory=dict)
    perspective: dict[str, formats.RectifiedCamera] = field(default_factory=dict)
    mei: dict[str, formats.MeiCalibration] = field(default_factory=dict)
    bev: dict[str, np.ndarray] = field(default_factory=dict)
    fv: dict[str, np.ndarray] = field(default_factory=dict)


def perspective_image(frame: int, camera_index: int, size: tuple[int, int]) -> np.ndarray:
    height, width = size
    image = np.zeros((height, width, 3), dtype=np.uint8)
    image[..., 0] = (8 * frame) % 256
    image[..., 1] = (np.arange(width) % 256)[None, :]
    image[..., 2] = 40 * camera_index
    return image


def fisheye_image(size: tuple[int, int]) -> np.ndarray:
    height, width = size
    image = np.zeros((height, width, 3), dtype=np.uint8)
    image[..., 0] = (4 * np.arange(width))[None, :].clip(0, 255)
    image[..., 1] = (4 * np.arange(height))[:, None].clip(0, 255)
    return image


def _pose(rng: np.random.Generator, frame: int) -> np.ndarray:
    angle = 0.05 * frame
    pose = np.eye(4)
    pose[:3, :3] = [[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]]
    pose[:3, 3] = [frame * 1.5, 0.1 * frame, 0.0] + rng.normal(scale=0.01, size=3)
    return pose


def write_tree(
    base: Path,
    image_size: tuple[int, int] = (16, 48),
    fisheye_size: tuple[int, int] = (40, 40),
    frames: range = range(0, 8),
    unposed: tuple[int, ...] = (3,),
    bev_shape: tuple[int, int] = (6, 5),
    noise: bool = False,
) -> Kitti360Tree:
    """Two sequences of ``frames``; ``unposed`` frames have images but no pose; BEV on even frames.

    ``noise`` adds pixel noise (realistic PNG decoding cost for benchmarks; breaks the patterns).
    """
    rng = np.random.default_rng(7)
    tree = Kitti360Tree(root=base / "KITTI-360", bev_root=base / "KITTI-360-BEV")
    height, width = image_size
    for index, name in enumerate(kitti360_layout.PERSPECTIVE_CAMERAS):
        projection = np.array([[20.0, 0, width / 2, -3.0 * index], [0, 20.0, height / 2, 0], [0, 0, 1, 0]])
        angle = 0.02 * (index + 1)
        rectification = np.array([[1, 0, 0], [0, np.cos(angle), -np.sin(angle)], [0, np.sin(angle), np.cos(angle)]])
        tree.perspective[name] = formats.RectifiedCamera(projection, rectification, (width, height))
    for index, name in enumerate(kitti360_layout.CAMERAS):
        transform = np.eye(4)
        transform[:3, 3] = [0.5 * index, -0.2, 1.0]
        tree.cam_to_pose[name] = transform
    for name in kitti360_layout.FISHEYE_CAMERAS:
        tree.mei[name] = formats.MeiCalibration(
            name, fisheye_size[1], fisheye_size[0], xi=1.0, k1=0.1, k2=0.0, p1=0.0, p2=0.0,
            gamma1=12.0, gamma2=12.0, u0=fisheye_size[1] / 2 - 0.5, v0=fisheye_size[0] / 2 - 0.5,
        )
        formats.write_mei_yaml(kitti360_layout.fisheye_yaml_path(tree.root, name), tree.mei[name])
    formats.write_perspective(kitti360_layout.perspective_path(tree.root), tree.perspective)
    formats.write_cam_to_pose(kitti360_layout.cam_to_pose_path(tree.root), tree.cam_to_pose)

    ortho, front = formats.LabelMetadata(), formats.LabelMetadata()
    fish = fisheye_image(fisheye_size)
    for sequence in SEQUENCES:
        poses = {f: _pose(rng, f) for f in frames if f not in unposed}
        formats.write_poses(kitti360_layout.poses_path(tree.root, sequence), poses)
        tree.poses[sequence] = poses
        for frame in frames:
            for index, camera in enumerate(kitti360_layout.CAMERAS):
                path = kitti360_layout.image_path(tree.root, sequence, camera, frame)
                image = perspective_image(frame, index, image_size) if index < 2 else fish
                if noise:
                    image = image ^ rng.integers(0, 64, size=image.shape, dtype=np.uint8)
                formats.write_rgb(path, image)
            if frame % 2 == 0 and frame in poses:
                sample_id = kitti360_layout.sample_id_of(sequence, frame)
                tree.bev[sample_id] = rng.choice([0, 1, 2, 6, 255], size=bev_shape)
                ortho.images[sample_id] = formats.write_bev_label(tree.bev_root, sample_id, tree.bev[sample_id])
                tree.fv[sample_id] = rng.choice([0, 8, 13, 255], size=image_size)
                front.images[sample_id] = formats.write_front_label(
                    tree.bev_root, sample_id, tree.fv[sample_id], tree.perspective["image_00"].intrinsics, poses[frame]
                )
    formats.write_metadata(tree.bev_root, "ortho", ortho)
    formats.write_metadata(tree.bev_root, "front", front)
    labelled = sorted(ortho.images)
    formats.write_split(formats.split_path(tree.bev_root, "train"), [i for i in labelled if "0000_sync" in i])
    formats.write_split(formats.percentage_split_path(tree.bev_root, 1), labelled[:2])
    return tree
