"""glibc's heap kept for the tensors a process allocates again and again.

glibc serves an allocation above its mmap threshold (128 KiB at first, raised to the size
of a freed mmapped block, but only up to what it has seen freed) with a fresh mmap, and
gives it back on free; heap memory above the trim threshold goes back to the system too.
Algorithm 1 for a container's 25 robots in a 100-robot team allocates about ten 2 MB
tensors a tick, each then faulted in page by page: 7.0 ms a call where the same arithmetic
in reused memory takes 3.2 (docs/scale.md). Here blocks up to 64 MiB come from the heap
and up to 64 MiB of freed heap is kept: a process's resident memory grows by at most the
peak of its freed tensors, and one with small tensors (a robot alone in its process) is
unchanged. MALLOC_MMAP_THRESHOLD_ or MALLOC_TRIM_THRESHOLD_ in the environment win.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os

_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # malloc.h
KEEP_BYTES = 64 << 20


def keep_freed_memory(keep_bytes: int = KEEP_BYTES) -> bool:
    """Set glibc's mmap and trim thresholds to `keep_bytes`; False where that is not glibc
    (or the environment sets them)."""
    if "MALLOC_MMAP_THRESHOLD_" in os.environ or "MALLOC_TRIM_THRESHOLD_" in os.environ:
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    return bool(mallopt(_M_MMAP_THRESHOLD, keep_bytes)) and bool(mallopt(_M_TRIM_THRESHOLD, keep_bytes))
