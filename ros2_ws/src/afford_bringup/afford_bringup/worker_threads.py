"""Spawned worker processes of one thread each (the study's runs, bench train's side by
side runs): two one-thread runs on this 2-core machine beat one run on two threads."""

from __future__ import annotations

import contextlib
import os


@contextlib.contextmanager
def one_omp_thread():
    """The spawned children must not each start a thread per core (OMP reads this at
    import); the caller's environment is restored afterwards."""
    before = os.environ.get("OMP_NUM_THREADS")
    os.environ["OMP_NUM_THREADS"] = "1"
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("OMP_NUM_THREADS", None)
        else:
            os.environ["OMP_NUM_THREADS"] = before


def one_torch_thread() -> None:
    """A worker's initializer: torch's intra-op pool of one thread."""
    import torch

    torch.set_num_threads(1)
