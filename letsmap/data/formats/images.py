"""PNG/JPEG encodings of camera images, segment-index masks and KITTI depth maps (OpenCV).

Camera images are RGB uint8 ``[H, W, 3]`` in memory (OpenCV's BGR is converted at the file
boundary). Index masks are single-channel uint8/uint16 PNGs. KITTI depth PNGs are uint16 with
``depth_m = value / 256`` and 0 meaning "no measurement".
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from letsmap.data.formats.errors import DataFormatError, require_file
from letsmap.engine.run_folder import write_replacing

KITTI_DEPTH_SCALE = 256.0


def _write(path: Path, array: np.ndarray) -> None:
    """Encode ``array`` to a temporary file beside ``path`` (same suffix: OpenCV picks the format by it) and rename
    it into place, so a failure or a kill never leaves a truncated image at ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)

    def encode(partial: Path) -> None:
        if not cv2.imwrite(str(partial), array):
            raise DataFormatError(path, "OpenCV could not encode the image (unsupported extension or dtype?)")

    write_replacing(path, encode, keep_suffix=True)


def read_rgb(path: Path, grayscale: bool = False) -> np.ndarray:
    """RGB uint8 ``[H, W, 3]`` from a PNG/JPEG of 8-bit colour (RGBA loses its alpha); a corrupt file, or one of
    another kind, raises naming it. A grayscale file is refused unless ``grayscale`` says the camera is one (KITTI
    odometry's image_0/1): it comes back with its gray value in all three channels."""
    require_file(path, "an RGB camera image (PNG or JPEG)")
    stored = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if stored is None:
        raise DataFormatError(path, "corrupt or unreadable image file (OpenCV decoding failed)")
    channels = 1 if stored.ndim == 2 else stored.shape[2]
    if stored.dtype != np.uint8 or channels not in ((1, 3, 4) if grayscale else (3, 4)):
        raise DataFormatError(
            path, f"a {channels}-channel {stored.dtype} image: camera images are 8-bit colour (RGB, or RGBA whose "
            "alpha is dropped); a grayscale frame is not one of a colour camera's images"
        )
    code = {1: cv2.COLOR_GRAY2RGB, 3: cv2.COLOR_BGR2RGB, 4: cv2.COLOR_BGRA2RGB}[channels]
    return cv2.cvtColor(stored, code)


def write_rgb(path: Path, rgb: np.ndarray) -> None:
    """Write RGB uint8 ``[H, W, 3]`` (PNG is lossless, so read_rgb gives it back exactly)."""
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"write_rgb: expected uint8 [H, W, 3], got {rgb.dtype} {rgb.shape}")
    _write(path, cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))


def read_index_png(path: Path, expected: str) -> np.ndarray:
    """Single-channel integer mask ``[H, W]`` (uint8 or uint16 as stored)."""
    require_file(path, expected)
    mask = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if mask is None:
        raise DataFormatError(path, "corrupt or unreadable PNG (OpenCV decoding failed)")
    if mask.ndim != 2:
        raise DataFormatError(path, f"expected a single-channel index mask, got shape {mask.shape}")
    return mask


def write_index_png(path: Path, mask: np.ndarray) -> None:
    """Write an integer mask ``[H, W]`` as uint8 PNG when it fits, else uint16."""
    if mask.ndim != 2 or mask.min(initial=0) < 0 or mask.max(initial=0) > np.iinfo(np.uint16).max:
        raise ValueError(f"write_index_png: expected [H, W] values in 0..65535, got {mask.shape}")
    dtype = np.uint8 if mask.max(initial=0) <= 255 else np.uint16
    _write(path, mask.astype(dtype))


def read_depth_png(path: Path) -> np.ndarray:
    """Depth in metres float32 ``[H, W]`` from a KITTI uint16 depth PNG; 0 = invalid."""
    raw = read_index_png(path, "a KITTI depth PNG (uint16, metres * 256, 0 = invalid)")
    if raw.dtype != np.uint16:
        raise DataFormatError(path, f"KITTI depth PNGs are uint16, this one is {raw.dtype}")
    return raw.astype(np.float32) / KITTI_DEPTH_SCALE


def write_depth_png(path: Path, depth_m: np.ndarray) -> None:
    """Write depth in metres ``[H, W]`` as a KITTI depth PNG (rounded to 1/256 m, max ~256 m)."""
    scaled = np.round(np.nan_to_num(depth_m, nan=0.0) * KITTI_DEPTH_SCALE)
    if scaled.min(initial=0) < 0 or scaled.max(initial=0) > np.iinfo(np.uint16).max:
        raise ValueError("write_depth_png: depth must lie in [0, 255.99] m")
    _write(path, scaled.astype(np.uint16))
