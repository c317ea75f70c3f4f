"""The procedural synthetic world as a dataset: generated once into a cache, read as KITTI-360.

The config holds the generator options and a cache folder. The factory hashes the options
that change the files (not ``workers``) together with the generator's version, generates into
``<cache>/<hash>/`` if that folder is not complete yet (into a temporary sibling, renamed when
done, so an interrupted run never leaves a half dataset that looks complete), and returns the
kitti360 plugin's source reading it with pinhole side cameras and the written depth maps.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator
from rich.console import Console
from rich.progress import Progress

from letsmap.api import AugmentConfig, FitMode, PluginSpec, Provides, file_in_the_way, hookimpl, spec

from .formats import BevRaster, FvClassSet
from .kitti360 import Kitti360Camera, Kitti360Config, Kitti360Source, build_kitti360
from .synthetic_world import SynthOptions, dataset_roots, generate_dataset
from .synthetic_world.writer import GENERATOR_VERSION, validation_sequences

_OPTIONS_FILE = "synth_options.json"


class SyntheticConfig(BaseModel):
    """Generator options, where the generated data is cached, and how windows are read."""

    model_config = ConfigDict(extra="forbid")

    kind: Literal["synthetic"] = "synthetic"
    cache: Path = Field(Path(".cache/letsmap/synthetic"), description="generated datasets live in <cache>/<hash>/")
    world: SynthOptions = Field(default_factory=SynthOptions, description="generator options (letsmap data synth)")
    cameras: list[Kitti360Camera] = Field(
        default_factory=lambda: ["image_00", "image_02", "image_03"], min_length=1,
        description="camera 0 is the reference camera of the BEV map",
    )
    timesteps: list[int] = Field(default_factory=lambda: [0, 1, 2, 3], min_length=1)
    camera_frame_offsets: dict[Kitti360Camera, int] = Field(
        default_factory=dict, description="frames added to every timestep of that camera (kitti360's option)"
    )
    image_size: tuple[int, int] | None = Field(None, description="(H, W) fed to the model; None: as generated")
    fit: FitMode = "cover_crop"
    fv_masks: bool = Field(True, description="also return camera 0's FV classes (as 8 BEV classes when fv_classes "
                           "= 'bev'): the BEV evaluation's ceilings need them and depth")
    fv_classes: Literal["stored", "bev"] = Field("bev", description="FV masks as the 19 train ids or as BEV classes")
    fv_window: bool = Field(False, description="also return camera 0's FV classes at every timestep (the written "
                            "data_2d_semantics, kitti360's fv_window): SkyEye-style pretraining reads them")
    fv_window_classes: FvClassSet = Field("skyeye", description="as the 19 train ids or SkyEye's 10 FV classes")
    depth: bool = Field(True, description="return the exact ground-truth depth (for evaluation)")
    augment: AugmentConfig = Field(default_factory=AugmentConfig, description="training-window augmentations")

    @field_validator("cache")
    @classmethod
    def _cache_is_a_folder(cls, cache: Path) -> Path:
        """The cache can be a folder (a file there fails the generator)."""
        existing = file_in_the_way(cache)
        if existing is not None:
            raise ValueError(f"{existing} is a file, not a folder: point data.cache at a folder (created if missing)")
        return cache


def _fingerprint(options: SynthOptions) -> dict:
    return {"generator_version": GENERATOR_VERSION, "options": options.fingerprint_fields()}


def options_hash(options: SynthOptions) -> str:
    """Hex digest of the generator version and the options that determine the generated files."""
    return hashlib.sha256(json.dumps(_fingerprint(options), sort_keys=True).encode()).hexdigest()[:16]


def ensure_generated(cache: Path, options: SynthOptions) -> Path:
    """``<cache>/<hash>``, generating it first if absent; a complete folder has its options file."""
    folder = cache / options_hash(options)
    if (folder / _OPTIONS_FILE).is_file():
        return folder
    partial = cache / f"{folder.name}.partial-{os.getpid()}"
    shutil.rmtree(partial, ignore_errors=True)
    with Progress(console=Console(stderr=True)) as bar:  # generation takes a while: show it
        task = bar.add_task(f"synthetic world {folder.name}", total=options.sequences * options.frames)
        generate_dataset(partial, options, progress=lambda done, total: bar.update(task, completed=done, total=total))
    (partial / _OPTIONS_FILE).write_text(json.dumps(_fingerprint(options), indent=1, sort_keys=True))
    try:
        partial.rename(folder)
    except OSError:  # another process finished the same dataset first: keep theirs
        if not (folder / _OPTIONS_FILE).is_file():
            raise
        shutil.rmtree(partial)
    return folder


def build_synthetic(config: SyntheticConfig) -> Kitti360Source:
    """Factory: generate (once) and index the synthetic dataset through the kitti360 reader."""
    world = config.world
    root, bev_root = dataset_roots(ensure_generated(config.cache, world))
    return build_kitti360(Kitti360Config(
        root=root, bev_root=bev_root, cameras=config.cameras, timesteps=config.timesteps,
        camera_frame_offsets=config.camera_frame_offsets,
        image_size=config.image_size or (world.height, world.width), fit=config.fit,
        val_sequences=validation_sequences(world),
        side_cameras="pinhole", fv_masks=config.fv_masks, fv_classes=config.fv_classes, visibility=True,
        fv_window=config.fv_window, fv_window_classes=config.fv_window_classes,
        depth=config.depth, augment=config.augment,
        bev=BevRaster(resolution=world.bev.resolution, z_min=world.bev.z_min),
    ))  # fmt: skip


@hookimpl
def letsmap_datasets() -> list[PluginSpec]:
    return [
        spec(
            SyntheticConfig,
            build_synthetic,
            "procedural driving world, generated once into a cache, read as KITTI-360 + KITTI-360-BEV",
            provides=Provides(truth=("bev", "depth", "fv_window")),
            capabilities={"cameras": ["image_00", "image_01", "image_02", "image_03"]},
        )
    ]
