"""Every LetsMap cost figure in one run (issue: recipes, quickstart, experiments and benchmarks).

Run: ``python bench/bench_letsmap.py [--threads 1] [--quick]``. Each case runs in a fresh
subprocess, so its peak memory (max RSS) is its own, and the script prints one table:

- paper: DINOv2 ViT-B/14 forward vs full BEV inference at 448x1344 (ratio), one pretraining
  step (photometric + T-MAE, batch 1, window 4, SkyEye's voxel grid): time, peak memory and its
  ratio to the backbone forward; one finetuning epoch (2 labelled frames, batch 1) with the frozen
  encoder's feature cache against one without (ratio);
- quickstart: training throughput (samples/s) of ``recipes/quickstart.toml``'s pretraining and
  finetuning steps on its own synthetic data;
- scaling: the quickstart pretraining step (T-MAE at mask ratio 0.75) with windows of 1, 2 and 4 timesteps, and with its
  voxel grid at 1.0 m and at 0.5 m (8x the voxels), i.e. how the cost grows with the work;
- allocator: the quickstart pretraining step with ``runtime.host_allocator = "system"`` against the
  default "keep_freed" (``letsmap.engine.host_memory``), each batch read in the loop as the runner reads
  it, three alternating pairs of processes of 20 steps: the ratio of each pair and the minor page faults
  per step.

``--quick`` shrinks the paper case to 224x448 with the tiny ViT (a smoke test of this script);
``--no-paper`` leaves the paper case out (the quickstart cases only, a few minutes).
The paper case's seconds are process CPU time (``bench_model.timed``), the others wall time.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_PAGE = ROOT / "docs" / "results" / "bench.md"
QUICKSTART = ROOT / "recipes" / "quickstart.toml"
MASKED = "stages.0.pretext.1.mask_ratio=0.75"  # a window of one frame has no later one: T-MAE reconstructs masked t0
SCALING = {
    "window 1": ["data.timesteps=[0]", MASKED],
    "window 2": ["data.timesteps=[0, 1]", MASKED],
    "window 4": ["data.timesteps=[0, 1, 2, 3]", MASKED],
    "voxels 1.0 m": ["data.timesteps=[0, 1, 2]", "model.voxel_grid.voxel_size=1.0", MASKED],
    "voxels 0.5 m": ["data.timesteps=[0, 1, 2]", "model.voxel_grid.voxel_size=0.5", MASKED],
}
ALLOCATORS = {"keep_freed": [], "system": ['runtime.host_allocator="system"']}
ALLOCATOR_PAIRS = 3


def quickstart_steps(
    overrides: list[str], stage_index: int, steps: int, read_in_loop: bool = False, recipe_path: Path = QUICKSTART
) -> dict[str, float]:
    """Seconds per optimiser step, samples/s and minor page faults per step of one stage of a recipe (the
    quickstart's) on its own data; the batches are read before the timed steps, or in the loop
    (``read_in_loop``, as the runner does)."""
    from resource import RUSAGE_SELF, getrusage

    from letsmap.data import collate
    from letsmap.engine.host_memory import configure_host_allocator
    from letsmap.engine.optim import build_optimizer
    from letsmap.model import build_model, build_pretexts
    from letsmap.parts import run_pretexts
    from letsmap.plugin_manager import load_plugins
    from letsmap.recipe import load_recipe

    plugins = load_plugins(autoload=False)
    recipe = load_recipe(recipe_path, plugins.registry, overrides).recipe
    configure_host_allocator(recipe.runtime.host_allocator)  # as the runner does
    stage = recipe.stages[stage_index]
    source = plugins.registry.build("dataset", recipe.data)
    model = build_model(recipe.model, plugins.registry)
    model.set_mode(stage.mode)
    model.train()
    tasks = build_pretexts(stage.pretext, plugins.registry)
    optimiser = build_optimizer([p for p in model.parameters() if p.requires_grad], stage.optimizer)  # the runner's
    ids = source.labelled_ids("train") if stage.mode == "finetune" else source.ids("train")

    def batch(i: int) -> object:
        return collate([source.window(ids[(i * stage.batch_size + j) % len(ids)]) for j in range(stage.batch_size)])

    read_before = None if read_in_loop else [batch(i) for i in range(steps + 1)]

    def step(i: int) -> None:
        optimiser.zero_grad()
        loaded = batch(i) if read_before is None else read_before[i]
        sum(out.loss for out in run_pretexts(model, tasks, loaded)).backward()
        optimiser.step()

    step(0)  # warm-up
    start, faults = time.perf_counter(), getrusage(RUSAGE_SELF).ru_minflt
    for i in range(1, steps + 1):
        step(i)
    seconds = (time.perf_counter() - start) / steps
    voxels = model.grid.nx * model.grid.ny * model.grid.nz
    faults_per_step = (getrusage(RUSAGE_SELF).ru_minflt - faults) / steps
    return {"step_s": seconds, "samples_per_s": stage.batch_size / seconds, "voxels": voxels,
            "faults_per_step": faults_per_step}  # fmt: skip


def run_case(name: str, quick: bool) -> dict[str, float]:
    """One case, in this process."""
    from resource import RUSAGE_SELF, getrusage

    if name == "paper":
        sys.path.insert(0, str(Path(__file__).parent))
        from bench_model import measure_paper

        size, variant = ((224, 448), "tiny") if quick else ((448, 1344), "vitb14")
        result = measure_paper(*size, variant, window=4, repeats=2)
    elif name in ("quickstart pretrain", "quickstart finetune"):
        result = quickstart_steps([], 0 if name.endswith("pretrain") else 1, steps=3 if quick else 10)
    elif name.startswith("allocator"):
        result = quickstart_steps(ALLOCATORS[name.split()[1]], 0, steps=3 if quick else 20, read_in_loop=True)
    else:
        result = quickstart_steps(SCALING[name], 0, steps=2 if quick else 5)
    return result | {"peak_gib": getrusage(RUSAGE_SELF).ru_maxrss / 2**20}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1, help="torch threads in every case (1: least noise)")
    parser.add_argument("--quick", action="store_true", help="shrink the paper case (smoke test)")
    parser.add_argument("--no-paper", action="store_true", help="leave the paper case out")
    parser.add_argument("--out", type=Path, help=f"the page to write (default {DEFAULT_PAGE}; none with --quick)")
    parser.add_argument("--case", help=argparse.SUPPRESS)  # internal: run one case, print JSON
    args = parser.parse_args()
    load_before = os.getloadavg()
    torch.set_num_threads(args.threads)
    if args.case:
        print(json.dumps(run_case(args.case, args.quick)))
        return
    pairs = [f"allocator {name} {k}" for k in range(1, ALLOCATOR_PAIRS + 1) for name in ALLOCATORS]
    cases = ["paper"] * (not args.no_paper) + ["quickstart pretrain", "quickstart finetune", *SCALING, *pairs]
    results = {}
    for name in cases:
        command = [sys.executable, __file__, "--case", name, "--threads", str(args.threads)] + ["--quick"] * args.quick
        done = subprocess.run(command, capture_output=True, text=True, check=False)
        if done.returncode != 0:
            raise SystemExit(f"case '{name}' failed:\n{done.stderr}")
        results[name] = json.loads(done.stdout.strip().splitlines()[-1])
        print(f"{name}: {results[name]}", file=sys.stderr)
    lines = [f"threads {args.threads}, torch {torch.__version__}, {'quick' if args.quick else 'full'} run"]
    if "paper" in results:
        lines += paper_lines(results["paper"])
    lines += ["| case | voxels | step (s) | samples/s | peak RSS (GiB) | step / window 1 |",
              "|---|---|---|---|---|---|"]
    unit = results["window 1"]["step_s"]
    for name in [case for case in cases if case != "paper" and case not in pairs]:
        r = results[name]
        lines.append(f"| {name} | {r['voxels']} | {r['step_s']:.3f} | {r['samples_per_s']:.2f} | {r['peak_gib']:.2f} | "
                     f"{r['step_s'] / unit:.2f} |")  # fmt: skip
    lines += allocator_lines(results)
    print("\n".join(lines))
    out = args.out if args.out is not None else (None if args.quick else DEFAULT_PAGE)
    if out is not None:
        write_page(out, lines, args, load_before)


def write_page(out: Path, lines: list[str], args: argparse.Namespace, load_before: tuple[float, ...]) -> None:
    """The benchmark's one page, replaced on every run: command, date, machine, load, then the output."""
    from timing import machine

    flags = f" --threads {args.threads}" + " --quick" * args.quick + " --no-paper" * args.no_paper
    load = ", ".join(f"{a:.2f} -> {b:.2f}" for a, b in zip(load_before, os.getloadavg(), strict=True))
    page = [
        "# Benchmarks",
        "",
        f"Generated by `python bench/bench_letsmap.py{flags}` on {time.strftime('%Y-%m-%d')}; every case in its own",
        "subprocess, random weights. The paper case's seconds are CPU seconds of its process (one thread), the other",
        "cases wall-clock seconds: compare ratios measured in one run, not seconds across machines.",
        "",
        f"Machine: {machine()}; load average (1 / 5 / 15 min) before -> after: {load}.",
        "",
        "```",
        *lines,
        "```",
        "",
    ]
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(page), encoding="utf-8")
    print(f"page: {out}", file=sys.stderr)


def allocator_lines(results: dict[str, dict[str, float]]) -> list[str]:
    """The allocator case: step time and page faults of each pair, and the ratios system / keep_freed."""
    ratios, lines = [], []
    for k in range(1, ALLOCATOR_PAIRS + 1):
        kept, system = results[f"allocator keep_freed {k}"], results[f"allocator system {k}"]
        ratios.append(system["step_s"] / kept["step_s"])
        lines.append(f"allocator pair {k}: keep_freed {kept['step_s']:.3f} s/step ({kept['faults_per_step']:.0f} page "
                     f"faults per step), system {system['step_s']:.3f} s/step ({system['faults_per_step']:.0f}), "
                     f"ratio {ratios[-1]:.2f}")  # fmt: skip
    lines.append(f"quickstart: pretraining step with the system allocator / with keep_freed, median of "
                 f"{ALLOCATOR_PAIRS} pairs: {sorted(ratios)[len(ratios) // 2]:.2f}")  # fmt: skip
    return lines


def paper_lines(paper: dict[str, float]) -> list[str]:
    """The paper case's lines: the ratios against their targets."""
    return [
        f"paper: backbone forward {paper['backbone_s']:.2f} s, BEV inference {paper['bev_inference_s']:.2f} s, "
        f"ratio {paper['bev_over_backbone']:.2f} (target <= 1.3)",
        f"paper: pretraining step {paper['pretrain_step_s']:.2f} s, peak memory {paper['peak_gib']:.2f} GiB "
        f"(target < 16), {paper['voxels']} voxels",
        f"paper: pretraining step / backbone forward {paper['step_over_backbone']:.2f} (target <= 3.5)",
        f"paper: finetuning epoch ({paper['finetune_frames']} frames) {paper['finetune_epoch_s']:.2f} s, with the "
        f"feature cache {paper['finetune_epoch_cached_s']:.2f} s, ratio {paper['cached_over_uncached']:.2f} "
        "(target <= 0.25)",
    ]


if __name__ == "__main__":
    main()
