"""The frozen encoder's feature cache: same finetuning with and without it, each image encoded once, refusals."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from letsmap.engine.feature_cache import FeatureCache
from letsmap.engine.preflight import RecipeRunError
from letsmap.engine.runner import ModelBuilders, letsmap_builders, run_recipe
from letsmap.plugin_manager import load_plugins
from letsmap.recipe import load_recipe
from tests.engine.engine_fixtures import TINY_REAL, final_weights, max_difference

# the tiny real recipe's finetuning alone on a tiny frozen DINOv2 (224 px: the lcm of its patch and stride 32)
FINETUNE_ON_VIT = [
    'model.backbone={kind = "dinov2", variant = "tiny", frozen = true}',
    "data.world.height=224",
    "data.world.width=224",
    "stages=[{name = 'finetune', mode = 'finetune', pretext = [{kind = 'bev_ce'}], epochs = 3, batch_size = 1, "
    "log_every = 1, optimizer = {lr = 0.01}}]",
]


def _finetune(out: Path, cache: Path, *overrides: str) -> list[int]:
    """Run the finetuning; the batch sizes of every encoder pass, in order."""
    plugins = load_plugins(autoload=False)
    recipe = load_recipe(TINY_REAL, plugins.registry, [f'data.cache="{cache}"', *FINETUNE_ON_VIT, *overrides]).recipe
    passes: list[int] = []

    def build_model(cfg: object, registry: object) -> torch.nn.Module:
        model = letsmap_builders().build_model(cfg, registry)
        model.backbone.encoder.register_forward_hook(  # not validate's shape check on the meta model
            lambda _, inputs, __: None if inputs[0].is_meta else passes.append(inputs[0].shape[0])
        )
        return model

    builders = ModelBuilders(build_model=build_model, build_pretexts=letsmap_builders().build_pretexts)
    run_recipe(recipe, plugins, out, builders=builders, show_progress=False)
    return passes


def _losses(out: Path) -> list[float]:
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    return [row["loss"] for row in rows if "loss" in row and "event" not in row]


@pytest.mark.slow
def test_cached_finetuning_matches_uncached_and_encodes_each_image_once(tmp_path: Path, tiny_cache: Path) -> None:
    plain = _finetune(tmp_path / "plain", tiny_cache)
    cached = _finetune(tmp_path / "cached", tiny_cache, "stages.0.feature_cache=true")
    assert len(_losses(tmp_path / "plain")) >= 6  # 3 epochs of at least two steps
    torch.testing.assert_close(_losses(tmp_path / "cached"), _losses(tmp_path / "plain"), rtol=0, atol=1e-5)
    assert max_difference(final_weights(tmp_path / "cached"), final_weights(tmp_path / "plain")) <= 1e-5
    shards = list((tmp_path / "cached" / "feature_cache").glob("*/*.safetensors"))
    assert sum(cached) == len(shards) < sum(plain)  # every image encoded once: the training frames and the val frames


def test_a_changed_image_or_encoder_is_another_key(tmp_path: Path) -> None:
    encoder = torch.nn.Conv2d(3, 2, 1)
    cache = FeatureCache.for_encoder(tmp_path, {"kind": "toy"}, encoder, "fp32")
    images = torch.rand(2, 3, 4, 4)
    computed: list[int] = []

    def compute(x: torch.Tensor) -> list[torch.Tensor]:
        computed.append(x.shape[0])
        return [encoder(x)]

    first = cache.maps(images, compute)
    changed = images.clone()
    changed[1, 0, 0, 0] += 1e-3
    again = cache.maps(changed, compute)
    assert computed == [2, 1]  # only the changed image is encoded again
    torch.testing.assert_close(again[0][0], first[0][0])
    with torch.no_grad():
        encoder.weight.add_(1.0)
    assert FeatureCache.for_encoder(tmp_path, {"kind": "toy"}, encoder, "fp32").folder != cache.folder
    assert FeatureCache.for_encoder(tmp_path, {"kind": "toy"}, encoder, "bf16").folder != cache.folder


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("data.augment.horizontal_flip=0.5", r"stages\.0\.feature_cache: data\.augment changes the pixels"),
        ("model.backbone.frozen=false", r"stages\.0\.feature_cache: the backbone's encoder trains"),
    ],
)
def test_the_cache_is_refused_when_pixels_or_the_encoder_change(
    tmp_path: Path, tiny_cache: Path, override: str, message: str
) -> None:
    with pytest.raises(RecipeRunError, match=message):
        _finetune(tmp_path / "run", tiny_cache, "stages.0.feature_cache=true", override)
