"""Our DINOv2 against HF transformers' implementation (an independent one), on a non-square input.

Random weights are written in HF's on-disk layout (``save_pretrained``) and in the official
layout, loaded through ``load_checkpoint``, and the patch features compared with HF's to 1e-4.

Where HF and the official code differ, the official code wins: HF's ``Dinov2Model`` resizes
the positional embedding straight to the patch grid, the official non-register models use scale
factors ``(n + 0.1) / M``. For those, HF is compared with its resampling replaced by the
official rule (written out below from the DINOv2 source's description), and the test also
checks that unpatched HF really does differ. HF's register model resizes like the official
register models (size, antialiased), so it is compared as is.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import torch.nn.functional as F

from letsmap.builtins.backbones.dinov2 import DinoV2Backbone, arch_of
from letsmap.builtins.backbones.dinov2_checkpoints import hf_to_official
from letsmap.builtins.backbones.vit import VisionTransformer, VitArch

transformers = pytest.importorskip("transformers")

DIM, DEPTH, HEADS, POS_GRID = 32, 2, 2, 4  # the tiny variant
IMAGE_HW = (42, 70)  # 3 x 5 patches from a 4 x 4 positional grid: shrink one axis, grow the other


def randomise(module: torch.nn.Module, seed: int) -> None:
    """Non-trivial weights everywhere (HF's init leaves LayerScale at 1 and biases at 0)."""
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for param in module.parameters():
            param.copy_(torch.randn(param.shape, generator=generator) * 0.3)


def hf_model(registers: int, swiglu: bool) -> torch.nn.Module:
    common = dict(
        hidden_size=DIM, num_hidden_layers=DEPTH, num_attention_heads=HEADS, image_size=14 * POS_GRID,
        patch_size=14, layer_norm_eps=1e-6, use_swiglu_ffn=swiglu, attn_implementation="eager",
    )  # fmt: skip
    if registers:
        config = transformers.Dinov2WithRegistersConfig(num_register_tokens=registers, **common)
        model = transformers.Dinov2WithRegistersModel(config)
    else:
        model = transformers.Dinov2Model(transformers.Dinov2Config(**common))
    randomise(model, seed=7)
    return model.eval()


def official_pos_embed(pos_embed: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """The official non-register rule: bicubic with scale factors ((h + 0.1)/M, (w + 0.1)/M)."""
    m = int((pos_embed.shape[1] - 1) ** 0.5)
    grid = pos_embed[:, 1:].reshape(1, m, m, -1).permute(0, 3, 1, 2)
    grid = F.interpolate(grid, scale_factor=((h + 0.1) / m, (w + 0.1) / m), mode="bicubic")
    return torch.cat([pos_embed[:, :1], grid.flatten(2).transpose(1, 2)], dim=1)


def use_official_resampling(model: torch.nn.Module, monkeypatch: pytest.MonkeyPatch) -> None:
    embeddings = model.embeddings
    monkeypatch.setattr(
        embeddings,
        "interpolate_pos_encoding",
        lambda tokens, height, width: official_pos_embed(embeddings.position_embeddings, height // 14, width // 14),
    )


def hf_patch_features(model: torch.nn.Module, images: torch.Tensor, registers: int, **kwargs) -> torch.Tensor:
    """HF's final-normed patch tokens as ``[N, D, h, w]``."""
    with torch.no_grad():
        tokens = model(pixel_values=images, **kwargs).last_hidden_state[:, 1 + registers :]
    n, _, height, width = images.shape
    return tokens.transpose(1, 2).reshape(n, DIM, height // 14, width // 14)


def our_features(encoder: VisionTransformer, images: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    with torch.no_grad():
        return encoder.eval()(images, mask, blocks=[DEPTH - 1])[0]


def images() -> torch.Tensor:
    return torch.randn(2, 3, *IMAGE_HW, generator=torch.Generator().manual_seed(1))


def official_key_names(depth: int, swiglu: bool, registers: bool) -> set[str]:
    """The official ViT state-dict keys (REFERENCE.md section 4), written out independently."""
    ffn = ("w12", "w3") if swiglu else ("fc1", "fc2")
    per_block = [f"{p}.{s}" for p in ("norm1", "attn.qkv", "attn.proj", "norm2", *(f"mlp.{f}" for f in ffn))
                 for s in ("weight", "bias")] + ["ls1.gamma", "ls2.gamma"]  # fmt: skip
    keys = {"cls_token", "pos_embed", "mask_token", "patch_embed.proj.weight", "patch_embed.proj.bias"}
    keys |= {"norm.weight", "norm.bias"} | ({"register_tokens"} if registers else set())
    return keys | {f"blocks.{i}.{k}" for i in range(depth) for k in per_block}


def chunk_blocks(state: dict[str, torch.Tensor], chunk_size: int) -> dict[str, torch.Tensor]:
    """Official training-checkpoint naming: ``blocks.N.*`` -> ``blocks.{N // chunk_size}.N.*``."""
    out = {}
    for key, value in state.items():
        parts = key.split(".")
        if parts[0] == "blocks":
            key = ".".join(["blocks", str(int(parts[1]) // chunk_size), *parts[1:]])
        out[key] = value
    return out


@pytest.mark.slow
def test_hf_checkpoint_loads_and_matches_hf_with_official_resampling(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    reference = hf_model(registers=0, swiglu=False)
    reference.save_pretrained(tmp_path)  # HF's on-disk layout: attention.attention.query, ...
    backbone = DinoV2Backbone(arch_of("tiny"), out_blocks=(0, 0, 1), frozen=True)
    report = backbone.load_checkpoint(tmp_path / "model.safetensors")
    assert report.ok and report.layout == "dinov2-hf"

    ours = our_features(backbone.encoder, images())
    unpatched = hf_patch_features(reference, images(), registers=0)
    use_official_resampling(reference, monkeypatch)
    official = hf_patch_features(reference, images(), registers=0)
    assert (ours - official).abs().max() <= 1e-4
    assert (ours - unpatched).abs().max() > 1e-3  # HF's plain resize is not the official rule


@pytest.mark.slow
def test_official_checkpoint_and_chunked_keys_match_hf(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    reference = hf_model(registers=0, swiglu=False)
    reference.save_pretrained(tmp_path)
    via_hf = DinoV2Backbone(arch_of("tiny"), out_blocks=(0, 0, 1), frozen=True)
    via_hf.load_checkpoint(tmp_path / "model.safetensors")
    official = via_hf.encoder.state_dict()
    assert set(official) == official_key_names(DEPTH, swiglu=False, registers=False)

    torch.save(official, tmp_path / "official.pth")
    torch.save(chunk_blocks(official, chunk_size=2), tmp_path / "chunked.pth")
    use_official_resampling(reference, monkeypatch)
    expected = hf_patch_features(reference, images(), registers=0)
    for name, layout in (("official.pth", "dinov2-official"), ("chunked.pth", "dinov2-official-chunked")):
        backbone = DinoV2Backbone(arch_of("tiny"), out_blocks=(0, 0, 1), frozen=True)
        report = backbone.load_checkpoint(tmp_path / name)
        assert report.ok and report.layout == layout
        assert (our_features(backbone.encoder, images()) - expected).abs().max() <= 1e-4


def test_register_swiglu_model_matches_hf_with_registers(tmp_path: Path) -> None:
    """Registers, SwiGLU (ViT-g's FFN) and the antialiased offset-0 resampling, on a tiny model."""
    reference = hf_model(registers=4, swiglu=True)
    reference.save_pretrained(tmp_path)
    arch = VitArch(embed_dim=DIM, depth=DEPTH, heads=HEADS, ffn="swiglu", registers=4, pos_grid=POS_GRID,
                   interpolate_offset=0.0, interpolate_antialias=True)
    backbone = DinoV2Backbone(arch, out_blocks=(0, 0, 1), frozen=True)
    report = backbone.load_checkpoint(tmp_path / "model.safetensors")
    assert report.ok and set(backbone.encoder.state_dict()) == official_key_names(DEPTH, swiglu=True, registers=True)
    expected = hf_patch_features(reference, images(), registers=4)
    assert (our_features(backbone.encoder, images()) - expected).abs().max() <= 1e-4


def test_masked_forward_matches_hf_bool_masked_pos(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    reference = hf_model(registers=0, swiglu=False)
    reference.save_pretrained(tmp_path)
    backbone = DinoV2Backbone(arch_of("tiny"), out_blocks=(0, 0, 1), frozen=True)
    backbone.load_checkpoint(tmp_path / "model.safetensors")
    use_official_resampling(reference, monkeypatch)
    mask = torch.rand(2, IMAGE_HW[0] // 14, IMAGE_HW[1] // 14, generator=torch.Generator().manual_seed(2)) < 0.5
    expected = hf_patch_features(reference, images(), registers=0, bool_masked_pos=mask.flatten(1))
    assert (our_features(backbone.encoder, images(), mask) - expected).abs().max() <= 1e-4


@pytest.mark.parametrize("swiglu", [False, True])
def test_in_memory_hf_state_dict_names_translate_too(swiglu: bool) -> None:
    """``model.state_dict()`` names (``q_proj``, ``gate_proj`` ... in transformers >= 5) load as well."""
    reference = hf_model(registers=4, swiglu=swiglu)
    arch = VitArch(embed_dim=DIM, depth=DEPTH, heads=HEADS, ffn="swiglu" if swiglu else "mlp", registers=4,
                   pos_grid=POS_GRID, interpolate_offset=0.0, interpolate_antialias=True)
    encoder = VisionTransformer(arch)
    encoder.load_state_dict(hf_to_official(reference.state_dict()), strict=True)
    expected = hf_patch_features(reference, images(), registers=4)
    assert (our_features(encoder, images()) - expected).abs().max() <= 1e-4
