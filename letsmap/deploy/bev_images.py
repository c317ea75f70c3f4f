"""``letsmap infer`` on single images: a BEV map per image, as a palette PNG and a uint8 class array."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from letsmap.data.formats import images as image_files
from letsmap.data.formats.image_header import header_size
from letsmap.data.image_fit import FitMode, ImageFit
from letsmap.deploy.outputs import same_file
from letsmap.deploy.predictor import BevPredictor, TrainingCamera
from letsmap.engine.pictures import write_bev
from letsmap.engine.progress import notice
from letsmap.engine.run_folder import write_replacing

Intrinsics = tuple[float, float, float, float]  # fx, fy, cx, cy

DEFAULT_MAX_PIXELS = 50_000_000  # a 8K frame is 33 Mpx; far beyond any camera the model is trained on


def check_image_pixels(path: Path, size: tuple[int, int] | None, max_pixels: int) -> None:
    """Refuse an image of more than ``max_pixels`` (``size`` = (height, width); None: not known yet)."""
    if size is not None and size[0] * size[1] > max_pixels:
        height, width = size
        raise ValueError(
            f"{path}: {width} x {height} = {width * height:,} pixels is more than --max-pixels {max_pixels:,} "
            f"(decoding alone would take {3 * width * height / 2**30:.1f} GiB): resize the image or raise --max-pixels"
        )


def check_intrinsics(intrinsics: Intrinsics) -> None:
    """Refuse non-finite values and non-positive focal lengths: they would silently write a wrong map."""
    if not all(math.isfinite(v) for v in intrinsics) or min(intrinsics[:2]) <= 0:
        values = ",".join(map(str, intrinsics))
        raise ValueError(f"--intrinsics: expected finite fx,fy,cx,cy with fx, fy > 0, got {values}")


def fit_to_camera(
    rgb: np.ndarray, camera: TrainingCamera, intrinsics: Intrinsics | None, fit: FitMode
) -> tuple[np.ndarray, np.ndarray]:
    """An RGB frame ``[h, w, 3]`` uint8 -> the model's input ``[3, H, W]`` float32 and its intrinsics ``[3, 3]``.

    ``intrinsics`` (fx, fy, cx, cy) describe the given frame; without them the training camera's
    intrinsics are used, which assumes the frame comes from that camera at the training size.
    """
    plan = ImageFit.plan(rgb.shape[:2], (camera.height, camera.width), fit)
    if intrinsics is not None:
        fx, fy, cx, cy = intrinsics
        k = plan.intrinsics(np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=np.float64))
    else:
        k = camera.intrinsics
    image = np.ascontiguousarray(plan.image(rgb)).transpose(2, 0, 1).astype(np.float32) / 255.0
    return image, k


def upscale_notice(path: Path, size: tuple[int, int], camera: TrainingCamera) -> str | None:
    """A warning when an image ``size`` (height, width) is smaller than the training camera's on either axis:
    it is upscaled to the model's input, and the map comes from interpolated pixels."""
    height, width = size
    if height >= camera.height and width >= camera.width:
        return None
    return (
        f"warning: {path} is {width} x {height} px, smaller than the training camera's {camera.width} x "
        f"{camera.height}: it is upscaled, and the BEV map comes from interpolated pixels"
    )


def check_image_header(path: Path, max_pixels: int) -> None:
    """Refuse an image over ``max_pixels`` from its file header, before decoding (PNG and JPEG)."""
    check_image_pixels(path, header_size(path) if path.is_file() else None, max_pixels)


def decode_rgb(path: Path, max_pixels: int) -> np.ndarray:
    """The decoded ``[h, w, 3]`` uint8 RGB (``letsmap.data.formats.images.read_rgb``), checked against ``max_pixels``
    once more for formats whose header says nothing of the size."""
    rgb = image_files.read_rgb(path)
    check_image_pixels(path, rgb.shape[:2], max_pixels)
    return rgb


def read_rgb(path: Path, max_pixels: int = DEFAULT_MAX_PIXELS) -> np.ndarray:
    """An image file -> ``[h, w, 3]`` uint8 RGB, refused (naming the file) when it cannot be read or holds
    more than ``max_pixels``."""
    check_image_header(path, max_pixels)
    return decode_rgb(path, max_pixels)


def infer_images(
    predictor: BevPredictor,
    images: Sequence[Path],
    out: Path,
    intrinsics: Intrinsics | None = None,
    fit: FitMode = "cover_crop",
    max_pixels: int = DEFAULT_MAX_PIXELS,
) -> list[Path]:
    """BEV maps of single front images: ``<stem>_bev.png`` (KITTI-360 palette) and ``<stem>_bev.npy`` (uint8).

    Every image is checked against ``max_pixels`` before anything is decoded or written.
    """
    stems = [p.stem for p in images]
    if len(set(stems)) != len(stems):
        raise ValueError(f"input images must have distinct file names, got {stems}")
    for path in images:  # every image before any output
        check_image_header(path, max_pixels)
        for output in (out / f"{path.stem}_bev.npy", out / f"{path.stem}_bev.png"):
            if any(same_file(output, source) for source in images):
                raise ValueError(f"--out {out}: {output.name} would replace an input image; write to another folder")
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for path in images:
        rgb = decode_rgb(path, max_pixels)
        if (note := upscale_notice(path, rgb.shape[:2], predictor.camera)) is not None:
            notice(note)
        image, k = fit_to_camera(rgb, predictor.camera, intrinsics, fit)
        classes = predictor.bev_logits(image, k).argmax(0).astype(np.uint8)  # [R, C]
        array_path, picture_path = out / f"{path.stem}_bev.npy", out / f"{path.stem}_bev.png"
        write_replacing(array_path, lambda partial, classes=classes: np.save(partial, classes), keep_suffix=True)
        write_replacing(picture_path, lambda partial, classes=classes: write_bev(partial, classes), keep_suffix=True)
        written += [picture_path, array_path]
    return written
