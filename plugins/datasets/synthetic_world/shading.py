"""Surface appearance: albedo from class and world-anchored noise, sun + ambient light, sky.

Lighting is Lambertian (view independent) and textures live in surface coordinates, so a
surface point has one colour in every view: photometric consistency holds exactly up to
the pixel sampling. The sky (no surface) is a gradient over the ray's elevation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .town import (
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

AMBIENT, SUN = np.float32(0.45), np.float32(0.6)
_GROUND_ALBEDO = np.zeros((4, 3), dtype=np.float32)
_GROUND_ALBEDO[GROUND_TERRAIN] = (0.33, 0.45, 0.22)
_GROUND_ALBEDO[GROUND_ROAD] = (0.33, 0.33, 0.35)
_GROUND_ALBEDO[GROUND_SIDEWALK] = (0.62, 0.6, 0.56)
_GROUND_ALBEDO[GROUND_MARKING] = (0.9, 0.9, 0.85)
_GROUND_GRAIN = np.array([0.6, 0.35, 0.3, 0.1], dtype=np.float32)[[GROUND_TERRAIN, GROUND_ROAD, GROUND_SIDEWALK,
                                                                    GROUND_MARKING]]
_GROUND_OCTAVES = (3.0, 0.8, 0.25)  # m, lattice cells of the noise octaves (asphalt grain, grass)
_OBJECT_OCTAVES = (1.5, 0.4)  # objects: subtler, two octaves
_GLASS = np.array((0.1, 0.13, 0.18), dtype=np.float32)
_HORIZON = np.array((0.78, 0.85, 0.93), dtype=np.float32)
_ZENITH = np.array((0.35, 0.55, 0.85), dtype=np.float32)


@dataclass(frozen=True)
class Rays:
    """Some rays of a view, flattened: world directions (z = 1 in the camera), hit depth and point."""

    direction: np.ndarray  # [3, N] float32 world direction of the ray (a, b, 1) of each pixel
    length: np.ndarray  # [N] float32 |direction|
    depth: np.ndarray  # [N] float32 camera-z depth of the hit
    point: np.ndarray  # [3, N] float32 world hit point

    def footprint(self, normal: np.ndarray, focal: float) -> np.ndarray:
        """[N] size (m) of the pixel on the surface: distance / focal, stretched by the incidence."""
        cos = np.abs(normal[0] * self.direction[0] + normal[1] * self.direction[1] + normal[2] * self.direction[2])
        cos /= self.length
        return self.depth * self.length / (np.float32(focal) * np.maximum(cos, np.float32(0.1)))


def _object_surfaces(prims: Primitives, ids: np.ndarray, point: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Normals [3, N], surface coordinates a, b [N] and a "vertical face" flag [N] at object hits."""
    px, py, pz = point
    cx, cy, cz, hx, hy, hz, c, s = prims.surface_table()[:, ids]
    ox, oy = px - cx, py - cy
    qx, qy, qz = c * ox + s * oy, -s * ox + c * oy, pz - cz
    box = prims.kind[ids] == BOX
    # the face a box hit lies on: the axis where the hit is relatively farthest out
    rx, ry, rz = np.abs(qx) / hx, np.abs(qy) / hy, np.abs(qz) / hz
    face_x = (rx >= ry) & (rx >= rz)
    face_z = ~face_x & (rz >= ry)
    face_y = ~face_x & ~face_z
    sx = np.where(qx >= 0, np.float32(1), np.float32(-1))
    sy = np.where(qy >= 0, np.float32(1), np.float32(-1))
    sz = np.where(qz >= 0, np.float32(1), np.float32(-1))
    zero = np.float32(0)
    normal = np.stack([np.where(face_x, sx * c, np.where(face_y, -sy * s, zero)),
                       np.where(face_x, sx * s, np.where(face_y, sy * c, zero)),
                       np.where(face_z, sz, zero)])
    a = np.where(face_x, qy, qx)
    b = np.where(face_z, qy, pz)
    vertical = ~face_z
    # cylinders: radial normal on the side, up on the top cap
    cylinder = ~box
    if cylinder.any():
        cap = cylinder & (qz >= hz - np.float32(1e-3)) & (qx * qx + qy * qy < (hx * np.float32(0.999)) ** 2)
        radial = np.maximum(np.sqrt(ox * ox + oy * oy), np.float32(1e-6))
        side = cylinder & ~cap
        normal[0] = np.where(side, ox / radial, np.where(cap, zero, normal[0]))
        normal[1] = np.where(side, oy / radial, np.where(cap, zero, normal[1]))
        normal[2] = np.where(cap, np.float32(1), np.where(side, zero, normal[2]))
        a = np.where(cylinder, qx + qy, a)
        b = np.where(cap, qx - qy, np.where(cylinder, pz, b))
        vertical = np.where(cylinder, ~cap, vertical)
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


def _lit(town: Town, albedo: np.ndarray, grain: np.ndarray | np.float32, octaves: tuple[float, ...], a: np.ndarray,
         b: np.ndarray, normal: np.ndarray, footprint: np.ndarray) -> np.ndarray:
    """Albedo [N, 3] x world-anchored texture x (ambient + sun * cos) -> linear colour [N, 3]."""
    texture = np.float32(1.0) + grain * town.noise.fbm(a, b, footprint, octaves)
    sun = town.sun
    cos = normal[0] * sun[0] + normal[1] * sun[1] + normal[2] * sun[2]
    return albedo * (texture * (AMBIENT + SUN * np.maximum(cos, 0)))[:, None]


def shade_sky(direction: np.ndarray, length: np.ndarray) -> np.ndarray:
    """Colour [N, 3] of rays that hit nothing: a gradient from horizon to zenith (z is up)."""
    elevation = np.clip(direction[2] / length * np.float32(2.5), 0, 1)[:, None]
    return _HORIZON + (_ZENITH - _HORIZON) * elevation


def shade_ground(town: Town, rays: Rays, ground_kind: np.ndarray, focal: float) -> np.ndarray:
    """Colour [N, 3] of ground hits of kind GROUND_* [N]."""
    normal = np.array([0, 0, 1], dtype=np.float32)[:, None]
    footprint = rays.footprint(normal, focal)
    albedo = _GROUND_ALBEDO[ground_kind]
    road = _GROUND_ALBEDO[GROUND_ROAD]
    visible = np.clip(np.float32(2 * MARKING_HALF_WIDTH) / footprint, 0, 1)[:, None]
    marking = (ground_kind == GROUND_MARKING)[:, None]  # thinner than a pixel far away: fade it
    albedo = np.where(marking, road + (albedo - road) * visible, albedo)
    return _lit(town, albedo, _GROUND_GRAIN[ground_kind], _GROUND_OCTAVES, rays.point[0], rays.point[1], normal,
                footprint)


def shade_objects(town: Town, prims: Primitives, ids: np.ndarray, rays: Rays, focal: float) -> np.ndarray:
    """Colour [N, 3] of hits on primitives ``ids`` [N]."""
    normal, a, b, vertical = _object_surfaces(prims, ids, rays.point)
    footprint = rays.footprint(normal, focal)
    albedo = _patterns(prims, ids, prims.albedo[ids], a, rays.point[2], vertical, footprint)
    offset = prims.texture_offset[ids]
    return _lit(town, albedo, np.float32(0.25), _OBJECT_OCTAVES, a + offset, b - offset, normal, footprint)


def to_uint8(colour: np.ndarray) -> np.ndarray:
    """Linear colour in [0, 1] -> uint8 (rounded, clipped)."""
    return np.clip(colour * np.float32(255.0) + np.float32(0.5), 0, 255).astype(np.uint8)
