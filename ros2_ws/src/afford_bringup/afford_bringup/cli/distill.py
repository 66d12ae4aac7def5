"""`afford distill`: a teacher policy's actions into a MAPPO actor (policies.distill)."""

from __future__ import annotations

from pathlib import Path

from afford_bringup.argtypes import count, positive
from afford_bringup.report import check_out
from sim_node.errors import ConfigError


def _distill(args) -> int:
    from dataclasses import replace

    from policies.distill import distill
    from policies.distill_config import DistillConfig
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
    if args.balance:
        given["balance"] = True
    for name in TUNED:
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


# the DistillConfig fields that are flags of their own (--name-with-dashes), each default from it
TUNED = ("iterations", "teacher_iterations", "steps_per_iteration", "envs", "lr", "lr_end", "keep", "eval_episodes",
         "eval_every", "hidden", "minutes", "seed")  # fmt: skip


def add_verb(verbs) -> None:
    from policies.distill_config import SIZES, DistillConfig

    d = DistillConfig()
    p = verbs.add_parser(
        "distill", help="train a MAPPO actor to act as a teacher policy does (DAgger)",
        description="Imitate a teacher policy (default rollout: the affordance heuristic improved by simulation) with"
        " the entity actor of a checkpoint, on a mix of team sizes; keeps the actor that did best against the"
        " affordance heuristic on validation scenarios (docs/generalization.md).",
    )  # fmt: skip
    p.add_argument("--init", required=True, metavar="PATH", help="the checkpoint whose actor learns (entity network)")
    p.add_argument("--out", required=True, metavar="PATH", help="the checkpoint to write")
    p.add_argument("--teacher", default=d.teacher, help=f"the policy imitated (default {d.teacher})")
    p.add_argument("--teacher-option", dest="teacher_option", action="append", metavar="NAME=VALUE", help="a teacher option (repeat)")
    p.add_argument("--sizes", nargs="+", metavar="NxM", help=f"robots x targets of the mix (default {' '.join(f'{n}x{m}' for n, m in SIZES)})")
    p.add_argument("--iterations", type=count, help=f"DAgger iterations, one size each in turn (default {d.iterations})")
    p.add_argument("--teacher-iterations", dest="teacher_iterations", type=int,
                   help=f"first iterations the teacher drives (default {d.teacher_iterations})")  # fmt: skip
    p.add_argument("--steps-per-iteration", dest="steps_per_iteration", type=count,
                   help=f"gradient steps an iteration (default {d.steps_per_iteration})")  # fmt: skip
    p.add_argument("--envs", type=count, help=f"environments of 5 robots an iteration (default {d.envs})")
    p.add_argument("--lr", type=positive, help=f"Adam's step size (default {d.lr:g})")
    p.add_argument("--lr-end", dest="lr_end", type=positive, help="decay the step size to this over the iterations (cosine; default none)")
    p.add_argument("--keep", type=count, help=f"labelled states kept per size, the newest (default {d.keep})")
    p.add_argument("--eval-episodes", dest="eval_episodes", type=count, help=f"validation scenarios per size (default {d.eval_episodes})")
    p.add_argument("--eval-every", dest="eval_every", type=count, help=f"iterations between validations (default {d.eval_every})")
    p.add_argument("--hidden", type=count,
                   help="first widen the actor (and critic) to this many units a layer, computing the same function (Net2Net)")
    p.add_argument("--balance", action="store_true", default=None,
                   help="each size of --sizes weighs the same in training whatever its robot count (a size named twice, twice);"
                   " training starts once every size has labelled states")  # fmt: skip
    p.add_argument("--minutes", type=positive, help="stop after this long, keeping the best actor so far")
    p.add_argument("--seed", type=int, help=f"seed of the training scenarios (default {d.seed})")
    p.add_argument("--no-progress", dest="no_progress", action="store_true", help="no progress lines")
    p.set_defaults(func=_distill)
