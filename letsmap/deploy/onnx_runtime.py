"""``letsmap infer --runtime onnx``: an exported model run by ONNX Runtime, behind the BevPredictor interface."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from letsmap.deploy.predictor import TrainingCamera
from letsmap.extras import MissingExtraError, require_extra

EXPORT_EXTRA = "export"
IMAGE_INPUT, INTRINSICS_INPUT, LOGITS_OUTPUT = "image", "intrinsics", "bev_logits"
CAMERA_KEY = "letsmap.camera"


def onnx_session(model: bytes | Path, threads: int = 0) -> Any:
    """An ONNX Runtime CPU session of a serialised model or a file (``threads`` 0: ONNX Runtime's default)."""
    runtime = require_extra("onnxruntime", EXPORT_EXTRA, "ONNX Runtime inference")
    options = runtime.SessionOptions()
    options.intra_op_num_threads = threads
    options.log_severity_level = 3  # errors only: no notes on nodes it cannot constant-fold
    source = str(model) if isinstance(model, Path) else model
    return runtime.InferenceSession(source, options, providers=["CPUExecutionProvider"])


class OnnxPredictor:
    """An ONNX model written by ``letsmap export``: BEV logits only (the export has no depth output)."""

    depth_range = None

    def __init__(self, path: Path, threads: int = 0) -> None:
        if not path.is_file():
            raise ValueError(f"{path}: no such ONNX model")
        try:
            self.session = onnx_session(path, threads)
        except MissingExtraError:
            raise
        except Exception as error:  # onnxruntime raises its own error types for unreadable files
            raise ValueError(f"{path}: ONNX Runtime cannot load it ({error})") from None
        metadata = self.session.get_modelmeta().custom_metadata_map
        if CAMERA_KEY not in metadata:
            raise ValueError(f"{path}: not written by 'letsmap export' (no '{CAMERA_KEY}' metadata)")
        self.metadata = metadata
        self.camera = TrainingCamera.from_record(json.loads(metadata[CAMERA_KEY]))

    def bev_logits(self, image: np.ndarray, intrinsics: np.ndarray) -> np.ndarray:
        feeds = {IMAGE_INPUT: image[None].astype(np.float32), INTRINSICS_INPUT: intrinsics[None].astype(np.float32)}
        return self.session.run([LOGITS_OUTPUT], feeds)[0][0]

    def bev_and_depth(self, image: np.ndarray, intrinsics: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        return self.bev_logits(image, intrinsics), None
