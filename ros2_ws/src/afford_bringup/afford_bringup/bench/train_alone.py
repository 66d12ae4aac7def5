"""One trainer's PPO iteration timed in a fresh Python process of its own, as `afford train`
runs it: nothing else of a benchmark (other trainers, their compiled graphs, their threads
and freed memory) shares its process. `afford bench train` and bench/train_ab.py both
measure this way."""

from __future__ import annotations

import json
import os
import subprocess
import sys

# The median of `iterations` after a warm-up (bench/train.py's _iterations). A checkout
# older than this module runs it too (train_ab), so it uses only what they all have.
_MEASURE = """
import argparse, json, os, sys
import torch
from afford_bringup.bench.train import _config, _iterations
from policies.mappo_train import Trainer
net, iterations, variant, quick = sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4] == "quick"
torch.set_num_threads(min(2, os.cpu_count() or 1))
trainer = Trainer(_config(argparse.Namespace(variant=variant, quick=quick), net=net, compile=not quick))
print(json.dumps(_iterations(trainer, iterations)))
"""


def measure(net: str, iterations: int, *, variant: str = "affordance", quick: bool = False,
            env: dict | None = None, where: str = "afford bench train") -> dict:  # fmt: skip
    """The compiled iteration of `net` (eager and 8 environments with `quick`) in a fresh
    process with `env` (default: this one's); a failed measurement exits with one error
    line naming `where`."""
    argv = [sys.executable, "-c", _MEASURE, net, str(iterations), variant, "quick" if quick else "full"]
    run = subprocess.run(argv, env=os.environ if env is None else env, capture_output=True, text=True)
    if run.returncode:
        last = (run.stderr.strip().splitlines() or ["no output"])[-1]
        print(f"afford: error: {where}: the measurement of the {net} network failed: {last}", file=sys.stderr)
        sys.exit(2)
    return json.loads(run.stdout.strip().splitlines()[-1])
