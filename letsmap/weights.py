"""Backbone weight files: read a state dict of any layout, match it key by key, write the LetsMap layout.

A backbone's weights (``model.backbone.weights``, ``letsmap weights convert``) are one flat name ->
tensor mapping: safetensors, or a ``torch.save`` state dict read with ``weights_only=True``. Keys are
matched strictly: missing, unexpected and mis-shaped keys are reported together in one
:class:`CheckpointMismatchError`, and nothing is loaded unless ``strict=False`` is asked for. Even
then a file of which no tensor of the pretrained ``encoder`` matches is refused (another model's
file: "converting" it would only copy the random initialisation). What LetsMap writes is the
module's ``state_dict()`` as safetensors. Which foreign layouts a kind reads is its own
(``Backbone.adapt_checkpoint``); run checkpoints (model, optimiser, RNG) are ``letsmap.engine.checkpoint``.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file
from torch import Tensor, nn

from letsmap.engine.run_folder import write_replacing
from letsmap.errors import LetsMapError

LETSMAP_FORMAT = "letsmap-backbone"


@dataclass
class LoadReport:
    """How a checkpoint's keys matched a module: everything that did not, in one place."""

    source: str
    layout: str  # which key layout the checkpoint was read as, e.g. "dinov2-official"
    loaded: list[str] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)
    unexpected: list[str] = field(default_factory=list)
    mismatched: list[tuple[str, tuple[int, ...], tuple[int, ...]]] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not (self.missing or self.unexpected or self.mismatched)

    def __str__(self) -> str:
        lines = [f"checkpoint {self.source} (read as {self.layout}): {len(self.loaded)} tensors match"]
        if self.missing:
            lines.append(f"  missing in checkpoint ({len(self.missing)}): {', '.join(self.missing)}")
        if self.unexpected:
            lines.append(f"  unexpected in checkpoint ({len(self.unexpected)}): {', '.join(self.unexpected)}")
        for key, want, got in self.mismatched:
            lines.append(f"  wrong shape: {key}: model wants {list(want)}, checkpoint has {list(got)}")
        return "\n".join(lines)


class CheckpointMismatchError(LetsMapError, ValueError):
    """A strict load found missing, unexpected or mis-shaped keys, or no encoder tensor matched; nothing was loaded."""

    def __init__(self, report: LoadReport, encoder_matched: bool = True) -> None:
        advice = (
            "Check the variant, or pass strict=False to load the matching tensors only."
            if encoder_matched
            else "Not one tensor of the pretrained encoder matched: this is not a checkpoint of this backbone "
            "(check the kind and the variant)."
        )
        super().__init__(f"{report}\nNothing was loaded. {advice}")
        self.report = report


def read_state_dict(path: Path) -> dict[str, Tensor]:
    """Tensors of a ``.safetensors`` file or a ``torch.save``d flat state dict, on the CPU."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist or is not a file")
    try:
        if path.suffix == ".safetensors":
            return load_file(path)
        with warnings.catch_warnings():  # a legacy (non-zip) pickle of protocol > 2 warns and still loads
            warnings.filterwarnings("ignore", message="Detected pickle protocol", category=UserWarning)
            state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # noqa: BLE001 - unpickling, zip, safetensors and EOF errors all mean "unreadable"
        raise ValueError(
            f"checkpoint {path} cannot be read ({type(error).__name__}: {_unreadable_reason(error)}); is it a "
            "truncated file or another format (official .pth, HF .safetensors/.bin and LetsMap .safetensors are read)?"
        ) from None
    if not isinstance(state, Mapping) or not all(isinstance(v, Tensor) for v in state.values()):
        raise ValueError(
            f"checkpoint {path} is not a flat name -> tensor state dict (got {type(state).__name__}); "
            "extract the backbone's state dict from a training checkpoint first"
        )
    return dict(state)


def _unreadable_reason(error: Exception) -> str:
    """What made a load fail, without torch's advice to retry with weights_only=False (that lets the file run code)."""
    text = str(error).strip()
    if "WeightsUnpickler error:" in text:  # torch's own diagnosis follows its advice
        text = text.split("WeightsUnpickler error:", 1)[1].strip()
        return text.split(". ")[0].splitlines()[0][:200]
    return text.splitlines()[0][:200] if text else ""


def load_matching(
    module: nn.Module,
    state: Mapping[str, Tensor],
    *,
    strict: bool,
    source: str,
    layout: str,
    encoder_prefix: str = "",
) -> LoadReport:
    """Compare ``state`` with ``module``'s keys and shapes; load all of it, or the matching part.

    With ``strict`` any mismatch raises :class:`CheckpointMismatchError` before a single tensor
    is copied; otherwise the matching tensors are loaded and the report says what was skipped.
    Either way, when no matching key starts with ``encoder_prefix`` (the pretrained part's keys in
    ``module``; "" = every key), it raises before copying anything.
    """
    expected = module.state_dict()
    report = LoadReport(source=source, layout=layout)
    report.missing = sorted(k for k in expected if k not in state)
    report.unexpected = sorted(k for k in state if k not in expected)
    for key in sorted(k for k in state if k in expected):
        want, got = tuple(expected[key].shape), tuple(state[key].shape)
        if want == got:
            report.loaded.append(key)
        else:
            report.mismatched.append((key, want, got))
    if strict and not report.ok:
        raise CheckpointMismatchError(report)
    if not any(key.startswith(encoder_prefix) for key in report.loaded):
        raise CheckpointMismatchError(report, encoder_matched=False)
    module.load_state_dict({k: state[k] for k in report.loaded}, strict=False)
    return report


def write_state_dict(module: nn.Module, path: Path) -> None:
    """``module.state_dict()`` as safetensors (the LetsMap layout, which :func:`read_state_dict` reads back),
    written to a temporary file beside ``path`` and renamed into place: a failure leaves nothing half-written."""
    state = {k: v.detach().cpu().contiguous() for k, v in module.state_dict().items()}
    write_replacing(Path(path), lambda partial: save_file(state, partial, metadata={"format": LETSMAP_FORMAT}))


def is_letsmap_backbone_file(path: Path) -> bool:
    """Whether ``path`` is a safetensors file written by :func:`write_state_dict` (``weights convert``'s output)."""
    try:
        with safe_open(str(path), "pt") as handle:
            return (handle.metadata() or {}).get("format") == LETSMAP_FORMAT
    except Exception:  # noqa: BLE001 - any file that safetensors cannot open is not one
        return False
