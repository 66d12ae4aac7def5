"""The `afford` verbs of recording: record, replay, bag {info,repair}, render."""

from __future__ import annotations

from pathlib import Path

from sim_node.errors import ConfigError

from .report import write_json


def _qos_text(profiles: list[dict]) -> str:
    if not profiles:
        return "-"
    p = profiles[0]
    latched = ", latched" if p.get("durability") == "transient_local" else ""
    more = f" (+{len(profiles) - 1} publishers)" if len(profiles) > 1 else ""
    return f"{p.get('reliability', '?')}{latched}, depth {p.get('depth', '?')}{more}"


def bag_info(path: str) -> dict:
    from .bag_format import BagReader, episode_summaries

    reader = BagReader(path)
    return {
        "path": str(reader.path),
        "file": str(reader.file),
        "complete": reader.complete,
        "has_metadata": reader.meta is not None,
        "messages": len(reader.messages),
        "start_ns": reader.start_ns,
        "duration_s": reader.duration_ns / 1e9,
        "topics": [
            {"name": t.name, "type": t.type, "count": t.count, "qos": t.qos, "type_hash": t.type_hash}
            for t in sorted(reader.topics.values(), key=lambda t: t.name)
        ],
        "episodes": episode_summaries(reader),
    }


def info_table(info: dict) -> str:
    state = "complete" if info["complete"] else "no summary: read up to its last complete chunk (afford bag repair)"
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
    from .recorder import record

    if args.duration is not None and args.duration <= 0:
        raise ConfigError(f"--duration must be positive, got {args.duration}")
    print(f"recording into {args.out} (Ctrl-C to stop)", flush=True)
    path, counts = record(args.out, args.topics, duration_s=args.duration)
    print(info_table(bag_info(str(path))))
    return 0


def _bag_info(args) -> int:
    info = bag_info(args.bag)
    print(info_table(info))
    write_json(args.json, info)
    return 0


def _bag_repair(args) -> int:
    from .bag_format import repair

    path, kept, complete = repair(args.bag)
    note = "it was complete; rewritten" if complete else "recovered up to the last complete chunk"
    print(f"{path}: {kept} messages kept ({note}); metadata.yaml written")
    return 0


def _replay(args) -> int:
    import sys

    if args.as_robot:
        from policies.registry import PolicyOptions

        from .counterfactual import counterfactual, counterfactual_table

        if not args.policy:
            raise ConfigError("--as ROBOT needs --policy NAME (the policy to try in its place)")
        options = PolicyOptions(checkpoint=args.checkpoint or "")
        extra = {k: v for k, v in (("rho", args.rho), ("delta", args.delta)) if v is not None}
        for key, value in extra.items():
            if not value > 0:
                raise ConfigError(f"--{key} must be positive, got {value}")
        if extra:
            from dataclasses import replace

            options = replace(options, **extra)
        result = counterfactual(args.bag, args.as_robot, args.policy, options)
        print(counterfactual_table(result))
        write_json(args.json, result)
        return 0
    if args.policy or args.checkpoint or args.rho is not None or args.delta is not None:
        raise ConfigError("--policy, --checkpoint, --rho and --delta go with --as ROBOT (counterfactual replay)")
    from .bag_format import BagReader, episode_summaries
    from .replayer import replay

    result = replay(
        args.bag, args.topics, rate=args.rate, loop=args.loop, wait_subscribers_s=args.wait_for_subscribers,
        progress=lambda line: print(line, file=sys.stderr, flush=True),
    )  # fmt: skip
    result["episodes"] = episode_summaries(BagReader(args.bag)) if "/diagnostics" in result["topics"] else []
    print(
        f"replayed {result['published']} messages on {len(result['topics'])} topics in {result['wall_time_s']:.2f} s"
        f" (bag {result['bag_duration_s']:.2f} s at rate {args.rate:g})"
    )
    write_json(args.json, result)
    return 0


def _render(args) -> int:
    from .render import episode_from_bag, episode_from_scenario, render

    source = Path(args.source)
    if args.team or (source.is_file() and source.suffix == ".json"):
        if not source.is_file():
            raise ConfigError(f"{source}: no such scenario file")
        episode = episode_from_scenario(str(source), args.team, args.planner)
    else:
        episode = episode_from_bag(str(source), args.episode)
    if args.tick is not None:
        keep = [f for f in episode.frames if f.tick <= args.tick]
        if not keep:
            raise ConfigError(f"--tick {args.tick}: the episode starts at tick {episode.frames[0].tick}")
        episode.frames = keep
    result = render(episode, args.out, fps=args.fps)
    print(f"wrote {result['out']}: {result['frames']} frame(s), ticks {result['ticks'][0]}..{result['ticks'][1]}")
    return 0


def _metadata_topics(bag: Path) -> list[dict]:
    import yaml

    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    return meta["topics_with_message_count"]


def bench_record(args) -> dict:
    """`afford bench record`: lockstep ticks/s of the same teams without and with
    `--record` (one process per node), and the bag each recording left."""
    import tempfile

    from .launcher import run_team
    from .team_config import parse

    rows = []
    print(f"{'robots':>6} {'recording':>9} {'ticks':>6} {'ticks/s':>8} {'bag MiB':>8} {'messages':>8} {'rec cpu s':>7}")
    for n in args.robots:
        config = parse({"scenario": {"robots": n, "targets": 20, "seed": 1000}, "episodes": args.episodes}, source="bench")
        for recording in (False, True, True, False):  # ABBA, so that drifting load hits both alike
            bag = Path(tempfile.mkdtemp(prefix="afford_bench_")) / "bag" if recording else None
            result = run_team(config, record=bag)
            eps = result.get("episodes", [result])
            ticks, seconds = sum(e["steps"] for e in eps), sum(e["wall_time_s"] for e in eps)
            size = sum(f.stat().st_size for f in bag.iterdir()) / 2**20 if bag else 0.0
            cpu = result.get("recorder_cpu_s")
            messages = sum(t["message_count"] for t in _metadata_topics(bag)) if bag else 0
            rows.append({"robots": n, "record": recording, "ticks": ticks, "ticks_per_s": ticks / seconds,
                         "bag_mib": size, "messages": messages, "recorder_cpu_s": cpu})  # fmt: skip
            extra = f" {messages:>8} {cpu:>7.2f}" if bag and cpu is not None else ""
            print(f"{n:>6} {'yes' if recording else 'no':>9} {ticks:>6} {ticks / seconds:>8.1f} {size:>8.2f}{extra}", flush=True)
    summary = []
    for n in args.robots:
        rate = {r: sorted(x["ticks_per_s"] for x in rows if x["robots"] == n and x["record"] == r) for r in (False, True)}
        mean = {r: sum(v) / len(v) for r, v in rate.items()}
        summary.append({"robots": n, "ticks_per_s": mean[False], "ticks_per_s_recording": mean[True]})
        print(f"{n} robots: {mean[False]:.1f} ticks/s without, {mean[True]:.1f} with the recorder"
              f" ({100 * (mean[True] / mean[False] - 1):+.0f}%)")  # fmt: skip
    return {"record_overhead": summary, "runs": rows}


def add_verbs(verbs) -> None:
    from .cli import BENCHMARKS

    BENCHMARKS["record"] = bench_record
    p = verbs.add_parser(
        "record", help="record topics into a rosbag2 (MCAP) bag",
        description="Record every topic discovered (or the ones named) into a rosbag2 bag; Ctrl-C finishes it.",
    )  # fmt: skip
    p.add_argument("--out", required=True, metavar="BAG", help="bag directory to create")
    p.add_argument("--topics", nargs="+", metavar="TOPIC", help="topic names or globs ('/robot_*/pose'); default: all")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S wall seconds")
    p.set_defaults(func=_record)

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
    p.add_argument("--rate", type=float, default=1.0, help="speed factor (2 = twice as fast)")
    p.add_argument("--topics", nargs="+", metavar="TOPIC", help="topic names or globs to replay; default: all")
    p.add_argument("--loop", action="store_true", help="start again at the end, until Ctrl-C")
    p.add_argument("--wait-for-subscribers", type=float, default=0.0, metavar="S",
                   help="wait up to S seconds for a subscriber on every replayed topic first")  # fmt: skip
    p.add_argument("--as", dest="as_robot", metavar="ROBOT", help="counterfactual: the robot whose inputs to replay")
    p.add_argument("--policy", metavar="NAME", help="counterfactual: the policy to try instead")
    p.add_argument("--checkpoint", metavar="PATH", help="counterfactual: checkpoint of a learned policy")
    p.add_argument("--rho", type=float, help="counterfactual: Algorithm 1 neighbour radius (default the policy's)")
    p.add_argument("--delta", type=float, help="counterfactual: Algorithm 1 distance floor")
    p.add_argument("--json", metavar="PATH", help="write the result (per tick for --as) as JSON here")
    p.set_defaults(func=_replay)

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
    p.add_argument("--fps", type=float, default=10.0, help="animation frames per second")
    p.set_defaults(func=_render)
