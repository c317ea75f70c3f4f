"""The backbone contract: normalised RGB (+ optional patch mask) -> three feature maps.

Every backbone plugin returns a :class:`Backbone`. It takes images in ``[0, 1]`` and applies its
own mean/std, so callers never need to know which normalisation a checkpoint was trained with.
Its pretrained part lives in ``self.encoder``; when ``frozen`` that part keeps
``requires_grad=False`` and eval mode even when a parent module calls ``.train()`` (the paper
trains on top of a frozen DINOv2). Layers a backbone adds on top (e.g. a ViT's multi-scale
reassembly) stay trainable.

Checkpoints: :meth:`Backbone.load_checkpoint` reads safetensors or a ``torch.save`` state dict
(``weights_only=True``), lets the backbone translate foreign key layouts, and matches keys
strictly: missing, unexpected and mis-shaped keys are reported together in one
:class:`CheckpointMismatchError`, and nothing is loaded unless ``strict=False`` is asked for.
Even then a checkpoint of which no tensor of the pretrained ``encoder`` matches is refused (it is
another model's file: "converting" it would only copy the random initialisation).
:meth:`Backbone.save_checkpoint` writes the LetsMap layout (``state_dict()`` as safetensors),
which ``load_checkpoint`` reads back; ``letsmap weights convert`` is these two calls.

Every backbone kind offers a ``tiny`` variant so that the shared test matrix and CPU
experiments can build it in milliseconds.

A backbone is two steps: :meth:`Backbone.encoder_maps` (the pretrained encoder) and
:meth:`Backbone.neck_maps` (the layers on top, once per neck). Inside :meth:`Backbone.cached` a
frozen backbone's unmasked encoder passes go through an :class:`EncoderCache` (finetuning's
feature cache, ``letsmap.engine.feature_cache``): the encoder runs once per image, not per epoch.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import AbstractContextManager, contextmanager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import torch
from safetensors.torch import load_file, save_file
from torch import Tensor, nn

from letsmap.errors import LetsMapError

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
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
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # noqa: BLE001 - unpickling, zip, safetensors and EOF errors all mean "unreadable"
        # the first line only: torch's advice to retry with weights_only=False would let the file run code
        reason = str(error).strip().splitlines()[0][:200] if str(error).strip() else ""
        raise ValueError(
            f"checkpoint {path} cannot be read ({type(error).__name__}: {reason}); is it a truncated file or "
            "another format (official .pth, HF .safetensors/.bin and LetsMap .safetensors are read)?"
        ) from None
    if not isinstance(state, Mapping) or not all(isinstance(v, Tensor) for v in state.values()):
        raise ValueError(
            f"checkpoint {path} is not a flat name -> tensor state dict (got {type(state).__name__}); "
            "extract the backbone's state dict from a training checkpoint first"
        )
    return dict(state)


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


class EncoderCache(Protocol):
    """Where a frozen encoder's maps of unmasked images are kept between passes."""

    def maps(self, images: Tensor, compute: Callable[[Tensor], list[Tensor]]) -> list[Tensor]:
        """The maps of normalised ``images [N, 3, H, W]``, calling ``compute`` on those not kept yet."""
        ...


def is_channels_last(maps: Tensor) -> bool:
    """Whether maps ``[N, C, h, w]`` lie channels last in memory (a ViT's token grid) rather than as NCHW."""
    return maps.is_contiguous(memory_format=torch.channels_last) and not maps.is_contiguous()


def dense_maps(maps: Tensor) -> Tensor:
    """``maps`` with the standard strides of their layout (channels last or NCHW): the necks then compute bit for
    bit the same on maps rebuilt in that layout (a feature cache's), and channels last stays fast for them."""
    return maps.clone(memory_format=torch.channels_last) if is_channels_last(maps) else maps.contiguous()


def mask_to_pixels(mask: Tensor, granularity: int) -> Tensor:
    """Cell mask ``[N, H/g, W/g]`` (True = masked) -> pixel mask ``[N, 1, H, W]``."""
    return mask.repeat_interleave(granularity, 1).repeat_interleave(granularity, 2)[:, None]


class Backbone(nn.Module):
    """Image encoder with output scales at ``strides`` (default 8, 16, 32); see the module docstring for the contract.

    Subclasses set ``self.encoder`` (the pretrained part) and implement :meth:`encoder_maps` (and
    :meth:`neck_maps` when they have a neck); they call :meth:`set_frozen` once their modules exist.
    """

    strides: tuple[int, ...] = (8, 16, 32)  # the default; a backbone with other scales sets its own

    def __init__(
        self, channels: tuple[int, ...], mask_granularity: int, strides: tuple[int, ...] | None = None
    ) -> None:
        super().__init__()
        if strides is not None:
            self.strides = tuple(strides)
        if len(channels) != len(self.strides):
            raise ValueError(f"backbone: {len(channels)} channel counts for {len(self.strides)} strides {self.strides}")
        self.channels = tuple(channels)
        self.mask_granularity = mask_granularity
        self.frozen = False
        self.held = False  # set by ``held_encoder``
        self.feature_cache: EncoderCache | None = None  # set by ``cached``
        self.register_buffer("pixel_mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("pixel_std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    @property
    def input_multiple(self) -> int:
        """Image height and width must be multiples of this (every stride and mask cell fit)."""
        return math.lcm(max(self.strides), self.mask_granularity)

    def set_frozen(self, frozen: bool) -> None:
        """Freeze (or unfreeze) the pretrained ``encoder``; added layers stay trainable."""
        self.frozen = frozen
        self.encoder.requires_grad_(not frozen)
        self.train(self.training)

    def train(self, mode: bool = True) -> Backbone:
        super().train(mode)
        if self.frozen:
            self.encoder.eval()
        return self

    def encoder_grad(self) -> AbstractContextManager[None]:
        """No autograd graph through a frozen (or held) encoder: saves its activations' memory."""
        return torch.no_grad() if self.frozen or self.held else nullcontext()

    @contextmanager
    def held_encoder(self) -> Iterator[None]:
        """Encoder passes inside this block see it as a frozen one: no autograd graph and eval mode; necks train.

        A trainable encoder shared by both pathways then learns from one of them only, as a frozen one
        learns from neither (``model.pretrain_encoder_gradient``). Eval mode keeps the held pass (e.g. of a
        masked image, 75 % zeros) out of the encoder's BatchNorm statistics, which the other pathway's
        images alone then set, as they are at evaluation.
        """
        was_training = self.encoder.training
        self.held = True
        self.encoder.eval()
        try:
            yield
        finally:
            self.held = False
            self.encoder.train(was_training)

    @contextmanager
    def cached(self, cache: EncoderCache) -> Iterator[None]:
        """Unmasked encoder passes read and fill ``cache`` inside this block; only a frozen encoder's maps keep."""
        if not self.frozen:
            raise ValueError(f"{type(self).__name__}: only a frozen encoder's features can be cached")
        self.feature_cache = cache
        try:
            yield
        finally:
            self.feature_cache = None

    def forward(self, images: Tensor, mask: Tensor | None = None, neck: nn.Module | None = None) -> list[Tensor]:
        """``images [N, 3, H, W]`` in [0, 1], ``mask [N, H/g, W/g]`` bool -> ``[N, C_i, H/s_i, W/s_i]``.

        ``neck``: a copy of :meth:`trainable_neck` to use instead of the backbone's own (a pathway's
        own neck on the shared encoder); None uses the backbone's.
        """
        return self.forward_necks(images, (neck,), mask)[0]

    def forward_necks(
        self, images: Tensor, necks: Sequence[nn.Module | None], mask: Tensor | None = None
    ) -> list[list[Tensor]]:
        """The maps of ``images`` through each of ``necks`` (None: the backbone's own), from one encoder
        pass: both pathways' features of an unmasked image without running a frozen ViT twice."""
        n, c, h, w = images.shape
        m = self.input_multiple
        if c != 3 or h % m or w % m:
            raise ValueError(f"images must be [N, 3, H, W] with H, W multiples of {m}; got {list(images.shape)}")
        g = self.mask_granularity
        if mask is not None and (mask.dtype != torch.bool or tuple(mask.shape) != (n, h // g, w // g)):
            raise ValueError(
                f"mask must be bool [N, H/{g}, W/{g}] = {[n, h // g, w // g]}; got {mask.dtype} {list(mask.shape)}"
            )
        if any(neck is not None for neck in necks) and self.trainable_neck() is None:
            raise ValueError(f"{type(self).__name__} has no neck of its own; a pathway's neck cannot replace it")
        x = (images - self.pixel_mean) / self.pixel_std
        if mask is None and self.feature_cache is not None:
            maps = self.feature_cache.maps(x, self._encoder_pass)
        else:
            maps = self._encoder_pass(x, mask)
        return self.neck_maps(maps, (h, w), necks)

    def _encoder_pass(self, x: Tensor, mask: Tensor | None = None) -> list[Tensor]:
        with self.encoder_grad():
            return [dense_maps(m) for m in self.encoder_maps(x, mask)]

    def encoder_maps(self, x: Tensor, mask: Tensor | None) -> list[Tensor]:
        """Normalised images ``[N, 3, H, W]`` (+ mask) -> the pretrained encoder's maps (what ``frozen`` fixes)."""
        raise NotImplementedError

    def neck_maps(
        self, maps: list[Tensor], image_size: tuple[int, int], necks: Sequence[nn.Module | None]
    ) -> list[list[Tensor]]:
        """The encoder's ``maps`` of ``image_size`` images -> the three feature maps through each of ``necks``.

        Without a neck of its own (a CNN) the encoder's maps are the feature maps, for every entry (all None).
        """
        return [maps for _ in necks]

    def trainable_neck(self) -> nn.Module | None:
        """The layers on top of the encoder that map its output to the three maps, if it has any.

        A pathway may own a copy (``model.pathway_necks = "per_pathway"``) so that on a frozen encoder
        no trained layer is shared between the pathways. CNN backbones have none (None).
        """
        return None

    def adapt_checkpoint(self, state: dict[str, Tensor]) -> tuple[nn.Module, dict[str, Tensor], str]:
        """Which module a checkpoint loads into, its keys renamed for it, and the layout's name.

        The default is the LetsMap layout: this backbone's own ``state_dict()``. Backbones that
        read foreign layouts (official or HF checkpoints) override this.
        """
        return self, state, "letsmap"

    def with_weights(self, path: Path | None, strict: bool) -> Backbone:
        """This backbone after loading ``path`` (if given); what factories return."""
        if path is not None:
            self.load_checkpoint(path, strict=strict)
        return self

    def load_checkpoint(self, path: Path, strict: bool = True) -> LoadReport:
        """Load weights from ``path`` (any layout :meth:`adapt_checkpoint` knows); see the module doc."""
        target, state, layout = self.adapt_checkpoint(read_state_dict(path))
        encoder_prefix = "" if target is self.encoder else "encoder."
        return load_matching(
            target, state, strict=strict, source=str(path), layout=layout, encoder_prefix=encoder_prefix
        )

    def save_checkpoint(self, path: Path) -> None:
        """Write ``state_dict()`` as safetensors (the LetsMap layout)."""
        state = {k: v.detach().cpu().contiguous() for k, v in self.state_dict().items()}
        save_file(state, Path(path), metadata={"format": LETSMAP_FORMAT})


class InputMaskedBackbone(Backbone):
    """A backbone whose ``encoder`` maps ``[N, 3, H, W]`` to the three maps itself (a CNN).

    Masking zeroes the masked pixels of the normalised input (SparK's convention for CNNs).
    """

    def __init__(
        self, encoder: nn.Module, channels: tuple[int, ...], mask_granularity: int, frozen: bool,
        strides: tuple[int, ...] | None = None,
    ) -> None:
        super().__init__(channels=channels, mask_granularity=mask_granularity, strides=strides)
        self.encoder = encoder
        self.set_frozen(frozen)

    def encoder_maps(self, x: Tensor, mask: Tensor | None) -> list[Tensor]:
        if mask is not None:
            x = x.masked_fill(mask_to_pixels(mask, self.mask_granularity), 0.0)
        return self.encoder(x)
