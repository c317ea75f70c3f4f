"""Surface appearance: albedo from class and world-anchored noise, sun + ambient light, sky.

Lighting is Lambertian (view independent) and textures live in surface coordinates, so a
surface point has one colour in every view: photometric consistency holds exactly up to
the pixel sampling. The sky (no surface) is a gradient over the ray's elevation.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from letsmap.synthetic.town import (
    BOX,
    GROUND_MARKING,
    GROUND_ROAD,
    GROUND_SIDEWALK,
    GROUND_TERRAIN,
    MARKING_HALF_WIDTH,
    PATTERN_BUS,
    PATTERN_FACADE,
    Primitives,
    Town,
)

if TYPE_CHECKING:
    from letsmap.synthetic.raycast import Hits

AMBIENT, SUN = np.float32(0.45), np.float32(0.6)
_GROUND_ALBEDO = np.zeros((4, 3), dtype=np.float32)
_GROUND_ALBEDO[GROUND_TERRAIN] = (0.33, 0.45, 0.22)
_GROUND_ALBEDO[GROUND_ROAD] = (0.33, 0.33, 0.35)
_GROUND_ALBEDO[GROUND_SIDEWALK] = (0.62, 0.6, 0.56)
_GROUND_ALBEDO[GROUND_MARKING] = (0.9, 0.9, 0.85)
_GROUND_GRAIN = np.array([0.6, 0.35, 0.3, 0.1], dtype=np.float32)[[GROUND_TERRAIN, GROUND_ROAD, GROUND_SIDEWALK,
                                                                    GROUND_MARKING]]
_OCTAVES = (3.0, 0.8, 0.25)  # m, lattice cells of the noise octaves
_GLASS = np.array((0.1, 0.13, 0.18), dtype=np.float32)
_HORIZON = np.array((0.78, 0.85, 0.93), dtype=np.float32)
_ZENITH = np.array((0.35, 0.55, 0.85), dtype=np.float32)


def _object_surfaces(prims: Primitives, ids: np.ndarray, px: np.ndarray, py: np.ndarray, pz: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Normals [N, 3], surface coordinates a, b [N] and a "vertical face" flag [N] at object hits."""
    yaw = prims.yaw[ids]
    c, s = np.cos(yaw).astype(np.float32), np.sin(yaw).astype(np.float32)
    ox = px - prims.center[ids, 0].astype(np.float32)
    oy = py - prims.center[ids, 1].astype(np.float32)
    qx, qy = c * ox + s * oy, -s * ox + c * oy
    qz = pz - prims.center[ids, 2].astype(np.float32)
    half = prims.half[ids].astype(np.float32)
    box = prims.kind[ids] == BOX
    ratios = np.abs(np.stack([qx, qy, qz], -1)) / half  # which face a box hit lies on
    face = np.argmax(ratios, -1)
    sign = np.where(np.take_along_axis(np.stack([qx, qy, qz], -1), face[:, None], -1)[:, 0] >= 0, 1, -1)
    sign = sign.astype(np.float32)
    normal = np.zeros((len(ids), 3), dtype=np.float32)
    normal[:, 0] = np.where(face == 0, sign * c, np.where(face == 1, -sign * s, 0))
    normal[:, 1] = np.where(face == 0, sign * s, np.where(face == 1, sign * c, 0))
    normal[:, 2] = np.where(face == 2, sign, 0)
    a = np.where(face == 0, qy, qx)
    b = np.where(face == 2, qy, pz)
    vertical = face != 2
    # cylinders: radial normal on the side, up on the top cap
    radius = half[:, 0]
    cap = (~box) & (qz >= half[:, 2] - 1e-3) & (qx * qx + qy * qy < (radius * 0.999) ** 2)
    radial = np.maximum(np.sqrt(ox * ox + oy * oy), 1e-6)
    cyl = ~box
    normal[cyl, 0] = np.where(cap[cyl], 0, ox[cyl] / radial[cyl])
    normal[cyl, 1] = np.where(cap[cyl], 0, oy[cyl] / radial[cyl])
    normal[cyl, 2] = np.where(cap[cyl], 1, 0)
    a = np.where(cyl, qx + qy, a)
    b = np.where(cyl, np.where(cap, qx - qy, pz), b)
    vertical = np.where(cyl, ~cap, vertical)
    return normal, a, b, vertical


def _pulse_coverage(x: np.ndarray, period: np.ndarray | float, lo: float, hi: float, width: np.ndarray
                    ) -> np.ndarray:
    """Mean over [x - width/2, x + width/2] of the periodic pulse "lo <= frac(x / period) < hi".

    Box-filtering the pulse over the pixel footprint anti-aliases windows analytically, so a
    window pattern far away fades to its average instead of flickering between views.
    """

    def integral(t: np.ndarray) -> np.ndarray:  # of the pulse from 0 to t
        cycles = np.floor(t / period)
        within = t - cycles * period
        return cycles * (hi - lo) * period + np.clip(within - lo * period, 0, (hi - lo) * period)

    width = np.maximum(width, np.float32(1e-4))
    return (integral(x + width / 2) - integral(x - width / 2)) / width


def _patterns(prims: Primitives, ids: np.ndarray, albedo: np.ndarray, a: np.ndarray, pz: np.ndarray,
              vertical: np.ndarray, footprint: np.ndarray) -> np.ndarray:
    """Windows on facades and the window band of buses, blended in by their pixel coverage."""
    pattern = prims.pattern[ids]
    facade = (pattern == PATTERN_FACADE) & vertical & (pz > 1.0)
    coverage = _pulse_coverage(a, prims.pattern_scale[ids], 0.3, 0.7, footprint) \
        * _pulse_coverage(pz, np.float32(3.0), 0.35, 0.8, footprint)
    band = np.clip((np.minimum(pz - 1.3, 2.4 - pz) + footprint / 2) / footprint, 0, 1)  # bus windows
    glass = np.where(facade, coverage, 0) + np.where((pattern == PATTERN_BUS) & vertical, band, 0)
    return albedo + (_GLASS - albedo) * glass[:, None].astype(np.float32)


def shade(town: Town, prims: Primitives, hits: Hits, points: list[np.ndarray], ground_kind: np.ndarray,
          focal: float) -> np.ndarray:
    """RGB uint8 [H, W, 3] for the rays of ``hits`` hitting ``points`` (world x, y, z, each [H, W])."""
    height, width = hits.depth.shape
    dx, dy, dz = hits.directions
    length = np.sqrt(dx * dx + dy * dy + dz * dz)
    colour = np.empty((height, width, 3), dtype=np.float32)
    elevation = np.clip(-dz / length * np.float32(-2.5), 0, 1)[..., None]  # -dz: z is up, so +dz is up
    colour[:] = _HORIZON + (_ZENITH - _HORIZON) * elevation

    ground = hits.primitive == -1
    ids = hits.primitive[hits.primitive >= 0]
    objects = hits.primitive >= 0
    px, py, pz = (p[objects] for p in points)
    normal, a, b, vertical = _object_surfaces(prims, ids, px, py, pz)
    gx, gy = points[0][ground], points[1][ground]

    def footprint(normal: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """Size (m) of a pixel on the surface: distance / focal, stretched by the incidence."""
        cos = np.abs(normal[:, 0] * dx[mask] + normal[:, 1] * dy[mask] + normal[:, 2] * dz[mask]) / length[mask]
        return hits.depth[mask] * length[mask] / (np.float32(focal) * np.maximum(cos, np.float32(0.1)))

    def lit(albedo: np.ndarray, grain: np.ndarray, a: np.ndarray, b: np.ndarray, normal: np.ndarray,
            size: np.ndarray) -> np.ndarray:
        texture = np.float32(1.0) + grain * town.noise.fbm(a, b, size, _OCTAVES)
        light = AMBIENT + SUN * np.maximum(np.sum(normal * town.sun, -1), 0)
        return albedo * (texture * light)[:, None]

    ground_normal = np.broadcast_to(np.array([0, 0, 1], dtype=np.float32), (len(gx), 3))
    ground_size = footprint(ground_normal, ground)
    albedo = _GROUND_ALBEDO[ground_kind]
    marking = (ground_kind == GROUND_MARKING)[:, None]  # thinner than a pixel far away: fade it
    road = _GROUND_ALBEDO[GROUND_ROAD]
    visible = np.clip(np.float32(2 * MARKING_HALF_WIDTH) / ground_size, 0, 1)[:, None]
    albedo = np.where(marking, road + (albedo - road) * visible, albedo)
    colour[ground] = lit(albedo, _GROUND_GRAIN[ground_kind], gx, gy, ground_normal, ground_size)
    object_size = footprint(normal, objects)
    albedo = _patterns(prims, ids, prims.albedo[ids], a, pz, vertical, object_size)
    offset = prims.texture_offset[ids]
    colour[objects] = lit(albedo, np.float32(0.25), a + offset, b - offset, normal, object_size)
    return np.clip(colour * np.float32(255.0) + np.float32(0.5), 0, 255).astype(np.uint8)
