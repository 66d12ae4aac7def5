"""glibc's heap kept for the tensors a process allocates again and again.

glibc serves an allocation above its mmap threshold (128 KiB at first, raised to the size
of a freed mmapped block, but only up to what it has seen freed) with a fresh mmap, and
gives it back on free; heap memory above the trim threshold goes back to the system too.
Algorithm 1 for a container's robots allocates several MB-sized tensors a tick, each then
faulted in page by page, twice the arithmetic's own time (docs/scale.md). Here blocks up to 64 MiB come from the heap
and up to 64 MiB of freed heap is kept: a process's resident memory grows by at most the
peak of its freed tensors, and one with small tensors (a robot alone in its process) is
unchanged. The `afford` command and every node process set it (an eager PPO update's
large tensors gain too: docs/mappo.md); MALLOC_MMAP_THRESHOLD_ or MALLOC_TRIM_THRESHOLD_ in the
environment win, and AFFORD_KEEP_FREED_MEMORY=0 leaves glibc as it is (to compare, or to
give memory back at once).
"""

from __future__ import annotations

import ctypes
import gc
import os

_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # malloc.h
KEEP_BYTES = 64 << 20


def keep_freed_memory(env=os.environ) -> bool:
    """Set glibc's mmap and trim thresholds to KEEP_BYTES in this process, and put them in
    `env` for the processes it starts (nodes, training workers: glibc reads them there at
    start). False where the environment has them already (glibc took them at this
    process's start), says AFFORD_KEEP_FREED_MEMORY=0, or this is not glibc."""
    if "MALLOC_MMAP_THRESHOLD_" in env or "MALLOC_TRIM_THRESHOLD_" in env or env.get("AFFORD_KEEP_FREED_MEMORY") == "0":
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt  # the C library this process runs on
    except (OSError, AttributeError):
        return False
    if not (mallopt(_M_MMAP_THRESHOLD, KEEP_BYTES) and mallopt(_M_TRIM_THRESHOLD, KEEP_BYTES)):
        return False
    env["MALLOC_MMAP_THRESHOLD_"] = env["MALLOC_TRIM_THRESHOLD_"] = str(KEEP_BYTES)
    return True


def freeze_startup_objects() -> None:
    """Python's full (generation 2) collections scan every object the collector tracks: in a
    node process that is rclpy's, numpy's and torch's, and one such scan mid-episode can
    outlast a 10 Hz tick. Called once the nodes are built: what exists
    then is moved out of the collector's reach for good (gc.freeze), so later collections
    scan only what came after. (Garbage found now is collected first; a cycle of the frozen
    objects that becomes garbage later is never freed: the nodes and imports, which live
    as long as the process.)"""
    gc.collect()
    gc.freeze()
