"""``letsmap export --format onnx``: the BEV inference path as an ONNX model, checked against PyTorch.

The graph takes ``image [1, 3, H, W]`` float32 in [0, 1] (H, W fixed at export: the training
camera's size, recorded in the metadata) and ``intrinsics [1, 3, 3]``, and returns
``bev_logits [1, K, R, C]``. Before anything is written, a sample input (and a second one) runs
through PyTorch and ONNX Runtime: the export fails unless the logits agree within ``MAX_ABS_DIFFERENCE`` and the
argmax on at least ``MIN_ARGMAX_AGREEMENT`` of the cells. The metadata holds the recipe, the
provenance (checkpoint, plugins, git revision, versions), the camera and the measured parity.

A plugin whose part cannot be exported says why in its spec's capabilities
(``capabilities[ONNX_UNSUPPORTED] = "why"``): export stops before tracing, naming it. A failure
while tracing is blamed on the innermost part of the inference path it happened in.
"""

from __future__ import annotations

import json
import logging
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

import letsmap
from letsmap.deploy.bev_images import fit_to_camera, read_rgb
from letsmap.deploy.onnx_runtime import (
    CAMERA_KEY,
    EXPORT_EXTRA,
    IMAGE_INPUT,
    INTRINSICS_INPUT,
    LOGITS_OUTPUT,
    onnx_session,
)
from letsmap.deploy.predictor import BevLogits, TrainingCamera, restore_checkpoint
from letsmap.engine.provenance import git_revision
from letsmap.engine.run_folder import temporary_path
from letsmap.errors import LetsMapError
from letsmap.extras import MissingExtraError, require_extra
from letsmap.plugin_manager import LoadedPlugins
from letsmap.registry import Registry
from letsmap.slots import Slot

ONNX_UNSUPPORTED = "onnx_unsupported"  # capability key: why a plugin's part cannot be exported
MAX_ABS_DIFFERENCE = 1e-4
MIN_ARGMAX_AGREEMENT = 0.999
OPSET = 18
FOLD_SIZE_LIMIT = 1 << 20  # elements: constants up to 4 MiB (float32) are computed at export and stored
RECIPE_KEY, PROVENANCE_KEY, PARITY_KEY = "letsmap.recipe", "letsmap.provenance", "letsmap.parity"


class ExportError(LetsMapError):
    """The model cannot be exported, or its export disagrees with PyTorch; nothing was written."""


@dataclass(frozen=True)
class InferencePart:
    """One plugin on the BEV inference path: where the recipe sets it and the module it built."""

    recipe_path: str  # e.g. "model.geometric.field"
    slot: Slot
    kind: str
    provider: str
    module: nn.Module

    def describe(self) -> str:
        return f"{self.recipe_path} ({self.slot} '{self.kind}' from '{self.provider}')"


def inference_parts(model_recipe: Any, model: nn.Module, registry: Registry) -> list[InferencePart]:
    """The plugins ``predict_bev`` runs through, in order: backbone, adapters, field, lifting, BEV head."""
    entries: list[tuple[str, Slot, Any, nn.Module]] = [("model.backbone", "backbone", model_recipe.backbone,
                                                        model.backbone)]  # fmt: skip
    if model_recipe.geometric is not None:
        entries.append(("model.geometric.adapter", "adapter", model_recipe.geometric.adapter, model.geometric.adapter))
        entries.append(("model.geometric.field", "field", model_recipe.geometric.field, model.geometric.field))
    if model_recipe.semantic is not None:
        if model.semantic.backbone is not None:  # model.pathway_encoders = "per_pathway"
            entries.append(("model.backbone (the semantic pathway's copy)", "backbone", model_recipe.backbone,
                            model.semantic.backbone))  # fmt: skip
        entries.append(("model.semantic.adapter", "adapter", model_recipe.semantic.adapter, model.semantic.adapter))
    entries.append(("model.lifting", "lifting", model_recipe.lifting, model.lifting))
    name = model_recipe.bev_head
    entries.append((f"model.heads.{name}", "head", model_recipe.heads[name], model.head(name)))
    parts = []
    for path, slot, config, module in entries:
        provider = registry.get(slot, config.kind).provider
        parts.append(InferencePart(path, slot, config.kind, provider, module))
    return parts


def refuse_declared(parts: list[InferencePart], registry: Registry) -> None:
    """Stop before tracing when a plugin on the path declares that it cannot be exported."""
    blocked = [(part, registry.spec(part.slot, part.kind).capabilities.get(ONNX_UNSUPPORTED)) for part in parts]
    reasons = [f"{part.describe()} cannot be exported to ONNX: {why}" for part, why in blocked if why]
    if reasons:
        raise ExportError("; ".join(reasons))


def _frames(error: BaseException) -> Iterator[Any]:
    """Every traceback frame of ``error`` and of the errors it was raised from, innermost first."""
    seen: set[int] = set()
    while error is not None and id(error) not in seen:
        seen.add(id(error))
        trace, frames = error.__traceback__, []
        while trace is not None:
            frames.append(trace.tb_frame)
            trace = trace.tb_next
        yield from reversed(frames)
        error = error.__cause__ or error.__context__


def blame(error: BaseException, parts: list[InferencePart]) -> InferencePart | None:
    """The part whose code (a method of one of its modules) raised, innermost first; None if none did."""
    owners = {id(module): part for part in parts for module in part.module.modules()}
    for frame in _frames(error):
        owner = owners.get(id(frame.f_locals.get("self")))
        if owner is not None:
            return owner
    return None


@dataclass(frozen=True)
class Parity:
    """How far ONNX Runtime's logits are from PyTorch's on one input."""

    max_abs_difference: float
    argmax_agreement: float  # share of BEV cells with the same class

    @classmethod
    def of(cls, expected: np.ndarray, actual: np.ndarray) -> Parity:
        """``[K, R, C]`` logits of both runtimes."""
        return cls(float(np.abs(expected - actual).max()), float((expected.argmax(0) == actual.argmax(0)).mean()))

    @property
    def passed(self) -> bool:
        return self.max_abs_difference <= MAX_ABS_DIFFERENCE and self.argmax_agreement >= MIN_ARGMAX_AGREEMENT

    def record(self) -> dict[str, float]:
        return {"max_abs_difference": self.max_abs_difference, "argmax_agreement": self.argmax_agreement}


def sample_input(camera: TrainingCamera, sample: Path | None) -> tuple[np.ndarray, np.ndarray]:
    """The parity check's input ``[3, H, W]``: the ``sample`` image fitted to the camera, else seeded uniform
    noise; and the training intrinsics ``[3, 3]``."""
    if sample is None:
        image = np.random.default_rng(0).random((3, camera.height, camera.width), dtype=np.float32)
        return image, camera.intrinsics.astype(np.float32)
    image, intrinsics = fit_to_camera(read_rgb(sample), camera, None, "cover_crop")
    return image, intrinsics.astype(np.float32)


@contextmanager
def quiet_exporter_log() -> Iterator[None]:
    """torch.onnx logs a line per optional operator library it lacks (torchvision); keep its errors only."""
    log = logging.getLogger("torch.onnx")
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        yield
    finally:
        log.setLevel(level)


def trace_to_onnx(module: nn.Module, image: np.ndarray, intrinsics: np.ndarray, parts: list[InferencePart]) -> Any:
    """The ONNX ModelProto of ``module(image, intrinsics)``.

    The graph is captured by ``torch.export`` (non-strict) alone, with no fallback to laxer capture
    that would bake values a plugin computes outside torch into constants; errors are blamed there.
    """
    args = (torch.from_numpy(image)[None], torch.from_numpy(intrinsics)[None])
    with warnings.catch_warnings(), quiet_exporter_log():
        warnings.simplefilter("ignore")  # exporter chatter about Python control flow on static shapes
        try:
            program = torch.export.export(module, args, strict=False)
        except Exception as error:
            part = blame(error, parts)
            where = part.describe() if part is not None else "the model (no plugin on the inference path raised)"
            first_line = (str(error).strip() or type(error).__name__).splitlines()[0]
            raise ExportError(f"{where} cannot be exported to ONNX: {type(error).__name__}: {first_line}") from None
        try:
            onnx_program = torch.onnx.export(  # optimize=False: onnxscript's optimizer (0.7) drops the output of
                program, args, dynamo=True, external_data=False, opset_version=OPSET, verbose=False,  # a clamp of
                input_names=[IMAGE_INPUT, INTRINSICS_INPUT], output_names=[LOGITS_OUTPUT],  # a floor that gather_sample
                optimize=False,  # uses (its rewrite rules); fold_constants runs the passes that are needed
            )  # fmt: skip
        except Exception as error:
            first_line = (str(error).strip() or type(error).__name__).splitlines()[0]
            raise ExportError(f"the captured graph cannot be translated to ONNX opset {OPSET}: {first_line}") from None
    fold_constants(onnx_program.model)
    proto = onnx_program.model_proto
    drop_zero_conv_biases(proto)
    return proto


def drop_zero_conv_biases(proto: Any) -> None:
    """Remove the bias input of every Conv whose bias is an all-zero constant (in place).

    The exporter gives a convolution without bias a zero bias of its own; for a 3D convolution its shape came out
    ``[out_channels, 2]``, which ONNX Runtime refuses at run time ("bias must be a 1D tensor"). ONNX's bias is
    optional, and a zero one adds nothing, so dropping it is exact for every convolution.
    """
    from onnx import numpy_helper

    initializers = {tensor.name: tensor for tensor in proto.graph.initializer}
    for node in proto.graph.node:
        bias = initializers.get(node.input[2]) if node.op_type == "Conv" and len(node.input) == 3 else None
        if bias is not None and not numpy_helper.to_array(bias).any():
            del node.input[2]


def fold_constants(model: Any) -> None:
    """Compute the parts of an exported graph (an ``onnx_ir`` model, in place) that do not depend on the inputs.

    ONNX Runtime folds constants itself, but not through the exporter's ``CastLike`` nodes, whose target type
    comes from a runtime tensor (so a convolution's zero bias stayed an expression and blocked the
    Conv + BatchNorm fusion), and it folds each copy of a constant separately. Here every constant up to
    ``FOLD_SIZE_LIMIT`` elements is computed (the voxel centres, the field's distance code), equal constants
    are merged, and then equal expressions: the density field and the lifting project the same voxel centres
    with the same intrinsics, so their projections, gather indices and bilinear weights are computed once.
    """
    import onnx_ir as ir
    from onnx_ir.passes import common
    from onnxscript import optimizer

    optimizer.fold_constants(model, input_size_limit=FOLD_SIZE_LIMIT, output_size_limit=FOLD_SIZE_LIMIT)
    ir.passes.Sequential(
        common.RemoveUnusedNodesPass(),
        common.DeduplicateInitializersPass(size_limit=FOLD_SIZE_LIMIT),
        common.CommonSubexpressionEliminationPass(),
        common.RemoveUnusedNodesPass(),
    )(model)


def parity_inputs(camera: TrainingCamera, sample: Path | None) -> list[tuple[np.ndarray, np.ndarray]]:
    """The sample input and a second one (other noise, focal length x 1.1), so a value traced as a constant
    instead of computed from the inputs shows up as a disagreement."""
    other = np.random.default_rng(1).random((3, camera.height, camera.width), dtype=np.float32)
    other_intrinsics = camera.intrinsics.astype(np.float32)
    other_intrinsics[:2, :2] *= 1.1
    return [sample_input(camera, sample), (other, other_intrinsics)]


def worst_parity(module: nn.Module, session: Any, inputs: list[tuple[np.ndarray, np.ndarray]]) -> Parity:
    """PyTorch vs ONNX Runtime on every input: the largest difference and the lowest agreement."""
    checks = []
    for image, intrinsics in inputs:
        with torch.no_grad():
            expected = module(torch.from_numpy(image)[None], torch.from_numpy(intrinsics)[None])[0].numpy()
        feeds = {IMAGE_INPUT: image[None], INTRINSICS_INPUT: intrinsics[None]}
        checks.append(Parity.of(expected, session.run([LOGITS_OUTPUT], feeds)[0][0]))
    return Parity(max(c.max_abs_difference for c in checks), min(c.argmax_agreement for c in checks))


@dataclass(frozen=True)
class ExportReport:
    path: Path
    parity: Parity
    camera: TrainingCamera


def export_onnx(
    checkpoint_path: Path, out: Path, plugins: LoadedPlugins, sample: Path | None = None
) -> ExportReport:
    """Export a finetuned checkpoint's BEV inference path to ``out`` after checking it against PyTorch on
    ``sample`` (an image file; default: seeded noise)."""
    onnx = require_extra("onnx", EXPORT_EXTRA, "ONNX export")
    require_extra("onnxscript", EXPORT_EXTRA, "ONNX export (torch.onnx's exporter)")
    restored = restore_checkpoint(checkpoint_path, plugins, torch.device("cpu"))
    head = restored.recipe.model.bev_head
    if head not in restored.recipe.model.heads:
        raise ExportError(f"{checkpoint_path}: its model has no BEV head (model.heads.{head}): export a finetuned one")
    parts = inference_parts(restored.recipe.model, restored.model, plugins.registry)
    refuse_declared(parts, plugins.registry)
    module = BevLogits(restored.model).eval()
    inputs = parity_inputs(restored.camera, sample)
    proto = trace_to_onnx(module, *inputs[0], parts)
    try:
        parity = worst_parity(module, onnx_session(proto.SerializeToString()), inputs)
    except MissingExtraError:
        raise
    except Exception as error:  # ONNX Runtime's own error types: a graph it cannot load or run
        raise ExportError(f"{checkpoint_path}: ONNX Runtime cannot run the exported graph: {error}") from None
    if not parity.passed:
        raise ExportError(
            f"{checkpoint_path}: ONNX Runtime disagrees with PyTorch on the sample inputs (max abs difference "
            f"{parity.max_abs_difference:.3g} > {MAX_ABS_DIFFERENCE} or argmax agreement "
            f"{parity.argmax_agreement:.4%} < {MIN_ARGMAX_AGREEMENT:.1%}); nothing written"
        )
    provenance = {
        "checkpoint": checkpoint_path.name,
        "stage": restored.meta.get("stage"),
        "step": restored.meta.get("step"),
        "trained_at_git_revision": restored.meta.get("git_revision"),
        "plugins": restored.meta.get("plugins"),
        "exported_by_letsmap": letsmap.__version__,
        "exported_at_git_revision": git_revision(),
        "torch": torch.__version__,
        "opset": OPSET,
    }
    metadata = {
        RECIPE_KEY: restored.meta["recipe"],
        PROVENANCE_KEY: provenance,
        CAMERA_KEY: restored.camera.record(),
        PARITY_KEY: parity.record(),
    }
    for key, value in metadata.items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, json.dumps(value, sort_keys=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = temporary_path(out, keep_suffix=True)  # a full disk leaves no truncated model at ``out``
    try:
        onnx.save(proto, str(partial))
        partial.replace(out)
    finally:
        partial.unlink(missing_ok=True)
    return ExportReport(out, parity, restored.camera)


def is_letsmap_model(path: Path) -> bool:
    """Whether ``path`` is an ONNX model written by ``export_onnx`` (its metadata names the camera)."""
    onnx = require_extra("onnx", EXPORT_EXTRA, "ONNX export")
    try:
        proto = onnx.load(str(path), load_external_data=False)
    except Exception:  # noqa: BLE001 - anything that does not parse as ONNX is not ours
        return False
    return any(entry.key == CAMERA_KEY for entry in proto.metadata_props)
