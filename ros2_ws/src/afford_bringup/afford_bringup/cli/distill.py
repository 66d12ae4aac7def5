"""`afford distill`: a teacher policy's actions into a MAPPO actor (policies.distill)."""

from __future__ import annotations

from pathlib import Path

from afford_bringup.argtypes import count, positive
from afford_bringup.report import check_out
from sim_node.errors import ConfigError


def _distill(args) -> int:
    from dataclasses import replace

    from policies.distill import DistillConfig, distill
    from policies.registry import POLICY_NAMES, options_of

    from .size_studies import parse_sizes

    if args.teacher not in POLICY_NAMES or args.teacher == "mappo":
        raise ConfigError(f"--teacher: a built-in policy other than mappo, one of {', '.join(p for p in POLICY_NAMES if p != 'mappo')}")
    known = {o.name: o for o in options_of(args.teacher)}
    options = {}
    for text in args.teacher_option or ():
        key, sep, value = text.partition("=")
        if not sep or key not in known:
            raise ConfigError(f"--teacher-option: expected NAME=VALUE with NAME one of {', '.join(known) or '(none)'}, got {text!r}")
        options[key] = known[key].parse(value, f"--teacher-option {key}")
    given = {"teacher": args.teacher, "teacher_options": options}
    for name in ("iterations", "envs", "minutes", "seed", "lr", "lr_end", "teacher_iterations", "steps_per_iteration",
                 "keep", "eval_episodes"):
        if getattr(args, name) is not None:
            given[name] = getattr(args, name)
    if args.sizes:
        given["sizes"] = parse_sizes(args.sizes)
    config = replace(DistillConfig(), **given)
    out = Path(args.out)
    check_out(out, "--out")
    record = distill(args.init, out, config, progress=not args.no_progress)
    best = next(r for r in record["history"] if r["iteration"] == record["best_iteration"])
    said = ", ".join(f"{k} {v['steps']:.2f} ({v['vs_heuristic']:.3f} x heuristic)" for k, v in best.items() if isinstance(v, dict))
    print(f"{out}: the actor of iteration {record['best_iteration']} ({record['states']:,} labelled states): {said}")
    return 0


def add_verb(verbs) -> None:
    p = verbs.add_parser(
        "distill", help="train a MAPPO actor to act as a teacher policy does (DAgger)",
        description="Imitate a teacher policy (default rollout: the affordance heuristic improved by simulation) with"
        " the entity actor of a checkpoint, on a mix of team sizes; keeps the actor that did best against the"
        " affordance heuristic on validation scenarios (docs/generalization.md).",
    )  # fmt: skip
    p.add_argument("--init", required=True, metavar="PATH", help="the checkpoint whose actor learns (entity network)")
    p.add_argument("--out", required=True, metavar="PATH", help="the checkpoint to write")
    p.add_argument("--teacher", default="rollout", help="the policy imitated (default rollout)")
    p.add_argument("--teacher-option", dest="teacher_option", action="append", metavar="NAME=VALUE", help="a teacher option (repeat)")
    p.add_argument("--sizes", nargs="+", metavar="NxM", help="robots x targets of the mix (default 3x3 5x5 5x10 10x10 15x15 20x40)")
    p.add_argument("--iterations", type=count, help="DAgger iterations, one size each in turn (default 60)")
    p.add_argument("--teacher-iterations", dest="teacher_iterations", type=int, help="first iterations the teacher drives (default 6)")
    p.add_argument("--steps-per-iteration", dest="steps_per_iteration", type=count, help="gradient steps an iteration (default 150)")
    p.add_argument("--envs", type=count, help="environments of 5 robots an iteration (default 64)")
    p.add_argument("--lr", type=positive, help="Adam's step size (default 3e-4)")
    p.add_argument("--lr-end", dest="lr_end", type=positive, help="decay the step size to this over the iterations (cosine; default none)")
    p.add_argument("--keep", type=count, help="labelled states kept per size, the newest (default 60000)")
    p.add_argument("--eval-episodes", dest="eval_episodes", type=count, help="validation scenarios per size (default 50)")
    p.add_argument("--minutes", type=positive, help="stop after this long, keeping the best actor so far")
    p.add_argument("--seed", type=int, help="seed of the training scenarios (default 0)")
    p.add_argument("--no-progress", dest="no_progress", action="store_true", help="no progress lines")
    p.set_defaults(func=_distill)
