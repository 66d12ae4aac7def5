"""`afford bench record`: lockstep ticks per second of the same teams without and with
`--record` (one process per node), and the bag each recording left (in a temporary
folder, removed afterwards); with --offline, the bag writer and reader alone."""

from __future__ import annotations


def add_options(parser) -> None:
    from afford_bringup.argtypes import count

    parser.add_argument("--robots", type=count, nargs="+", default=[5, 15], help="team sizes (default 5 15)")
    parser.add_argument("--episodes", type=count, default=3, help="episodes per measurement (default 3)")
    parser.add_argument(
        "--offline", type=count, metavar="N",
        help="instead, without ROS: N messages of 100 bytes written, closed into a bag and read back (messages/s)",
    )  # fmt: skip


def offline(n: int) -> dict:
    """The bag writer's journal, its close (the rewrite by rosbags) and the reader, in
    messages per second on this core."""
    import tempfile
    import time
    from pathlib import Path

    from afford_bringup.bags.format import BagReader, TopicInfo
    from afford_bringup.bags.journal import BagWriter

    data = bytes(100)
    with tempfile.TemporaryDirectory(prefix="afford_bench_") as folder:
        start = time.perf_counter()
        writer = BagWriter(Path(folder) / "bag")
        writer.add_topic(TopicInfo("/data", "std_msgs/msg/UInt8MultiArray"))
        for k in range(n):
            writer.write("/data", data, 1_000_000_000 + k)
        wrote = time.perf_counter()
        writer.close()
        closed = time.perf_counter()
        read = sum(1 for _ in BagReader(Path(folder) / "bag").iter())
        done = time.perf_counter()
    figures = {"messages": n, "read": read, "write_per_s": n / (wrote - start), "close_per_s": n / (closed - wrote),
               "read_per_s": read / (done - closed)}  # fmt: skip
    print(f"{n} messages of 100 bytes: written {figures['write_per_s']:,.0f}/s, closed into a bag {figures['close_per_s']:,.0f}/s,"
          f" read {figures['read_per_s']:,.0f}/s")  # fmt: skip
    return figures


def _message_count(bag) -> int:
    import yaml

    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    return sum(t["message_count"] for t in meta["topics_with_message_count"])


def run(args) -> dict:
    import tempfile
    from pathlib import Path

    if args.offline:
        return offline(args.offline)

    from afford_bringup.launch.launcher import run_team
    from afford_bringup.launch.team_config import parse

    rows = []
    print(f"{'robots':>6} {'recording':>9} {'ticks':>6} {'ticks/s':>8} {'bag MiB':>8} {'messages':>8} {'rec cpu s':>7}")
    with tempfile.TemporaryDirectory(prefix="afford_bench_") as folder:
        for n in args.robots:
            config = parse({"scenario": {"robots": n, "targets": 20, "seed": 1000}, "episodes": args.episodes}, source="bench")
            for k, recording in enumerate((False, True, True, False)):  # ABBA: drifting load hits both alike
                bag = Path(folder) / f"bag_{n}_{k}" if recording else None
                result = run_team(config, record=bag)
                eps = result.get("episodes", [result])
                ticks, seconds = sum(e["steps"] for e in eps), sum(e["wall_time_s"] for e in eps)
                size = sum(f.stat().st_size for f in bag.iterdir()) / 2**20 if bag else 0.0
                cpu = result.get("recorder_cpu_s")
                messages = _message_count(bag) if bag else 0
                rows.append({"robots": n, "record": recording, "ticks": ticks, "ticks_per_s": ticks / seconds,
                             "bag_mib": size, "messages": messages, "recorder_cpu_s": cpu})  # fmt: skip
                extra = f" {messages:>8} {cpu:>7.2f}" if bag and cpu is not None else ""
                print(f"{n:>6} {'yes' if recording else 'no':>9} {ticks:>6} {ticks / seconds:>8.1f} {size:>8.2f}{extra}", flush=True)
    summary = []
    for n in args.robots:
        rate = {r: [x["ticks_per_s"] for x in rows if x["robots"] == n and x["record"] == r] for r in (False, True)}
        mean = {r: sum(v) / len(v) for r, v in rate.items()}
        summary.append({"robots": n, "ticks_per_s": mean[False], "ticks_per_s_recording": mean[True]})
        print(f"{n} robots: {mean[False]:.1f} ticks/s without, {mean[True]:.1f} with the recorder"
              f" ({100 * (mean[True] / mean[False] - 1):+.0f}%)")  # fmt: skip
    return {"record_overhead": summary, "runs": rows}
