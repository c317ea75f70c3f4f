"""KITTI odometry benchmark (rectified stereo images, calib.txt, cam0 poses) as temporal windows, no BEV labels.

Files: ``formats.kitti_odometry``. The ego frame is cam0 (image_0): ego poses are
the benchmark's cam0-to-world poses, and camera image_<i>'s camera-to-ego transform is the
pure translation between the centres of P_i and P0 (rectified cameras share one rotation);
intrinsics are ``P_i[:3, :3]`` fitted to ``image_size``. Grayscale images (image_0/1) are
repeated to 3 channels. A window with id ``<NN>;<%010d f>`` takes camera c at timestep t from frame
``f + timesteps[t] + camera_frame_offsets[c]`` (every frame has a pose; ``letsmap.data.window_frames``),
each image with the pose of its own frame. Calibration and image size are per sequence.

Split: windows of ``val_sequences`` are 'val'. In the other sequences, ``val_frames = [first,
last]`` (inclusive) makes the windows whose reference frame f lies in the range 'val' and the
rest 'train', except that a window containing any frame of the range is dropped from 'train':
no training window sees a validation frame (``letsmap.data.frame_split``).

Depth (evaluation only): ``letsmap data stereo-depth`` writes SGBM depth of image_0 into
``depth_root``; it is read for camera 0 (required when ``depth``) and for any other camera
whose ``depth_<i>/`` folder exists; the other cameras' depth is 0 (invalid).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field, model_validator

from letsmap.api import (
    DatasetSource,
    FitMode,
    ImageFit,
    PluginSpec,
    Provides,
    Sample,
    ValFrames,
    WindowSplit,
    check_camera_offsets,
    hookimpl,
    require_dir,
    spec,
    window_offsets,
)

from .formats import DataFormatError, MissingDataError, kitti360_layout, read_depth_png, read_rgb
from .formats import kitti_odometry as odometry

log = logging.getLogger(__name__)

OdometryCamera = Literal["image_0", "image_1", "image_2", "image_3"]
_EGO_CAMERA = "image_0"


class KittiOdometryConfig(BaseModel):
    """Where the odometry benchmark (and its stereo depth cache) is, and how windows are cut and split."""

    model_config = ConfigDict(extra="forbid")

    kind: Literal["kitti_odometry"] = "kitti_odometry"
    root: Path = Field(description="odometry root with sequences/<NN>/ and poses/<NN>.txt")
    cameras: list[OdometryCamera] = Field(
        default_factory=lambda: ["image_0"], min_length=1,
        description="image_0/1 grayscale left/right, image_2/3 colour; camera 0 is the BEV reference",
    )
    timesteps: list[int] = Field(default_factory=lambda: [0, 1, 2, 3], min_length=1)
    camera_frame_offsets: dict[OdometryCamera, int] = Field(
        default_factory=dict, description="frames added to every timestep of that camera; others 0; camera 0 must be 0"
    )
    image_size: tuple[int, int] = (448, 1344)
    fit: FitMode = "cover_crop"
    sequences: list[str] | None = Field(None, description="None: every folder of sequences/")
    val_sequences: list[str] = Field(default_factory=list, description="sequences whose windows are all 'val'")
    val_frames: ValFrames | None = Field(
        None, description="[first, last] frames (inclusive) of each other sequence that are 'val'"
    )
    depth: bool = Field(False, description="also return the stereo depth of depth_root (evaluation only)")
    depth_root: Path = Field(Path(".cache/letsmap/kitti-odometry-depth"),
                             description="written by 'letsmap data stereo-depth <root> --out <depth_root>'")

    @model_validator(mode="after")
    def _reference_camera_not_offset(self) -> KittiOdometryConfig:
        check_camera_offsets(self.cameras, self.camera_frame_offsets)
        return self


@dataclass(frozen=True)
class _Camera:
    """One camera of one sequence, ready to turn its files into model input."""

    name: str
    intrinsics: np.ndarray  # [3, 3] of the fitted image
    cam_to_ego: np.ndarray  # [4, 4]
    source_size: tuple[int, int]  # (H, W) of the files on disk
    fit: ImageFit
    depth: bool  # whether depth is read for it (else zeros)


@dataclass(frozen=True)
class _Sequence:
    cameras: list[_Camera]
    poses: np.ndarray  # [N, 4, 4] cam0-to-world, frame = index


class KittiOdometrySource(DatasetSource):
    """KITTI odometry windows; calibration and poses are read once here."""

    def __init__(self, config: KittiOdometryConfig) -> None:
        self.config = config
        folder = require_dir(config.root / "sequences", "one folder per sequence, e.g. sequences/00/")
        names = config.sequences if config.sequences is not None else sorted(p.name for p in folder.iterdir()
                                                                               if p.is_dir())
        self.sequences = {name: self._load_sequence(name) for name in names}
        self.split = WindowSplit()
        for name, sequence in self.sequences.items():
            windows = [(kitti360_layout.sample_id_of(name, f), f, [i for row in frames for i in row])
                       for f in range(len(sequence.poses)) if (frames := self._frames(sequence, f)) is not None]
            dropped = self.split.add(windows, name in config.val_sequences, config.val_frames)
            log.info("kitti_odometry %s: %d frames -> %d windows, %d of them dropped from 'train' for containing "
                     "a val_frames frame", name, len(sequence.poses), len(windows), dropped)

    def _load_sequence(self, name: str) -> _Sequence:
        root, config = self.config.root, self.config
        present = odometry.cameras_on_disk(root, name)
        for camera in config.cameras:
            if camera not in present:
                raise MissingDataError(odometry.image_dir(root, name, camera),
                                       f"camera {camera} (kitti_odometry: sequences/{name} has "
                                       f"{', '.join(present) or 'no image_<i> folder'})")
        poses_file = odometry.poses_path(root, name)
        poses = odometry.read_poses(poses_file)
        calib = odometry.calib_path(root, name)
        projections = odometry.read_calib(calib, list(dict.fromkeys([_EGO_CAMERA, *config.cameras])))
        ego_centre = odometry.camera_position(projections[_EGO_CAMERA])
        cameras = []
        for index, camera in enumerate(config.cameras):
            folder = odometry.image_dir(root, name, camera)
            frames = odometry.frames_on_disk(folder)
            if len(frames) != len(poses):
                raise DataFormatError(poses_file, f"{len(poses)} poses but {len(frames)} images in {folder}")
            if frames != list(range(len(poses))):
                first = next(f for i, f in enumerate(frames) if f != i)
                raise DataFormatError(folder, f"images must be numbered 000000..{len(poses) - 1:06d}, "
                                              f"one per pose; found {first:06d}")
            source_size = read_rgb(odometry.image_path(root, name, camera, 0), grayscale=True).shape[:2]
            fit = ImageFit.plan(source_size, config.image_size, config.fit)
            cam_to_ego = np.eye(4)
            cam_to_ego[:3, 3] = odometry.camera_position(projections[camera]) - ego_centre
            depth_folder = odometry.depth_dir(config.depth_root, name, camera)
            if config.depth and index == 0:
                require_dir(depth_folder, f"KITTI depth PNGs <%06d>.png of camera {camera}; 'letsmap data "
                                          f"stereo-depth {root} --out {config.depth_root}' writes them for image_0")
            cameras.append(_Camera(camera, fit.intrinsics(projections[camera][:, :3]), cam_to_ego, source_size, fit,
                                   config.depth and depth_folder.is_dir()))
        return _Sequence(cameras, poses)

    def _frames(self, sequence: _Sequence, reference: int) -> list[list[int]] | None:
        """``[T][C]`` frames of the window at ``reference``, or None where an offset leaves the sequence."""
        config = self.config
        frames = [[reference + offset for offset in row]
                  for row in window_offsets(config.timesteps, config.cameras, config.camera_frame_offsets)]
        return frames if all(0 <= f < len(sequence.poses) for row in frames for f in row) else None

    def ids(self, split: str) -> list[str]:
        return self.split.ids(split, "kitti_odometry")

    def labelled_ids(self, split: str) -> list[str]:
        self.split.ids(split, "kitti_odometry")  # unknown split names still fail
        return []

    def group(self, sample_id: str) -> str:
        return kitti360_layout.sequence_of(sample_id)[0]

    def fixed_split(self, name: str) -> list[str]:
        raise ValueError(f"kitti_odometry: no BEV labels, so no fixed label split {name!r}")

    def window(self, sample_id: str) -> Sample:
        name, reference = kitti360_layout.sequence_of(sample_id)
        sequence = self.sequences.get(name)
        frames = self._frames(sequence, reference) if sequence is not None else None
        if frames is None:
            raise KeyError(f"kitti_odometry: {sample_id} is not the start of a complete window")
        images = np.stack([np.stack([self._image(name, c, f) for c, f in zip(sequence.cameras, row, strict=True)])
                           for row in frames])
        sample = Sample(
            images=torch.from_numpy(images).permute(0, 1, 4, 2, 3).float().div_(255),  # [T, C, 3, H, W]
            intrinsics=torch.tensor(np.stack([c.intrinsics for c in sequence.cameras]), dtype=torch.float32),
            cam_to_ego=torch.tensor(np.stack([c.cam_to_ego for c in sequence.cameras]), dtype=torch.float32),
            ego_poses=torch.from_numpy(sequence.poses[np.array(frames)]),  # [T, C, 4, 4]
            sample_id=sample_id,
        )
        if self.config.depth:
            sample.depth = torch.from_numpy(np.stack([
                np.stack([self._depth(name, c, f) for c, f in zip(sequence.cameras, row, strict=True)])
                for row in frames
            ]))  # [T, C, H, W]
        return sample

    def _image(self, sequence: str, camera: _Camera, frame: int) -> np.ndarray:
        path = odometry.image_path(self.config.root, sequence, camera.name, frame)
        rgb = read_rgb(path, grayscale=True)  # image_0/1 are gray: the gray value in all 3 channels
        if rgb.shape[:2] != camera.source_size:
            raise DataFormatError(path, f"image is {rgb.shape[:2]}, frame 0 of {camera.name} is {camera.source_size}")
        return camera.fit.image(rgb)

    def _depth(self, sequence: str, camera: _Camera, frame: int) -> np.ndarray:
        if not camera.depth:
            return np.zeros(self.config.image_size, dtype=np.float32)
        path = odometry.depth_path(self.config.depth_root, sequence, camera.name, frame)
        depth = read_depth_png(path)
        if depth.shape != camera.source_size:
            raise DataFormatError(path, f"depth map is {depth.shape}, the images of {camera.name} {camera.source_size}")
        return camera.fit.nearest(depth)


def build_kitti_odometry(config: KittiOdometryConfig) -> KittiOdometrySource:
    """Factory: index the benchmark once (fails early, naming any missing or malformed file)."""
    return KittiOdometrySource(config)


@hookimpl
def letsmap_datasets() -> list[PluginSpec]:
    return [
        spec(
            KittiOdometryConfig,
            build_kitti_odometry,
            "KITTI odometry benchmark: rectified stereo windows with cam0 poses, SGBM stereo depth for eval",
            provides=Provides(truth=("depth",)),
            capabilities={"cameras": list(odometry.CAMERAS)},
        )
    ]
