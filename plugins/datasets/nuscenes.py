"""nuScenes camera windows (keyframes, optionally sweeps) with PanopticBEV-release BEV labels.

Ids are sample tokens of the t0 keyframe. A window follows ``sample.next`` (keyframes, 2 Hz)
or, with ``sweeps``, camera 0's ``sample_data.next`` (every frame, ~12 Hz; camera i > 0
takes the frame of its own chain at the same step), ``camera_frame_offsets[c]`` steps further for
camera c (``letsmap.data.window_frames``). Each image comes with the ``ego_pose``
record of its own ``sample_data`` (so the milliseconds between the cameras' exposures are in the
poses); ``cam_to_ego`` is each camera's ``calibrated_sensor`` (the paper uses CAM_FRONT only).
BEV labels come from the release root in the KITTI-360-BEV shape, keyed by sample token,
cropped and placed as ``bev`` says (PanopticBEV: 896 x 768 px at 26 / 336 m/px).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field, model_validator

from letsmap.api import (
    AugmentConfig,
    BevSpec,
    DataFormatError,
    DatasetSource,
    FitMode,
    ImageFit,
    PluginSpec,
    Provides,
    Sample,
    check_camera_offsets,
    hookimpl,
    spec,
    window_offsets,
)

from .formats import (
    VOID,
    BevRaster,
    LabelMetadata,
    pose_matrix,
    read_bev_label,
    read_metadata,
    read_rgb,
    read_split,
)
from .formats import split_path as release_split_path
from .formats.bev_release import metadata_path
from .formats.nuscenes_tables import check_pose_records, read_table

log = logging.getLogger(__name__)


class NuScenesConfig(BaseModel):
    """Where nuScenes and its BEV labels are, and how windows are cut and images fitted."""

    model_config = ConfigDict(extra="forbid")

    kind: Literal["nuscenes"] = "nuscenes"
    root: Path = Field(description="nuScenes root with samples/, sweeps/ and the table folder")
    version: str = "v1.0-trainval"
    bev_root: Path | None = Field(None, description="PanopticBEV nuScenes label root (metadata_ortho.bin, bev_msk/)")
    bev: BevRaster = Field(default_factory=lambda: BevRaster(resolution=26 / 336),
                           description="label resolution and crop (PanopticBEV: 26/336 m/px, crop [896, 768])")
    cameras: list[str] = Field(default_factory=lambda: ["CAM_FRONT"], min_length=1)
    timesteps: list[int] = Field(default_factory=lambda: [0, 1, 2, 3], min_length=1)
    camera_frame_offsets: dict[str, int] = Field(
        default_factory=dict, description="steps added to every timestep of that camera; cameras not read are "
        "ignored (a recipe extending a KITTI-360 one inherits its names); camera 0 must be 0",
    )
    sweeps: bool = Field(False, description="step through every camera frame instead of keyframes only")
    image_size: tuple[int, int] = (448, 896)
    fit: FitMode = "cover_crop"
    val_scenes: list[str] = Field(default_factory=list, description="scene names of the val split (PON split)")
    augment: AugmentConfig = Field(default_factory=AugmentConfig, description="training-window augmentations")

    @model_validator(mode="after")
    def _reference_camera_not_offset(self) -> NuScenesConfig:
        check_camera_offsets(self.cameras, self.camera_frame_offsets)
        return self


class NuScenesSource(DatasetSource):
    """nuScenes windows; the tables are read once and reduced to the configured cameras."""

    def __init__(self, config: NuScenesConfig) -> None:
        self.offsets = window_offsets(config.timesteps, config.cameras, config.camera_frame_offsets)  # [T][C]
        if any(offset < 0 for row in self.offsets for offset in row):
            raise ValueError("nuscenes: timesteps and camera_frame_offsets must be >= 0 (windows follow 'next' links)")
        self.config = config
        self.augmentation = config.augment
        tables = {name: read_table(config.root, config.version, name)
                  for name in ("scene", "sample", "sample_data", "calibrated_sensor", "ego_pose", "sensor")}
        for name in ("calibrated_sensor", "ego_pose"):
            check_pose_records(config.root, config.version, name, tables[name])
        channel_of_sensor = {t: r["channel"] for t, r in tables["sensor"].items()}
        self.calibration = tables["calibrated_sensor"]
        self.ego_pose = tables["ego_pose"]
        self.scene_name = {t: r["name"] for t, r in tables["scene"].items()}
        self.samples = tables["sample"]
        wanted = set(config.cameras)
        self.frames: dict[str, dict[str, Any]] = {}  # sample_data token -> record (configured cameras)
        self.keyframe: dict[tuple[str, str], str] = {}  # (sample token, channel) -> sample_data token
        for token, record in tables["sample_data"].items():
            channel = channel_of_sensor[self.calibration[record["calibrated_sensor_token"]]["sensor_token"]]
            if channel in wanted:
                self.frames[token] = record
                if record["is_key_frame"]:
                    self.keyframe[(record["sample_token"], channel)] = token
        self.windows: list[str] = []
        dropped = 0
        for sample_token in self.samples:
            if self._window_frames(sample_token) is None:
                dropped += 1
            else:
                self.windows.append(sample_token)
        log.info("nuscenes: %d samples -> %d windows; %d dropped (window runs past the scene end or a "
                 "configured camera has no frame)", len(self.samples), len(self.windows), dropped)
        self.ortho = LabelMetadata(images={})
        self.bev_shape: tuple[int, int] | None = None
        if config.bev_root is not None:
            self.ortho = read_metadata(config.bev_root, "ortho")
            if not self.ortho.images:
                raise DataFormatError(metadata_path(config.bev_root, "ortho"), "its 'images' list is empty")
            stored_size = tuple(next(iter(self.ortho.images.values()))["size"])
            self.bev_shape = config.bev.shape(stored_size, metadata_path(config.bev_root, "ortho"))

    def _next(self, table: dict[str, dict[str, Any]], token: str, steps: int) -> str | None:
        for _ in range(steps):
            token = table[token].get("next", "")
            if not token or token not in table:
                return None
        return token

    def _window_frames(self, sample_token: str) -> list[list[str]] | None:
        """sample_data tokens ``[T][C]`` of the window, or None if it is incomplete."""
        starts = [self.keyframe.get((sample_token, c)) for c in self.config.cameras]
        if None in starts:
            return None
        window = []
        for row in self.offsets:
            if self.config.sweeps:
                step = [self._next(self.frames, s, offset) for s, offset in zip(starts, row, strict=True)]
            else:
                later = [self._next(self.samples, sample_token, offset) for offset in row]
                step = [self.keyframe.get((sample, c)) if sample else None
                        for sample, c in zip(later, self.config.cameras, strict=True)]
            if None in step:
                return None
            window.append(step)
        return window

    def _of_split(self, tokens: list[str], split: str) -> list[str]:
        """The sample tokens of ``tokens`` whose scene is in ``split`` ('val': val_scenes, 'train': the rest)."""
        if split not in ("train", "val"):
            raise ValueError(f"nuscenes: unknown split {split!r}; expected 'train' or 'val'")
        if split == "val" and not self.config.val_scenes:
            raise ValueError("nuscenes: no val scenes configured; set val_scenes (the PON val split names)")
        val = set(self.config.val_scenes)
        return [t for t in tokens if (self.group(t) in val) == (split == "val")]

    def ids(self, split: str) -> list[str]:
        return self._of_split(self.windows, split)

    def labelled_ids(self, split: str) -> list[str]:
        return [t for t in self.ids(split) if t in self.ortho.images]

    def labelled_frames(self, split: str) -> list[str]:
        camera = self.config.cameras[0]
        labelled = [t for t in self.samples if t in self.ortho.images and (t, camera) in self.keyframe]
        return self._of_split(labelled, split)

    def frame(self, sample_id: str) -> Sample:
        token = self.keyframe.get((sample_id, self.config.cameras[0]))
        if token is None:
            raise KeyError(f"nuscenes: sample {sample_id} has no {self.config.cameras[0]} keyframe")
        return self._sample(sample_id, [[token]])

    def group(self, sample_id: str) -> str:
        return self.scene_name[self.samples[sample_id]["scene_token"]]

    def fixed_split(self, name: str) -> list[str]:
        if self.config.bev_root is None:
            raise ValueError("nuscenes: fixed splits live in the label release; set bev_root")
        return read_split(release_split_path(self.config.bev_root, name))

    def window(self, sample_id: str) -> Sample:
        return self._sample(sample_id, self._complete_window(sample_id))

    def unlabelled_window(self, sample_id: str) -> Sample:
        return self._sample(sample_id, self._complete_window(sample_id), truth=False)

    def _complete_window(self, sample_id: str) -> list[list[str]]:
        """The sample_data tokens ``[T][C]`` of the window starting at ``sample_id``."""
        frames = self._window_frames(sample_id) if sample_id in self.samples else None
        if frames is None:
            raise KeyError(f"nuscenes: {sample_id} is not the start of a complete window")
        return frames

    def _sample(self, sample_id: str, frames: list[list[str]], truth: bool = True) -> Sample:
        """Images of the sample_data tokens ``frames [T][C]`` with their poses, and (``truth``) the BEV label of
        ``sample_id``."""
        fits = []
        images = []  # [T][C] fitted RGB
        for step in frames:
            row = []
            for c, token in enumerate(step):
                record = self.frames[token]
                path = self.config.root / record["filename"]
                rgb = read_rgb(path)
                if c >= len(fits):
                    fits.append(ImageFit.plan(rgb.shape[:2], self.config.image_size, self.config.fit))
                elif rgb.shape[:2] != fits[c].source:
                    raise DataFormatError(path, f"image is {rgb.shape[:2]}, earlier frames were {fits[c].source}")
                row.append(fits[c].image(rgb))
            images.append(np.stack(row))
        first = [self.frames[token] for token in frames[0]]
        calibrations = [self.calibration[r["calibrated_sensor_token"]] for r in first]
        intrinsics = [
            fit.intrinsics(np.array(cal["camera_intrinsic"])) for fit, cal in zip(fits, calibrations, strict=True)
        ]
        sample = Sample(
            images=torch.from_numpy(np.stack(images)).permute(0, 1, 4, 2, 3).float().div_(255),
            intrinsics=torch.tensor(np.stack(intrinsics), dtype=torch.float32),
            cam_to_ego=torch.tensor(np.stack([pose_matrix(cal) for cal in calibrations]), dtype=torch.float32),
            ego_poses=torch.tensor(np.array([
                [pose_matrix(self.ego_pose[self.frames[token]["ego_pose_token"]]) for token in step] for step in frames
            ]), dtype=torch.float64),  # [T, C, 4, 4]
            sample_id=sample_id,
        )
        if truth and self.config.bev_root is not None:
            record = self.ortho.images.get(sample_id)
            bev = read_bev_label(self.config.bev_root, record, self.config.bev.crop) if record else None
            if bev is None:
                bev = np.full(self.bev_shape, VOID)
            elif bev.shape != self.bev_shape:
                raise DataFormatError(
                    metadata_path(self.config.bev_root, "ortho"),
                    f"{sample_id}: BEV label {bev.shape} differs from the first label {self.bev_shape}",
                )
            sample.bev = torch.from_numpy(bev.astype(np.int64))
        return sample

    def bev_extent(self) -> BevSpec | None:
        return None if self.bev_shape is None else self.config.bev.spec(self.bev_shape)


def build_nuscenes(config: NuScenesConfig) -> NuScenesSource:
    """Factory: read the tables once (fails early, naming any missing path)."""
    return NuScenesSource(config)


@hookimpl
def letsmap_datasets() -> list[PluginSpec]:
    return [
        spec(
            NuScenesConfig,
            build_nuscenes,
            "nuScenes camera windows through prev/next with PanopticBEV-release BEV labels",
            provides=Provides(truth=("bev",)),
            capabilities={"cameras": ["CAM_FRONT", "CAM_FRONT_LEFT", "CAM_FRONT_RIGHT", "CAM_BACK",
                                      "CAM_BACK_LEFT", "CAM_BACK_RIGHT"]},
        )
    ]
