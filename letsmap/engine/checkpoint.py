"""Checkpoints: one safetensors file holding model, optimiser and RNG tensors plus JSON metadata.

The metadata (key ``letsmap``) carries the resolved recipe, plugin versions, git revision, the
training position and every non-tensor piece of optimiser state, and a SHA-256 of all tensor
bytes; the key ``letsmap_sha256`` holds a SHA-256 of that metadata text, so a damaged byte anywhere
(a tensor, or a recorded camera or recipe value) is caught on load. They guard against accidents,
not against an editor who recomputes them: nothing is signed. Writes go to a
temporary file in the same folder (``.<name>.tmp-<pid>``), then are renamed over the target, so a
crash never leaves a half-written checkpoint under a checkpoint's name; a resumed run deletes the
temporary files a kill left.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
from collections.abc import Iterator, Mapping
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import save_file
from torch import Tensor

from letsmap.engine.run_folder import remove_partial_writes, temporary_path
from letsmap.errors import LetsMapError

FORMAT = "letsmap-checkpoint/2"  # /1 had no checksum over its metadata
META_KEY, META_DIGEST_KEY = "letsmap", "letsmap_sha256"
MODEL_PREFIX, OPTIM_PREFIX, RNG_PREFIX = "model/", "optim/", "rng/"
_STEP_FILE = re.compile(r"step_(\d+)\.safetensors$")


class CheckpointError(LetsMapError):
    """A checkpoint that cannot be read or does not fit; the message names the file."""


@dataclass
class Checkpoint:
    """What a checkpoint file holds, split back into its parts."""

    path: Path
    model: dict[str, Tensor]
    meta: dict[str, Any]
    optimizer: dict[str, Any] | None = None  # a torch optimizer state_dict
    rng: dict[str, Tensor] = field(default_factory=dict)


def tensor_digest(tensors: Mapping[str, Tensor]) -> str:
    """sha256 of named tensors: every name, dtype, shape and byte, in name order (on any device)."""
    digest = hashlib.sha256()
    for key in sorted(tensors):
        t = tensors[key].detach().cpu().contiguous()
        digest.update(key.encode())
        digest.update(str(t.dtype).encode() + str(tuple(t.shape)).encode())
        digest.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def _flatten_optimizer(state: Mapping[str, Any]) -> tuple[dict[str, Tensor], dict[str, Any]]:
    """A torch optimizer state_dict -> (tensors keyed optim/<param>/<name>, JSON-able rest)."""
    tensors: dict[str, Tensor] = {}
    scalars: dict[str, dict[str, Any]] = {}
    for index, entries in state["state"].items():
        for name, value in entries.items():
            if isinstance(value, Tensor):
                tensors[f"{OPTIM_PREFIX}{index}/{name}"] = value
            else:
                scalars.setdefault(str(index), {})[name] = value
    return tensors, {"param_groups": state["param_groups"], "scalars": scalars}


def _unflatten_optimizer(tensors: Mapping[str, Tensor], rest: Mapping[str, Any]) -> dict[str, Any]:
    state: dict[int, dict[str, Any]] = {}
    for key, value in tensors.items():
        index, name = key[len(OPTIM_PREFIX) :].split("/", 1)
        state.setdefault(int(index), {})[name] = value
    for index, entries in rest["scalars"].items():
        state.setdefault(int(index), {}).update(entries)
    return {"state": state, "param_groups": rest["param_groups"]}


def _own_storage(tensors: Mapping[str, Tensor]) -> dict[str, Tensor]:
    """CPU, contiguous, and no two entries sharing memory (safetensors refuses shared storage)."""
    out, seen = {}, set()
    for key, value in tensors.items():
        t = value.detach().to("cpu").contiguous()
        ptr = t.untyped_storage().data_ptr()
        if ptr in seen and t.numel():
            t = t.clone()
        seen.add(t.untyped_storage().data_ptr())
        out[key] = t
    return out


def save_checkpoint(
    path: Path,
    model_state: Mapping[str, Tensor],
    meta: Mapping[str, Any],
    optimizer_state: Mapping[str, Any] | None = None,
    rng: Mapping[str, Tensor] | None = None,
) -> Path:
    """Write a checkpoint atomically; ``meta`` must be JSON-serialisable."""
    tensors = {f"{MODEL_PREFIX}{k}": v for k, v in model_state.items()}
    full_meta: dict[str, Any] = {**meta, "format": FORMAT}
    if optimizer_state is not None:
        optim_tensors, full_meta["optimizer"] = _flatten_optimizer(optimizer_state)
        tensors.update(optim_tensors)
    tensors.update({f"{RNG_PREFIX}{k}": v for k, v in (rng or {}).items()})
    tensors = _own_storage(tensors)
    full_meta["sha256"] = tensor_digest(tensors)
    text = json.dumps(full_meta)
    tmp = temporary_path(path)
    with writing(path, tmp):
        path.parent.mkdir(parents=True, exist_ok=True)
        save_file(tensors, str(tmp), metadata={META_KEY: text, META_DIGEST_KEY: _text_digest(text)})
        with open(tmp, "rb") as handle:
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    return path


@contextmanager
def writing(path: Path, tmp: Path | None = None) -> Iterator[None]:
    """Write ``path`` (through ``tmp``, removed whatever happens): a full disk or a read-only folder becomes
    one CheckpointError naming the file (safetensors reports them as SafetensorError, not OSError)."""
    try:
        yield
    except (SafetensorError, OSError) as error:
        raise CheckpointError(f"{path}: cannot write it ({error}); disk full, or folder read-only?") from None
    finally:
        if tmp is not None:
            with suppress(OSError):
                tmp.unlink(missing_ok=True)


def _text_digest(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def _header(path: Path) -> dict[str, str]:
    try:
        with safe_open(str(path), framework="pt") as handle:
            return handle.metadata() or {}
    except (SafetensorError, OSError, ValueError) as error:
        raise CheckpointError(f"{path}: not a readable checkpoint ({error}); is it truncated or corrupted?") from None


def is_run_checkpoint(path: Path) -> bool:
    """Whether ``path`` is a safetensors file written by ``save_checkpoint`` (header only; False when unreadable)."""
    try:
        return META_KEY in _header(path)
    except CheckpointError:
        return False


def read_meta(path: Path) -> dict[str, Any]:
    """Only the metadata of a checkpoint, verified against its checksum (cheap: the header alone is read)."""
    header = _header(path)
    raw = header.get(META_KEY)
    if raw is None:
        raise CheckpointError(f"{path}: safetensors file without LetsMap metadata; not a LetsMap checkpoint")
    try:
        meta = json.loads(raw)
    except json.JSONDecodeError as error:
        raise CheckpointError(f"{path}: checkpoint metadata is not valid JSON ({error})") from None
    except RecursionError:
        raise CheckpointError(f"{path}: checkpoint metadata is nested too deeply for a LetsMap checkpoint") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        found = meta.get("format") if isinstance(meta, dict) else None
        raise CheckpointError(
            f"{path}: checkpoint format {found!r}, expected {FORMAT!r} (checkpoints of format /1, whose checksum "
            "does not cover their metadata, are no longer read)"
        )
    if header.get(META_DIGEST_KEY) != _text_digest(raw):
        raise CheckpointError(f"{path}: the metadata does not match its checksum; the file is corrupted or was edited")
    return meta


def load_checkpoint(path: Path | str, device: torch.device | str = "cpu") -> Checkpoint:
    """Read and verify a checkpoint; CheckpointError names the file on any damage."""
    path = Path(path)
    if path.is_dir():
        raise CheckpointError(f"{path}: is a folder, not a checkpoint file (a .safetensors file written by a run)")
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint file not found")
    meta = read_meta(path)
    try:
        with safe_open(str(path), framework="pt", device="cpu") as handle:
            tensors = {key: handle.get_tensor(key) for key in handle.keys()}  # noqa: SIM118
    except (SafetensorError, OSError, ValueError, RuntimeError) as error:
        raise CheckpointError(f"{path}: cannot read tensors ({error}); the file is truncated or corrupted") from None
    if tensor_digest(tensors) != meta.get("sha256"):
        raise CheckpointError(f"{path}: tensor data does not match its checksum; the file is corrupted")
    parts: dict[str, dict[str, Tensor]] = {MODEL_PREFIX: {}, OPTIM_PREFIX: {}, RNG_PREFIX: {}}
    for key, value in tensors.items():
        prefix = next((p for p in parts if key.startswith(p)), None)
        if prefix is None:
            raise CheckpointError(f"{path}: tensor '{key}' is none of a checkpoint's ({', '.join(parts)}...); not a "
                                  "LetsMap checkpoint")  # fmt: skip
        parts[prefix][key if prefix == OPTIM_PREFIX else key[len(prefix) :]] = value
    model = {k: v.to(device) for k, v in parts[MODEL_PREFIX].items()}
    optimizer = _unflatten_optimizer(parts[OPTIM_PREFIX], meta["optimizer"]) if "optimizer" in meta else None
    return Checkpoint(path=path, model=model, meta=meta, optimizer=optimizer, rng=parts[RNG_PREFIX])


class CheckpointFolder:
    """The checkpoints of one stage: ``step_<n>.safetensors`` (last K kept), ``best`` and ``final``."""

    def __init__(self, root: Path, keep_last: int) -> None:
        self.root, self.keep_last = root, keep_last

    def step_path(self, step: int) -> Path:
        return self.root / f"step_{step:08d}.safetensors"

    @property
    def best_path(self) -> Path:
        return self.root / "best.safetensors"

    @property
    def final_path(self) -> Path:
        return self.root / "final.safetensors"

    def steps(self) -> list[int]:
        """Steps that have a checkpoint, ascending."""
        if not self.root.is_dir():
            return []
        return sorted(int(m.group(1)) for p in self.root.iterdir() if (m := _STEP_FILE.match(p.name)))

    def latest(self) -> Path | None:
        steps = self.steps()
        return self.step_path(steps[-1]) if steps else None

    def remove_partial_writes(self) -> list[Path]:
        """Delete the temporary files of writes a killed process never finished; returns them."""
        return remove_partial_writes(self.root)

    def latest_intact(self, device: torch.device | str) -> tuple[Checkpoint | None, dict[int, CheckpointError]]:
        """The newest step checkpoint that loads and verifies, and the steps newer than it that did not (why)."""
        damaged: dict[int, CheckpointError] = {}
        for step in reversed(self.steps()):
            try:
                return load_checkpoint(self.step_path(step), device), damaged
            except CheckpointError as error:
                damaged[step] = error
        return None, damaged

    def set_aside(self, step: int) -> Path:
        """Rename a damaged step checkpoint to ``step_<n>.safetensors.damaged``: kept, never loaded or pruned."""
        damaged = self.step_path(step).with_suffix(".safetensors.damaged")
        with writing(damaged):
            os.replace(self.step_path(step), damaged)
        return damaged

    def prune(self) -> None:
        """Delete step checkpoints beyond the newest ``keep_last``."""
        for step in self.steps()[: -self.keep_last]:
            with writing(self.step_path(step)):
                self.step_path(step).unlink(missing_ok=True)

    def copy_to(self, source: Path, target: Path) -> None:
        """Copy a written checkpoint to ``best``/``final`` atomically."""
        tmp = temporary_path(target)
        with writing(target, tmp):
            shutil.copyfile(source, tmp)
            os.replace(tmp, target)
