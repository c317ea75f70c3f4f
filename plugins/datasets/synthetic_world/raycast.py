"""Vectorised ray caster: one ray per pixel centre against the ground plane and the primitives.

Rays are parametrised by camera-frame depth (direction (a, b, 1) with a = (u - cx)/fx,
b = (v - cy)/fy), so the hit parameter *is* the KITTI depth. Work stays local: the town's
spatial index gives the primitives near the camera, each is projected to the image and only
the rays inside its screen rectangle are tested, front to back, skipping primitives whose
nearest corner lies behind everything already hit in their rectangle (occlusion culling).
Arithmetic is elementwise float32 (no BLAS reductions), so results do not depend on threads.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .classes import SKY
from .portable_math import matmul
from .shading import Rays, shade_ground, shade_objects, shade_sky, to_uint8
from .town import BOX, GROUND_TO_FV, Primitives, Town

_NEAR = 0.05  # m: hits closer than this (camera inside an object) are ignored
MAX_DEPTH = 255.0  # m: KITTI depth PNGs hold at most 65535 / 256 m; farther hits are "no depth"


@dataclass(frozen=True)
class View:
    """What one camera sees."""

    rgb: np.ndarray  # [H, W, 3] uint8
    depth: np.ndarray  # [H, W] float32 metres (camera z), 0 = no surface (sky or beyond MAX_DEPTH)
    fv_class: np.ndarray  # [H, W] uint8 KITTI-360 FV train id


@dataclass(frozen=True)
class Hits:
    """Per pixel: depth of the first hit and what was hit (-1 ground, -2 nothing, >= 0 primitive)."""

    depth: np.ndarray  # [H, W] float32, inf where nothing
    primitive: np.ndarray  # [H, W] int64
    directions: tuple[np.ndarray, np.ndarray, np.ndarray]  # world ray directions, each [H, W] float32
    origin: np.ndarray  # [3] float64 camera centre in the world


def _screen_rectangles(prims: Primitives, rotation_wc: np.ndarray, origin: np.ndarray, intrinsics: np.ndarray,
                       height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel rectangles [N, 4] (u0, u1, v0, v1, half-open) of the primitives and their nearest depth [N]."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
    c, s = prims.cos_yaw, prims.sin_yaw
    local = signs[None] * prims.half[:, None, :]  # [N, 8, 3]
    corners = np.stack([prims.center[:, None, 0] + c[:, None] * local[..., 0] - s[:, None] * local[..., 1],
                        prims.center[:, None, 1] + s[:, None] * local[..., 0] + c[:, None] * local[..., 1],
                        prims.center[:, None, 2] + local[..., 2]], -1)
    cam = matmul(corners - origin, rotation_wc)  # world -> camera: (p - o)^T R = (R^T (p - o))^T
    z = cam[..., 2]
    fx, fy, cx, cy = intrinsics[0, 0], intrinsics[1, 1], intrinsics[0, 2], intrinsics[1, 2]
    zs = np.maximum(z, 1e-6)
    u, v = fx * cam[..., 0] / zs + cx, fy * cam[..., 1] / zs + cy
    straddles = (z <= _NEAR).any(1)  # a corner behind the camera: test the whole image
    rect = np.stack([np.floor(u.min(1) + 0.5), np.ceil(u.max(1) + 0.5),
                     np.floor(v.min(1) + 0.5), np.ceil(v.max(1) + 0.5)], -1)
    rect[straddles] = (0, width, 0, height)
    rect[:, 0:2] = np.clip(rect[:, 0:2], 0, width)
    rect[:, 2:4] = np.clip(rect[:, 2:4], 0, height)
    rect[(z <= _NEAR).all(1)] = 0  # entirely behind
    return rect.astype(np.int64), np.where(straddles, 0.0, z.min(1))


def cast_rays(town: Town, prims: Primitives, candidates: np.ndarray, cam_to_world: np.ndarray,
              intrinsics: np.ndarray, height: int, width: int) -> Hits:
    """First hit of every pixel's ray among the ground and the ``candidates`` primitives."""
    rotation = cam_to_world[:3, :3]
    origin = cam_to_world[:3, 3].astype(np.float64)
    fx, fy, cx, cy = intrinsics[0, 0], intrinsics[1, 1], intrinsics[0, 2], intrinsics[1, 2]
    a = ((np.arange(width) - cx) / fx).astype(np.float32)  # [W]
    b = ((np.arange(height) - cy) / fy).astype(np.float32)  # [H]
    r = rotation.astype(np.float32)
    directions = tuple(r[i, 0] * a[None, :] + r[i, 1] * b[:, None] + r[i, 2] for i in range(3))  # [H, W]
    with np.errstate(divide="ignore"):
        inv_dz = np.float32(1.0) / directions[2]  # shared by the ground and every box's z slab
    down = directions[2] < -1e-6
    depth = np.where(down, np.float32(-origin[2]) * inv_dz, np.float32(np.inf)).astype(np.float32)
    primitive = np.where(down, -1, -2).astype(np.int64)

    sub = prims.take(candidates)
    rect, nearest = _screen_rectangles(sub, rotation, origin, intrinsics, height, width)
    for k in np.argsort(nearest, kind="stable"):
        u0, u1, v0, v1 = rect[k]
        if u1 <= u0 or v1 <= v0:
            continue
        zwin = depth[v0:v1, u0:u1]
        if nearest[k] >= zwin.max():
            continue  # hidden behind what is already drawn there
        window = tuple(d[v0:v1, u0:u1] for d in (*directions, inv_dz))
        t = _intersect(sub, k, origin, *window)
        closer = t < zwin
        zwin[closer] = t[closer]
        primitive[v0:v1, u0:u1][closer] = candidates[k]
    return Hits(depth=depth, primitive=primitive, directions=directions, origin=origin)


def _intersect(prims: Primitives, k: int, origin: np.ndarray, dx: np.ndarray, dy: np.ndarray, dz: np.ndarray,
               inv_dz: np.ndarray) -> np.ndarray:
    """Depth [h, w] where rays ``origin + t (dx, dy, dz)`` (world, each [h, w]) first hit primitive k (inf: miss)."""
    c, s = float(prims.cos_yaw[k]), float(prims.sin_yaw[k])
    rel = origin - prims.center[k]
    o = (c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1], rel[2])  # camera centre in the primitive's axes
    half = prims.half[k]
    inf = np.float32(np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        if prims.kind[k] == BOX:
            c32, s32 = np.float32(c), np.float32(s)
            local = (c32 * dx + s32 * dy, -s32 * dx + c32 * dy)  # z is unchanged by a yaw
            near, far = None, None
            for i in range(3):
                inv = inv_dz if i == 2 else np.float32(1.0) / local[i]
                t0 = np.float32(-half[i] - o[i]) * inv
                t1 = np.float32(half[i] - o[i]) * inv
                lo, hi = np.minimum(t0, t1), np.maximum(t0, t1)
                near = lo if near is None else np.maximum(near, lo)
                far = hi if far is None else np.minimum(far, hi)
            hit = (near <= far) & (near > _NEAR)
            return np.where(hit, near, inf)
        # vertical cylinder: the yaw does not matter, work in world axes around its centre
        radius, z0, z1 = half[0], -half[2], half[2]
        qa = dx * dx + dy * dy
        qb = np.float32(2.0 * rel[0]) * dx + np.float32(2.0 * rel[1]) * dy
        qc = np.float32(rel[0] * rel[0] + rel[1] * rel[1] - radius * radius)
        disc = qb * qb - np.float32(4.0) * qa * qc
        side = (-qb - np.sqrt(np.maximum(disc, 0))) / (np.float32(2.0) * qa)
        z = np.float32(rel[2]) + side * dz
        side_hit = (disc >= 0) & (side > _NEAR) & (z >= z0) & (z <= z1)
        t = np.where(side_hit, side, inf)
        if rel[2] > z1:  # seen from above: the top cap can be hit
            cap = np.float32(z1 - rel[2]) * inv_dz
            px, py = np.float32(rel[0]) + cap * dx, np.float32(rel[1]) + cap * dy
            cap_hit = (cap > _NEAR) & (px * px + py * py <= np.float32(radius * radius))
            t = np.where(cap_hit & (cap < t), cap, t)
        return t


def render_view(town: Town, prims: Primitives, candidates: np.ndarray, cam_to_world: np.ndarray,
                intrinsics: np.ndarray, height: int, width: int) -> View:
    """Image, depth and FV classes of one pinhole camera (pose camera-to-world [4, 4])."""
    hits = cast_rays(town, prims, candidates, cam_to_world, intrinsics, height, width)
    primitive, depth = hits.primitive.ravel(), hits.depth.ravel()
    direction = np.stack([d.ravel() for d in hits.directions])  # [3, H*W]
    length = np.sqrt(direction[0] * direction[0] + direction[1] * direction[1] + direction[2] * direction[2])
    origin = hits.origin.astype(np.float32)[:, None]
    sky, ground, objects = (np.flatnonzero(primitive == -2), np.flatnonzero(primitive == -1),
                            np.flatnonzero(primitive >= 0))

    def rays(index: np.ndarray) -> Rays:
        d = direction[:, index]
        return Rays(direction=d, length=length[index], depth=depth[index], point=origin + depth[index] * d)

    ground_rays, object_rays = rays(ground), rays(objects)
    ids = primitive[objects]
    ground_kind = town.ground_class(ground_rays.point[0], ground_rays.point[1])
    focal = float(intrinsics[0, 0])
    colour = np.empty((height * width, 3), dtype=np.float32)
    colour[sky] = shade_sky(direction[:, sky], length[sky])
    colour[ground] = shade_ground(town, ground_rays, ground_kind, focal)
    colour[objects] = shade_objects(town, prims, ids, object_rays, focal)
    fv_class = np.full(height * width, SKY, dtype=np.uint8)
    fv_class[ground] = GROUND_TO_FV[ground_kind]
    fv_class[objects] = prims.fv_class[ids]
    valid = (primitive >= -1) & (depth < MAX_DEPTH)
    return View(rgb=to_uint8(colour).reshape(height, width, 3),
                depth=np.where(valid, depth, 0).astype(np.float32).reshape(height, width),
                fv_class=fv_class.reshape(height, width))
