"""The nuscenes plugin on the real keyframe tables and on a fixture with prev/next sequences."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from pydantic import ValidationError

from letsmap.builtins.datasets import formats, nuscenes
from letsmap.builtins.datasets.formats import MissingDataError
from letsmap.builtins.datasets.formats.nuscenes_tables import quaternion_to_matrix
from letsmap.builtins.datasets.nuscenes import NuScenesConfig, build_nuscenes, letsmap_datasets
from letsmap.data.splits import choose_one_per_group

REAL = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "nuscenes-keyframe"
REAL_SAMPLE = "ca9a282c9e77460f8360f564131a8af5"


@pytest.mark.skipif(not REAL.is_dir(), reason="real nuScenes keyframe copy not present")
def test_real_keyframe_tables_give_cam_front_image_intrinsics_and_ego_pose() -> None:
    source = build_nuscenes(NuScenesConfig(root=REAL, version="v1.0-test", timesteps=[0], image_size=(900, 1600)))
    assert source.ids("train") == [REAL_SAMPLE]
    assert source.group(REAL_SAMPLE) == "scene-0061"
    sample = source.window(REAL_SAMPLE)
    image = formats.read_rgb(REAL / "samples/CAM_FRONT/n015-2018-07-24-11-22-45+0800__CAM_FRONT__1532402927612460.jpg")
    assert sample.images.shape == (1, 1, 3, 900, 1600)
    np.testing.assert_array_equal((sample.images[0, 0].permute(1, 2, 0) * 255).round().numpy(), image)
    # calibrated_sensor 1d31c729... (CAM_FRONT) and ego_pose e3d495d4... as printed in the tables.
    np.testing.assert_allclose(
        sample.intrinsics[0], [[1266.417203046554, 0, 816.2670197447984], [0, 1266.417203046554, 491.50706579294757],
                               [0, 0, 1]], rtol=1e-6)
    np.testing.assert_allclose(sample.cam_to_ego[0, :3, 3], [1.70079118954, 0.0159456324149, 1.51095763913], rtol=1e-6)
    np.testing.assert_allclose(sample.ego_poses[0, 0, :3, 3], [411.4199861830012, 1181.197175631848, 0.0])
    rotation = quaternion_to_matrix([0.5720063498929273, -0.0021434844534272707, 0.011564094980151613,
                                     -0.8201648693182716])
    np.testing.assert_allclose(sample.ego_poses[0, 0, :3, :3].numpy(), rotation)
    # The camera looks forward: its z axis lies in the ego x-y plane, roughly along ego +x.
    assert sample.cam_to_ego[0, 0, 2] > 0.99


def _write_fixture(root: Path, bev_root: Path) -> dict[str, np.ndarray]:
    """Two scenes; scene A: 3 keyframes with 1 sweep between each (CAM_FRONT); scene B: 1 keyframe."""
    version = "v1.0-mini"
    rng = np.random.default_rng(0)
    scenes, samples, data, poses = [], [], [], []
    sensor = [{"token": "s_front", "channel": "CAM_FRONT", "modality": "camera"}]
    calib = [{"token": "c_front", "sensor_token": "s_front", "translation": [1.0, 0.0, 1.5],
              "rotation": [0.5, -0.5, 0.5, -0.5], "camera_intrinsic": [[10.0, 0, 7.5], [0, 10.0, 3.5], [0, 0, 1]]}]
    bev = {}
    ortho = formats.LabelMetadata()
    for scene, count in (("scene-A", 3), ("scene-B", 1)):
        scenes.append({"token": scene, "name": scene})
        keys = [f"{scene}-k{i}" for i in range(count)]
        chain = [tok for i, k in enumerate(keys) for tok in ([k] if i == count - 1 else [k, f"{k}-sweep"])]
        for i, key in enumerate(keys):
            samples.append({"token": key, "scene_token": scene, "prev": keys[i - 1] if i else "",
                            "next": keys[i + 1] if i + 1 < count else ""})
        for j, token in enumerate(chain):
            frame = len(data)
            image = np.full((8, 16, 3), frame * 10, dtype=np.uint8)
            filename = f"{'sweeps' if 'sweep' in token else 'samples'}/CAM_FRONT/{token}.jpg"
            formats.write_rgb(root / filename.replace(".jpg", ".png"), image)
            data.append({"token": token, "sample_token": token.removesuffix("-sweep"), "ego_pose_token": f"e-{token}",
                         "calibrated_sensor_token": "c_front", "is_key_frame": "sweep" not in token,
                         "filename": filename.replace(".jpg", ".png"),
                         "prev": chain[j - 1] if j else "", "next": chain[j + 1] if j + 1 < len(chain) else ""})
            poses.append({"token": f"e-{token}", "translation": [float(frame), 0.0, 0.0], "rotation": [1.0, 0, 0, 0]})
        bev[keys[0]] = rng.choice([0, 6, 255], size=(4, 3))
        ortho.images[keys[0]] = formats.write_bev_label(bev_root, keys[0], bev[keys[0]])
    for name, records in (("scene", scenes), ("sample", samples), ("sample_data", data), ("ego_pose", poses),
                          ("sensor", sensor), ("calibrated_sensor", calib)):
        formats.write_table(root, version, name, records)
    formats.write_metadata(bev_root, "ortho", ortho)
    return bev


def _config(tmp_path: Path, **overrides: object) -> NuScenesConfig:
    values = dict(root=tmp_path / "nuscenes", version="v1.0-mini", bev_root=tmp_path / "bev", timesteps=[0, 1],
                  image_size=(8, 16), fit="stretch", val_scenes=["scene-B"])
    values.update(overrides)
    return NuScenesConfig(**values)


def test_keyframe_windows_follow_sample_next(tmp_path: Path) -> None:
    bev = _write_fixture(tmp_path / "nuscenes", tmp_path / "bev")
    source = build_nuscenes(_config(tmp_path))
    assert source.ids("train") == ["scene-A-k0", "scene-A-k1"]  # k2 has no next; scene-B is val
    with pytest.raises(KeyError):
        source.window("scene-B-k0")  # a window of 2 keyframes does not fit in scene B
    sample = source.window("scene-A-k0")
    # chain A: k0 (frame 0), k0-sweep (1), k1 (2): the next keyframe is frame 2.
    np.testing.assert_array_equal((sample.images[:, 0, 0, 0, 0] * 255).round(), [0, 20])
    np.testing.assert_array_equal(sample.ego_poses[:, 0, 0, 3], [0.0, 2.0])
    np.testing.assert_array_equal(sample.bev.numpy(), bev["scene-A-k0"])
    assert source.labelled_ids("train") == ["scene-A-k0"]
    assert (source.window("scene-A-k1").bev == 255).all()


def test_an_unlabelled_window_is_the_window_without_its_label(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _write_fixture(tmp_path / "nuscenes", tmp_path / "bev")
    source = build_nuscenes(_config(tmp_path))
    labelled = source.window("scene-A-k0")
    monkeypatch.setattr(nuscenes, "read_bev_label", lambda *args: pytest.fail("a label was read"))
    unlabelled = source.unlabelled_window("scene-A-k0")
    assert unlabelled.bev is None and torch.equal(unlabelled.images, labelled.images)
    with pytest.raises(KeyError):
        source.unlabelled_window("scene-B-k0")


def test_sweep_windows_follow_sample_data_next(tmp_path: Path) -> None:
    _write_fixture(tmp_path / "nuscenes", tmp_path / "bev")
    source = build_nuscenes(_config(tmp_path, sweeps=True, timesteps=[0, 1, 2]))
    sample = source.window("scene-A-k0")
    np.testing.assert_array_equal(sample.ego_poses[:, 0, 0, 3], [0.0, 1.0, 2.0])
    assert source.ids("val") == []


def test_one_sample_per_scene(tmp_path: Path) -> None:
    _write_fixture(tmp_path / "nuscenes", tmp_path / "bev")
    source = build_nuscenes(_config(tmp_path, timesteps=[0], val_scenes=[]))
    split = choose_one_per_group(source.ids("train"), source.group, seed=0)
    assert sorted(source.group(i) for i in split.ids) == ["scene-A", "scene-B"]


def test_missing_tables_and_plugin_spec(tmp_path: Path) -> None:
    with pytest.raises(MissingDataError, match="v1.0-mini"):
        build_nuscenes(_config(tmp_path))
    (spec,) = letsmap_datasets()
    assert spec.kind == "nuscenes" and spec.config is NuScenesConfig


def test_labelled_frames_do_not_need_a_window(tmp_path: Path) -> None:
    bev = _write_fixture(tmp_path / "nuscenes", tmp_path / "bev")
    source = build_nuscenes(_config(tmp_path))  # windows of 2 keyframes: scene B (1 keyframe) has none
    assert source.labelled_ids("val") == [] and source.labelled_frames("val") == ["scene-B-k0"]
    assert source.labelled_frames("train") == ["scene-A-k0"]
    sample = source.frame("scene-B-k0")
    assert sample.images.shape[:2] == (1, 1) and sample.ego_poses.shape == (1, 1, 4, 4)
    np.testing.assert_array_equal(sample.bev.numpy(), bev["scene-B-k0"])


def test_camera_offsets_of_cameras_not_read_are_ignored_and_camera_0_is_refused(tmp_path: Path) -> None:
    _write_fixture(tmp_path / "nuscenes", tmp_path / "bev")
    inherited = build_nuscenes(_config(tmp_path, camera_frame_offsets={"image_02": 10}))  # from a KITTI-360 recipe
    assert inherited.ids("train") == build_nuscenes(_config(tmp_path)).ids("train")
    with pytest.raises(ValidationError, match="camera_frame_offsets: CAM_FRONT is camera 0"):
        _config(tmp_path, camera_frame_offsets={"CAM_FRONT": 1})
