"""ONNX Runtime vs PyTorch: CPU inference time of the BEV path and parity, on one checkpoint, in one run.

Run: ``python bench/bench_onnx.py --checkpoint runs/quickstart/checkpoints/finetune/final.safetensors
[--clip town.mp4] [--threads 1] [--repeats 20]``. The checkpoint is exported (``letsmap export``'s code,
into a temporary folder); both runtimes then predict the same frames (the clip's, fitted to the training
camera, else seeded noise) with the same thread count, alternating frame by frame so load on a shared
machine hits both alike. Prints median seconds per frame of each, their ratio (ONNX Runtime / PyTorch;
target <= 0.8), the largest logit difference and the argmax agreement over all frames.
"""

from __future__ import annotations

import argparse
import itertools
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from letsmap.deploy.bev_images import fit_to_camera
from letsmap.deploy.onnx_export import export_onnx
from letsmap.deploy.onnx_runtime import OnnxPredictor
from letsmap.deploy.predictor import torch_predictor
from letsmap.deploy.video import open_clip
from letsmap.plugin_manager import load_plugins


def frames(clip: Path | None, predictor: object, count: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Model inputs: the clip's first ``count`` frames fitted to the camera, or seeded noise."""
    camera = predictor.camera  # type: ignore[attr-defined]
    if clip is None:
        rng = np.random.default_rng(0)
        noise = [rng.random((3, camera.height, camera.width), dtype=np.float32) for _ in range(count)]
        return [(image, camera.intrinsics) for image in noise]
    decoded = itertools.islice(open_clip(clip).frames(), count)
    return [fit_to_camera(rgb, camera, None, "cover_crop") for rgb in decoded]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, required=True, help="a finetuned .safetensors checkpoint")
    parser.add_argument("--clip", type=Path, help="frames to predict (video or folder); default: seeded noise")
    parser.add_argument("--threads", type=int, default=1, help="threads of both runtimes")
    parser.add_argument("--repeats", type=int, default=20, help="frames timed per runtime")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    plugins = load_plugins(autoload=False)
    with tempfile.TemporaryDirectory() as folder:
        report = export_onnx(args.checkpoint, Path(folder) / "model.onnx", plugins)
        runtimes = {"pytorch": torch_predictor(args.checkpoint, plugins, "cpu"),
                    "onnxruntime": OnnxPredictor(report.path, threads=args.threads)}  # fmt: skip
        inputs = frames(args.clip, runtimes["pytorch"], args.repeats)
        seconds: dict[str, list[float]] = {name: [] for name in runtimes}
        logits: dict[str, list[np.ndarray]] = {name: [] for name in runtimes}
        for predictor in runtimes.values():  # warm-up
            predictor.bev_logits(*inputs[0])
        for image, intrinsics in inputs:
            for name, predictor in runtimes.items():
                start = time.perf_counter()
                logits[name].append(predictor.bev_logits(image, intrinsics))
                seconds[name].append(time.perf_counter() - start)
    expected, actual = np.stack(logits["pytorch"]), np.stack(logits["onnxruntime"])
    median = {name: statistics.median(values) for name, values in seconds.items()}
    camera = runtimes["pytorch"].camera
    print(f"threads {args.threads}, torch {torch.__version__}, image {camera.height}x{camera.width}, "
          f"{len(inputs)} frames ({'clip' if args.clip else 'noise'}), checkpoint {args.checkpoint.name}")  # fmt: skip
    print(f"PyTorch {median['pytorch'] * 1e3:.1f} ms/frame, ONNX Runtime {median['onnxruntime'] * 1e3:.1f} ms/frame, "
          f"ratio {median['onnxruntime'] / median['pytorch']:.2f} (target <= 0.8)")  # fmt: skip
    print(f"parity: max abs difference {np.abs(expected - actual).max():.2e} (<= 1e-4), argmax agreement "
          f"{(expected.argmax(1) == actual.argmax(1)).mean():.4%} (>= 99.9 %)")  # fmt: skip


if __name__ == "__main__":
    main()
