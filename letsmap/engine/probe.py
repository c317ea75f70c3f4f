"""A linear probe of front-view classes on each pathway's frozen features: does pretraining teach semantics?

After a pretraining stage, where the data carries camera 0's FV classes (as BEV classes), a 1x1 linear
classifier is fitted on the features of each pathway (``LetsMapModel.pathway_features``) of training
windows, with the labels resized (nearest) to the feature grid, and scored on the validation windows with
its logits resized (bilinear) to the image: FV mIoU over the 8 classes. The same is done on an untrained
model of the same recipe and seed, and a per-pixel majority class fitted on the same training windows is
the prior. No BEV label is read.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from letsmap.data.batch import Batch
from letsmap.engine.metrics import ConfusionMatrix
from letsmap.engine.priors import fit_bev_prior
from letsmap.palette import BEV_CLASSES, IGNORE_INDEX

PROBE_PREFIX = "probe: "
PIXEL_PRIOR = "prior: per-pixel majority FV class"
PROBE_STEPS = 300
PROBE_LR = 0.05
PROBE_PIXELS = 65536  # labelled training pixels a probe is fitted on, at most


def _features(model: nn.Module, batches: Iterable[Batch], device: torch.device) -> tuple[dict[str, Tensor], Tensor]:
    """Each pathway's features ``[N, C, h, w]`` and the FV classes ``[N, H, W]`` of camera 0 at t0."""
    per_pathway: dict[str, list[Tensor]] = {}
    classes = []
    was_training = model.training
    model.eval()
    with torch.no_grad():
        for batch in batches:
            batch = batch.to(device)
            for name, features in model.pathway_features(batch.images[:, 0, 0]).items():
                per_pathway.setdefault(name, []).append(features.float().cpu())
            classes.append(batch.fv_semantics[:, 0].cpu())
    model.train(was_training)
    return {name: torch.cat(maps) for name, maps in per_pathway.items()}, torch.cat(classes)


def _fit(features: Tensor, classes: Tensor, num_classes: int) -> nn.Conv2d:
    """A 1x1 conv fitted by full-batch Adam on features ``[N, C, h, w]`` against classes ``[N, H, W]``.

    A 1x1 conv is a linear classifier of each pixel's feature vector, so it is fitted as one on the labelled
    pixels: at most ``PROBE_PIXELS`` of them, drawn with a fixed seed (the probe's cost stays bounded at any
    feature stride; the score is on every validation pixel).
    """
    target = F.interpolate(classes[:, None].float(), size=features.shape[-2:], mode="nearest")[:, 0].long()
    pixels = features.permute(0, 2, 3, 1).reshape(-1, features.shape[1])  # [N * h * w, C]
    target = target.reshape(-1)
    labelled = ((target >= 0) & (target < num_classes)).nonzero()[:, 0]
    if len(labelled) > PROBE_PIXELS:
        drawn = torch.randperm(len(labelled), generator=torch.Generator().manual_seed(0))[:PROBE_PIXELS]
        labelled = labelled[drawn.sort().values]
    pixels, target = pixels[labelled], target[labelled]  # [P, C], [P]
    mean, std = pixels.mean(dim=0), pixels.std(dim=0).clamp(min=1e-6)
    probe = nn.Linear(features.shape[1], num_classes)
    optimizer = torch.optim.Adam(probe.parameters(), lr=PROBE_LR)
    normalised = (pixels - mean) / std
    with torch.enable_grad():
        for _ in range(PROBE_STEPS):
            optimizer.zero_grad()
            F.cross_entropy(probe(normalised), target).backward()
            optimizer.step()
    fitted = nn.Conv2d(features.shape[1], num_classes, 1)  # normalisation folded in: probe((x - m) / s)
    with torch.no_grad():
        weight = probe.weight / std
        fitted.weight.copy_(weight[:, :, None, None])
        fitted.bias.copy_(probe.bias - weight @ mean)
    return fitted


def _score(probe: nn.Conv2d, features: Tensor, classes: Tensor, num_classes: int) -> float:
    with torch.no_grad():
        logits = F.interpolate(probe(features), size=classes.shape[-2:], mode="bilinear", align_corners=False)
    matrix = ConfusionMatrix(num_classes)
    matrix.update(logits.argmax(1), torch.where((classes >= 0) & (classes < num_classes), classes, IGNORE_INDEX))
    return matrix.miou()


def probe_rows(
    models: dict[str, nn.Module],
    train_batches: Callable[[], Iterable[Batch]],
    val_batches: Callable[[], Iterable[Batch]],
    device: torch.device,
    num_classes: int = len(BEV_CLASSES),
) -> dict[str, dict[str, float]]:
    """``{"probe: <pathway> pathway, <model>": {"probe/fv_miou": ...}, PIXEL_PRIOR: {...}}`` for ``models``
    (label -> model, e.g. "this model" and "untrained")."""
    rows: dict[str, dict[str, float]] = {}
    val_classes = None
    for label, model in models.items():
        train_features, train_classes = _features(model, train_batches(), device)
        val_features, val_classes = _features(model, val_batches(), device)
        for pathway, features in train_features.items():
            probe = _fit(features, train_classes, num_classes)
            score = _score(probe, val_features[pathway], val_classes, num_classes)
            rows[f"{PROBE_PREFIX}{pathway} pathway, {label}"] = {"probe/fv_miou": score}
    if val_classes is not None:
        known = (train_classes >= 0) & (train_classes < num_classes)
        prior = fit_bev_prior(torch.where(known, train_classes, IGNORE_INDEX), num_classes).classes  # per pixel
        matrix = ConfusionMatrix(num_classes)
        truth = torch.where((val_classes >= 0) & (val_classes < num_classes), val_classes, IGNORE_INDEX)
        matrix.update(prior.expand_as(truth), truth)
        rows[PIXEL_PRIOR] = {"probe/fv_miou": matrix.miou()}
    return dict(sorted(rows.items(), key=lambda item: item[0] == PIXEL_PRIOR))
