"""PNG pictures of an evaluation: input, masked input + reconstruction, depth, BEV maps, improvement map.

BEV arrays are drawn as stored (row 0 = farthest), so forward points up in every picture.
Depth is drawn on one fixed scale, the field's [near, far] (log depth: near = bright), with a
colour bar in metres, the truth (where there is any) under the prediction on the same scale;
pixels without a value (a sparse visual's unrendered pixels, truth 0) show the input in grey.
The improvement/error map follows the paper's Fig. 4: green where the model is right and the
baseline wrong, blue where the baseline is right and the model wrong, red where both are wrong.
``<i>_bev_panels.png`` puts truth, prediction, the majority prior, the geometric ceiling and the
improvement map side by side (ignored cells grey, the ego position and camera 0's frustum drawn)
with a legend of the class names and colours.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
from torch import Tensor

from letsmap.data.formats.images import read_rgb, write_rgb
from letsmap.engine.ceilings import GEOMETRIC_CEILING
from letsmap.engine.evaluation import PictureMaterial
from letsmap.engine.metrics import DepthRange
from letsmap.engine.priors import MAJORITY_CLASS
from letsmap.engine.run_folder import RunFolder
from letsmap.palette import BEV_CLASSES, BEV_PALETTE, IGNORE_INDEX, VOID_COLOUR, colourise_bev

GREEN, BLUE, RED = (0, 166, 79), (40, 90, 230), (237, 27, 35)
BOTH_RIGHT, VOID = (96, 96, 96), (0, 0, 0)
MIN_BEV_SIDE = 256  # small BEV grids are enlarged (nearest neighbour) to at least this many pixels
MIN_DEPTH_HEIGHT = 128  # small depth panels are enlarged to at least this many rows, so the labels fit
FONT, TEXT = cv2.FONT_HERSHEY_SIMPLEX, (255, 255, 255)
BAR_WIDTH, LABEL_WIDTH, TITLE_HEIGHT = 14, 56, 18
DARKEST = 24  # the colour map starts here, so depth at far stays distinguishable from black
DEPTH_TITLES = {"depth": "predicted depth", "depth_patches": "rendered patches"}
IGNORED_GREY, FRUSTUM_COLOUR, EGO_COLOUR = (128, 128, 128), (255, 255, 0), (255, 255, 255)
LEGEND_WIDTH = 160
REFERENCE_TITLES = {MAJORITY_CLASS: "majority prior", GEOMETRIC_CEILING: "geometric ceiling"}
# names no pretext visual overwrites
OWN_PICTURES = ("input", "bev_prediction", "bev_truth", "improvement", "bev_panels")


def image_rgb(image: Tensor) -> np.ndarray:
    """``[3, H, W]`` float in [0, 1] -> ``[H, W, 3]`` uint8."""
    array = image.detach().float().clamp(0, 1).permute(1, 2, 0).cpu().numpy()
    return (array * 255.0 + 0.5).astype(np.uint8)


def scale_position(depth: np.ndarray, depth_range: DepthRange) -> np.ndarray:
    """Where depth sits on the scale: 0 at near, 1 at far, linear in log depth (every octave the same room;
    inverse depth gave 1-5 m most of a 1-40 m scale)."""
    near, far = depth_range
    return np.log(np.clip(depth.astype(np.float64), near, far) / near) / math.log(far / near)


def depth_colours(depth: np.ndarray, depth_range: DepthRange) -> np.ndarray:
    """Depth ``[...]`` in metres -> RGB ``[..., 3]`` uint8: log depth, near = bright, far = dark (not black)."""
    scaled = DARKEST + (1.0 - scale_position(depth, depth_range)) * (255.0 - DARKEST)
    bgr = cv2.applyColorMap(np.round(scaled).astype(np.uint8).reshape(-1, 1), cv2.COLORMAP_MAGMA)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB).reshape(*depth.shape, 3)


def depth_rgb(depth: Tensor, depth_range: DepthRange, background: Tensor) -> np.ndarray:
    """Depth ``[H, W]`` on the fixed ``depth_range`` scale; pixels <= 0 (no value) show ``background`` greyed."""
    values = depth.detach().float().cpu().numpy()
    grey = (image_rgb(background).mean(axis=2) * 0.6).astype(np.uint8)  # dimmed, so the colours stand out
    if grey.shape != values.shape:
        grey = cv2.resize(grey, (values.shape[1], values.shape[0]), interpolation=cv2.INTER_AREA)
    out = np.repeat(grey[..., None], 3, axis=2)
    known = values > 0
    if known.any():
        out[known] = depth_colours(values[known], depth_range)
    return out


def scale_ticks(depth_range: DepthRange, height: int, spacing: int = 12) -> list[tuple[int, float]]:
    """(row, depth) of a colour bar's labels: near (row 0), far (last row) and the 1-2-5 steps between
    them that keep ``spacing`` pixels from their neighbours."""
    near, far = depth_range

    def row(depth: float) -> int:
        return round(float(scale_position(np.array(depth), depth_range)) * (height - 1))

    low, high = math.floor(math.log10(near)), math.ceil(math.log10(far))
    steps = [m * 10.0**e for e in range(low, high + 1) for m in (1, 2, 5) if near < m * 10.0**e < far]
    ticks = [(0, near)]
    for depth in steps:
        if row(depth) - ticks[-1][0] >= spacing and row(far) - row(depth) >= spacing:
            ticks.append((row(depth), depth))
    return [*ticks, (height - 1, far)]


def colour_bar(height: int, depth_range: DepthRange) -> np.ndarray:
    """A vertical bar ``[height, BAR_WIDTH + LABEL_WIDTH, 3]``, near at the top, ticks labelled in metres."""
    near, far = depth_range
    rows = np.arange(height, dtype=np.float64) / max(height - 1, 1)  # 0 at the top (near) .. 1 (far)
    bar = np.zeros((height, BAR_WIDTH + LABEL_WIDTH, 3), dtype=np.uint8)
    bar[:, :BAR_WIDTH] = depth_colours(near * (far / near) ** rows, depth_range)[:, None]
    for row, depth in scale_ticks(depth_range, height):
        cv2.line(bar, (BAR_WIDTH - 4, row), (BAR_WIDTH + 2, row), TEXT, 1)
        baseline = min(max(row + 4, 10), height - 2)
        cv2.putText(bar, f"{depth:g} m", (BAR_WIDTH + 4, baseline), FONT, 0.35, TEXT, 1, cv2.LINE_AA)
    return bar


def titled(rgb: np.ndarray, title: str) -> np.ndarray:
    """``rgb`` under a black strip with ``title`` in it."""
    strip = np.zeros((TITLE_HEIGHT, rgb.shape[1], 3), dtype=np.uint8)
    cv2.putText(strip, title, (4, TITLE_HEIGHT - 5), FONT, 0.4, TEXT, 1, cv2.LINE_AA)
    return np.concatenate([strip, rgb], axis=0)


def depth_picture(panels: list[tuple[str, Tensor]], depth_range: DepthRange, background: Tensor) -> np.ndarray:
    """Titled depth maps ``[H, W]`` stacked top to bottom on one scale, a colour bar in metres on the right."""
    factor = max(1, -(-MIN_DEPTH_HEIGHT // background.shape[-2]))
    drawn = []
    for title, depth in panels:
        rgb = depth_rgb(depth, depth_range, background)
        drawn.append(titled(np.repeat(np.repeat(rgb, factor, axis=0), factor, axis=1), title))
    stack = np.concatenate(drawn, axis=0)
    bar = np.zeros((stack.shape[0], BAR_WIDTH + LABEL_WIDTH, 3), dtype=np.uint8)
    bar[TITLE_HEIGHT:] = colour_bar(stack.shape[0] - TITLE_HEIGHT, depth_range)
    return np.concatenate([stack, bar], axis=1)


def picture_range(material: PictureMaterial) -> DepthRange:
    """The depth colour scale: the field's [near, far]; without one, the truth's (else the prediction's) span."""
    if material.depth_range is not None:
        return material.depth_range
    values = [v for v in (material.depth_truth, material.visuals.get("depth")) if v is not None]
    positive = values[0][values[0] > 0] if values else None
    if positive is None or positive.numel() == 0:
        return (1.0, 100.0)
    low, high = float(positive.min()), float(positive.max())
    return (low, high if high > low else low + 1.0)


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
    """An RGB ``[H, W, 3]`` uint8 picture as PNG, through a temporary file renamed into place."""
    write_rgb(path, np.ascontiguousarray(rgb))


def write_bev(path: Path, classes: np.ndarray) -> None:
    """A BEV class map in the KITTI-360 palette."""
    write_png(path, enlarge(colourise_bev(classes)))


def draw_evaluation_pictures(material: PictureMaterial, baseline: np.ndarray | None, limit: int = 2
                             ) -> dict[str, np.ndarray]:  # fmt: skip
    """One set of pictures ``<i>_<what>`` -> RGB ``[H, W, 3]`` uint8 per sample (at most ``limit``).

    ``material.visuals`` are the pretexts' pictures (``[B, 3, H, W]`` images, ``[B, H, W]`` float
    depth, ``[B, R, C]`` integer class maps); ``baseline`` the previous evaluation's BEV maps.
    """
    drawn: dict[str, np.ndarray] = {}
    images, truth = material.images, material.depth_truth
    depth_range = picture_range(material)
    for i in range(min(limit, images.shape[0])):
        drawn[f"{i}_input"] = image_rgb(images[i])
        for key, value in sorted(material.visuals.items()):
            if key in OWN_PICTURES:  # e.g. bev_ce's prediction: drawn below at the labels' resolution
                continue
            if not value.is_floating_point():  # a class map, e.g. a pretext's BEV prediction
                drawn[f"{i}_{key}"] = enlarge(colourise_bev(value[i].numpy()))
            elif value.dim() == 3:  # depth in metres; 0 where nothing was rendered
                title = DEPTH_TITLES.get(key, key.replace("_", " "))
                panels = [(title, value[i]), *([("truth (same scale)", truth[i])] if truth is not None else [])]
                drawn[f"{i}_{key}"] = depth_picture(panels, depth_range, images[i])
            else:
                drawn[f"{i}_{key}"] = image_rgb(value[i])
        if material.bev_prediction is not None:
            drawn[f"{i}_bev_prediction"] = enlarge(colourise_bev(material.bev_prediction[i]))
        if material.bev_truth is not None:
            drawn[f"{i}_bev_truth"] = enlarge(colourise_bev(material.bev_truth[i]))
        if material.bev_prediction is not None and material.bev_truth is not None:
            base = baseline[i] if baseline is not None and i < len(baseline) else None
            improvement = improvement_map(material.bev_prediction[i], material.bev_truth[i], base)
            drawn[f"{i}_improvement"] = enlarge(improvement)
            drawn[f"{i}_bev_panels"] = bev_panels(material, i, improvement)
    return drawn


def _bev_panel(classes: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """A class map in the palette, enlarged, with the cells the truth ignores in grey."""
    rgb = colourise_bev(classes)
    rgb[truth == IGNORE_INDEX] = IGNORED_GREY
    return enlarge(rgb)


def _draw_ego_and_frustum(rgb: np.ndarray, material: PictureMaterial) -> np.ndarray:
    """The ego position (camera 0, a triangle at the raster's near edge) and the frustum's edges."""
    if material.bev_extent is None or material.frustum is None:
        return rgb
    x_min, x_max, z_min, z_max = material.bev_extent
    height, width = rgb.shape[:2]

    def pixel(x: float, z: float) -> tuple[int, int]:
        return round((x - x_min) / (x_max - x_min) * width), round((z_max - z) / (z_max - z_min) * height)

    out = rgb.copy()
    for slope in material.frustum:
        cv2.line(out, pixel(0.0, 0.0), pixel(slope * z_max, z_max), FRUSTUM_COLOUR, 1, cv2.LINE_AA)
    ego_x, ego_y = pixel(0.0, z_min)
    triangle = np.array([[ego_x, ego_y - 10], [ego_x - 6, ego_y - 1], [ego_x + 6, ego_y - 1]], dtype=np.int32)
    cv2.fillPoly(out, [triangle], EGO_COLOUR)
    return out


def legend(height: int) -> np.ndarray:
    """Class names beside their colours, the grey of ignored cells, the colour of cells given no class."""
    out = np.zeros((height, LEGEND_WIDTH, 3), dtype=np.uint8)
    colours = [tuple(int(c) for c in colour) for colour in BEV_PALETTE]
    void = tuple(int(c) for c in VOID_COLOUR)
    entries = [*zip(BEV_CLASSES, colours, strict=True), ("ignored", IGNORED_GREY), ("no class (no point)", void)]
    for row, (name, colour) in enumerate(entries):
        top = 6 + row * 18
        cv2.rectangle(out, (6, top), (20, top + 12), colour, thickness=-1)
        cv2.rectangle(out, (6, top), (20, top + 12), IGNORED_GREY, thickness=1)  # a black swatch stays visible
        cv2.putText(out, name, (26, top + 11), FONT, 0.4, TEXT, 1, cv2.LINE_AA)
    return out


def bev_panels(material: PictureMaterial, index: int, improvement: np.ndarray) -> np.ndarray:
    """Truth | prediction | prior | geometric ceiling | improvement map | legend, one row of titled panels."""
    truth = material.bev_truth[index]
    panels = [("truth", _bev_panel(truth, truth)), ("prediction", _bev_panel(material.bev_prediction[index], truth))]
    for label, title in REFERENCE_TITLES.items():
        if label in material.bev_references:
            panels.append((title, _bev_panel(material.bev_references[label][index], truth)))
    panels.append(("improvement / error", enlarge(improvement)))
    drawn = [titled(_draw_ego_and_frustum(rgb, material), title) for title, rgb in panels]
    height = drawn[0].shape[0]
    gap = np.zeros((height, 4, 3), dtype=np.uint8)
    row = [piece for panel in drawn for piece in (panel, gap)]
    return np.concatenate([*row, legend(height)], axis=1)


def _colour_codes(rgb: np.ndarray) -> np.ndarray:
    """Each RGB colour ``[..., 3]`` as one integer ``[...]``, so colours compare as numbers."""
    rgb = rgb.astype(np.int32)
    return (rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2]


def read_bev(path: Path, shape: tuple[int, int]) -> np.ndarray:
    """The class map ``[R, C]`` (``shape``) that ``write_bev`` drew into ``path``: one pixel per enlarged cell,
    its palette colour back to the class (any other colour: ``IGNORE_INDEX``)."""
    rgb = read_rgb(path)
    factor = rgb.shape[0] // shape[0]
    if factor < 1 or rgb.shape[:2] != (shape[0] * factor, shape[1] * factor):
        size = f"{rgb.shape[1]}x{rgb.shape[0]}"
        raise ValueError(f"{path}: a {size} picture is no enlarged {shape[1]}x{shape[0]} BEV map")
    codes = _colour_codes(rgb[::factor, ::factor])  # [R, C]
    classes = np.full(shape, IGNORE_INDEX, dtype=np.uint8)
    for index, code in enumerate(_colour_codes(np.asarray(BEV_PALETTE))):
        classes[codes == code] = index
    return classes


def drawn_bev_predictions(folder: RunFolder, stage: str, step: int, shape: tuple[int, int]) -> np.ndarray | None:
    """The BEV predictions ``[N, R, C]`` of the stage's latest evaluation before ``step`` whose pictures the run
    folder holds (``<i>_bev_prediction.png``), or None: the improvement map's baseline, read back from the run
    folder so a resumed run draws against the evaluation before the stop."""
    earlier = [s for s in folder.picture_steps(stage) if s < step]
    if not earlier:
        return None
    pictures = folder.pictures(stage, earlier[-1])
    drawn = sorted(pictures.glob("*_bev_prediction.png"), key=lambda path: int(path.name.split("_", 1)[0]))
    return np.stack([read_bev(path, shape) for path in drawn]) if drawn else None


def write_pictures(directory: Path, pictures: dict[str, np.ndarray]) -> list[Path]:
    """Every picture as ``directory/<name>.png``, in order."""
    written = []
    for name, rgb in pictures.items():
        write_png(directory / f"{name}.png", rgb)
        written.append(directory / f"{name}.png")
    return written


def write_evaluation_pictures(
    directory: Path, material: PictureMaterial, baseline: np.ndarray | None, limit: int = 2
) -> list[Path]:
    """``draw_evaluation_pictures`` written as PNGs under ``directory/<i>_<what>.png``."""
    return write_pictures(directory, draw_evaluation_pictures(material, baseline, limit))
