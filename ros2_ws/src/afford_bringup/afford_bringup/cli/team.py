"""`afford team` (run a team config as ROS nodes) and `afford policy` (swap a running
robot's policy)."""

from __future__ import annotations

import sys

from afford_bringup.argtypes import count, partition, port, positive
from afford_bringup.report import check_out, check_out_dir, failures, result_table, write_json


def _team(args) -> int:
    from afford_bringup.launch.launcher import run_team
    from afford_bringup.launch.team_config import load_team

    check_out(args.json)
    check_out_dir(args.record, "--record", new=True)
    check_out_dir(args.run_dir, "--run-dir")
    config = load_team(args.config)
    if args.foxglove is not None:
        print(f"serving the run to Foxglove: connect the app to ws://127.0.0.1:{args.foxglove}", flush=True)
    for node in args.await_node or ():
        print(
            f"waiting up to {args.start_timeout:g} s for node {node} to subscribe to /clock, /world/targets and every pose",
            file=sys.stderr, flush=True,
        )  # fmt: skip
    result = run_team(
        config, single_process=args.single_process, run_dir=args.run_dir, verbose=args.verbose, record=args.record,
        foxglove=args.foxglove, await_nodes=tuple(args.await_node or ()), start_timeout_s=args.start_timeout,
        hosts=args.hosts or 0, discovery=args.discovery, partitions=tuple(args.partition or ()),
    )  # fmt: skip
    k = config.robots_per_process
    mode = "single process" if args.single_process else "one process per node" if k == 1 else f"{k} robots per process"
    if args.hosts:
        mode += f", on {args.hosts} simulated hosts ({result['discovery']} discovery)"
    elif result["discovery"] == "server":
        mode += ", under a discovery server"
    print(result_table(result, f"{args.config}: {len(config.scenario.robots)} robots, {mode}"))
    for tick, do, host in result.get("partitions", ()):
        print(f"tick {tick}: host {host}'s link {'cut' if do == 'cut' else 'restored'}")
    if args.record:
        print(f"recorded into {args.record} (afford bag info {args.record})")
    if args.run_dir:
        print(f"parameters, scenarios, node logs and result kept in {args.run_dir}")
    write_json(args.json, result)
    failed = failures(result)
    for line in failed:
        print(f"afford: error: {line}", file=sys.stderr)
    return 1 if failed else 0


def _policy(args) -> int:
    from afford_bringup.launch.live import set_policy

    print(set_policy(args.robot, args.name, timeout_s=args.timeout, checkpoint=args.checkpoint))
    return 0


def add_verbs(verbs) -> None:
    p = verbs.add_parser("team", help="run a team config as ROS nodes", description="Run a team config as ROS nodes.")
    p.add_argument("config", help="team config YAML (see ros2_ws/demo.yaml)")
    p.add_argument("--single-process", action="store_true", help="compose every node in this process")
    p.add_argument("--json", metavar="PATH", help="write the result JSON here")
    p.add_argument("--run-dir", metavar="DIR", help="keep parameters, scenarios and node logs here (default: a temporary folder, removed)")
    p.add_argument("--verbose", action="store_true", help="show the nodes' own output")
    p.add_argument(
        "--await", dest="await_node", action="append", metavar="NODE",
        help="start tick 0 only once your node NODE subscribes to /clock, /world/targets and every pose (repeatable);"
        " the run fails if it has not within --start-timeout",
    )  # fmt: skip
    p.add_argument(
        "--start-timeout", type=positive, default=30.0, metavar="S",
        help="seconds the simulator waits for the whole team (and awaited nodes) before tick 0 (default 30)",
    )  # fmt: skip
    p.add_argument("--record", metavar="BAG", help="record the run from its first message into this rosbag2 bag")
    p.add_argument("--foxglove", type=port, nargs="?", const=8765, metavar="PORT",
                   help="serve the run live to the Foxglove app on ws://127.0.0.1:PORT (default 8765)")  # fmt: skip
    p.add_argument(
        "--hosts", type=count, metavar="K",
        help="run the simulator and the robots on K simulated hosts (network namespaces on one bridge, DDS over UDP; root)",
    )  # fmt: skip
    p.add_argument(
        "--discovery", choices=("auto", "multicast", "peers", "server"), default="auto",
        help="DDS discovery: multicast (simple discovery); with --hosts, peers: unicast to every host (a network without"
        " multicast); server: a Fast DDS discovery server for the team (on host 0 with --hosts), whose robots are told"
        " their teammates' names (a large team of processes starts faster); auto (the default): multicast, or the"
        " server for more robot processes than simple discovery starts on this machine (15 a core)",
    )  # fmt: skip
    p.add_argument(
        "--partition", type=partition, action="append", metavar="HOST:FROM:TO",
        help="--hosts, realtime: cut host HOST's link at tick FROM and restore it at tick TO (repeatable)",
    )  # fmt: skip
    p.set_defaults(func=_team, ros=True)

    p = verbs.add_parser(
        "policy", help="swap a running robot's policy",
        description="Set a running robot's `policy` parameter (and its checkpoint, in the same atomic request).",
    )  # fmt: skip
    p.add_argument("robot", help="robot name (its namespace), e.g. robot_0")
    p.add_argument("name", help="new policy: a built-in name or your own class as module:Class")
    p.add_argument("--checkpoint", metavar="PATH", help="the new policy's checkpoint (mappo), set together with it")
    p.add_argument(
        "--timeout", type=positive, default=30.0,
        help="seconds to wait for the robot to answer (default 30: a team just started on a busy machine takes a while)",
    )  # fmt: skip
    p.set_defaults(func=_policy, ros=True)
