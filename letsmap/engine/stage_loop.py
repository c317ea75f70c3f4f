"""One stage's training loop: ``run_step`` once per optimiser step, then every step hook (``step_hooks``).

The loop holds what the concerns share: the stage's state, the training step (forward, backward over
``accumulate`` micro-batches, the optimiser update), a checkpoint write (``save``) and an evaluation
(``evaluate``). When they happen and what is logged, reported, drawn or stopped is the hooks' business,
each concern in one hook. ``best.safetensors`` follows the stage's ``best_metric`` (``selection_score``).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
import torch.distributed as dist
from torch import Tensor, nn

from letsmap.data.source import DatasetSource
from letsmap.engine.batches import eval_batches
from letsmap.engine.ceilings import CEILING_PREFIX
from letsmap.engine.checkpoint import CheckpointFolder, save_checkpoint
from letsmap.engine.distributed import all_reduce_sum, barrier, on_main_rank
from letsmap.engine.evaluation import evaluate, field_depth_range, has_geometry
from letsmap.engine.optim import lr_factor, set_lr
from letsmap.engine.priors import Priors, fit_priors, spread
from letsmap.engine.probe import probe_rows
from letsmap.engine.progress import evaluation_progress
from letsmap.engine.rng import capture_rng
from letsmap.recipe import LOWER_IS_BETTER, StageRecipe

if TYPE_CHECKING:
    from letsmap.engine.runner import Runner
    from letsmap.engine.step_hooks import StepHook

MAX_PROBE_WINDOWS = 200  # training windows the linear FV probe is fitted on (evenly spaced)


class TrainingDiverged(RuntimeError):
    """The loss or the weights became NaN or Inf; the weights of the last checkpoint are untouched."""


class RunInterrupted(RuntimeError):
    """The run was stopped on request after writing a checkpoint it can be resumed from."""

    def __init__(self, message: str, checkpoint: Path) -> None:
        super().__init__(message)
        self.checkpoint = checkpoint


@dataclass
class StageState:
    """Everything one stage's training loop works with."""

    index: int
    stage: StageRecipe
    source: DatasetSource  # what the stage reads (stage_source)
    folder: CheckpointFolder
    optimizer: torch.optim.Optimizer
    params: list[nn.Parameter]
    pretexts: nn.ModuleList
    val_ids: list[str]
    steps_per_epoch: int
    total: int
    evaluations: dict[str, dict[str, float]] = field(default_factory=dict)
    best: float | None = None
    priors: Priors | None = None
    probes: dict[str, dict[str, float]] = field(default_factory=dict)  # the FV probe's rows after pretraining
    ceilings: dict[str, dict[str, float]] = field(default_factory=dict)  # the first evaluation's ceiling rows

    def is_best(self, metrics: dict[str, float]) -> bool:
        """Whether ``metrics`` beat the stage's best so far (recorded when they do); see ``selection_score``."""
        score = selection_score(self.stage.best_metric, metrics)
        if score is None:
            return False
        if self.best is not None and score <= self.best:
            return False
        self.best = score
        return True


def selection_score(metric: str, metrics: dict[str, float]) -> float | None:
    """What picks ``best.safetensors`` (higher is better): the stage's ``best_metric``, negated for a loss
    (``recipe.LOWER_IS_BETTER``); None when the metric is missing (no validation)."""
    value = metrics.get(metric)
    if value is None:
        return None
    return -value if metric in LOWER_IS_BETTER else value


@dataclass(frozen=True)
class StepResult:
    """What one optimiser step did, as the hooks see it."""

    step: int  # optimiser steps done in the stage (1-based)
    loss: float  # the weighted loss, mean over micro-batches and ranks
    lr: float
    logs: dict[str, float]  # per-task values, mean over micro-batches (rank 0's)
    samples: int  # windows the step trained on, over every rank and micro-batch


@dataclass(frozen=True)
class ForwardLoss:
    """One micro-batch's loss before its backward: this rank's value and how many ranks' are not finite."""

    step: int  # the optimiser step it belongs to (1-based)
    value: float
    non_finite_ranks: int
    logs: dict[str, float]


class StageLoop:
    """Runs one stage from step ``start`` to its end, calling the hooks after every step and at the end."""

    def __init__(
        self, runner: Runner, state: StageState, trained: nn.Module, batches: Iterator[Any], hooks: Sequence[StepHook]
    ) -> None:
        self.runner, self.state, self.trained, self.batches, self.hooks = runner, state, trained, batches, hooks
        self.metrics: dict[str, float] = {}  # the last evaluation's
        self.metrics_step: int | None = None  # the step those metrics were measured at

    @property
    def stage(self) -> StageRecipe:
        return self.state.stage

    def run(self, start: int) -> dict[str, float]:
        """Train steps ``start..total``; returns the final evaluation's metrics."""
        self.trained.train()
        try:
            for hook in self.hooks:
                hook.before_stage(self, start)
            for step in range(start, self.state.total):
                result = self.run_step(step)
                for hook in self.hooks:
                    hook.after_step(self, result)
            for hook in self.hooks:
                hook.after_stage(self)
        finally:
            for hook in self.hooks:
                hook.close()
        return self.metrics

    def run_step(self, step: int) -> StepResult:
        """One optimiser step (``step`` 0-based): the scheduled learning rate, the micro-batches' gradients,
        clipping and the update."""
        stage, state, precision = self.stage, self.state, self.runner.precision
        lr = set_lr(
            state.optimizer, stage.optimizer.lr, lr_factor(step, stage.schedule, state.steps_per_epoch, state.total)
        )
        state.optimizer.zero_grad(set_to_none=True)
        loss, logs = self._accumulate_gradients(step + 1)
        if stage.clip_grad_norm is not None:
            precision.unscale(state.optimizer)
            nn.utils.clip_grad_norm_(state.params, stage.clip_grad_norm)
        precision.step(state.optimizer)
        return StepResult(step + 1, loss, lr, logs, stage.batch_size * stage.accumulate)

    def _accumulate_gradients(self, step: int) -> tuple[float, dict[str, float]]:
        """Forward and backward ``stage.accumulate`` micro-batches, each loss divided by their number, so the
        gradients are those of one batch of them all where each loss is a mean over equally sized samples.
        Every hook sees each micro-batch's loss before its backward (the divergence stop). DDP all-reduces the
        gradients once, at the last micro-batch. Returns the mean loss over micro-batches and ranks, and the
        mean of each logged value."""
        ctx, precision, micro = self.runner.ctx, self.runner.precision, self.stage.accumulate
        loss_sum, logs_sum = 0.0, dict[str, float]()
        for part in range(micro):
            batch = next(self.batches).to(ctx.device, non_blocking=True)
            last = part == micro - 1
            with nullcontext() if last or not ctx.distributed else self.trained.no_sync():
                with precision.autocast():
                    loss, logs = self.trained(batch)
                flags = all_reduce_sum(
                    torch.tensor(
                        [float(loss.detach()), float(not torch.isfinite(loss))], dtype=torch.float64, device=ctx.device
                    )
                )
                forward = ForwardLoss(step, float(loss.detach()), int(flags[1]), logs)
                for hook in self.hooks:
                    hook.after_forward(self, forward)
                precision.backward(loss / micro)
            loss_sum += float(flags[0])
            for key, value in logs.items():
                logs_sum[key] = logs_sum.get(key, 0.0) + value / micro
        return loss_sum / (ctx.world_size * micro), logs_sum

    # --- what hooks call -----------------------------------------------------------------------------

    def save(self, step: int) -> Path:
        """A step checkpoint from rank 0 (every rank takes part in gathering the RNG states); also ``best`` when
        these weights were evaluated at this step and scored the stage's best."""
        self.check_weights(step)
        runner, state = self.runner, self.state
        path = state.folder.step_path(step)
        rng = self._rng_states()
        def write() -> None:
            best = self.metrics_step == step and state.is_best(self.metrics)  # scored weights only
            meta = {
                **runner.provenance,
                "stage": state.stage.name,
                "stage_index": state.index,
                "step": step,
                "total_steps": state.total,
                "world_size": runner.ctx.world_size,
                "metrics": self.metrics,
                "best_score": state.best,
                "grad_scaler": runner.precision.state_dict(),
                "camera": runner.camera,
                "saved_at": time.strftime("%Y-%m-%dT%H:%M:%S"),
            }
            save_checkpoint(path, runner.model.state_dict(), meta, state.optimizer.state_dict(), rng)
            state.folder.prune()
            if best:
                state.folder.copy_to(path, state.folder.best_path)

        on_main_rank(runner.ctx, write)  # a full disk on rank 0 stops every rank, not only rank 0
        barrier()
        return path

    def evaluate(self, step: int) -> None:
        """Evaluate on the stage's validation windows (all ranks; nothing without them), keep the metrics and
        hand the result to every hook's ``after_evaluation`` on rank 0."""
        state, runner, stage = self.state, self.runner, self.stage
        if not state.val_ids:
            return
        self.check_weights(step)
        ctx = runner.ctx
        loader = eval_batches(
            state.source, state.val_ids, stage.batch_size, ctx.world_size, ctx.rank, stage.num_workers
        )
        semantic = stage.mode == "finetune"
        depth_range = field_depth_range(runner.model)
        if state.priors is None:  # fitted once per stage, on every rank alike (no training randomness drawn)
            state.priors = fit_priors(state.source, stage, has_geometry(runner.model), semantic, depth_range)
        result = evaluate(  # seeds and restores its own randomness: training continues as if not evaluated
            runner.model,
            list(state.pretexts),
            evaluation_progress(loader, stage.name, runner.show_progress),
            ctx.device,
            runner.precision,
            semantic=semantic,
            keep_pictures=ctx.is_main,
            depth_range=depth_range,
            priors=state.priors,
            loss_weights=dict(stage.loss_weights) if stage.mode == "pretrain" else None,
            ceilings=not state.ceilings,
        )
        if not state.ceilings:  # the same windows and grid every time: scored once per stage
            state.ceilings = {k: v for k, v in result.priors.items() if k.startswith(CEILING_PREFIX)}
        self.metrics, self.metrics_step = result.metrics, step

        def report() -> None:
            if stage.mode == "pretrain" and step == state.total:
                state.probes = self._probe()
            for hook in self.hooks:
                hook.after_evaluation(self, step, result)

        on_main_rank(ctx, report)  # tables, pictures, plugin hooks: their failure stops every rank

    def diverged(self, step: int, problem: str, record: dict[str, Any]) -> None:
        """Stop at ``step`` (1-based) with ``problem``, logging ``record``: the last good checkpoint stays."""
        state = self.state
        last = state.folder.latest()
        self.runner.log.write({"stage": state.stage.name, "step": step, "event": "diverged", **record})
        keep = f"the last good checkpoint is {last}" if last is not None else "no checkpoint had been written yet"
        raise TrainingDiverged(
            f"stage '{state.stage.name}', step {step}: {problem}; {keep}. Lower the learning rate, set "
            "clip_grad_norm, or use fp32."
        )

    def check_weights(self, step: int) -> None:
        """Weights an update made non-finite (e.g. a learning rate far too large) are neither evaluated nor saved."""
        model = self.runner.model
        broken = [name for name, param in model.named_parameters() if not bool(torch.isfinite(param).all())]
        if broken:
            problem = f"the update made {len(broken)} weight tensors not finite ({', '.join(broken[:3])}, ...)"
            self.diverged(step, problem, {"non_finite_weights": broken})

    def _probe(self) -> dict[str, dict[str, float]]:
        """The linear FV probe's rows (``letsmap.engine.probe``) after pretraining, where the data has FV
        classes and the model a pathway to probe; this model against an untrained one of the same seed."""
        runner, state = self.runner, self.state
        stage, source, model = state.stage, state.source, runner.model
        if not hasattr(model, "pathway_features") or source.window(state.val_ids[0]).fv_semantics is None:
            return {}
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(runner.recipe.seed)
            untrained = runner.builders.build_model(runner.recipe.model, runner.registry).to(runner.ctx.device)
        train_ids = spread(source.ids(stage.train_split), MAX_PROBE_WINDOWS)

        def batches(ids: list[str]) -> Callable[[], Any]:
            return lambda: eval_batches(source, ids, stage.batch_size, 1, 0, stage.num_workers)

        models = {"this model": model, "untrained": untrained}
        return probe_rows(models, batches(train_ids), batches(state.val_ids), runner.ctx.device)

    def _rng_states(self) -> dict[str, Tensor]:
        """Every rank's generator states, gathered to all ranks, keyed ``<rank>/<generator>``."""
        mine = {k: v.cpu() for k, v in capture_rng().items()}
        gathered: list[Any] = [mine]
        if self.runner.ctx.distributed:
            gathered = [None] * self.runner.ctx.world_size
            dist.all_gather_object(gathered, mine)
        return {f"{rank}/{k}": v for rank, states in enumerate(gathered) for k, v in states.items()}
