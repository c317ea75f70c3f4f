"""The linear FV probe: features that encode the classes are read out, noise is not, the prior is per pixel."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from letsmap.data.batch import Batch
from letsmap.engine.priors import fit_bev_prior
from letsmap.engine.probe import PIXEL_PRIOR, probe_rows
from letsmap.palette import IGNORE_INDEX

H, W, K = 16, 32, 8


class _Features(nn.Module):
    """``pathway_features`` of a stand-in model: the image's first channel one-hot coded (or noise) at stride 4."""

    def __init__(self, informative: bool) -> None:
        super().__init__()
        self.informative = informative

    def pathway_features(self, images: Tensor) -> dict[str, Tensor]:
        classes = (images[:, 0] * (K - 1)).round().long()
        if self.informative:
            one_hot = nn.functional.one_hot(classes, K).permute(0, 3, 1, 2).float()
            return {"semantic": nn.functional.avg_pool2d(one_hot, 4)}
        generator = torch.Generator().manual_seed(int(classes.sum()))
        return {"semantic": torch.randn(images.shape[0], K, H // 4, W // 4, generator=generator)}


def _batches(seed: int, count: int) -> list[Batch]:
    """Windows whose FV classes are 4x4 blocks of random classes, the image's first channel coding them."""
    generator = torch.Generator().manual_seed(seed)
    batches = []
    for _ in range(count):
        blocks = torch.randint(0, K, (2, H // 4, W // 4), generator=generator)
        classes = blocks.repeat_interleave(4, 1).repeat_interleave(4, 2)
        images = (classes.float() / (K - 1))[:, None, None, None].expand(2, 1, 1, 3, H, W).clone()
        batches.append(Batch(images=images, intrinsics=torch.eye(3).expand(2, 1, 3, 3),
                             cam_to_ego=torch.eye(4).expand(2, 1, 4, 4),
                             ego_poses=torch.eye(4, dtype=torch.float64).expand(2, 1, 1, 4, 4),
                             sample_ids=["a", "b"], fv_semantics=classes[:, None]))
    return batches


def test_a_probe_reads_classes_out_of_informative_features_and_not_out_of_noise() -> None:
    rows = probe_rows({"informative": _Features(True), "noise": _Features(False)},
                      lambda: _batches(0, 8), lambda: _batches(1, 4), torch.device("cpu"))
    informative = rows["probe: semantic pathway, informative"]["probe/fv_miou"]
    noise = rows["probe: semantic pathway, noise"]["probe/fv_miou"]
    assert informative > 0.9  # bilinear logits blur the block edges a little
    assert noise < 0.4
    assert rows[PIXEL_PRIOR]["probe/fv_miou"] < 0.4  # random blocks: no pixel has a usual class
    assert list(rows)[-1] == PIXEL_PRIOR


def test_the_pixel_prior_takes_each_pixels_most_frequent_class_and_skips_void() -> None:
    classes = torch.tensor([[[0, 1]], [[0, IGNORE_INDEX]], [[2, IGNORE_INDEX]]])  # [N=3, 1, 2]
    assert fit_bev_prior(classes, K).classes.tolist() == [[0, 1]]  # the prior the probe rows use, per pixel
    never = torch.full((2, 1, 1), IGNORE_INDEX)
    assert fit_bev_prior(never, K).classes.tolist() == [[IGNORE_INDEX]]
