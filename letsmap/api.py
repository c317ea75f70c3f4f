"""The public plugin API: the one core module a plugin imports, and what LetsMap keeps stable.

It re-exports the slot contracts (the modules and named tensors parts exchange), the hook marker
and the spec records a plugin registers, the typed requires/provides checked across slots, and
the helpers the built-ins use (geometry, data windows, dataset files, run folders). Anything else in ``letsmap``
is internal and may change. Registration, with the kind written once in the config::

    @hookimpl
    def letsmap_heads() -> list[PluginSpec]:
        return [spec(MyHeadConfig, build_my_head, "what it is", provides=Provides(head_role="bev"))]
"""

from letsmap.backbone import Backbone, InputMaskedBackbone, mask_to_pixels
from letsmap.capabilities import HeadRole, Pathway, Provides, Requires, StageMode, Truth
from letsmap.data.augment import AugmentConfig
from letsmap.data.batch import Batch, Sample
from letsmap.data.formats.errors import DataFormatError, MissingDataError, require_dir, require_file
from letsmap.data.formats.images import (
    read_depth_png,
    read_index_png,
    read_rgb,
    write_depth_png,
    write_index_png,
    write_rgb,
)
from letsmap.data.formats.plausible import check_finite, check_intrinsics, check_pose, check_rotation
from letsmap.data.frame_split import ValFrames, WindowSplit
from letsmap.data.image_fit import FitMode, ImageFit
from letsmap.data.label_strategy import LabelStrategy, SelectionProgress, WindowPool
from letsmap.data.source import DatasetSource
from letsmap.data.splits import seeded_order
from letsmap.data.window_frames import check_camera_offsets, window_offsets
from letsmap.engine.loggers import LoggerBuilder, RunLogger
from letsmap.engine.run_folder import RunFolder, file_in_the_way, temporary_path
from letsmap.errors import LetsMapError
from letsmap.extras import extra_installed, install_command
from letsmap.geometry.bev import BevSpec
from letsmap.geometry.camera import Projection, backproject, pixel_grid, project, resize_intrinsics
from letsmap.geometry.chunking import map_chunks
from letsmap.geometry.rays import sample_patches
from letsmap.geometry.sampling import pixels_to_grid, sample_pixels
from letsmap.geometry.se3 import relative_pose, transform_points
from letsmap.geometry.voxels import (
    VoxelGridSpec,
    collapse_bev,
    collapse_perspective,
    lift_feature_image,
    ray_termination,
    voxel_occupancy,
)
from letsmap.geometry.warp import composite_warp, forward_warp, inverse_warp
from letsmap.hookspecs import hookimpl
from letsmap.palette import colourise_bev
from letsmap.parts import (
    Adapter,
    AdapterBuilder,
    BevPrediction,
    DensityField,
    FeatureMap,
    FeatureSpec,
    FieldBuilder,
    HeadBuilder,
    HeadInputs,
    Lifting,
    LiftingBuilder,
    ModelOutput,
    ModelOutputs,
    PretextModel,
    PretextOutput,
    PretextTask,
    RayDepth,
    RayRenderer,
    Reconstruction,
    VoxelFeatures,
)
from letsmap.slots import PluginSpec, SpecError, kind_of, spec

__all__ = [
    # registration
    "hookimpl",
    "PluginSpec",
    "spec",
    "kind_of",
    "SpecError",
    "Requires",
    "Provides",
    "Pathway",
    "HeadRole",
    "StageMode",
    "Truth",
    # slot contracts and the named tensors between parts
    "Backbone",
    "InputMaskedBackbone",
    "Adapter",
    "AdapterBuilder",
    "DensityField",
    "FieldBuilder",
    "Lifting",
    "LiftingBuilder",
    "HeadBuilder",
    "HeadInputs",
    "PretextTask",
    "PretextOutput",
    "PretextModel",
    "ModelOutput",
    "ModelOutputs",
    "RayRenderer",
    "FeatureSpec",
    "FeatureMap",
    "RayDepth",
    "VoxelFeatures",
    "Reconstruction",
    "BevPrediction",
    "DatasetSource",
    "Sample",
    "Batch",
    "RunLogger",
    "LoggerBuilder",
    "LabelStrategy",
    "WindowPool",
    "SelectionProgress",
    # errors a plugin raises for input it refuses (a ValueError does too)
    "LetsMapError",
    # geometry (conventions: docs/geometry.md)
    "VoxelGridSpec",
    "BevSpec",
    "Projection",
    "project",
    "backproject",
    "pixel_grid",
    "resize_intrinsics",
    "relative_pose",
    "transform_points",
    "pixels_to_grid",
    "sample_pixels",
    "sample_patches",
    "map_chunks",
    "forward_warp",
    "inverse_warp",
    "composite_warp",
    "lift_feature_image",
    "ray_termination",
    "voxel_occupancy",
    "collapse_bev",
    "collapse_perspective",
    "mask_to_pixels",
    # dataset windows
    "AugmentConfig",
    "FitMode",
    "ImageFit",
    "ValFrames",
    "WindowSplit",
    "check_camera_offsets",
    "window_offsets",
    # label selection: the seeded order of a pool that the recipe's fraction mode draws from
    "seeded_order",
    # files of a dataset: images, index masks and KITTI depth PNGs, and the checks and errors of reading them
    "DataFormatError",
    "MissingDataError",
    "require_dir",
    "require_file",
    "check_finite",
    "check_intrinsics",
    "check_pose",
    "check_rotation",
    "read_rgb",
    "write_rgb",
    "read_depth_png",
    "write_depth_png",
    "read_index_png",
    "write_index_png",
    # pictures
    "colourise_bev",
    # run folders and optional extras (loggers)
    "RunFolder",
    "temporary_path",
    "file_in_the_way",
    "extra_installed",
    "install_command",
]
