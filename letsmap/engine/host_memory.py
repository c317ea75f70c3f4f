"""Host allocator setting for training loops: keep freed memory for reuse instead of returning it to the OS.

Every training step frees and allocates the same large CPU tensors again. glibc's malloc gives blocks
above its mmap threshold back to the kernel when they are freed, and trims the top of its heap, so the
next step faults every page of them in again (zero-filled by the kernel). On the quickstart that was
~22,000 page faults per step and a step 1.22x as long (``bench/bench_letsmap.py``, the allocator pairs).
Raising both thresholds lets malloc hand the freed blocks out again; peak memory stays the same, since
each step asks for the same blocks. Other allocators (jemalloc or tcmalloc through ``LD_PRELOAD``) and
a user's own ``MALLOC_*`` settings are left alone.
"""

from __future__ import annotations

import ctypes
import os
import platform
from typing import Literal

_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameter numbers (malloc.h)
_KEEP_BELOW = 1 << 30  # bytes: blocks up to 1 GiB come from the heap and stay there when freed
USER_SETTINGS = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "GLIBC_TUNABLES", "LD_PRELOAD")


def configure_host_allocator(setting: Literal["keep_freed", "system"]) -> bool:
    """Apply ``runtime.host_allocator``; true when malloc's thresholds were raised in this process.

    Nothing happens with "system", off glibc (macOS, Windows, musl) or where the user set up malloc.
    """
    if setting == "system" or platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    if any(os.environ.get(name) for name in USER_SETTINGS):
        return False
    libc = ctypes.CDLL(None)
    return bool(libc.mallopt(_M_MMAP_THRESHOLD, _KEEP_BELOW)) and bool(libc.mallopt(_M_TRIM_THRESHOLD, _KEEP_BELOW))
