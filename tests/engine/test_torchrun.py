"""`letsmap recipe run R --nproc 2` for real: torchrun, gloo, two CPU processes, one run folder, like one process."""

from __future__ import annotations

import json
import os
import shlex
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from letsmap.engine.checkpoint import load_checkpoint
from letsmap.engine.runner import run_recipe
from letsmap.plugin_manager import load_plugins
from letsmap.recipe import load_recipe, read_recipe_file
from tests.engine import plain_adapter
from tests.engine.engine_fixtures import TINY_REAL, final_weights, max_difference

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "letsmap-example-head"
# float32 sums in another order (gloo adds the two processes' mean gradients, one process averages
# both samples at once): a few ulps per step on weights of order 1; the weights move by > 1e-3 per step
TOLERANCE = 1e-6


def _installed(site: Path) -> None:
    """Entry points for the example head and the plain adapter, as pip would write them."""
    info = site / "letsmap_torchrun_test-0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: letsmap-torchrun-test\nVersion: 0\n")
    (info / "entry_points.txt").write_text(
        "[letsmap]\nmlp-bev-head = letsmap_example_head\nplain-adapter = tests.engine.plain_adapter\n"
    )


def _recipe(path: Path, cache: Path) -> Path:
    """The tiny real recipe as one finetuning stage on BatchNorm-free parts (see plain_adapter)."""
    recipe = read_recipe_file(TINY_REAL)
    recipe["data"]["cache"] = str(cache)
    recipe["runtime"] = {"device": "cpu"}  # gloo even where a GPU is present
    model = recipe["model"]
    recipe["model"] = {
        "backbone": model["backbone"],  # frozen: its BatchNorm runs in eval mode
        "semantic": {"adapter": {"kind": "plain_adapter"}},
        "lifting": model["lifting"],
        "voxel_grid": model["voxel_grid"],
        "heads": {"bev": {"kind": "mlp_bev", "hidden": 16}},
    }
    recipe["stages"] = [
        {
            "name": "finetune",
            "mode": "finetune",
            "pretext": [{"kind": "bev_ce"}],
            "steps": 2,
            "batch_size": 2,
            "log_every": 1,
            "checkpoint_every": 1,
            "optimizer": {"lr": 0.05},
        }
    ]
    path.write_text(json.dumps(recipe))
    return path


def _tree(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


def _rows(run: Path) -> list[tuple]:
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    return [(r["stage"], r.get("step"), r.get("event")) for r in rows]


def _environment(tmp_path: Path) -> dict[str, str]:
    """This process's environment, with the example head and the plain adapter installed through entry points."""
    site = tmp_path / "site"
    _installed(site)
    env = {k: v for k, v in os.environ.items() if k not in ("LETSMAP_DISABLE_PLUGIN_AUTOLOAD", "WORLD_SIZE")}
    path = os.pathsep.join([str(site), str(EXAMPLE), str(ROOT)])
    return env | {"OMP_NUM_THREADS": "1", "PYTHONPATH": path}


@pytest.fixture(scope="module")
def plain_recipe(tmp_path_factory: pytest.TempPathFactory, tiny_cache: Path) -> Path:
    return _recipe(tmp_path_factory.mktemp("recipe") / "plain.json", tiny_cache)


@pytest.fixture(scope="module")
def one_process(tmp_path_factory: pytest.TempPathFactory, plain_recipe: Path) -> Path:
    """The plain recipe run in this process: what the multi-process runs must match."""
    with pytest.MonkeyPatch.context() as patch:
        patch.syspath_prepend(str(EXAMPLE))
        import letsmap_example_head

        plugins = load_plugins(autoload=False, extra_modules=[plain_adapter, letsmap_example_head])
        single = tmp_path_factory.mktemp("single") / "run"
        run_recipe(load_recipe(plain_recipe, plugins.registry).recipe, plugins, single, show_progress=False)
    return single


@pytest.mark.slow
def test_nproc_2_through_torchrun_writes_one_run_folder_and_trains_like_one_process(
    tmp_path: Path, plain_recipe: Path, one_process: Path
) -> None:
    work = tmp_path / "work"
    work.mkdir()
    command = [sys.executable, "-m", "letsmap.cli", "recipe", "run", str(plain_recipe), "--nproc", "2", "--out", "ddp"]
    env = _environment(tmp_path)
    launched = subprocess.run(command, cwd=work, env=env, capture_output=True, text=True, timeout=400)
    assert launched.returncode == 0, launched.stdout + launched.stderr
    assert launched.stdout.count("run folder: ddp") == 1  # only rank 0 reports

    single, ddp = one_process, work / "ddp"
    assert sorted(os.listdir(work)) == ["ddp"]  # one run folder, nothing beside it
    assert _rows(ddp) == _rows(single)  # every metrics row once: rank 0 alone writes
    # the same files, but pictures of fewer windows: they show rank 0's first batch, half of a global one
    assert _tree(ddp) < _tree(single) and all(name.startswith("pictures/") for name in _tree(single) - _tree(ddp))
    assert load_checkpoint(ddp / "checkpoints" / "finetune" / "final.safetensors").meta["world_size"] == 2
    assert max_difference(final_weights(single), final_weights(ddp)) <= TOLERANCE
    step_1 = load_checkpoint(single / "checkpoints" / "finetune" / "step_00000001.safetensors").model
    assert max_difference(step_1, final_weights(single)) > 1000 * TOLERANCE  # the comparison is not vacuous


def _two_node_commands(recipe: Path, out: Path, port: int) -> list[list[str]]:
    """The README's two-node torchrun command for node ranks 0 and 1, on this machine, one process per node."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    line = next(line for line in readme.splitlines() if line.startswith("torchrun --nnodes=2"))
    words = shlex.split(line)
    assert words[0] == "torchrun"
    values = {
        "--nproc-per-node=8": "--nproc-per-node=1",
        "--rdzv-endpoint=$MASTER_ADDR:29500": f"--rdzv-endpoint=127.0.0.1:{port}",
        "--rdzv-id=NAME": "--rdzv-id=two-nodes",
        "RECIPE": str(recipe),
        "/shared/runs/NAME": str(out),
    }
    assert set(values) <= set(words), line  # the test follows the command as the README writes it
    words = [values.get(word, word) for word in words[1:]]
    launcher = [sys.executable, "-m", "torch.distributed.run"]
    return [[*launcher, *(w.replace("$NODE_RANK", str(rank)) for w in words)] for rank in (0, 1)]


@pytest.mark.slow
def test_the_readme_two_node_command_trains_like_one_process(
    tmp_path: Path, plain_recipe: Path, one_process: Path
) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out, env = tmp_path / "shared" / "run", _environment(tmp_path)
    nodes = [
        subprocess.Popen(c, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        for c in _two_node_commands(plain_recipe, out, port)
    ]
    outputs = [node.communicate(timeout=400)[0] for node in nodes]
    assert [node.returncode for node in nodes] == [0, 0], "\n".join(outputs)
    assert load_checkpoint(out / "checkpoints" / "finetune" / "final.safetensors").meta["world_size"] == 2
    assert _rows(out) == _rows(one_process)
    assert max_difference(final_weights(one_process), final_weights(out)) <= TOLERANCE
