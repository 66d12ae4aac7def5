"""`python -m afford_bringup.bench.train_ab BEFORE [AFTER]`: `afford bench train`'s compiled
PPO iteration (TrainConfig's defaults: 5 robots x 5 targets, 128 environments x 15 steps,
10 epochs, one minibatch, the update on the default threads), paper and entity networks,
of the checkout at BEFORE against AFTER's (default: this one), e.g. BEFORE a `git worktree
add` of an older commit. Each measurement runs in a process of its own, before and after in
turn (A/B/A/B), so what a change sets process-wide (its allocator, its threads) is measured
too, and the machine's drift falls on both sides alike."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from . import train_alone

PACKAGES = ("policies", "sim_node", "afford_nodes", "ros2_ws/src/afford_bringup")


def measure(root: Path, net: str, iterations: int) -> dict:
    # (as a fresh Python process starts: glibc's settings are what each side's code sets)
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    env["PYTHONPATH"] = os.pathsep.join(str(root / p) for p in PACKAGES)
    return train_alone.measure(net, iterations, env=env, where=str(root))


def main(argv=None) -> None:
    from afford_bringup.argtypes import count

    here = Path(__file__).resolve().parents[5]
    parser = argparse.ArgumentParser(prog="python -m afford_bringup.bench.train_ab", description=__doc__.split("\n\n")[0])
    parser.add_argument("before", type=Path, help="the checkout measured first in each round")
    parser.add_argument("after", type=Path, nargs="?", default=here, help="the checkout against it (default: this one)")
    parser.add_argument("--rounds", type=count, default=2, help="before/after pairs per network (default 2)")
    parser.add_argument("--net", choices=["paper", "entity", "both"], default="both", help="the network(s) (default both)")
    parser.add_argument("--iterations", type=count, default=10, help="timed iterations per measurement (default 10)")
    args = parser.parse_args(argv)
    for root in (args.before, args.after):
        if not (root / "policies" / "policies" / "mappo_train.py").is_file():
            print(f"afford: error: {root}: not a checkout of this project (no policies/policies/mappo_train.py)", file=sys.stderr)
            sys.exit(2)
    for net in ("paper", "entity") if args.net == "both" else (args.net,):
        for k in range(args.rounds):
            rows = {side: measure(root, net, args.iterations) for side, root in (("before", args.before), ("after", args.after))}
            b, a = rows["before"], rows["after"]
            print(f"{net:6s} round {k + 1}: before {b['env_steps_per_s']:6.0f} env steps/s (rollout {b['rollout_s'] * 1e3:.0f} ms,"
                  f" update {b['update_s'] * 1e3:.0f} ms), after {a['env_steps_per_s']:6.0f} (rollout {a['rollout_s'] * 1e3:.0f} ms,"
                  f" update {a['update_s'] * 1e3:.0f} ms): {a['env_steps_per_s'] / b['env_steps_per_s']:.2f}x", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
