"""ONNX export of the BEV inference path: parity with PyTorch in ONNX Runtime, metadata, infer --runtime onnx,
and a plugin that cannot export named in the error."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from letsmap import cli
from letsmap.commands.context import set_autoload
from letsmap.deploy.onnx_export import ExportError, export_onnx
from letsmap.deploy.predictor import torch_predictor
from letsmap.engine.checkpoint import load_checkpoint, save_checkpoint
from letsmap.model import build_model
from letsmap.plugin_manager import load_plugins
from letsmap.recipe import validate_recipe
from tests.deploy import unexportable_heads

pytestmark = pytest.mark.slow  # every test reads the exported model, minutes to build on a CPU

onnx = pytest.importorskip("onnx")
onnxruntime = pytest.importorskip("onnxruntime")
pytest.importorskip("onnxscript")


@pytest.fixture(scope="module")
def exported(tiny_checkpoint: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    set_autoload(False)
    out = tmp_path_factory.mktemp("onnx") / "model.onnx"
    result = CliRunner().invoke(cli.app, ["export", "--checkpoint", str(tiny_checkpoint), "--format", "onnx",
                                          "--out", str(out)])  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "argmax agreement 100.00%" in result.output
    return out


def test_onnx_runtime_logits_match_pytorch_on_a_new_input(exported: Path, tiny_checkpoint: Path) -> None:
    session = onnxruntime.InferenceSession(str(exported), providers=["CPUExecutionProvider"])
    predictor = torch_predictor(tiny_checkpoint, load_plugins(autoload=False), "cpu")
    image = np.random.default_rng(7).random((3, predictor.camera.height, predictor.camera.width), dtype=np.float32)
    intrinsics = predictor.camera.intrinsics.astype(np.float32)
    intrinsics[0, 0] *= 1.1  # intrinsics are an input of the graph, not constants of the training camera
    expected = predictor.bev_logits(image, intrinsics)
    actual = session.run(["bev_logits"], {"image": image[None], "intrinsics": intrinsics[None]})[0][0]
    assert actual.shape == expected.shape == (8, 16, 16)
    assert np.abs(actual - expected).max() <= 1e-4
    assert (actual.argmax(0) == expected.argmax(0)).mean() >= 0.999
    assert np.abs(expected - predictor.bev_logits(image, predictor.camera.intrinsics)).max() > 1e-4


def test_the_export_folds_constants_and_gathers_both_maps_with_one_set_of_indices(exported: Path) -> None:
    """The density field and the lifting sample at the same voxel-centre projections: after folding, the graph
    computes the corner indices once for the 4 corner gathers of each of the two maps."""
    model = onnx.load(str(exported))
    constants = {tensor.name for tensor in model.graph.initializer}
    convolutions = [node for node in model.graph.node if node.op_type == "Conv"]
    assert all(name in constants for node in convolutions for name in node.input[1:])  # ORT fuses Conv + BN
    gathers = [node for node in model.graph.node if node.op_type == "Gather" and any(
        entry.key == "namespace" and entry.value.endswith("aten.index_select.default") for entry in node.metadata_props
    )]  # fmt: skip
    assert len(gathers) == 8
    assert len({node.input[1] for node in gathers}) == 4


def test_metadata_records_recipe_provenance_camera_and_parity(exported: Path, tiny_checkpoint: Path) -> None:
    model = onnx.load(str(exported))
    assert "GridSample" not in {node.op_type for node in model.graph.node}  # sampled by gathers (faster in ORT)
    metadata = {entry.key: json.loads(entry.value) for entry in model.metadata_props}
    assert metadata["letsmap.recipe"]["name"] == "tiny-real"
    assert metadata["letsmap.provenance"]["checkpoint"] == tiny_checkpoint.name
    assert metadata["letsmap.provenance"]["stage"] == "finetune"
    assert (metadata["letsmap.camera"]["height"], metadata["letsmap.camera"]["width"]) == (64, 96)
    assert metadata["letsmap.parity"]["max_abs_difference"] <= 1e-4


def test_infer_with_onnx_runtime_gives_the_classes_of_pytorch(exported: Path, tiny_checkpoint: Path,
                                                              tmp_path: Path) -> None:  # fmt: skip
    image = tmp_path / "front.png"
    cv2.imwrite(str(image), np.random.default_rng(1).integers(0, 255, (100, 250, 3), dtype=np.uint8))
    runner = CliRunner()
    by_onnx = runner.invoke(cli.app, ["infer", "--runtime", "onnx", "--checkpoint", str(exported), str(image),
                                      "--out", str(tmp_path / "onnx")])  # fmt: skip
    by_torch = runner.invoke(cli.app, ["infer", "--checkpoint", str(tiny_checkpoint), str(image),
                                       "--out", str(tmp_path / "torch")])  # fmt: skip
    assert by_onnx.exit_code == 0 and by_torch.exit_code == 0, by_onnx.output + by_torch.output
    onnx_classes, torch_classes = (np.load(tmp_path / d / "front_bev.npy") for d in ("onnx", "torch"))
    assert onnx_classes.shape == (16, 16) and (onnx_classes == torch_classes).mean() >= 0.999


def checkpoint_with_head(tiny_checkpoint: Path, kind: str, out: Path) -> tuple[Path, object]:
    """The tiny checkpoint's recipe and weights with its BEV head swapped for ``kind`` (random weights)."""
    plugins = load_plugins(autoload=False, extra_modules=[unexportable_heads])
    meta = load_checkpoint(tiny_checkpoint).meta
    meta["recipe"]["model"]["heads"]["bev"] = {"kind": kind}
    model = build_model(validate_recipe(meta["recipe"], plugins.registry).model, plugins.registry)
    return save_checkpoint(out, model.state_dict(), meta), plugins


@pytest.mark.parametrize(
    ("kind", "why"), [("numpy_bev", "RuntimeError"), ("declared_bev", "it pools through NumPy")]
)
def test_export_names_the_plugin_that_cannot_export(tiny_checkpoint: Path, tmp_path: Path, kind: str,
                                                    why: str) -> None:  # fmt: skip
    checkpoint, plugins = checkpoint_with_head(tiny_checkpoint, kind, tmp_path / "head.safetensors")
    with pytest.raises(ExportError) as raised:
        export_onnx(checkpoint, tmp_path / "model.onnx", plugins)
    assert f"model.heads.bev (head '{kind}'" in str(raised.value) and why in str(raised.value)
    assert not (tmp_path / "model.onnx").exists()
