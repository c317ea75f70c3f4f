"""bf16 autocast on CPU: one training step of every built-in part (the fp16 error recommends bf16 on CPU)."""

from __future__ import annotations

import pytest
import torch

from letsmap.data.batch import Batch
from letsmap.engine.precision import MixedPrecision
from letsmap.model import build_model, build_pretexts
from letsmap.parts import run_pretexts
from letsmap.registry import Registry
from tests.model.tiny import model_section, pretext_config

PRETRAIN = [{"kind": "photometric", "num_patches": 4}, {"kind": "tmae", "mask_patch": 32}, {"kind": "depth_supervised"}]
FINETUNE = [{"kind": "bev_ce"}]


@pytest.mark.parametrize("lifting", ["uniform", "depth_distribution"])
def test_one_bf16_training_step_on_cpu_updates_the_weights(registry: Registry, street: Batch, lifting: str) -> None:
    """resnet + bifpn + density + masked_conv + the lifting + rgb and bev heads, every pretext."""
    torch.manual_seed(0)
    model = build_model(model_section(registry, lifting={"kind": lifting}), registry)
    precision = MixedPrecision("bf16", torch.device("cpu"))
    for mode, tasks in (("pretrain", PRETRAIN), ("finetune", FINETUNE)):
        model.set_mode(mode)
        pretexts = build_pretexts([pretext_config(registry, task) for task in tasks], registry)
        params = [p for p in model.parameters() if p.requires_grad]
        before = [p.detach().clone() for p in params]
        optimizer = torch.optim.SGD(params, lr=1e-2)
        with precision.autocast():
            loss = sum(out.loss for out in run_pretexts(model, pretexts, street))
        assert torch.isfinite(loss), mode
        precision.backward(loss)
        precision.step(optimizer)
        assert any(not torch.equal(b, p) for b, p in zip(before, params, strict=True)), mode


@pytest.mark.parametrize("kind", ["dinov2", "efficientnet", "resnet"])
def test_every_backbone_kind_runs_forward_and_backward_under_cpu_bf16(registry: Registry, kind: str) -> None:
    spec = registry.spec("backbone", kind)
    backbone = registry.build("backbone", spec.config(variant="tiny", frozen=False))
    m, g = backbone.input_multiple, backbone.mask_granularity
    images, mask = torch.rand(2, 3, m, 2 * m), torch.rand(2, m // g, 2 * m // g) < 0.5
    with MixedPrecision("bf16", torch.device("cpu")).autocast():
        maps = backbone(images, mask)
    sum(f.float().mean() for f in maps).backward()
    assert all(torch.isfinite(f).all() for f in maps)
