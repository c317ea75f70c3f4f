"""bench/gpu_check.py, the device check, runs on the CPU in its smoke-test form and refuses to pretend without CUDA."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

SCRIPT = Path(__file__).resolve().parents[2] / "bench" / "gpu_check.py"
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}


@pytest.mark.slow
def test_the_smoke_test_form_trains_both_steps_in_bf16_and_writes_its_page(tmp_path: Path) -> None:
    command = [sys.executable, str(SCRIPT), "--device", "cpu", "--quick", "--out", str(tmp_path)]
    done = subprocess.run(command, capture_output=True, text=True, env=ENV, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    page = (tmp_path / "gpu_check.md").read_text()
    for row in ("| pretrain step, bf16 |", "| finetune step, bf16 |"):
        line = next(line for line in page.splitlines() if line.startswith(row))
        assert line.endswith("| finite | True |"), line


@pytest.mark.slow
@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
def test_without_cuda_the_check_says_so_and_fails(tmp_path: Path) -> None:
    done = subprocess.run([sys.executable, str(SCRIPT), "--out", str(tmp_path)], capture_output=True, text=True,
                          env=ENV, timeout=120)  # fmt: skip
    assert done.returncode == 1 and "no CUDA device" in done.stderr and not (tmp_path / "gpu_check.md").exists()
