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


def add_verbs(verbs) -> None:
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
