"""Each pathway reads the backbone levels its recipe names (``model.<pathway>.strides``): a semantic
pathway at stride 2 beside a geometric one at strides 4-32, on one backbone pass per pathway."""

from __future__ import annotations

import pytest
import torch

from letsmap.data.batch import Batch
from letsmap.model import build_model
from letsmap.registry import Registry
from tests.model.tiny import TINY_MODEL, model_section

FINE_RESNET = {"kind": "resnet", "variant": "tiny", "frozen": False, "finest_stride": 2}


@pytest.mark.parametrize(("finest", "strides"), [(8, (8, 16, 32)), (4, (4, 8, 16, 32)), (2, (2, 4, 8, 16, 32))])
def test_resnet_gives_maps_from_its_finest_stride_on(registry: Registry, finest: int, strides: tuple) -> None:
    config = registry.spec("backbone", "resnet").config(variant="tiny", finest_stride=finest)
    backbone = registry.build("backbone", config)
    maps = backbone(torch.rand(1, 3, 64, 128))
    assert backbone.strides == strides
    expected = [(1, c, 64 // s, 128 // s) for c, s in zip(backbone.channels, strides, strict=True)]
    assert [tuple(m.shape) for m in maps] == expected


def test_each_pathway_reads_the_levels_it_names(registry: Registry, street: Batch) -> None:
    model = build_model(model_section(
        registry, backbone=FINE_RESNET,
        geometric={**TINY_MODEL["geometric"], "strides": [4, 8, 16, 32]},
        semantic={**TINY_MODEL["semantic"], "strides": [2, 4, 8, 16, 32]},
    ), registry)
    assert model.geometric.adapter.out_stride == 4 and model.semantic.adapter.out_stride == 2
    assert model.lifted_stride == 2
    features = model.pathway_features(street.images[:, 0, 0])
    assert features["geometric"].shape[-2:] == (64 // 4, 192 // 4)
    assert features["semantic"].shape[-2:] == (64 // 2, 192 // 2)
    assert model.predict_bev(street).logits.shape == (1, 8, 16, 16)


def test_unset_strides_read_every_level(registry: Registry) -> None:
    model = build_model(model_section(registry, backbone=FINE_RESNET), registry)
    assert model.geometric.adapter.out_stride == model.semantic.adapter.out_stride == 2


def test_a_stride_the_backbone_does_not_give_is_named(registry: Registry) -> None:
    section = model_section(registry, semantic={**TINY_MODEL["semantic"], "strides": [2, 8]})  # finest_stride 8
    named = r"model\.semantic\.strides: the backbone gives maps at strides \[8, 16, 32\], not \[2\]"
    with pytest.raises(ValueError, match=named):
        build_model(section, registry)
