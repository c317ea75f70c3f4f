"""Procedural towns: a grid of straight and curved roads with the objects that line them.

World frame: x, y on the ground, z up, ground at z = 0. The ground (terrain, road, sidewalk,
lane markings) is a class raster; everything standing on it is a list of primitives (yawed
boxes and vertical cylinders) that the ray caster and the BEV rasteriser both read.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from . import classes as C
from .noise import ValueNoise
from .portable_math import cos_sin, norm2

ROAD_HALF_WIDTH = 6.0  # two 3.5 m lanes and a 2.5 m parking lane on each side
SIDEWALK_WIDTH = 3.0
LANE_OFFSET = 1.75  # centre of the right-hand lane from the road centre line
PARKING_OFFSET = 4.75
MARKING_HALF_WIDTH = 0.075
GROUND_RESOLUTION = 0.1  # m per ground raster cell
ROAD_OVERHANG = 40.0  # roads run this far past the outermost crossing
INDEX_CELL = 20.0  # m, spatial index cell for culling

# Ground raster values.
GROUND_TERRAIN, GROUND_ROAD, GROUND_SIDEWALK, GROUND_MARKING = 0, 1, 2, 3
GROUND_TO_FV = np.array([C.TERRAIN, C.ROAD, C.SIDEWALK, C.ROAD], dtype=np.uint8)

BOX, CYLINDER = 0, 1
PATTERN_PLAIN, PATTERN_FACADE, PATTERN_BUS = 0, 1, 2


@dataclass(frozen=True)
class Road:
    """A road centre line, densely sampled (about 1 m), with its cumulative arc length."""

    points: np.ndarray  # [M, 2] float64
    arclength: np.ndarray  # [M] float64
    crossings: tuple[tuple[float, int], ...] = ()  # (arc length here, other road index), sorted

    @property
    def length(self) -> float:
        return float(self.arclength[-1])

    def at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points ``[N, 2]`` and unit tangents ``[N, 2]`` at arc lengths ``s`` [N]."""
        s = np.clip(np.asarray(s, dtype=np.float64), 0.0, self.length)
        x = np.interp(s, self.arclength, self.points[:, 0])
        y = np.interp(s, self.arclength, self.points[:, 1])
        ahead = np.clip(s + 0.5, 0.0, self.length)
        behind = np.clip(s - 0.5, 0.0, self.length)
        dx = np.interp(ahead, self.arclength, self.points[:, 0]) - np.interp(behind, self.arclength, self.points[:, 0])
        dy = np.interp(ahead, self.arclength, self.points[:, 1]) - np.interp(behind, self.arclength, self.points[:, 1])
        norm = np.maximum(norm2(dx, dy), 1e-9)
        return np.stack([x, y], -1), np.stack([dx / norm, dy / norm], -1)


@dataclass
class Primitives:
    """Boxes and vertical cylinders (structure of arrays, one row per primitive).

    A box has centre ``center``, a yaw about z (kept as its cosine and sine, computed once with
    ``math`` so that they are the same on every machine) and half sizes ``half`` along its own axes; a
    cylinder has its axis through ``center[:2]``, spans ``center[2] -+ half[2]`` in height and
    has radius ``half[0]``.
    """

    kind: np.ndarray  # [N] uint8 BOX | CYLINDER
    center: np.ndarray  # [N, 3] float64
    cos_yaw: np.ndarray  # [N] float64
    sin_yaw: np.ndarray  # [N] float64
    half: np.ndarray  # [N, 3] float64
    fv_class: np.ndarray  # [N] uint8 KITTI-360 FV train id
    albedo: np.ndarray  # [N, 3] float32 in [0, 1]
    pattern: np.ndarray  # [N] uint8 PATTERN_*
    pattern_scale: np.ndarray  # [N] float32 window spacing (m) of facades
    texture_offset: np.ndarray  # [N] float32, decorrelates the noise of different objects

    def __len__(self) -> int:
        return len(self.kind)

    def take(self, index: np.ndarray) -> Primitives:
        return Primitives(**{name: getattr(self, name)[index] for name in self.__dataclass_fields__})

    def surface_table(self) -> np.ndarray:
        """[8, N] float32 rows cx, cy, cz, hx, hy, hz, cos(yaw), sin(yaw): what shading gathers per hit."""
        return np.concatenate([self.center.T, self.half.T, self.cos_yaw[None], self.sin_yaw[None]]).astype(np.float32)

    def footprint_radius(self) -> np.ndarray:
        """[N] radius of a vertical cylinder around each primitive's centre that holds it."""
        return np.where(self.kind == BOX, norm2(self.half[:, 0], self.half[:, 1]), self.half[:, 0])


@dataclass
class PrimitiveList:
    """Accumulates primitives while a town is built."""

    rows: list[tuple] = field(default_factory=list)

    def add(self, kind: int, center: Sequence[float], yaw: float, half: Sequence[float], fv_class: int,
            albedo: Sequence[float], pattern: int = PATTERN_PLAIN,
            pattern_scale: float = 1.0) -> None:
        self.rows.append((kind, tuple(center), math.cos(yaw), math.sin(yaw), tuple(half), fv_class, tuple(albedo),
                          pattern, pattern_scale))

    def freeze(self, rng: np.random.Generator) -> Primitives:
        n = len(self.rows)
        column = list(zip(*self.rows, strict=True)) if n else [()] * 9
        return Primitives(
            kind=np.array(column[0], dtype=np.uint8),
            center=np.array(column[1], dtype=np.float64).reshape(n, 3),
            cos_yaw=np.array(column[2], dtype=np.float64),
            sin_yaw=np.array(column[3], dtype=np.float64),
            half=np.array(column[4], dtype=np.float64).reshape(n, 3),
            fv_class=np.array(column[5], dtype=np.uint8),
            albedo=np.array(column[6], dtype=np.float32).reshape(n, 3),
            pattern=np.array(column[7], dtype=np.uint8),
            pattern_scale=np.array(column[8], dtype=np.float32),
            texture_offset=(rng.random(n) * 200.0).astype(np.float32),
        )


@dataclass(frozen=True)
class Movers:
    """Objects that travel along a road (ping-pong between its ends) when motion is enabled."""

    first: np.ndarray  # [K] index of the object's first primitive
    count: np.ndarray  # [K] primitives of the object (contiguous)
    road: np.ndarray  # [K] road index
    start: np.ndarray  # [K] arc length at frame 0
    speed: np.ndarray  # [K] m per frame (signed: negative drives towards s = 0)
    lateral: np.ndarray  # [K] signed offset from the centre line (left of +s is positive)
    local: np.ndarray  # [P, 4] per primitive of the movers: along, across, z, yaw relative to the object

    @staticmethod
    def none() -> Movers:
        """No moving objects (the static default)."""
        empty = np.zeros(0, dtype=np.int64)
        return Movers(empty, empty, empty, np.zeros(0), np.zeros(0), np.zeros(0), np.zeros((0, 4)))


@dataclass
class Town:
    """A generated town: ground raster, roads, primitives, spatial index and texture noise."""

    roads: list[Road]
    ground: np.ndarray  # [rows, cols] uint8 GROUND_*; row = y, col = x
    origin: tuple[float, float]  # world (x, y) of the ground raster's cell (0, 0) corner
    primitives: Primitives
    static_count: int  # primitives [0, static_count) never move
    movers: Movers
    noise: ValueNoise
    sun: np.ndarray  # [3] float32 unit vector towards the sun
    index_start: np.ndarray = field(init=False)  # CSR over index cells
    index_items: np.ndarray = field(init=False)
    index_shape: tuple[int, int] = field(init=False)

    def __post_init__(self) -> None:
        self._build_index()

    def ground_class(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """GROUND_* at world points ``x, y`` (any shape); outside the raster it is terrain."""
        u = (x - np.float32(self.origin[0])) * np.float32(1.0 / GROUND_RESOLUTION)  # raster column, fractional
        v = (y - np.float32(self.origin[1])) * np.float32(1.0 / GROUND_RESOLUTION)
        rows, cols = self.ground.shape
        inside = (u >= 0) & (u < cols) & (v >= 0) & (v < rows)
        # truncation is floor for the non-negative coordinates that are inside
        flat = np.where(inside, v.astype(np.int32) * np.int32(cols) + u.astype(np.int32), 0)
        return np.where(inside, self.ground.ravel().take(flat), np.uint8(GROUND_TERRAIN))

    def _build_index(self) -> None:
        statics = self.primitives.take(np.arange(self.static_count))
        rows = int(math.ceil(self.ground.shape[0] * GROUND_RESOLUTION / INDEX_CELL)) + 1
        cols = int(math.ceil(self.ground.shape[1] * GROUND_RESOLUTION / INDEX_CELL)) + 1
        radius = statics.footprint_radius()
        gx0 = np.floor((statics.center[:, 0] - radius - self.origin[0]) / INDEX_CELL).astype(np.int64)
        gx1 = np.floor((statics.center[:, 0] + radius - self.origin[0]) / INDEX_CELL).astype(np.int64)
        gy0 = np.floor((statics.center[:, 1] - radius - self.origin[1]) / INDEX_CELL).astype(np.int64)
        gy1 = np.floor((statics.center[:, 1] + radius - self.origin[1]) / INDEX_CELL).astype(np.int64)
        cells, items = [], []
        for i in range(len(statics)):
            for gy in range(max(gy0[i], 0), min(gy1[i], rows - 1) + 1):
                for gx in range(max(gx0[i], 0), min(gx1[i], cols - 1) + 1):
                    cells.append(gy * cols + gx)
                    items.append(i)
        cells_arr = np.array(cells, dtype=np.int64)
        order = np.argsort(cells_arr, kind="stable")
        self.index_items = np.array(items, dtype=np.int64)[order]
        self.index_start = np.searchsorted(cells_arr[order], np.arange(rows * cols + 1))
        self.index_shape = (rows, cols)

    def primitives_near(self, x: float, y: float, radius: float) -> np.ndarray:
        """Indices of primitives that may lie within ``radius`` of (x, y): cost ~ local density."""
        rows, cols = self.index_shape
        gx0 = max(int(math.floor((x - radius - self.origin[0]) / INDEX_CELL)), 0)
        gx1 = min(int(math.floor((x + radius - self.origin[0]) / INDEX_CELL)), cols - 1)
        gy0 = max(int(math.floor((y - radius - self.origin[1]) / INDEX_CELL)), 0)
        gy1 = min(int(math.floor((y + radius - self.origin[1]) / INDEX_CELL)), rows - 1)
        chunks = [np.arange(self.static_count, len(self.primitives))]  # movers: always candidates
        if gx0 <= gx1:
            for gy in range(gy0, gy1 + 1):
                first, last = self.index_start[gy * cols + gx0], self.index_start[gy * cols + gx1 + 1]
                chunks.append(self.index_items[first:last])
        return np.unique(np.concatenate(chunks))

    def primitives_at(self, frame: int) -> Primitives:
        """All primitives with movers placed where they are at ``frame``."""
        if len(self.movers.first) == 0:
            return self.primitives
        placed = self.primitives.take(np.arange(len(self.primitives)))
        local_row = 0
        for k in range(len(self.movers.first)):
            road = self.roads[int(self.movers.road[k])]
            s, heading_sign = _ping_pong(self.movers.start[k] + self.movers.speed[k] * frame, road.length)
            point, tangent = road.at(np.array([s]))
            tangent = tangent[0] * heading_sign
            normal = np.array([-tangent[1], tangent[0]])
            anchor = point[0] + heading_sign * self.movers.lateral[k] * normal
            heading = math.atan2(tangent[1], tangent[0])
            for p in range(int(self.movers.first[k]), int(self.movers.first[k] + self.movers.count[k])):
                along, across, z, yaw = self.movers.local[local_row]
                placed.center[p] = (*(anchor + along * tangent + across * normal), z)
                placed.cos_yaw[p], placed.sin_yaw[p] = math.cos(heading + yaw), math.sin(heading + yaw)
                local_row += 1
        return placed


def _ping_pong(s: float, length: float) -> tuple[float, float]:
    """Arc length folded into [0, length] and the direction of travel (+1 / -1) there."""
    period = 2.0 * length
    folded = s % period
    return (folded, 1.0) if folded <= length else (period - folded, -1.0)


def _road_polyline(offset: float, amplitude: float, wavelength: float, phase: float, lo: float, hi: float,
                   vertical: bool) -> Road:
    t = np.arange(lo, hi + 1e-9, 1.0)
    bend = offset + amplitude * cos_sin(2.0 * np.pi * t / wavelength + phase)[1]
    points = np.stack([bend, t], -1) if vertical else np.stack([t, bend], -1)
    steps = norm2(*np.diff(points, axis=0).T)
    return Road(points=points, arclength=np.concatenate([[0.0], np.cumsum(steps)]))


def _layout_roads(blocks: int, block_size: float, rng: np.random.Generator) -> list[Road]:
    """blocks+1 roads each way on a jittered grid; some bend sinusoidally; crossings resolved."""
    count = blocks + 1
    lines = []
    for _ in range(2):
        base = np.arange(count) * block_size + rng.uniform(-0.15, 0.15, count) * block_size
        curved = rng.random(count) < 0.4
        amplitude = np.where(curved, rng.uniform(3.0, 7.0, count), 0.0)
        lines.append((base, amplitude, rng.uniform(150.0, 300.0, count), rng.uniform(0, 2 * np.pi, count)))
    lo = -ROAD_OVERHANG
    hi = blocks * block_size + ROAD_OVERHANG
    params = [(vertical, i, lines[0 if vertical else 1]) for vertical in (True, False) for i in range(count)]
    bends = [(p[0][i], p[1][i], p[2][i], p[3][i]) for _, i, p in params]
    roads = [_road_polyline(*bend, lo, hi, vertical) for bend, (vertical, _, _) in zip(bends, params, strict=True)]
    crossings: list[list[tuple[float, int]]] = [[] for _ in roads]
    for a in range(count):  # vertical road a: x = f_a(y); horizontal road b: y = g_b(x)
        for b in range(count, 2 * count):
            fa, ga = bends[a], bends[b]
            y = ga[0]
            for _ in range(30):
                x = fa[0] + fa[1] * math.sin(2 * math.pi * y / fa[2] + fa[3])
                y = ga[0] + ga[1] * math.sin(2 * math.pi * x / ga[2] + ga[3])
            crossings[a].append((float(np.interp(y, roads[a].points[:, 1], roads[a].arclength)), b))
            crossings[b].append((float(np.interp(x, roads[b].points[:, 0], roads[b].arclength)), a))
    return [Road(r.points, r.arclength, tuple(sorted(c))) for r, c in zip(roads, crossings, strict=True)]


def _raster_points(points: np.ndarray, origin: tuple[float, float]) -> np.ndarray:
    """World points [M, 2] -> int32 raster coordinates with 4 fractional bits (cv2 ``shift=4``)."""
    scaled = (points - np.array(origin)) / GROUND_RESOLUTION * 16.0
    return np.round(scaled).astype(np.int32).reshape(-1, 1, 2)


def _paint_ground(roads: list[Road], shape: tuple[int, int], origin: tuple[float, float]) -> np.ndarray:
    ground = np.full(shape, GROUND_TERRAIN, dtype=np.uint8)
    width = lambda half: max(int(round(2.0 * half / GROUND_RESOLUTION)), 1)  # noqa: E731
    for road in roads:
        cv2.polylines(ground, [_raster_points(road.points, origin)], False, GROUND_SIDEWALK,
                      width(ROAD_HALF_WIDTH + SIDEWALK_WIDTH), cv2.LINE_8, 4)
    for road in roads:
        cv2.polylines(ground, [_raster_points(road.points, origin)], False, GROUND_ROAD,
                      width(ROAD_HALF_WIDTH), cv2.LINE_8, 4)
    for road in roads:  # dashed centre line, 3 m dash / 6 m gap, none inside crossings
        crossing_s = np.array([s for s, _ in road.crossings])
        for start in np.arange(2.0, road.length - 3.0, 9.0):
            if np.min(np.abs(crossing_s - start - 1.5)) < ROAD_HALF_WIDTH + SIDEWALK_WIDTH + 2.0:
                continue
            points, _ = road.at(np.linspace(start, start + 3.0, 4))
            cv2.polylines(ground, [_raster_points(points, origin)], False, GROUND_MARKING,
                          width(MARKING_HALF_WIDTH), cv2.LINE_8, 4)
    return ground


class _Occupancy:
    """Coarse raster of taken ground (roads, sidewalks, placed footprints) for placement tests."""

    CELL = 0.5

    def __init__(self, ground: np.ndarray, origin: tuple[float, float]) -> None:
        step = int(round(self.CELL / GROUND_RESOLUTION))
        paved = (ground[::step, ::step] != GROUND_TERRAIN).astype(np.uint8)
        self.taken = cv2.dilate(paved, np.ones((3, 3), np.uint8))
        self.origin = origin

    def _polygon(self, corners: np.ndarray) -> tuple[np.ndarray, tuple[slice, slice]] | None:
        cells = (corners - np.array(self.origin)) / self.CELL
        lo = np.floor(cells.min(0)).astype(int) - 1
        hi = np.ceil(cells.max(0)).astype(int) + 2
        if (lo < 0).any() or hi[0] > self.taken.shape[1] or hi[1] > self.taken.shape[0]:
            return None
        mask = np.zeros((hi[1] - lo[1], hi[0] - lo[0]), np.uint8)
        cv2.fillPoly(mask, [np.round((cells - lo) * 16).astype(np.int32).reshape(-1, 1, 2)], 1, cv2.LINE_8, 4)
        return mask, (slice(lo[1], hi[1]), slice(lo[0], hi[0]))

    def try_take(self, corners: np.ndarray) -> bool:
        """Mark the polygon ``corners`` [4, 2] taken if it is free; False if it overlaps or leaves."""
        found = self._polygon(corners)
        if found is None:
            return False
        mask, window = found
        if (self.taken[window] & mask).any():
            return False
        self.taken[window] |= mask
        return True


def _box_corners(center: np.ndarray, tangent: np.ndarray, half_along: float, half_across: float) -> np.ndarray:
    normal = np.array([-tangent[1], tangent[0]])
    return np.array([center + sa * half_along * tangent + sb * half_across * normal
                     for sa, sb in ((1, 1), (-1, 1), (-1, -1), (1, -1))])


_FACADE_COLOURS = ((0.78, 0.72, 0.62), (0.62, 0.36, 0.28), (0.7, 0.7, 0.72), (0.85, 0.82, 0.75),
                   (0.45, 0.47, 0.52), (0.75, 0.6, 0.45))
_CAR_COLOURS = ((0.8, 0.1, 0.1), (0.1, 0.2, 0.6), (0.85, 0.85, 0.85), (0.1, 0.1, 0.1), (0.5, 0.5, 0.55),
                (0.9, 0.75, 0.2), (0.2, 0.45, 0.25))
_GLASS = (0.12, 0.14, 0.18)


def _vehicle_parts(kind: str, rng: np.random.Generator) -> list[tuple]:
    """Parts of a vehicle in its own frame: (along, across, z_centre, half sizes, class, albedo, pattern)."""
    paint = _CAR_COLOURS[rng.integers(len(_CAR_COLOURS))]
    if kind == "car":
        length, width = rng.uniform(3.9, 4.7), rng.uniform(1.7, 1.9)
        return [(0.0, 0.0, 0.6, (length / 2, width / 2, 0.45), C.CAR, paint, PATTERN_PLAIN),
                (-0.2, 0.0, 1.28, (length * 0.27, width / 2 - 0.1, 0.23), C.CAR, _GLASS, PATTERN_PLAIN)]
    if kind == "truck":
        return [(3.6, 0.0, 1.45, (1.1, 1.2, 1.3), C.TRUCK, paint, PATTERN_PLAIN),
                (-0.9, 0.0, 1.85, (3.2, 1.25, 1.65), C.TRUCK, (0.82, 0.82, 0.8), PATTERN_PLAIN)]
    if kind == "bus":
        return [(0.0, 0.0, 1.65, (5.6, 1.25, 1.5), C.BUS, (0.9, 0.75, 0.15), PATTERN_BUS)]
    if kind == "motorcycle":
        return [(0.0, 0.0, 0.55, (1.0, 0.3, 0.45), C.MOTORCYCLE, paint, PATTERN_PLAIN)]
    if kind == "bicycle":
        return [(0.0, 0.0, 0.5, (0.85, 0.2, 0.45), C.BICYCLE, (0.2, 0.2, 0.25), PATTERN_PLAIN),
                (0.0, 0.0, 1.35, (0.25, 0.25, 0.4), C.RIDER, (0.3, 0.25, 0.4), PATTERN_PLAIN)]
    raise ValueError(f"unknown vehicle kind {kind!r}")


class _TownBuilder:
    def __init__(self, roads: list[Road], ground: np.ndarray, origin: tuple[float, float],
                 rng: np.random.Generator) -> None:
        self.roads, self.ground, self.origin, self.rng = roads, ground, origin, rng
        self.occupancy = _Occupancy(ground, origin)
        self.parts = PrimitiveList()

    def _near_crossing(self, road: Road, s: float, margin: float) -> bool:
        return any(abs(s - cs) < margin for cs, _ in road.crossings)

    def _add_object(self, anchor: np.ndarray, tangent: np.ndarray, parts: list[tuple]) -> None:
        normal = np.array([-tangent[1], tangent[0]])
        heading = math.atan2(tangent[1], tangent[0])
        for along, across, z, half, fv_class, albedo, pattern in parts:
            kind = CYLINDER if fv_class in (C.PERSON, C.RIDER, C.POLE, C.VEGETATION) else BOX
            centre = anchor + along * tangent + across * normal
            self.parts.add(kind, (*centre, z), heading, half, fv_class, albedo, pattern)

    def buildings(self) -> None:
        rng = self.rng
        for road in self.roads:
            for side in (1.0, -1.0):
                s = rng.uniform(0.0, 10.0)
                while s < road.length:
                    width, depth, height = rng.uniform(8, 22), rng.uniform(8, 16), rng.uniform(5, 24)
                    setback = rng.uniform(0.5, 3.0)
                    point, tangent = road.at(np.array([s + width / 2]))
                    normal = np.array([-tangent[0, 1], tangent[0, 0]])
                    centre = point[0] + side * (ROAD_HALF_WIDTH + SIDEWALK_WIDTH + setback + depth / 2) * normal
                    if self.occupancy.try_take(_box_corners(centre, tangent[0], width / 2 + 0.5, depth / 2 + 0.5)):
                        colour = np.array(_FACADE_COLOURS[rng.integers(len(_FACADE_COLOURS))]) * rng.uniform(0.85, 1.1)
                        yaw = math.atan2(tangent[0, 1], tangent[0, 0])
                        self.parts.add(BOX, (*centre, height / 2), yaw, (width / 2, depth / 2, height / 2),
                                       C.BUILDING, np.clip(colour, 0, 1), PATTERN_FACADE, rng.uniform(2.5, 4.0))
                    s += width + rng.choice([0.5, 1.0, 4.0, 12.0], p=[0.4, 0.3, 0.2, 0.1])

    def trees(self, count: int) -> None:
        rng, rows, cols = self.rng, self.ground.shape[0], self.ground.shape[1]
        for _ in range(count):
            x = self.origin[0] + rng.uniform(0, cols * GROUND_RESOLUTION)
            y = self.origin[1] + rng.uniform(0, rows * GROUND_RESOLUTION)
            radius = rng.uniform(1.5, 3.0)
            square = np.array([[x - radius, y - radius], [x + radius, y - radius],
                               [x + radius, y + radius], [x - radius, y + radius]])
            if self.occupancy.try_take(square):
                trunk = rng.uniform(2.0, 3.5)
                green = (0.18, rng.uniform(0.35, 0.5), 0.15)
                bark = (0.35, 0.25, 0.15)
                self.parts.add(CYLINDER, (x, y, trunk / 2), 0.0, (0.2, 0.2, trunk / 2), C.VEGETATION, bark)
                self.parts.add(CYLINDER, (x, y, trunk + radius * 0.8), 0.0, (radius, radius, radius * 0.8),
                               C.VEGETATION, green)

    def street_furniture(self) -> None:
        """Parked vehicles in the parking lanes, people and poles on the sidewalks."""
        rng = self.rng
        kinds = ("car", "truck", "bus", "motorcycle", "bicycle", None)
        weights = (0.55, 0.06, 0.04, 0.05, 0.05, 0.25)
        lengths = {"car": 5.5, "truck": 10.0, "bus": 12.5, "motorcycle": 2.6, "bicycle": 2.4, None: 6.0}
        for road in self.roads:
            for side in (1.0, -1.0):
                s = rng.uniform(0.0, 8.0)
                while s < road.length - 15.0:
                    kind = kinds[rng.choice(len(kinds), p=weights)]
                    span = lengths[kind]
                    if kind is not None and not self._near_crossing(road, s + span / 2, 16.0 + span / 2):
                        point, tangent = road.at(np.array([s + span / 2]))
                        tangent = tangent[0] * side  # parked in the direction of traffic
                        normal = np.array([-tangent[1], tangent[0]])
                        self._add_object(point[0] - PARKING_OFFSET * normal, tangent, _vehicle_parts(kind, rng))
                    s += span
                for s in np.arange(rng.uniform(5, 30), road.length, 30.0):
                    pole = [(0.0, 0.0, 3.0, (0.1, 0.1, 3.0), C.POLE, (0.4, 0.4, 0.42), 0)]
                    self._on_sidewalk(road, s, side, 0.4, pole)
                for s in np.sort(rng.uniform(0, road.length, int(road.length / 15.0))):
                    height = rng.uniform(1.55, 1.9)
                    clothes = tuple(rng.uniform(0.1, 0.8, 3))
                    person = [(0.0, 0.0, height / 2, (0.27, 0.27, height / 2), C.PERSON, clothes, 0)]
                    self._on_sidewalk(road, s, side, rng.uniform(0.6, SIDEWALK_WIDTH - 0.6), person)

    def _on_sidewalk(self, road: Road, s: float, side: float, inset: float, parts: list[tuple]) -> bool:
        point, tangent = road.at(np.array([s]))
        normal = np.array([-tangent[0, 1], tangent[0, 0]])
        anchor = point[0] + side * (ROAD_HALF_WIDTH + inset) * normal
        cls = self.ground[int((anchor[1] - self.origin[1]) / GROUND_RESOLUTION),
                          int((anchor[0] - self.origin[0]) / GROUND_RESOLUTION)]
        if cls != GROUND_SIDEWALK:
            return False
        self._add_object(anchor, tangent[0], parts)
        return True

    def movers(self) -> Movers:
        """Walkers on the sidewalks and cars in the lanes, appended after the static primitives."""
        rng, rows = self.rng, []
        local: list[tuple[float, float, float, float]] = []
        for index, road in enumerate(self.roads):
            for side in (1.0, -1.0):
                for _ in range(3):
                    height, clothes = rng.uniform(1.55, 1.9), tuple(rng.uniform(0.1, 0.8, 3))
                    parts = [(0.0, 0.0, height / 2, (0.27, 0.27, height / 2), C.PERSON, clothes, 0)]
                    rows.append((index, rng.uniform(0, road.length), side * rng.uniform(0.08, 0.15),
                                 side * (ROAD_HALF_WIDTH + SIDEWALK_WIDTH / 2), parts))
                parts = _vehicle_parts("car", rng)
                rows.append((index, rng.uniform(0, road.length), side * rng.uniform(0.4, 1.0), -side * LANE_OFFSET,
                             parts))
        first, count = [], []
        for road_index, start, _, _, parts in rows:
            first.append(len(self.parts.rows))
            count.append(len(parts))
            point, tangent = self.roads[road_index].at(np.array([start]))
            self._add_object(point[0], tangent[0], parts)
            local.extend((along, across, z, 0.0) for along, across, z, *_ in parts)
        return Movers(np.array(first, dtype=np.int64), np.array(count, dtype=np.int64),
                      np.array([r[0] for r in rows], dtype=np.int64), np.array([r[1] for r in rows]),
                      np.array([r[2] for r in rows]), np.array([r[3] for r in rows]),
                      np.array(local, dtype=np.float64).reshape(-1, 4))


def generate_town(blocks: int, block_size: float, moving_objects: bool, rng: np.random.Generator) -> Town:
    """A town of blocks x blocks city blocks drawn from ``rng`` (same rng state -> same town)."""
    roads = _layout_roads(blocks, block_size, rng)
    margin = ROAD_OVERHANG + 30.0
    origin = (-margin, -margin)
    side = int(math.ceil((blocks * block_size + 2 * margin) / GROUND_RESOLUTION))
    ground = _paint_ground(roads, (side, side), origin)
    builder = _TownBuilder(roads, ground, origin, rng)
    builder.buildings()
    builder.street_furniture()
    builder.trees(int((blocks * block_size) ** 2 / 300.0))
    static_count = len(builder.parts.rows)
    movers = builder.movers() if moving_objects else Movers.none()
    elevation, azimuth = rng.uniform(0.6, 1.0), rng.uniform(0, 2 * np.pi)
    sun = np.array([math.cos(elevation) * math.cos(azimuth), math.cos(elevation) * math.sin(azimuth),
                    math.sin(elevation)], dtype=np.float32)
    return Town(roads=roads, ground=ground, origin=origin, primitives=builder.parts.freeze(rng),
                static_count=static_count, movers=movers, noise=ValueNoise(rng), sun=sun)
