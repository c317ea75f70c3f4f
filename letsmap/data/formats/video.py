"""Video files through OpenCV: ``VideoFile`` writes RGB frames (MP4, codec mp4v), ``read_video`` reads them back."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

import cv2
import numpy as np

from letsmap.data.formats.errors import DataFormatError
from letsmap.engine.run_folder import temporary_path

VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv")
FOURCC = "mp4v"


@dataclass(frozen=True)
class VideoInfo:
    frames: int
    fps: float
    size: tuple[int, int]  # (rows, columns)


def video_info(path: Path) -> VideoInfo:
    """Frame count, rate and size as the container reports them; DataFormatError if OpenCV reads nothing."""
    capture = cv2.VideoCapture(str(path))
    try:
        info = VideoInfo(
            int(capture.get(cv2.CAP_PROP_FRAME_COUNT)),
            float(capture.get(cv2.CAP_PROP_FPS)),
            (int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT)), int(capture.get(cv2.CAP_PROP_FRAME_WIDTH))),
        )
    finally:
        capture.release()
    if info.frames <= 0:
        raise DataFormatError(path, "OpenCV reads no frames from this video")
    return info


def read_video(path: Path) -> Iterator[np.ndarray]:
    """Every frame as RGB ``[H, W, 3]`` uint8, in order."""
    capture = cv2.VideoCapture(str(path))
    try:
        while True:
            ok, bgr = capture.read()
            if not ok:
                return
            yield cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    finally:
        capture.release()


class VideoFile:
    """Writes RGB frames ``[H, W, 3]`` uint8 of one size (that of the first frame) to ``path``.

    The frames go to a temporary file beside ``path``, renamed over it when the block ends without an
    error and deleted when it ends with one: a failure never leaves half a video, nor touches ``path``.
    """

    def __init__(self, path: Path, fps: float) -> None:
        self.path, self.fps = path, fps
        self._partial = temporary_path(path, keep_suffix=True)
        self.frames = 0
        self.size: tuple[int, int] | None = None
        self._writer: cv2.VideoWriter | None = None

    def __enter__(self) -> VideoFile:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, error: BaseException | None, trace: TracebackType | None
    ) -> None:
        if self._writer is None:
            return
        self._writer.release()
        if error is None:
            self._partial.replace(self.path)
        else:
            self._partial.unlink(missing_ok=True)

    def write(self, rgb: np.ndarray) -> None:
        if self._writer is None:
            self.size = rgb.shape[:2]
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fourcc = cv2.VideoWriter_fourcc(*FOURCC)
            self._writer = cv2.VideoWriter(str(self._partial), fourcc, self.fps, (self.size[1], self.size[0]))
            if not self._writer.isOpened():
                raise DataFormatError(self.path, f"OpenCV cannot write this video (codec {FOURCC})")
        if rgb.shape[:2] != self.size:
            raise ValueError(f"{self.path}: frame {self.frames} is {rgb.shape[:2]}, the video is {self.size}")
        self._writer.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        self.frames += 1
