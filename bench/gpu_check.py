"""The GPU check a lent device runs in under five minutes: does the paper configuration train on CUDA in bf16?

Run: ``python bench/gpu_check.py [--out DIR]`` (``bench/gpu_check.sh`` wraps it with a time limit). Random
weights, random windows (no dataset, no DINOv2 checkpoint needed). It prints, and writes to
``DIR/gpu_check.md``:

1. parity: the tiny DINOv2 model's BEV logits and depth on one small window, CUDA fp32 (TF32 off) against
   CPU fp32 and CUDA bf16 autocast against CUDA fp32 (largest absolute difference over the logits' range);
2. the paper configuration (``bench_model.paper_model``: DINOv2 ViT-B/14 frozen, 448 x 1344, window 4 x 2
   cameras, SkyEye's voxel grid) in bf16 autocast: one pretraining step (photometric + T-MAE forward and
   backward, AdamW step), one finetuning step (BEV cross-entropy), their losses and peak GPU memory, and the
   paper benchmark's ratios (BEV inference / backbone forward, pretraining step / backbone forward);
3. the engine on CUDA: ``letsmap recipe run`` of the tiny real recipe with ``runtime.device = "cuda"`` and
   ``runtime.precision = "bf16"`` (both stages, checkpoints, evaluation), its exit code and wall time.

Any non-finite loss or gradient, a parity gap over its limit or a failing run makes the exit code 1.
``--device cpu --quick`` runs the same code on the CPU with the tiny model (a smoke test of this script;
parity and the engine run need CUDA and are left out there).
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
from bench_model import paper_model, random_window  # noqa: E402
from timing import machine, seconds  # noqa: E402

from letsmap.engine.optim import build_optimizer  # noqa: E402
from letsmap.model import build_pretexts  # noqa: E402
from letsmap.parts import run_pretexts  # noqa: E402
from letsmap.plugin_manager import load_plugins  # noqa: E402
from letsmap.recipe import OptimizerConfig  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TINY_RECIPE = ROOT / "tests" / "engine" / "tiny_real.toml"
PARITY_LIMIT = {"cuda fp32 vs cpu fp32": 1e-3, "cuda bf16 vs cuda fp32": 0.1}  # of the logits' range


def parity(registry: object) -> dict[str, float]:
    """Largest BEV-logit and depth difference over the logits' / depths' range, on a 224 x 448 window."""
    torch.backends.cuda.matmul.allow_tf32 = False
    torch.backends.cudnn.allow_tf32 = False
    torch.manual_seed(0)
    model = paper_model(registry, "tiny").eval()
    batch = random_window(224, 448, 1, cameras=1)
    with torch.no_grad():
        cpu_bev, cpu_depth = model.predict_bev_and_depth(batch)
        model.cuda()
        on_gpu = batch.to(torch.device("cuda"))
        gpu_bev, gpu_depth = model.predict_bev_and_depth(on_gpu)
        with torch.autocast("cuda", dtype=torch.bfloat16):
            half_bev, half_depth = model.predict_bev_and_depth(on_gpu)

    def gap(a: torch.Tensor, b: torch.Tensor) -> float:
        a, b = a.float().cpu(), b.float().cpu()
        return float((a - b).abs().max() / (b.max() - b.min()).clamp(min=1e-12))

    return {
        "cuda fp32 vs cpu fp32": max(gap(gpu_bev.logits, cpu_bev.logits), gap(gpu_depth, cpu_depth)),
        "cuda bf16 vs cuda fp32": max(gap(half_bev.logits, gpu_bev.logits), gap(half_depth, gpu_depth)),
    }


def paper_steps(registry: object, device: torch.device, quick: bool) -> dict[str, float]:
    """One bf16 pretraining and one finetuning step of the paper configuration, and the benchmark's ratios."""
    torch.manual_seed(0)
    (height, width), variant = ((224, 448), "tiny") if quick else ((448, 1344), "vitb14")
    model = paper_model(registry, variant).to(device)
    batch = random_window(height, width, 2 if quick else 4).to(device)
    reference = batch.images[:, 0, 0]
    model.eval()
    with torch.no_grad(), torch.autocast(device.type, dtype=torch.bfloat16):
        model.backbone(reference), model.predict_bev(batch)  # warm-up
        backbone_s = min(seconds(lambda: model.backbone(reference), device) for _ in range(3))
        bev_s = min(seconds(lambda: model.predict_bev(batch), device) for _ in range(3))

    results = {"backbone_s": backbone_s, "bev_inference_s": bev_s, "bev_over_backbone": bev_s / backbone_s}
    results |= two_steps(model, registry, "pretrain", ("photometric", "tmae"), batch, device)
    grid = model.grid
    labelled = random_window(height, width, 1, cameras=1, bev=(grid.nz, grid.nx)).to(device)
    results |= two_steps(model, registry, "finetune", ("bev_ce",), labelled, device)
    results["step_over_backbone"] = results["pretrain_step_s"] / backbone_s
    return results


def two_steps(
    model: torch.nn.Module, registry: object, mode: str, kinds: tuple[str, ...], window: object, device: torch.device
) -> dict[str, float]:
    """Two optimiser steps of ``mode`` in bf16 autocast (the first allocates, the second is timed): the last loss,
    whether every loss and gradient is finite, the step's seconds and the peak GPU memory."""
    model.set_mode(mode)
    model.train()
    tasks = build_pretexts([registry.spec("pretext", kind).config() for kind in kinds], registry)
    params = [p for p in model.parameters() if p.requires_grad]
    optimiser = build_optimizer(params, OptimizerConfig())
    losses: list[float] = []

    def step() -> None:
        optimiser.zero_grad(set_to_none=True)
        with torch.autocast(device.type, dtype=torch.bfloat16):
            loss = sum(out.loss for out in run_pretexts(model, tasks, window))
        loss.backward()
        optimiser.step()
        losses.append(float(loss.detach()))

    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats()
    step()
    step_s = seconds(step, device)
    grads = [p.grad for p in params if p.grad is not None]
    return {
        f"{mode}_loss": losses[-1],
        f"{mode}_finite": all(math.isfinite(v) for v in losses) and all(bool(g.isfinite().all()) for g in grads),
        f"{mode}_step_s": step_s,
        f"{mode}_peak_gib": torch.cuda.max_memory_allocated() / 2**30 if device.type == "cuda" else float("nan"),
    }


def engine_run(out: Path) -> dict[str, float]:
    """``letsmap recipe run`` of the tiny real recipe on CUDA in bf16: exit code and wall seconds."""
    command = [sys.executable, "-m", "letsmap.cli", "--no-plugins", "recipe", "run", str(TINY_RECIPE),
               f'--set=data.cache="{out / "tiny-world"}"', '--set=runtime.device="cuda"',
               '--set=runtime.precision="bf16"', "--out", str(out / "tiny-cuda")]  # fmt: skip
    start = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        print(done.stdout[-3000:] + done.stderr[-3000:], file=sys.stderr)
    return {"engine_exit": done.returncode, "engine_s": time.perf_counter() - start}


def report(results: dict[str, float], device: str, quick: bool) -> tuple[str, bool]:
    """The markdown page and whether every check passed."""
    ok = bool(results["pretrain_finite"] and results["finetune_finite"])
    lines = ["# GPU check", "", f"Command: `python bench/gpu_check.py{' --quick' if quick else ''}`; device: {device}",
             f"host: {machine()}", "", "| check | value | limit | ok |", "|---|---|---|---|"]  # fmt: skip
    for name, limit in PARITY_LIMIT.items():
        if name in results:
            passed = results[name] <= limit
            ok &= passed
            lines.append(f"| parity: {name} (max gap / range) | {results[name]:.2e} | {limit:g} | {passed} |")
    for mode in ("pretrain", "finetune"):
        peak = results[f"{mode}_peak_gib"]
        memory = f", peak {peak:.2f} GiB" if math.isfinite(peak) else ""
        lines.append(f"| {mode} step, bf16 | {results[f'{mode}_step_s']:.3f} s, loss {results[f'{mode}_loss']:.4f}"
                     f"{memory} | finite | {results[f'{mode}_finite']} |")  # fmt: skip
    ratios = (("BEV inference", "bev_over_backbone", 1.3), ("pretraining step", "step_over_backbone", 3.5))
    for name, key, target in ratios:
        lines.append(f"| {name} / backbone forward | {results[key]:.2f} | {target} (the CPU target) | - |")
    if "engine_exit" in results:
        passed = results["engine_exit"] == 0
        ok &= passed
        lines.append(f"| tiny recipe run, cuda bf16 | exit {results['engine_exit']}, {results['engine_s']:.1f} s | "
                     f"exit 0 | {passed} |")  # fmt: skip
    return "\n".join(lines) + "\n", ok


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda", choices=["cuda", "cpu"])
    parser.add_argument("--quick", action="store_true", help="the tiny model at 224 x 448 (a smoke test)")
    parser.add_argument("--out", type=Path, default=Path(os.environ.get("OUT", ".")), help="where gpu_check.md goes")
    args = parser.parse_args()
    if args.device == "cuda" and not torch.cuda.is_available():
        raise SystemExit("gpu_check: no CUDA device here (torch.cuda.is_available() is false); nothing was checked")
    device = torch.device(args.device)
    registry = load_plugins(autoload=False).registry
    results: dict[str, float] = {}
    if device.type == "cuda":
        results |= parity(registry)
    results |= paper_steps(registry, device, args.quick)
    if device.type == "cuda":
        with tempfile.TemporaryDirectory() as folder:
            results |= engine_run(Path(folder))
    name = torch.cuda.get_device_name() if device.type == "cuda" else "cpu"
    page, ok = report(results, name, args.quick)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "gpu_check.md").write_text(page, encoding="utf-8")
    print(page)
    raise SystemExit(0 if ok else 1)


if __name__ == "__main__":
    main()
