"""``letsmap experiment run`` over the engine's tiny real recipe: two seeds, one table."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from letsmap.cli import app

TINY_RECIPE = Path(__file__).resolve().parents[1] / "engine" / "tiny_real.toml"


def test_sweep_trains_each_seed_and_tabulates(tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(
        f'name = "tiny"\nbase = "{TINY_RECIPE}"\nseeds = [0, 1]\n'
        f'set = [\'data.cache="{cache}"\']\n'
        '[grid]\n"stages.1.optimizer.lr" = [0.01]\n'
    )
    out = tmp_path / "out"
    result = CliRunner().invoke(app, ["experiment", "run", str(sweep), "--out", str(out)])
    assert result.exit_code == 0, result.output
    records = [json.loads((out / "lr=0.01" / f"seed{s}" / "result.json").read_text()) for s in (0, 1)]
    assert all(0.0 <= r["metrics"]["miou"] <= 1.0 for r in records)
    assert records[0]["overrides"][-1] == "seed=0" and records[1]["overrides"][-1] == "seed=1"
    table = (out / "results.md").read_text()
    assert "| lr=0.01 | 2 |" in table
    rerun = CliRunner().invoke(app, ["experiment", "run", str(sweep), "--out", str(out)])
    assert rerun.exit_code == 0 and rerun.output.count("skipped") == 2
