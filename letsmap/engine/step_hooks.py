"""The training loop's concerns, one small class each, in the style of detectron2's ``HookBase``.

``StageLoop`` (``letsmap.engine.stage_loop``) calls every hook of ``stage_hooks``, in list order, at each
event: ``before_stage``; ``after_forward`` for each micro-batch's loss, before its backward; ``after_step``
after each optimiser step; ``after_evaluation`` on rank 0 with each evaluation's result; ``after_stage``
at the end; ``close`` always, also when the stage stops with an error. The order is part of the
behaviour: a step is logged before it is evaluated, evaluated before a stop request saves it, and the
final evaluation's metrics go into the final checkpoint.
"""

from __future__ import annotations

import time
import warnings
from typing import TYPE_CHECKING

from letsmap.data.formats.errors import DataFormatError
from letsmap.engine.distributed import any_rank, barrier
from letsmap.engine.evaluation import EvalResult
from letsmap.engine.metrics import write_tables
from letsmap.engine.pictures import draw_evaluation_pictures, drawn_bev_predictions, write_pictures
from letsmap.engine.progress import StageProgress
from letsmap.engine.stage_loop import ForwardLoss, RunInterrupted, StepResult

if TYPE_CHECKING:
    from letsmap.engine.runner import RunControls, Runner
    from letsmap.engine.stage_loop import StageLoop


class StepHook:
    """A concern of the training loop; every event is a no-op unless a hook overrides it."""

    def before_stage(self, loop: StageLoop, start: int) -> None:
        """The stage starts (or resumes) at optimiser step ``start`` (0-based)."""

    def after_forward(self, loop: StageLoop, forward: ForwardLoss) -> None:
        """A micro-batch's loss is known, before its backward (raise to stop before the update)."""

    def after_step(self, loop: StageLoop, result: StepResult) -> None:
        """An optimiser step is done."""

    def after_evaluation(self, loop: StageLoop, step: int, result: EvalResult) -> None:
        """An evaluation at ``step`` is done (rank 0 only)."""

    def after_stage(self, loop: StageLoop) -> None:
        """The last step is done."""

    def close(self) -> None:
        """The stage ends, normally or with an error."""


class DivergenceStop(StepHook):
    """A non-finite loss on any rank stops the run before the update: the last checkpoint stays good."""

    def after_forward(self, loop: StageLoop, forward: ForwardLoss) -> None:
        if forward.non_finite_ranks > 0:
            problem = (
                f"the loss is not finite ({forward.value}; per-task losses {forward.logs}): stopped before the update"
            )
            loop.diverged(forward.step, problem, {"loss": forward.value, **forward.logs})


class Controls(StepHook):
    """The ``RunControls.on_step`` callback, after every step (tests and embedding applications steer with it)."""

    def __init__(self, controls: RunControls) -> None:
        self.controls = controls

    def after_step(self, loop: StageLoop, result: StepResult) -> None:
        if self.controls.on_step is not None:
            self.controls.on_step(loop.stage.name, result.step)


class ProgressBar(StepHook):
    """The stage's progress bar: loss, learning rate, throughput, ETA (rank 0, when progress is shown)."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self.bar: StageProgress | None = None

    def before_stage(self, loop: StageLoop, start: int) -> None:
        self.bar = StageProgress(loop.stage.name, loop.state.total, start, self.enabled).__enter__()

    def after_step(self, loop: StageLoop, result: StepResult) -> None:
        assert self.bar is not None
        self.bar.advance(result.loss, result.lr, result.samples)

    def after_stage(self, loop: StageLoop) -> None:
        self.close()  # before the final evaluation's own progress bar

    def close(self) -> None:
        if self.bar is not None:
            self.bar.__exit__(None, None, None)
            self.bar = None


class TrainingLog(StepHook):
    """A ``metrics.jsonl`` row every ``log_every`` steps and at the last: losses, learning rate, throughput."""

    def __init__(self, runner: Runner) -> None:
        self.runner = runner
        self.since, self.samples = time.perf_counter(), 0

    def before_stage(self, loop: StageLoop, start: int) -> None:
        self.since, self.samples = time.perf_counter(), 0

    def after_step(self, loop: StageLoop, result: StepResult) -> None:
        stage = loop.stage
        self.samples += result.samples
        if result.step % stage.log_every and result.step != loop.state.total:
            return
        now = time.perf_counter()
        speed = self.samples / max(now - self.since, 1e-9)  # since the last row
        self.since, self.samples = now, 0
        per_rank = stage.batch_size // self.runner.ctx.world_size * stage.accumulate
        self.runner.log.write(
            {
                "stage": stage.name,
                "step": result.step,
                "loss": result.loss,
                "lr": result.lr,
                "samples_per_s": speed,
                "samples_per_rank": per_rank,
                **result.logs,
            }  # fmt: skip
        )


class Evaluation(StepHook):
    """An evaluation every ``eval_every`` steps (none at the last: the stage's end evaluates) and at the end."""

    def after_step(self, loop: StageLoop, result: StepResult) -> None:
        every = loop.stage.eval_every
        if every is not None and result.step % every == 0 and result.step != loop.state.total:
            loop.evaluate(result.step)

    def after_stage(self, loop: StageLoop) -> None:
        loop.evaluate(loop.state.total)


class EvaluationTables(StepHook):
    """Each evaluation's ``metrics.jsonl`` row and the stage's tables (``eval/<stage>.md`` / ``.json``): every
    evaluation so far beside the priors, ceilings and probe rows."""

    def __init__(self, runner: Runner) -> None:
        self.runner = runner

    def after_evaluation(self, loop: StageLoop, step: int, result: EvalResult) -> None:
        state, name = loop.state, loop.stage.name
        self.runner.log.write({"stage": name, "step": step, "event": "eval", **result.metrics})
        state.evaluations[f"{name} @ step {step}"] = result.metrics
        notes = state.priors.note() if state.priors is not None else ""
        rows = {**state.evaluations, **result.priors, **state.ceilings, **state.probes}
        write_tables(self.runner.folder.eval_dir, name, rows, notes)


class EvaluationPictures(StepHook):
    """Each evaluation's pictures (``pictures/<stage>/step_*``, and to the loggers), with the improvement map
    against the stage's previous evaluation, read back from its pictures (so also after ``--resume``)."""

    def __init__(self, runner: Runner) -> None:
        self.runner = runner

    def after_evaluation(self, loop: StageLoop, step: int, result: EvalResult) -> None:
        if result.pictures is None:
            return
        name = loop.stage.name
        prediction = result.pictures.bev_prediction  # [B, R, C] or None
        baseline = None
        if prediction is not None:
            try:
                baseline = drawn_bev_predictions(self.runner.folder, name, step, prediction.shape[1:])
            except (DataFormatError, ValueError) as error:  # a damaged picture costs the baseline, not the run
                warnings.warn(f"improvement map drawn as an error map: {error}", stacklevel=2)
        pictures = draw_evaluation_pictures(result.pictures, baseline)
        write_pictures(self.runner.folder.pictures(name, step), pictures)
        self.runner.log.pictures(name, step, pictures)


class PluginEvaluated(StepHook):
    """The plugins' ``letsmap_evaluated`` hook, with each evaluation's all-reduced metrics."""

    def __init__(self, runner: Runner) -> None:
        self.runner = runner

    def after_evaluation(self, loop: StageLoop, step: int, result: EvalResult) -> None:
        self.runner.plugins.call_hook("letsmap_evaluated", stage=loop.stage.name, step=step, metrics=result.metrics)


class StopRequest(StepHook):
    """A stop request (Ctrl-C) on any rank: the step is saved and the run stops, to be resumed; at the last
    step the stage simply finishes."""

    def __init__(self, controls: RunControls, runner: Runner) -> None:
        self.controls, self.runner = controls, runner

    def after_step(self, loop: StageLoop, result: StepResult) -> None:
        stop = any_rank(self.controls.stop.is_set(), self.runner.ctx.device)  # every rank, every step
        if stop and result.step != loop.state.total:
            path = loop.save(result.step)
            raise RunInterrupted(
                f"stopped on request in stage '{loop.stage.name}' after step {result.step}; checkpoint {path}; "
                "continue with --resume",
                path,
            )


class Checkpoints(StepHook):
    """A step checkpoint every ``checkpoint_every`` steps, and at the end the last one, copied to ``final``."""

    def __init__(self, runner: Runner) -> None:
        self.runner = runner

    def after_step(self, loop: StageLoop, result: StepResult) -> None:
        every = loop.stage.checkpoint_every
        if every is not None and result.step % every == 0 and result.step != loop.state.total:
            loop.save(result.step)

    def after_stage(self, loop: StageLoop) -> None:
        path = loop.save(loop.state.total)
        if self.runner.ctx.is_main:
            loop.state.folder.copy_to(path, loop.state.folder.final_path)
        barrier()


def stage_hooks(runner: Runner) -> list[StepHook]:
    """The hooks of one stage, in the order they are called."""
    return [
        DivergenceStop(),
        Controls(runner.controls),
        ProgressBar(runner.show_progress),
        TrainingLog(runner),
        Evaluation(),
        EvaluationTables(runner),
        EvaluationPictures(runner),
        PluginEvaluated(runner),
        StopRequest(runner.controls, runner),
        Checkpoints(runner),
    ]
