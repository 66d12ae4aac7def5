"""`afford bench WHAT`: benchmarks that print figures (and write them with --json). Each
benchmark is a module of afford_bringup.bench with its own options (add_options) and
run(args) -> dict, so `afford bench ros --help` lists only what ros takes."""

from __future__ import annotations

import importlib

from afford_bringup.report import check_out, write_json

BENCHMARKS = {
    "ros": ("afford_bringup.bench.ros", "lockstep ticks per second of ROS teams, in processes and single-process"),
    "env": ("afford_bringup.bench.env", "batched world env steps per second beside VMAS and mpe2"),
    "planners": ("afford_bringup.bench.planners", "the paper's Table 4 experiments x five target patterns"),
    "record": ("afford_bringup.bench.record", "the recorder's cost on lockstep ticks per second"),
    "train": ("afford_bringup.bench.train", "env steps per second of a full PPO iteration, a profile, and the machine's bound"),
    "scale": ("afford_bringup.bench.scale", "team sizes against real time: rates, latency, messages, CPU and memory per tick"),
}


USES_ROS = {"ros", "record", "scale"}  # the benchmarks that start ROS nodes


def _run(args) -> int:
    check_out(args.json)
    write_json(args.json, importlib.import_module(BENCHMARKS[args.what][0]).run(args))
    return 0


def add_verbs(verbs) -> None:
    p = verbs.add_parser("bench", help="benchmarks that print figures", description="Benchmarks that print figures.")
    which = p.add_subparsers(dest="what", required=True, metavar="WHAT")
    for name, (module, text) in BENCHMARKS.items():
        q = which.add_parser(name, help=text, description=text[0].upper() + text[1:] + ".")
        importlib.import_module(module).add_options(q)
        q.add_argument("--json", metavar="PATH", help="write the figures here")
        q.set_defaults(func=_run, ros=name in USES_ROS)
