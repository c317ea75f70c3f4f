"""The one generic stage runner: every recipe is a list of stages run in order by this code.

A stage starts from the weights the previous stage ended with (its ``final`` checkpoint), then
``init_from`` overwrites the keys it names; it trains the modules ``trainable`` names (or the
model's default for its mode) on the sum of ``loss_weights[kind] * loss`` of its pretext tasks.
Rank 0 logs and writes; every rank computes. The runner prepares each stage (weights, resume point,
optimiser, batches); ``letsmap.engine.stage_loop`` trains it and ``letsmap.engine.step_hooks`` holds
each concern of the loop: a non-finite loss stops with ``TrainingDiverged`` before it touches the
weights (the last checkpoint stays good); a stop request (Ctrl-C) finishes the step, writes a
checkpoint and raises ``RunInterrupted``. ``best.safetensors`` follows the stage's ``best_metric``:
mIoU in finetuning, the validation pretext loss in pretraining by default (never depth truth, which a
real dataset does not have).
"""

from __future__ import annotations

import json
import math
import signal
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import AbstractContextManager, contextmanager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn
from torch.nn.parallel import DistributedDataParallel

import letsmap
from letsmap.data.source import DatasetSource
from letsmap.engine.batches import (
    EpochOrder,
    stage_source,
    stage_train_ids,
    stage_val_ids,
    train_batches,
)
from letsmap.engine.ceilings import CEILING_PREFIX
from letsmap.engine.checkpoint import (
    Checkpoint,
    CheckpointError,
    CheckpointFolder,
    load_checkpoint,
    read_meta,
)
from letsmap.engine.distributed import (
    DistContext,
    any_rank,
    environment_world_size,
    init_distributed,
    on_main_rank,
    shutdown,
    visible_to_every_rank,
)
from letsmap.engine.feature_cache import FeatureCache
from letsmap.engine.host_memory import configure_host_allocator
from letsmap.engine.loggers import RunLog
from letsmap.engine.optim import build_optimizer
from letsmap.engine.precision import MixedPrecision
from letsmap.engine.preflight import (
    ModelFactory,
    RecipeRunError,
    check_runnable,
    data_problems,
    prefix_match,
    unmatched_trainable,
)
from letsmap.engine.priors import PRIOR_PREFIX
from letsmap.engine.probe import PROBE_PREFIX
from letsmap.engine.progress import notice
from letsmap.engine.provenance import git_revision, plugin_versions
from letsmap.engine.rng import restore_rng, seed_everything
from letsmap.engine.run_folder import RANK_CHECK, RunFolder, RunFolderError, RunLock
from letsmap.engine.stage_loop import StageLoop, StageState
from letsmap.engine.step_hooks import stage_hooks
from letsmap.engine.sync_batchnorm import synchronise_batchnorm
from letsmap.model import holds_own_encoder
from letsmap.parts import run_pretexts
from letsmap.plugin_manager import LoadedPlugins
from letsmap.recipe import StageRecipe
from letsmap.registry import Registry

PretextFactory = Callable[[list[Any], Registry], list[nn.Module]]


@dataclass(frozen=True)
class ModelBuilders:
    """How the model and the pretext tasks are built (``letsmap.model`` unless a test swaps in a toy)."""

    build_model: ModelFactory
    build_pretexts: PretextFactory


def letsmap_builders() -> ModelBuilders:
    from letsmap import model

    return ModelBuilders(build_model=model.build_model, build_pretexts=model.build_pretexts)


@dataclass
class RunControls:
    """Ways to steer a run from outside: a stop request (Ctrl-C sets it) and a per-step callback."""

    stop: threading.Event = field(default_factory=threading.Event)
    on_step: Callable[[str, int], None] | None = None  # (stage name, steps done) after every step


class Objective(nn.Module):
    """Model + pretext tasks as one module, so DDP sees every forward: returns the weighted loss."""

    def __init__(self, model: nn.Module, pretexts: nn.ModuleList, weights: dict[str, float]) -> None:
        super().__init__()
        self.model, self.pretexts, self.weights = model, pretexts, weights

    def forward(self, batch: Any) -> tuple[Tensor, dict[str, float]]:
        total: Tensor | float = 0.0
        logs: dict[str, float] = {}
        for pretext, out in zip(self.pretexts, run_pretexts(self.model, self.pretexts, batch), strict=True):
            total = total + self.weights.get(pretext.kind, 1.0) * out.loss
            logs[f"loss/{pretext.kind}"] = float(out.loss.detach())
            logs.update({f"{pretext.kind}/{k}": float(v) for k, v in out.logs.items()})
        return total, logs  # type: ignore[return-value]


def select_trainable(model: nn.Module, prefixes: Sequence[str], strict: bool) -> list[nn.Parameter]:
    """Freeze every parameter outside ``prefixes``; when ``strict`` each prefix must match a parameter.

    A recipe's own ``trainable`` list is strict (a typo must not silently freeze a module); the
    model's default list may name modules that happen to have no parameters (e.g. uniform lifting).
    """
    problem = unmatched_trainable(model, prefixes) if strict else None
    if problem is not None:
        raise RecipeRunError(problem)
    params = []
    for name, param in model.named_parameters():
        param.requires_grad_(prefix_match(name, prefixes))
        if param.requires_grad:
            params.append(param)
    return params


def load_model_keys(model: nn.Module, checkpoint: Checkpoint, prefixes: Sequence[str]) -> list[str]:
    """Copy the checkpoint's model keys under ``prefixes`` (all when empty) into ``model``; returns them."""
    state = {k: v for k, v in checkpoint.model.items() if not prefixes or prefix_match(k, prefixes)}
    if not state:
        raise RecipeRunError(f"{checkpoint.path}: no model key matches init_keys {list(prefixes)}")
    own = model.state_dict()
    mismatched = [f"{k} {list(v.shape)} (model: {list(own[k].shape)})" for k, v in state.items()
                  if k in own and v.shape != own[k].shape]  # fmt: skip
    if mismatched:
        raise RecipeRunError(
            f"{checkpoint.path}: {len(mismatched)} weights have other shapes than this recipe's model's (e.g. "
            f"{'; '.join(mismatched[:3])}); was it written by a run of another recipe?"
        )
    has_own = [holds_own_encoder(keys) for keys in (own, state)]
    if not prefixes and has_own == [True, False]:
        raise RecipeRunError(
            f"{checkpoint.path}: this model's semantic pathway has an encoder of its own "
            "(model.pathway_encoders = 'per_pathway'), but the checkpoint has none (written with 'shared'): it would "
            "stay untrained; start from a checkpoint of a per_pathway run, or set init_keys to what it should load"
        )
    result = model.load_state_dict(state, strict=False)
    if result.unexpected_keys:
        raise RecipeRunError(f"{checkpoint.path}: keys not in this model: {result.unexpected_keys[:10]}")
    return sorted(state)


@contextmanager
def stop_on_sigint(stop: threading.Event) -> Iterator[None]:
    """First Ctrl-C asks the run to stop after the current step; a second one aborts at once."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: object) -> None:
        if stop.is_set():
            raise KeyboardInterrupt
        stop.set()

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


class Runner:
    """Runs the stages of one validated recipe into one run folder."""

    def __init__(
        self,
        recipe: Any,
        plugins: LoadedPlugins,
        folder: RunFolder,
        builders: ModelBuilders,
        ctx: DistContext,
        controls: RunControls,
        show_progress: bool,
    ) -> None:
        self.recipe, self.folder, self.builders, self.ctx, self.controls = recipe, folder, builders, ctx, controls
        self.registry: Registry = plugins.registry
        self.plugins = plugins
        self.show_progress = show_progress and ctx.is_main
        self.precision = MixedPrecision(recipe.runtime.precision, ctx.device)
        self.resolved = recipe.model_dump(mode="json")
        self.provenance = {
            "recipe": self.resolved,
            "plugins": plugin_versions(self.registry),
            "git_revision": git_revision(),
            "letsmap_version": letsmap.__version__,
        }
        if recipe.runtime.deterministic:
            torch.use_deterministic_algorithms(True)
        configure_host_allocator(recipe.runtime.host_allocator)
        seed_everything(recipe.seed)
        self.source = self.registry.build("dataset", recipe.data)
        self.model = builders.build_model(recipe.model, self.registry).to(ctx.device)
        if ctx.distributed and recipe.runtime.sync_batchnorm:  # before DDP wraps it (run_stage)
            self.model = synchronise_batchnorm(self.model, ctx.device)
        self.log = RunLog.from_configs(self.registry, recipe.runtime.loggers)
        self.camera: dict[str, Any] | None = None

    # --- the run ---------------------------------------------------------------------------------

    def run(self) -> dict[str, dict[str, float]]:
        """Every stage in order; returns each stage's final evaluation metrics."""
        results = {}
        try:
            if self.ctx.is_main:
                self.log.open(self.folder.root)
                self.plugins.call_hook("letsmap_run_start", recipe=self.resolved, out_dir=self.folder.root)
            for index, stage in enumerate(self.recipe.stages):
                results[stage.name] = self.run_stage(index, stage)
        finally:
            self.log.close()
        return results

    def _write_labels(self, stage: StageRecipe, labels: Any) -> None:
        """The stage's labelled windows, ``labels/<stage>.json`` (rank 0)."""
        self.folder.labels(stage.name).parent.mkdir(parents=True, exist_ok=True)
        self.folder.labels(stage.name).write_text(labels.to_json() + "\n", encoding="utf-8")

    def checkpoints(self, stage: StageRecipe) -> CheckpointFolder:
        return CheckpointFolder(self.folder.checkpoints(stage.name), self.recipe.runtime.keep_last)

    def run_stage(self, index: int, stage: StageRecipe) -> dict[str, float]:
        folder = self.checkpoints(stage)
        if folder.final_path.is_file():  # finished before this (resumed) run
            return dict(read_meta(folder.final_path).get("metrics", {}))
        pretexts = nn.ModuleList(self.builders.build_pretexts(list(stage.pretext), self.registry)).to(self.ctx.device)
        if hasattr(self.model, "set_mode"):
            self.model.set_mode(stage.mode)
        source = stage_source(self.source, stage)
        train_ids, labels = stage_train_ids(source, stage)
        if labels is not None:
            on_main_rank(self.ctx, lambda: self._write_labels(stage, labels))
        val_ids = stage_val_ids(source, stage)
        ctx = self.ctx
        order = EpochOrder(
            len(train_ids), stage.batch_size, ctx.world_size, ctx.rank, self.recipe.seed + index, stage.accumulate
        )
        total = stage.steps or math.ceil(stage.epochs * order.steps_per_epoch)
        if self.camera is None:
            self.camera = self._record_camera(source, train_ids[0])

        checkpoint = self._resume_point(stage, folder)
        if checkpoint is not None:
            load_model_keys(self.model, checkpoint, [])
        else:
            self._initial_weights(index, stage)
        prefixes = stage.trainable if stage.trainable is not None else self.model.default_trainable(stage.mode)
        params = select_trainable(self.model, prefixes, strict=stage.trainable is not None)
        optimizer = build_optimizer(params, stage.optimizer)
        start = 0
        if checkpoint is not None:
            start = int(checkpoint.meta["step"])
            optimizer.load_state_dict(checkpoint.optimizer)
            self.precision.load_state_dict(checkpoint.meta.get("grad_scaler", {}))
            self._restore_rng(checkpoint)
        else:
            seed_everything(self.recipe.seed * 1000 + index * 10 + self.ctx.rank)

        objective = Objective(self.model, pretexts, dict(stage.loss_weights))
        trained: nn.Module = objective
        if self.ctx.distributed:
            ids = [self.ctx.device.index] if self.ctx.device.type == "cuda" else None
            trained = DistributedDataParallel(objective, device_ids=ids, find_unused_parameters=True)
        batches = train_batches(source, train_ids, order, start, stage.num_workers, pin=self.ctx.device.type == "cuda")
        state = StageState(
            index, stage, source, folder, optimizer, params, pretexts, val_ids, order.steps_per_epoch, total
        )
        if checkpoint is not None:  # a resumed stage keeps its best score and the rows of its evaluation table
            state.best = checkpoint.meta.get("best_score")
            state.evaluations = self._earlier_evaluations(stage, start)
        with self._feature_cache(stage):
            metrics = StageLoop(self, state, trained, batches, stage_hooks(self)).run(start)
        if self.ctx.is_main:
            self.plugins.call_hook("letsmap_stage_end", stage=stage.name, metrics=metrics, out_dir=self.folder.root)
        return metrics

    # --- pieces ----------------------------------------------------------------------------------

    def _feature_cache(self, stage: StageRecipe) -> AbstractContextManager[None]:
        """With ``stage.feature_cache``, the frozen encoder's maps are kept in the run folder while the stage runs."""
        if not stage.feature_cache:
            return nullcontext()
        backbone, section = self.model.backbone, self.resolved["model"]["backbone"]
        root, precision = self.folder.feature_cache, self.recipe.runtime.precision
        return backbone.cached(FeatureCache.for_encoder(root, section, backbone.encoder, precision))

    def _initial_weights(self, index: int, stage: StageRecipe) -> None:
        """Weights of the previous stage's end, then ``init_from`` (filtered by ``init_keys``) on top."""
        if index > 0:
            previous = self.checkpoints(self.recipe.stages[index - 1]).final_path
            load_model_keys(self.model, load_checkpoint(previous, self.ctx.device), [])
        if stage.init_from is None:
            return
        names = [s.name for s in self.recipe.stages]
        if stage.init_from in names:
            path = self.checkpoints(self.recipe.stages[names.index(stage.init_from)]).final_path
        else:
            path = Path(stage.init_from)
        taken = load_model_keys(self.model, load_checkpoint(path, self.ctx.device), stage.init_keys)
        self.log.write({"stage": stage.name, "event": "init_from", "checkpoint": str(path), "keys": len(taken)})

    def _record_camera(self, source: DatasetSource, sample_id: str) -> dict[str, Any]:
        """Image size and intrinsics of camera 0 in training, kept in checkpoints for ``letsmap infer``."""
        sample = source.window(sample_id)
        height, width = sample.images.shape[-2:]
        return {"height": int(height), "width": int(width), "intrinsics": sample.intrinsics[0].tolist()}

    def _earlier_evaluations(self, stage: StageRecipe, step: int) -> dict[str, dict[str, float]]:
        """The rows of ``eval/<stage>.json`` up to ``step``, written before an interruption (empty when none)."""
        table = self.folder.eval_dir / f"{stage.name}.json"
        if not (self.ctx.is_main and table.is_file()):
            return {}
        rows = json.loads(table.read_text(encoding="utf-8"))  # keys "<stage> @ step <n>" (see _report), sorted as text
        # the priors' and ceilings' rows are scored again, not kept
        references = (PRIOR_PREFIX, CEILING_PREFIX, PROBE_PREFIX)
        steps = {label: int(label.rsplit(" ", 1)[-1]) for label in rows if not label.startswith(references)}
        return {label: rows[label] for label in sorted(steps, key=steps.get) if steps[label] <= step}

    def _resume_point(self, stage: StageRecipe, folder: CheckpointFolder) -> Checkpoint | None:
        """The newest intact step checkpoint of the stage (None: the stage starts afresh), the folder tidied for it.

        Rank 0 deletes the temporary files a kill left, sets newer damaged checkpoints aside (saying so),
        drops the metrics rows logged after the resumed step (they are replayed, no step is logged twice)
        and marks the resumption in ``metrics.jsonl``.
        """
        checkpoint, damaged = folder.latest_intact(self.ctx.device)
        if checkpoint is None and damaged:
            reasons = "; ".join(str(error) for error in damaged.values())
            raise CheckpointError(
                f"stage '{stage.name}': no intact step checkpoint to resume from ({reasons}); delete them to start the "
                "stage afresh"
            )
        if not self.ctx.is_main:
            return checkpoint
        partial = folder.remove_partial_writes()
        set_aside = []
        for step, error in damaged.items():
            set_aside.append(folder.set_aside(step).name)
            notice(f"warning: {error}; set aside as {set_aside[-1]}, resuming from {checkpoint.path.name}")
        start = int(checkpoint.meta["step"]) if checkpoint is not None else 0
        dropped = self.log.rewind(stage.name, start)
        if checkpoint is not None or dropped or partial:
            self.log.write(
                {
                    "stage": stage.name,
                    "step": start,
                    "event": "resumed",
                    "checkpoint": str(checkpoint.path) if checkpoint is not None else None,
                    "set_aside": set_aside,
                    "removed_partial_writes": [p.name for p in partial],
                    "dropped_rows": dropped,
                }
            )
        return checkpoint

    def _restore_rng(self, checkpoint: Checkpoint) -> None:
        if int(checkpoint.meta.get("world_size", 1)) != self.ctx.world_size:
            raise RecipeRunError(
                f"{checkpoint.path}: written by {checkpoint.meta.get('world_size')} processes; resume it with as many "
                f"(--nproc), not {self.ctx.world_size}, to continue exactly"
            )
        prefix = f"{self.ctx.rank}/"
        restore_rng({k[len(prefix) :]: v for k, v in checkpoint.rng.items() if k.startswith(prefix)})

def run_recipe(
    recipe: Any,
    plugins: LoadedPlugins,
    out: Path,
    *,
    resume: bool = False,
    overwrite: bool = False,
    builders: ModelBuilders | None = None,
    controls: RunControls | None = None,
    show_progress: bool = True,
) -> dict[str, dict[str, float]]:
    """Run a validated recipe into ``out`` (in one process, or in each of torchrun's processes)."""
    builders = builders or letsmap_builders()
    check_runnable(recipe, plugins.registry, builders.build_model, environment_world_size())
    ctx = init_distributed(recipe.runtime.device)
    controls = controls or RunControls()
    lock: RunLock | None = None
    try:
        folder = RunFolder(Path(out))
        runner = Runner(recipe, plugins, folder, builders, ctx, controls, show_progress)
        problems = data_problems(recipe, runner.source, plugins.registry)
        if problems:  # before the first stage trains: a later stage without a full batch would waste it
            raise RecipeRunError("\n".join(problems))
        problem: RunFolderError | None = None
        if ctx.is_main:
            try:
                lock = folder.prepare(runner.resolved, resume=resume, overwrite=overwrite)
            except RunFolderError as error:
                problem = error
        if any_rank(problem is not None, ctx.device):
            raise problem or RunFolderError(f"{out}: rank 0 could not prepare the output folder")
        if not visible_to_every_rank(folder.root / RANK_CHECK, ctx):
            raise RunFolderError(
                f"{out}: the run folder rank 0 prepared is not visible to every process: with several nodes, --out "
                "must be on a filesystem that every node mounts (every rank reads rank 0's checkpoints between "
                "stages and on --resume)"
            )
        with stop_on_sigint(controls.stop):
            return runner.run()
    finally:
        if lock is not None:
            lock.release()
        shutdown(ctx)
