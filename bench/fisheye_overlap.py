"""How much of image_00's view each reading of the paper's fisheye sentence sees, on KITTI-360's rig.

"We sample one forward-facing perspective image from either fisheye camera": one reading takes sideways virtual views
(yaw 0, pitch -15 deg, BehindTheScenes) paired with the frame 10 later; the other yaws them toward the front at the
same frame (the paper recipe's, since this comparison). For each (yaw, pitch, frame offset) this measures the share of
image_00's street points at 3-40 m (the street of ``tests/data/kitti360_rig.py``: flat ground 1.55 m below image_00,
facades 8 m left and right, a straight drive of 1 m per frame) that land on an imaged pixel of image_02's and
image_03's virtual views, read by the kitti360 plugin with ``fit = "stretch"``. Prints the table and writes a
generated page. With ``--depth-runs``, the page adds the other half of the comparison: depth after pretraining on the
synthetic rig with each reading, read from the runs of ``recipes/synthetic/side_cameras.sweep.toml`` (run that first).
Run: ``python bench/fisheye_overlap.py [--out docs/results/fisheye_overlap.md] [--depth-runs DIR]``.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import tempfile
from datetime import date
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository root: tests.data

from bench.synthetic_study import cell, pretraining_eval  # noqa: E402
from letsmap.builtins.datasets import formats  # noqa: E402
from letsmap.builtins.datasets.formats import kitti360_layout  # noqa: E402
from letsmap.builtins.datasets.kitti360 import Kitti360Config, build_kitti360  # noqa: E402
from letsmap.data.batch import Sample  # noqa: E402
from letsmap.geometry.camera import backproject, pixel_grid, project  # noqa: E402
from letsmap.geometry.sampling import in_image  # noqa: E402
from letsmap.geometry.se3 import relative_pose, transform_points  # noqa: E402
from tests.data.kitti360_rig import FISHEYE_SIZE, SEQUENCE, street_depth, write_rig_tree  # noqa: E402

SIDE_CAMERAS = ("image_02", "image_03")
VIEW = (112, 336)  # the paper's 448 x 1344 / 4: the shares barely depend on the resolution
NEAR, FAR = 3.0, 40.0
FRAMES = 14  # the rig tree's drive: offsets up to 10 frames, a window of one
SETTINGS = [  # (yaw toward the front, pitch, frame offset); image_03 mirrors the yaw
    (0.0, -15.0, 10),  # BehindTheScenes' pairing
    (0.0, -15.0, 0),
    (0.0, 0.0, 10),
    *[(yaw, pitch, 0) for pitch in (-15.0, 0.0) for yaw in (30.0, 45.0, 60.0, 75.0, 90.0)],
]


def white_fisheyes(root: Path) -> None:
    """Fisheye frames of value 255, so a black pixel of a virtual view is one the fisheye does not image."""
    white = np.full((*FISHEYE_SIZE, 3), 255, dtype=np.uint8)
    for camera in SIDE_CAMERAS:
        for frame in range(FRAMES):
            formats.write_rgb(kitti360_layout.image_path(root, SEQUENCE, camera, frame), white)


def view_sample(root: Path, yaw: float, pitch: float, offset: int) -> Sample:
    config = Kitti360Config(root=root, cameras=["image_00", *SIDE_CAMERAS], timesteps=[0], image_size=VIEW,
                            fit="stretch", val_sequences=[], fisheye_rotation_deg=(yaw, pitch),
                            camera_frame_offsets=dict.fromkeys(SIDE_CAMERAS, offset))  # fmt: skip
    return build_kitti360(config).window(kitti360_layout.sample_id_of(SEQUENCE, 0))


def overlap(sample: Sample, camera: int) -> tuple[float, float]:
    """(share of image_00's 3-40 m street points on an imaged pixel of view ``camera``, share of the view imaged)."""
    _, _, _, height, width = sample.images.shape
    depth = street_depth(sample.intrinsics[0], sample.cam_to_ego[0], (height, width)).reshape(-1)  # [HW]
    kept = (depth >= NEAR) & (depth <= FAR)
    points = backproject(pixel_grid(height, width).reshape(-1, 2).double()[kept], depth[kept],
                         sample.intrinsics[0].double())  # [N, 3] in image_00 at t0
    poses = sample.cam_to_world()  # [T, C, 4, 4]
    seen = project(transform_points(relative_pose(poses[0, 0], poses[0, camera]), points),
                   sample.intrinsics[camera].double())
    imaged = sample.images[0, camera].amax(dim=0) > 0.5  # [H, W]
    inside = (seen.depth > 0.1) & in_image(seen.uv, height, width)
    column = seen.uv[:, 0].round().clamp(0, width - 1).long()
    row = seen.uv[:, 1].round().clamp(0, height - 1).long()
    landed = inside & imaged[row, column]
    return landed.double().mean().item(), imaged.double().mean().item()


def measure() -> list[tuple[float, float, int, float, float, float, float]]:
    with tempfile.TemporaryDirectory() as folder:
        root = write_rig_tree(Path(folder), frames=FRAMES)
        white_fisheyes(root)
        rows = []
        for yaw, pitch, offset in SETTINGS:
            sample = view_sample(root, yaw, pitch, offset)
            (left, left_imaged), (right, right_imaged) = overlap(sample, 1), overlap(sample, 2)
            rows.append((yaw, pitch, offset, left, right, left_imaged, right_imaged))
        return rows


def page(rows: list[tuple[float, float, int, float, float, float, float]], command: str) -> str:
    lines = [
        "# Fisheye virtual views: overlap with image_00",
        "",
        f"Generated by `{command}` on {date.today().isoformat()} ({platform.processor() or platform.machine()}, "
        f"torch {torch.__version__}). KITTI-360's rig (image_00, image_02 and image_03 of `calibration/`, "
        "`tests/data/kitti360_rig.py`) in its test street: flat ground 1.55 m below image_00, facades 8 m left and "
        "right, a straight drive of 1 m per frame. Views 112 x 336 with image_00's stretched intrinsics "
        "(`fit = \"stretch\"`, the paper recipes' field of view). *Overlap*: the share of image_00's street points "
        f"at {NEAR:g}-{FAR:g} m (at t0) that land on an imaged pixel of the virtual view; *imaged*: the share of the "
        "view's pixels inside the fisheye image. Yaw turns image_02's view toward the front (image_03 mirrors it); "
        "pitch < 0 looks down.",
        "",
        "| Yaw [deg] | Pitch [deg] | Frame offset | Overlap image_02 | Overlap image_03 | Imaged image_02 | "
        "Imaged image_03 |",
        "|:-:|:-:|:-:|:-:|:-:|:-:|:-:|",
    ]
    for yaw, pitch, offset, left, right, left_imaged, right_imaged in rows:
        note = " (BehindTheScenes)" if (yaw, pitch, offset) == SETTINGS[0] else ""
        lines.append(f"| {yaw:g} | {pitch:g} | {offset}{note} | {100 * left:.1f} % | {100 * right:.1f} % | "
                     f"{100 * left_imaged:.1f} % | {100 * right_imaged:.1f} % |")
    best = max(rows, key=lambda row: row[3] + row[4])
    lines += ["", f"Largest mean overlap: yaw {best[0]:g}, pitch {best[1]:g}, offset {best[2]} "
              f"({50 * (best[3] + best[4]):.1f} %).", ""]
    return "\n".join(lines)


READINGS = {  # arm of side_cameras.sweep.toml -> the reading it stands for
    "side_yaw_deg=90.0": "sideways (90 deg off forward, pitch -15), 10 frames later (BehindTheScenes)",
    "side_yaw_deg=45.0": "yawed 45 deg toward the front (pitch -15), same frame (the paper recipe)",
}
DEPTH_KEYS = ("depth/abs_rel", "depth/delta1", "depth/rmse")


def depth_section(runs: Path) -> str:
    """Camera 0's depth on the validation towns after pretraining with image_00 + the side views, per reading."""
    lines = ["## Pretraining depth on the synthetic rig", "",
             f"Runs of `recipes/synthetic/side_cameras.sweep.toml` in `{runs}`: the quickstart's pretraining (with one "
             "shared encoder and T-MAE mask ratio 0.75, as the sweep pins) with image_00, image_02 and image_03 (no "
             "stereo partner), the side cameras of the synthetic rig (pinhole "
             "views) sideways and paired 10 frames later, or yawed toward the front at the same frame; the world is "
             "otherwise the same. Camera 0's depth on the validation towns after 1200 steps, mean ± std over seeds. "
             "The 10-frame offset drops the windows whose frame + 10 is missing, so the readings are scored on "
             "slightly different windows: read each beside its own prior.",
             "", "| Reading | AbsRel | δ<1.25 | RMSE [m] | prior: per-row median depth, AbsRel |",
             "|---|:-:|:-:|:-:|:-:|"]
    means = {}
    for arm, reading in READINGS.items():
        folders = sorted((runs / arm).glob("seed*/result.json"))
        metrics = [json.loads(f.read_text())["metrics"] for f in folders]
        priors = [pretraining_eval(f.parent)["prior: per-row median depth"]["depth/abs_rel"] for f in folders]
        cells = [cell([m[k] for m in metrics], 1.0, 3, count=True) for k in DEPTH_KEYS]
        lines.append(f"| {reading} | {' | '.join(cells)} | {cell(priors, 1.0, 3, count=True)} |")
        if metrics:
            means[reading] = statistics.fmean(m["depth/abs_rel"] for m in metrics)
    if len(means) == len(READINGS):
        better = min(means, key=means.get)
        lines += ["", f"Lower AbsRel: {better}."]
    return "\n".join([*lines, ""])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/results/fisheye_overlap.md"))
    parser.add_argument("--depth-runs", type=Path, help="runs of recipes/synthetic/side_cameras.sweep.toml")
    args = parser.parse_args()
    command = f"python bench/fisheye_overlap.py --out {args.out}" + (f" --depth-runs {args.depth_runs}"
                                                                     if args.depth_runs else "")  # fmt: skip
    text = page(measure(), command) + ("\n" + depth_section(args.depth_runs) if args.depth_runs else "")
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text, encoding="utf-8")


if __name__ == "__main__":
    main()
