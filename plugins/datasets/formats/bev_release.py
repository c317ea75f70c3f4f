"""The KITTI-360-BEV / PanopticBEV label release (a second root beside the raw dataset).

Layout under ``bev_root``::

    metadata_ortho.bin           msgpack {"meta": {...}, "images": [{"id", "cat", "iscrowd", "size"}]}
    metadata_front.bin           same, images also carry "cam_intrinsic" [3x3] and "ego_pose" [4x4]
    bev_msk/bev_ortho/<id>.png   BEV segment indices; class = cat[index]; stored rotated
    front_msk_seam/front/<id>.png  FV segment indices; class = metadata_front cat[index], which indexes
                                   metadata_front's own categories (the synthetic world: the 19 train ids)
    bev_msk/visibility/<id>.png  (synthetic world only, not in the release) per BEV cell 0 visible from
                                 camera 0, 1 occluded, 2 outside its frustum; stored rotated like bev_ortho
    split/<name>.txt             one sample id per line (train, val, train_all, ...)
    split/percentages/train_<p>.txt  fixed label subsets (train_0.1.txt, train_1.txt, ...)
    img/front.json               [{"<id>.png": "<path under the raw root>"}, ...]

Stored BEV orientation (read from SkyEye: a horizontal image flip is a top-bottom flip of the
stored mask, and its saved pictures rotate the stored array 90 degrees counter-clockwise to
show forward up): ``stored[i, j]`` has lateral index i (left to right = camera +x) and depth
index j (near to far). Our in-memory ``bev[r, c]`` has row 0 farthest and column = lateral, so
``bev = rot90(stored, k=1)`` and ``stored = rot90(bev, k=-1)`` (bev_from_stored / stored_from_bev).

Segment encoding written here: index 0 is void (cat 255), then one segment per class present.
Reading accepts any encoding of the release; an index 255 outside ``cat`` also means void.

Where a raster lies (``BevRaster``): the metadata gives its size in pixels (each image record's
``size``), not its resolution, which SkyEye / PanopticBEV configure as ``bev_params`` (``cam_z / f``:
25 / 336 = 0.0744 m/px for KITTI-360, 26 / 336 for nuScenes). They crop the stored mask to its first
``bev_crop`` rows (lateral) and columns (the nearest depths): 768 x 704 px for KITTI-360 (+-28.6 m,
0-52.4 m), 896 x 768 px for nuScenes. The raster is centred laterally on the camera, its near edge
at ``z_min``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import msgpack
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from letsmap.api import BevSpec, DataFormatError, read_index_png, require_file, write_index_png

VOID = 255
BEV_CLASSES = ("road", "sidewalk", "building", "terrain", "person", "2-wheeler", "car", "truck")
BEV_PALETTE = (
    (128, 64, 128), (244, 35, 232), (70, 70, 70), (152, 251, 152),
    (220, 20, 60), (255, 0, 0), (0, 0, 142), (0, 0, 70),
)
MetadataKind = Literal["ortho", "front"]


def metadata_path(bev_root: Path, kind: MetadataKind) -> Path:
    return bev_root / f"metadata_{kind}.bin"


def bev_mask_path(bev_root: Path, sample_id: str) -> Path:
    return bev_root / "bev_msk" / "bev_ortho" / f"{sample_id}.png"


def visibility_path(bev_root: Path, sample_id: str) -> Path:
    return bev_root / "bev_msk" / "visibility" / f"{sample_id}.png"


def front_mask_path(bev_root: Path, sample_id: str) -> Path:
    return bev_root / "front_msk_seam" / "front" / f"{sample_id}.png"


def split_path(bev_root: Path, name: str) -> Path:
    return bev_root / "split" / f"{name}.txt"


def percentage_split_path(bev_root: Path, percentage: float) -> Path:
    """``split/percentages/train_<p>.txt`` with p printed as SkyEye does (1, 10, 0.1)."""
    label = str(int(percentage)) if float(percentage).is_integer() else str(percentage)
    return bev_root / "split" / "percentages" / f"train_{label}.txt"


def image_map_path(bev_root: Path, camera: str = "front") -> Path:
    return bev_root / "img" / f"{camera}.json"


def bev_from_stored(stored: np.ndarray) -> np.ndarray:
    """Release layout ``[lateral, depth]`` -> our ``[rows (forward, far first), cols (lateral)]``."""
    return np.ascontiguousarray(np.rot90(stored, k=1))


def stored_from_bev(bev: np.ndarray) -> np.ndarray:
    """Inverse of bev_from_stored."""
    return np.ascontiguousarray(np.rot90(bev, k=-1))


class BevRaster(BaseModel):
    """Resolution, crop and placement of a release's BEV label rasters (see the module docstring)."""

    model_config = ConfigDict(extra="forbid")

    resolution: float = Field(gt=0, description="metres per label pixel (SkyEye's cam_z / f)")
    crop: tuple[int, int] | None = Field(
        None, description="(lateral, forward) px kept from the stored raster's first rows / nearest columns, as "
        "SkyEye's bev_crop; None: the whole raster"
    )
    z_min: float = Field(0.0, description="forward distance of the raster's near edge from the camera (m)")

    def shape(self, stored_size: tuple[int, int], metadata: Path) -> tuple[int, int]:
        """In-memory ``(rows, cols)`` of labels stored as ``stored_size`` (lateral, depth) after the crop."""
        lateral, depth = stored_size
        if self.crop is not None:
            if self.crop[0] > lateral or self.crop[1] > depth:
                raise DataFormatError(metadata, f"BEV labels are {lateral} x {depth} px (lateral x forward), smaller "
                                                f"than the crop data.bev.crop = {list(self.crop)}")
            lateral, depth = self.crop
        return depth, lateral

    def spec(self, shape: tuple[int, int]) -> BevSpec:
        """Metric placement of an in-memory raster of ``shape`` (rows, cols)."""
        rows, cols = shape
        return BevSpec(resolution=self.resolution, rows=rows, cols=cols, x_min=-0.5 * cols * self.resolution,
                       z_max=self.z_min + rows * self.resolution)


def default_meta() -> dict[str, Any]:
    """The ``meta`` block for the 8 KITTI-360-BEV classes (4 stuff, then 4 things)."""
    return {
        "categories": list(BEV_CLASSES),
        "num_stuff": 4,
        "original_ids": list(range(len(BEV_CLASSES))),
        "palette": [list(c) for c in BEV_PALETTE],
    }


@dataclass
class LabelMetadata:
    """Content of metadata_ortho.bin or metadata_front.bin, images indexed by sample id."""

    meta: dict[str, Any] = field(default_factory=default_meta)
    images: dict[str, dict[str, Any]] = field(default_factory=dict)


def read_metadata(bev_root: Path, kind: MetadataKind) -> LabelMetadata:
    """Unpack metadata_<kind>.bin; checks every image record has ``id`` and ``cat``."""
    path = require_file(
        metadata_path(bev_root, kind), f"msgpack metadata of the KITTI-360-BEV release ({kind} view)"
    )
    try:
        content = msgpack.unpackb(path.read_bytes(), raw=False, strict_map_key=False)
    except (ValueError, msgpack.ExtraData, msgpack.FormatError, msgpack.StackError) as error:
        raise DataFormatError(path, f"not valid msgpack ({error})") from error
    if not isinstance(content, dict) or "meta" not in content or "images" not in content:
        raise DataFormatError(path, "expected a map with keys 'meta' and 'images'")
    images = {}
    for position, record in enumerate(content["images"]):
        if not isinstance(record, dict) or "id" not in record or "cat" not in record:
            raise DataFormatError(path, f"images[{position}] lacks 'id' or 'cat'")
        images[record["id"]] = record
    return LabelMetadata(meta=content["meta"], images=images)


def write_metadata(bev_root: Path, kind: MetadataKind, metadata: LabelMetadata) -> None:
    """Pack metadata_<kind>.bin (images in insertion order)."""
    path = metadata_path(bev_root, kind)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {"meta": metadata.meta, "images": list(metadata.images.values())}
    path.write_bytes(msgpack.packb(payload, use_bin_type=True))


def encode_segments(classes: np.ndarray) -> tuple[np.ndarray, list[int]]:
    """Classes ``[H, W]`` (0..7, 255 void) -> (segment indices [H, W], cat per index)."""
    present = [int(c) for c in np.unique(classes) if c != VOID]
    cat = [VOID] + present
    lookup = np.zeros(VOID + 1, dtype=np.int64)
    lookup[present] = np.arange(1, len(present) + 1)
    return lookup[classes.astype(np.int64)], cat


def decode_segments(indices: np.ndarray, cat: list[int], path: Path) -> np.ndarray:
    """Segment indices ``[H, W]`` -> classes int64 via ``cat``; unknown indices raise naming path."""
    lookup = np.full(max(len(cat), VOID + 1), -1, dtype=np.int64)
    lookup[VOID] = VOID
    lookup[: len(cat)] = cat
    if indices.max(initial=0) >= lookup.size:
        raise DataFormatError(path, f"segment index {int(indices.max())} but 'cat' has {len(cat)} entries")
    classes = lookup[indices.astype(np.int64)]
    if (classes < 0).any():
        bad = sorted(set(np.unique(indices[classes < 0]).tolist()))
        raise DataFormatError(path, f"segment indices {bad[:10]} have no entry in 'cat' ({len(cat)} entries)")
    return classes


def write_bev_label(bev_root: Path, sample_id: str, bev: np.ndarray) -> dict[str, Any]:
    """Write ``bev_msk/bev_ortho/<id>.png`` from in-memory classes ``[rows, cols]``; returns its record."""
    indices, cat = encode_segments(stored_from_bev(bev))
    write_index_png(bev_mask_path(bev_root, sample_id), indices)
    return {"id": sample_id, "cat": cat, "iscrowd": [0] * len(cat), "size": list(indices.shape)}


def read_bev_label(bev_root: Path, record: dict[str, Any], crop: tuple[int, int] | None = None) -> np.ndarray:
    """In-memory BEV classes int64 ``[rows, cols]`` for one metadata_ortho image record.

    ``crop`` (lateral, forward) keeps the stored mask's first rows and columns, as SkyEye does.
    """
    path = bev_mask_path(bev_root, record["id"])
    indices = read_index_png(path, f"BEV segment-index PNG of {record['id']} (KITTI-360-BEV bev_msk)")
    stored = decode_segments(indices, list(record["cat"]), path)  # [lateral, depth]
    if crop is not None:
        stored = stored[: crop[0], : crop[1]]
    return bev_from_stored(stored)


VISIBLE, OCCLUDED, OUTSIDE = 0, 1, 2  # the visibility layer's values


def write_visibility(bev_root: Path, sample_id: str, visibility: np.ndarray) -> None:
    """Write ``bev_msk/visibility/<id>.png`` from in-memory ``[rows, cols]`` VISIBLE / OCCLUDED / OUTSIDE."""
    write_index_png(visibility_path(bev_root, sample_id), stored_from_bev(visibility.astype(np.uint8)))


def read_visibility(bev_root: Path, sample_id: str, crop: tuple[int, int] | None = None) -> np.ndarray:
    """In-memory visibility int64 ``[rows, cols]`` (see write_visibility); ``crop`` as read_bev_label."""
    path = visibility_path(bev_root, sample_id)
    stored = read_index_png(path, f"BEV visibility PNG of {sample_id} (0 visible, 1 occluded, 2 outside)")
    if stored.max(initial=0) > OUTSIDE:
        raise DataFormatError(path, f"visibility values are 0, 1 or 2; found {int(stored.max())}")
    if crop is not None:
        stored = stored[: crop[0], : crop[1]]
    return bev_from_stored(stored.astype(np.int64))


def write_front_label(
    bev_root: Path, sample_id: str, classes: np.ndarray, intrinsics: np.ndarray, ego_pose: np.ndarray
) -> dict[str, Any]:
    """Write ``front_msk_seam/front/<id>.png`` from FV classes ``[H, W]``; returns its record."""
    indices, cat = encode_segments(classes)
    write_index_png(front_mask_path(bev_root, sample_id), indices)
    return {
        "id": sample_id,
        "cat": cat,
        "iscrowd": [0] * len(cat),
        "size": list(indices.shape),
        "cam_intrinsic": np.asarray(intrinsics, dtype=np.float64).tolist(),
        "ego_pose": np.asarray(ego_pose, dtype=np.float64).tolist(),
    }


def read_front_label(bev_root: Path, record: dict[str, Any]) -> np.ndarray:
    """FV classes int64 ``[H, W]`` for one metadata_front image record."""
    path = front_mask_path(bev_root, record["id"])
    indices = read_index_png(path, f"FV segment-index PNG of {record['id']} (front_msk_seam/front)")
    return decode_segments(indices, list(record["cat"]), path)


def read_split(path: Path) -> list[str]:
    """Sample ids of a split file, one per line, blank lines ignored, order kept."""
    lines = require_file(path, "a split file with one sample id '<seq>;<frame>' per line").read_text()
    return [line.strip() for line in lines.splitlines() if line.strip()]


def write_split(path: Path, sample_ids: list[str]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(f"{i}\n" for i in sample_ids))


def read_image_map(path: Path) -> dict[str, str]:
    """img/front.json -> {sample id: image path relative to the raw dataset root}."""
    require_file(path, "img/<camera>.json: a list of one-entry maps '<id>.png' -> image path")
    try:
        entries = json.loads(path.read_text())
        pairs = [item for entry in entries for item in entry.items()]
    except (json.JSONDecodeError, AttributeError, TypeError) as error:
        raise DataFormatError(path, f"expected a JSON list of one-entry objects ({error})") from error
    return {name.removesuffix(".png"): relative for name, relative in pairs}


def write_image_map(path: Path, images: dict[str, str]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps([{f"{sample_id}.png": rel} for sample_id, rel in images.items()], indent=1))
