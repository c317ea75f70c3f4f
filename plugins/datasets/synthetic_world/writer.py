"""Lay a generated world out on disk as KITTI-360 (raw) + KITTI-360-BEV (labels).

``<out>/kitti360/``: data_2d_raw/<seq>/image_0X/data_rect/, data_depth/<seq>/image_0X/,
data_poses/<seq>/poses.txt, calibration/perspective.txt + calib_cam_to_pose.txt.
data_2d_semantics/train/<seq>/image_00/semantic/ (label ids).
``<out>/kitti360_bev/``: bev_msk/bev_ortho/, bev_msk/visibility/, front_msk_seam/front/ (train ids,
metadata_front.bin lists them), metadata_ortho.bin, metadata_front.bin, img/front.json,
split/{train,val,train_all}.txt, split/percentages/. BEV cells outside image_00's frustum are void
(the paper's labels); occluded ones keep their class and are 1 in the visibility layer.

Deviation from the real release: image_02/03 are pinhole views (``data_rect``, calibrated
by P_rect_02/03 in perspective.txt) instead of fisheyes (``data_rgb`` + MEI yaml); the
kitti360 loader reads them with ``side_cameras="pinhole"``. Every file is written by
``letsmap.builtins.datasets.formats``; all randomness comes from one SeedSequence of (seed, sequence).
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..formats import (
    OUTSIDE,
    VOID,
    LabelMetadata,
    RectifiedCamera,
    front_meta,
    image_map_path,
    percentage_split_path,
    semantic_path,
    split_path,
    write_bev_label,
    write_cam_to_pose,
    write_depth_png,
    write_front_label,
    write_image_map,
    write_metadata,
    write_perspective,
    write_poses,
    write_rgb,
    write_semantic_png,
    write_split,
    write_visibility,
)
from ..formats import kitti360_layout as layout
from .bev import bev_truth
from .options import SynthOptions
from .portable_math import matmul
from .raycast import render_view
from .rig import CAMERA_NAMES, Rig, build_rig
from .town import Town, generate_town
from .trajectory import ego_poses
from .visibility import bev_visibility

Progress = Callable[[int, int], None]  # (frames done, frames in total)
# Bump whenever the files that one set of options produces change, so caches keyed by the
# options (plugins/datasets/synthetic.py) do not serve data of an older generator.
GENERATOR_VERSION = 3


def dataset_roots(out: Path) -> tuple[Path, Path]:
    """(KITTI-360 raw root, KITTI-360-BEV label root) of a dataset generated into ``out``."""
    return out / "kitti360", out / "kitti360_bev"


def sequence_name(index: int) -> str:
    """KITTI-360-style sequence folder name of the index-th synthetic sequence."""
    return f"2013_05_28_drive_{index:04d}_sync"


def validation_count(options: SynthOptions) -> int:
    """How many of the last sequences form the val split (none when there is a single sequence)."""
    return options.val_sequences if options.sequences > 1 else 0


def validation_sequences(options: SynthOptions) -> list[str]:
    """Names of the val-split sequences."""
    return [sequence_name(i) for i in range(options.sequences - validation_count(options), options.sequences)]


@dataclass(frozen=True)
class SequenceWorld:
    """Everything one sequence's frames are rendered from."""

    name: str
    town: Town
    poses: np.ndarray  # [F, 4, 4] ego-to-world
    rig: Rig


def build_sequence(options: SynthOptions, index: int) -> SequenceWorld:
    """The town, drive and rig of sequence ``index`` (depends only on seed and index)."""
    rng = np.random.default_rng(np.random.SeedSequence([options.seed, index]))
    town = generate_town(options.blocks, options.block_size, options.moving_objects, rng)
    poses = ego_poses(town, options.frames, options.min_step, options.max_step, rng)
    return SequenceWorld(sequence_name(index), town, poses, build_rig(options.rig, options.height, options.width))


def _write_calibration(root: Path, rig: Rig, options: SynthOptions) -> None:
    cameras = {}
    for i, name in enumerate(CAMERA_NAMES):
        projection = np.zeros((3, 4))
        projection[:, :3] = rig.intrinsics[i]
        if name == "image_01":  # rectified stereo: P_rect_01 = K [I | (-b, 0, 0)]
            projection[0, 3] = -rig.intrinsics[i][0, 0] * options.rig.baseline
        cameras[name] = RectifiedCamera(projection, np.eye(3), (options.width, options.height))
    write_perspective(layout.perspective_path(root), cameras)
    write_cam_to_pose(layout.cam_to_pose_path(root), {n: rig.cam_to_ego[i] for i, n in enumerate(CAMERA_NAMES)})


_WORKER: dict[str, Any] = {}  # the sequence being rendered, inherited by forked workers


def _render_frame(frame: int) -> tuple[dict[str, Any], dict[str, Any]]:
    """Render and write every file of one frame; returns its (ortho, front) metadata records."""
    world: SequenceWorld = _WORKER["world"]
    options: SynthOptions = _WORKER["options"]
    root, bev_root = _WORKER["roots"]
    town, rig, pose = world.town, world.rig, world.poses[frame]
    prims = town.primitives_at(frame)
    candidates = town.primitives_near(pose[0, 3], pose[1, 3], options.view_distance)
    sample_id = layout.sample_id_of(world.name, frame)
    front_record: dict[str, Any] = {}
    visibility = None
    for i, name in enumerate(CAMERA_NAMES):
        view = render_view(town, prims, candidates, matmul(pose, rig.cam_to_ego[i]), rig.intrinsics[i],
                           options.height, options.width)
        write_rgb(layout.image_path(root, world.name, name, frame, rectified=True), view.rgb)
        write_depth_png(layout.depth_path(root, world.name, name, frame), view.depth)
        if i == 0:
            front_record = write_front_label(bev_root, sample_id, view.fv_class, rig.intrinsics[0], pose)
            write_semantic_png(semantic_path(root, world.name, name, frame), view.fv_class)
            visibility = bev_visibility(view.depth, rig.intrinsics[0], options.bev, options.rig.height)
    bev = bev_truth(town, prims, candidates, matmul(pose, rig.cam_to_ego[0]), options.bev)
    bev[visibility == OUTSIDE] = VOID
    write_visibility(bev_root, sample_id, visibility)
    return write_bev_label(bev_root, sample_id, bev), front_record


def _frames_in_order(world: SequenceWorld, options: SynthOptions, roots: tuple[Path, Path]
                     ) -> Iterator[tuple[dict[str, Any], dict[str, Any]]]:
    _WORKER.update(world=world, options=options, roots=roots)
    frames = range(options.frames)
    if options.workers == 1:
        yield from map(_render_frame, frames)
        return
    with multiprocessing.get_context("fork").Pool(options.workers) as pool:
        yield from pool.imap(_render_frame, frames, chunksize=4)


def _write_splits(bev_root: Path, ids_per_sequence: list[list[str]], options: SynthOptions) -> None:
    """train/val by sequence (the last val_sequences are val), train_all = both, nested-free subsets."""
    validation = validation_count(options)
    train = [i for ids in ids_per_sequence[: len(ids_per_sequence) - validation] for i in ids]
    val = [i for ids in ids_per_sequence[len(ids_per_sequence) - validation:] for i in ids]
    write_split(split_path(bev_root, "train"), train)
    write_split(split_path(bev_root, "val"), val)
    write_split(split_path(bev_root, "train_all"), train + val)
    rng = np.random.default_rng(np.random.SeedSequence([options.seed, 1_000_003]))
    for percentage in options.label_percentages:
        count = max(1, int(round(len(train) * percentage / 100.0)))
        chosen = np.sort(rng.choice(len(train), size=min(count, len(train)), replace=False))
        write_split(percentage_split_path(bev_root, percentage), [train[i] for i in chosen])


def generate_dataset(out: Path, options: SynthOptions, progress: Progress | None = None) -> None:
    """Generate ``options.sequences`` sequences into ``out`` (see the module docstring for the layout)."""
    root, bev_root = dataset_roots(out)
    ortho, front = LabelMetadata(), LabelMetadata(meta=front_meta())
    ids_per_sequence, image_map = [], {}
    total, done = options.sequences * options.frames, 0
    for index in range(options.sequences):
        world = build_sequence(options, index)
        if index == 0:
            _write_calibration(root, world.rig, options)
        write_poses(layout.poses_path(root, world.name), dict(enumerate(world.poses)))
        ids = []
        for frame, (ortho_record, front_record) in enumerate(_frames_in_order(world, options, (root, bev_root))):
            ortho.images[ortho_record["id"]] = ortho_record
            front.images[front_record["id"]] = front_record
            ids.append(ortho_record["id"])
            image = layout.image_path(root, world.name, "image_00", frame)
            image_map[ortho_record["id"]] = str(image.relative_to(root))
            done += 1
            if progress is not None:
                progress(done, total)
        ids_per_sequence.append(ids)
    write_metadata(bev_root, "ortho", ortho)
    write_metadata(bev_root, "front", front)
    write_image_map(image_map_path(bev_root), image_map)
    _write_splits(bev_root, ids_per_sequence, options)
