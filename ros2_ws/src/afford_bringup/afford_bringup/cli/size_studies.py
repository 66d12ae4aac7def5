"""`afford study generalization` and `afford study mixed-teams`: their flags on the study
verb, and how each is run (the studies themselves: afford_bringup.study.generalization,
afford_bringup.study.mixed_teams)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from sim_node.errors import ConfigError

STUDIES = ("generalization", "mixed-teams")
_OWN = {  # flag (dest) -> the studies that take it
    "episodes": STUDIES,
    "bound_time_limit": STUDIES,
    "actor": ("generalization",),
    "sizes": ("generalization",),
    "no_planners": ("generalization",),
    "checkpoint": ("mixed-teams",),
    "partners": ("mixed-teams",),
    "no_ros": ("mixed-teams",),
}
PARTNER_FLAGS = {"greedy": "greedy", "affordance": "affordance", "baseline": "baseline MAPPO"}


def add_flags(p) -> None:
    p.add_argument("--episodes", type=int, help="generalization, mixed-teams: unseen scenarios per size (default 500)")
    p.add_argument(
        "--bound-time-limit", dest="bound_time_limit", type=float,
        help="generalization, mixed-teams: seconds per MILP of a makespan bound (default 2)",
    )  # fmt: skip
    p.add_argument(
        "--actor", action="append", metavar="LABEL=CHECKPOINT",
        help="generalization: an actor to play (repeat for several; default the shipped affordance actor)",
    )  # fmt: skip
    p.add_argument("--sizes", nargs="+", metavar="NxM", help="generalization: robots x targets (default 3x3 5x5 5x10 10x10 15x15 20x40)")
    p.add_argument(
        "--no-planners", dest="no_planners", action="store_true", default=None,
        help="generalization: the heuristics and actors only (the planners and rollout take most of its time)",
    )  # fmt: skip
    p.add_argument("--checkpoint", help="mixed-teams: the affordance actor (default the shipped one)")
    p.add_argument(
        "--partners", nargs="+", choices=list(PARTNER_FLAGS),
        help="mixed-teams: the other policies of the mixed teams (baseline: baseline MAPPO; default all three)",
    )  # fmt: skip
    p.add_argument("--no-ros", dest="no_ros", action="store_true", default=None, help="mixed-teams: no ROS sample")


def refuse_foreign(args, paper_flags: tuple[str, ...]) -> None:
    """A flag of another study is an error, named (paper_flags: the paper study's dests)."""
    for dest, studies in _OWN.items():
        if getattr(args, dest, None) is not None and args.which not in studies:
            flag = "--" + dest.replace("_", "-")
            raise ConfigError(f"{flag}: a flag of `study {' / '.join(studies)}`, not of `study {args.which}`")
    if args.which in STUDIES:
        for dest in paper_flags:
            if getattr(args, dest, None) is not None and dest != "workers":
                raise ConfigError(f"--{dest.replace('_', '-')}: not a flag of `study {args.which}`")


def parse_sizes(values: list[str]) -> tuple[tuple[int, int], ...]:
    """--sizes 3x3 5x10 ... -> ((3, 3), (5, 10), ...), or a ConfigError naming the flag."""
    from policies.mappo_config import parse_sizes as parse

    try:
        return tuple(parse(",".join(values)))
    except ValueError as exc:
        raise ConfigError(f"--sizes: {exc}") from None


def _actors(values: list[str]) -> tuple[tuple[str, str], ...]:
    out = []
    for v in values:
        label, sep, path = v.partition("=")
        if not sep or not label or not path:
            raise ConfigError(f"--actor: expected LABEL=CHECKPOINT, got {v!r}")
        if not Path(path).is_file():
            raise ConfigError(f"--actor {label}: no such file {path}")
        out.append((label, path))
    if len({label for label, _ in out}) < len(out):
        raise ConfigError("--actor: two actors with one label")
    return tuple(out)


def run(args) -> int:
    """Run study generalization or mixed-teams from the parsed flags."""
    from ..study import generalization, mixed_teams

    module = generalization if args.which == "generalization" else mixed_teams
    settings = module.QUICK if args.quick else module.FULL
    given = {}
    if args.episodes is not None:
        if args.episodes < 1:
            raise ConfigError(f"--episodes: must be at least 1, got {args.episodes}")
        given["episodes"] = args.episodes
    if args.bound_time_limit is not None:
        if not args.bound_time_limit > 0:
            raise ConfigError(f"--bound-time-limit: must be positive, got {args.bound_time_limit}")
        given["bound_time_limit"] = args.bound_time_limit
    if args.workers is not None:
        if args.workers < 1:
            raise ConfigError("--workers must be at least 1")
        given["workers"] = args.workers
    if args.which == "generalization":
        if args.sizes:
            given["sizes"] = parse_sizes(args.sizes)
        if args.actor:
            given["actors"] = _actors(args.actor)
        if args.no_planners:
            given["planners"] = ()
    else:
        if args.checkpoint:
            if not Path(args.checkpoint).is_file():
                raise ConfigError(f"--checkpoint: no such file {args.checkpoint}")
            given["checkpoint"] = args.checkpoint
        if args.partners:
            partners = tuple(dict.fromkeys(PARTNER_FLAGS[p] for p in args.partners))
            given["partners"] = partners
            given["ros_partners"] = tuple(p for p in settings.ros_partners if p in partners) or partners[:1]
    settings = replace(settings, **given)
    from afford_bringup.report import check_out_dir

    out = Path(args.out)
    check_out_dir(out, "--out")
    extra = {"ros": not args.no_ros} if module is mixed_teams else {}
    module.run(out, settings, progress=not args.no_progress, **extra)
    print(f"wrote {out / 'report.md'}, {out / 'results.json'} and the plot")
    return 0
