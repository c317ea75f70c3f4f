"""Using a trained checkpoint outside training: ``letsmap eval``, and the model rebuilt for inference.

Inference (``letsmap.deploy``) needs no dataset: the model is rebuilt from the recipe stored in
the checkpoint, and the camera (image size, intrinsics) is the one recorded from the training data.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import torch
from torch import nn

from letsmap.engine.batches import eval_batches, stage_source, stage_val_ids
from letsmap.engine.checkpoint import Checkpoint, CheckpointError, load_checkpoint
from letsmap.engine.distributed import pick_device
from letsmap.engine.evaluation import evaluate, field_depth_range, has_geometry
from letsmap.engine.metrics import write_tables
from letsmap.engine.pictures import write_evaluation_pictures
from letsmap.engine.precision import MixedPrecision
from letsmap.engine.preflight import check_label_extent
from letsmap.engine.priors import fit_priors
from letsmap.engine.runner import ModelBuilders, letsmap_builders, load_model_keys, prefix_match
from letsmap.plugin_manager import LoadedPlugins


def restore_model(
    recipe: Any,
    checkpoint: Checkpoint,
    plugins: LoadedPlugins,
    builders: ModelBuilders,
    device: torch.device,
    mode: str = "finetune",
) -> nn.Module:
    """Build the recipe's model and load every model key of the checkpoint into it (eval mode, in ``mode``:
    finetuning for BEV inference, a pretraining stage's mode to score its pretexts, e.g. T-MAE's masking).

    The checkpoint must cover the whole model: a key it lacks would stay randomly initialised.
    """
    model = builders.build_model(recipe.model, plugins.registry).to(device)
    missing = sorted(set(model.state_dict()) - set(load_model_keys(model, checkpoint, [])))
    if missing:
        raise CheckpointError(
            f"{checkpoint.path}: lacks {len(missing)} weights of the recipe's model (e.g. {missing[:5]}); "
            "was it written by a run of another recipe?"
        )
    if hasattr(model, "set_mode"):
        model.set_mode(mode)
    return model.eval()


def bev_head_trained(meta: dict[str, Any]) -> bool:
    """Whether the BEV head of a checkpoint was trained: some stage up to the one that wrote it finetuned,
    named the head in ``trainable``, or took weights from a checkpoint file (which may hold a trained head).

    A checkpoint without a recorded recipe gives no answer and counts as trained.
    """
    recipe, index = meta.get("recipe"), meta.get("stage_index")
    if not isinstance(recipe, dict) or not isinstance(index, int):
        return True
    names = [stage.get("name") for stage in recipe.get("stages", [])]
    head = f"heads.{recipe.get('model', {}).get('bev_head', 'bev')}"  # the module prefix of predict_bev's head
    for stage in recipe.get("stages", [])[: index + 1]:
        trainable = stage.get("trainable") or []
        names_head = any(prefix_match(head, [p]) or prefix_match(p, [head]) for p in trainable)
        from_file = stage.get("init_from") is not None and stage["init_from"] not in names
        if stage.get("mode") == "finetune" or names_head or from_file:
            return True
    return False


def refuse_untrained_head(path: Path, meta: dict[str, Any], remedy: str) -> None:
    """CheckpointError when ``bev_head_trained`` says no: BEV maps of a random head mean nothing."""
    if not bev_head_trained(meta):
        raise CheckpointError(
            f"{path}: written by the pretraining stage '{meta.get('stage')}', so its BEV head was never trained and "
            f"its BEV maps would be a random head's; {remedy}"
        )


def evaluate_checkpoint(
    recipe: Any,
    checkpoint_path: Path,
    plugins: LoadedPlugins,
    out: Path,
    stage_name: str | None = None,
    builders: ModelBuilders | None = None,
    allow_untrained_head: bool = False,
) -> dict[str, dict[str, float]]:
    """Evaluate on the validation split of a stage (default: the last one), beside the priors fitted on its
    training truth; write JSON, Markdown, pictures. Returns the rows of the table ``{label: metrics}``.

    The mIoU of a checkpoint whose BEV head never trained (a pretraining checkpoint) would score a random
    head: refused unless ``allow_untrained_head``."""
    names = [s.name for s in recipe.stages]
    if stage_name is not None and stage_name not in names:
        raise ValueError(f"no stage '{stage_name}' in recipe '{recipe.name}': stages are {names}")
    stage = recipe.stages[names.index(stage_name) if stage_name is not None else -1]
    device = pick_device(recipe.runtime.device, 0)
    precision = MixedPrecision(recipe.runtime.precision, device)
    builders = builders or letsmap_builders()
    checkpoint = load_checkpoint(checkpoint_path, device)
    if stage.mode == "finetune" and not allow_untrained_head:
        refuse_untrained_head(checkpoint_path, checkpoint.meta, "evaluate a finetuned checkpoint, or pass "
                              "--allow-untrained-head to score its mIoU anyway")  # fmt: skip
    model = restore_model(recipe, checkpoint, plugins, builders, device, stage.mode)
    source = stage_source(plugins.registry.build("dataset", recipe.data), stage)
    check_label_extent(source, getattr(model, "grid", None))
    val_ids = stage_val_ids(source, stage)
    if not val_ids:
        raise ValueError(f"stage '{stage.name}' has no validation windows (val_split = {stage.val_split!r})")
    pretexts = [p.to(device) for p in builders.build_pretexts(list(stage.pretext), plugins.registry)]
    loader = eval_batches(source, val_ids, stage.batch_size, 1, 0, stage.num_workers)
    semantic = stage.mode == "finetune"
    depth_range = field_depth_range(model)
    priors = fit_priors(source, stage, has_geometry(model), semantic, depth_range)
    result = evaluate(
        model,
        pretexts,
        loader,
        device,
        precision,
        semantic=semantic,
        keep_pictures=True,
        depth_range=depth_range,
        priors=priors,
        loss_weights=dict(stage.loss_weights) if stage.mode == "pretrain" else None,
    )
    non_finite = sorted(name for name, value in result.metrics.items() if not math.isfinite(value))
    if non_finite:  # a table of NaN would pass for a result
        raise CheckpointError(
            f"{checkpoint_path}: evaluation gave non-finite {', '.join(non_finite)}: the weights or the data hold "
            "NaN / inf (nothing written)"
        )
    label = checkpoint_path.stem if checkpoint_path.stem not in ("final", "best") else checkpoint_path.parent.name
    rows = {f"{recipe.name} ({checkpoint_path.name})": result.metrics, **result.priors}
    write_tables(out, f"eval_{label}", rows, priors.note())
    if result.pictures is not None:
        write_evaluation_pictures(out / f"pictures_{label}", result.pictures, None)
    return rows
