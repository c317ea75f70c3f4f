"""Speed of the geometry hot path at LetsMap-like sizes, as ratios to one inverse warp.

Run: ``python bench/bench_geometry.py [--device cuda] [--batch 2]``. Prints milliseconds per call
and each operation's cost relative to an inverse warp of one 192 x 640 image, plus the cost of
chunking collapse_perspective relative to one unchunked call. No thresholds: read the ratios.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import torch
from timing import seconds

from letsmap.geometry import (
    VoxelGridSpec,
    collapse_bev,
    collapse_perspective,
    expected_depth,
    forward_warp,
    intrinsics_matrix,
    inverse_warp,
    lift_uniform,
    make_pose,
    render_weights,
    resample_grid,
    resize_intrinsics,
    sample_along_rays,
)


def milliseconds(fn: Callable[[], object], device: torch.device, repeats: int = 5) -> float:
    """Median wall time of ``fn`` in ms after one warm-up call."""
    fn()
    times = sorted(seconds(fn, device) * 1e3 for _ in range(repeats))
    return times[len(times) // 2]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--batch", type=int, default=2)
    args = parser.parse_args()
    device, batch = torch.device(args.device), args.batch

    height, width = 192, 640
    camera = intrinsics_matrix(300.0, 300.0, width / 2 - 0.5, height / 2 - 0.5).to(device).expand(batch, 3, 3)
    image = torch.rand(batch, 3, height, width, device=device)
    depth = torch.rand(batch, 1, height, width, device=device) * 20 + 3
    motion = make_pose(torch.eye(3), torch.tensor([0.3, 0.0, 0.8])).to(device).expand(batch, 4, 4)

    spec = VoxelGridSpec.kitti360_skyeye()
    features = torch.rand(batch, 64, 56, 168, device=device)  # 1/8 of 448 x 1344
    feature_camera = resize_intrinsics(
        intrinsics_matrix(552.0, 552.0, 671.5, 223.5).to(device).expand(batch, 3, 3), (448, 1344), (56, 168)
    )
    identity = torch.eye(4, device=device).expand(batch, 4, 4)
    lifted = lift_uniform(features, feature_camera, identity, spec)
    depths = torch.linspace(1.0, 52.0, 48, device=device)
    distances = sample_along_rays(3.0, 80.0, 64, shape=(batch, 4096), device=device)
    sigma = torch.rand(batch, 4096, 64, device=device)

    def collapse(chunk_size: int | None) -> object:
        return collapse_perspective(
            lifted.values, spec, feature_camera, identity, (56, 168), depths, lifted.valid.float(), chunk_size
        )

    cases: dict[str, Callable[[], object]] = {
        "inverse_warp 192x640": lambda: inverse_warp(image, depth, camera, camera, motion),
        "forward_warp 192x640": lambda: forward_warp(image, depth, camera, camera, motion, (height, width)),
        "render 4096 rays x 64": lambda: expected_depth(render_weights(sigma, distances), distances),
        "lift_uniform F64 34x88x96": lambda: lift_uniform(features, feature_camera, identity, spec),
        "resample_grid F64 34x88x96": lambda: resample_grid(lifted.values, spec, motion),
        "collapse_perspective 56x168x48": lambda: collapse(None),
        "collapse_perspective chunk 2048": lambda: collapse(2048),
        "collapse_bev F64": lambda: collapse_bev(lifted.values, lifted.valid.float()),
    }
    with torch.no_grad():
        timings = {name: milliseconds(fn, device) for name, fn in cases.items()}
    reference = timings["inverse_warp 192x640"]
    print(f"device {device}, batch {batch}")
    for name, ms in timings.items():
        print(f"{name:34s} {ms:9.2f} ms  x{ms / reference:7.2f} inverse_warp")
    chunk_ratio = timings["collapse_perspective chunk 2048"] / timings["collapse_perspective 56x168x48"]
    print(f"chunked / unchunked collapse_perspective: {chunk_ratio:.2f}")


if __name__ == "__main__":
    main()
