"""`afford train`, `afford eval`, `afford curves`, `afford study`: MAPPO training,
evaluation on unseen scenarios, training curves, the paper's results section."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from afford_bringup.argtypes import count, positive
from afford_bringup.evaluation import EVAL_SEED_BASE, bound_ratios, evaluate
from afford_bringup.report import check_out, check_out_dir, write_json
from sim_node.errors import ConfigError

from .policy_flags import add_policy_flags, policy_values


def _train(args) -> int:
    from policies.mappo_config import TRAIN_OPTIONS, TrainConfig
    from policies.mappo_train import planned_steps, resumed_config, train

    given = {o.name: getattr(args, o.name) for o in TRAIN_OPTIONS if getattr(args, o.name, None) is not None}
    done = updates = 0
    if args.resume:
        from policies import mappo_checkpoint as ckpt

        config, notes = resumed_config(args.resume, given)
        for note in notes:
            print(f"note: {note}", file=sys.stderr)
        saved = ckpt.load(args.resume)
        done, updates = saved["env_steps"], saved.get("updates", 0)
    else:
        config = TrainConfig(**given).validate()
    out = Path(args.out or args.resume or f"runs/{config.variant}_seed{config.seed}.pt")
    for path, flag in ((out, "--out"), (Path(args.log) if args.log else None, "--log")):
        if path is not None and path.parent != Path("") and not path.parent.exists():
            path.parent.mkdir(parents=True, exist_ok=True)  # runs/ by default
        check_out(path, flag)
    end = planned_steps(config, done, updates)
    if done and config.total_steps <= done:
        print(
            f"note: {args.resume} has {done:,} env steps, the --steps total ({config.total_steps:,}) or more; nothing to"
            " train (a larger --steps trains on)",
            file=sys.stderr,
        )
    elif end != max(config.total_steps, done) and not config.sizes:
        print(
            f"note: --steps {config.total_steps:,} is not a whole number of updates ({config.steps_per_update:,} env steps"
            f" each: --envs x --rollout); training to {end:,}",
            file=sys.stderr,
        )
    history = train(config, out, log=args.log, resume=args.resume, progress=not args.no_progress)
    last = history[-1]
    argmax = f", argmax {last['argmax_targets']:.2f} in {last['argmax_steps']:.1f}" if "argmax_targets" in last else ""
    print(
        f"{config.variant} ({config.net} network): {last['env_steps']} env steps, {last['wall_s']:.0f} s; sampled actions"
        f" {last['sample_targets']:.2f}/{config.targets} targets in {last['sample_steps']:.1f} steps{argmax}"
    )
    print(f"checkpoint {out}, log {Path(args.log) if args.log else out.with_suffix('.csv')}")
    return 0


def add_option_flags(parser, options) -> None:
    """One flag per Option: a switch for a bool (--no-NAME when it defaults on), else a
    value checked by the Option itself; each help says the default once. Every flag's
    value is None when not given, so a caller can tell what the user set."""
    for opt in options:
        flag = opt.flag
        if opt.type is bool:
            action = "store_false" if opt.default else "store_true"
            said = f"turn off (it is on by default): {opt.help}" if opt.default else opt.help
            parser.add_argument(flag, dest=opt.name, action=action, default=None, help=said)
            continue
        metavar = "{" + ",".join(opt.choices) + "}" if opt.choices else flag.removeprefix("--").replace("-", "_").upper()
        shown = f"{opt.default:g}" if opt.type is float else opt.default
        said = f"{opt.help} (default {shown})" if shown != "" else opt.help  # an empty default: the help says what it means
        parser.add_argument(flag, dest=opt.name, type=_parsed_by(opt), metavar=metavar, default=None, help=said)


def _parsed_by(opt):
    def parse(text: str):
        try:
            return opt.parse(text, opt.flag)
        except ConfigError as exc:  # argparse says which flag; the Option what is wrong
            raise argparse.ArgumentTypeError(str(exc).removeprefix(f"{opt.flag}: ")) from None

    parse.__name__ = opt.type.__name__
    return parse


def scenarios_for_eval(args, robots: int, targets: int, world: str = "continuous"):
    from sim_node.scenario import generate_continuous, load

    if args.scenarios:
        files = sorted(Path(args.scenarios).glob("*.json"))
        if not files:
            raise ConfigError(f"{args.scenarios}: no scenario JSON files there")
        return [load(f) for f in files]
    return [generate_continuous(robots, targets, seed=args.seed + k, world=world) for k in range(args.episodes)]


def _eval(args) -> int:
    from policies.registry import check_plays, make_policy
    from sim_node.rewards import RewardConfig

    checkpoint = getattr(args, "opt_checkpoint", None)
    if not checkpoint and not args.policy:
        raise ConfigError("give --checkpoint PATH (a MAPPO actor) or --policy NAME")
    name = args.policy or "mappo"
    check_out(args.json)
    robots, targets, rewards, label, world = args.robots, args.targets, RewardConfig(), name, args.world
    # Built first: a bad name, option or checkpoint fails before any work.
    policy = make_policy(name, policy_values(args, name))
    if name == "mappo":
        config = policy.config
        robots, targets = robots or config.robots, targets or config.targets
        rewards = config.rewards()
        world = world or config.world
        label = f"mappo ({config.variant}, {Path(checkpoint).name})"
    robots, targets = robots or 5, targets or 5
    if args.scenarios and args.world:
        raise ConfigError("--world: the scenario files say their world; give --world or --scenarios")
    scenarios = scenarios_for_eval(args, robots, targets, world or "continuous")
    for world in sorted({s.world for s in scenarios}):
        check_plays(policy, world, args.scenarios or "the evaluation scenarios")
    result = evaluate(policy, scenarios, rewards, progress=not args.no_progress)
    worlds = {s.world for s in scenarios}
    if not args.no_bound and worlds == {"continuous"}:
        result.update(bound_ratios(scenarios, result["episode_steps"], args.bound_time_limit, not args.no_progress))
    result["policy"] = label
    result["actions"] = "sampled" if getattr(policy, "sample", False) else "argmax"
    result["seed"] = None if args.scenarios else args.seed
    result["world"] = ", ".join(sorted({s.world for s in scenarios}))
    print(f"{'policy':<40} {'target rate':>11} {'avg steps':>9} {'avg reward':>10} {'exec time (s)':>13}")
    print(
        f"{label:<40} {100 * result['target_rate']:>10.1f}% {result['avg_steps']:>9.1f} {result['avg_reward']:>10.2f}"
        f" {result['exec_time_s']:>7.3f} +- {result['exec_time_std_s']:.3f}"
    )
    print(f"{result['episodes']} episodes, {result['actions']} actions")
    if "bound_ratio_mean" in result:
        print(
            f"steps / makespan lower bound: mean {result['bound_ratio_mean']:.3f}, worst {result['bound_ratio_worst']:.2f}"
            f" (mean bound {result['bound_mean']:.2f} steps; docs/generalization.md)"
        )
    elif not args.no_bound:
        print(f"no makespan bound for {', '.join(sorted(worlds))} scenarios (continuous ones only)")
    write_json(args.json, result)
    return 0


def _curves(args) -> int:
    from afford_bringup.viz.curves import plot_curves, read_log, thresholds_table

    check_out(args.out, "--out")
    check_out(args.json)
    labels = args.label or [Path(p).stem for p in args.logs]
    if len(labels) != len(args.logs):
        raise ConfigError(f"--label: {len(labels)} labels for {len(args.logs)} logs")
    logs = {label: read_log(path) for label, path in zip(labels, args.logs)}
    plot_curves(logs, args.out, x=args.x, mode=args.mode)
    table = thresholds_table(logs, args.mode)
    print(f"{'run':<24} {'4.75 targets':>20} {'100 steps':>20} {'reward 20':>20}   (env steps / wall s)")
    for label, row in table.items():
        cells = [f"{s:.0f} / {w:.0f}" if s is not None else "not reached" for s, w in row.values()]
        print(f"{label:<24} " + " ".join(f"{c:>20}" for c in cells))
    print(f"wrote {args.out}")
    write_json(args.json, {k: {m: {"env_steps": s, "wall_s": w} for m, (s, w) in v.items()} for k, v in table.items()})
    return 0


def _study(args) -> int:
    from dataclasses import replace

    from afford_bringup.study.plan import FULL, QUICK
    from afford_bringup.study.runner import run_study

    from . import size_studies

    size_studies.refuse_foreign(args, ("seeds", "steps", "side_steps"))
    if args.which in size_studies.STUDIES:
        return size_studies.run(args)
    if args.which == "claim":
        from afford_bringup.study import claim

        settings = claim.QUICK if args.quick else claim.FULL
        if args.side_steps is not None or args.seeds is not None:
            raise ConfigError(f"{'--seeds' if args.seeds is not None else '--side-steps'}: a flag of `study paper`")
        given = {k: getattr(args, k) for k in ("steps", "workers") if getattr(args, k) is not None}
    else:
        settings = QUICK if args.quick else FULL
        given = {k: getattr(args, k) for k in ("seeds", "steps", "side_steps", "workers") if getattr(args, k) is not None}
    settings = replace(settings, **given)
    if getattr(settings, "seeds", 1) < 1 or settings.workers < 1:
        raise ConfigError("--seeds and --workers must be at least 1")
    out = Path(args.out)
    check_out_dir(out, "--out")
    saved = out / "settings.json"
    if saved.exists():
        import json

        before, now = json.loads(saved.read_text()), settings.to_dict()
        # More env steps extend the runs from their checkpoints; anything else is another study.
        grows = ("steps", "side_steps")
        changed = sorted(k for k in set(before) | set(now) if before.get(k) != now.get(k))
        refused = [k for k in changed if k not in grows or now[k] < before.get(k, 0)]
        if refused:
            raise ConfigError(
                f"{out}: a study with other settings is there ({', '.join(refused)} differ); resume it with the"
                " same flags (or more --steps / --side-steps to train its runs further) or choose another --out"
            )
    if args.which == "claim":
        from afford_bringup.study.runner import run_claim

        results = run_claim(out, settings, progress=not args.no_progress)
        print(results["verdict"])
        print(f"wrote {out / 'report.md'} and {out / 'results.json'} ({len(results['runs'])} runs)")
        return 0
    results = run_study(out, settings, progress=not args.no_progress)
    print(f"wrote {out / 'report.md'} and {out / 'results.json'} ({len(results['runs'])} runs)")
    return 0


def add_verbs(verbs) -> None:
    from policies.mappo_config import TRAIN_OPTIONS

    from . import distill, size_studies

    p = verbs.add_parser(
        "train", help="train MAPPO on the batched continuous world",
        description="Train MAPPO (one of the paper's four variants); defaults are the paper's hyperparameters"
        " (docs/mappo.md says how each is read).",
    )  # fmt: skip
    add_option_flags(p, TRAIN_OPTIONS)
    p.add_argument("--out", metavar="PATH", help="checkpoint file (default runs/VARIANT_seedS.pt; with --resume, that file)")
    p.add_argument("--log", metavar="PATH", help="evaluation log CSV, a JSON copy beside it (default: beside --out)")
    p.add_argument(
        "--resume", metavar="PATH",
        help="continue training from this checkpoint, with its settings (--steps is the new total; another value of a"
        " hyperparameter is applied with a note; of the variant, network, team or world, refused)",
    )  # fmt: skip
    p.add_argument("--no-progress", dest="no_progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_train)
    distill.add_verb(verbs)

    p = verbs.add_parser(
        "eval", help="evaluate a checkpoint or a policy on unseen scenarios",
        description="Evaluate on scenarios never used in training (seeds from 1000000, or a folder of files).",
    )  # fmt: skip
    p.add_argument("--policy", help="a policy instead of a checkpoint: greedy, affordance, ..., or module:Class")
    p.add_argument("--episodes", type=count, default=500, help="scenarios to evaluate on (default 500)")
    p.add_argument("--seed", type=int, default=EVAL_SEED_BASE, help=f"first scenario seed (default {EVAL_SEED_BASE})")
    p.add_argument("--scenarios", metavar="DIR", help="evaluate on these scenario JSON files instead")
    p.add_argument("--robots", type=count, help="team size (default: the checkpoint's, else 5)")
    p.add_argument("--targets", type=count, help="targets (default: the checkpoint's, else 5)")
    p.add_argument(
        "--world", choices=["continuous", "mpe"], help="world of the generated scenarios (default: the checkpoint's, else continuous)"
    )
    p.add_argument("--json", metavar="PATH", help="write the figures here")
    p.add_argument(
        "--no-bound", dest="no_bound", action="store_true",
        help="skip the steps' ratio to each scenario's makespan lower bound (seconds a scenario at large teams)",
    )  # fmt: skip
    p.add_argument(
        "--bound-time-limit", dest="bound_time_limit", type=positive, default=2.0,
        help="seconds per MILP of a makespan bound (default 2)",
    )  # fmt: skip
    p.add_argument("--no-progress", dest="no_progress", action="store_true", help="no progress bar")
    add_policy_flags(p, "the policy (--checkpoint alone: a MAPPO actor)")
    p.set_defaults(func=_eval)

    p = verbs.add_parser(
        "curves", help="plot training logs like the paper's Figure 2",
        description="Plot targets visited, episode length and reward of training logs; print when each run reached"
        " the paper's thresholds.",
    )  # fmt: skip
    p.add_argument("logs", nargs="+", help="training log CSV files (afford train writes them)")
    p.add_argument("--label", nargs="+", help="one label per log (default: file names)")
    p.add_argument("--x", choices=["env_steps", "wall_s"], default="env_steps", help="the x axis (default env_steps)")
    p.add_argument("--mode", choices=["sample", "argmax"], default="sample", help="which evaluation to plot (default sample)")
    p.add_argument("--out", required=True, metavar="FILE.png", help="the plot to write")
    p.add_argument("--json", metavar="PATH", help="write the thresholds table here")
    p.set_defaults(func=_curves)

    p = verbs.add_parser(
        "study", help="the paper's results section, its central claim, generalization, mixed teams (train, test, report)",
        description="Train and evaluate every model of the paper's results section (Tables 1-3, Figures 2, 4, 5, the"
        " mpe world, the critic ablation) and write OUT/report.md and OUT/results.json. Resumes what a previous call"
        " left unfinished.",
    )  # fmt: skip
    p.add_argument("which", choices=["paper", "claim", "generalization", "mixed-teams"],
                   help="paper: the paper's results section; claim: does the affordance observation halve the samples"
                        " (network x observation, then one factor at a time; docs/claim.md); generalization: actors"
                        " against the heuristics at every team size; mixed-teams: k MAPPO robots with 5 - k of another"
                        " policy (docs/generalization.md)")  # fmt: skip
    p.add_argument("--out", required=True, metavar="DIR", help="the study's folder (runs, tests, report)")
    p.add_argument("--quick", action="store_true", help="a tiny version end to end (minutes; for tests)")
    p.add_argument("--seeds", type=int, help="training seeds per model (default 3)")
    p.add_argument("--steps", type=int, help="env steps per run of the main variants (more than before: the runs go on)")
    p.add_argument(
        "--side-steps", dest="side_steps", type=int,
        help="env steps per run of the mpe, ablation and step-bonus models (more than before: the runs go on)",
    )  # fmt: skip
    p.add_argument("--workers", type=int, help="runs trained (or bounds solved) side by side (default 2, one core each)")
    size_studies.add_flags(p)
    p.add_argument("--no-progress", dest="no_progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_study)
