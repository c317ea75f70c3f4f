"""``letsmap infer CLIP --out drive.mp4``: a side-by-side video of a drive, frame by frame.

Each frame is ``input | depth | BEV map | legend`` under a strip of titles: the input fitted to
the training camera, the rendered depth on the field's fixed [near, far] scale (black with a note
when the runtime has no depth, e.g. an ONNX model), the BEV map in the KITTI-360 palette
(forward up) and the class legend. Every panel is ``PANEL_HEIGHT`` pixels high; the frame size
is ``video_frame_size(...)``: ``TITLE_HEIGHT + PANEL_HEIGHT`` rows and ``2 * image + BEV +
LEGEND_WIDTH`` columns (image and BEV panels keep their aspect ratio, widths rounded to even).
The clip is a video file OpenCV reads or a folder of frame images (sorted by name).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from letsmap.data.formats.errors import DataFormatError
from letsmap.data.formats.video import VIDEO_SUFFIXES, VideoFile, read_video, video_info
from letsmap.data.image_fit import FitMode
from letsmap.deploy.bev_images import (
    DEFAULT_MAX_PIXELS,
    Intrinsics,
    check_image_header,
    check_image_pixels,
    fit_to_camera,
    read_rgb,
    upscale_notice,
)
from letsmap.deploy.predictor import BevPredictor
from letsmap.engine.metrics import DepthRange
from letsmap.engine.pictures import FONT, TEXT, TITLE_HEIGHT, depth_colours, titled
from letsmap.engine.progress import notice
from letsmap.palette import BEV_CLASSES, BEV_PALETTE, colourise_bev

FRAME_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")
PANEL_HEIGHT = 256
LEGEND_WIDTH = 120
FOLDER_FPS = 10.0  # frame rate of a clip given as a folder of frames


@dataclass(frozen=True)
class Clip:
    """Frames of a drive: a video file or a folder of frame images, how many and at what rate."""

    source: Path
    count: int
    fps: float
    max_pixels: int = DEFAULT_MAX_PIXELS

    def frames(self) -> Iterator[np.ndarray]:
        """RGB ``[h, w, 3]`` uint8 frames in order (frame files over ``max_pixels`` refused naming them)."""
        if self.source.is_dir():
            return (read_rgb(path, self.max_pixels) for path in frame_files(self.source))
        return read_video(self.source)


def frame_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in FRAME_SUFFIXES)


def open_clip(source: Path, max_pixels: int = DEFAULT_MAX_PIXELS) -> Clip:
    """A video file or a folder of frames; a ValueError naming it when there is nothing to read, or (before any
    frame is decoded) when its frames hold more than ``max_pixels``: the video's size, every frame file's header."""
    if source.is_dir():
        files = frame_files(source)
        if not files:
            raise ValueError(f"{source}: no frames ({', '.join(FRAME_SUFFIXES)}) in this folder")
        for path in files:
            check_image_header(path, max_pixels)
        return Clip(source, len(files), FOLDER_FPS, max_pixels)
    if source.suffix.lower() not in VIDEO_SUFFIXES or not source.is_file():
        raise ValueError(f"{source}: not a video file ({', '.join(VIDEO_SUFFIXES)}) nor a folder of frames")
    try:
        info = video_info(source)
    except DataFormatError as error:
        raise ValueError(str(error)) from None
    check_image_pixels(source, info.size, max_pixels)
    return Clip(source, info.frames, info.fps if info.fps > 0 else FOLDER_FPS, max_pixels)


def even(value: float) -> int:
    """The nearest even integer >= 2 (video encoders want even frame sides)."""
    return max(2, 2 * round(value / 2))


def panel_width(shape: tuple[int, int]) -> int:
    """Width of a panel of ``shape`` (rows, columns) scaled to ``PANEL_HEIGHT`` rows."""
    return even(PANEL_HEIGHT * shape[1] / shape[0])


def video_frame_size(image_size: tuple[int, int], bev_size: tuple[int, int]) -> tuple[int, int]:
    """(rows, columns) of every video frame for the model's image (H, W) and BEV (R, C) sizes."""
    return TITLE_HEIGHT + PANEL_HEIGHT, 2 * panel_width(image_size) + panel_width(bev_size) + LEGEND_WIDTH


def scaled(rgb: np.ndarray, interpolation: int) -> np.ndarray:
    return cv2.resize(rgb, (panel_width(rgb.shape[:2]), PANEL_HEIGHT), interpolation=interpolation)


def depth_panel(depth: np.ndarray | None, depth_range: DepthRange | None, size: tuple[int, int]) -> np.ndarray:
    """Depth ``[H, W]`` on the fixed scale (near bright), or a black panel saying there is none."""
    if depth is None or depth_range is None:
        panel = np.zeros((PANEL_HEIGHT, panel_width(size), 3), dtype=np.uint8)
        cv2.putText(panel, "no depth output", (6, PANEL_HEIGHT // 2), FONT, 0.45, TEXT, 1, cv2.LINE_AA)
        return panel
    rgb = np.zeros((*depth.shape, 3), dtype=np.uint8)
    known = depth > 0
    rgb[known] = depth_colours(depth[known], depth_range)
    return scaled(rgb, cv2.INTER_LINEAR)


def legend() -> np.ndarray:
    """The KITTI-360 palette's classes as swatches with names, ``[PANEL_HEIGHT, LEGEND_WIDTH, 3]``."""
    panel = np.zeros((PANEL_HEIGHT, LEGEND_WIDTH, 3), dtype=np.uint8)
    pitch = PANEL_HEIGHT // (len(BEV_CLASSES) + 1)
    for index, (name, colour) in enumerate(zip(BEV_CLASSES, BEV_PALETTE, strict=True)):
        top = pitch // 2 + index * pitch
        cv2.rectangle(panel, (6, top), (22, top + 12), tuple(int(c) for c in colour), thickness=-1)
        cv2.rectangle(panel, (6, top), (22, top + 12), (255, 255, 255), thickness=1)
        cv2.putText(panel, name, (28, top + 11), FONT, 0.4, TEXT, 1, cv2.LINE_AA)
    return panel


def compose_frame(
    image: np.ndarray, depth: np.ndarray | None, depth_range: DepthRange | None, classes: np.ndarray
) -> np.ndarray:
    """``image [H, W, 3]`` uint8, ``depth [H, W]`` (or None), BEV ``classes [R, C]`` -> one RGB video frame."""
    near_far = f" {depth_range[0]:g}-{depth_range[1]:g} m" if depth is not None and depth_range else ""
    panels = [
        titled(scaled(image, cv2.INTER_AREA), "input"),
        titled(depth_panel(depth, depth_range, image.shape[:2]), f"depth{near_far}"),
        titled(scaled(colourise_bev(classes), cv2.INTER_NEAREST), "BEV map"),
        titled(legend(), "classes"),
    ]
    return np.concatenate(panels, axis=1)


@dataclass(frozen=True)
class VideoReport:
    path: Path
    frames: int
    size: tuple[int, int]  # (rows, columns) of every frame


def write_bev_video(
    predictor: BevPredictor,
    source: Path,
    out: Path,
    intrinsics: Intrinsics | None = None,
    fit: FitMode = "cover_crop",
    show_progress: bool = True,
    max_pixels: int = DEFAULT_MAX_PIXELS,
) -> VideoReport:
    """Predict every frame of ``source`` and write the side-by-side video ``out`` (see the module docstring)."""
    clip = open_clip(source, max_pixels)
    progress = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                        TimeRemainingColumn(), console=Console(stderr=True), disable=not show_progress)  # fmt: skip
    with progress, VideoFile(out, clip.fps) as video:
        task = progress.add_task(f"BEV video {out.name}", total=clip.count)
        for index, rgb in enumerate(clip.frames()):
            if index == 0 and (note := upscale_notice(source, rgb.shape[:2], predictor.camera)) is not None:
                notice(note)
            image, k = fit_to_camera(rgb, predictor.camera, intrinsics, fit)
            logits, depth = predictor.bev_and_depth(image, k)
            fitted = (image.transpose(1, 2, 0) * 255.0 + 0.5).astype(np.uint8)  # [H, W, 3]
            video.write(compose_frame(fitted, depth, predictor.depth_range, logits.argmax(0)))
            progress.advance(task)
    return VideoReport(out, video.frames, video.size or (0, 0))
