"""KITTI-360's own 2D semantic labels (``data_2d_semantics``) and its 19 train-id classes.

Layout under the raw root: ``data_2d_semantics/train/<seq>/image_00/semantic/<%010d>.png``, one
uint8 PNG of KITTI-360 *label ids* per frame (the Cityscapes ids, e.g. road 7, car 26). Models
and the BEV release's FV masks use the 19 *train ids* (road 0 ... bicycle 18); ``TRAIN_CLASSES``
lists them with their label id and the KITTI-360-BEV class each one falls in (PanopticBEV's
grouping: wall and fence count as building, rider / motorcycle / bicycle as 2-wheeler, bus as
truck; the rest have no BEV class). ``FV_CLASS_SETS`` names the class sets a reader may map the label
ids to: the 19 train ids, or SkyEye's 10 merged FV classes (``SKYEYE_FV_CLASSES``, its
``kitti_labels_merged_front`` grouping: construction = building, wall, fence, garage, gate; 2-wheeler
= rider, motorcycle, bicycle; truck = truck, bus; poles, signs, lights, trains and the rest void).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import numpy as np

from letsmap.api import read_index_png, write_index_png

from .bev_release import BEV_CLASSES, VOID

# (train-id name, KITTI-360 label id, KITTI-360-BEV class name or None), in train-id order.
TRAIN_CLASSES: tuple[tuple[str, int, str | None], ...] = (
    ("road", 7, "road"), ("sidewalk", 8, "sidewalk"), ("building", 11, "building"), ("wall", 12, "building"),
    ("fence", 13, "building"), ("pole", 17, None), ("traffic light", 19, None), ("traffic sign", 20, None),
    ("vegetation", 21, None), ("terrain", 22, "terrain"), ("sky", 23, None), ("person", 24, "person"),
    ("rider", 25, "2-wheeler"), ("car", 26, "car"), ("truck", 27, "truck"), ("bus", 28, "truck"),
    ("train", 31, None), ("motorcycle", 32, "2-wheeler"), ("bicycle", 33, "2-wheeler"),
)
TRAIN_PALETTE = (
    (128, 64, 128), (244, 35, 232), (70, 70, 70), (102, 102, 156), (190, 153, 153), (153, 153, 153),
    (250, 170, 30), (220, 220, 0), (107, 142, 35), (152, 251, 152), (70, 130, 180), (220, 20, 60),
    (255, 0, 0), (0, 0, 142), (0, 0, 70), (0, 60, 100), (0, 80, 100), (0, 0, 230), (119, 11, 32),
)
# SkyEye's merged FV classes (train id = index) and the KITTI-360 label ids that fall in each.
SKYEYE_FV_CLASSES: tuple[tuple[str, tuple[int, ...]], ...] = (
    ("road", (7,)), ("sidewalk", (8,)), ("construction", (11, 12, 13, 34, 35)), ("vegetation", (21,)),
    ("terrain", (22,)), ("sky", (23,)), ("person", (24,)), ("2-wheeler", (25, 32, 33)), ("car", (26,)),
    ("truck", (27, 28)),
)
FvClassSet = Literal["train_ids", "skyeye"]
_BEV_OF_NAME = {"road": "road", "sidewalk": "sidewalk", "building": "building", "terrain": "terrain",
                "person": "person", "2-wheeler": "2-wheeler", "car": "car", "truck": "truck",
                **{name: bev for name, _, bev in TRAIN_CLASSES if bev is not None}}


def semantic_path(root: Path, sequence: str, camera: str, frame: int) -> Path:
    """``data_2d_semantics/train/<seq>/<camera>/semantic/<%010d>.png`` under the raw root."""
    return root / "data_2d_semantics" / "train" / sequence / camera / "semantic" / f"{frame:010d}.png"


def _label_to_train() -> np.ndarray:
    lookup = np.full(256, VOID, dtype=np.uint8)
    for train_id, (_, label_id, _) in enumerate(TRAIN_CLASSES):
        lookup[label_id] = train_id
    return lookup


def label_lookup(classes: FvClassSet) -> np.ndarray:
    """``lookup[label id]`` = the class of ``classes`` (uint8, 255 void) for every KITTI-360 label id."""
    if classes == "train_ids":
        return _label_to_train()
    lookup = np.full(256, VOID, dtype=np.uint8)
    for index, (_, label_ids) in enumerate(SKYEYE_FV_CLASSES):
        lookup[list(label_ids)] = index
    return lookup


def write_semantic_png(path: Path, train_ids: np.ndarray) -> None:
    """Write FV classes ``[H, W]`` given as train ids (255 void) as a PNG of label ids (void -> 0, unlabeled)."""
    label_ids = np.zeros(256, dtype=np.uint8)
    label_ids[: len(TRAIN_CLASSES)] = [label_id for _, label_id, _ in TRAIN_CLASSES]
    write_index_png(path, label_ids[train_ids.astype(np.uint8)])


def read_semantic_png(path: Path, classes: FvClassSet = "train_ids") -> np.ndarray:
    """Classes int64 ``[H, W]`` of the set ``classes`` (255 where a label id has none) from a
    ``data_2d_semantics`` PNG of label ids."""
    label_ids = read_index_png(path, "a KITTI-360 data_2d_semantics PNG of label ids (uint8)")
    return label_lookup(classes)[label_ids.astype(np.uint8)].astype(np.int64)


def front_meta() -> dict[str, Any]:
    """The ``meta`` block of a metadata_front.bin whose masks hold the 19 train ids (``cat`` = train id)."""
    return {
        "categories": [name for name, _, _ in TRAIN_CLASSES],
        "num_stuff": 11,
        "original_ids": [label_id for _, label_id, _ in TRAIN_CLASSES],
        "palette": [list(c) for c in TRAIN_PALETTE],
    }


def bev_lookup_of_categories(categories: list[str]) -> np.ndarray:
    """``lookup[category index] = BEV class`` (255 none) for a metadata block's category names.

    Front masks' ``cat`` values index the metadata's categories, whichever classes those are (the 8
    BEV classes or the 19 train ids); an unknown name has no BEV class.
    """
    lookup = np.full(256, VOID, dtype=np.uint8)
    for index, name in enumerate(categories):
        bev = _BEV_OF_NAME.get(str(name).lower())
        if bev is not None:
            lookup[index] = BEV_CLASSES.index(bev)
    return lookup
