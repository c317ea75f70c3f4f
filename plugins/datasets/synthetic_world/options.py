"""Options of the procedural world: town, rig, trajectory, rendering and BEV truth extent."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, model_validator

from letsmap.api import BevSpec


class RigOptions(BaseModel):
    """A KITTI-360-like rig: a forward stereo pair and two side cameras (ego x fwd, y left, z up)."""

    model_config = ConfigDict(extra="forbid")

    baseline: float = Field(0.6, gt=0, description="stereo baseline of image_00/image_01 (m)")
    height: float = Field(1.55, gt=0.3, description="camera height above the ground (m)")
    forward_offset: float = Field(1.0, description="front cameras ahead of the ego origin (m)")
    focal_over_width: float = Field(0.39, gt=0.05, description="fx / W of the front pair (KITTI-360: 0.39)")
    side_focal_over_width: float = Field(0.39, gt=0.05, description="fx / W of the side cameras")
    side_yaw_deg: float = Field(90.0, ge=0, le=180, description="side cameras look this far off forward")
    side_pitch_deg: float = Field(15.0, ge=0, lt=80, description="side cameras look down by this angle")
    side_lateral_offset: float = Field(0.9, ge=0, description="side cameras' distance from the centre line")


class BevOptions(BaseModel):
    """BEV truth grid in the frame of image_00 (SkyEye defaults: 768 lateral x 704 forward)."""

    model_config = ConfigDict(extra="forbid")

    resolution: float = Field(0.0744, gt=0, description="metres per BEV pixel")
    rows: int = Field(704, gt=0, description="cells along forward z (row 0 is farthest)")
    cols: int = Field(768, gt=0, description="cells along lateral x (left to right = camera +x)")
    z_min: float = Field(0.0, description="forward distance of the nearest row edge (m)")

    @property
    def z_max(self) -> float:
        return self.z_min + self.rows * self.resolution

    @property
    def x_min(self) -> float:
        return -0.5 * self.cols * self.resolution

    def spec(self) -> BevSpec:
        """The same grid as the geometry kernel's BevSpec (one BEV convention for the whole code)."""
        return BevSpec(resolution=self.resolution, rows=self.rows, cols=self.cols, x_min=self.x_min, z_max=self.z_max)


class SynthOptions(BaseModel):
    """Everything that defines a generated dataset; same options and seed -> same bytes."""

    model_config = ConfigDict(extra="forbid")

    seed: int = Field(0, ge=0)
    sequences: int = Field(2, ge=1, description="sequences (towns) to generate")
    frames: int = Field(200, ge=2, description="frames per sequence")
    height: int = Field(192, ge=8)
    width: int = Field(640, ge=8)
    blocks: int = Field(6, ge=2, description="the town is a blocks x blocks grid of roads")
    block_size: float = Field(60.0, ge=30, description="mean distance between parallel roads (m)")
    min_step: float = Field(0.5, gt=0, description="slowest ego motion per frame (m)")
    max_step: float = Field(1.5, gt=0, description="fastest ego motion per frame (m)")
    moving_objects: bool = Field(False, description="pedestrians and some cars move (scene not static)")
    view_distance: float = Field(100.0, gt=10, description="objects farther than this are culled (m)")
    rig: RigOptions = Field(default_factory=RigOptions)
    bev: BevOptions = Field(default_factory=BevOptions)
    val_sequences: int = Field(1, ge=0, description="last sequences written to the val split")
    label_percentages: tuple[float, ...] = Field((0.1, 1.0, 5.0, 10.0, 50.0, 100.0))
    workers: int = Field(1, ge=1, description="processes rendering frames (output does not depend on it)")

    @model_validator(mode="after")
    def _check(self) -> SynthOptions:
        if self.min_step > self.max_step:
            raise ValueError(f"min_step {self.min_step} exceeds max_step {self.max_step}")
        if self.val_sequences >= self.sequences and self.sequences > 1:
            raise ValueError(f"val_sequences {self.val_sequences} leaves no training sequence of {self.sequences}")
        return self

    def fingerprint_fields(self) -> dict:
        """The options that change the files (``workers`` does not)."""
        return self.model_dump(mode="json", exclude={"workers"})
