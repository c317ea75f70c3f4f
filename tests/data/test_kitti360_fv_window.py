"""kitti360's ``fv_window``: camera 0's data_2d_semantics at every timestep, as train ids or SkyEye's classes."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from letsmap.builtins.datasets import formats
from letsmap.builtins.datasets.formats import SKYEYE_FV_CLASSES, TRAIN_CLASSES, kitti360_layout
from letsmap.builtins.datasets.kitti360 import Kitti360Config, build_kitti360
from letsmap.data import collate
from tests.data.kitti360_tree import SEQUENCES, Kitti360Tree, write_tree

TRAIN, VAL = SEQUENCES
# label ids: road 7, car 26, bus 28, sky 23, pole 17 (no SkyEye class), 0 unlabeled
LABEL_IDS = np.array([7, 26, 28, 23, 17, 0], dtype=np.uint8)


@pytest.fixture(scope="module")
def tree(tmp_path_factory: pytest.TempPathFactory) -> Kitti360Tree:
    tree = write_tree(tmp_path_factory.mktemp("kitti360"))
    for frame in (2, 5):  # frame 4 has no PNG: KITTI-360 labels a subset of the frames
        labels = np.roll(LABEL_IDS, frame)[np.arange(48) % 6][None].repeat(16, 0)  # [16, 48], a known pattern
        formats.write_index_png(formats.semantic_path(tree.root, TRAIN, "image_00", frame), labels)
    return tree


def _source(tree: Kitti360Tree, **overrides: object):
    values = dict(root=tree.root, bev_root=tree.bev_root, cameras=["image_00"], timesteps=[0, 1, 2],
                  image_size=(16, 48), fit="stretch", val_sequences=[VAL], fv_window=True)
    values.update(overrides)
    return build_kitti360(Kitti360Config(**values))


def _expected(frame: int, lookup: dict[int, int]) -> np.ndarray:
    labels = np.roll(LABEL_IDS, frame)[np.arange(48) % 6][None].repeat(16, 0)
    return np.vectorize(lambda label: lookup.get(int(label), 255))(labels)


def test_fv_window_maps_label_ids_to_train_ids_at_every_timestep(tree: Kitti360Tree, caplog) -> None:
    with caplog.at_level(logging.WARNING):
        source = _source(tree)
    assert "no " in caplog.text and VAL in caplog.text  # the val sequence has no semantics folder: void, warned
    sample = source.window(kitti360_layout.sample_id_of(TRAIN, 2))  # frames 2, 4, 5
    assert sample.fv_window.shape == (3, 16, 48) and sample.fv_window.dtype.is_floating_point is False
    train_ids = {label_id: index for index, (_, label_id, _) in enumerate(TRAIN_CLASSES)}
    np.testing.assert_array_equal(sample.fv_window[0].numpy(), _expected(2, train_ids))
    assert (sample.fv_window[1] == 255).all()  # frame 4: no PNG
    np.testing.assert_array_equal(sample.fv_window[2].numpy(), _expected(5, train_ids))
    assert collate([sample, sample]).fv_window.shape == (2, 3, 16, 48)


def test_fv_window_in_skyeye_classes_merges_bus_into_truck_and_voids_poles(tree: Kitti360Tree) -> None:
    sample = _source(tree, fv_window_classes="skyeye").window(kitti360_layout.sample_id_of(TRAIN, 2))
    skyeye = {label: index for index, (_, labels) in enumerate(SKYEYE_FV_CLASSES) for label in labels}
    assert skyeye[28] == skyeye[27] == 9 and skyeye[23] == 5 and 17 not in skyeye
    np.testing.assert_array_equal(sample.fv_window[0].numpy(), _expected(2, skyeye))


def test_fv_window_off_by_default_and_resized_with_the_image(tree: Kitti360Tree) -> None:
    assert _source(tree, fv_window=False).window(kitti360_layout.sample_id_of(TRAIN, 2)).fv_window is None
    sample = _source(tree, image_size=(8, 24)).window(kitti360_layout.sample_id_of(TRAIN, 2))
    train_ids = {label_id: index for index, (_, label_id, _) in enumerate(TRAIN_CLASSES)}
    np.testing.assert_array_equal(sample.fv_window[0].numpy(), _expected(2, train_ids)[::2, ::2])
