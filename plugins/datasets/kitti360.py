"""KITTI-360 (raw images, calibration, poses) with the KITTI-360-BEV labels as temporal windows.

A window starting at frame f of a sequence takes, for camera c at timestep t, the posed frame at
position ``index(f) + timesteps[t] + camera_frame_offsets[c]`` (frames without a pose are skipped,
so offsets count posed frames; ``letsmap.data.window_frames``), and each image comes with the ego
pose of its own frame. Cameras: the rectified stereo pair image_00/01 and the fisheyes image_02/03
resampled into virtual pinhole views with the intrinsics of image_00 (the paper's "one
forward-facing perspective image from either fisheye camera"). The ego frame is KITTI-360's pose
(IMU) frame.
``side_cameras="pinhole"`` reads image_02/03 as rectified pinhole views (data_rect/ and
P_rect_02/03), the synthetic world's layout; ``depth`` adds its data_depth/ maps (read for
camera 0 and for the other cameras whose data_depth/<seq>/<camera>/ folder exists, 0 elsewhere).
Split: whole ``val_sequences``; in the other sequences optionally the windows whose first frame
lies in ``val_frames`` (training windows containing such a frame are dropped, see
``letsmap.data.frame_split``). BEV labels are cropped and placed as ``bev`` says (``BevRaster``:
SkyEye's 768 x 704 px crop at 0.0744 m/px in the paper recipes); ``augment`` applies to training windows.
Single labelled frames (``labelled_frames``, ``frame``: camera 0 only) are split the same way, as
windows of one frame. ``fv_window`` adds camera 0's own 2D semantics at every timestep
(``data_2d_semantics/train/<seq>/<camera>/semantic/``, label ids mapped to ``fv_window_classes``; void for a frame
without a PNG): the FV truth of SkyEye's pretraining, which supervises future frames.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field, model_validator

from letsmap.api import (
    AugmentConfig,
    BevSpec,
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

from .fisheye import resample, virtual_pinhole_maps, virtual_view_rotation
from .formats import (
    VOID,
    BevRaster,
    DataFormatError,
    FvClassSet,
    LabelMetadata,
    bev_lookup_of_categories,
    kitti360_layout,
    percentage_split_path,
    read_bev_label,
    read_cam_to_pose,
    read_depth_png,
    read_front_label,
    read_mei_yaml,
    read_metadata,
    read_perspective,
    read_poses,
    read_rgb,
    read_semantic_png,
    read_split,
    read_visibility,
    semantic_path,
    split_path,
)
from .formats.bev_release import metadata_path

log = logging.getLogger(__name__)

Kitti360Camera = Literal["image_00", "image_01", "image_02", "image_03"]


class Kitti360Config(BaseModel):
    """Where KITTI-360 and its BEV labels are, and how windows are cut and images fitted."""

    model_config = ConfigDict(extra="forbid")

    kind: Literal["kitti360"] = "kitti360"
    root: Path = Field(description="KITTI-360 root with data_2d_raw/, data_poses/, calibration/")
    bev_root: Path | None = Field(None, description="KITTI-360-BEV label root (metadata_ortho.bin, bev_msk/)")
    bev: BevRaster = Field(default_factory=lambda: BevRaster(resolution=0.0744),
                           description="label resolution and crop (SkyEye: 0.0744 m/px, crop [768, 704])")
    cameras: list[Kitti360Camera] = Field(
        default_factory=lambda: ["image_00", "image_02", "image_03"], min_length=1,
        description="camera 0 is the reference camera of the BEV map",
    )
    timesteps: list[int] = Field(default_factory=lambda: [0, 1, 2, 3], min_length=1)
    camera_frame_offsets: dict[Kitti360Camera, int] = Field(
        default_factory=dict, description="posed frames added to every timestep of that camera (e.g. image_02 = "
        "10: the side fisheyes 10 frames later, as BehindTheScenes); cameras not listed: 0; camera 0 must be 0",
    )
    image_size: tuple[int, int] = (448, 1344)
    fit: FitMode = "cover_crop"
    sequences: list[str] | None = Field(None, description="None: every folder of data_2d_raw/")
    val_sequences: list[str] = Field(default_factory=lambda: ["2013_05_28_drive_0010_sync"])
    val_frames: ValFrames | None = Field(
        None, description="[first, last] frames (inclusive) of each other sequence that are 'val'"
    )
    fisheye_rotation_deg: tuple[float, float] = Field(
        (0.0, -15.0), description="(yaw, pitch) of image_02's virtual view; image_03 mirrors the yaw"
    )
    side_cameras: Literal["fisheye", "pinhole"] = Field(
        "fisheye", description="image_02/03 as MEI fisheyes (data_rgb + yaml) or pinhole views (data_rect + P_rect)"
    )
    fv_masks: bool = Field(False, description="also return front_msk_seam FV masks (void where absent)")
    fv_classes: Literal["stored", "bev"] = Field(
        "stored", description="FV masks as stored (their 'cat' values) or mapped to the 8 BEV classes through "
        "metadata_front's category names (what the evaluation's ceilings read)",
    )
    fv_window: bool = Field(False, description="also return camera 0's data_2d_semantics classes at every timestep "
                            "(Sample.fv_window; void where a frame has no PNG): SkyEye's FV truth")
    fv_window_classes: FvClassSet = Field(
        "train_ids", description="data_2d_semantics label ids as the 19 train ids or SkyEye's 10 merged FV classes"
    )
    visibility: bool = Field(False, description="also return bev_msk/visibility/ (0 visible, 1 occluded, 2 outside "
                             "camera 0's frustum; written by the synthetic world, not part of the release)")
    depth: bool = Field(False, description="also return data_depth/ KITTI depth PNGs (synthetic world only); "
                        "cameras other than camera 0 without a depth folder get 0 (invalid)")
    augment: AugmentConfig = Field(default_factory=AugmentConfig, description="training-window augmentations")

    @model_validator(mode="after")
    def _reference_camera_not_offset(self) -> Kitti360Config:
        check_camera_offsets(self.cameras, self.camera_frame_offsets)
        return self


@dataclass(frozen=True)
class _Camera:
    """Everything needed to turn one decoded frame of a camera into model input."""

    name: str
    rectified: bool  # images in data_rect/ (pinhole) rather than data_rgb/ (fisheye)
    intrinsics: np.ndarray  # [3, 3] of the fitted / virtual view
    cam_to_ego: np.ndarray  # [4, 4]
    source_size: tuple[int, int]  # (H, W) of the files on disk
    fit: ImageFit | None  # perspective cameras
    maps: tuple[np.ndarray, np.ndarray] | None  # fisheye cameras: cv2.remap maps


def _load_cameras(config: Kitti360Config) -> list[_Camera]:
    perspective = read_perspective(kitti360_layout.perspective_path(config.root))
    cam_to_pose = read_cam_to_pose(kitti360_layout.cam_to_pose_path(config.root))
    for name in config.cameras:
        if name not in cam_to_pose:
            raise DataFormatError(kitti360_layout.cam_to_pose_path(config.root), f"no line for camera {name}")
    reference = perspective["image_00"]
    reference_size = (reference.size[1], reference.size[0])
    reference_fit = ImageFit.plan(reference_size, config.image_size, config.fit)
    view_intrinsics = reference_fit.intrinsics(reference.intrinsics)
    cameras = []
    for name in config.cameras:
        if name in kitti360_layout.PERSPECTIVE_CAMERAS or config.side_cameras == "pinhole":
            if name not in perspective:
                raise DataFormatError(kitti360_layout.perspective_path(config.root),
                                      f"no P_rect/R_rect/S_rect for {name} (side_cameras='pinhole' needs them)")
            camera = perspective[name]
            size = (camera.size[1], camera.size[0])
            fit = ImageFit.plan(size, config.image_size, config.fit)
            rect_to_raw = np.eye(4)
            rect_to_raw[:3, :3] = camera.rectification.T  # inv(R_rect)
            cameras.append(_Camera(name, True, fit.intrinsics(camera.intrinsics), cam_to_pose[name] @ rect_to_raw,
                                   size, fit, None))
        else:
            mei = read_mei_yaml(kitti360_layout.fisheye_yaml_path(config.root, name))
            yaw, pitch = config.fisheye_rotation_deg
            rotation = virtual_view_rotation(yaw if name == "image_02" else -yaw, pitch)
            virtual_to_raw = np.eye(4)
            virtual_to_raw[:3, :3] = rotation
            maps = virtual_pinhole_maps(mei, view_intrinsics, config.image_size, rotation)
            cameras.append(_Camera(name, False, view_intrinsics, cam_to_pose[name] @ virtual_to_raw,
                                   (mei.height, mei.width), None, maps))
    return cameras


def _frames_on_disk(root: Path, sequence: str, camera: _Camera) -> set[int]:
    folder = kitti360_layout.image_path(root, sequence, camera.name, 0, rectified=camera.rectified).parent
    require_dir(folder, f"the {camera.name} images of {sequence} as <%010d>.png")
    return {int(name[:-4]) for name in os.listdir(folder) if name.endswith(".png") and name[:-4].isdigit()}


class Kitti360Source(DatasetSource):
    """KITTI-360 windows; calibration, poses and label metadata are read once here."""

    def __init__(self, config: Kitti360Config) -> None:
        self.config = config
        self.augmentation = config.augment
        self.cameras = _load_cameras(config)
        if config.depth and not all(c.rectified for c in self.cameras):
            raise ValueError("kitti360: depth maps are only read for pinhole cameras (side_cameras='pinhole')")
        raw = require_dir(config.root / "data_2d_raw", "one folder per sequence, e.g. 2013_05_28_drive_0000_sync")
        sequences = config.sequences if config.sequences is not None else sorted(p.name for p in raw.iterdir()
                                                                                   if p.is_dir())
        self.poses: dict[str, dict[int, np.ndarray]] = {}
        self.frames: dict[str, list[int]] = {}  # posed frames in order
        self.position: dict[str, dict[int, int]] = {}
        self.window_ids: set[str] = set()  # ids of complete windows
        self.split = WindowSplit()
        self.frame_split = WindowSplit()  # every posed frame with a camera 0 image, as a window of one frame
        self.frame_ids: set[str] = set()
        self.depth_cameras: dict[str, set[str]] = {}  # sequence -> cameras whose depth is read
        self.fv_frames: dict[str, set[int]] = {}  # sequence -> frames with a data_2d_semantics PNG of camera 0
        if config.fv_window and not self.cameras[0].rectified:
            raise ValueError(f"kitti360: fv_window reads data_2d_semantics of a perspective camera 0, not "
                             f"{self.cameras[0].name} as a fisheye")
        self.offsets = window_offsets(config.timesteps, config.cameras, config.camera_frame_offsets)  # [T][C]
        for sequence in sequences:
            self._index_sequence(sequence)
        self.ortho = LabelMetadata(images={})
        self.front = LabelMetadata(images={})
        self.bev_shape: tuple[int, int] | None = None
        if config.bev_root is not None:
            self._index_labels(config.bev_root)

    def _index_sequence(self, sequence: str) -> None:
        poses = read_poses(kitti360_layout.poses_path(self.config.root, sequence))
        on_disk = [_frames_on_disk(self.config.root, sequence, c) for c in self.cameras]
        frames = sorted(poses)
        every_offset = [offset for row in self.offsets for offset in row]
        lowest, span = min(every_offset), max(every_offset)
        starts = range(max(0, -lowest), max(0, len(frames) - span))
        windows, incomplete = [], 0
        for index in starts:
            window = [[frames[index + offset] for offset in row] for row in self.offsets]  # [T][C]
            if all(frame in on_disk[c] for row in window for c, frame in enumerate(row)):
                every_frame = sorted({frame for row in window for frame in row})
                windows.append((kitti360_layout.sample_id_of(sequence, frames[index]), frames[index], every_frame))
            else:
                incomplete += 1
        dropped = self.split.add(windows, sequence in self.config.val_sequences, self.config.val_frames)
        singles = [(kitti360_layout.sample_id_of(sequence, f), f, [f]) for f in frames if f in on_disk[0]]
        self.frame_split.add(singles, sequence in self.config.val_sequences, self.config.val_frames)
        self.frame_ids.update(sample_id for sample_id, _, _ in singles)
        unposed = len(set.union(*on_disk) - set(poses))
        log.info(
            "kitti360 %s: %d posed frames -> %d windows; skipped: %d frames with images but no pose, "
            "%d windows missing an image, %d frames too close to the sequence ends, %d train windows containing a "
            "val_frames frame",
            sequence, len(frames), len(windows), unposed, incomplete, len(frames) - len(starts), dropped,
        )
        if incomplete:
            log.warning("kitti360 %s: %d windows dropped because an image file is missing", sequence, incomplete)
        gaps = sorted(f for f in set.union(*on_disk) if frames and frames[0] < f < frames[-1] and f not in poses)
        if gaps:  # inside the posed stretch: a window skips them, so its timesteps span more time than elsewhere
            log.warning(
                "kitti360 %s: %d frames between the first and last posed frame have images but no line in %s "
                "(e.g. frame %d); windows skip them, so offsets there span more time", sequence, len(gaps),
                kitti360_layout.poses_path(self.config.root, sequence), gaps[0],
            )
        self.poses[sequence] = poses
        self.frames[sequence] = frames
        self.position[sequence] = {frame: index for index, frame in enumerate(frames)}
        self.window_ids.update(sample_id for sample_id, _, _ in windows)
        if self.config.fv_window:
            self.fv_frames[sequence] = self._fv_frames_on_disk(sequence)
        if self.config.depth:  # camera 0's maps are required (a missing file fails when read), others optional
            root = self.config.root
            self.depth_cameras[sequence] = {
                c.name for i, c in enumerate(self.cameras)
                if i == 0 or kitti360_layout.depth_path(root, sequence, c.name, 0).parent.is_dir()
            }

    def _fv_frames_on_disk(self, sequence: str) -> set[int]:
        """Frames of ``sequence`` with a 2D semantics PNG of camera 0 (KITTI-360 labels a subset of them)."""
        folder = semantic_path(self.config.root, sequence, self.cameras[0].name, 0).parent
        if not folder.is_dir():
            log.warning("kitti360 %s: no %s: fv_window is void in every window", sequence, folder)
            return set()
        return {int(name[:-4]) for name in os.listdir(folder) if name.endswith(".png") and name[:-4].isdigit()}

    def _index_labels(self, bev_root: Path) -> None:
        self.ortho = read_metadata(bev_root, "ortho")
        if not self.ortho.images:
            raise DataFormatError(metadata_path(bev_root, "ortho"), "its 'images' list is empty")
        first = next(iter(self.ortho.images.values()))
        self.bev_shape = self.config.bev.shape(tuple(first["size"]), metadata_path(bev_root, "ortho"))
        if self.config.fv_masks:
            self.front = read_metadata(bev_root, "front")
            self.fv_lookup = bev_lookup_of_categories(list(self.front.meta.get("categories", [])))
        unusable = len(set(self.ortho.images) - self.window_ids)
        if unusable:
            log.info("kitti360: %d of %d BEV labels have no complete window here (not used)",
                     unusable, len(self.ortho.images))

    def ids(self, split: str) -> list[str]:
        return self.split.ids(split, "kitti360")

    def labelled_ids(self, split: str) -> list[str]:
        return [i for i in self.ids(split) if i in self.ortho.images]

    def labelled_frames(self, split: str) -> list[str]:
        return [i for i in self.frame_split.ids(split, "kitti360") if i in self.ortho.images]

    def group(self, sample_id: str) -> str:
        return kitti360_layout.sequence_of(sample_id)[0]

    def fixed_split(self, name: str) -> list[str]:
        if self.config.bev_root is None:
            raise ValueError("kitti360: fixed splits live in the label release; set bev_root")
        percentage = name.removeprefix("train_")
        if percentage != name and percentage.replace(".", "", 1).isdigit():
            return read_split(percentage_split_path(self.config.bev_root, float(percentage)))
        return read_split(split_path(self.config.bev_root, name))

    def _frames_of_window(self, sample_id: str) -> tuple[str, list[list[int]]]:
        """The sequence and the ``[T][C]`` frame of every image of the window at ``sample_id``."""
        sequence, frame = kitti360_layout.sequence_of(sample_id)
        index = self.position.get(sequence, {}).get(frame)
        if index is None or sample_id not in self.window_ids:
            raise KeyError(f"kitti360: {sample_id} is not the start of a complete window (pose/images missing?)")
        return sequence, [[self.frames[sequence][index + offset] for offset in row] for row in self.offsets]

    def _image(self, camera: _Camera, sequence: str, frame: int) -> np.ndarray:
        path = kitti360_layout.image_path(self.config.root, sequence, camera.name, frame, rectified=camera.rectified)
        rgb = read_rgb(path)
        if rgb.shape[:2] != camera.source_size:
            raise DataFormatError(path, f"image is {rgb.shape[:2]}, calibration says {camera.source_size} (H, W)")
        return camera.fit.image(rgb) if camera.fit is not None else resample(rgb, camera.maps)

    def window(self, sample_id: str) -> Sample:
        sequence, frames = self._frames_of_window(sample_id)
        return self._sample(sample_id, sequence, self.cameras, frames)

    def unlabelled_window(self, sample_id: str) -> Sample:
        sequence, frames = self._frames_of_window(sample_id)
        return self._sample(sample_id, sequence, self.cameras, frames, truth=False)

    def frame(self, sample_id: str) -> Sample:
        if sample_id not in self.frame_ids:
            raise KeyError(f"kitti360: {sample_id} is not a posed frame with a {self.cameras[0].name} image")
        sequence, frame = kitti360_layout.sequence_of(sample_id)
        return self._sample(sample_id, sequence, self.cameras[:1], [[frame]])

    def _sample(
        self, sample_id: str, sequence: str, cameras: list[_Camera], frames: list[list[int]], truth: bool = True
    ) -> Sample:
        """The images ``frames [T][C]`` of ``cameras`` with their poses and (``truth``) the labels and depth."""
        images = np.stack([np.stack([self._image(c, sequence, f) for c, f in zip(cameras, row, strict=True)])
                           for row in frames])
        sample = Sample(
            images=torch.from_numpy(images).permute(0, 1, 4, 2, 3).float().div_(255),  # [T, C, 3, H, W]
            intrinsics=torch.tensor(np.stack([c.intrinsics for c in cameras]), dtype=torch.float32),
            cam_to_ego=torch.tensor(np.stack([c.cam_to_ego for c in cameras]), dtype=torch.float32),
            ego_poses=torch.tensor(np.array([[self.poses[sequence][f] for f in row] for row in frames]),
                                   dtype=torch.float64),  # [T, C, 4, 4]
            sample_id=sample_id,
        )
        if not truth:
            return sample
        if self.config.bev_root is not None:
            sample.bev = torch.from_numpy(self._bev(sample_id))
        if self.config.fv_masks:
            sample.fv_semantics = torch.from_numpy(self._fv(sample_id, len(cameras)))
        if self.config.fv_window:
            sample.fv_window = torch.from_numpy(np.stack([self._fv_of_frame(sequence, row[0]) for row in frames]))
        if self.config.visibility:
            visibility = read_visibility(self.config.bev_root, sample_id, self.config.bev.crop)
            sample.bev_visibility = torch.from_numpy(visibility)
        if self.config.depth:
            sample.depth = torch.from_numpy(np.stack([
                np.stack([self._depth(c, sequence, f) for c, f in zip(cameras, row, strict=True)])
                for row in frames
            ]))  # [T, C, H, W]
        return sample

    def _depth(self, camera: _Camera, sequence: str, frame: int) -> np.ndarray:
        if camera.name not in self.depth_cameras[sequence]:
            return np.zeros(self.config.image_size, dtype=np.float32)
        path = kitti360_layout.depth_path(self.config.root, sequence, camera.name, frame)
        depth = read_depth_png(path)
        if depth.shape != camera.source_size:
            raise DataFormatError(path, f"depth map is {depth.shape}, calibration says {camera.source_size} (H, W)")
        return camera.fit.nearest(depth)

    def _bev(self, sample_id: str) -> np.ndarray:
        """``[rows, cols]`` int64 classes; all void for a window without a label (counted in labelled_ids)."""
        record = self.ortho.images.get(sample_id)
        if record is None:
            return np.full(self.bev_shape, VOID, dtype=np.int64)
        bev = read_bev_label(self.config.bev_root, record, self.config.bev.crop)
        if bev.shape != self.bev_shape:
            raise DataFormatError(self.config.bev_root / "metadata_ortho.bin",
                                  f"{sample_id}: BEV label {bev.shape} differs from the first label {self.bev_shape}")
        return bev

    def bev_extent(self) -> BevSpec | None:
        return None if self.bev_shape is None else self.config.bev.spec(self.bev_shape)

    def _fv_of_frame(self, sequence: str, frame: int) -> np.ndarray:
        """``[H, W]`` uint8 classes of camera 0 at ``frame`` from its data_2d_semantics PNG; void without one."""
        camera = self.cameras[0]
        if frame not in self.fv_frames[sequence]:
            return np.full(self.config.image_size, VOID, dtype=np.uint8)
        path = semantic_path(self.config.root, sequence, camera.name, frame)
        classes = read_semantic_png(path, self.config.fv_window_classes)
        if classes.shape != camera.source_size:
            raise DataFormatError(path, f"semantics are {classes.shape}, calibration says {camera.source_size} (H, W)")
        return camera.fit.nearest(classes.astype(np.uint8))

    def _fv(self, sample_id: str, cameras: int) -> np.ndarray:
        """``[C, H, W]`` int64 FV classes of the reference camera (image_00 masks); void elsewhere."""
        height, width = self.config.image_size
        masks = np.full((cameras, height, width), VOID, dtype=np.int64)
        record = self.front.images.get(sample_id)
        if record is not None and self.cameras[0].name == "image_00":
            classes = read_front_label(self.config.bev_root, record)
            if self.config.fv_classes == "bev":
                classes = self.fv_lookup[classes.clip(0, 255).astype(np.uint8)].astype(np.int64)
            masks[0] = self.cameras[0].fit.nearest(classes)
        return masks


def build_kitti360(config: Kitti360Config) -> Kitti360Source:
    """Factory: index the dataset once (fails early, naming any missing path)."""
    return Kitti360Source(config)


@hookimpl
def letsmap_datasets() -> list[PluginSpec]:
    return [
        spec(
            Kitti360Config,
            build_kitti360,
            "KITTI-360 raw + KITTI-360-BEV labels: stereo and virtual-pinhole fisheye windows",
            provides=Provides(truth=("bev", "fv_window")),
            capabilities={"cameras": ["image_00", "image_01", "image_02", "image_03"]},
        )
    ]
