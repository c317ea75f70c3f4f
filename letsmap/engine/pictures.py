"""PNG pictures of an evaluation: input, masked input + reconstruction, depth, BEV maps, improvement map.

BEV arrays are drawn as stored (row 0 = farthest), so forward points up in every picture.
The improvement/error map follows the paper's Fig. 4: green where the model is right and the
baseline wrong, blue where the baseline is right and the model wrong, red where both are wrong.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import cv2
import numpy as np
from torch import Tensor

from letsmap.palette import IGNORE_INDEX, colourise_bev

GREEN, BLUE, RED = (0, 166, 79), (40, 90, 230), (237, 27, 35)
BOTH_RIGHT, VOID = (96, 96, 96), (0, 0, 0)
MIN_BEV_SIDE = 256  # small BEV grids are enlarged (nearest neighbour) to at least this many pixels


def image_rgb(image: Tensor) -> np.ndarray:
    """``[3, H, W]`` float in [0, 1] -> ``[H, W, 3]`` uint8."""
    array = image.detach().float().clamp(0, 1).permute(1, 2, 0).cpu().numpy()
    return (array * 255.0 + 0.5).astype(np.uint8)


def depth_rgb(depth: Tensor) -> np.ndarray:
    """Depth ``[H, W]`` in metres -> a colour map of inverse depth (near = bright), uint8 RGB."""
    inverse = 1.0 / depth.detach().float().clamp(min=1e-3).cpu().numpy()
    span = float(inverse.max() - inverse.min())
    scaled = ((inverse - inverse.min()) / span if span > 0 else np.zeros_like(inverse)) * 255.0
    bgr = cv2.applyColorMap(scaled.astype(np.uint8), cv2.COLORMAP_MAGMA)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def improvement_map(prediction: np.ndarray, truth: np.ndarray, baseline: np.ndarray | None) -> np.ndarray:
    """``[R, C]`` class maps -> RGB map of where the model improves on ``baseline`` (Fig. 4).

    Without a baseline it is an error map: red where the model is wrong.
    """
    valid = truth != IGNORE_INDEX
    right = (prediction == truth) & valid
    base_right = (baseline == truth) & valid if baseline is not None else right
    out = np.empty((*truth.shape, 3), dtype=np.uint8)
    out[:] = VOID
    out[right & base_right] = BOTH_RIGHT
    out[right & ~base_right] = GREEN
    out[~right & base_right & valid] = BLUE
    out[~right & ~base_right & valid] = RED
    return out


def enlarge(rgb: np.ndarray) -> np.ndarray:
    """Nearest-neighbour enlargement of a small BEV picture so single cells stay visible."""
    factor = max(1, -(-MIN_BEV_SIDE // max(rgb.shape[:2])))
    return rgb if factor == 1 else np.repeat(np.repeat(rgb, factor, axis=0), factor, axis=1)


def write_png(path: Path, rgb: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
        raise OSError(f"{path}: could not write PNG")


def write_bev(path: Path, classes: np.ndarray) -> None:
    """A BEV class map in the KITTI-360 palette."""
    write_png(path, enlarge(colourise_bev(classes)))


def write_evaluation_pictures(
    directory: Path,
    images: Tensor,
    visuals: Mapping[str, Tensor],
    bev_prediction: np.ndarray | None,
    bev_truth: np.ndarray | None,
    baseline: np.ndarray | None,
    limit: int = 2,
) -> list[Path]:
    """One set of pictures per sample (at most ``limit``) under ``directory/<i>_<what>.png``.

    ``images [B, 3, H, W]`` is the reference camera at t0; ``visuals`` the pretexts' pictures
    (``[B, 3, H, W]`` images, ``[B, H, W]`` float depth, ``[B, R, C]`` integer class maps); BEV maps ``[B, R, C]``.
    """
    written: list[Path] = []

    def put(name: str, rgb: np.ndarray) -> None:
        path = directory / f"{name}.png"
        write_png(path, rgb)
        written.append(path)

    for i in range(min(limit, images.shape[0])):
        put(f"{i}_input", image_rgb(images[i]))
        for key, value in sorted(visuals.items()):
            if not value.is_floating_point():  # a class map, e.g. a pretext's BEV prediction
                put(f"{i}_{key}", enlarge(colourise_bev(value[i].numpy())))
            else:
                put(f"{i}_{key}", depth_rgb(value[i]) if value.dim() == 3 else image_rgb(value[i]))
        if bev_prediction is not None:
            put(f"{i}_bev_prediction", enlarge(colourise_bev(bev_prediction[i])))
        if bev_truth is not None:
            put(f"{i}_bev_truth", enlarge(colourise_bev(bev_truth[i])))
        if bev_prediction is not None and bev_truth is not None:
            base = baseline[i] if baseline is not None else None
            put(f"{i}_improvement", enlarge(improvement_map(bev_prediction[i], bev_truth[i], base)))
    return written
