"""Typed recipes: pydantic models whose plugin slots are discriminated unions on ``kind``.

The recipe model is built once from the frozen registry (``recipe_model(registry)``), so a
third-party kind validates exactly like a built-in. Files are TOML (comments for the header
command, no implicit type coercions, a parser in the standard library) or JSON, validated strictly
(``"no"`` is not False, ``1`` not True, ``"7"`` not 7; numbers finite). A recipe may
``extends = "base.toml"`` one base recipe (resolved relative to the file): tables merge deeply, except a
table whose ``kind`` changes, which replaces the inherited one; ``stages`` merge by name; other lists
replace; ``unset = ["stages.finetune.init_from"]`` removes inherited keys first. ``--set a.b.c=value``
overrides are applied after merging, values parsed as TOML.

The package is split by concern: ``schema`` (the sections and the recipe model), ``files`` (reading one
file), ``composition`` (``extends``), ``overrides`` (``--set``), ``validation`` (strict validation with
one report) and ``drift`` (a finished run's recipe against the current one); the names below are the ones
the rest of LetsMap and plugins import.
"""

from letsmap.recipe.composition import deep_merge, load_raw, merge_stages, remove_inherited
from letsmap.recipe.drift import describe_differences, recipe_differences, run_differences
from letsmap.recipe.files import RECIPE_SUFFIXES, RecipeError, read_recipe_file
from letsmap.recipe.overrides import apply_overrides, list_index, parse_override
from letsmap.recipe.schema import (
    BEST_METRICS,
    LOWER_IS_BETTER,
    MAX_LR,
    MAX_NAME_LENGTH,
    MAX_SEED,
    PATHWAY_STRIDES,
    LabelsConfig,
    ModelRecipeBase,
    OptimizerConfig,
    RuntimeConfig,
    ScheduleConfig,
    StageRecipe,
    Strict,
    VoxelGridConfig,
    kind_shorthand,
    recipe_model,
    recipe_schema,
    slot_union,
)
from letsmap.recipe.validation import (
    MAX_NESTING,
    LoadedRecipe,
    describe_errors,
    load_recipe,
    recipe_value_problems,
    validate_recipe,
)

__all__ = [
    "BEST_METRICS", "LOWER_IS_BETTER", "MAX_LR", "MAX_NAME_LENGTH", "MAX_NESTING", "MAX_SEED", "PATHWAY_STRIDES",
    "RECIPE_SUFFIXES", "LabelsConfig", "LoadedRecipe", "ModelRecipeBase", "OptimizerConfig", "RecipeError",
    "RuntimeConfig", "ScheduleConfig", "StageRecipe", "Strict", "VoxelGridConfig", "apply_overrides", "deep_merge",
    "describe_differences", "describe_errors", "kind_shorthand", "list_index", "load_raw", "load_recipe",
    "merge_stages", "parse_override", "read_recipe_file", "recipe_differences", "recipe_model", "recipe_schema",
    "recipe_value_problems", "remove_inherited", "run_differences", "slot_union", "validate_recipe",
]  # fmt: skip
