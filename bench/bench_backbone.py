"""Speed of the DINOv2 ViT-B/14 backbone at the paper's KITTI-360 size, against HF transformers.

Run: ``python bench/bench_backbone.py [--device cuda] [--height 448 --width 1344] [--repeats 2]``.
Random weights, batch 1, inference mode, contenders interleaved, best of ``--repeats`` (the first
call's one-off costs drop out). Prints, in one run on the same input:

- our ViT-B/14 encoder (12 blocks, three normed intermediate grids) vs HF ``Dinov2Model``
  (12 blocks + final norm): the ratio ours / HF (target <= 1.0);
- our whole backbone (encoder + reassembly to strides 8/16/32);
- the backbone's share of a full inference (``LetsMapModel.predict_bev`` built from the paper's
  default plugins), when every plugin it needs is installed; otherwise the reason it was skipped.

Needs ``transformers`` (the ``reference`` extra). No thresholds: read the ratios.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import torch
from timing import seconds

from letsmap.builtins.backbones.dinov2 import DinoV2Config, build_dinov2

# The model section of a LetsMap recipe with the paper's pathways (plugin defaults otherwise).
PAPER_MODEL = {
    "backbone": {"kind": "dinov2", "variant": "vitb14"},
    "geometric": {"adapter": {"kind": "bifpn"}, "field": {"kind": "density"}},
    "semantic": {"adapter": {"kind": "masked_conv"}},
    "lifting": {"kind": "uniform"},
    "heads": {"bev": {"kind": "bev"}},
}


def hf_vitb14(device: torch.device) -> torch.nn.Module:
    from transformers import Dinov2Config, Dinov2Model

    config = Dinov2Config(hidden_size=768, num_hidden_layers=12, num_attention_heads=12, image_size=518, patch_size=14)
    return Dinov2Model(config).to(device).eval()


def full_inference(images: torch.Tensor) -> Callable[[], object]:
    """``predict_bev`` of the paper's model on ``images [1, 3, H, W]``; raises if a plugin is missing."""
    from letsmap.data.batch import Batch
    from letsmap.model import build_model
    from letsmap.plugin_manager import load_plugins
    from letsmap.recipe import recipe_model

    registry = load_plugins(autoload=False).registry
    model_section = recipe_model(registry).model_fields["model"].annotation
    model = build_model(model_section.model_validate(PAPER_MODEL), registry).to(images.device).eval()
    model.set_mode("finetune")
    _, _, h, w = images.shape
    intrinsics = torch.tensor([[552.6 * w / 1408, 0, w / 2], [0, 552.6 * w / 1408, h / 2], [0, 0, 1]])
    batch = Batch(
        images=images[:, None, None],
        intrinsics=intrinsics[None, None].to(images.device),
        cam_to_ego=torch.eye(4)[None, None].to(images.device),
        ego_poses=torch.eye(4, dtype=torch.float64)[None, None, None].to(images.device),
        sample_ids=["bench"],
    )
    return lambda: model.predict_bev(batch)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--height", type=int, default=448)
    parser.add_argument("--width", type=int, default=1344)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    device = torch.device(args.device)
    torch.manual_seed(0)

    backbone = build_dinov2(DinoV2Config(variant="vitb14")).to(device).eval()
    reference = hf_vitb14(device)
    images = torch.rand(1, 3, args.height, args.width, device=device)
    normalised = (images - backbone.pixel_mean) / backbone.pixel_std
    runs = {
        "ours: ViT-B/14 encoder": lambda: backbone.encoder(normalised, None, backbone.out_blocks),
        "HF Dinov2Model": lambda: reference(pixel_values=normalised),
        "ours: whole backbone": lambda: backbone(images),
    }
    try:
        runs["full inference (predict_bev)"] = full_inference(images)
    except Exception as error:  # report why, do not guess a number
        print(f"full inference skipped ({type(error).__name__}: {error})")
    with torch.inference_mode():
        times: dict[str, list[float]] = {name: [] for name in runs}
        for _ in range(args.repeats):  # interleaved, so load from other processes hits every contender alike
            for name, fn in runs.items():
                times[name].append(seconds(fn, device))
    best = {name: min(t) for name, t in times.items()}
    print(f"device {device}, input 1x3x{args.height}x{args.width}, {torch.get_num_threads()} threads, "
          f"best of {args.repeats}")  # fmt: skip
    for name, t in best.items():
        print(f"  {name:<30} {t * 1000:9.1f} ms")
    encoder, whole = best["ours: ViT-B/14 encoder"], best["ours: whole backbone"]
    print(f"ratio ours/HF (encoder vs Dinov2Model): {encoder / best['HF Dinov2Model']:.3f}")
    print(f"reassembly share of our backbone: {1 - encoder / whole:.3f}")
    if "full inference (predict_bev)" in best:
        print(f"backbone share of a full inference: {whole / best['full inference (predict_bev)']:.3f}")


if __name__ == "__main__":
    main()
