"""Strict checkpoint loading: one report for every mismatch, all-or-nothing, LetsMap round trip."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from letsmap.backbone import Backbone
from letsmap.builtins.backbones.dinov2 import DinoV2Config, build_dinov2
from letsmap.builtins.backbones.resnet import ResNetConfig, build_resnet
from letsmap.cli import app
from letsmap.weights import CheckpointMismatchError


def tiny_dinov2(seed: int = 0) -> Backbone:
    torch.manual_seed(seed)
    return build_dinov2(DinoV2Config(variant="tiny"))


def broken_official_checkpoint(path: Path) -> dict[str, torch.Tensor]:
    """An official-layout tiny checkpoint with a missing key, an extra key and a wrong shape."""
    state = {k: v.clone() for k, v in tiny_dinov2(seed=1).encoder.state_dict().items()}
    del state["blocks.1.norm2.bias"]
    state["head.weight"] = torch.zeros(10, 32)
    state["pos_embed"] = torch.zeros(1, 1 + 37 * 37, 32)
    torch.save(state, path)
    return state


def test_one_report_names_missing_unexpected_and_misshaped_and_nothing_loads(tmp_path: Path) -> None:
    broken_official_checkpoint(tmp_path / "broken.pth")
    backbone = tiny_dinov2()
    before = {k: v.clone() for k, v in backbone.state_dict().items()}
    with pytest.raises(CheckpointMismatchError) as caught:
        backbone.load_checkpoint(tmp_path / "broken.pth")
    report, message = caught.value.report, str(caught.value)
    assert report.missing == ["blocks.1.norm2.bias"]
    assert report.unexpected == ["head.weight"]
    assert report.mismatched == [("pos_embed", (1, 17, 32), (1, 1370, 32))]
    for text in ("blocks.1.norm2.bias", "head.weight", "pos_embed", "[1, 17, 32]", "[1, 1370, 32]", "strict=False"):
        assert text in message
    assert all(torch.equal(before[k], v) for k, v in backbone.state_dict().items())


def test_config_weights_are_loaded_strictly(tmp_path: Path) -> None:
    broken_official_checkpoint(tmp_path / "broken.pth")
    with pytest.raises(CheckpointMismatchError, match="head.weight"):
        build_dinov2(DinoV2Config(variant="tiny", weights=tmp_path / "broken.pth"))


def test_non_strict_loads_the_matching_tensors_only(tmp_path: Path) -> None:
    state = broken_official_checkpoint(tmp_path / "broken.pth")
    backbone = tiny_dinov2()
    pos_before = backbone.encoder.pos_embed.detach().clone()
    report = backbone.load_checkpoint(tmp_path / "broken.pth", strict=False)
    assert not report.ok and "blocks.0.attn.qkv.weight" in report.loaded
    assert torch.equal(backbone.encoder.blocks[0].attn.qkv.weight, state["blocks.0.attn.qkv.weight"])
    assert torch.equal(backbone.encoder.pos_embed, pos_before)  # mis-shaped: left as it was


def test_letsmap_safetensors_round_trip(tmp_path: Path) -> None:
    source = tiny_dinov2(seed=2)
    source.save_checkpoint(tmp_path / "tiny.safetensors")
    target = tiny_dinov2(seed=3)
    report = target.load_checkpoint(tmp_path / "tiny.safetensors")
    assert report.ok and report.layout == "letsmap"
    assert set(report.loaded) == set(source.state_dict())  # the reassembly layers travel too
    assert all(torch.equal(v, target.state_dict()[k]) for k, v in source.state_dict().items())
    images = torch.rand(1, 3, 224, 224)
    with torch.no_grad():
        assert all(torch.equal(a, b) for a, b in zip(source.eval()(images), target.eval()(images), strict=True))


def test_a_letsmap_file_of_another_variant_is_refused(tmp_path: Path) -> None:
    tiny_dinov2().save_checkpoint(tmp_path / "tiny.safetensors")
    with pytest.raises(CheckpointMismatchError, match="register_tokens"):
        build_dinov2(DinoV2Config(variant="tiny_reg", weights=tmp_path / "tiny.safetensors"))


def test_non_state_dict_files_are_refused_clearly(tmp_path: Path) -> None:
    torch.save({"model": {"w": torch.zeros(1)}, "epoch": 3}, tmp_path / "training.pth")
    with pytest.raises(ValueError, match="not a flat name -> tensor state dict"):
        tiny_dinov2().load_checkpoint(tmp_path / "training.pth")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        tiny_dinov2().load_checkpoint(tmp_path / "absent.pth")


# Keys of torchvision's resnet18 state dict (written out; torchvision is not a dependency).
TORCHVISION_RESNET18_SAMPLE = (
    "conv1.weight", "bn1.running_mean", "layer1.0.conv1.weight", "layer1.1.bn2.num_batches_tracked",
    "layer2.0.downsample.0.weight", "layer2.0.downsample.1.running_var", "layer4.1.conv2.weight", "fc.weight",
)  # fmt: skip


def test_resnet_reads_the_torchvision_layout(tmp_path: Path) -> None:
    torch.manual_seed(0)
    source = build_resnet(ResNetConfig(variant="resnet18"))
    state = dict(source.encoder.state_dict()) | {"fc.weight": torch.zeros(1000, 512), "fc.bias": torch.zeros(1000)}
    assert len(state) == 122 and set(TORCHVISION_RESNET18_SAMPLE) <= set(state)  # torchvision's resnet18 count
    torch.save(state, tmp_path / "resnet18.pth")
    target = build_resnet(ResNetConfig(variant="resnet18", weights=tmp_path / "resnet18.pth"))
    assert all(torch.equal(v, target.encoder.state_dict()[k]) for k, v in source.encoder.state_dict().items())


def test_weights_convert_command_writes_a_loadable_letsmap_file(tmp_path: Path) -> None:
    official = tiny_dinov2(seed=4).encoder.state_dict()
    torch.save(official, tmp_path / "official.pth")
    out = tmp_path / "tiny.safetensors"
    command = ["weights", "convert", str(tmp_path / "official.pth"), str(out), "-o", "variant=tiny"]
    result = CliRunner().invoke(app, command)
    assert result.exit_code == 0, result.output
    converted = build_dinov2(DinoV2Config(variant="tiny", weights=out))
    assert all(torch.equal(v, converted.encoder.state_dict()[k]) for k, v in official.items())


def test_weights_convert_no_strict_refuses_a_file_no_encoder_tensor_matches(tmp_path: Path) -> None:
    """A LetsMap file of a ResNet read as DINOv2: only unexpected / missing keys, so nothing is written."""
    build_resnet(ResNetConfig(variant="tiny")).save_checkpoint(tmp_path / "resnet.safetensors")
    out = tmp_path / "converted.safetensors"
    source = str(tmp_path / "resnet.safetensors")
    command = ["weights", "convert", source, str(out), "-o", "variant=tiny", "--no-strict"]
    result = CliRunner().invoke(app, command)
    assert result.exit_code == 1 and "Not one tensor of the pretrained encoder matched" in result.output
    assert "Traceback" not in result.output and not out.exists()
    neck_only = {k: v for k, v in tiny_dinov2().state_dict().items() if not k.startswith("encoder.")}
    torch.save(neck_only, tmp_path / "neck.pth")
    backbone = tiny_dinov2(seed=5)
    before = {k: v.clone() for k, v in backbone.state_dict().items()}
    with pytest.raises(CheckpointMismatchError, match="Not one tensor of the pretrained encoder"):
        backbone.load_checkpoint(tmp_path / "neck.pth", strict=False)
    assert all(torch.equal(before[k], v) for k, v in backbone.state_dict().items())  # nothing loaded


def test_weights_convert_takes_a_custom_architecture_as_dotted_options(tmp_path: Path) -> None:
    official = tiny_dinov2(seed=6).encoder.state_dict()
    torch.save(official, tmp_path / "official.pth")
    out = tmp_path / "custom.safetensors"
    arch = ["-o", "variant=custom", "-o", "arch.embed_dim=32", "-o", "arch.depth=2", "-o", "arch.heads=2",
            "-o", "arch.pos_grid=4"]  # fmt: skip
    result = CliRunner().invoke(app, ["weights", "convert", str(tmp_path / "official.pth"), str(out), *arch])
    assert result.exit_code == 0, result.output
    converted = build_dinov2(DinoV2Config(variant="tiny", weights=out))
    assert all(torch.equal(v, converted.encoder.state_dict()[k]) for k, v in official.items())
