"""The `afford` verbs of recording: record, replay, bag {info,repair}, render."""

from __future__ import annotations

from pathlib import Path

from afford_bringup.argtypes import positive
from afford_bringup.report import check_out, check_out_dir, write_json
from sim_node.errors import ConfigError

from .policy_flags import add_policy_flags, flag_value, given_flags, policy_values


def _qos_text(profiles: list[dict]) -> str:
    if not profiles:
        return "-"
    p = profiles[0]
    latched = ", latched" if p.get("durability") == "transient_local" else ""
    more = f" (+{len(profiles) - 1} publishers)" if len(profiles) > 1 else ""
    # The ROS graph reports no publisher's history depth (0): say one only where known.
    depth = f", depth {p['depth']}" if p.get("depth") else ""
    return f"{p.get('reliability', '?')}{latched}{depth}{more}"


def bag_info(path: str) -> dict:
    """A bag's topics, counts, QoS and episode summaries; for a bag that was not closed,
    what `afford bag repair` would keep of it."""
    from afford_bringup.bags.format import BagReader, NotClosedError, episode_summaries

    try:
        reader = BagReader(path)
    except NotClosedError:
        from afford_bringup.bags.journal import scan

        found = scan(path)
        topics, episodes = found["topics"], []
        head = {"path": path, "file": str(found["file"]), "complete": False, "messages": found["messages"],
                "start_ns": found["start_ns"], "duration_s": (found["end_ns"] - found["start_ns"]) / 1e9}  # fmt: skip
    else:
        topics, episodes = reader.topics, episode_summaries(reader)
        head = {"path": str(reader.path), "file": str(reader.file), "complete": True, "messages": reader.message_count,
                "start_ns": reader.start_ns, "duration_s": reader.duration_ns / 1e9}  # fmt: skip
    return {
        **head,
        "topics": [
            {"name": t.name, "type": t.type, "count": t.count, "qos": t.qos, "type_hash": t.type_hash}
            for t in sorted(topics.values(), key=lambda t: t.name)
        ],
        "episodes": episodes,
    }


def info_table(info: dict) -> str:
    state = "complete" if info["complete"] else "not closed: what afford bag repair would keep of it"
    lines = [
        f"bag       {info['path']}",
        f"file      {Path(info['file']).name} ({state})",
        f"messages  {info['messages']}",
        f"duration  {info['duration_s']:.3f} s",
        f"{'topic':<24} {'type':<38} {'count':>6}  qos",
    ]
    for t in info["topics"]:
        lines.append(f"{t['name']:<24} {t['type']:<38} {t['count']:>6}  {_qos_text(t['qos'])}")
    for e in info["episodes"]:
        credit = ", ".join(f"{k} {v}" for k, v in (e.get("credit") or {}).items())
        lines.append(
            f"episode {e.get('episode', '?')}: {e.get('targets_completed')}/{e.get('targets_total')} targets,"
            f" {e.get('steps')} steps, makespan {e.get('makespan')}; credit {credit}"
        )
    if not info["episodes"]:
        lines.append("no episode summary (/diagnostics afford/episode) in this bag")
    return "\n".join(lines)


def _record(args) -> int:
    from afford_bringup.bags.recorder import record

    check_out_dir(args.out, "--out", new=True)

    def recording(topics):
        print(f"recording into {args.out}: {len(topics)} topics so far, more as they appear (Ctrl-C to stop)", flush=True)

    path, counts = record(args.out, args.topics, duration_s=args.duration, on_recording=recording)
    print(info_table(bag_info(str(path))))
    return 0


def _bag_info(args) -> int:
    check_out(args.json)
    info = bag_info(args.bag)
    print(info_table(info))
    write_json(args.json, info)
    return 0


def _bag_repair(args) -> int:
    from afford_bringup.bags.journal import repair

    bag = Path(args.bag)
    if bag.exists():  # it is rewritten in place
        check_out_dir(bag.parent if bag.is_file() else bag, "bag repair")
    path, kept, complete = repair(args.bag)
    note = "it was closed; rewritten" if complete else "recovered up to its last complete record"
    print(f"{path}: {kept} messages kept ({note}); metadata.yaml written")
    return 0


def _replay(args) -> int:
    import sys

    check_out(args.json)
    if args.as_robot:
        return _counterfactual(args)
    if args.policy or given_flags(args):
        raise ConfigError("--policy and its options go with --as ROBOT (counterfactual replay)")
    from afford_bringup.bags.format import BagReader, episode_summaries
    from afford_bringup.bags.replayer import replay

    result = replay(
        args.bag, args.topics, rate=args.rate, loop=args.loop, wait_subscribers_s=args.wait_for_subscribers or 0.0,
        progress=lambda line: print(line, file=sys.stderr, flush=True),
    )  # fmt: skip
    result["episodes"] = episode_summaries(BagReader(args.bag)) if "/diagnostics" in result["topics"] else []
    print(
        f"replayed {result['published']} messages on {len(result['topics'])} topics in {result['wall_time_s']:.2f} s"
        f" (bag {result['bag_duration_s']:.2f} s at rate {args.rate:g})" + (", interrupted" if result["interrupted"] else "")
    )
    write_json(args.json, result)
    return 130 if result["interrupted"] and not args.loop else 0


def _counterfactual(args) -> int:
    from afford_bringup.bags.counterfactual import counterfactual, counterfactual_table
    from policies.options import DELTA_OPTION, RHO_OPTION
    from policies.registry import make_policy

    if not args.policy:
        raise ConfigError("--as ROBOT needs --policy NAME (the policy to try in its place)")
    # --rho and --delta are the affordance check's too, so they are taken whatever the policy.
    values = policy_values(args, args.policy, extra=("rho", "delta"))
    check = {}
    for opt in (RHO_OPTION, DELTA_OPTION):
        raw = flag_value(args, opt.name)
        check[opt.name] = opt.default if raw is None else opt.parse(str(raw), opt.flag)
    policy = make_policy(args.policy, values)
    result = counterfactual(args.bag, args.as_robot, policy, check["rho"], check["delta"], args.policy)
    print(counterfactual_table(result))
    write_json(args.json, result)
    return 0


def _render(args) -> int:
    from afford_bringup.viz.render import FORMATS, episode_from_bag, episode_from_scenario, render

    from .world import solve_policy

    check_out(args.out, "--out")
    if Path(args.out).suffix.lower() not in FORMATS:
        raise ConfigError(f"--out {args.out}: expected a .png, .gif or .mp4 file name")
    source = Path(args.source)
    if source.is_dir() and args.team:
        raise ConfigError(f"--team {args.team}: plays a scenario file in-process; {source} is a bag, drawn as recorded (no --team)")
    if args.team or (source.is_file() and source.suffix == ".json"):
        if not source.is_file():
            raise ConfigError(f"{source}: no such scenario file")
        from sim_node.scenario import load

        policy = solve_policy(args, load(source), str(source))
        label = f"team {Path(args.team).name}" if args.team else f"planner {args.planner}"
        episode = episode_from_scenario(str(source), policy, label)
    else:
        if args.episode < 0:
            raise ConfigError(f"--episode {args.episode}: must be >= 0")
        episode = episode_from_bag(str(source), args.episode)
    if args.tick is not None:
        keep = [f for f in episode.frames if f.tick <= args.tick]
        if not keep:
            raise ConfigError(f"--tick {args.tick}: the episode starts at tick {episode.frames[0].tick}")
        episode.frames = keep
    result = render(episode, args.out, fps=args.fps)
    print(f"wrote {result['out']}: {result['frames']} frame(s), ticks {result['ticks'][0]}..{result['ticks'][1]}")
    return 0


def add_verbs(verbs) -> None:
    p = verbs.add_parser(
        "record", help="record topics into a rosbag2 (MCAP) bag",
        description="Record every topic discovered (or the ones named) into a rosbag2 bag; Ctrl-C finishes it.",
    )  # fmt: skip
    p.add_argument("--out", required=True, metavar="BAG", help="bag directory to create")
    p.add_argument("--topics", nargs="+", metavar="TOPIC", help="topic names or globs ('/robot_*/pose'); default: all")
    p.add_argument("--duration", type=positive, metavar="S", help="stop after S wall seconds")
    p.set_defaults(func=_record, ros=True)

    p = verbs.add_parser("bag", help="inspect or repair a bag", description="Inspect or repair a rosbag2 bag.")
    sub = p.add_subparsers(dest="bag_verb", required=True, metavar="WHAT")
    q = sub.add_parser("info", help="topics, types, counts, duration, episode summary")
    q.add_argument("bag", help="bag directory (or its .mcap file)")
    q.add_argument("--json", metavar="PATH", help="write the same as JSON here")
    q.set_defaults(func=_bag_info)
    q = sub.add_parser("repair", help="rewrite a bag whose recorder was killed (summary + metadata.yaml)")
    q.add_argument("bag", help="bag directory")
    q.set_defaults(func=_bag_repair)

    p = verbs.add_parser(
        "replay", help="republish a bag, or try another policy on one robot's recorded inputs",
        description="Republish a bag with its original timing and /clock; with --as ROBOT --policy NAME, feed that "
        "robot's recorded inputs to another policy and report where its decisions differ (no world, no ROS).",
    )  # fmt: skip
    p.add_argument("bag", help="bag directory (or its .mcap file)")
    p.add_argument("--rate", type=positive, default=1.0, help="speed factor (2 = twice as fast; default 1)")
    p.add_argument("--topics", nargs="+", metavar="TOPIC", help="topic names or globs to replay; default: all")
    p.add_argument("--loop", action="store_true", help="start again at the end, until Ctrl-C")
    p.add_argument("--wait-for-subscribers", type=positive, default=None, metavar="S",
                   help="wait up to S seconds for a subscriber on every replayed topic first")  # fmt: skip
    p.add_argument("--as", dest="as_robot", metavar="ROBOT", help="counterfactual: the robot whose inputs to replay")
    p.add_argument("--policy", metavar="NAME", help="counterfactual: the policy to try instead (a name or module:Class)")
    p.add_argument("--json", metavar="PATH", help="write the result (per tick for --as) as JSON here")
    add_policy_flags(p, "the counterfactual policy (--rho/--delta also set the affordance check)")
    p.set_defaults(func=_replay, ros=True)

    p = verbs.add_parser(
        "render", help="draw an episode (PNG still, GIF/MP4 animation)",
        description="Draw an episode like the paper's Figure 1, from a bag or from a scenario played in-process.",
    )  # fmt: skip
    p.add_argument("source", help="a bag directory, or a scenario JSON file")
    p.add_argument("--out", required=True, metavar="FILE", help="FILE.png (final frame), FILE.gif or FILE.mp4")
    p.add_argument("--team", metavar="CONFIG", help="scenario source: each robot's policy from this team config")
    p.add_argument("--planner", default="affordance", help="scenario source without --team: one policy for all")
    p.add_argument("--episode", type=int, default=0, help="bag source: which episode (0 = first)")
    p.add_argument("--tick", type=int, help="end at this tick (the PNG shows it)")
    p.add_argument("--fps", type=positive, default=10.0, help="animation frames per second (default 10)")
    add_policy_flags(p, "--planner")
    p.set_defaults(func=_render)
