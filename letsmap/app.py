"""The public application API: what a script or a notebook calls to train, evaluate and deploy LetsMap.

Plugins import ``letsmap.api`` (the slot contracts and registration); applications import this module.
Both are what LetsMap keeps stable; anything else in ``letsmap`` is internal. The CLI is built on the
same functions::

    from letsmap.app import load_plugins, load_recipe, run_recipe, torch_predictor

    plugins = load_plugins()
    recipe = load_recipe("recipes/quickstart.toml", plugins.registry, ["stages.pretrain.steps=10"]).recipe
    metrics = run_recipe(recipe, plugins, Path("runs/quick"))          # each stage's final metrics
    predictor = torch_predictor(Path("runs/quick/checkpoints/finetune/final.safetensors"), plugins)
    logits = predictor.bev_logits(image, intrinsics)                     # [K, rows, cols]
"""

from letsmap.deploy.bev_images import infer_images
from letsmap.deploy.onnx_export import ExportReport, export_onnx
from letsmap.deploy.predictor import BevPredictor, TrainingCamera, torch_predictor
from letsmap.deploy.video import write_bev_video
from letsmap.engine.checkpoint import Checkpoint, load_checkpoint
from letsmap.engine.offline import evaluate_checkpoint
from letsmap.engine.runner import RunControls, run_recipe
from letsmap.engine.stage_loop import RunInterrupted, TrainingDiverged
from letsmap.errors import LetsMapError
from letsmap.experiment import run_sweep
from letsmap.model import build_model
from letsmap.plugin_manager import LoadedPlugins, load_plugins
from letsmap.recipe import LoadedRecipe, RecipeError, apply_overrides, load_recipe, validate_recipe

__all__ = [
    # plugins and recipes
    "load_plugins",
    "LoadedPlugins",
    "load_recipe",
    "validate_recipe",
    "apply_overrides",
    "LoadedRecipe",
    "RecipeError",
    "LetsMapError",
    # training and evaluation
    "run_recipe",
    "RunControls",
    "TrainingDiverged",
    "RunInterrupted",
    "run_sweep",
    "evaluate_checkpoint",
    "build_model",
    "load_checkpoint",
    "Checkpoint",
    # deployment
    "torch_predictor",
    "BevPredictor",
    "TrainingCamera",
    "infer_images",
    "write_bev_video",
    "export_onnx",
    "ExportReport",
]
