"""DINOv2 specifics: architecture sizes, masking semantics, pos-embed resampling, block choice."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from pydantic import ValidationError

from letsmap.backbone import dense_maps
from letsmap.builtins.backbones.dinov2 import DinoV2Config, arch_of, build_dinov2, default_out_blocks
from letsmap.builtins.backbones.vit import VisionTransformer, interpolate_pos_embed


@pytest.mark.slow
@pytest.mark.parametrize(
    ("variant", "parameters"),
    # Published sizes of the official hub models (ViT-S/B/L/g 14, with mask token).
    [("vits14", 22_056_576), ("vitb14", 86_580_480), ("vitl14", 304_368_640), ("vitg14", 1_136_480_768)],
)
def test_official_variants_have_the_published_parameter_counts(variant: str, parameters: int) -> None:
    with torch.device("meta"):
        encoder = VisionTransformer(arch_of(variant))
        with_registers = VisionTransformer(arch_of(f"{variant}_reg"))
    assert sum(p.numel() for p in encoder.parameters()) == parameters
    assert sum(p.numel() for p in with_registers.parameters()) == parameters + 4 * arch_of(variant).embed_dim


def tiny_encoder(variant: str) -> VisionTransformer:
    torch.manual_seed(0)
    encoder = VisionTransformer(arch_of(variant)).eval()
    with torch.no_grad():
        encoder.mask_token.normal_()
    return encoder


@pytest.mark.parametrize("variant", ["tiny", "tiny_reg"])
def test_mask_token_replaces_exactly_the_masked_patch_tokens(variant: str) -> None:
    encoder = tiny_encoder(variant)
    registers = encoder.arch.registers
    images = torch.randn(2, 3, 42, 70)
    mask = torch.rand(2, 3, 5, generator=torch.Generator().manual_seed(4)) < 0.5
    with torch.no_grad():
        plain, masked = encoder.embed(images, None), encoder.embed(images, mask)
    changed = (plain != masked).any(dim=-1)  # [N, 1 + R + h*w]
    expected = torch.zeros_like(changed)
    expected[:, 1 + registers :] = mask.flatten(1)
    assert torch.equal(changed, expected)
    arch = encoder.arch
    pos = interpolate_pos_embed(encoder.pos_embed, (3, 5), arch.interpolate_offset, arch.interpolate_antialias)
    want = (encoder.mask_token + pos[0, 1:]).expand(2, -1, -1)[mask.flatten(1)]  # mask token + its position
    assert torch.allclose(masked[:, 1 + registers :][mask.flatten(1)], want.detach())


def test_fully_masked_images_give_the_same_features() -> None:
    encoder = tiny_encoder("tiny")
    mask = torch.ones(1, 2, 2, dtype=torch.bool)
    with torch.no_grad():
        a = encoder(torch.rand(1, 3, 28, 28), mask, blocks=[1])[0]
        b = encoder(torch.rand(1, 3, 28, 28), mask, blocks=[1])[0]
    assert torch.equal(a, b)


def by_hand_on_visible_tokens(encoder: VisionTransformer, images: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Each image's grid of its last block from the cls, register and visible patch tokens alone (batch of one,
    plain loop over the blocks), masked patches zero: ``[N, D, h, w]``."""
    prefix = 1 + encoder.arch.registers
    grids = []
    for image, hidden in zip(images, mask.flatten(1), strict=True):
        tokens = encoder.embed(image[None], None)
        visible = (~hidden).nonzero()[:, 0]
        x = torch.cat([tokens[:, :prefix], tokens[:, prefix + visible]], dim=1)
        for block in encoder.blocks:
            x = block(x)
        dense = torch.zeros(hidden.numel(), x.shape[-1])
        dense[visible] = encoder.norm(x[0, prefix:])
        grids.append(dense.T.reshape(-1, *mask.shape[1:]))
    return torch.stack(grids)


@pytest.mark.parametrize("variant", ["tiny", "tiny_reg"])
@pytest.mark.parametrize("equal_counts", [True, False])
def test_dropping_masked_patches_equals_the_vit_on_the_visible_tokens_alone(variant: str, equal_counts: bool) -> None:
    """The MAE-style pass: equal visible counts per image (T-MAE's masks) and unequal ones (padded, never attended)."""
    encoder = tiny_encoder(variant)
    images = torch.randn(2, 3, 42, 70)
    generator = torch.Generator().manual_seed(5)
    if equal_counts:
        mask = torch.stack([torch.randperm(15, generator=generator) < 11 for _ in range(2)]).reshape(2, 3, 5)
    else:
        mask = torch.rand(2, 3, 5, generator=generator) < torch.tensor([0.3, 0.7])[:, None, None]
        assert mask[0].sum() != mask[1].sum()
    with torch.no_grad():
        dropped = encoder(images, mask, blocks=[1], drop_masked=True)[0]
        expected = by_hand_on_visible_tokens(encoder, images, mask)
    torch.testing.assert_close(dropped, expected, rtol=1e-5, atol=1e-5)
    assert torch.equal(dropped.abs().sum(1) == 0, mask)  # masked patches and only they are zero


def test_dropping_no_patch_is_the_unmasked_pass_and_the_backbone_field_selects_the_mode() -> None:
    encoder = tiny_encoder("tiny_reg")
    images = torch.randn(2, 3, 42, 70)
    mask = torch.rand(2, 3, 5, generator=torch.Generator().manual_seed(6)) < 0.5
    with torch.no_grad():
        plain = encoder(images, None, blocks=[1])[0]
        assert torch.equal(encoder(images, torch.zeros_like(mask), blocks=[1], drop_masked=True)[0], plain)
        tokens = encoder(images, mask, blocks=[1])[0]
        dropped = encoder(images, mask, blocks=[1], drop_masked=True)[0]
    assert DinoV2Config().masked_patches == "dropped"  # the paper
    for mode, expected in (("dropped", dropped), ("mask_token", tokens)):
        backbone = build_dinov2(DinoV2Config(variant="tiny_reg", masked_patches=mode)).eval()
        backbone.encoder.load_state_dict(encoder.state_dict())
        with torch.no_grad():
            grids = backbone.masked_encoder_maps(images, mask)
        assert torch.equal(grids[-1], expected)


def test_pos_embed_square_native_grid_is_unchanged_and_offset_is_applied() -> None:
    pos_embed = torch.randn(1, 1 + 16, 8)
    assert interpolate_pos_embed(pos_embed, (4, 4), 0.1, False) is pos_embed
    offset = interpolate_pos_embed(pos_embed, (3, 6), 0.1, False)
    plain = interpolate_pos_embed(pos_embed, (3, 6), 0.0, False)
    assert offset.shape == plain.shape == (1, 1 + 18, 8)
    assert torch.equal(offset[:, 0], pos_embed[:, 0])  # the cls position is never resampled
    # offset 0 is a plain bicubic resize to the target size
    grid = pos_embed[:, 1:].reshape(1, 4, 4, 8).permute(0, 3, 1, 2)
    resized = F.interpolate(grid, size=(3, 6), mode="bicubic").flatten(2).transpose(1, 2)
    assert torch.allclose(plain[:, 1:], resized)
    assert not torch.allclose(offset, plain, atol=1e-3)  # offset 0.1 samples other source positions


def test_register_variants_use_antialiased_offset_free_resampling() -> None:
    assert (arch_of("vitb14").interpolate_offset, arch_of("vitb14").interpolate_antialias) == (0.1, False)
    assert (arch_of("vitb14_reg").interpolate_offset, arch_of("vitb14_reg").interpolate_antialias) == (0.0, True)


def test_default_out_blocks_spread_over_the_depth() -> None:
    assert default_out_blocks(12) == (3, 7, 11)
    assert default_out_blocks(24) == (7, 15, 23)
    assert default_out_blocks(40) == (12, 26, 39)


def test_out_blocks_outside_the_model_are_refused() -> None:
    with pytest.raises(ValidationError, match="tiny has blocks 0..1"):
        DinoV2Config(variant="tiny", out_blocks=(0, 1, 2))


def test_features_come_from_the_configured_blocks() -> None:
    torch.manual_seed(0)
    backbone = build_dinov2(DinoV2Config(variant="tiny", out_blocks=(1, 0, 1))).eval()
    images = torch.rand(1, 3, 224, 224)
    with torch.no_grad():
        grids = backbone.encoder((images - backbone.pixel_mean) / backbone.pixel_std, None, blocks=[0, 1])
        features = backbone(images)
    expected = [backbone.neck[i](dense_maps(grids[b]), features[i].shape[-2:]) for i, b in enumerate((1, 0, 1))]
    assert all(torch.equal(f, e) for f, e in zip(features, expected, strict=True))


def test_paper_defaults() -> None:
    config = DinoV2Config()
    assert (config.variant, config.frozen, config.weights) == ("vitb14", True, None)


def test_a_custom_architecture_is_data_and_a_preset_is_one_such_value() -> None:
    """``variant = "custom"`` builds from the ``arch`` table; the tiny preset's values give the same model."""
    preset = arch_of("tiny_reg")
    config = DinoV2Config.model_validate({"kind": "dinov2", "variant": "custom", "arch": preset.model_dump()})
    torch.manual_seed(0)
    custom = build_dinov2(config).eval()
    torch.manual_seed(0)
    hub = build_dinov2(DinoV2Config(variant="tiny_reg")).eval()
    images = torch.rand(1, 3, 224, 224)
    with torch.no_grad():
        assert all(torch.equal(a, b) for a, b in zip(custom(images), hub(images), strict=True))
    wide = DinoV2Config.model_validate(
        {"variant": "custom", "arch": {"embed_dim": 48, "depth": 3, "heads": 4, "registers": 2, "pos_grid": 5,
                                       "interpolate_offset": 0.0, "interpolate_antialias": True}}
    )
    encoder = build_dinov2(wide).encoder
    assert encoder.register_tokens.shape == (1, 2, 48) and encoder.pos_embed.shape == (1, 26, 48)
    assert len(encoder.blocks) == 3 and wide.blocks() == (0, 1, 2)


def test_custom_needs_an_arch_and_presets_refuse_one() -> None:
    with pytest.raises(ValidationError, match="exactly when variant = 'custom'"):
        DinoV2Config(variant="custom")
    with pytest.raises(ValidationError, match="exactly when variant = 'custom'"):
        DinoV2Config.model_validate({"variant": "vitb14", "arch": arch_of("tiny").model_dump()})
    with pytest.raises(ValidationError, match="not a multiple of heads"):
        DinoV2Config.model_validate({"variant": "custom", "arch": {"embed_dim": 30, "depth": 1, "heads": 4}})


def test_sizes_that_are_not_multiples_of_the_patch_are_refused_as_the_official_code_does() -> None:
    encoder = tiny_encoder("tiny")
    with pytest.raises(ValueError, match="45x70 is not a multiple of the 14 px ViT patch"):
        encoder(torch.rand(1, 3, 45, 70), None, blocks=[0])
