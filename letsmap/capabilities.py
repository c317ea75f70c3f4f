"""What a kind needs from the other slots of a recipe and what it offers them, as typed records.

A plugin declares both in its spec (``requires`` may depend on the config: a callable taking the
validated config). ``letsmap recipe validate`` matches them across slots before anything runs, and
a mismatch names both recipe paths: a pretext that masks images needs ``model.semantic.adapter``
to provide masking and ``model.lifting`` to provide visibility; a pretext reading a head needs
``model.heads.<name>`` in that role; a loss against truth needs ``data`` to provide it.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, StringConstraints

Pathway = Literal["geometric", "semantic"]  # model.geometric, model.semantic
StageMode = Literal["pretrain", "finetune"]
_Name = Annotated[str, StringConstraints(pattern=r"^[a-z][a-z0-9_]*$")]
# Open sets: a plugin may declare a role or a truth of its own (a depth head, semantic FV truth) and match it
# with a kind that requires it; the built-in values are named beside each.
HeadRole = _Name  # built-in: "bev" (VoxelFeatures -> BevPrediction), "rgb" (a feature image -> pixels)
Truth = _Name  # built-in: "bev" (BEV labels), "depth" (ground-truth depth)



class _Record(BaseModel):
    """Frozen, and a misspelled field or value is an error at plugin loading, naming the plugin."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    def __str__(self) -> str:
        """The fields it sets, as ``letsmap plugins`` shows them (empty when it declares nothing)."""
        return ", ".join(f"{key}={value}" for key, value in self.model_dump(exclude_defaults=True).items())


class Requires(_Record):
    """What a kind needs from its neighbours."""

    pathways: tuple[Pathway, ...] = ()  # pathways the model must have
    heads: dict[str, HeadRole] = {}  # model.heads.<name> it reads -> the role that head must play
    stage: StageMode | None = None  # the stage mode it runs in (None: either)
    masking: bool = False  # it masks images: a masking semantic adapter and a lifting reporting visibility
    truth: tuple[Truth, ...] = ()  # ground truth the dataset must provide
    images: int = 1  # images a window must hold (cameras x timesteps), e.g. 2 for a loss between views
    timesteps: int = 1  # timesteps a window must hold, e.g. 2 for a loss that predicts later frames


class Provides(_Record):
    """What a kind offers its neighbours."""

    masking: bool = False  # an adapter that accepts an image mask and writes a mask token there
    visibility: bool = False  # a lifting that reports which share of each voxel was seen unmasked
    head_role: HeadRole | None = None  # what a head computes
    truth: tuple[Truth, ...] = ()  # ground truth a dataset's windows carry
