"""``letsmap infer`` on single images: a BEV map per image, as a palette PNG and a uint8 class array."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from letsmap.data.image_fit import FitMode, ImageFit
from letsmap.deploy.predictor import BevPredictor, TrainingCamera
from letsmap.engine.pictures import write_bev

Intrinsics = tuple[float, float, float, float]  # fx, fy, cx, cy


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


def read_rgb(path: Path) -> np.ndarray:
    """An image file -> ``[h, w, 3]`` uint8 RGB; a ValueError naming the file when it cannot be read."""
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError(f"{path}: cannot read this image")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def infer_images(
    predictor: BevPredictor,
    images: Sequence[Path],
    out: Path,
    intrinsics: Intrinsics | None = None,
    fit: FitMode = "cover_crop",
) -> list[Path]:
    """BEV maps of single front images: ``<stem>_bev.png`` (KITTI-360 palette) and ``<stem>_bev.npy`` (uint8)."""
    stems = [p.stem for p in images]
    if len(set(stems)) != len(stems):
        raise ValueError(f"input images must have distinct file names, got {stems}")
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for path in images:
        image, k = fit_to_camera(read_rgb(path), predictor.camera, intrinsics, fit)
        classes = predictor.bev_logits(image, k).argmax(0).astype(np.uint8)  # [R, C]
        array_path, picture_path = out / f"{path.stem}_bev.npy", out / f"{path.stem}_bev.png"
        np.save(array_path, classes)
        write_bev(picture_path, classes)
        written += [picture_path, array_path]
    return written
