"""A table of bad inputs over recipes, data, checkpoints, plugins and infer, each through the CLI in-process.

Every case must end with exit code 1 or 2, one message naming the file or the field, no
traceback (without ``--debug``), and nothing written or deleted outside the run folder. No case
trains: recipes are refused before training, data before a run folder exists.
"""

from __future__ import annotations

import hashlib
import json
import os
import struct
import subprocess
import sys
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from safetensors.torch import save_file
from typer.testing import CliRunner

from letsmap import cli
from letsmap.builtins.datasets.formats import kitti_odometry
from letsmap.commands import context
from letsmap.engine.checkpoint import FORMAT, META_DIGEST_KEY, META_KEY, load_checkpoint, save_checkpoint, tensor_digest
from letsmap.model import build_model
from letsmap.plugin_manager import PluginLoadWarning, load_plugins
from letsmap.recipe import load_recipe
from tests.data.kitti360_tree import write_tree

TINY = Path(__file__).resolve().parents[1] / "engine" / "tiny_real.toml"
RUN = "run"  # the one folder a command may write into (its --out)


@dataclass(frozen=True)
class Case:
    """``setup(tmp_path)`` writes the bad input and returns the CLI arguments; ``names`` must be in the message."""

    id: str
    setup: Callable[[Path], list[str]]
    names: str
    plugins: dict[str, str] | None = None  # module name -> source of a third-party plugin to install
    slow: bool = False  # over half a second (left out by pytest -m "not slow")


# --- recipes ---------------------------------------------------------------------------------------------


def tiny_text() -> str:
    return TINY.read_text(encoding="utf-8")


def recipe(name: str, text: str, command: tuple[str, ...] = ("recipe", "validate")) -> Callable[[Path], list[str]]:
    def setup(tmp: Path) -> list[str]:
        path = tmp / name
        path.write_text(text, encoding="utf-8")
        return [*command, str(path)]

    return setup


def edited(name: str, old: str, new: str, command: tuple[str, ...] = ("recipe", "validate")) -> Callable:
    text = tiny_text()
    assert old in text, old
    return recipe(name, text.replace(old, new, 1), command)


def appended(name: str, extra: str, command: tuple[str, ...] = ("recipe", "validate")) -> Callable:
    return recipe(name, tiny_text() + extra, command)


def raw(name: str, data: bytes) -> Callable[[Path], list[str]]:
    def setup(tmp: Path) -> list[str]:
        (tmp / name).write_bytes(data)
        return ["recipe", "validate", str(tmp / name)]

    return setup


def shown_with(override: str) -> Callable[[Path], list[str]]:
    return lambda tmp: ["recipe", "show", str(TINY), "--set", override]


def run_recipe_case(name: str, old: str, new: str) -> Callable[[Path], list[str]]:
    text = tiny_text().replace(old, new, 1)

    def setup(tmp: Path) -> list[str]:
        (tmp / name).write_text(text)
        return ["recipe", "run", str(tmp / name), "--out", str(tmp / RUN), f'--set=data.cache="{tmp / "cache"}"']

    return setup


def cache_is_a_file(command: str) -> Callable[[Path], list[str]]:
    """The tiny recipe with data.cache naming a file, given to ``recipe validate`` or ``recipe run``."""

    def setup(tmp: Path) -> list[str]:
        (tmp / "notes.txt").write_text("not a folder")
        out = ["--out", str(tmp / RUN)] if command == "run" else []
        return ["recipe", command, str(TINY), f'--set=data.cache="{tmp / "notes.txt" / "cache"}"', *out]

    return setup


def damaged_run_folder(tmp: Path) -> list[str]:
    """A run folder (the marker, a lock file) whose recipe.json is not JSON, given to --resume."""
    (tmp / RUN).mkdir()
    (tmp / RUN / ".letsmap-run").write_text("0\n")
    (tmp / RUN / "recipe.json").write_text("{ torn")
    return ["recipe", "run", str(TINY), f'--set=data.cache="{tmp.parent / "cache"}"', "--out", str(tmp / RUN),
            "--resume"]  # fmt: skip


def extends(name: str, base: str) -> Callable[[Path], list[str]]:
    def setup(tmp: Path) -> list[str]:
        (tmp / name).write_text(f'extends = {base}\nname = "x"\n')
        return ["recipe", "validate", str(tmp / name)]

    return setup


def circular(tmp: Path) -> list[str]:
    (tmp / "a.toml").write_text('extends = "b.toml"\n')
    (tmp / "b.toml").write_text('extends = "a.toml"\n')
    return ["recipe", "validate", str(tmp / "a.toml")]


def init_from_garbage(tmp: Path) -> list[str]:
    (tmp / "garbage.safetensors").write_bytes(b"\x00" * 64)
    text = tiny_text().replace('init_from = "pretrain"', f'init_from = "{tmp / "garbage.safetensors"}"')
    (tmp / "r.toml").write_text(text)
    return ["recipe", "validate", str(tmp / "r.toml")]


def sweep(grid: str, name: str = "sweep.toml") -> Callable[[Path], list[str]]:
    def setup(tmp: Path) -> list[str]:
        cache = f"data.cache='{tmp.parent / 'cache'}'"  # where a point that passes generates its world
        (tmp / name).write_text(f'name = "s"\nbase = "{TINY}"\nseeds = [0]\nset = ["{cache}"]\n[grid]\n{grid}\n')
        return ["experiment", "run", str(tmp / name), "--out", str(tmp / RUN)]

    return setup


PRETRAIN_PRETEXT = 'pretext = [{ kind = "photometric", num_patches = 4 }, { kind = "tmae", mask_patch = 32 }]'
HEADS = 'heads = { rgb = { kind = "rgb", hidden = 32 }, bev = { kind = "bev", hidden = 32 } }'
GRID = "voxel_grid = { x_range = [-8.0, 8.0], y_range = [-6.0, 2.0], z_range = [0.0, 16.0], voxel_size = 1.0 }"

RECIPE_CASES = [
    Case("missing-file", lambda tmp: ["recipe", "validate", str(tmp / "nope.toml")], "nope.toml"),
    Case("yaml-suffix", recipe("r.yaml", "name: x\n"), "r.yaml"),
    Case("toml-syntax", recipe("r.toml", "name = \n"), "r.toml"),
    Case("json-syntax", recipe("r.json", "{name: 1"), "r.json"),
    Case("json-top-level-list", recipe("r.json", "[1, 2]"), "r.json"),
    Case("not-utf8", raw("latin.toml", 'name = "caf\xe9"\n'.encode("latin-1")), "latin.toml"),
    Case("deep-json", raw("deep.json", b"[" * 50_000 + b"]" * 50_000), "deep.json"),
    Case("deep-toml", raw("deep.toml", b"x = " + b"[" * 50_000 + b"]" * 50_000), "deep.toml"),
    Case("binary-garbage", raw("bin.toml", bytes(range(256))), "bin.toml"),
    Case("unknown-backbone", edited("r.toml", 'kind = "resnet"', 'kind = "resnte"'), "model.backbone.kind"),
    Case("unknown-lifting", edited("r.toml", 'kind = "uniform"', 'kind = "unifrom"'), "model.lifting.kind"),
    Case("unknown-pretext", edited("r.toml", 'kind = "bev_ce"', 'kind = "bev"'), "stages.1.pretext.0.kind"),
    Case("extra-field", edited("r.toml", "seed = 1", "seed = 1\ncolour = 3"), "colour"),
    Case("bool-from-string", appended("r.toml", '\n[runtime]\ndeterministic = "no"\n'), "runtime.deterministic"),
    Case("bool-from-int", appended("r.toml", "\n[runtime]\ndeterministic = 1\n"), "runtime.deterministic"),
    Case("int-from-string", edited("r.toml", "seed = 1", 'seed = "7"'), "seed"),
    Case("int-from-float", edited("r.toml", "batch_size = 2", "batch_size = 2.0"), "stages.0.batch_size"),
    Case(
        "inf-lr",
        edited("r.toml", "steps = 1\nbatch_size = 2\n", "steps = 1\nbatch_size = 2\noptimizer = { lr = inf }\n"),
        "stages.0.optimizer.lr",
    ),
    Case(
        "nan-lr",
        edited("r.toml", "steps = 1\nbatch_size = 2\n", "steps = 1\nbatch_size = 2\noptimizer = { lr = nan }\n"),
        "stages.0.optimizer.lr",
    ),
    Case(
        "overflowing-lr",
        edited("r.toml", "steps = 1\nbatch_size = 2\n", "steps = 1\nbatch_size = 2\noptimizer = { lr = 1e38 }\n"),
        "stages.0.optimizer.lr: Input should be less than or equal to 1000",
    ),
    Case(
        "nested-900-levels",
        raw("deep.json", b'{"name": "x", "x": ' + b'{"a": ' * 900 + b"1" + b"}" * 900 + b"}"),
        "x: nested more than 32 levels deep",
    ),
    Case(
        "negative-lr",
        edited("r.toml", "steps = 1\nbatch_size = 2\n", "steps = 1\nbatch_size = 2\noptimizer = { lr = -1.0 }\n"),
        "stages.0.optimizer.lr",
    ),
    Case("seed-beyond-64-bits", edited("r.toml", "seed = 1", f"seed = {2**64}"), "seed"),
    Case("seed-negative", edited("r.toml", "seed = 1", "seed = -1"), "seed"),
    Case("name-too-long", edited("r.toml", 'name = "tiny-real"', f'name = "{"n" * 300}"'), "at most 100 characters"),
    Case("validate-cache-is-a-file", cache_is_a_file("validate"), "notes.txt is a file, not a folder"),
    Case("run-cache-is-a-file", cache_is_a_file("run"), "notes.txt is a file, not a folder"),
    Case("validate-set-bad-value", lambda tmp: ["recipe", "validate", str(TINY), "--set", 'seed="7"'], "seed"),
    Case(
        "validate-set-not-runnable",
        lambda tmp: ["recipe", "validate", str(TINY), "--set", "model.voxel_grid.voxel_size=0.7"],
        "voxel_grid.x_range",
    ),
    Case("name-with-slash", edited("r.toml", 'name = "tiny-real"', 'name = "a/b"'), "name"),
    Case("name-dotdot", edited("r.toml", 'name = "tiny-real"', 'name = ".."'), "name"),
    Case("name-absolute", edited("r.toml", 'name = "tiny-real"', 'name = "/etc"'), "name"),
    Case("extends-missing", extends("r.toml", '"base.toml"'), "base.toml"),
    Case("extends-not-a-string", extends("r.toml", "3"), "extends"),
    Case("extends-circular", circular, "circular extends"),
    Case("set-without-equals", shown_with("seed"), "--set 'seed'"),
    Case("set-bad-index", shown_with("stages.7.steps=1"), "stages.7.steps"),
    Case("set-through-a-value", shown_with("seed.x=1"), "seed.x"),
    Case("no-length", edited("r.toml", "steps = 1\nbatch_size = 2\n\n", "batch_size = 2\n\n"), "stages.0 ('pretrain')"),
    Case("duplicate-stage", edited("r.toml", 'name = "finetune"', 'name = "pretrain"'), "stage names must be unique"),
    Case(
        "init-from-later",
        edited("r.toml", 'name = "pretrain"\n', 'name = "pretrain"\ninit_from = "finetune"\n'),
        "stages.0 ('pretrain').init_from",
    ),
    Case(
        "init-from-missing-file",
        edited("r.toml", 'init_from = "pretrain"', 'init_from = "gone.safetensors"'),
        "stages.1 ('finetune').init_from",
    ),
    Case("init-from-garbage", init_from_garbage, "garbage.safetensors"),
    Case(
        "loss-weight-unknown",
        edited("r.toml", "steps = 1\nbatch_size = 2\n", "steps = 1\nbatch_size = 2\nloss_weights = { bev_ce = 1.0 }\n"),
        "loss_weights names 'bev_ce'",
    ),
    Case("grid-not-whole", edited("r.toml", "voxel_size = 1.0", "voxel_size = 0.7"), "voxel_grid.x_range"),
    Case("grid-too-large", edited("r.toml", "voxel_size = 1.0", "voxel_size = 0.01"), "runtime.voxel_memory_gib"),
    Case("grid-zero", edited("r.toml", "voxel_size = 1.0", "voxel_size = 0.0"), "model.voxel_grid.voxel_size"),
    Case(
        "bev-ce-without-bev-head",
        edited("r.toml", HEADS, 'heads = { rgb = { kind = "rgb", hidden = 32 } }'),
        "stages.1.pretext.0 ('bev_ce') reads model.heads.bev (a 'bev' head), but model.heads has: rgb",
    ),
    Case(
        "tmae-without-rgb-head",
        edited("r.toml", HEADS, 'heads = { bev = { kind = "bev", hidden = 32 } }'),
        "reads model.heads.rgb (a 'rgb' head)",
    ),
    Case(
        "tmae-reads-a-bev-head-as-rgb",
        edited("r.toml", 'rgb = { kind = "rgb", hidden = 32 }', 'rgb = { kind = "bev", hidden = 32 }'),
        "stages.0.pretext.1 ('tmae') reads model.heads.rgb as a 'rgb' head, but model.heads.rgb ('bev') is a 'bev'",
    ),
    Case(
        "tmae-without-masking-adapter",
        edited(
            "r.toml",
            'adapter = { kind = "masked_conv", width = 16 }',
            'adapter = { kind = "bifpn", width = 16, repeats = 1 }',
        ),
        "masks images, so model.semantic.adapter must provide masking: 'bifpn' does not (kinds that do: masked_conv)",
    ),
    Case(
        "tmae-patch-off-granularity",
        edited("r.toml", "mask_patch = 32", "mask_patch = 48"),
        "stages.0.pretext.1 ('tmae'): mask_patch 48 must be a multiple of the backbone's mask granularity 32",
    ),
    Case(
        "trainable-typo",
        edited("r.toml", 'init_from = "pretrain"', 'init_from = "pretrain"\ntrainable = ["heads.bevv"]'),
        "stages.1.trainable: trainable prefixes ['heads.bevv'] match no parameter",
    ),
    Case(
        "tmae-in-finetune",
        edited("r.toml", 'pretext = [{ kind = "bev_ce" }]', 'pretext = [{ kind = "tmae" }]'),
        "stages.1.mode is 'finetune'",
    ),
    Case(
        "photometric-without-geometric", edited("r.toml", "geometric = {", "unused_geometric = {"), "unused_geometric"
    ),
    Case(
        "heads-without-lifting",
        edited("r.toml", 'lifting = { kind = "uniform" }\n' + GRID + "\n", ""),
        "model.lifting is not set",
    ),
    Case("no-stages", recipe("r.toml", tiny_text().split("[[stages]]")[0]), "stages"),
    Case("empty-pretext", edited("r.toml", PRETRAIN_PRETEXT, "pretext = []"), "stages.0.pretext"),
    Case(
        "milestones-without-factors",
        edited(
            "r.toml", "steps = 1\nbatch_size = 2\n", "steps = 1\nbatch_size = 2\nschedule = { milestones = [1.0] }\n"
        ),
        "stages.0.schedule",
    ),
    Case(
        "fraction-zero",
        edited(
            "r.toml", 'init_from = "pretrain"', 'init_from = "pretrain"\nlabels = { mode = "fraction", fraction = 0.0 }'
        ),
        "stages.1.labels.fraction",
    ),
    Case(
        "fixed-labels-without-name",
        edited("r.toml", 'init_from = "pretrain"', 'init_from = "pretrain"\nlabels = { mode = "fixed" }'),
        "stages.1.labels: Value error, mode 'fixed' needs fixed_name",
    ),
    Case(
        "two-tensorboard-loggers",
        appended("r.toml", '\n[runtime]\nloggers = ["jsonl", "tensorboard", "tensorboard"]\n'),
        "runtime.loggers.2: 'tensorboard' writes tb/ as runtime.loggers.1 does",
    ),
    Case(
        "run-resume-recipe-json-damaged",
        lambda tmp: damaged_run_folder(tmp),
        "recipe.json: damaged",
        slow=True,
    ),
    Case(
        "export-out-under-a-file",
        lambda tmp: ["export", "--checkpoint", str(tmp / "checkpoint.safetensors"),
                     "--out", str(written("notes.txt", b"mine")(tmp)[0] / "model.onnx")],  # fmt: skip
        "notes.txt is a file, so nothing can be written under it",
    ),
    Case("precision-unknown", appended("r.toml", '\n[runtime]\nprecision = "fp8"\n'), "runtime.precision"),
    Case("run-unknown-kind", run_recipe_case("r.toml", 'kind = "resnet"', 'kind = "resnte"'), "model.backbone.kind"),
    Case("run-huge-grid", run_recipe_case("r.toml", "voxel_size = 1.0", "voxel_size = 0.001"), "voxel_memory_gib"),
    Case(
        "run-nan-lr",
        run_recipe_case("r.toml", "batch_size = 2\n\n", "batch_size = 2\noptimizer = { lr = nan }\n\n"),
        "stages.0.optimizer.lr",
    ),
    Case("sweep-bad-grid-point", sweep('"stages.1.optimizer.lr" = [0.01, 0.0]'), "stages.1.optimizer.lr", slow=True),
    Case("sweep-unknown-field", sweep('"stages.1.optimiser.lr" = [0.01]'), "optimiser"),
    Case("sweep-point-not-runnable", sweep('"model.voxel_grid.voxel_size" = [1.0, 0.7]'), "voxel_size=0.7", slow=True),
    Case(
        "sweep-point-too-few-labelled-windows",
        sweep('"stages.1.batch_size" = [2, 64]'),
        "stages.1 ('finetune').batch_size: 64 is more than the",
        slow=True,
    ),
    Case(
        "sweep-missing",
        lambda tmp: ["experiment", "run", str(tmp / "none.sweep.toml"), "--out", str(tmp / RUN)],
        "none.sweep.toml",
    ),
    Case("sweep-bad-toml", recipe("s.sweep.toml", "name = [", ("experiment", "run")), "s.sweep.toml"),
]

# --- data on disk ----------------------------------------------------------------------------------------

IDENTITY = "1 0 0 0 0 1 0 0 0 0 1 0"


def odometry_tree(tmp: Path, calib: str | None = None, poses: str | None = None, frames: int = 4) -> Path:
    """A two-camera KITTI odometry sequence 00 of ``frames`` tiny frames; calib/poses text replaceable."""
    root = tmp / "odometry"
    k = np.array([[20.0, 0, 20], [0, 20.0, 6], [0, 0, 1]])
    kitti_odometry.write_calib(kitti_odometry.calib_path(root, "00"),
                               {"image_0": np.hstack([k, np.zeros((3, 1))]),
                                "image_1": np.hstack([k, [[-10.0], [0], [0]]])})  # fmt: skip
    kitti_odometry.write_poses(kitti_odometry.poses_path(root, "00"), np.stack([np.eye(4)] * frames))
    if calib is not None:
        kitti_odometry.calib_path(root, "00").write_text(calib)
    if poses is not None:
        kitti_odometry.poses_path(root, "00").write_text(poses)
    for frame in range(frames):
        for camera in ("image_0", "image_1"):
            path = kitti_odometry.image_path(root, "00", camera, frame)
            path.parent.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(path), np.full((12, 40), 9 * frame, dtype=np.uint8))
    return root


def geometry_only(batch_size: int) -> str:
    """The model and stage sections of a tiny geometry-only recipe (photometric pretraining, one step)."""
    return (
        '[model]\nbackbone = { kind = "resnet", variant = "tiny" }\n[model.geometric]\n'
        'adapter = { kind = "bifpn", width = 8, repeats = 1 }\nfield = { kind = "density", hidden = 8 }\n'
        '[[stages]]\nname = "p"\nmode = "pretrain"\npretext = [{ kind = "photometric" }]\nsteps = 1\n'
        f"batch_size = {batch_size}\n"
    )


def odometry_recipe(tmp: Path, root: Path, batch_size: int = 1) -> Path:
    path = tmp / "odometry.toml"
    path.write_text(
        f'name = "odo"\n[data]\nkind = "kitti_odometry"\nroot = "{root}"\ncameras = ["image_0", "image_1"]\n'
        'timesteps = [0, 1]\nimage_size = [32, 64]\nfit = "stretch"\n' + geometry_only(batch_size)
    )
    return path


def validate_data(**tree: object) -> Callable[[Path], list[str]]:
    batch_size = int(tree.pop("batch_size", 1))  # type: ignore[arg-type]

    def setup(tmp: Path) -> list[str]:
        root = odometry_tree(tmp, **tree)  # type: ignore[arg-type]
        return ["recipe", "validate", "--data", str(odometry_recipe(tmp, root, batch_size))]

    return setup


def stereo_depth(**tree: object) -> Callable[[Path], list[str]]:
    return lambda tmp: ["data", "stereo-depth", str(odometry_tree(tmp, **tree)), "--out", str(tmp / RUN)]  # type: ignore[arg-type]


def kitti360(edit: Callable[[Path], Path]) -> Callable[[Path], list[str]]:
    """A KITTI-360 tree with one file edited; ``edit`` returns the file it changed."""

    def setup(tmp: Path) -> list[str]:
        tree = write_tree(tmp / "k360", frames=range(0, 4), unposed=())
        edit(tree.root)
        path = tmp / "k360.toml"
        path.write_text(
            f'name = "k"\n[data]\nkind = "kitti360"\nroot = "{tree.root}"\nbev_root = "{tree.bev_root}"\n'
            'cameras = ["image_00"]\ntimesteps = [0]\nimage_size = [16, 48]\n' + geometry_only(1)
        )
        return ["recipe", "validate", "--data", str(path)]

    return setup


def replace_in(relative: str, old: str, new: str) -> Callable[[Path], Path]:
    def edit(root: Path) -> Path:
        path = root / relative
        text = path.read_text()
        assert old in text, (relative, old)
        path.write_text(text.replace(old, new, 1))
        return path

    return edit


def first_pose_value(value: str) -> Callable[[Path], Path]:
    def edit(root: Path) -> Path:
        path = next((root / "data_poses").glob("*/poses.txt"))
        lines = path.read_text().splitlines()
        fields = lines[1].split()
        fields[2] = value
        lines[1] = " ".join(fields)
        path.write_text("\n".join(lines) + "\n")
        return path

    return edit


BAD_CALIB = "P0: {} 0 20 0 0 20 6 0 0 0 1 0\nP1: 20 0 20 -10 0 20 6 0 0 0 1 0\n"
DATA_CASES = [
    Case(
        "odometry-poses-nan",
        validate_data(poses=f"{IDENTITY}\n1 0 0 0 0 1 0 nan 0 0 1 0\n" + f"{IDENTITY}\n" * 2),
        "00.txt: line 2",
    ),
    Case(
        "odometry-poses-skewed",
        validate_data(poses=f"{IDENTITY}\n2 0 0 0 0 1 0 0 0 0 1 0\n" + f"{IDENTITY}\n" * 2),
        "00.txt: line 2: rotation is not orthonormal",
    ),
    Case("odometry-poses-columns", validate_data(poses=f"{IDENTITY}\n1 0 0\n"), "00.txt: line 2 has 3 numbers"),
    Case(
        "odometry-poses-text", validate_data(poses=f"{IDENTITY}\n{IDENTITY.replace('0', 'o', 1)}\n"), "00.txt: line 2"
    ),
    Case("odometry-calib-zero-fx", validate_data(calib=BAD_CALIB.format(0)), "calib.txt"),
    Case("odometry-calib-nan", validate_data(calib=BAD_CALIB.format("nan")), "calib.txt: line 1"),
    Case("odometry-calib-missing-camera", validate_data(calib="P0: 20 0 20 0 0 20 6 0 0 0 1 0\n"), "'P1:'"),
    Case("odometry-batch-over-windows", validate_data(batch_size=9), "stages.0 ('p').batch_size"),
    Case(
        "stereo-depth-root-missing",
        lambda tmp: ["data", "stereo-depth", str(tmp / "none"), "--out", str(tmp / RUN)],
        "none",
    ),
    Case("stereo-depth-calib-inf", stereo_depth(calib=BAD_CALIB.format("inf")), "calib.txt: line 1"),
    Case("stereo-depth-calib-negative", stereo_depth(calib=BAD_CALIB.format(-20)), "calib.txt"),
    Case(
        "stereo-depth-bad-block",
        lambda tmp: ["data", "stereo-depth", str(odometry_tree(tmp)), "--out", str(tmp / RUN), "--block-size", "4"],
        "block",
    ),
    Case(
        "preview-missing", lambda tmp: ["data", "preview", str(tmp / "none"), "--out", str(tmp / RUN / "p.png")], "none"
    ),
    Case("synth-bad-size", lambda tmp: ["data", "synth", str(tmp / RUN), "--size", "big"], "HxW"),
    Case("kitti360-poses-nan", kitti360(first_pose_value("nan")), "poses.txt: line 2"),
    Case("kitti360-poses-skewed", kitti360(first_pose_value("3.0")), "poses.txt: line 2: rotation"),
    Case(
        "kitti360-zero-focal",
        kitti360(replace_in("calibration/perspective.txt", "P_rect_00: 20.0", "P_rect_00: 0.0")),
        "perspective.txt: key 'P_rect_00'",
    ),
    Case(
        "kitti360-cam-to-pose-nan",
        kitti360(replace_in("calibration/calib_cam_to_pose.txt", "image_00: 1.0", "image_00: nan")),
        "calib_cam_to_pose.txt: line 1",
    ),
]

# --- checkpoints and infer -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An untrained checkpoint of the tiny recipe's model with its recipe and camera (written, not trained)."""
    registry = load_plugins(autoload=False).registry
    loaded = load_recipe(TINY, registry)
    model = build_model(loaded.recipe.model, registry)
    camera = {"height": 64, "width": 96, "intrinsics": [[48.0, 0, 47.5], [0, 48.0, 31.5], [0, 0, 1]]}
    path = tmp_path_factory.mktemp("checkpoint") / "final.safetensors"
    return save_checkpoint(
        path, model.state_dict(), {"recipe": loaded.recipe.model_dump(mode="json"), "camera": camera}
    )


def image(tmp: Path, name: str = "front.png") -> Path:
    cv2.imwrite(str(tmp / name), np.zeros((32, 48, 3), dtype=np.uint8))
    return tmp / name


def png_header(width: int, height: int) -> bytes:
    """The first bytes of a PNG claiming ``width x height`` (nothing after them decodes)."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + b"IHDR" + ihdr + b"\x00" * 4


def jpeg_header(width: int, height: int) -> bytes:
    app0 = b"\xff\xe0" + struct.pack(">H", 16) + b"JFIF\x00" + b"\x00" * 9
    return b"\xff\xd8" + app0 + b"\xff\xc0" + struct.pack(">HBHHB", 11, 8, height, width, 3) + b"\x00" * 6


def infer(*options: str, images: Callable[[Path], list[Path]] = lambda tmp: [image(tmp)]) -> Callable:
    def setup(tmp: Path) -> list[str]:
        paths = [str(p) for p in images(tmp)]
        return ["infer", "--checkpoint", str(tmp / "checkpoint.safetensors"), *paths, "--out", str(tmp / RUN),
                *options]  # fmt: skip

    return setup


def written(name: str, data: bytes) -> Callable[[Path], list[Path]]:
    def make(tmp: Path) -> list[Path]:
        (tmp / name).write_bytes(data)
        return [tmp / name]

    return make


def grayscale(tmp: Path) -> list[Path]:
    cv2.imwrite(str(tmp / "gray.png"), np.zeros((32, 48), dtype=np.uint8))
    return [tmp / "gray.png"]


def clip_over_max_pixels(tmp: Path) -> list[str]:
    """A folder of two frames as a clip, the second larger than --max-pixels allows: refused before decoding."""
    (tmp / "clip").mkdir()
    image(tmp / "clip", "0000.png")
    cv2.imwrite(str(tmp / "clip" / "0001.png"), np.zeros((64, 96, 3), dtype=np.uint8))
    return ["infer", "--checkpoint", str(tmp / "checkpoint.safetensors"), str(tmp / "clip"), "--out",
            str(tmp / RUN / "clip.mp4"), "--max-pixels", "2000"]  # fmt: skip


def twins(tmp: Path) -> list[Path]:
    (tmp / "a").mkdir()
    (tmp / "b").mkdir()
    return [image(tmp / "a", "x.png"), image(tmp / "b", "x.png")]


def checkpoint_command(command: str, path: Path, tmp: Path) -> list[str]:
    """``infer``, ``eval`` (of the tiny recipe) or ``export`` of the checkpoint at ``path``."""
    if command == "eval":
        return ["eval", str(TINY), "--checkpoint", str(path), "--out", str(tmp / RUN)]
    if command == "export":
        return ["export", "--checkpoint", str(path), "--out", str(tmp / RUN / "model.onnx")]
    return ["infer", "--checkpoint", str(path), str(image(tmp)), "--out", str(tmp / RUN)]


def bad_checkpoint(damage: Callable[[bytes], bytes], command: str = "infer") -> Callable[[Path], list[str]]:
    """The checkpoint fixture's bytes, damaged, given to ``infer`` or ``eval``."""

    def setup(tmp: Path) -> list[str]:
        path = tmp / "bad.safetensors"
        path.write_bytes(damage((tmp / "checkpoint.safetensors").read_bytes()))
        return checkpoint_command(command, path, tmp)

    return setup


def rewritten(meta: Callable[[dict], dict], command: str = "infer") -> Callable[[Path], list[str]]:
    """The checkpoint fixture saved again (checksums and all) with its metadata changed by ``meta``."""

    def setup(tmp: Path) -> list[str]:
        source = load_checkpoint(tmp / "checkpoint.safetensors")
        path = save_checkpoint(tmp / "crafted.safetensors", source.model, meta(dict(source.meta)))
        return checkpoint_command(command, path, tmp)

    return setup


def forged(text: str, tensors: dict[str, torch.Tensor]) -> Callable[[Path], list[str]]:
    """A safetensors file with LetsMap metadata ``text`` under a matching metadata checksum, given to infer."""

    def setup(tmp: Path) -> list[str]:
        path = tmp / "crafted.safetensors"
        digest = hashlib.sha256(text.encode()).hexdigest()
        save_file(tensors, str(path), metadata={META_KEY: text, META_DIGEST_KEY: digest})
        return checkpoint_command("infer", path, tmp)

    return setup


def other_recipe(tmp: Path) -> list[str]:
    """A checkpoint of the tiny recipe with a wider BEV head, evaluated with the tiny recipe."""
    registry = load_plugins(autoload=False).registry
    loaded = load_recipe(TINY, registry, ["model.heads.bev.hidden=24"])
    path = save_checkpoint(tmp / "other.safetensors", build_model(loaded.recipe.model, registry).state_dict(),
                           {"recipe": loaded.recipe.model_dump(mode="json")})  # fmt: skip
    return checkpoint_command("eval", path, tmp)


def pretraining(meta: dict) -> dict:
    return {**meta, "stage": "pretrain", "stage_index": 0}


FOREIGN = {"model/w": torch.zeros(2), "foreign/w": torch.zeros(2)}


def flip_last_byte(data: bytes) -> bytes:
    return data[:-1] + bytes([data[-1] ^ 0xFF])


CHECKPOINT_CASES = [
    Case(
        "infer-checkpoint-missing",
        lambda tmp: ["infer", "--checkpoint", str(tmp / "none.safetensors"), str(image(tmp)), "--out", str(tmp / RUN)],
        "none.safetensors",
    ),
    Case("infer-checkpoint-empty", bad_checkpoint(lambda data: b""), "bad.safetensors"),
    Case("infer-checkpoint-garbage", bad_checkpoint(lambda data: bytes(range(256)) * 4), "bad.safetensors"),
    Case("infer-checkpoint-truncated", bad_checkpoint(lambda data: data[: len(data) // 2]), "bad.safetensors"),
    Case("infer-checkpoint-flipped", bad_checkpoint(flip_last_byte), "bad.safetensors"),
    Case("infer-checkpoint-json", bad_checkpoint(lambda data: b'{"a": 1}'), "bad.safetensors"),
    Case(
        "infer-checkpoint-is-folder",
        lambda tmp: ["infer", "--checkpoint", str(tmp), str(image(tmp)), "--out", str(tmp / RUN)],
        "is a folder, not a checkpoint file",
    ),
    Case(
        "infer-checkpoint-deep-metadata",
        forged('{"a": ' + "[" * 100_000 + "]" * 100_000 + "}", {"model/w": torch.zeros(2)}),
        "crafted.safetensors: checkpoint metadata is nested too deeply",
    ),
    Case(
        "infer-checkpoint-foreign-key",
        forged(json.dumps({"format": FORMAT, "sha256": tensor_digest(FOREIGN)}), FOREIGN),
        "crafted.safetensors: tensor 'foreign/w' is none of a checkpoint's",
    ),
    Case(
        "infer-checkpoint-no-recipe",
        rewritten(lambda meta: {k: v for k, v in meta.items() if k != "recipe"}),
        "crafted.safetensors: records no recipe",
    ),
    Case(
        "export-checkpoint-no-recipe",
        rewritten(lambda meta: {k: v for k, v in meta.items() if k != "recipe"}, "export"),
        "crafted.safetensors: records no recipe",
    ),
    Case(
        "infer-pretraining-checkpoint", rewritten(pretraining), "crafted.safetensors: written by the pretraining stage"
    ),
    Case(
        "export-pretraining-checkpoint",
        rewritten(pretraining, "export"),
        "crafted.safetensors: written by the pretraining stage 'pretrain', so its BEV head was never trained",
    ),
    Case("eval-other-recipes-checkpoint", other_recipe, "other.safetensors: 13 weights have other shapes"),
    Case(
        "eval-checkpoint-missing",
        lambda tmp: ["eval", str(TINY), "--checkpoint", str(tmp / "none.safetensors")],
        "none.safetensors",
    ),
    Case("eval-checkpoint-garbage", bad_checkpoint(lambda data: b"\x07" * 100, "eval"), "bad.safetensors"),
    Case("eval-checkpoint-truncated", bad_checkpoint(lambda data: data[:200], "eval"), "bad.safetensors"),
    Case(
        "eval-recipe-missing", lambda tmp: ["eval", str(tmp / "none.toml"), "--checkpoint", str(tmp / "c")], "none.toml"
    ),
    Case(
        "convert-source-missing",
        lambda tmp: ["weights", "convert", str(tmp / "none.pth"), str(tmp / RUN / "o.safetensors")],
        "none.pth",
    ),
    Case(
        "convert-source-garbage",
        lambda tmp: [
            "weights",
            "convert",
            str(written("w.pth", b"\x80\x04garbage")(tmp)[0]),
            str(tmp / RUN / "o.safetensors"),
        ],
        "w.pth",
    ),
    Case(
        "convert-onto-its-source",
        lambda tmp: ["weights", "convert", str(tmp / "checkpoint.safetensors"), str(tmp / "checkpoint.safetensors")],
        "checkpoint.safetensors: is also an input of this command",
    ),
    Case(
        "convert-onto-an-unrelated-file",
        lambda tmp: ["weights", "convert", str(tmp / "checkpoint.safetensors"),
                     str(written("mine.safetensors", b"not a conversion")(tmp)[0])],  # fmt: skip
        "mine.safetensors: exists and was not written by this command",
    ),
    Case(
        "convert-target-suffix",
        lambda tmp: ["weights", "convert", str(written("w.pth", b"x")(tmp)[0]), str(tmp / RUN / "o.pt")],
        "o.pt",
    ),
    Case(
        "convert-unknown-kind",
        lambda tmp: [
            "weights",
            "convert",
            str(written("w.pth", b"x")(tmp)[0]),
            str(tmp / RUN / "o.safetensors"),
            "--kind",
            "dinov3",
        ],
        "dinov3",
    ),
    Case(
        "convert-bad-option",
        lambda tmp: [
            "weights",
            "convert",
            str(written("w.pth", b"x")(tmp)[0]),
            str(tmp / RUN / "o.safetensors"),
            "-o",
            "variant=vitz14",
        ],
        "variant",
    ),
]

INFER_CASES = [
    Case("infer-image-missing", infer(images=lambda tmp: [tmp / "gone.png"]), "gone.png"),
    Case("infer-image-text", infer(images=written("notes.png", b"not an image")), "notes.png"),
    Case("infer-image-empty", infer(images=written("empty.jpg", b"")), "empty.jpg"),
    Case("infer-png-huge", infer(images=written("huge.png", png_header(30000, 30000))), "huge.png"),
    Case("infer-jpeg-huge", infer(images=written("huge.jpg", jpeg_header(30000, 30000))), "huge.jpg"),
    Case("infer-over-max-pixels", infer("--max-pixels", "100"), "front.png"),
    Case("infer-max-pixels-zero", infer("--max-pixels", "0"), "--max-pixels"),
    Case("infer-intrinsics-nan", infer("--intrinsics", "nan,48,47.5,31.5"), "--intrinsics"),
    Case("infer-intrinsics-zero", infer("--intrinsics", "0,0,47.5,31.5"), "--intrinsics"),
    Case("infer-intrinsics-inf", infer("--intrinsics", "48,inf,47.5,31.5"), "--intrinsics"),
    Case("infer-intrinsics-three", infer("--intrinsics", "48,48,47.5"), "--intrinsics"),
    Case("infer-intrinsics-text", infer("--intrinsics", "a,b,c,d"), "--intrinsics"),
    Case("infer-fit-unknown", infer("--fit", "squash"), "--fit"),
    Case("infer-duplicate-stems", infer(images=twins), "distinct file names"),
    Case("infer-image-grayscale", infer(images=grayscale), "gray.png: a 1-channel uint8 image"),
    Case("infer-clip-frame-over-max-pixels", clip_over_max_pixels, "0001.png: 96 x 64 = 6,144 pixels"),
]

# --- plugins -----------------------------------------------------------------------------------------------

HOOK = "from letsmap.hookspecs import hookimpl\n@hookimpl\ndef {name}():\n    {body}\n"
SHADOW = (
    "from letsmap.hookspecs import hookimpl\nfrom letsmap.slots import PluginSpec\n"
    "from letsmap.builtins.lifting.uniform import UniformLiftingConfig, build_uniform\n"
    "@hookimpl\ndef letsmap_liftings():\n"
    "    return [PluginSpec(kind='uniform', config=UniformLiftingConfig, factory=build_uniform)]\n"
)
BAD_RECIPE = edited("r.toml", "seed = 1", 'seed = "one"')
PLUGIN_CASES = [
    Case("plugin-sys-exit-0", BAD_RECIPE, "seed", plugins={"exits_zero": "import sys\nsys.exit(0)\n"}),
    Case("plugin-keyboard-interrupt", BAD_RECIPE, "seed", plugins={"interrupts": "raise KeyboardInterrupt\n"}),
    Case("plugin-import-error", BAD_RECIPE, "seed", plugins={"imports_nothing": "import module_that_is_not_there\n"}),
    Case(
        "plugin-hook-system-exit",
        BAD_RECIPE,
        "seed",
        plugins={"hook_exits": HOOK.format(name="letsmap_heads", body="raise SystemExit(4)")},
    ),
    Case(
        "plugin-hook-typo",
        BAD_RECIPE,
        "seed",
        plugins={"hook_typo": HOOK.format(name="letsmap_head", body="return []")},
    ),
    Case(
        "plugin-shadows-builtin",
        lambda tmp: ["recipe", "validate", str(TINY)],
        "model.lifting.kind",
        plugins={"shadow": SHADOW},
    ),
    Case(
        "plugin-shadow-run",
        lambda tmp: ["recipe", "run", str(TINY), "--out", str(tmp / RUN)],
        "model.lifting.kind",
        plugins={"shadow_run": SHADOW},
    ),
]

CASES = RECIPE_CASES + DATA_CASES + CHECKPOINT_CASES + INFER_CASES + PLUGIN_CASES


def snapshot(root: Path) -> dict[str, tuple[int, int]]:
    """Every file under ``root`` but the run folder: (size, mtime)."""
    return {str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns) for p in sorted(root.rglob("*"))
            if p.is_file() and RUN not in p.relative_to(root).parts[:1]}  # fmt: skip


def install(site: Path, modules: dict[str, str]) -> None:
    """Lay out one distribution per module, as pip would, with one ``letsmap`` entry point each."""
    for module, source in modules.items():
        info = site / f"{module}-0.1.dist-info"
        info.mkdir(parents=True)
        (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {module.replace('_', '-')}\nVersion: 0.1\n")
        (info / "entry_points.txt").write_text(f"[letsmap]\n{module} = {module}\n")
        (site / f"{module}.py").write_text(source)


@pytest.fixture
def plugin_state(monkeypatch: pytest.MonkeyPatch):
    """Each case loads plugins afresh and leaves the process as it found it."""
    monkeypatch.delenv("LETSMAP_DISABLE_PLUGIN_AUTOLOAD", raising=False)
    monkeypatch.setattr(context, "_state", {"autoload": None, "disabled": ()})


def test_the_table_covers_every_area_with_at_least_sixty_inputs() -> None:
    assert len(CASES) >= 60 and len({case.id for case in CASES}) == len(CASES)
    assert all(len(area) >= 5 for area in (RECIPE_CASES, DATA_CASES, CHECKPOINT_CASES, INFER_CASES, PLUGIN_CASES))


@pytest.mark.parametrize("case", [pytest.param(c, id=c.id, marks=[pytest.mark.slow] * c.slow) for c in CASES])
def test_a_bad_input_is_one_message_naming_it_and_writes_nothing_else(
    case: Case, tmp_path: Path, checkpoint: Path, monkeypatch: pytest.MonkeyPatch, plugin_state: None
) -> None:
    work = tmp_path / "work"
    work.mkdir()
    (work / "checkpoint.safetensors").write_bytes(checkpoint.read_bytes())
    monkeypatch.chdir(work)
    args = case.setup(work)
    flags: list[str] = ["--no-plugins"]
    if case.plugins is not None:
        site = tmp_path / "site"
        install(site, case.plugins)
        monkeypatch.syspath_prepend(str(site))
        flags = []
    before = snapshot(work)
    with pytest.warns(PluginLoadWarning) if case.plugins else _no_warning_check():
        result = CliRunner().invoke(cli.app, [*flags, *args])
    message = result.stderr or result.output
    assert result.exit_code in (1, 2), f"exit {result.exit_code}: {result.output}"
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    assert "Traceback" not in result.output
    assert case.names in message, message
    assert snapshot(work) == before  # nothing outside the run folder changed
    if not case.id.startswith(("run-", "plugin-shadow-run")):
        assert not (work / RUN).exists() or not any((work / RUN).iterdir())


def test_an_image_smaller_than_the_training_camera_is_upscaled_with_a_warning(
    tmp_path: Path, checkpoint: Path, plugin_state: None
) -> None:
    args = ["infer", "--checkpoint", str(checkpoint), str(image(tmp_path)), "--out", str(tmp_path / "bev")]
    result = CliRunner().invoke(cli.app, ["--no-plugins", *args])
    assert result.exit_code == 0, result.output
    assert "front.png is 48 x 32 px, smaller than the training camera's 96 x 64: it is upscaled" in result.output
    assert (tmp_path / "bev" / "front_bev.npy").is_file()


def test_infer_never_writes_a_map_over_one_of_its_input_images(
    tmp_path: Path, checkpoint: Path, plugin_state: None
) -> None:
    """``a.png`` writes ``a_bev.png``: with ``a_bev.png`` among the inputs and --out their folder, it is refused."""
    inputs = [image(tmp_path, "a.png"), image(tmp_path, "a_bev.png")]
    before = {p: p.read_bytes() for p in inputs}
    args = ["infer", "--checkpoint", str(checkpoint), *map(str, inputs), "--out", str(tmp_path)]
    result = CliRunner().invoke(cli.app, ["--no-plugins", *args])
    assert result.exit_code == 1 and "a_bev.png would replace an input image" in result.output, result.output
    assert {p: p.read_bytes() for p in inputs} == before and not (tmp_path / "a_bev.npy").exists()


def test_debug_shows_the_traceback_the_message_hides(tmp_path: Path) -> None:
    args = ["infer", "--checkpoint", str(tmp_path / "none.safetensors"), str(image(tmp_path)), "--out", str(tmp_path)]
    quiet = CliRunner().invoke(cli.app, ["--no-plugins", *args])
    assert quiet.exit_code == 1 and "none.safetensors: checkpoint file not found" in quiet.output
    assert "--debug" in quiet.output and isinstance(quiet.exception, SystemExit)
    loud = CliRunner().invoke(cli.app, ["--no-plugins", "--debug", *args])
    assert loud.exit_code == 1 and type(loud.exception).__name__ == "CheckpointError"


class _no_warning_check:  # noqa: N801 - a stand-in context manager where no plugin warns
    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc: object) -> None:
        return None


def test_every_other_command_works_beside_a_conflicting_plugin(tmp_path: Path, monkeypatch, plugin_state) -> None:
    install(tmp_path / "site", {"shadow_ok": SHADOW})
    monkeypatch.syspath_prepend(str(tmp_path / "site"))
    with pytest.warns(PluginLoadWarning, match="lifting kind 'uniform' is provided twice"):
        listed = CliRunner().invoke(cli.app, ["plugins"])
    assert listed.exit_code == 0 and "provided twice" in listed.output
    depth = Path(__file__).resolve().parents[2] / "recipes" / "synthetic" / "depth.toml"  # geometry only: no lifting
    shown = CliRunner().invoke(cli.app, ["recipe", "show", str(depth)])  # the plugins loaded above, once
    assert shown.exit_code == 0, shown.output


@pytest.mark.parametrize(
    ("old", "new", "names"),
    [("voxel_size = 1.0", "voxel_size = 0.7", "voxel_grid.x_range"),
     ("steps = 1\nbatch_size = 2", "steps = 1\nbatch_size = 1",
      "stages.0 ('pretrain').batch_size: 1 does not split evenly over 2 processes (--nproc)")],
)  # fmt: skip
def test_nproc_checks_the_recipe_once_before_launching_torchrun(
    tmp_path: Path, monkeypatch, old: str, new: str, names: str
) -> None:
    from letsmap.commands import engine

    monkeypatch.setattr(engine, "launch_torchrun", lambda nproc, args: pytest.fail("launched a bad recipe"))
    monkeypatch.delenv("WORLD_SIZE", raising=False)
    bad = tmp_path / "r.toml"
    bad.write_text(tiny_text().replace(old, new, 1))
    result = CliRunner().invoke(
        cli.app, ["--no-plugins", "recipe", "run", str(bad), "--nproc", "2", "--out", str(tmp_path / RUN)]
    )
    assert result.exit_code == 1 and result.output.count(names) == 1, result.output
    assert not (tmp_path / RUN).exists()


@pytest.mark.slow
@pytest.mark.parametrize(
    ("args", "names"),
    [(["recipe", "validate", "missing.toml"], "missing.toml: file not found"),
     (["data", "synth", "out", "--frames", "0"], "error: SynthOptions: frames: Input should be greater"),
     (["infer", "--checkpoint", "none.safetensors", "x.png", "--out", "out"], "error: none.safetensors")],
)
def test_the_installed_command_prints_no_traceback(tmp_path: Path, args: list[str], names: str) -> None:
    """Outside CliRunner too: the process a user starts exits 1 with the message alone."""
    done = subprocess.run(
        [sys.executable, "-m", "letsmap.cli", "--no-plugins", *args], cwd=tmp_path, capture_output=True, text=True,
        env={**os.environ, "OMP_NUM_THREADS": "1"}, timeout=120,
    )  # fmt: skip
    assert done.returncode == 1 and names in done.stderr, done.stderr
    assert "Traceback" not in done.stderr and not any(tmp_path.iterdir())


@pytest.mark.parametrize("command", ["validate", "run"])
def test_device_cuda_without_cuda_is_refused_by_validate_as_by_run(
    command: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, plugin_state: None
) -> None:
    import torch

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    args = ["--no-plugins", "recipe", command, str(TINY), "--set", 'runtime.device="cuda"']
    args += [f'--set=data.cache="{tmp_path / "cache"}"', "--out", str(tmp_path / RUN)] if command == "run" else []
    result = CliRunner().invoke(cli.app, args)
    assert result.exit_code == 1 and "Traceback" not in result.output, result.output
    assert result.output.count("runtime.device: 'cuda' but no CUDA device is available") == 1, result.output
    assert not (tmp_path / RUN).exists()


def _pickle_with_code(path: Path) -> None:
    torch.save({"weight": torch.zeros(2), "hook": Path("anything")}, path)  # a global not allowed


@pytest.mark.slow
@pytest.mark.parametrize(
    ("write", "reason"),
    [
        (_pickle_with_code, "Unsupported global"),
        (lambda path: path.write_bytes(b"\x80\x04garbage"), "Unsupported operand"),
    ],
    ids=["code", "protocol-4-garbage"],
)
def test_an_unsafe_pickle_is_refused_without_torchs_advice_to_unpickle_it(
    tmp_path: Path, write: Callable[[Path], object], reason: str
) -> None:
    write(tmp_path / "w.pth")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # torch's pickle-protocol warning is not shown beside the message
        result = CliRunner().invoke(
            cli.app, ["--no-plugins", "weights", "convert", str(tmp_path / "w.pth"), str(tmp_path / "o.safetensors")]
        )
    assert result.exit_code == 1 and "w.pth cannot be read" in result.output, result.output
    assert reason in result.output, result.output
    assert "weights_only" not in result.output and not (tmp_path / "o.safetensors").exists()
