"""Input-pipeline throughput of the kitti360 plugin at the paper's 448x1344, window 4.

Writes a KITTI-360 + KITTI-360-BEV tree at the real image sizes (rectified 376x1408, fisheye
1400x1400, noisy PNGs) into a temporary folder, then times windows read in-process and through
a DataLoader with workers. Run: ``python bench/bench_data.py [--workers N]``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import torch
from torch.utils.data import DataLoader

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository root: tests.data

from letsmap.builtins.datasets.kitti360 import Kitti360Config, build_kitti360  # noqa: E402
from letsmap.data import collate  # noqa: E402
from letsmap.data.source import WindowDataset  # noqa: E402
from tests.data.kitti360_tree import write_tree  # noqa: E402


def samples_per_second(loader: DataLoader, batches: int) -> float:
    iterator = iter(loader)
    next(iterator)  # worker start-up and first decode are not throughput
    start, count = time.perf_counter(), 0
    for _ in range(batches):
        count += len(next(iterator).sample_ids)
    return count / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--batches", type=int, default=6)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        tree = write_tree(Path(folder), image_size=(376, 1408), fisheye_size=(1400, 1400), frames=range(0, 12),
                          unposed=(), bev_shape=(704, 768), noise=True)
        for cameras in (["image_00"], ["image_00", "image_02", "image_03"]):
            start = time.perf_counter()
            source = build_kitti360(Kitti360Config(root=tree.root, bev_root=tree.bev_root, cameras=cameras,
                                                   timesteps=[0, 1, 2, 3], image_size=(448, 1344), val_sequences=[]))
            index_s = time.perf_counter() - start
            ids = source.ids("train") * 4
            rates = {}
            for workers in (0, args.workers):
                loader = DataLoader(WindowDataset(source, ids), batch_size=2, num_workers=workers, collate_fn=collate,
                                    pin_memory=torch.cuda.is_available(), shuffle=False)
                rates[workers] = samples_per_second(loader, args.batches)
            print(f"cameras={cameras} window=4 448x1344: index+calibration {index_s:.2f} s; "
                  f"{rates[0]:.2f} samples/s in-process, {rates[args.workers]:.2f} samples/s with "
                  f"{args.workers} workers (ratio {rates[args.workers] / rates[0]:.2f})")


if __name__ == "__main__":
    main()
