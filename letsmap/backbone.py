"""The backbone contract: images in [0, 1] (+ an optional cell mask) -> one feature map per stride.

Every backbone plugin's factory returns a :class:`Backbone`, an abstract base the model relies on:

- ``Backbone.__init__(encoder, channels, mask_granularity, frozen, strides=(8, 16, 32), mean, std)``
  takes the pretrained part (``encoder``: what ``frozen`` fixes, what checkpoints must match, what a
  feature cache keeps), the output channels per stride, the mask cell size in pixels and the
  normalisation (ImageNet's mean/std by default; images arrive in [0, 1] and the backbone normalises
  them, so callers never need to know which normalisation a checkpoint was trained with);
- a subclass implements :meth:`Backbone.encoder_maps` (normalised images -> the encoder's maps) and
  :meth:`Backbone.masked_encoder_maps` (the same with masked cells hidden, T-MAE's semantic pass),
  and, when it has layers on top of the encoder, :meth:`Backbone.neck_maps` and
  :meth:`Backbone.trainable_neck` (a ViT's reassembly; a CNN has none);
- ``forward``, ``forward_necks``, ``set_frozen``, ``held_encoder`` and ``cached`` are the base's only:
  they check the input, normalise, mask, cache and freeze the same way for every backbone, and a
  subclass defining one is refused when it is defined (``TypeError`` naming it).

When ``frozen`` the encoder keeps ``requires_grad=False`` and eval mode even when a parent module calls
``.train()`` (the paper trains on top of a frozen DINOv2); layers added on top stay trainable. Every
backbone kind offers a ``tiny`` variant so that the conformance kit (``letsmap.testing``) and CPU
experiments build it in milliseconds. Weight files are read and written by ``letsmap.weights``
(:meth:`Backbone.load_checkpoint`, :meth:`Backbone.save_checkpoint`; ``letsmap weights convert`` is
these two calls). Inside :meth:`Backbone.cached` a frozen backbone's unmasked encoder passes go
through an :class:`EncoderCache` (finetuning's feature cache, ``letsmap.engine.feature_cache``): the
encoder runs once per image, not per epoch.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import AbstractContextManager, contextmanager, nullcontext
from pathlib import Path
from typing import Any, Protocol

import torch
from torch import Tensor, nn

from letsmap.weights import LoadReport, load_matching, read_state_dict, write_state_dict

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
FINAL = ("forward", "forward_necks", "set_frozen", "held_encoder", "cached")  # what a subclass may not define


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


class Backbone(nn.Module, ABC):
    """Image encoder with output scales at ``strides`` (default 8, 16, 32); see the module docstring for the contract.

    Subclasses pass their pretrained ``encoder`` to ``__init__`` and implement :meth:`encoder_maps` and
    :meth:`masked_encoder_maps` (and :meth:`neck_maps`, :meth:`trainable_neck` when they have a neck).
    """

    strides: tuple[int, ...] = (8, 16, 32)  # the default; a backbone with other scales passes its own

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        defined = [name for name in FINAL if name in vars(cls)]
        if defined:
            raise TypeError(
                f"{cls.__qualname__} defines {', '.join(defined)}, which only letsmap.api.Backbone may: they check, "
                "normalise, mask, cache and freeze alike for every backbone. Implement encoder_maps and "
                "masked_encoder_maps (and neck_maps, trainable_neck for layers on top of the encoder) instead."
            )

    def __init__(
        self,
        encoder: nn.Module,
        channels: Sequence[int],
        mask_granularity: int,
        frozen: bool,
        strides: Sequence[int] | None = None,
        mean: Sequence[float] = IMAGENET_MEAN,
        std: Sequence[float] = IMAGENET_STD,
    ) -> None:
        super().__init__()
        name = type(self).__name__
        if strides is not None:
            self.strides = tuple(strides)
        if len(channels) != len(self.strides):
            raise ValueError(f"{name}: {len(channels)} channel counts for {len(self.strides)} strides {self.strides}")
        if mask_granularity < 1:
            raise ValueError(f"{name}: mask_granularity must be a positive number of pixels, got {mask_granularity}")
        if len(mean) != 3 or len(std) != 3 or min(std) <= 0:
            raise ValueError(f"{name}: mean and std are 3 values (RGB), std positive; got {mean}, {std}")
        self.channels = tuple(channels)
        self.mask_granularity = mask_granularity
        self.frozen = False
        self.held = False  # set by ``held_encoder``
        self.feature_cache: EncoderCache | None = None  # set by ``cached``
        self.register_buffer("pixel_mean", torch.tensor(mean).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("pixel_std", torch.tensor(std).view(1, 3, 1, 1), persistent=False)
        self.encoder = encoder
        self.set_frozen(frozen)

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
            maps = self.encoder_maps(x) if mask is None else self.masked_encoder_maps(x, mask)
            return [dense_maps(m) for m in maps]

    @abstractmethod
    def encoder_maps(self, x: Tensor) -> list[Tensor]:
        """Normalised images ``[N, 3, H, W]`` -> the pretrained encoder's maps (what ``frozen`` fixes).

        Without a neck of its own (a CNN) these are the feature maps ``[N, C_i, H/s_i, W/s_i]``, one per stride.
        """

    @abstractmethod
    def masked_encoder_maps(self, x: Tensor, mask: Tensor) -> list[Tensor]:
        """:meth:`encoder_maps` of images whose cells ``mask [N, H/g, W/g]`` (True = masked) are hidden.

        The semantic pathway's pass in pretraining (T-MAE): the maps must not see the masked pixels, and
        an all-False mask gives the unmasked maps. A CNN zeroes the masked pixels of its input
        (:class:`InputMaskedBackbone`); a ViT drops or replaces the masked patches.
        """

    def neck_maps(
        self, maps: list[Tensor], image_size: tuple[int, int], necks: Sequence[nn.Module | None]
    ) -> list[list[Tensor]]:
        """The encoder's ``maps`` of ``image_size`` images -> the feature maps through each of ``necks``.

        Without a neck of its own (a CNN) the encoder's maps are the feature maps, for every entry (all None).
        """
        return [maps for _ in necks]

    def trainable_neck(self) -> nn.Module | None:
        """The layers on top of the encoder that map its output to the feature maps, if it has any.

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
        """Load weights from ``path`` (any layout :meth:`adapt_checkpoint` knows); see ``letsmap.weights``."""
        target, state, layout = self.adapt_checkpoint(read_state_dict(path))
        encoder_prefix = "" if target is self.encoder else "encoder."
        return load_matching(
            target, state, strict=strict, source=str(path), layout=layout, encoder_prefix=encoder_prefix
        )

    def save_checkpoint(self, path: Path) -> None:
        """Write ``state_dict()`` as safetensors (the LetsMap layout)."""
        write_state_dict(self, path)


class InputMaskedBackbone(Backbone):
    """A backbone whose ``encoder`` maps ``[N, 3, H, W]`` to the feature maps itself (a CNN).

    Masking zeroes the masked pixels of the normalised input (SparK's convention for CNNs).
    """

    def encoder_maps(self, x: Tensor) -> list[Tensor]:
        return self.encoder(x)

    def masked_encoder_maps(self, x: Tensor, mask: Tensor) -> list[Tensor]:
        return self.encoder(x.masked_fill(mask_to_pixels(mask, self.mask_granularity), 0.0))


def declared_channels(capabilities: Mapping[str, Any], config: Any) -> tuple[tuple[int, ...], str] | None:
    """The output channels a kind's capabilities declare for ``config``, and the key that declares them.

    ``channels_by_variant[config.variant]`` where the kind lists the variant, else ``channels`` (the default
    variant's) for a config at its default variant; None where the capabilities say nothing for it.
    """
    variant = getattr(config, "variant", None)
    by_variant = capabilities.get("channels_by_variant") or {}
    if variant in by_variant:
        return tuple(by_variant[variant]), f"channels_by_variant[{variant!r}]"
    field = type(config).model_fields.get("variant")
    if "channels" in capabilities and (field is None or variant == field.default):
        return tuple(capabilities["channels"]), "channels"
    return None


def map_problems(backbone: Backbone, maps: Sequence[Tensor], images: Tensor) -> list[str]:
    """What is wrong with ``maps`` as ``backbone``'s output for ``images [N, 3, H, W]``: one line per problem."""
    n, _, h, w = images.shape
    strides, channels = backbone.strides, backbone.channels
    if len(maps) != len(strides):
        return [f"it gives {len(maps)} maps for its {len(strides)} strides {list(strides)}"]
    return [
        f"map {i} (stride {s}) is {list(m.shape)}, but channels {list(channels)} and strides {list(strides)} (what "
        f"the adapters are built for) make it {[n, c, h // s, w // s]}"
        for i, (m, c, s) in enumerate(zip(maps, channels, strides, strict=True))
        if tuple(m.shape) != (n, c, h // s, w // s)
    ]


def output_problems(backbone: Backbone, capabilities: Mapping[str, Any], config: Any) -> list[str]:
    """Whether a ``[1, 3, m, m]`` forward gives the maps ``backbone.channels`` and ``strides`` promise (what the
    adapters are built for) and the channels the kind's capabilities declare (what ``letsmap plugins`` shows).

    The forward runs on the backbone's device, the meta device too (shapes only). A backbone whose forward
    cannot run there says nothing: the run, or the conformance kit, reports that forward's error.
    """
    m = backbone.input_multiple
    images = torch.rand(1, 3, m, m, device=backbone.pixel_mean.device)
    was_training = backbone.training
    try:
        with torch.no_grad():
            maps = backbone.eval()(images)
    except Exception:  # noqa: BLE001 - an operation without a meta kernel, or a forward that fails anyway
        return []
    finally:
        backbone.train(was_training)
    problems = map_problems(backbone, maps, images)
    if problems:  # maps of the wrong shape (an empty one too): their strides mean nothing
        return problems
    outputs = {m // features.shape[-1]: features.shape[1] for features in maps}  # stride -> channels it outputs
    declared = declared_channels(capabilities, config)
    if declared is not None:
        channels, key = declared
        strides = tuple(capabilities.get("strides", backbone.strides))
        if len(strides) != len(channels) or any(outputs.get(s) != c for s, c in zip(strides, channels, strict=False)):
            problems.append(
                f"its capabilities declare channels {list(channels)} ({key}) at strides {list(strides)}, but it "
                f"outputs channels {[outputs.get(s) for s in strides]} there"
            )
    return problems
