"""One inference interface over both runtimes: a front image in, BEV logits (and depth, if it can) out.

``letsmap infer`` and the BEV video read frames through a ``BevPredictor``, so the PyTorch model
of a checkpoint and an exported ONNX model are used by the same code. A predictor carries the
training camera (image size, intrinsics): inputs are fitted to that size before they reach it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from torch import Tensor, nn

from letsmap.engine.checkpoint import CheckpointError, load_checkpoint
from letsmap.engine.distributed import pick_device
from letsmap.engine.evaluation import field_depth_range, has_geometry
from letsmap.engine.metrics import DepthRange
from letsmap.engine.offline import refuse_untrained_head, restore_model
from letsmap.engine.runner import ModelBuilders, letsmap_builders
from letsmap.plugin_manager import LoadedPlugins
from letsmap.recipe import RecipeError, validate_recipe


@dataclass(frozen=True)
class TrainingCamera:
    """The image size and intrinsics of camera 0 in training, which a model's inputs are fitted to."""

    height: int
    width: int
    intrinsics: np.ndarray  # [3, 3] float64, pixels of the (height, width) image

    @classmethod
    def from_record(cls, record: dict[str, Any]) -> TrainingCamera:
        """From the ``camera`` record a checkpoint (or an ONNX model's metadata) stores."""
        return cls(int(record["height"]), int(record["width"]), np.array(record["intrinsics"], dtype=np.float64))

    def record(self) -> dict[str, Any]:
        return {"height": self.height, "width": self.width, "intrinsics": self.intrinsics.tolist()}


class BevPredictor(Protocol):
    """What inference needs of a runtime: BEV logits of one fitted image, and depth where it has it."""

    camera: TrainingCamera
    depth_range: DepthRange | None  # the depth colour scale; None when ``depth`` returns None

    def bev_logits(self, image: np.ndarray, intrinsics: np.ndarray) -> np.ndarray:
        """``image [3, H, W]`` float32 in [0, 1] at the camera's size, ``intrinsics [3, 3]`` -> ``[K, R, C]``."""
        ...

    def bev_and_depth(self, image: np.ndarray, intrinsics: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """``bev_logits`` and the depth ``[H, W]`` in metres of the same image (None when the runtime has no
        depth), from one pass of the model where the runtime can."""
        ...


class BevLogits(nn.Module):
    """The BEV inference path as a module of plain tensors (what ONNX export traces).

    ``image [B, 3, H, W]``, ``intrinsics [B, 3, 3]`` -> BEV logits ``[B, K, R, C]``.
    """

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, image: Tensor, intrinsics: Tensor) -> Tensor:
        return self.model.predict_bev_of(image, intrinsics).logits


class TorchPredictor:
    """A checkpoint's PyTorch model (eval mode, finetuning mode: no masking)."""

    def __init__(self, model: nn.Module, camera: TrainingCamera, device: torch.device) -> None:
        self.model, self.camera, self.device = model, camera, device
        self.depth_range = field_depth_range(model) if has_geometry(model) else None

    def _inputs(self, image: np.ndarray, intrinsics: np.ndarray) -> tuple[Tensor, Tensor]:
        return (
            torch.from_numpy(np.ascontiguousarray(image, dtype=np.float32))[None].to(self.device),  # [1, 3, H, W]
            torch.from_numpy(np.asarray(intrinsics, dtype=np.float32))[None].to(self.device),  # [1, 3, 3]
        )

    @torch.no_grad()
    def bev_logits(self, image: np.ndarray, intrinsics: np.ndarray) -> np.ndarray:
        return self.model.predict_bev_of(*self._inputs(image, intrinsics)).logits[0].float().cpu().numpy()

    @torch.no_grad()
    def bev_and_depth(self, image: np.ndarray, intrinsics: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        if self.depth_range is None:
            return self.bev_logits(image, intrinsics), None
        bev, depth = self.model.predict_bev_and_depth_of(*self._inputs(image, intrinsics))
        return bev.logits[0].float().cpu().numpy(), depth[0].float().cpu().numpy()


@dataclass(frozen=True)
class RestoredCheckpoint:
    """A checkpoint's model rebuilt from the recipe it stores, with that recipe and its metadata."""

    model: nn.Module
    recipe: Any
    meta: dict[str, Any]
    camera: TrainingCamera


def restore_checkpoint(
    checkpoint_path: Path, plugins: LoadedPlugins, device: torch.device, builders: ModelBuilders | None = None
) -> RestoredCheckpoint:
    """Rebuild a finetuned checkpoint's model from its own recipe; it must record the training camera."""
    checkpoint = load_checkpoint(checkpoint_path, device)
    if not isinstance(checkpoint.meta.get("recipe"), dict):
        raise CheckpointError(f"{checkpoint_path}: records no recipe, so its model cannot be rebuilt; give a "
                              "checkpoint a LetsMap run wrote (checkpoints/<stage>/*.safetensors)")  # fmt: skip
    refuse_untrained_head(checkpoint_path, checkpoint.meta, "give a finetuned checkpoint")
    try:
        recipe = validate_recipe(checkpoint.meta["recipe"], plugins.registry, checkpoint_path)
    except RecipeError as error:
        problem = f"{checkpoint_path}: its recipe does not validate with the installed plugins: {error}"
        raise CheckpointError(problem) from None
    camera = checkpoint.meta.get("camera")
    if camera is None:
        raise CheckpointError(f"{checkpoint_path}: no training camera recorded; cannot size the input images")
    model = restore_model(recipe, checkpoint, plugins, builders or letsmap_builders(), device)
    return RestoredCheckpoint(model, recipe, checkpoint.meta, TrainingCamera.from_record(camera))


def torch_predictor(
    checkpoint_path: Path, plugins: LoadedPlugins, device_request: str = "auto", builders: ModelBuilders | None = None
) -> TorchPredictor:
    """The PyTorch predictor of a finetuned checkpoint."""
    device = pick_device(device_request, 0)
    restored = restore_checkpoint(checkpoint_path, plugins, device, builders)
    return TorchPredictor(restored.model, restored.camera, device)
