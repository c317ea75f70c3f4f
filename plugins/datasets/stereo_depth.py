"""Metric depth truth from rectified stereo pairs: OpenCV StereoSGBM disparity, ``z = fx * baseline / d``.

Used for evaluation where a dataset has no depth sensor truth (the KITTI odometry grayscale
pair). ``write_kitti_odometry_depth`` writes one KITTI depth PNG per left frame into a cache
folder laid out as ``kitti_odometry.depth_path`` says, plus ``stereo_depth.json`` per sequence
recording how it was made.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from .formats import DataFormatError, read_rgb, write_depth_png
from .formats import kitti_odometry as odometry

LEFT, RIGHT = "image_0", "image_1"


@dataclass(frozen=True)
class StereoParams:
    """SGBM settings that suit KITTI (1241 x 376, baseline 0.54 m); P1/P2 follow from block_size."""

    num_disparities: int = 128  # multiple of 16; also the left border left without the full search range
    block_size: int = 5
    uniqueness_ratio: int = 10
    speckle_window: int = 100
    speckle_range: int = 2
    max_depth: float = 80.0  # metres; farther means disparity < ~4.8 px on KITTI, too coarse: left invalid

    def __post_init__(self) -> None:
        if self.num_disparities <= 0 or self.num_disparities % 16:
            raise ValueError(f"num_disparities must be a positive multiple of 16, got {self.num_disparities}")
        if self.block_size < 1 or self.block_size % 2 == 0:
            raise ValueError(f"block_size must be odd and positive, got {self.block_size}")
        if not 0 < self.max_depth < 256:
            raise ValueError(f"max_depth must lie in (0, 256) m (KITTI depth PNGs hold up to 255.99 m), "
                             f"got {self.max_depth}")


def sgbm_disparity(left: np.ndarray, right: np.ndarray, params: StereoParams) -> np.ndarray:
    """Disparity in pixels ``[H, W]`` float32 of rectified uint8 grayscale images; 0 where none was found.

    Columns left of ``num_disparities`` have no full search range and are set to 0.
    """
    block = params.block_size
    matcher = cv2.StereoSGBM_create(
        minDisparity=0, numDisparities=params.num_disparities, blockSize=block,
        P1=8 * 3 * block**2, P2=32 * 3 * block**2, disp12MaxDiff=1, preFilterCap=63,
        uniquenessRatio=params.uniqueness_ratio, speckleWindowSize=params.speckle_window,
        speckleRange=params.speckle_range, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )  # fmt: skip
    disparity = matcher.compute(left, right).astype(np.float32) / 16  # fixed point with 4 fractional bits
    disparity[:, : params.num_disparities] = 0
    return np.maximum(disparity, 0)


def depth_from_disparity(disparity: np.ndarray, fx: float, baseline: float, max_depth: float) -> np.ndarray:
    """Depth in metres ``[H, W]`` float32; 0 where disparity <= 0 or depth > ``max_depth``."""
    depth = np.zeros_like(disparity, dtype=np.float32)
    valid = disparity > 0
    depth[valid] = fx * baseline / disparity[valid]
    depth[depth > max_depth] = 0
    return depth


@dataclass(frozen=True)
class StereoSummary:
    """What was written for one sequence."""

    sequence: str
    frames: int
    fx: float
    baseline: float  # metres, image_0 to image_1
    valid_fraction: float  # of all pixels of all frames
    median_depth: float  # median over frames of each frame's median valid depth (m)


def _gray(path: Path) -> np.ndarray:
    return cv2.cvtColor(read_rgb(path, grayscale=True), cv2.COLOR_RGB2GRAY)


def write_kitti_odometry_depth(
    root: Path, out: Path, sequence: str, params: StereoParams,
    progress: Callable[[int, int], None] | None = None,
) -> StereoSummary:  # fmt: skip
    """Write ``<out>/sequences/<NN>/depth_0/<%06d>.png`` for every image_0/image_1 pair of a sequence."""
    projections = odometry.read_calib(odometry.calib_path(root, sequence), [LEFT, RIGHT])
    if not np.allclose(projections[LEFT][:, :3], projections[RIGHT][:, :3]):
        raise DataFormatError(odometry.calib_path(root, sequence), "P0 and P1 differ in K: not a rectified pair")
    fx = float(projections[LEFT][0, 0])
    baseline = float(odometry.camera_position(projections[RIGHT])[0] - odometry.camera_position(projections[LEFT])[0])
    if baseline <= 0:
        raise DataFormatError(odometry.calib_path(root, sequence), f"image_1 is not right of image_0 ({baseline} m)")
    frames = odometry.frames_on_disk(odometry.image_dir(root, sequence, LEFT))
    valid, medians = 0, []
    for done, frame in enumerate(frames, start=1):
        left = _gray(odometry.image_path(root, sequence, LEFT, frame))
        right_path = odometry.image_path(root, sequence, RIGHT, frame)
        right = _gray(right_path)
        if right.shape != left.shape:
            raise DataFormatError(right_path, f"image is {right.shape}, its left image {left.shape} (H, W)")
        depth = depth_from_disparity(sgbm_disparity(left, right, params), fx, baseline, params.max_depth)
        write_depth_png(odometry.depth_path(out, sequence, LEFT, frame), depth)
        measured = depth[depth > 0]
        valid += measured.size
        medians.append(float(np.median(measured)) if measured.size else 0.0)
        if progress is not None:
            progress(done, len(frames))
    summary = StereoSummary(sequence, len(frames), fx, baseline, valid / (len(frames) * left.size),
                            float(np.median(medians)))  # fmt: skip
    record = {"source": str(root.resolve()), "params": asdict(params), **asdict(summary)}
    (odometry.sequence_dir(out, sequence) / "stereo_depth.json").write_text(json.dumps(record, indent=1))
    return summary
