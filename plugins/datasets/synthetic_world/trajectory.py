"""The ego vehicle's drive: a random route through the road grid, smoothed, sampled per frame.

The route follows the right-hand lane from crossing to crossing, going straight or turning at
each; a Gaussian filter rounds the corners into turns; frames are spaced by a smoothly varying
step between ``min_step`` and ``max_step`` metres.
"""

from __future__ import annotations

import math

import numpy as np

from .portable_math import arctan2, cos_sin, exp, fsum, norm2
from .town import LANE_OFFSET, Town

_SAMPLE = 0.25  # m between route samples
_CORNER_SIGMA = 4.0  # m, Gaussian rounding the corners
_MAX_TURN = 0.14  # rad, at most ~8 degrees of heading change per frame
_CROSSING_TRIM = 4.0  # m, each leg stops short of the crossings so turns never loop back


def _lane_points(town: Town, road: int, s_from: float, s_to: float) -> np.ndarray:
    """Right-hand lane points [M, 2] of ``road`` driven from arc length s_from to s_to."""
    count = max(int(abs(s_to - s_from) / _SAMPLE), 2)
    points, tangents = town.roads[road].at(np.linspace(s_from, s_to, count))
    direction = math.copysign(1.0, s_to - s_from)
    right = np.stack([tangents[:, 1], -tangents[:, 0]], -1) * direction
    return points + LANE_OFFSET * right


def _route(town: Town, length: float, rng: np.random.Generator) -> np.ndarray:
    """Lane points [M, 2] of a random route at least ``length`` m long (no U-turns)."""
    road = int(rng.integers(len(town.roads)))
    crossings = town.roads[road].crossings
    position = int(rng.integers(1, len(crossings) - 1))
    direction = int(rng.choice([-1, 1]))
    pieces, total = [], 0.0
    while total < length:
        s_here = crossings[position][0]
        s_next, other = crossings[position + direction]
        trim = _CROSSING_TRIM * direction
        pieces.append(_lane_points(town, road, s_here + trim, s_next - trim))
        total += abs(s_next - s_here) - 2 * _CROSSING_TRIM
        # at the crossing with `other`: go straight, or turn onto `other` in either direction
        choices = []
        if 0 <= position + 2 * direction < len(crossings):
            choices.append((road, position + direction, direction))
        other_crossings = town.roads[other].crossings
        at_other = [i for i, (_, r) in enumerate(other_crossings) if r == road][0]
        for turn in (-1, 1):
            if 0 <= at_other + turn < len(other_crossings):
                choices.append((other, at_other, turn))
        road, position, direction = choices[int(rng.integers(len(choices)))]
        crossings = town.roads[road].crossings
    return np.concatenate(pieces)


def _smooth(points: np.ndarray) -> np.ndarray:
    """Resample [M, 2] every _SAMPLE m along its length and low-pass it (corners -> turns)."""
    arclength = np.concatenate([[0.0], np.cumsum(norm2(*np.diff(points, axis=0).T))])
    s = np.arange(0.0, arclength[-1], _SAMPLE)
    resampled = np.stack([np.interp(s, arclength, points[:, 0]), np.interp(s, arclength, points[:, 1])], -1)
    radius = int(3 * _CORNER_SIGMA / _SAMPLE)
    offsets = np.arange(-radius, radius + 1) * _SAMPLE
    kernel = exp(-0.5 * (offsets / _CORNER_SIGMA) ** 2)
    kernel /= fsum(kernel)
    padded = np.pad(resampled, ((radius, radius), (0, 0)), mode="edge")
    smoothed = np.zeros_like(resampled)
    for tap, weight in enumerate(kernel):  # taps in a fixed order (np.convolve may use BLAS)
        smoothed += weight * padded[tap: tap + len(resampled)]
    return smoothed


def ego_poses(town: Town, frames: int, min_step: float, max_step: float, rng: np.random.Generator) -> np.ndarray:
    """Ego-to-world poses ``[frames, 4, 4]`` (float64) along a random route through ``town``.

    The step varies smoothly between min_step and max_step and shrinks in turns so that the
    heading changes by at most _MAX_TURN per frame (unless that would go below min_step).
    """
    knots = rng.uniform(min_step, max_step, frames // 20 + 2)
    steps = np.interp(np.arange(frames), np.arange(len(knots)) * 20.0, knots)
    margin = 6 * _CORNER_SIGMA
    path = _smooth(_route(town, fsum(steps) + 2 * margin, rng))
    arclength = np.concatenate([[0.0], np.cumsum(norm2(*np.diff(path, axis=0).T))])
    heading = np.unwrap(arctan2(*np.gradient(path, axis=0).T[::-1]))
    curvature = np.abs(np.gradient(heading)) / np.maximum(np.gradient(arclength), 1e-9)  # 1/m
    s = np.empty(frames)
    s[0] = margin
    for k in range(1, frames):
        bend = float(np.interp(s[k - 1], arclength, curvature))
        s[k] = s[k - 1] + max(min(steps[k - 1], _MAX_TURN / max(bend, 1e-9)), min_step)
    x, y = np.interp(s, arclength, path[:, 0]), np.interp(s, arclength, path[:, 1])
    dx = np.interp(s + 0.5, arclength, path[:, 0]) - np.interp(s - 0.5, arclength, path[:, 0])
    dy = np.interp(s + 0.5, arclength, path[:, 1]) - np.interp(s - 0.5, arclength, path[:, 1])
    cos, sin = cos_sin(arctan2(dy, dx))
    poses = np.tile(np.eye(4), (frames, 1, 1))
    poses[:, 0, 0], poses[:, 0, 1] = cos, -sin
    poses[:, 1, 0], poses[:, 1, 1] = sin, cos
    poses[:, 0, 3], poses[:, 1, 3] = x, y
    return poses
