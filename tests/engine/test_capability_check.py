"""Cross-slot capability checks: a requirement no neighbour meets is reported naming both recipe paths."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import pytest
from pydantic import BaseModel, ConfigDict

from letsmap.api import hookimpl, spec
from letsmap.engine.capability_check import capability_problems
from letsmap.plugin_manager import load_plugins
from letsmap.recipe import read_recipe_file, validate_recipe
from letsmap.registry import Registry

TINY = Path(__file__).parent / "tiny_real.toml"


class _BlindLiftingConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    kind: Literal["blind_lifting"] = "blind_lifting"


class _UnlabelledConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    kind: Literal["unlabelled"] = "unlabelled"


class _Neighbours:
    """An in-process plugin offering less than the built-ins: no voxel visibility, no truth, no head role."""

    @hookimpl
    def letsmap_liftings(self) -> list:
        return [spec(_BlindLiftingConfig, dict)]

    @hookimpl
    def letsmap_datasets(self) -> list:
        return [spec(_UnlabelledConfig, dict)]


@pytest.fixture(scope="module")
def registry() -> Registry:
    return load_plugins(autoload=False, extra_modules=[_Neighbours()]).registry


def problems(registry: Registry, **sections: Any) -> list[str]:
    """The capability problems of the tiny recipe with ``sections`` replacing parts of ``model``/the top level."""
    data = read_recipe_file(TINY)
    for path, value in sections.items():
        node = data
        *parents, last = path.split("__")
        for key in parents:
            node = node[key]
        if value is None:
            del node[last]
        else:
            node[last] = value
    return capability_problems(validate_recipe(data, registry), registry)


def test_the_tiny_recipe_meets_every_requirement(registry: Registry) -> None:
    assert problems(registry) == []


def test_a_head_in_the_wrong_role_names_the_pretext_and_the_head(registry: Registry) -> None:
    found = problems(registry, model__heads={"rgb": {"kind": "bev"}, "bev": {"kind": "bev"}})
    assert found == [
        "stages.0.pretext.1 ('tmae') reads model.heads.rgb as a 'rgb' head, but model.heads.rgb ('bev') is a 'bev' "
        "head (head kinds with role 'rgb': rgb)"
    ]


def test_masking_needs_a_masking_adapter_and_a_lifting_with_visibility(registry: Registry) -> None:
    found = problems(
        registry, model__semantic={"adapter": {"kind": "bifpn"}}, model__lifting={"kind": "blind_lifting"}
    )
    assert found == [
        "stages.0.pretext.1 ('tmae') masks images, so model.semantic.adapter must provide masking: 'bifpn' does not "
        "(kinds that do: masked_conv)",
        "stages.0.pretext.1 ('tmae') masks images, so model.lifting must provide voxel visibility: 'blind_lifting' "
        "does not (kinds that do: depth_distribution, uniform)",
    ]


def test_a_loss_against_truth_needs_a_dataset_that_provides_it(registry: Registry) -> None:
    found = problems(registry, data={"kind": "unlabelled"})
    assert found == [
        "stages.1.pretext.0 ('bev_ce') needs BEV labels, but data ('unlabelled') does not provide them "
        "(dataset kinds that do: kitti360, nuscenes, synthetic)"
    ]


def test_a_requirement_may_follow_the_config(registry: Registry) -> None:
    finetune = {"name": "finetune", "mode": "finetune", "pretext": [{"kind": "bev_ce"}], "steps": 1}
    without_geometry = {"model__geometric": None, "stages": [finetune]}
    assert problems(registry, model__lifting={"kind": "depth_distribution"}, **without_geometry) == []
    found = problems(registry, model__lifting={"kind": "depth_distribution", "use_density": True}, **without_geometry)
    assert found == ["model.lifting ('depth_distribution') requires model.geometric, which the recipe does not set"]


def test_a_pretext_names_the_pathway_and_the_stage_mode_it_needs(registry: Registry) -> None:
    tmae_in_finetune = {"name": "s", "mode": "finetune", "steps": 1, "pretext": [{"kind": "tmae"}]}
    found = problems(registry, model__semantic=None, stages=[tmae_in_finetune])
    assert found == [
        "stages.0.pretext.0 ('tmae') requires model.semantic, which the recipe does not set",
        "stages.0.pretext.0 ('tmae') runs in pretrain stages, but stages.0.mode is 'finetune'",
    ]


def test_the_photometric_loss_may_keep_depth_in_a_finetuning_stage(registry: Registry) -> None:
    pretexts = [{"kind": "bev_ce"}, {"kind": "photometric"}]
    finetune = {"name": "finetune", "mode": "finetune", "pretext": pretexts, "steps": 1}
    assert problems(registry, stages=[finetune]) == []
    found = problems(registry, model__geometric=None, model__lifting={"kind": "depth_distribution"}, stages=[finetune])
    assert found == ["stages.0.pretext.1 ('photometric') requires model.geometric, which the recipe does not set"]
