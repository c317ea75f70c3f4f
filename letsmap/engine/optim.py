"""Optimisers (SGD as the paper, AdamW) and learning-rate schedules as pure functions of the step.

A schedule depends on the step alone, so resuming needs nothing but the step counter.
Milestones are in epochs (fractions allowed) and converted with the stage's steps per epoch.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import torch
from torch import nn

from letsmap.recipe import OptimizerConfig, ScheduleConfig


def build_optimizer(params: Iterable[nn.Parameter], cfg: OptimizerConfig) -> torch.optim.Optimizer:
    """SGD with momentum and weight decay (paper: 0.9, 1e-4) or AdamW.

    Both update all tensors at once (``foreach``), on a CPU too, where torch's default is one tensor at a
    time: the same arithmetic per element, half the optimiser time on the quickstart's 120 tensors.
    """
    params = list(params)
    if not params:
        raise ValueError("no parameter is trainable in this stage: check the stage's 'trainable' prefixes")
    if cfg.name == "sgd":
        return torch.optim.SGD(params, lr=cfg.lr, momentum=cfg.momentum, weight_decay=cfg.weight_decay, foreach=True)
    return torch.optim.AdamW(params, lr=cfg.lr, betas=cfg.betas, weight_decay=cfg.weight_decay, foreach=True)


def lr_factor(step: int, cfg: ScheduleConfig, steps_per_epoch: int, total_steps: int) -> float:
    """Multiplier of the base LR for optimiser step ``step`` (0-based) of a stage."""
    if step < cfg.warmup_steps:
        return (step + 1) / cfg.warmup_steps
    if cfg.name == "constant":
        return 1.0
    if cfg.name == "multistep":
        factor = 1.0
        for milestone, gamma in zip(cfg.milestones, cfg.factors, strict=True):
            if step >= round(milestone * steps_per_epoch):
                factor = factor * gamma if cfg.factor_mode == "compound" else gamma
        return factor
    span = max(total_steps - cfg.warmup_steps, 1)
    progress = min((step - cfg.warmup_steps) / span, 1.0)
    return cfg.min_lr_ratio + (1.0 - cfg.min_lr_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


def set_lr(optimizer: torch.optim.Optimizer, base_lr: float, factor: float) -> float:
    """Set every group's LR to ``base_lr * factor``; returns that LR."""
    lr = base_lr * factor
    for group in optimizer.param_groups:
        group["lr"] = lr
    return lr
