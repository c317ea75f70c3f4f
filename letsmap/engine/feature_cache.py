"""An opt-in cache of a frozen encoder's maps on disk, so that finetuning runs the encoder once per image.

A finetuning stage with ``feature_cache = true`` trains 100 epochs on the same labelled frames
on top of a frozen encoder (the paper's DINOv2): only the layers after it change. With the
cache, each unmasked encoder pass looks up every image of the batch in one safetensors shard
per image, and computes (and writes) only the images it has not seen. The key is exact, never
a guess: the folder is named by a digest of the backbone's recipe section, the encoder's weights
(after the stage's initial weights are loaded) and the autocast precision; the shard by a digest
of the image's pixels and size as the encoder receives them (so a changed file, crop or resize
is another image). The recipe refuses the cache for an encoder that trains or for augmentations
that change pixels (``letsmap.engine.preflight``): no image would be seen twice.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from safetensors import safe_open
from safetensors.torch import save_file
from torch import Tensor, nn

from letsmap.backbone import is_channels_last
from letsmap.engine.checkpoint import tensor_digest
from letsmap.engine.run_folder import temporary_path

SHARD_SUFFIX = ".safetensors"
CHANNELS_LAST, CONTIGUOUS = "channels_last", "contiguous"  # the memory layouts of the encoder's maps


class FeatureCache:
    """Encoder maps per image under ``folder``: ``<image digest>.safetensors`` with tensors "0", "1", ..."""

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)

    @classmethod
    def for_encoder(cls, root: Path, backbone: dict[str, Any], encoder: nn.Module, precision: str) -> FeatureCache:
        """The cache folder under ``root`` of this encoder: its recipe section, weights and precision."""
        identity = {"backbone": backbone, "weights": tensor_digest(encoder.state_dict()), "precision": precision}
        return cls(Path(root) / hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()[:32])

    def maps(self, images: Tensor, compute: Callable[[Tensor], list[Tensor]]) -> list[Tensor]:
        """The encoder's maps ``[N, C_i, h_i, w_i]`` of normalised ``images [N, 3, H, W]``: read where cached,
        ``compute``d (and written) for the images that are not; in the memory layout ``compute`` gives them."""
        keys = [tensor_digest({"image": image}) for image in images]  # its size, dtype and pixels
        found = [self._read(key, images.device) for key in keys]
        missing = [i for i, entry in enumerate(found) if entry is None]
        if missing:
            computed = compute(images[missing])  # each [M, C_i, h_i, w_i]
            layouts = [CHANNELS_LAST if is_channels_last(level) else CONTIGUOUS for level in computed]
            for row, i in enumerate(missing):
                found[i] = ([level[row] for level in computed], layouts)
                self._write(keys[i], *found[i])
        layouts = found[0][1]
        return [
            _in_layout(torch.stack([maps[level] for maps, _ in found]), layout) for level, layout in enumerate(layouts)
        ]

    def _path(self, key: str) -> Path:
        return self.folder / f"{key}{SHARD_SUFFIX}"

    def _read(self, key: str, device: torch.device) -> tuple[list[Tensor], list[str]] | None:
        """One image's maps ``[C_i, h_i, w_i]`` and their layouts, or None when not cached."""
        path = self._path(key)
        if not path.is_file():
            return None
        with safe_open(path, framework="pt", device=str(device)) as shard:
            layouts = json.loads(shard.metadata()["layouts"])
            return [shard.get_tensor(str(level)) for level in range(len(layouts))], layouts

    def _write(self, key: str, maps: list[Tensor], layouts: list[str]) -> None:
        """Atomically: a shard is whole or absent, whichever process wrote it."""
        path = self._path(key)
        partial = temporary_path(path)
        tensors = {str(level): m.detach().cpu().contiguous() for level, m in enumerate(maps)}
        save_file(tensors, partial, metadata={"layouts": json.dumps(layouts)})
        os.replace(partial, path)


def _in_layout(maps: Tensor, layout: str) -> Tensor:
    """Stacked NCHW ``maps`` in the layout the encoder gave them, with its standard strides (``dense_maps``)."""
    return maps.contiguous(memory_format=torch.channels_last) if layout == CHANNELS_LAST else maps
