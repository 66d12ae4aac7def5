"""Remove the shared-memory files Fast DDS leaves in /dev/shm when a process is killed.

Fast DDS holds a lock (flock) on `<segment>_el` for as long as a segment is in use, so a
segment whose lock can be taken belongs to nobody alive: the same test `fastdds shm clean`
makes. Segments still in use by any process, ours or not, are left alone.
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

SHM = Path("/dev/shm")


def _unused(lock_file: Path) -> bool:
    try:
        fd = os.open(lock_file, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return False
    else:
        fcntl.flock(fd, fcntl.LOCK_UN)
        return True
    finally:
        os.close(fd)


def clean_stale_shm(root: Path = SHM) -> list[str]:
    """Delete unused Fast DDS segments; returns the names removed."""
    removed = []
    for lock in sorted(root.glob("fastrtps_*_el")):
        if not _unused(lock):
            continue
        base = lock.name[: -len("_el")]
        for name in (base, lock.name, f"sem.{base}_mutex"):
            try:
                (root / name).unlink()
                removed.append(name)
            except FileNotFoundError:
                pass
    return removed
