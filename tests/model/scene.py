"""A hand-made street for the model tests: ground plane, two side walls, a far wall and a box.

Everything is ray-cast analytically, so images, depth and BEV labels are exact. World frame =
camera 0 at t0 (x right, y down, z forward). Camera 1 sits 0.5 m to the right of camera 0; the
rig moves 0.8 m forward per timestep. Surfaces carry smooth multi-frequency colour textures, so a
photometric loss has gradients to follow.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from letsmap.data.batch import Batch, Sample, collate
from letsmap.geometry.camera import backproject, intrinsics_matrix, pixel_grid
from letsmap.geometry.se3 import make_pose, transform_points

GROUND_Y = 1.5  # the camera is 1.5 m above the road
WALL_X = 6.0
FAR_Z = 30.0
BOX = ((-1.5, 1.5), (-0.5, GROUND_Y), (7.0, 10.0))  # x, y, z extents of a car-sized box
ROAD, BUILDING, CAR = 0, 2, 6


def _texture(points: Tensor, surface: Tensor) -> Tensor:
    """RGB in [0, 1] ``[N, 3]`` from world points ``[N, 3]`` and a surface id ``[N]``: smooth waves."""
    x, y, z = points.unbind(-1)
    phase = surface.to(points.dtype)[:, None] * torch.tensor([0.7, 1.3, 2.1])
    waves = torch.stack([torch.sin(1.1 * x + 0.7 * z), torch.sin(1.3 * z - 0.9 * y), torch.cos(0.8 * x + 1.2 * y)], -1)
    return (0.5 + 0.4 * torch.sin(1.5 * waves + phase)).clamp(0, 1)


def ray_cast(origins: Tensor, directions: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Nearest hit distance ``[N]``, hit points ``[N, 3]`` and surface ids ``[N]`` of world rays ``[N, 3]``."""
    inf = torch.full_like(directions[:, 0], math.inf)
    candidates, ids = [], []

    def plane(axis: int, value: float, surface: int, bounds: tuple[tuple[float, float], ...] | None = None) -> None:
        t = (value - origins[:, axis]) / directions[:, axis]
        t = torch.where(t > 1e-6, t, inf)
        if bounds is not None:
            hit = origins + t[:, None].clamp(max=1e6) * directions
            for other, (low, high) in enumerate(bounds):
                if other != axis:
                    t = torch.where((hit[:, other] >= low) & (hit[:, other] <= high), t, inf)
        candidates.append(t)
        ids.append(surface)

    plane(1, GROUND_Y, 1)
    plane(0, -WALL_X, 2)
    plane(0, WALL_X, 3)
    plane(2, FAR_Z, 4)
    for axis in range(3):
        for side in BOX[axis]:
            plane(axis, side, 5, BOX)
    stacked = torch.stack(candidates, -1)  # [N, planes]
    distance, which = stacked.min(-1)
    surface = torch.tensor(ids)[which]
    return distance, origins + distance[:, None] * directions, surface


def render(cam_to_world: Tensor, intrinsics: Tensor, height: int, width: int) -> tuple[Tensor, Tensor]:
    """Image ``[3, H, W]`` and camera-frame depth ``[H, W]`` of one pinhole camera."""
    uv = pixel_grid(height, width).reshape(-1, 2)
    rays = backproject(uv, torch.ones(uv.shape[0]), intrinsics)  # [HW, 3], z = 1
    world = transform_points(cam_to_world.to(torch.float32), torch.cat([torch.zeros(1, 3), rays]))
    origin, ends = world[:1], world[1:]
    directions = ends - origin
    distance, points, surface = ray_cast(origin.expand_as(directions), directions)  # distance in z = 1 units
    image = _texture(points, surface).T.reshape(3, height, width)
    return image, distance.reshape(height, width)


def bev_labels(rows: int, cols: int, x_min: float, z_max: float, resolution: float) -> Tensor:
    """BEV classes ``[rows, cols]`` (row 0 farthest): road between the walls, building beyond, the box a car."""
    z = z_max - (torch.arange(rows) + 0.5) * resolution
    x = x_min + (torch.arange(cols) + 0.5) * resolution
    zz, xx = torch.meshgrid(z, x, indexing="ij")
    labels = torch.full((rows, cols), ROAD, dtype=torch.long)
    labels[xx.abs() >= WALL_X] = BUILDING
    in_box = (xx >= BOX[0][0]) & (xx <= BOX[0][1]) & (zz >= BOX[2][0]) & (zz <= BOX[2][1])
    labels[in_box] = CAR
    return labels


def street_window(
    height: int = 64,
    width: int = 192,
    steps: int = 3,
    cameras: int = 2,
    step_forward: float = 0.8,
    bev_grid: tuple[int, int, float, float, float] = (16, 16, -8.0, 16.0, 1.0),
) -> Sample:
    """One window of the street; ``bev_grid`` = (rows, cols, x_min, z_max, resolution)."""
    k = intrinsics_matrix(width / 2, width / 2, (width - 1) / 2, (height - 1) / 2)
    eye = torch.eye(3, dtype=torch.float64)
    cam_to_ego = torch.stack(
        [make_pose(eye, torch.tensor([0.5 * c, 0.0, 0.0], dtype=torch.float64)) for c in range(cameras)]
    ).to(torch.float32)
    ego_poses = torch.stack(
        [make_pose(eye, torch.tensor([0.0, 0.0, step_forward * t], dtype=torch.float64)) for t in range(steps)]
    )
    images = torch.empty(steps, cameras, 3, height, width)
    depth = torch.empty(steps, cameras, height, width)
    for t in range(steps):
        for c in range(cameras):
            pose = ego_poses[t] @ cam_to_ego[c].to(torch.float64)
            images[t, c], depth[t, c] = render(pose, k, height, width)
    return Sample(
        images=images,
        intrinsics=k.expand(cameras, 3, 3).clone(),
        cam_to_ego=cam_to_ego,
        ego_poses=ego_poses[:, None].expand(-1, cameras, -1, -1).clone(),  # [T, C, 4, 4]
        sample_id="street;0000000000",
        bev=bev_labels(*bev_grid),
        depth=depth,
    )


def street_batch(**options: object) -> Batch:
    return collate([street_window(**options)])
