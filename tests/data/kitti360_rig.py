"""A KITTI-360 tree with the real rig: calibration of image_00 and the side fisheyes, a straight drive.

Calibration values of the KITTI-360 release (calibration/perspective.txt, calib_cam_to_pose.txt,
image_02.yaml, image_03.yaml); R_rect_00 is taken as the identity (the release's is within 0.4 deg
of it). The IMU frame is x forward, y right, z down; the drive goes 1 m per frame along x (about
36 km/h at 10 Hz). Images are black: the tests here read poses and calibration. The street the
reference depth is measured in: flat ground 1.55 m below image_00, facades 8 m left and right.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from letsmap.builtins.datasets import formats
from letsmap.builtins.datasets.formats import kitti360_layout
from letsmap.geometry.camera import backproject, pixel_grid

SEQUENCE = "2013_05_28_drive_0000_sync"
IMAGE_00_SIZE = (376, 1408)  # (H, W)
FISHEYE_SIZE = (1400, 1400)
IMAGE_00_K = np.array([[552.554261, 0.0, 682.049453], [0.0, 552.554261, 238.769549], [0.0, 0.0, 1.0]])
CAM_TO_POSE = {  # 3x4 rows of calib_cam_to_pose.txt
    "image_00": [0.0371783278, -0.0986182135, 0.9944306009, 1.5752681039, 0.9992675562, -0.0053553387,
                 -0.0378902567, 0.0043914093, 0.0090621821, 0.9951109327, 0.0983468786, -0.6500000000],
    "image_02": [0.9995185086, 0.0041276589, -0.0307524527, 0.7264036936, -0.0307926666, 0.0100608424,
                 -0.9994751579, -0.1499658517, -0.0038160970, 0.9999408692, 0.0101830998, -1.0686400091],
    "image_03": [-0.9996821702, 0.0005703407, -0.0252038325, 0.7016842127, -0.0252033830, 0.0007820814,
                 0.9996820384, 0.7463650950, 0.0005898709, 0.9999995315, -0.0007674583, -1.0751978255],
}  # fmt: skip
MEI = {  # xi, k1, k2, p1, p2, gamma1, gamma2, u0, v0
    "image_02": (2.2134047507854890, 1.6798235660113681e-02, 1.6548773243373522, 4.2223943394772046e-04,
                 4.2462134260997584e-04, 1.3363220825849971e03, 1.3357883350012958e03, 7.1694323510126321e02,
                 7.0576498308221585e02),
    "image_03": (2.5535139132482758, 4.9370396274089505e-02, 4.5068455478645308, 1.3477698472982495e-03,
                 -7.0340482615055284e-04, 1.4854388981875156e03, 1.4849477411748708e03, 6.9888316784030962e02,
                 6.9814541887723055e02),
}  # fmt: skip
CAMERA_HEIGHT = 1.55  # image_00 above the ground (m)
STREET_HALF_WIDTH = 8.0  # facades left and right of the ego path (m)


def write_rig_tree(base: Path, frames: int = 14) -> Path:
    """The KITTI-360 root of a ``frames``-long straight drive seen by image_00, image_02 and image_03."""
    root = base / "KITTI-360"
    projection = np.concatenate([IMAGE_00_K, np.zeros((3, 1))], axis=1)
    size = (IMAGE_00_SIZE[1], IMAGE_00_SIZE[0])
    formats.write_perspective(kitti360_layout.perspective_path(root), {
        name: formats.RectifiedCamera(projection, np.eye(3), size) for name in kitti360_layout.PERSPECTIVE_CAMERAS
    })
    cam_to_pose = {}
    for name, values in CAM_TO_POSE.items():
        cam_to_pose[name] = np.eye(4)
        cam_to_pose[name][:3] = np.reshape(values, (3, 4))
    formats.write_cam_to_pose(kitti360_layout.cam_to_pose_path(root), cam_to_pose)
    for name, (xi, k1, k2, p1, p2, gamma1, gamma2, u0, v0) in MEI.items():
        formats.write_mei_yaml(kitti360_layout.fisheye_yaml_path(root, name), formats.MeiCalibration(
            name, FISHEYE_SIZE[1], FISHEYE_SIZE[0], xi, k1, k2, p1, p2, gamma1, gamma2, u0, v0))
    poses = {}
    for frame in range(frames):
        poses[frame] = np.eye(4)
        poses[frame][0, 3] = float(frame)
    formats.write_poses(kitti360_layout.poses_path(root, SEQUENCE), poses)
    for camera, shape in (("image_00", IMAGE_00_SIZE), ("image_02", FISHEYE_SIZE), ("image_03", FISHEYE_SIZE)):
        black = np.zeros((*shape, 3), dtype=np.uint8)
        for frame in range(frames):
            formats.write_rgb(kitti360_layout.image_path(root, SEQUENCE, camera, frame), black)
    return root


def street_depth(intrinsics: torch.Tensor, cam_to_ego: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Depth (camera z, m) ``[H, W]`` of image_00's view of the street: the nearest of ground and facades."""
    height, width = size
    rays = backproject(pixel_grid(height, width).reshape(-1, 2).double(), torch.ones(height * width,
                       dtype=torch.float64), intrinsics.double())  # [HW, 3] camera frame, z = 1
    rotation, centre = cam_to_ego[:3, :3].double(), cam_to_ego[:3, 3].double()
    directions = rays @ rotation.T  # [HW, 3] ego frame (x forward, y right, z down)
    ground_z = centre[2] + CAMERA_HEIGHT
    hits = [(ground_z - centre[2]) / directions[:, 2]]
    hits += [(side * STREET_HALF_WIDTH - centre[1]) / directions[:, 1] for side in (-1.0, 1.0)]
    scale = torch.stack(hits).where(torch.stack(hits) > 0, torch.tensor(torch.inf, dtype=torch.float64))
    return scale.min(dim=0).values.reshape(height, width)  # z = 1 rays: the scale is the depth
