"""runtime.host_allocator: glibc malloc keeps freed large blocks, so the next step faults (almost) no pages in."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys

import pytest

from letsmap.engine.host_memory import USER_SETTINGS, configure_host_allocator

GLIBC = platform.system() == "Linux" and platform.libc_ver()[0] == "glibc"

# A training step in miniature: five blocks of 8-40 MiB (96 MiB) allocated, filled and freed; three steps
# to settle, then the minor page faults of three more.
STEPS = """
import json, resource, sys, torch
from letsmap.engine.host_memory import configure_host_allocator
applied = configure_host_allocator(sys.argv[1])
def step():
    blocks = [torch.empty(mib * 2**18).fill_(1.0) for mib in (12, 16, 20, 40, 8)]
    return sum(float(block[0]) for block in blocks)
for _ in range(3):
    step()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(3):
    step()
print(json.dumps({"applied": applied, "faults": resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before}))
"""
PAGES = 3 * 96 * 2**20 // 4096  # the three steps' blocks, in 4 KiB pages


def step_faults(setting: str) -> dict[str, int]:
    env = {name: value for name, value in os.environ.items() if name not in USER_SETTINGS}  # the default malloc
    done = subprocess.run([sys.executable, "-c", STEPS, setting], capture_output=True, text=True, check=True, env=env)
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.slow
@pytest.mark.skipif(not GLIBC, reason="the setting is glibc's malloc")
def test_keep_freed_reuses_freed_blocks_the_system_setting_faults_them_in_again() -> None:
    kept, system = step_faults("keep_freed"), step_faults("system")
    assert kept["applied"] and not system["applied"]
    assert system["faults"] > 0.3 * PAGES  # measured 42-60 %: the larger blocks are mmap'd afresh every step
    assert kept["faults"] < 0.15 * PAGES  # measured 0-7 %


def test_system_and_user_settings_are_left_alone(monkeypatch: pytest.MonkeyPatch) -> None:
    assert not configure_host_allocator("system")
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "1000000")
    assert not configure_host_allocator("keep_freed")
