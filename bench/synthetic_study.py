"""The synthetic study and the baselines' comparison: run the sweeps, then write one page.

    python bench/synthetic_study.py --run [--seeds 0 1 2] [--extra-seeds 3 4 5] [--runs runs/synthetic]
                                    [--out docs/results]

``--run`` runs, for the chosen seeds, every sweep of ``recipes/synthetic`` the page reads, in the order their
checkpoints need (a finished run is skipped while its recipe is what the sweep resolves to now, so an interrupted
study resumes): LetsMap (L3) as the quickstart has it (an encoder of the semantic pathway's own, T-MAE mask ratio 0)
at 1 / 5 / 10 / 100 %, its pretraining runs' own 1 % stage (also after 2x and 4x the pretraining steps, and after
the paper's 20 epochs for seed 0 alone), with its BEV head alone trained at 1 %, with its BEV head's other height
collapses (learned weights, a conv over each column), with a BEV head of 4 or 6 conv layers or a dilated one with
either collapse at 1 % (the dilated one also after the 4x pretraining and in L2 and L1, L1 with the mean also at 100
%), L2 (the same without T-MAE) and L1 (the same from scratch); L3 with the paper's T-MAE settings (one shared
encoder, ratio 0.75) with its own L1 and L2, from its checkpoints everything trainable (and with the photometric
loss kept), and pretrained with T-MAE training the encoder too, or at ratio 0; with the own encoder, the paper's
ratio 0.75 (also everything trainable with the photometric loss kept), 0.25 / 0.5 / 0.9 (0.5 also at 1 / 5 / 10 %
and everything trainable), pixels as the target and 16 px mask patches; SkyEye-style pretraining and finetuning,
PoBEV-style. ``--extra-seeds`` runs (and the page reads) more seeds for the arms issue 23's 1 % targets compare
(``Arm.extra``: L3 and L1 at every fraction, L2, the 4x pretraining, the BEV head variants and PoBEV at 1 %), whose
spread three seeds leave wide; the page reads each hypothesis on every finished seed and, for the targeted arms, on
``--seeds`` alone too. Without ``--run`` the page is written from the runs on disk. Each labelled cell is one
finetuning run at 1 / 5 / 10 / 100 % of the labels for the paper's 100 / 80 / 50 / 20 epochs; its score is its best
evaluation (the one that picks ``best.safetensors``), and the final one is tabulated too. The majority prior is each
seed's, on its own labelled windows; the ceilings are the validation town's. Writes ``synthetic_study.md`` (LetsMap,
its L2 and L1, the baselines), ``synthetic_study.png`` (OpenCV) and ``synthetic_tmae_study.md`` (the T-MAE settings
and finetuning variants).
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import os
import platform
import statistics
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

FRACTIONS = (0.01, 0.05, 0.1, 1.0)
CLASSES = ("road", "sidewalk", "building", "terrain", "person", "two-wheeler", "car", "truck")
SWEEPS = Path("recipes/synthetic")
RUNS = Path("runs/synthetic")  # where the sweeps' init_from paths point
PRIOR = "prior: per-cell majority class"
SEMANTIC_PROBE, UNTRAINED_SEMANTIC_PROBE = "probe: semantic pathway, this model", "probe: semantic pathway, untrained"
CEILINGS = ("ceiling: true FV classes lifted with true depth",
            "ceiling: this model's lifting, true classes and true density")  # fmt: skip


@dataclass(frozen=True)
class Arm:
    """One row of the study: its label sweep, the fractions it runs, and the pretraining sweep before it."""

    name: str
    sweep: str  # file stem in recipes/synthetic; its runs in <runs>/<sweep>
    fractions: tuple[float, ...] = FRACTIONS
    pretraining: str | None = None  # the pretraining sweep whose checkpoints the label sweep starts from
    colour: tuple[int, int, int] = (0, 0, 0)  # BGR in the plot
    folder: str | None = None  # the arm of a sweep without a fraction grid (a pretraining run's own 1 % stage)
    suffix: str = ""  # the rest of a fraction arm's folder, where the sweep's grid has a second key
    pretraining_folder: str = "base"  # the pretraining sweep's arm whose checkpoints a label sweep starts from
    extra: tuple[float, ...] = ()  # the fractions also run for --extra-seeds
    only: tuple[int, ...] | None = None  # the only seeds it runs, of those asked (an arm that costs hours a seed)

    def chosen(self, seeds: list[int]) -> list[int]:
        """The seeds of ``seeds`` this arm runs and is read on."""
        return [k for k in seeds if self.only is None or k in self.only]

    def cell_folder(self, runs: Path, fraction: float) -> Path:
        return runs / self.sweep / (self.folder or arm_folder(fraction) + self.suffix)

    @property
    def pretraining_arm(self) -> Path:
        """The pretraining sweep's arm folder (relative to the runs) its seeds start from: a stage arm's own run,
        else ``pretraining_folder``."""
        if self.pretraining is None:
            raise ValueError(f"{self.name} has no pretraining")
        own = self.sweep == self.pretraining and self.folder is not None
        return Path(self.pretraining) / (self.folder if own else self.pretraining_folder)

    def folders(self, fractions: tuple[float, ...]) -> dict[str, set[str]]:
        """Sweep -> the arm folders of it that ``fractions`` of this arm need run: its pretraining's, then its own."""
        needed = {self.pretraining: {self.pretraining_arm.name}} if self.pretraining else {}
        own = {self.folder} if self.folder else {arm_folder(f) + self.suffix for f in fractions}
        return needed | {self.sweep: needed.get(self.sweep, set()) | own}

    def pretraining_run(self, runs: Path, seed: int) -> Path:
        """The pretraining run seed ``seed`` starts from."""
        return runs / self.pretraining_arm / f"seed{seed}"


QUICKSTART_STEPS, WINDOWS_PER_STEP, TRAINING_WINDOWS = 1200, 2, 1520  # the quickstart's pretraining and world


def epochs(steps: int) -> str:
    """Pretraining steps of the quickstart's batch as epochs of its training windows, in words."""
    return f"{round(steps * WINDOWS_PER_STEP / TRAINING_WINDOWS, 1):g} epochs"


# LetsMap as the quickstart has it: the semantic pathway owns its encoder, T-MAE masks nothing (ratio 0)
L3, L3_STAGE = "LetsMap (L3)", "L3, its pretraining runs' own 1 % stage"
PAPER = "L3, the paper's T-MAE settings (one shared encoder, mask ratio 0.75)"  # the quickstart before
L3_PAPER, L3_PAPER_STAGE = PAPER, f"{PAPER}: its pretraining runs' own 1 % stage"
L3_ALL, L3_BOTH = f"{PAPER}, everything trains", f"{PAPER}, encoder pretrained by both pathways"
L3_PHOTO = f"{PAPER}, everything trains, photometric loss kept"
L3_OWN = "L3, T-MAE mask ratio 0.75 (the paper's)"
L3_OWN_STAGE = f"{L3_OWN}: its pretraining runs' own 1 % stage"
L3_OWN_PHOTO = f"{L3_OWN}, everything trains, photometric loss kept"
L3_PIXELS = "L3, T-MAE mask ratio 0.75, on pixels: its pretraining runs' own 1 % stage"
L3_R50 = "L3, T-MAE mask ratio 0.5"
L3_R50_STAGE = f"{L3_R50}: its pretraining runs' own 1 % stage"
L3_R50_PHOTO = f"{L3_R50}, everything trains, photometric loss kept"
L3_R0_SHARED_STAGE = "L3, one shared encoder (T-MAE mask ratio 0): its pretraining runs' own 1 % stage"
L3_P16_STAGE = "L3, T-MAE mask ratio 0.75, mask patch 16: its pretraining runs' own 1 % stage"
L3_R25_STAGE, L3_R90_STAGE = (f"L3, T-MAE mask ratio {r:g}: its pretraining runs' own 1 % stage"
                              for r in (0.25, 0.9))  # fmt: skip
L3_STEPS2_STAGE, L3_STEPS4_STAGE = (f"L3, pretrained {n} steps ({n // QUICKSTART_STEPS}x the quickstart's): its "
                                    "pretraining runs' own 1 % stage" for n in (2400, 4800))  # fmt: skip
L3_STEPS_PAPER_STAGE = "L3, pretrained 15200 steps (the paper's 20 epochs): its pretraining runs' own 1 % stage"
STEPS = ((L3_STEPS2_STAGE, 2400), (L3_STEPS4_STAGE, 4800), (L3_STEPS_PAPER_STAGE, 15200))  # arm, pretraining steps
# the photometric loss's inverse warp composited along the ray samples (BehindTheScenes), not from the rendered depth
L3_COLOUR_STAGE = "L3, photometric colours composited along the rays: its pretraining runs' own 1 % stage"
# mip-NeRF 360's distortion of each ray's rendering weights beside the photometric loss (the sweep's 0.01)
L3_DISTORTION_STAGE = "L3, ray weight distortion 0.01: its pretraining runs' own 1 % stage"
L3_HEAD = "LetsMap (L3), its BEV head alone trains"
L2, L1, SKYEYE, POBEV = "geometric pathway only (L2)", "no pretraining (L1)", "SkyEye-style", "PoBEV-style"
# BEV heads that see more of the map than the quickstart's two 3x3 layers (5 cells of 1 m): deeper, and dilated
L3_HEAD4, L3_HEAD6 = (f"LetsMap (L3), a BEV head of {n} conv layers (sees {1 + 2 * n} m)" for n in (4, 6))
DILATED = "a dilated BEV head (6 layers, dilations 1, 2, 4, 8, 1, 1: sees 35 m)"
L3_DILATED, L3_STEPS4_DILATED = f"LetsMap (L3), {DILATED}", f"L3, pretrained 4800 steps (4x), {DILATED}"
L2_DILATED, L1_DILATED = f"{L2}, {DILATED}", f"{L1}, {DILATED}"
CONV = "its height collapse a conv over the whole column"
L3_LEARNED, L3_CONV = "LetsMap (L3), its height collapse a mean with learned weights per height", f"{L3}, {CONV}"
L2_CONV, L1_CONV = f"{L2}, {CONV}", f"{L1}, {CONV}"
L3_DILATED_CONV, L3_STEPS4_DILATED_CONV = f"{L3_DILATED}, {CONV}", f"{L3_STEPS4_DILATED}, {CONV}"
L3_STEPS4_CONV = f"L3, pretrained 4800 steps (4x), {CONV}"
L2_DILATED_CONV, L1_DILATED_CONV = f"{L2_DILATED}, {CONV}", f"{L1_DILATED}, {CONV}"
# the BEV head also reading each column's density (the geometry the photometric loss taught), after either collapse
DENSITY = "its BEV head reading the density column too"
L3_DENSITY = f"{L3}, {DENSITY}"
L3_DENSITY_CONV, L2_DENSITY_CONV, L1_DENSITY_CONV = (f"{name}, {DENSITY}, {CONV}" for name in (L3, L2, L1))
L2_SHARED, L1_SHARED = "L2, one shared encoder", "no pretraining (L1), one shared encoder"
LOW = (0.01, 0.05, 0.1)  # the variants' fractions
ARMS = (
    Arm(L3, "labels_l3_own_ratio0", FRACTIONS, "pretrain_l3_own_mask_ratio", (0, 60, 0),
        pretraining_folder="mask_ratio=0.0", extra=FRACTIONS),
    Arm(L3_STAGE, "pretrain_l3_own_mask_ratio", (0.01,), "pretrain_l3_own_mask_ratio", (60, 130, 0),
        folder="mask_ratio=0.0", extra=(0.01,)),
    Arm(L3_HEAD, "labels_l3_own_ratio0_head", (0.01,), "pretrain_l3_own_mask_ratio", (0, 160, 110),
        pretraining_folder="mask_ratio=0.0"),
    Arm(L3_PAPER, "labels_l3", pretraining="pretrain_l3", colour=(200, 120, 30)),
    Arm(L3_PAPER_STAGE, "pretrain_l3", (0.01,), "pretrain_l3", (230, 170, 90), folder="base"),
    Arm(L3_ALL, "labels_l3_all", LOW, "pretrain_l3", (200, 200, 40)),
    Arm(L3_BOTH, "labels_l3_both", LOW, "pretrain_l3_both", (120, 60, 0)),
    Arm(L3_OWN, "labels_l3_own", LOW, "pretrain_l3_own", (0, 200, 255)),
    Arm(L3_OWN_STAGE, "pretrain_l3_own", (0.01,), "pretrain_l3_own", (120, 220, 255), folder="base"),
    Arm(L3_PIXELS, "pretrain_l3_pixels", (0.01,), "pretrain_l3_pixels", (180, 105, 255), folder="base"),
    Arm(L3_PHOTO, "labels_l3_photometric", LOW, "pretrain_l3", (0, 120, 120)),
    Arm(L3_OWN_PHOTO, "labels_l3_own_photometric", LOW, "pretrain_l3_own", (0, 0, 160)),
    Arm(L3_R50, "labels_l3_own_ratio50", LOW, "pretrain_l3_own_ratio50", (0, 140, 255)),
    Arm(L3_R50_STAGE, "pretrain_l3_own_ratio50", (0.01,), "pretrain_l3_own_ratio50", (90, 180, 255), folder="base"),
    Arm(L3_R50_PHOTO, "labels_l3_own_ratio50_photometric", (0.01,), "pretrain_l3_own_ratio50", (60, 0, 110)),
    Arm(L3_P16_STAGE, "pretrain_l3_own_patch16", (0.01,), "pretrain_l3_own_patch16", (150, 150, 255), folder="base"),
    Arm(L3_R0_SHARED_STAGE, "pretrain_l3_ratio0", (0.01,), "pretrain_l3_ratio0", (255, 200, 120), folder="base"),
    *(Arm(name, "pretrain_l3_own_mask_ratio", (0.01,), "pretrain_l3_own_mask_ratio", colour, folder=f"mask_ratio={r}")
      for name, r, colour in ((L3_R25_STAGE, 0.25, (130, 160, 230)), (L3_R90_STAGE, 0.9, (0, 90, 180)))),
    Arm(L3_STEPS2_STAGE, "pretrain_l3_own_steps", (0.01,), "pretrain_l3_own_steps", (90, 200, 90), folder="steps=2400"),
    Arm(L3_STEPS4_STAGE, "pretrain_l3_own_steps", (0.01,), "pretrain_l3_own_steps", (30, 100, 30), folder="steps=4800",
        extra=(0.01,)),
    Arm(L3_STEPS_PAPER_STAGE, "pretrain_l3_own_steps", (0.01,), "pretrain_l3_own_steps", (0, 60, 60),
        folder="steps=15200", only=(0,)),
    Arm(L3_COLOUR_STAGE, "pretrain_l3_own_render", (0.01,), "pretrain_l3_own_render", (200, 90, 200),
        folder="render=colour"),
    Arm(L3_DISTORTION_STAGE, "pretrain_l3_own_distortion", (0.01,), "pretrain_l3_own_distortion", (140, 60, 140),
        folder="distortion_weight=0.01"),
    *(Arm(name, "labels_l3_own_ratio0_head_layers", (0.01,), "pretrain_l3_own_mask_ratio", colour,
          folder=f"layers={n}", pretraining_folder="mask_ratio=0.0", extra=(0.01,))
      for name, n, colour in ((L3_HEAD4, 4, (80, 180, 160)), (L3_HEAD6, 6, (40, 130, 110)))),
    *(Arm(name, "labels_l3_own_ratio0_head_collapse", fractions, "pretrain_l3_own_mask_ratio", colour,
          suffix=f"_collapse={collapse}", pretraining_folder="mask_ratio=0.0", extra=(0.01,))
      for name, collapse, fractions, colour in ((L3_LEARNED, "learned", (0.01,), (160, 100, 60)),
                                                (L3_CONV, "conv", LOW, (120, 60, 20)))),
    *(Arm(name, "labels_l3_own_ratio0_head_dilated", (0.01,), "pretrain_l3_own_mask_ratio", colour,
          folder=f"collapse={collapse}", pretraining_folder="mask_ratio=0.0", extra=(0.01,))
      for name, collapse, colour in ((L3_DILATED, "mean", (0, 100, 200)), (L3_DILATED_CONV, "conv", (0, 70, 140)))),
    *(Arm(name, "labels_l3_own_steps_head_dilated", (0.01,), "pretrain_l3_own_steps", colour,
          folder=f"collapse={collapse}", pretraining_folder="steps=4800", extra=(0.01,))
      for name, collapse, colour in ((L3_STEPS4_DILATED, "mean", (0, 40, 120)),
                                     (L3_STEPS4_DILATED_CONV, "conv", (0, 20, 80)))),
    *(Arm(name, "labels_l3_own_ratio0_head_density", (0.01,), "pretrain_l3_own_mask_ratio", colour,
          folder=f"collapse={collapse}", pretraining_folder="mask_ratio=0.0", extra=extra)
      for name, collapse, colour, extra in ((L3_DENSITY, "mean", (200, 60, 120), ()),
                                            (L3_DENSITY_CONV, "conv", (140, 30, 80), (0.01,)))),
    Arm(L3_STEPS4_CONV, "labels_l3_own_steps_head_collapse", (0.01,), "pretrain_l3_own_steps", (10, 40, 10),
        folder="collapse=conv", pretraining_folder="steps=4800", extra=(0.01,)),
    Arm(L2, "pretrain_l2_own", (0.01,), "pretrain_l2_own", (40, 160, 40), folder="base", extra=(0.01,)),
    Arm(L2_SHARED, "labels_l2", (0.01,), "pretrain_l2", (100, 200, 100)),
    Arm(L1, "labels_scratch", colour=(60, 60, 220), extra=FRACTIONS),
    Arm(L1_SHARED, "labels_scratch_shared", colour=(140, 140, 240)),
    *(Arm(name, "labels_l2_own_head_dilated", (0.01,), "pretrain_l2_own", colour, folder=f"collapse={collapse}",
          extra=(0.01,))
      for name, collapse, colour in ((L2_DILATED, "mean", (20, 110, 20)), (L2_DILATED_CONV, "conv", (10, 70, 10)))),
    Arm(L2_CONV, "labels_l2_own_head_collapse", (0.01,), "pretrain_l2_own", (60, 140, 60), folder="base",
        extra=(0.01,)),
    Arm(L1_CONV, "labels_scratch_head_collapse", colour=(90, 90, 200), extra=(0.01, 1.0)),
    Arm(L1_DILATED, "labels_scratch_head_dilated", (0.01, 1.0), colour=(30, 30, 160), suffix="_collapse=mean",
        extra=(0.01,)),
    Arm(L1_DILATED_CONV, "labels_scratch_head_dilated", (0.01,), colour=(20, 20, 110), suffix="_collapse=conv",
        extra=(0.01,)),
    Arm(L2_DENSITY_CONV, "labels_l2_own_head_density", (0.01,), "pretrain_l2_own", (50, 150, 100),
        folder="collapse=conv", extra=(0.01,)),
    Arm(L1_DENSITY_CONV, "labels_scratch_head_density", (0.01,), colour=(90, 50, 180), suffix="_collapse=conv",
        extra=(0.01,)),
    Arm(SKYEYE, "labels_skyeye", pretraining="pretrain_skyeye", colour=(160, 40, 160)),
    Arm(POBEV, "labels_pobev", colour=(40, 140, 200), extra=(0.01,)),
)
ARM = {arm.name: arm for arm in ARMS}
# Two pages: synthetic_study.md (LetsMap, the paper's T-MAE settings, their L2 and L1, the baselines) and
# synthetic_tmae_study.md (the T-MAE settings and finetuning variants, with the first page's arms as references)
MAIN_ARMS = (L3, L3_STAGE, L3_PAPER, L2, L2_SHARED, L1, L1_SHARED, SKYEYE, POBEV)
TMAE_ARMS = tuple(arm.name for arm in ARMS if arm.name not in (SKYEYE, POBEV))
TMAE_OWN = tuple(name for name in TMAE_ARMS if name not in MAIN_ARMS)  # the arms the T-MAE page states claims of
# LetsMap and the variants checked against issue 23's targets
TARGETED = (L3, L3_STAGE, L3_HEAD, L3_PAPER, L3_OWN, L3_PHOTO, L3_OWN_PHOTO, L3_R50, L3_R50_PHOTO,
            *(name for name, _ in STEPS), L3_CONV, L3_DILATED, L3_STEPS4_DILATED, L3_DILATED_CONV,
            L3_STEPS4_DILATED_CONV, L3_STEPS4_CONV, L3_DENSITY, L3_DENSITY_CONV)
# The same pretraining checkpoint finetuned twice at 1 % on the same labelled windows (label sweep, the pretraining
# run's own stage): only the finetuning's random stream (batch order, flips) differs, so their gap is run noise
TWICE = ((L3, L3_STAGE), (L3_PAPER, L3_PAPER_STAGE), (L3_OWN, L3_OWN_STAGE), (L3_R50, L3_R50_STAGE))
# The L1 and L2 a targeted arm is checked against: the quickstart's model (own semantic encoder) from scratch and
# without T-MAE, except for the arms with one shared encoder, whose L1 and L2 have one too, and those with the
# dilated BEV head or another height collapse, whose L1 and L2 have the same BEV head
SHARED_ARMS = (L3_PAPER, L3_PHOTO)  # the targeted ones
DILATED_ARMS, CONV_ARMS = (L3_DILATED, L3_STEPS4_DILATED), (L3_DILATED_CONV, L3_STEPS4_DILATED_CONV)
MATCHED_L1 = (dict.fromkeys(SHARED_ARMS, L1_SHARED) | dict.fromkeys(DILATED_ARMS, L1_DILATED)
              | dict.fromkeys(CONV_ARMS, L1_DILATED_CONV)
              | {L3_CONV: L1_CONV, L3_STEPS4_CONV: L1_CONV, L3_DENSITY_CONV: L1_DENSITY_CONV})
MATCHED_L2 = (dict.fromkeys(SHARED_ARMS, L2_SHARED) | dict.fromkeys(DILATED_ARMS, L2_DILATED)
              | dict.fromkeys(CONV_ARMS, L2_DILATED_CONV)
              | {L3_CONV: L2_CONV, L3_STEPS4_CONV: L2_CONV, L3_DENSITY_CONV: L2_DENSITY_CONV})
# The pretraining runs' own 1 % stages of the own-encoder model with T-MAE, against L2: the same model and
# schedule without T-MAE, so L2 -> these isolates what T-MAE adds (the paper's L2 -> L3)
OWN_STAGES = (L3_STAGE, L3_OWN_STAGE, L3_R25_STAGE, L3_R50_STAGE, L3_R90_STAGE, L3_P16_STAGE, L3_PIXELS,
              L3_COLOUR_STAGE, L3_DISTORTION_STAGE)
# the paper's mask-ratio ablation (Tab. 5: KITTI-360, 1 % of the labels, DINOv2): ratio -> (arm, the paper's mIoU)
MASK_RATIOS = {"no T-MAE (L2)": (L2, 27.75), "0 % (the quickstart's)": (L3_STAGE, 27.75), "25 %": (L3_R25_STAGE, 27.87),
               "50 %": (L3_R50_STAGE, 28.22), "75 %": (L3_OWN_STAGE, 28.96), "90 %": (L3_R90_STAGE, 27.31)}  # fmt: skip
# T-MAE settings, each against the paper's (normalised pixels, 75 %, 32 px patches) with the same encoders, and the
# pretraining lengths against the quickstart's:
# (arm, its setting, the arm with the paper's setting, that setting)
TMAE_VARIANTS = ((L3_PIXELS, "on pixels", L3_OWN_STAGE, "on per-patch normalised pixels"),
                 (L3_R50_STAGE, "hiding 50 % of the mask patches", L3_OWN_STAGE, "the paper's 75 %"),
                 (L3_STAGE, "masking nothing (t1, t2 from an unmasked t0: the quickstart)", L3_OWN_STAGE,
                  "the paper's 75 %"),
                 (L3_R0_SHARED_STAGE, "masking nothing, one shared encoder", L3_PAPER_STAGE, "the paper's 75 %"),
                 (L3_P16_STAGE, "with 16 px mask patches", L3_OWN_STAGE, "with 32 px ones"),
                 *((name, f"and the photometric loss for {n} steps ({epochs(n)})", L3_STAGE,
                    f"for the quickstart's {QUICKSTART_STEPS} steps ({epochs(QUICKSTART_STEPS)})")
                   for name, n in STEPS))  # fmt: skip


def arm_folder(fraction: float) -> str:
    return f"fraction={fraction}"


def run_study(runs: Path, seeds: list[int], extra_seeds: list[int]) -> None:
    """Every arm's sweeps for ``seeds``, and the ``extra`` fractions' for ``extra_seeds``."""
    for asked, fractions in ((seeds, {arm: arm.fractions for arm in ARMS}),
                             (extra_seeds, {arm: arm.extra for arm in ARMS if arm.extra})):  # fmt: skip
        groups: dict[tuple[int, ...], dict[Arm, tuple[float, ...]]] = {}  # Arm.only: the arms of fewer seeds
        for arm, chosen in fractions.items():
            groups.setdefault(tuple(arm.chosen(asked)), {})[arm] = chosen
        for subset, group in groups.items():
            if subset:
                run_sweeps(runs, list(subset), group)


def run_sweeps(runs: Path, seeds: list[int], fractions: dict[Arm, tuple[float, ...]]) -> None:
    """The sweep arms that the arms' ``fractions`` need, for ``seeds``; pretraining before the label sweeps that
    start from it. A sweep without a grid has the one folder ``base``, run whole."""
    needed: dict[str, set[str]] = {arm.pretraining: set() for arm in fractions if arm.pretraining}  # run first
    for arm, chosen in fractions.items():
        for sweep, folders in arm.folders(chosen).items():
            needed.setdefault(sweep, set()).update(folders)
    letsmap = str(Path(sys.executable).with_name("letsmap"))  # the CLI installed beside this Python
    for sweep, folders in needed.items():
        command = [letsmap, "experiment", "run", str(SWEEPS / f"{sweep}.sweep.toml"), "--out", str(runs / sweep),
                   *[f"--seed={k}" for k in seeds], *[f"--arm={f}" for f in sorted(folders) if f != "base"]]
        print("$", " ".join(command), flush=True)
        subprocess.run(command, check=True)


# --- reading the runs -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Cell:
    """The finished seed runs of one arm at one fraction."""

    seeds: list[int]
    evaluations: list[list[tuple[int, dict[str, float]]]]  # per seed: (step, metrics) of the model, in step order
    references: list[dict[str, dict[str, float]]]  # per seed: prior and ceiling rows
    seconds: list[float]  # per seed: wall time of the run, from its training log

    @property
    def best(self) -> list[dict[str, float]]:
        """Per seed: the evaluation with the highest mIoU (the one ``best.safetensors`` holds)."""
        return [max((metrics for _, metrics in rows), key=lambda m: m["miou"]) for rows in self.evaluations]

    @property
    def final(self) -> list[dict[str, float]]:
        return [rows[-1][1] for rows in self.evaluations]

    @property
    def curves(self) -> list[list[tuple[int, float]]]:
        """Per seed: (step, mIoU) of every evaluation."""
        return [[(step, metrics["miou"]) for step, metrics in rows] for rows in self.evaluations]

    def values(self, key: str, which: str = "best") -> list[float]:
        rows = self.best if which == "best" else self.final
        return [row[key] for row in rows if key in row]

    def only(self, seeds: list[int]) -> Cell:
        """The runs of ``seeds`` alone."""
        keep = [i for i, k in enumerate(self.seeds) if k in seeds]
        return Cell(*([column[i] for i in keep] for column in (self.seeds, self.evaluations, self.references,
                                                                 self.seconds)))  # fmt: skip

    def reference(self, label: str, key: str = "miou") -> list[float]:
        return [rows[label][key] for rows in self.references if label in rows and key in rows[label]]


def model_rows(evaluations: dict[str, dict[str, float]], stage: str) -> list[tuple[int, dict[str, float]]]:
    """(step, metrics) of the stage's evaluations of the model, in step order."""
    rows = [(int(label.rsplit(" ", 1)[-1]), metrics) for label, metrics in evaluations.items()
            if label.startswith(f"{stage} @ step ")]  # fmt: skip
    return sorted(rows, key=lambda row: row[0])


def wall_seconds(run: Path) -> float:
    times = [json.loads(line)["time"] for line in (run / "metrics.jsonl").read_text().splitlines() if '"time"' in line]
    return times[-1] - times[0] if len(times) > 1 else math.nan


def read_cell(folder: Path, seeds: list[int]) -> Cell:
    """The runs of ``folder/seed<k>`` that finished (``result.json``), read from their ``eval/finetune.json``."""
    done = [k for k in seeds if (folder / f"seed{k}" / "result.json").is_file()]
    rows, references = [], []
    for k in done:
        evaluations = json.loads((folder / f"seed{k}" / "eval" / "finetune.json").read_text())
        rows.append(model_rows(evaluations, "finetune"))
        references.append({label: m for label, m in evaluations.items() if label.startswith(("prior: ", "ceiling: "))})
    return Cell(done, rows, references, [wall_seconds(folder / f"seed{k}") for k in done])


@functools.cache  # the depth, probe and verdict sections all read the same runs
def pretraining_eval(run: Path) -> dict[str, dict[str, float]]:
    """The pretraining stage's last evaluation of the model and its priors / probes (empty if absent)."""
    path = run / "eval" / "pretrain.json"
    if not path.is_file():
        return {}
    evaluations = json.loads(path.read_text())
    rows = model_rows(evaluations, "pretrain")
    return {"model": rows[-1][1], **{k: v for k, v in evaluations.items() if " @ step " not in k}} if rows else {}


def pretraining_evals(runs: Path, name: str, seeds: list[int]) -> dict[int, dict[str, dict[str, float]]]:
    """Per seed, ``pretraining_eval`` of the pretraining run arm ``name`` starts from (seeds without one left out)."""
    arm = ARM[name]
    evaluations = ({k: pretraining_eval(arm.pretraining_run(runs, k)) for k in arm.chosen(seeds)}
                   if arm.pretraining else {})  # fmt: skip
    return {k: e for k, e in evaluations.items() if e}


# --- numbers to text ------------------------------------------------------------------------------


def mean_std(values: list[float]) -> tuple[float, float]:
    if not values:
        return math.nan, math.nan
    return statistics.fmean(values), statistics.stdev(values) if len(values) > 1 else 0.0


def cell(values: list[float], scale: float = 100.0, digits: int = 2, count: bool = False) -> str:
    """``mean ± std`` (and ``(n=...)`` if asked), or ``n/a`` where no run finished."""
    if not values:
        return "n/a"
    mean, std = mean_std([v * scale for v in values])
    return f"{mean:.{digits}f} ± {std:.{digits}f}" + (f" (n={len(values)})" if count else "")


def table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|---|" + ":-:|" * (len(header) - 1),
            *["| " + " | ".join(row) + " |" for row in rows]]  # fmt: skip


# --- the tables -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrainedCeiling:
    """One row of bench/trained_ceiling.py's page: a BEV head trained from perfect inputs on each seed's labels."""

    design: str
    density: str
    fraction: float
    best: tuple[dict[str, float], ...]  # per seed, the best evaluation

    @property
    def label(self) -> str:
        return f"ceiling: the BEV head ({self.design}) trained on these labels, true classes, {self.density} density"


def read_trained_ceilings(path: Path) -> list[TrainedCeiling]:
    """The rows of ``path`` (trained_ceiling.json), none where bench/trained_ceiling.py has not written it."""
    if not path.is_file():
        return []
    rows = json.loads(path.read_text())["rows"]
    return [TrainedCeiling(r["design"], r["density"], r["fraction"], tuple(r["best"])) for r in rows]


def fractions_table(cells: dict[str, dict[float, Cell]], key: str = "miou",
                    trained: Sequence[TrainedCeiling] = ()) -> list[str]:
    """``key`` (of the best evaluation: mIoU, or over the visible cells) per arm and fraction, the prior and the
    ceilings beside on the same cells (the trained ones at the fractions they ran)."""
    header = ["", *[f"{100 * f:g} %" for f in FRACTIONS]]
    rows = [[name, *[cell(cells[name][f].values(key), count=True) if f in cells[name] else "-" for f in FRACTIONS]]
            for name in cells]  # fmt: skip
    reference = cells[L1]
    rows.append([PRIOR + " (each seed's labelled windows)",
                 *[cell(reference[f].reference(PRIOR, key), count=True) for f in FRACTIONS]])
    rows += [[label, *[cell(reference[f].reference(label, key)) for f in FRACTIONS]] for label in CEILINGS]
    rows += [[row.label, *[cell([b[key] for b in row.best], count=True) if f == row.fraction else "-"
                           for f in FRACTIONS]] for row in trained]  # fmt: skip
    return table(header, rows)


def trained_lines(cells: dict[str, dict[float, Cell]], trained: list[TrainedCeiling]) -> list[str]:
    """What the trained ceilings say of issue 23's 80 % target at 1 %: each row against L1 at 100 %."""
    if not trained:
        return ["No trained ceiling: `bench/trained_ceiling.py` (see its docstring) has not written "
                "trained_ceiling.json beside this page."]
    full = means(cells[L1][1.0])[0]
    lines = [f"The trained ceilings ([trained_ceiling.md](trained_ceiling.md), `bench/trained_ceiling.py`) train "
             "the BEV head on the same labelled windows from perfect semantics: camera 0's true FV classes lifted "
             "through this model's grid, weighted by the true density or by a pretraining checkpoint's. Against "
             f"{L1} at 100 % ({full:.2f}, 80 % = {0.8 * full:.2f}; every row is on trained_ceiling.md):", ""]
    for row in trained:
        if row.fraction < 1:
            m = 100 * mean_std([b["miou"] for b in row.best])[0]
            lines.append(f"- {row.label}, {100 * row.fraction:g} %: {m:.2f} (n={len(row.best)}) = {m / full:.0%}")
    return lines


def arms_table(cells: dict[str, dict[float, Cell]], runs: Path) -> list[str]:
    """What each arm is, read from its first finished run's recipe.json: the differences its rows come from."""
    rows = []
    for arm in (arm for arm in ARMS if arm.name in cells):
        done = next(((f, c.seeds[0]) for f, c in cells[arm.name].items() if c.seeds), None)
        if done is None:
            rows.append([arm.name, f"`{arm.sweep}`", "no finished run", "", "", "", "", ""])
            continue
        fraction, seed = done
        recipe = json.loads((arm.cell_folder(runs, fraction) / f"seed{seed}" / "recipe.json").read_text())
        stage, model = recipe["stages"][-1], recipe["model"]
        start = stage.get("init_from")
        start = "its own pretraining stage" if start == "pretrain" else (f"`{start}`" if start else "random weights")
        trains = ", ".join(stage["trainable"]) if stage.get("trainable") is not None else "everything"
        weights = stage.get("loss_weights") or {}
        losses = ", ".join(p["kind"] + (f" x{weights[p['kind']]:g}" if p["kind"] in weights else "")
                           for p in stage["pretext"])  # fmt: skip
        pretraining = "-"
        if arm.pretraining is not None:  # what trained the encoder there (the finetuning recipe has the default)
            pretrained = json.loads((arm.pretraining_run(runs, seed) / "recipe.json").read_text())
            pretraining = f"`{arm.pretraining}`: {pretrained['model']['pretrain_encoder_gradient']}"
            if pretrained["model"].get("pathway_encoders") == "per_pathway":
                pretraining += f"; the semantic pathway's own encoder: {tmae_setting(pretrained) or 'untrained'}"
        rows.append([arm.name, f"`{arm.sweep}`", pretraining, start.replace(f"seed{seed}", "seed{k}"), trains,
                     losses, model["lifting"]["kind"], model["backbone"]["kind"]])  # fmt: skip
    header = ["arm", "sweep", "pretraining: encoder learns from", "finetuning starts from", "trains in finetuning",
              "finetuning losses", "lifting", "backbone"]  # fmt: skip
    return table(header, rows)


def tmae_setting(recipe: dict) -> str | None:
    """T-MAE's settings in a pretraining recipe (None without T-MAE)."""
    tmae = next((p for p in recipe["stages"][0]["pretext"] if p["kind"] == "tmae"), None)
    if tmae is None:
        return None
    target = tmae.get("target", "patch_normalised")  # runs from before the field existed had only that target
    return f"T-MAE ({target}, mask ratio {tmae['mask_ratio']:g}, patch {tmae['mask_patch']})"


def final_table(cells: dict[str, dict[float, Cell]]) -> list[str]:
    """mIoU of the last evaluation, and the wall time of a run."""
    header = ["", *[f"{100 * f:g} % final" for f in FRACTIONS], *[f"{100 * f:g} % minutes" for f in FRACTIONS]]
    rows = []
    for name, by_fraction in cells.items():
        finals = [cell(by_fraction[f].values("miou", "final")) if f in by_fraction else "-" for f in FRACTIONS]
        minutes = [cell(by_fraction[f].seconds, 1 / 60, 1) if f in by_fraction else "-" for f in FRACTIONS]
        rows.append([name, *finals, *minutes])
    return table(header, rows)


def visible_share(cells: dict[str, dict[float, Cell]]) -> list[str]:
    """LetsMap at 1 % against L1 at 100 % on all scored cells and on the visible ones (a reading, not a target)."""
    if not (cells[L3][0.01].seeds and cells[L1][1.0].seeds):
        return []
    shares = []
    for key, where in (("miou", "all scored cells"), ("bev/visible_miou", "the visible cells")):
        m3, m1 = (mean_std(c.values(key))[0] for c in (cells[L3][0.01], cells[L1][1.0]))
        shares.append(f"{100 * m3:.2f} / {100 * m1:.2f} = {m3 / m1:.0%} on {where}")
    return [f"{L3} at 1 % against {L1} at 100 %: " + "; ".join(shares) + "."]


def classes_table(cells: dict[str, dict[float, Cell]], fraction: float) -> list[str]:
    header = ["", "mIoU", *CLASSES, "mIoU visible"]
    rows = [[name, cell(c.values("miou")), *[cell(c.values(f"iou/{k}")) for k in CLASSES],
             cell(c.values("bev/visible_miou"))]
            for name, by_fraction in cells.items() if (c := by_fraction.get(fraction)) is not None]  # fmt: skip
    reference = cells[L1][fraction]
    for label in (PRIOR, *CEILINGS):
        per_class = [cell(reference.reference(label, f"iou/{k}")) for k in CLASSES]
        rows.append([label, cell(reference.reference(label)), *per_class,
                     cell(reference.reference(label, "bev/visible_miou"))])  # fmt: skip
    return table(header, rows)


def depth_table(cells: dict[str, dict[float, Cell]], runs: Path) -> list[str]:
    """Depth AbsRel after pretraining and after finetuning at each fraction (the per-row prior beside), both on the
    seeds the arm finished."""
    header = ["", "after pretraining", *[f"after finetuning, {100 * f:g} %" for f in FRACTIONS]]
    rows = []
    for arm in ARMS:
        if arm.name not in cells:
            continue
        pre = pretraining_evals(runs, arm.name, sorted(seeds_of(cells, arm.name))).values()
        before = cell([p["model"]["depth/abs_rel"] for p in pre if "depth/abs_rel" in p["model"]], 1.0, 3)
        after = [cell(cells[arm.name][f].values("depth/abs_rel", "final"), 1.0, 3) if f in cells[arm.name] else "-"
                 for f in FRACTIONS]  # fmt: skip
        rows.append([arm.name, before if arm.pretraining else "- (no pretraining)", *after])
    prior = cells[L1][FRACTIONS[0]].reference("prior: per-row median depth", "depth/abs_rel")
    rows.append(["prior: per-row median depth", cell(prior, 1.0, 3), *["" for _ in FRACTIONS]])
    return table(header, rows)


def probed_pretrainings() -> dict[Path, str]:
    """Each pretraining (a sweep's arm folder) with a probe, once, under the first arm that reads it (SkyEye's has
    no probe)."""
    first: dict[Path, str] = {}
    for arm in ARMS:
        if arm.pretraining is not None and arm.name != SKYEYE:
            first.setdefault(arm.pretraining_arm, arm.name)
    return first


def semantic_probes(runs: Path, name: str, seeds: list[int]) -> dict[int, float]:
    """Per seed, the FV probe's mIoU on the semantic pathway after the pretraining arm ``name`` starts from."""
    return {k: e[SEMANTIC_PROBE]["probe/fv_miou"] for k, e in pretraining_evals(runs, name, seeds).items()
            if SEMANTIC_PROBE in e}  # fmt: skip


def probe_table(runs: Path, seeds: list[int], own: tuple[str, ...]) -> list[str]:
    """Front-view linear probes after the pretrainings ``own`` arms read first (each run's untrained twin beside)."""
    labels = (SEMANTIC_PROBE, UNTRAINED_SEMANTIC_PROBE, "probe: geometric pathway, this model",
              "probe: geometric pathway, untrained", "prior: per-pixel majority FV class")  # fmt: skip
    rows = []
    for name in (name for name in probed_pretrainings().values() if name in own):
        evaluations = pretraining_evals(runs, name, seeds).values()
        rows.append([name, *[cell([e[label]["probe/fv_miou"] for e in evaluations if label in e])
                             for label in labels]])  # fmt: skip
    return table(["pretraining", *labels], rows)


def mask_ratio_table(cells: dict[str, dict[float, Cell]], runs: Path, seeds: list[int]) -> list[str]:
    """The paper's mask-ratio ablation on this world: the own-encoder quickstart's 1 % stage per T-MAE mask ratio
    (and without T-MAE), the semantic probe after its pretraining, and the paper's number beside; on the seeds
    every row ran."""
    rows, cells = [], common_seeds(cells, tuple(name for name, _ in MASK_RATIOS.values()))  # one set of label sets
    for ratio, (name, paper) in MASK_RATIOS.items():  # ratio: the row's label
        c = cells[name][0.01]
        per_seed = ", ".join(f"{k}: {100 * v:.2f}" for k, v in zip(c.seeds, c.values("miou"), strict=True))
        probes = [v for k, v in semantic_probes(runs, name, seeds).items() if k in c.seeds]
        rows.append([ratio, cell(c.values("miou"), count=True), per_seed or "-", cell(probes),
                     f"{paper:.2f}"])  # fmt: skip
    return table(["T-MAE mask ratio", "1 % mIoU", "per seed", "semantic probe (FV mIoU)",
                  "the paper (KITTI-360, 1 %)"], rows)  # fmt: skip


def noise_table(cells: dict[str, dict[float, Cell]], own: tuple[str, ...]) -> list[str]:
    """``TWICE`` (the pairs whose stage arm is in ``own``): per seed, the gap between two finetunings of one
    checkpoint on one label set, and the std of one run that the gaps imply (the RMS gap over sqrt 2)."""
    rows, gaps = [], []
    for sweep_arm, stage_arm in ((a, b) for a, b in TWICE if b in own):
        pair = differences(cells[sweep_arm][0.01], cells[stage_arm][0.01])
        gaps += pair.values()
        rows.append([sweep_arm, stage_arm, ", ".join(f"seed {k} {g:+.2f}" for k, g in pair.items()) or "-"])
    if gaps:
        noise = math.sqrt(statistics.fmean([g * g for g in gaps]) / 2)
        rows.append(["one run's std, from every gap above", "", f"{noise:.2f} pp over {len(gaps)} pairs"])
    return table(["label sweep run", "pretraining run's own stage", "gap (pp)"], rows)


def convergence_table(cells: dict[str, dict[float, Cell]], fraction: float) -> list[str]:
    """Validation mIoU at each evaluation of the arms at ``fraction`` (mean over seeds)."""
    header = ["evaluation step", *[name for name in cells if fraction in cells[name]]]
    steps = sorted({step for name in header[1:] for curve in cells[name][fraction].curves for step, _ in curve})
    rows = []
    for step in steps:
        values = []
        for name in header[1:]:
            at = [v for curve in cells[name][fraction].curves for s, v in curve if s == step]
            values.append(cell(at) if at else "-")
        rows.append([str(step), *values])
    return table(header, rows)


# --- the hypotheses -------------------------------------------------------------------------------


def seeds_of(cells: dict[str, dict[float, Cell]], name: str) -> set[int]:
    """The seeds arm ``name`` finished at any fraction."""
    return {k for c in cells[name].values() for k in c.seeds}


def on_seeds(cells: dict[str, dict[float, Cell]], seeds: set[int]) -> dict[str, dict[float, Cell]]:
    """``cells`` with every arm cut to the runs of ``seeds``: means compared over one set of label sets."""
    return {name: {f: c.only(sorted(seeds)) for f, c in by.items()} for name, by in cells.items()}


def common_seeds(cells: dict[str, dict[float, Cell]], names: tuple[str, ...]) -> dict[str, dict[float, Cell]]:
    """``on_seeds`` of the seeds every arm of ``names`` finished."""
    return on_seeds(cells, set.intersection(*(seeds_of(cells, name) for name in names)))


def means(c: Cell) -> tuple[float, float]:
    m, s = mean_std(c.values("miou"))
    return 100 * m, 100 * s


def on_both(a: Cell, b: Cell) -> tuple[Cell, Cell, list[int]]:
    """``a`` and ``b`` cut to the seeds both finished, and those seeds: means compared over one set of label sets."""
    both = sorted(set(a.seeds) & set(b.seeds))
    return a.only(both), b.only(both), both


def differences(a: Cell, b: Cell, which: str = "best") -> dict[int, float]:
    """Per seed both cells ran: a's mIoU minus b's in pp, of the ``which`` evaluation (each seed is one label set,
    so the pairs share windows)."""
    theirs = dict(zip(b.seeds, b.values("miou", which), strict=True))
    return {k: 100 * (v - theirs[k]) for k, v in zip(a.seeds, a.values("miou", which), strict=True) if k in theirs}


def paired(a: Cell, b: Cell) -> str:
    """``differences`` as text."""
    return ", ".join(f"seed {k} {g:+.2f} pp" for k, g in differences(a, b).items()) or "no common seed"


def verdicts(cells: dict[str, dict[float, Cell]], protocol: list[int], own: tuple[str, ...]) -> list[str]:
    """Each hypothesis of issues 23 and 24 about the arms ``own`` (a page's) with its numbers and whether it holds
    (n/a where a run is missing); issue 23's targets also on the ``protocol`` seeds alone where an arm has more."""
    lines = []

    def say(claim: str, holds: bool | None, numbers: str, moot: str = "runs missing") -> None:
        mark = f"n/a ({moot})" if holds is None else ("holds" if holds else "**does not hold**")
        lines.append(f"- {claim}: {mark}. {numbers}")

    def ready(*pairs: tuple[str, float], view: dict[str, dict[float, Cell]] = cells) -> bool:
        return all(view.get(name, {}).get(f) is not None and view[name][f].best for name, f in pairs)

    def ordered(name: str, l1: str, l2: str, claim: str, per_seed: bool = False,
                view: dict[str, dict[float, Cell]] = cells) -> None:
        """l1 <= l2 <= name at 1 % (means), with ``name`` against ``l2`` per seed if asked."""
        if ready((l1, 0.01), (l2, 0.01), (name, 0.01), view=view):
            m1, m2, m = (means(view[arm][0.01])[0] for arm in (l1, l2, name))
            against = f"; against that L2 per seed: {paired(view[name][0.01], view[l2][0.01])}" if per_seed else ""
            say(claim, m1 <= m2 <= m, f"{m1:.2f} / {m2:.2f} / {m:.2f}{against}")

    def targets(name: str, view: dict[str, dict[float, Cell]], seeds: str) -> None:
        """Issue 23's 1 % targets for ``name``, on the runs of ``view`` (``seeds`` names them)."""
        l1, l2 = MATCHED_L1.get(name, L1), MATCHED_L2.get(name, L2)
        for full in (full for full in dict.fromkeys((l1, L1)) if ready((name, 0.01), (full, 1.0), view=view)):
            (m, _), (m1, _) = means(view[name][0.01]), means(view[full][1.0])  # the matched L1 and the study's
            n, n1 = len(view[name][0.01].seeds), len(view[full][1.0].seeds)
            say(f"{name} at 1 % >= 80 % of L1 at 100 % (L1: {full}){seeds}", m >= 0.8 * m1,
                f"{m:.2f} (n={n}) / {m1:.2f} (n={n1}) = {m / m1:.0%}")
        if ready((name, 0.01), (l1, 0.01), view=view):
            (m, s), (m1, s1) = means(view[name][0.01]), means(view[l1][0.01])
            spread = min(len(view[name][0.01].seeds), len(view[l1][0.01].seeds)) > 1
            say(f"{name} - L1 at 1 % >= 3 pp and above one std (the larger of the two; L1: {l1}){seeds}",
                m - m1 >= 3 and m - m1 > max(s1, s) if spread else None, f"{m - m1:+.2f} pp; std {s:.2f}, "
                f"L1 {s1:.2f}; per seed: {paired(view[name][0.01], view[l1][0.01])}", "one seed: no std")  # fmt: skip
            gains = list(differences(view[name][0.01], view[l1][0.01]).values())
            if len(gains) > 1:  # the other reading: the seeds share label sets, so the spread of the differences
                g, sg = mean_std(gains)
                say(f"{name} - L1 at 1 %, paired: the mean per-seed difference >= 3 pp and above the differences' "
                    f"std{seeds}", g >= 3 and g > sg, f"{g:+.2f} pp, std {sg:.2f} over {len(gains)} seeds")
        ordered(name, l1, l2, f"L1 <= L2 <= {name} at 1 % (means; L1: {l1}; L2: {l2}){seeds}", per_seed=True,
                view=view)

    def better(name: str, reference: str, claim: str) -> None:
        """``name`` above ``reference`` at each fraction both ran, on the seeds both ran (``claim`` takes the
        fraction in %)."""
        for f in (f for f in cells[name] if name in own and ready((name, f), (reference, f))):
            ours, theirs, _ = on_both(cells[name][f], cells[reference][f])  # the seeds both ran at this fraction
            m, r = means(ours)[0], means(theirs)[0]
            say(claim.format(f"{100 * f:g}"), m > r, f"{m:.2f} vs {r:.2f}; per seed: {paired(ours, theirs)}")

    for name in (name for name in TARGETED if name in own):  # issue 23's 1 % targets, LetsMap and the variants
        view = common_seeds(cells, (name, MATCHED_L1.get(name, L1), MATCHED_L2.get(name, L2)))
        more = seeds_of(view, name) - set(protocol)
        targets(name, view, f", seeds {sorted(seeds_of(view, name))}" if more else "")
        if more:
            targets(name, on_seeds(cells, set(protocol)), f", seeds {protocol} alone")
    for name in (name for name in TARGETED if name in own and len(cells[name]) > 1):  # how many labels 80 % needs
        full, shares = MATCHED_L1.get(name, L1), {}
        for f in (f for f in sorted(cells[name]) if f < 1 and ready((name, f), (full, 1.0))):
            ours, theirs, both = on_both(cells[name][f], cells[full][1.0])  # the seeds both ran
            shares[f] = (means(ours)[0] / means(theirs)[0], both)
        if shares:
            say(f"{name} reaches 80 % of L1 at 100 % (L1: {full}) with fewer than all the labels (the 1 % target "
                "asks it of 1 %; each fraction on the seeds both ran)", max(r for r, _ in shares.values()) >= 0.8,
                ", ".join(f"{100 * f:g} %: {r:.0%} (seeds {both})" for f, (r, both) in shares.items()))
    for name in (name for name in OWN_STAGES if name in own and name not in TARGETED):  # targeted: checked above
        ordered(name, L1, L2, f"L1 <= L2 <= {name} at 1 % (means; L2: the same model and schedule without T-MAE)",
                per_seed=True, view=common_seeds(cells, (name, L1, L2)))
    below = [f"{name} {100 * f:g} % seed {k}: {100 * run['miou']:.2f} <= {100 * refs[PRIOR]['miou']:.2f}"
             for name in own for f, c in cells[name].items()
             for k, run, refs in zip(c.seeds, c.best, c.references, strict=True)
             if PRIOR in refs and run["miou"] <= refs[PRIOR]["miou"]]  # fmt: skip
    runs = sum(len(c.seeds) for name in own for c in cells[name].values())
    say("every run above its own seed's majority prior", not below if runs else None,
        f"{runs} runs; below: {'; '.join(below) or 'none'}")
    view = common_seeds(cells, (L3_BOTH, L3_PAPER, L1_SHARED))
    for f in (f for f in view[L3_BOTH] if L3_BOTH in own and ready((L3_BOTH, f), (L3_PAPER, f), (L1_SHARED, f),
                                                                     view=view)):
        mb, m3, m1 = (means(view[name][f])[0] for name in (L3_BOTH, L3_PAPER, L1_SHARED))
        say(f"a frozen encoder that T-MAE trained too serves L3 (the paper's T-MAE settings) better at {100 * f:g} %: "
            "L3 with both pathways training the encoder in pretraining > L3", mb > m3,
            f"{mb:.2f} vs L3 {m3:.2f} (L1 {m1:.2f}); per seed against L3: "
            f"{paired(view[L3_BOTH][f], view[L3_PAPER][f])}, against L1: "
            f"{paired(view[L3_BOTH][f], view[L1_SHARED][f])}")
    better(L3_HEAD, L3, "freezing LetsMap's pretrained semantic pathway in finetuning (the BEV head alone learns "
           "from the labels) serves it better at {} %")
    for name, head in ((L3_HEAD4, "a BEV head of 4 conv layers (9 m seen)"),
                       (L3_HEAD6, "a BEV head of 6 conv layers (13 m seen)"), (L3_DILATED, DILATED)):
        better(name, L3, f"{head} serves LetsMap better at {{}} % than the quickstart's 2 layers (5 m)")
    better(L3_STEPS4_CONV, L3_CONV, "the 4x pretraining serves LetsMap with the conv collapse better at {} %")
    better(L3_COLOUR_STAGE, L3_STAGE, "compositing the sources' colours along the rays (BehindTheScenes) serves "
           "LetsMap's pretraining better at {} % than warping with the rendered depth (the paper)")
    better(L3_DISTORTION_STAGE, L3_STAGE, "pulling each ray's weights together (distortion 0.01) serves LetsMap's "
           "pretraining better at {} % than the photometric loss alone (the paper)")
    better(L3_DILATED, L3_HEAD6, "dilation serves LetsMap's 6-layer BEV head better at {} % (35 m seen, not 13)")
    better(L3_LEARNED, L3, "a mean with a learned weight per height cell serves LetsMap's BEV head better at {} % "
           "than the mean over each column's valid voxels")
    for name, reference, head in ((L3_CONV, L3, "LetsMap's BEV head (the quickstart's two layers)"),
                                  (L2_CONV, L2, "L2's BEV head (two layers)"),
                                  (L1_CONV, L1, "L1's BEV head (two layers)"),
                                  (L3_DILATED_CONV, L3_DILATED, "LetsMap's dilated BEV head"),
                                  (L2_DILATED_CONV, L2_DILATED, "L2's dilated BEV head"),
                                  (L1_DILATED_CONV, L1_DILATED, "L1's dilated BEV head"),
                                  (L3_STEPS4_DILATED_CONV, L3_STEPS4_DILATED, "the dilated BEV head of LetsMap "
                                   "pretrained 4x"),
                                  (L3_STEPS4_CONV, L3_STEPS4_STAGE, "the BEV head of LetsMap pretrained 4x")):
        better(name, reference, f"a conv over each whole voxel column serves {head} better at {{}} % than the mean "
               "over its valid voxels")
    for name, reference, head in ((L3_DENSITY, L3, "LetsMap's BEV head"),
                                  (L3_DENSITY_CONV, L3_CONV, "LetsMap's BEV head with the conv collapse"),
                                  (L2_DENSITY_CONV, L2_CONV, "L2's BEV head with the conv collapse"),
                                  (L1_DENSITY_CONV, L1_CONV, "L1's BEV head with the conv collapse")):
        better(name, reference, f"the density column read beside the collapsed features serves {head} better at "
               "{} %")
    for name, reference, model in ((L2_DILATED, L2, "L2"), (L1_DILATED, L1, "L1"),
                                   (L3_STEPS4_DILATED, L3_STEPS4_STAGE, "LetsMap pretrained 4x")):
        better(name, reference, f"the dilated BEV head serves {model} better at {{}} %")
    better(L3_OWN, L3_PAPER, "a semantic encoder of its own (T-MAE, then the BEV labels train it; the geometric one "
           "stays frozen) serves L3 with the paper's mask ratio better at {} % than one shared encoder")
    view = common_seeds(cells, (L3_ALL, L3_PAPER, L1_SHARED))
    for f in (f for f in view[L3_ALL] if L3_ALL in own and ready((L3_ALL, f), (L3_PAPER, f), (L1_SHARED, f),
                                                                   view=view)):
        ma, m3, m1 = (means(view[name][f])[0] for name in (L3_ALL, L3_PAPER, L1_SHARED))
        say(f"training the encoder and the geometric pathway too closes L1's lead over L3 at {100 * f:g} %: "
            "L3 with everything trainable >= L1", ma >= m1 if m1 > m3 else None,
            f"{ma:.2f} vs L1 {m1:.2f}, L3 {m3:.2f} (L1 - L3 {m1 - m3:+.2f} pp, everything trainable - L3 "
            f"{ma - m3:+.2f} pp); per seed against L1: {paired(view[L3_ALL][f], view[L1_SHARED][f])}",
            "L1 does not lead")
    for name in (n for n in (L3_STAGE, L3_PAPER_STAGE, L3_OWN_STAGE) if n in own):  # the quickstart; paper T-MAE
        c = cells[name][0.01]
        margins = [(k, 100 * (run["miou"] - refs[PRIOR]["miou"]), 100 * run["iou/car"])
                   for k, run, refs in zip(c.seeds, c.final, c.references, strict=True) if PRIOR in refs]  # fmt: skip
        say(f"{name}, the quickstart's target: final mIoU >= the majority prior + 8 pp and car IoU > 5, every seed",
            all(m >= 8 and car > 5 for _, m, car in margins) if margins else None,
            ", ".join(f"seed {k}: prior {m:+.2f} pp, car {car:.2f}" for k, m, car in margins))
    if L3_OWN_STAGE in own and ready((L3_OWN_STAGE, 0.01), (L3_PAPER_STAGE, 0.01)):
        gains = differences(cells[L3_OWN_STAGE][0.01], cells[L3_PAPER_STAGE][0.01], "final")
        say("with the paper's mask ratio, an encoder of the semantic pathway's own beats one shared encoder at 1 % on "
            "every seed (final)",
            all(g > 0 for g in gains.values()), ", ".join(f"seed {k} {g:+.2f} pp" for k, g in gains.items()))
    shared = common_seeds(cells, (L3, SKYEYE, POBEV))  # the seeds all three ran
    if POBEV in own and ready((L3, 0.01), (SKYEYE, 0.01), (POBEV, 0.01), view=shared):
        m3, ms, mp = (means(shared[name][0.01])[0] for name in (L3, SKYEYE, POBEV))
        say("LetsMap 1 % > SkyEye-style 1 % > PoBEV-style 1 % (the paper's order; the seeds all three ran)",
            m3 > ms > mp, f"{m3:.2f} / {ms:.2f} / {mp:.2f}")
    both = common_seeds(cells, (L3, POBEV))
    if POBEV in own and ready((L3, 0.01), (POBEV, 0.01), view=both):
        m3, mp = means(both[L3][0.01])[0], means(both[POBEV][0.01])[0]
        say("LetsMap 1 % > PoBEV-style 1 % (the seeds both ran)", m3 > mp,
            f"{m3:.2f} / {mp:.2f}; per seed: {paired(both[L3][0.01], both[POBEV][0.01])}")
    if POBEV in own and ready((L3, 0.05), (POBEV, 1.0), view=shared):
        m3, mp = means(shared[L3][0.05])[0], means(shared[POBEV][1.0])[0]
        say("LetsMap 5 % >= PoBEV-style 100 % (the same seeds)", m3 >= mp, f"{m3:.2f} / {mp:.2f}")
    for l1 in (l1 for l1 in (L1, L1_SHARED) if l1 in own):
        if ready((l1, 1.0)):
            curves = cells[l1][1.0].curves
            gains = [100 * (curve[-1][1] - curve[-3][1]) for curve in curves if len(curve) >= 3]
            say(f"{l1} at 100 % converged: val mIoU flat over its last 4 epochs (|gain| < 1 pp, mean over seeds)",
                abs(statistics.fmean(gains)) < 1 if gains else None,
                f"gain over the last two evaluations per seed: {', '.join(f'{g:+.2f}' for g in gains)} pp")
    return lines


def pretraining_verdicts(
    cells: dict[str, dict[float, Cell]], runs: Path, seeds: list[int], name: str, probe: bool = True
) -> list[str]:
    """Issue 23's checks on an arm's pretraining runs: depth kept through finetuning, the probe over untrained
    (``probe``: once per pretraining sweep)."""
    evaluations = pretraining_evals(runs, name, seeds)
    lines = []
    kept = [(f, k, run["depth/abs_rel"] / evaluations[k]["model"]["depth/abs_rel"])
            for f, c in cells[name].items() for k, run in zip(c.seeds, c.final, strict=True) if k in evaluations]
    if kept:  # the issue: depth must not fall (AbsRel rise) by more than 10 %; a lower AbsRel is kept depth
        worst, best = max(kept, key=lambda item: item[2]), min(kept, key=lambda item: item[2])
        holds = all(ratio <= 1.10 for _, _, ratio in kept)
        lines.append(f"- {name}: depth AbsRel after finetuning at most 10 % above its pretraining AbsRel, every run: "
                     f"{'holds' if holds else '**does not hold**'}. {len(kept)} runs; largest rise "
                     f"{100 * (worst[2] - 1):+.1f} % ({100 * worst[0]:g} %, seed {worst[1]}), largest fall "
                     f"{100 * (best[2] - 1):+.1f} % ({100 * best[0]:g} %, seed {best[1]}).")
    pairs = [(k, e[SEMANTIC_PROBE]["probe/fv_miou"], e[UNTRAINED_SEMANTIC_PROBE]["probe/fv_miou"])
             for k, e in evaluations.items() if SEMANTIC_PROBE in e and UNTRAINED_SEMANTIC_PROBE in e]  # fmt: skip
    if pairs and probe:
        holds = all(a > b for _, a, b in pairs)
        lines.append(f"- {name}: the FV probe on the pretrained semantic pathway beats the untrained one, every seed: "
                     f"{'holds' if holds else '**does not hold**'}. "
                     + ", ".join(f"seed {k}: {100 * a:.2f} vs {100 * b:.2f}" for k, a, b in pairs) + ".")
    return lines


def pretraining_lines(cells: dict[str, dict[float, Cell]], runs: Path, seeds: list[int],
                      own: tuple[str, ...]) -> list[str]:
    """``pretraining_verdicts`` of the targeted arms of ``own``, a probe once per pretraining."""
    probed = probed_pretrainings().values()
    return [line for name in TARGETED if name in own
            for line in pretraining_verdicts(cells, runs, seeds, name, name in probed)]  # fmt: skip


def tmae_verdicts(cells: dict[str, dict[float, Cell]], runs: Path, seeds: list[int]) -> list[str]:
    """Each T-MAE setting of ``TMAE_VARIANTS`` against the paper's with the same encoders: the semantic probe
    after pretraining, and the pretraining runs' own 1 % stage, per seed."""
    lines = []
    for variant, setting, reference, baseline in TMAE_VARIANTS:  # every variant is the T-MAE page's
        probes = {name: semantic_probes(runs, name, seeds) for name in (variant, reference)}
        view = common_seeds(cells, (variant, reference))
        common = sorted(set(probes[variant]) & set(probes[reference]) & seeds_of(view, variant))
        ours, theirs = view[variant][0.01], view[reference][0.01]
        gains = differences(ours, theirs).values()
        if not common or not gains:
            continue
        probe_better = all(probes[variant][k] > probes[reference][k] for k in common)
        per_seed = ", ".join(f"seed {k}: {100 * probes[variant][k]:.2f} vs {100 * probes[reference][k]:.2f}"
                             for k in common)  # fmt: skip
        lines += [f"- T-MAE {setting} teaches the semantic pathway more than {baseline} (semantic probe higher on "
                  f"every seed): {'holds' if probe_better else '**does not hold**'}. {per_seed}.",
                  f"- T-MAE {setting} serves the 1 % stage better than {baseline} (higher on every seed): "
                  f"{'holds' if all(g > 0 for g in gains) else '**does not hold**'}. {means(ours)[0]:.2f} vs "
                  f"{means(theirs)[0]:.2f}; per seed: {paired(ours, theirs)}."]  # fmt: skip
    return lines


# --- the plot (OpenCV) ----------------------------------------------------------------------------

WHITE, BLACK, GREY = (255, 255, 255), (0, 0, 0), (200, 200, 200)


def draw_text(image: np.ndarray, text: str, origin: tuple[int, int], scale: float = 0.45) -> None:
    cv2.putText(image, text, origin, cv2.FONT_HERSHEY_SIMPLEX, scale, BLACK, 1, cv2.LINE_AA)


def plot(cells: dict[str, dict[float, Cell]], path: Path) -> None:
    """mIoU vs label fraction (log x, mean ± std over seeds) per arm; the prior and the geometric ceiling dashed."""
    arms = [arm for arm in ARMS if arm.name in cells]
    legend = [(arm.name, arm.colour) for arm in arms] + [("prior: majority (dashed)", (120, 120, 120)),
                                                         ("ceiling: geometric (dashed)", BLACK)]  # fmt: skip
    left, right, y0, y1 = 60, 520, 40, 390
    names = max(cv2.getTextSize(name, cv2.FONT_HERSHEY_SIMPLEX, 0.4, 1)[0][0] for name, _ in legend)
    height, width = max(440, y0 + 40 + 20 * len(legend)), right + 56 + names  # the legend fits beside the plot
    image = np.full((height, width, 3), 255, np.uint8)
    geometric = mean_std(cells[L1][FRACTIONS[0]].reference(CEILINGS[0]))[0]
    tops = [sum(mean_std(c.values("miou"))) for by_fraction in cells.values() for c in by_fraction.values() if c.best]
    top = max([*tops, geometric if not math.isnan(geometric) else 0.0, 0.3]) * 100 * 1.1

    def y_of(value: float) -> int:
        return int(y1 - (y1 - y0) * value * 100 / top)

    def x_of(fraction: float) -> int:
        lo, hi = math.log10(FRACTIONS[0]), math.log10(FRACTIONS[-1])
        return int(left + 30 + (right - left - 60) * (math.log10(fraction) - lo) / (hi - lo))

    cv2.rectangle(image, (left, y0), (right, y1), BLACK, 1)
    for k in range(0, int(top) + 1, 5):
        cv2.line(image, (left, y_of(k / 100)), (right, y_of(k / 100)), GREY, 1)
        draw_text(image, f"{k}", (left - 28, y_of(k / 100) + 4))
    for fraction in FRACTIONS:
        draw_text(image, f"{100 * fraction:g}%", (x_of(fraction) - 12, y1 + 20))
    prior = [mean_std(cells[L1][f].reference(PRIOR))[0] for f in FRACTIONS]
    for reference, shade in ((prior, (120, 120, 120)), ([geometric] * len(FRACTIONS), (0, 0, 0))):
        points = [(x_of(f), y_of(v)) for f, v in zip(FRACTIONS, reference, strict=True) if not math.isnan(v)]
        for a, b in zip(points, points[1:], strict=False):
            dashes = [(a[0] + (b[0] - a[0]) * t // 10, a[1] + (b[1] - a[1]) * t // 10) for t in range(11)]
            for start, end in zip(dashes[0::2], dashes[1::2], strict=False):
                cv2.line(image, start, end, shade, 1)
    for i, arm in enumerate(arms):
        offset = 3 * i - 3 * (len(arms) - 1) // 2
        points = []
        for fraction, c in sorted(cells.get(arm.name, {}).items()):
            if not c.best:
                continue
            mean, std = mean_std(c.values("miou"))
            x = x_of(fraction) + offset
            cv2.line(image, (x, y_of(mean - std)), (x, y_of(mean + std)), arm.colour, 2)
            cv2.circle(image, (x, y_of(mean)), 4, arm.colour, -1)
            points.append((x, y_of(mean)))
        for a, b in zip(points, points[1:], strict=False):
            cv2.line(image, a, b, arm.colour, 2, cv2.LINE_AA)
    draw_text(image, "val mIoU [%] vs BEV labels (best evaluation, mean +- std over each arm's seeds, n in the table)",
              (left, y0 - 15), 0.5)
    for i, (name, colour) in enumerate(legend):
        y = y0 + 20 + 20 * i
        cv2.line(image, (right + 15, y), (right + 40, y), colour, 3)
        draw_text(image, name, (right + 46, y + 5), 0.4)
    cv2.imwrite(str(path), image)


# --- the page -------------------------------------------------------------------------------------


def provenance(seeds: list[int]) -> list[str]:
    """The seeds every arm ran, the commit, the host and the Python."""
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    threads = os.environ.get("OMP_NUM_THREADS", "all")
    host = platform.node() or "this host"
    return [f"Seeds {seeds} for every arm (fewer where said below); code at commit {commit or 'unknown'}; page "
            f"written on {host} ({os.cpu_count()} CPU cores, {platform.machine()}, OMP_NUM_THREADS={threads} for this "
            f"command; the runs' own thread count is in their commands), "
            f"Python {platform.python_version()}."]  # fmt: skip


NOISE = ("The same pretraining checkpoint and labelled windows at 1 %, finetuned by its label sweep and by its "
         "pretraining run's own stage, which differ only in the random stream (batch order, flips). A gap between "
         "arms smaller than this noise is not resolved by a handful of seeds.")
READING = ("mIoU / IoU in %, mean ± std over seeds (n = finished seeds). Each cell finetunes for the paper's epochs "
           "(100 / 80 / 50 / 20 at 1 / 5 / 10 / 100 %) and scores its best validation evaluation, the one "
           "`best.safetensors` holds (selected and scored on the same validation towns: an upper reading; the final "
           "evaluation is in the cost table). Every arm of a seed sees the same labelled windows.")


def header(title: str, seeds: list[int], extra_seeds: list[int]) -> list[str]:
    """A page's title, the command that wrote it, its provenance and how to read its numbers."""
    command = f"python bench/synthetic_study.py --run --seeds {' '.join(map(str, seeds))}"
    extra = ", ".join(f"{name} at {', '.join(f'{100 * f:g} %' for f in ARM[name].extra)}"
                      for name in ARM if ARM[name].extra)  # fmt: skip
    few = "; ".join(f"{arm.name} runs seeds {list(arm.only)} alone" for arm in ARMS if arm.only is not None)
    return [f"# {title} (generated by bench/synthetic_study.py)", "",
            f"`{command}{' --extra-seeds ' + ' '.join(map(str, extra_seeds)) if extra_seeds else ''}` ran (or found) "
            "every run and wrote both pages of the study ([synthetic_study.md](synthetic_study.md): LetsMap and L3 "
            "with the paper's T-MAE settings, their L2 and L1, the baselines; "
            "[synthetic_tmae_study.md](synthetic_tmae_study.md): the T-MAE settings and finetuning variants).",
            *provenance(seeds), "",
            *([f"Seeds {extra_seeds} were also asked of {extra}: LetsMap, its L2 and L1, the baselines it is ranked "
               "against, its longer pretraining and its BEV head variants, whose spread three seeds leave wide (n in "
               "each cell counts the seeds that finished). A comparison of means reads the seeds both sides ran; "
               "issue 23's targets are read on every seed the "
               f"arm finished and, where that is more than {seeds}, on {seeds} alone too (the issue's protocol).", ""]
              if extra_seeds else []),
            *([f"Fewer seeds, for the cost: {few}.", ""] if few else []),
            READING, ""]  # fmt: skip


def main_page(cells: dict[str, dict[float, Cell]], runs: Path, seeds: list[int], extra_seeds: list[int],
              trained: list[TrainedCeiling]) -> list[str]:
    """LetsMap, the paper's T-MAE settings, their L2 and L1, and the baselines."""
    view = {name: cells[name] for name in MAIN_ARMS}
    every = seeds + extra_seeds  # the pretraining readings: every finished seed
    return [*header("Synthetic study and baselines", seeds, extra_seeds),
            "The ceilings lift the validation frames' true front-view classes of visible pixels (with true depth; "
            "through this model's lifting with the true density), so they bound what lifting the visible image "
            "can give, not what a model can score: one trained on BEV labels also fills occluded and unobserved "
            "cells from what it has learnt, and with enough labels it passes them.", "",
            "## mIoU against label fraction", "", *fractions_table(view, trained=trained), "",
            "![mIoU against label fraction](synthetic_study.png)", "", *trained_lines(cells, trained), "",
            "## The arms", "", "Each arm as its runs' recipes have it (seed k's run starts from seed k's "
            "pretraining): where a row disagrees with the paper, these differences are where to look; "
            "[synthetic_tmae_study.md](synthetic_tmae_study.md) tests some of them.", "", *arms_table(view, runs), "",
            "## Hypotheses", "", *verdicts(cells, seeds, MAIN_ARMS), *pretraining_lines(cells, runs, every, MAIN_ARMS),
            "",
            "## Final evaluation and cost", "", *final_table(view), "",
            "## The cells camera 0 sees (mIoU, best evaluation)", "",
            "The same evaluations over the scored cells that a pixel of camera 0 reaches unoccluded (the world's "
            "visibility layer); the rest of the frustum is occluded, and the first table counts it too. The ceilings "
            "feed true classes of visible pixels through a lifting with nothing learnt from labels; models trained "
            "on many labels pass this model's lifting ceiling even on these cells.", "",
            *fractions_table(view, key="bev/visible_miou", trained=trained), "", *visible_share(view), "",
            "## Per class at 1 %", "", *classes_table(view, 0.01), "",
            "## Per class at 100 %", "", *classes_table(view, 1.0), "",
            "## Depth (AbsRel) before and after finetuning", "", *depth_table(view, runs), "",
            "## Front-view linear probes after pretraining (FV mIoU)", "", *probe_table(runs, every, MAIN_ARMS), "",
            "## Run noise at 1 %: one checkpoint finetuned twice", "", NOISE, "", *noise_table(view, MAIN_ARMS), "",
            "## Convergence at 100 %: validation mIoU at each evaluation", "", *convergence_table(view, 1.0), ""]


def tmae_page(cells: dict[str, dict[float, Cell]], runs: Path, seeds: list[int], extra_seeds: list[int],
              trained: list[TrainedCeiling]) -> list[str]:
    """The T-MAE settings and finetuning variants, with LetsMap, L2 and L1 as references."""
    view = {name: cells[name] for name in TMAE_ARMS}
    every = seeds + extra_seeds  # the pretraining readings: every finished seed
    return [*header("Synthetic study: T-MAE settings and finetuning variants", seeds, extra_seeds),
            "Each variant changes one setting of LetsMap (L3) or of L3 with the paper's T-MAE settings; both, their "
            "L2 and L1 are rows here as references. Their targets and the baselines' order are on "
            "[synthetic_study.md](synthetic_study.md); the claims here are the variants', each against the "
            "reference it changes.", "",
            "## mIoU against label fraction", "", *fractions_table(view, trained=trained), "",
            "## The arms", "", *arms_table(view, runs), "",
            "## Hypotheses", "", *verdicts(cells, seeds, TMAE_OWN), *pretraining_lines(cells, runs, every, TMAE_OWN),
            *tmae_verdicts(cells, runs, every), "",
            "## T-MAE mask ratio (the paper's ablation), own semantic encoder, 1 %", "",
            "The quickstart (`model.pathway_encoders = \"per_pathway\"`) at each ratio; at 0 % T-MAE still "
            f"reconstructs t1 and t2 from an unmasked t0, and the first row is {L2} (no T-MAE; the paper reports its "
            "L2 for both). The paper scores with a frozen pretrained DINOv2 on KITTI-360; only the order is "
            "comparable.", "", *mask_ratio_table(cells, runs, every), "",
            "## Final evaluation and cost", "", *final_table(view), "",
            "## Per class at 1 %", "", *classes_table(view, 0.01), "",
            "## Depth (AbsRel) before and after finetuning", "", *depth_table(view, runs), "",
            "## Front-view linear probes after pretraining (FV mIoU)", "", *probe_table(runs, every, TMAE_OWN), "",
            "## Run noise at 1 %: one checkpoint finetuned twice", "", NOISE, "", *noise_table(view, TMAE_OWN), ""]


def write_pages(runs: Path, out: Path, seeds: list[int], extra_seeds: list[int]) -> list[str]:
    """Both pages and the plot; returns the main page's lines."""
    cells = {arm.name: {f: read_cell(arm.cell_folder(runs, f),
                                     arm.chosen(seeds + (extra_seeds if f in arm.extra else [])))
                        for f in arm.fractions} for arm in ARMS}  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    trained = read_trained_ceilings(out / "trained_ceiling.json")
    # the main page: the bench's first design (its command's: the recipe's own head); this page has every row
    own_head = [row for row in trained if row.design == trained[0].design] if trained else []
    lines = main_page(cells, runs, seeds, extra_seeds, own_head)
    (out / "synthetic_study.md").write_text("\n".join(lines))
    (out / "synthetic_tmae_study.md").write_text("\n".join(tmae_page(cells, runs, seeds, extra_seeds, trained)))
    plot({name: cells[name] for name in MAIN_ARMS}, out / "synthetic_study.png")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", action="store_true", help="run the sweeps (finished runs are skipped) first")
    parser.add_argument("--runs", type=Path, default=RUNS, help="where the runs are read (--run: only the default)")
    parser.add_argument("--out", type=Path, default=Path("docs/results"))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--extra-seeds", type=int, nargs="*", default=[],
                        help="more seeds for the arms the 1 %% targets compare (Arm.extra)")
    args = parser.parse_args()
    if set(args.seeds) & set(args.extra_seeds):
        parser.error(f"--extra-seeds {args.extra_seeds} repeat --seeds {args.seeds}: name each seed once")
    if args.run:
        if args.runs != RUNS:
            parser.error(f"--run writes into {RUNS} (the label sweeps start from the checkpoints there); drop --runs")
        run_study(args.runs, args.seeds, args.extra_seeds)
    print("\n".join(write_pages(args.runs, args.out, args.seeds, args.extra_seeds)))


if __name__ == "__main__":
    main()
