"""Voxel grids in the reference camera frame: lifting image features, resampling, collapsing, visibility.

A grid is axis-aligned in a camera frame (x right, y down, z forward) and stores features as
``[B, F, Y, Z, X]``: index (j, k, i) is the voxel centred at x = x_min + (i + 0.5) s,
y = y_min + (j + 0.5) s, z = z_min + (k + 0.5) s for voxel size s. That layout is grid_sample's
``[N, C, D, H, W]`` with D = Y, H = Z, W = X, so its grid coordinates are (x_n, z_n, y_n),
normalised with align_corners=False exactly like pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from letsmap.geometry.bev import BevSpec
from letsmap.geometry.camera import backproject, pixel_grid, project, resize_intrinsics
from letsmap.geometry.chunking import map_chunks
from letsmap.geometry.sampling import Masked, grid_sample_float32, in_image, sample_pixels
from letsmap.geometry.se3 import transform_points


@dataclass(frozen=True)
class VoxelGridSpec:
    """Metric extent and resolution of a grid of cubic voxels in a camera frame (metres)."""

    voxel_size: float
    nx: int  # lateral (camera x, left to right)
    ny: int  # height (camera y, top to bottom)
    nz: int  # forward (camera z, near to far)
    x_min: float
    y_min: float
    z_min: float

    @property
    def shape(self) -> tuple[int, int, int]:
        """Spatial shape in the feature layout: (Y, Z, X)."""
        return self.ny, self.nz, self.nx

    @property
    def x_max(self) -> float:
        return self.x_min + self.nx * self.voxel_size

    @property
    def y_max(self) -> float:
        return self.y_min + self.ny * self.voxel_size

    @property
    def z_max(self) -> float:
        return self.z_min + self.nz * self.voxel_size

    @classmethod
    def kitti360_skyeye(cls) -> VoxelGridSpec:
        """SkyEye's KITTI-360 grid: 8 BEV pixels (0.5952 m) per voxel, X 96, Z 88, Y 34 from y = -17 m."""
        size = 8 * 0.0744
        return cls(voxel_size=size, nx=96, ny=34, nz=88, x_min=-48 * size, y_min=-17.0, z_min=0.0)

    def bev_spec(self, upsample: int = 1) -> BevSpec:
        """The BEV raster covering this grid's x-z footprint, ``upsample`` BEV pixels per voxel."""
        return BevSpec(
            resolution=self.voxel_size / upsample,
            rows=self.nz * upsample,
            cols=self.nx * upsample,
            x_min=self.x_min,
            z_max=self.z_max,
        )

    def centres(self, device: torch.device | str | None = None, dtype: torch.dtype = torch.float32) -> Tensor:
        """Voxel centres ``[Y, Z, X, 3]`` as (x, y, z) in the grid's camera frame."""
        axes = [
            start + (torch.arange(count, device=device, dtype=dtype) + 0.5) * self.voxel_size
            for start, count in ((self.y_min, self.ny), (self.z_min, self.nz), (self.x_min, self.nx))
        ]
        y, z, x = torch.meshgrid(*axes, indexing="ij")
        return torch.stack([x, y, z], dim=-1)

    def normalise(self, points: Tensor) -> Tensor:
        """Points ``[..., 3]`` (x, y, z) -> grid_sample coordinates ``[..., 3]`` (x_n, z_n, y_n) in [-1, 1] inside."""
        x_n = 2 * (points[..., 0] - self.x_min) / (self.x_max - self.x_min) - 1
        y_n = 2 * (points[..., 1] - self.y_min) / (self.y_max - self.y_min) - 1
        z_n = 2 * (points[..., 2] - self.z_min) / (self.z_max - self.z_min) - 1
        return torch.stack([x_n, z_n, y_n], dim=-1)


def _sample_grid(volume: Tensor, spec: VoxelGridSpec, points: Tensor) -> Masked:
    """Trilinear samples of ``volume [B, F, Y, Z, X]`` at grid-frame points ``[B, N, 3]`` -> ``[B, F, N]``.

    Zero outside the grid; valid where the point lies inside the grid's extent.
    """
    coords = spec.normalise(points)  # [B, N, 3]
    sampled = grid_sample_float32(volume, coords[:, None, None])  # [B, F, 1, 1, N]
    inside = (coords.abs() <= 1).all(dim=-1)[:, None]  # [B, 1, N]
    return Masked(values=sampled[:, :, 0, 0], valid=inside)


def _ray_sums(volume: Tensor, spec: VoxelGridSpec, points: Tensor) -> Tensor:
    """Sums of the trilinear samples of ``volume [B, F, Y, Z, X]`` at grid-frame points ``[B, R, S, 3]`` along each
    of the R rays -> ``[B, F, R]`` (zero outside the grid, as ``_sample_grid``).

    Written as one weighted embedding bag of the 8 corner voxels of every sample: the same sums as
    ``grid_sample`` and a sum, but its backward is an indexed add, where 3D ``grid_sample``'s CPU
    backward took 40 % of a pretraining step at the paper's grid. Samples with no corner inside the
    grid add zero and are left out of the bags (at the paper's grid 40 % of them: rays leave the grid
    sideways and below); the table is one contiguous row per voxel (a strided view of a batch of one
    would take the embedding bag's slow path, 40x slower).
    """
    batch, channels = volume.shape[:2]
    rays, samples = points.shape[1:3]
    counts = (spec.nx, spec.nz, spec.ny)  # grid_sample's (W, H, D) order of the coordinates
    size = torch.tensor(counts, dtype=torch.float32, device=volume.device)
    position = ((spec.normalise(points.to(torch.float32)) + 1) * size - 1) / 2  # [B, R, S, 3] voxel indices (x, z, y)
    near = ((position > -1) & (position < size)).all(dim=-1).reshape(-1)  # [B * R * S]: some corner in the grid
    kept = near.nonzero()[:, 0]  # [M] samples in ray order
    position = position.reshape(-1, 3).index_select(0, kept)  # [M, 3]
    low = position.floor()
    above = position - low  # [M, 3]: weight of the upper corner along each axis
    low = low.long()
    axis_weights, axis_index = [], []  # per axis [M, 2]: lower and upper corner
    for axis, count in enumerate(counts):
        corners = torch.stack([low[:, axis], low[:, axis] + 1], dim=-1)
        weights = torch.stack([1 - above[:, axis], above[:, axis]], dim=-1)
        axis_weights.append(weights * ((corners >= 0) & (corners < count)))  # zero padding outside
        axis_index.append(corners.clamp(0, count - 1))
    (wx, wz, wy), (ix, iz, iy) = axis_weights, axis_index
    weights = wy[:, :, None, None] * wz[:, None, :, None] * wx[:, None, None, :]  # [M, 2, 2, 2]
    index = (iy[:, :, None, None] * spec.nz + iz[:, None, :, None]) * spec.nx + ix[:, None, None, :]
    cells = spec.ny * spec.nz * spec.nx
    index = index + (kept // (rays * samples) * cells).view(-1, 1, 1, 1)  # rows of the sample's batch item
    per_ray = near.reshape(batch * rays, samples).sum(dim=1) * 8  # [B * R] corners in each bag
    offsets = per_ray.cumsum(0) - per_ray
    table = volume.to(torch.promote_types(volume.dtype, torch.float32)).permute(0, 2, 3, 4, 1)
    sums = F.embedding_bag(
        index.reshape(-1), table.reshape(-1, channels).contiguous(), offsets,
        per_sample_weights=weights.reshape(-1).to(table.dtype), mode="sum",
    )  # [B * R, F]
    return sums.reshape(batch, rays, channels).transpose(1, 2).to(volume.dtype)


def lift_uniform(
    features: Tensor, intrinsics: Tensor, grid_to_camera: Tensor, spec: VoxelGridSpec, min_depth: float = 1e-3
) -> Masked:
    """Fill every voxel with the image feature at its centre's projection (no depth weighting).

    features ``[B, F, h, w]``; intrinsics ``[B, 3, 3]`` at the feature map's resolution (see
    ``resize_intrinsics``); grid_to_camera ``[B, 4, 4]`` maps grid-frame points into the camera
    (identity for camera 0 at t0). Returns the volume ``[B, F, Y, Z, X]``, zero where invalid,
    and validity ``[B, 1, Y, Z, X]``: in front of the camera and inside the image.
    """
    batch = features.shape[0]
    centres = spec.centres(device=features.device).reshape(1, -1, 3)  # [1, N, 3]
    projection = project(transform_points(grid_to_camera, centres), intrinsics, min_depth)  # uv [B, N, 2]
    sampled = sample_pixels(features, projection.uv)  # values [B, F, N], valid [B, 1, N]
    valid = sampled.valid & (projection.depth > min_depth)[:, None]
    return Masked(
        values=(sampled.values * valid).reshape(batch, -1, *spec.shape),
        valid=valid.reshape(batch, 1, *spec.shape),
    )


def lift_feature_image(
    features: Tensor, visible: Tensor | None, intrinsics: Tensor, image_size: tuple[int, int], spec: VoxelGridSpec
) -> tuple[Tensor, Tensor, Tensor | None]:
    """Lift a feature map of the reference camera into its own grid: the lifting step every lifting shares.

    features ``[B, F, h, w]`` at any stride of an image of ``image_size`` ``(H, W)`` whose intrinsics
    are ``[B, 3, 3]``; visible ``[B, 1, h, w]`` bool (False where the image was masked) or None.
    Returns the volume ``[B, F, Y, Z, X]``, validity ``[B, 1, Y, Z, X]`` and each voxel's visible
    share ``[B, 1, Y, Z, X]`` in [0, 1] (None without ``visible``): the visible map is lifted like
    a feature channel, so a voxel projecting onto a mask border gets a fractional share.
    """
    maps = features if visible is None else torch.cat([features, visible.to(features.dtype)], dim=1)
    feature_intrinsics = resize_intrinsics(intrinsics, image_size, (maps.shape[-2], maps.shape[-1]))
    identity = torch.eye(4, dtype=torch.float64, device=maps.device).expand(maps.shape[0], 4, 4)
    lifted = lift_uniform(maps, feature_intrinsics, identity, spec)  # values [B, F(+1), Y, Z, X]
    if visible is None:
        return lifted.values, lifted.valid, None
    return lifted.values[:, :-1], lifted.valid, lifted.values[:, -1:]


def columns_in_view(
    spec: VoxelGridSpec, intrinsics: Tensor, grid_to_cameras: Tensor, image_size: tuple[int, int],
    min_depth: float = 1e-3,
) -> Tensor:
    """Which voxel columns some camera sees: ``[B, Z, X]`` bool in the BEV convention (row 0 farthest).

    A column is seen when any of its voxel centres projects inside an image ``image_size (h, w)`` of
    one of the C cameras, intrinsics ``[B, C, 3, 3]``, grid_to_cameras ``[B, C, 4, 4]`` (the lifting's
    validity, over every camera). A labelled BEV cell of an unseen column never gets a valid voxel.
    """
    batch, cameras = intrinsics.shape[:2]
    height, width = image_size
    centres = spec.centres(device=intrinsics.device).reshape(1, 1, -1, 3)  # [1, 1, N, 3]
    projection = project(transform_points(grid_to_cameras, centres), intrinsics, min_depth)  # uv [B, C, N, 2]
    inside = (projection.depth > min_depth) & in_image(projection.uv, height, width)  # [B, C, N]
    seen = inside.reshape(batch, cameras, *spec.shape).any(dim=1).any(dim=1)  # [B, Z, X], Z near to far
    return seen.flip(dims=(1,))


def resample_grid(
    volume: Tensor, spec: VoxelGridSpec, target_to_source: Tensor, target_spec: VoxelGridSpec | None = None
) -> Masked:
    """Resample a grid ``[B, F, Y, Z, X]`` into another frame by trilinear interpolation.

    Each target voxel centre is mapped by ``target_to_source [B, 4, 4]`` into the source grid's
    frame and sampled there. For V_{0->i} (grid of t0 seen from timestep i) pass
    ``relative_pose(pose_i, pose_0)``. ``target_spec`` defaults to ``spec``. Returns the grid in
    the target layout, zero outside the source, and validity ``[B, 1, Y', Z', X']``.
    """
    target_spec = target_spec or spec
    batch = volume.shape[0]
    centres = target_spec.centres(device=volume.device).reshape(1, -1, 3)  # [1, N, 3]
    sampled = _sample_grid(volume, spec, transform_points(target_to_source, centres).expand(batch, -1, -1))
    return Masked(
        values=sampled.values.reshape(batch, -1, *target_spec.shape),
        valid=sampled.valid.reshape(batch, 1, *target_spec.shape),
    )


def collapse_perspective(
    volume: Tensor,
    spec: VoxelGridSpec,
    intrinsics: Tensor,
    camera_to_grid: Tensor,
    image_size: tuple[int, int],
    depths: Tensor,
    weights: Tensor | None = None,
    chunk_size: int | None = None,
) -> Masked:
    """Collapse a grid to a camera image: the (weighted) mean of trilinear samples along each pixel ray.

    volume ``[B, F, Y, Z, X]``; intrinsics ``[B, 3, 3]`` for an image of ``image_size (h, w)``;
    camera_to_grid ``[B, 4, 4]``; depths ``[S]`` or ``[B, S]``: camera-frame z of the samples.
    ``weights [B, 1, Y, Z, X]`` (e.g. the lifting validity) make it a normalised mean over the
    weighted voxels; by default all voxels inside the grid count equally. ``chunk_size`` bounds
    the rays sampled at once. Returns the image ``[B, F, h, w]`` and validity ``[B, 1, h, w]``
    (some weight along the ray).
    """
    batch = volume.shape[0]
    height, width = image_size
    if weights is None:
        weights = torch.ones_like(volume[:, :1])
    weighted = torch.cat([volume * weights, weights], dim=1)  # [B, F+1, Y, Z, X]
    depths = depths.to(torch.float32).expand(batch, -1)  # [B, S]; geometry in float32 even for half volumes
    uv = pixel_grid(height, width, device=volume.device).reshape(1, -1, 2)
    rays = backproject(uv, torch.ones_like(uv[..., 0]), intrinsics).expand(batch, -1, -1)  # [B, HW, 3], z = 1

    def ray_sums(ray_chunk: Tensor) -> Tensor:  # [B, R, 3] -> [B, R, F+1]
        points = (ray_chunk[:, :, None] * depths[:, None, :, None]).reshape(batch, -1, 3)  # [B, R*S, 3]
        points = transform_points(camera_to_grid, points).reshape(batch, ray_chunk.shape[1], -1, 3)  # [B, R, S, 3]
        return _ray_sums(weighted, spec, points).transpose(1, 2)

    per_ray = ray_sums(rays) if chunk_size is None else map_chunks(ray_sums, rays, chunk_size=chunk_size, dim=1)
    sums = per_ray.transpose(1, 2)  # [B, F+1, HW]
    total = sums[:, -1:]  # [B, 1, HW]
    image = sums[:, :-1] / total.clamp(min=1e-6)
    return Masked(values=image.reshape(batch, -1, height, width), valid=(total > 1e-6).reshape(batch, 1, height, width))


def voxel_occupancy(density: Tensor, spec: VoxelGridSpec) -> Tensor:
    """1 - exp(-sigma * voxel size) of ``density [B, 1, Y, Z, X]``: the share of a ray crossing a voxel that ends in
    it, bounded by 1."""
    return -torch.expm1(-density * spec.voxel_size)


def ray_termination(density: Tensor, spec: VoxelGridSpec, samples: int = 32) -> Tensor:
    """Where the camera's rays end, ``[B, 1, Y, Z, X]``: T * (1 - exp(-sigma * voxel size)) per voxel.

    T is the transmittance from the camera (the grid frame's origin) to the voxel's near face, exp(-sum sigma *
    delta) over ``samples`` points evenly spaced on that segment, sigma of the voxel each point lies in (``density
    [B, 1, Y, Z, X]`` constant per voxel, zero outside the grid: an interpolated one would leak a wall's sigma
    half a voxel in front of it); the second factor is ``voxel_occupancy``. A
    perfect field puts weight on the first surface a ray meets, none in front of it or behind it.
    """
    batch = density.shape[0]
    centres = spec.centres(device=density.device, dtype=torch.float32)  # [Y, Z, X, 3]
    distance = centres.norm(dim=-1).clamp(min=1e-6)  # [Y, Z, X]
    reach = (distance - spec.voxel_size / 2).clamp(min=0)  # to the voxel's near face
    steps = (torch.arange(samples, device=density.device, dtype=torch.float32) + 0.5) / samples  # [K]
    points = centres * (reach / distance)[..., None] * steps[:, None, None, None, None]  # [K, Y, Z, X, 3]
    where = spec.normalise(points).reshape(1, samples, spec.ny * spec.nz, spec.nx, 3).expand(batch, -1, -1, -1, -1)
    sigma = grid_sample_float32(density.float(), where, mode="nearest")  # [B, 1, K, Y * Z, X]
    optical_depth = sigma.sum(dim=2).reshape(batch, 1, *spec.shape) * reach / samples  # [B, 1, Y, Z, X]
    return (torch.exp(-optical_depth) * voxel_occupancy(density.float(), spec)).to(density.dtype)


def collapse_bev(volume: Tensor, weights: Tensor | None = None) -> Tensor:
    """Collapse a grid ``[B, F, Y, Z, X]`` along height to a BEV map ``[B, F, Z, X]`` in the BEV convention.

    The (weighted, by ``weights [B, 1, Y, Z, X]``) mean over Y, with Z flipped so row 0 is the
    farthest slice and column c is voxel column c (left to right), matching ``spec.bev_spec()``.
    Cells with no weight are zero.
    """
    if weights is None:
        collapsed = volume.mean(dim=2)
    else:
        collapsed = (volume * weights).sum(dim=2) / weights.sum(dim=2).clamp(min=1e-6)
    return collapsed.flip(dims=(2,))  # [B, F, Z, X], row 0 = far
