"""`afford team`: start a simulator and every robot of a team config, run the episodes,
stop everything, return the result.

By default each node is its own process (`python -m sim_node.sim_node`,
`python -m afford_nodes.robot_node` with `--ros-args`, a namespace per robot and one
generated ROS parameter file), the way `ros2 launch` would start them (processes.py:
process groups that die with the launcher; Ctrl-C or SIGTERM stops them all, and stale
Fast DDS segments are removed from /dev/shm afterwards). `single_process=True` composes
all nodes in this process on one executor instead.

The run directory (parameters, scenarios, node logs, result) is a temporary one that is
removed afterwards, unless `run_dir` names one to keep; a failed run keeps it and says where.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import sys
import tempfile
import time
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import yaml

from sim_node.errors import AffordError
from sim_node.scenario import save

from . import discovery_server
from .hosts import SimulatedHosts
from .processes import NodeProcesses, clean_stale_shm, ros_environment
from .team_config import TeamConfig

START_TIMEOUT_S = 30.0
DISCOVERY = ("auto", "multicast", "peers", "server")  # run_team's `discovery`
# Simple discovery starts 30 robot processes on this project's 2 cores, and not 50: every
# participant hears of every endpoint (docs/scale.md). Past this many per core, "auto"
# takes a discovery server and an explicit "multicast" is refused.
SIMPLE_DISCOVERY_PROCESSES_PER_CORE = 15
HOST_SERVER_PORT = 11811  # Fast DDS's default; host 0's namespace is new, so it is free


@dataclass(frozen=True)
class Action:
    """Something done to a running team's processes once its tick reaches `tick`."""

    tick: int
    do: str  # "kill" (SIGKILL a robot's process), "start" (start a robot's node), "kill_sim", "restart_sim"
    who: str = "sim"  # the robot, for kill and start
    after_s: float = 0.0  # restart_sim: wall seconds after the action before it (ticks stop with the sim)


@dataclass
class Plan:
    """What `afford faults` does to a team run (processes only): actions at ticks, robots
    not started at first (they join by a "start" action), helper nodes started beside the
    team (module, args), and those of them the simulator awaits before tick 0 (a helper
    that is not there yet on a loaded machine would miss a short episode), capabilities
    robots publish instead of the scenario's, parameters laid over some nodes'. `applied`
    fills with [tick, do, who, wall seconds] as it runs."""

    actions: list[Action] = field(default_factory=list)
    late: set[str] = field(default_factory=set)
    helpers: list[tuple[str, str, list[str]]] = field(default_factory=list)
    awaited: list[str] = field(default_factory=list)
    capability: dict[str, float] = field(default_factory=dict)
    params: dict[str, dict] = field(default_factory=dict)  # fully qualified node name -> overrides
    applied: list[list] = field(default_factory=list)


WATCH_NODE = "afford_launcher"


class _TickWatch:
    """The simulator's /clock, heard by the launcher itself (its own rclpy context). The
    simulator awaits it (await_subscribers: /clock, the targets and every pose), so that no
    tick passes unseen before it is there: a fault due at tick 5 of a short episode."""

    def __init__(self, robots: list[str]):
        import rclpy
        from rosgraph_msgs.msg import Clock

        from sim_node import messages, ros_io, topics

        self._rclpy, self.tick = rclpy, -1
        self.context = rclpy.Context()
        rclpy.init(args=["--ros-args", "--log-level", "warn"], context=self.context)
        self.node = rclpy.create_node(WATCH_NODE, context=self.context)
        self.node.create_subscription(
            Clock, topics.CLOCK.path(), lambda m: setattr(self, "tick", messages.stamp_tick(m.clock)),
            ros_io.reader_qos(topics.CLOCK),
        )  # fmt: skip
        from geometry_msgs.msg import PoseStamped
        from sensor_msgs.msg import PointCloud2

        # Heard only to be awaited; read raw and dropped, best effort (matches any writer).
        world = [(PointCloud2, topics.TARGETS.path())] + [(PoseStamped, topics.POSE.path(r)) for r in robots]
        for msg_type, path in world:
            self.node.create_subscription(msg_type, path, lambda _: None, ros_io.qos_profile(topics.QoS(1, reliable=False)), raw=True)
        from rclpy.executors import SingleThreadedExecutor

        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def poll(self, timeout_s: float) -> int:
        self.executor.spin_once(timeout_sec=timeout_s)
        return self.tick

    def close(self) -> None:
        self.executor.remove_node(self.node)
        self.node.destroy_node()
        self._rclpy.shutdown(context=self.context)


def node_parameters(config: TeamConfig, run_dir: Path, start_timeout_s: float) -> dict:
    """The ROS parameters of every node, keyed by fully qualified node name."""
    files = []
    for k, scenario in enumerate(config.scenarios):
        path = run_dir / f"scenario_{k}.json"
        save(scenario, path)
        files.append(str(path))
    params = {
        "/sim": {
            "scenario_files": files,
            "stepping": config.stepping,
            "deadline_s": config.deadline_s,
            "rate_hz": config.rate_hz,
            "start_timeout_s": start_timeout_s,
            "result_file": str(run_dir / "result.json"),
            "exit_when_done": True,
            **config.links,
        }
    }
    for robot in config.scenario.robots:
        rc = config.robots[robot.name]
        params[f"/{robot.name}/robot_node"] = {
            "use_sim_time": True,
            "capability": float(robot.capability),
            "policy": rc.policy,
            **rc.settings(),
        }
    return params


def _due(a: Action, tick: int, last: float) -> bool:
    """An action is due at its tick; a restart_sim after_s after the action before it."""
    return time.monotonic() - last >= a.after_s if a.do == "restart_sim" else tick >= a.tick


def _run_processes(
    config: TeamConfig, run_dir: Path, params_file: Path, verbose: bool, timeout_s: float, plan: Plan | None = None,
    hosts: SimulatedHosts | None = None, cuts: _Partitions | None = None, dds_env: dict | None = None,
) -> None:  # fmt: skip
    names = config.scenario.robot_names
    host_of = hosts.host_of(names) if hosts else {}
    by_host = [[n for n in names if host_of.get(n, 0) == k] for k in range(hosts.k if hosts else 1)]
    groups = [g for on in by_host for g in config.process_groups(on)]  # one robot process each
    # One process per robot: forked from a fork server (shared imports, fast start). A
    # container per few robots gains nothing from it: a server's imports cost what the
    # container's own would (docs/scale.md).
    fork = None if config.robots_per_process == 1 else False
    env = {**ros_environment(list(config.python_path), processes=1 + len(groups)), **(dds_env or {})}
    procs = NodeProcesses(run_dir, verbose, env, fork=fork)
    robot_env = discovery_server.robot_environment(env)  # a plain client of a discovery server
    ros_args = ["--ros-args", "--params-file", str(params_file)]
    plan = plan or Plan()
    starts: dict[str, int] = {}

    def on_host(name: str):
        return (hosts, host_of[name]) if hosts else None

    sim_host = (hosts, 0, "simulator") if hosts else None  # (a restarted one too)

    def start_robot(name: str) -> None:
        starts[name] = starts.get(name, -1) + 1
        log = name if not starts[name] else f"{name}.{starts[name]}"  # a restart logs anew
        args = ["--ros-args", "-r", f"__ns:=/{name}", *ros_args[1:]]
        procs.start_module(log, "afford_nodes.robot_node", args, host=on_host(name), env=robot_env)
        procs.procs[name] = procs.procs[log]

    def start_container(group: list[str]) -> None:
        log = f"container_{group[0]}" + (f"-{group[-1]}" if len(group) > 1 else "")
        procs.start_module(log, "afford_nodes.container", [*group, *ros_args], host=on_host(group[0]), env=robot_env)
        for name in group:
            procs.procs[name] = procs.procs[log]
            aliases.add(name)  # its robots' names: the container's process (its log is the container's)

    aliases: set[str] = set()
    watch = _TickWatch(names) if plan.actions else None
    try:
        procs.start_module("sim", "sim_node.sim_node", ros_args, host=sim_host)
        if config.robots_per_process > 1:
            for group in groups:
                start_container(group)
        for robot in config.scenario.robots if config.robots_per_process == 1 else ():
            if robot.name not in plan.late:
                start_robot(robot.name)
        for name, module, args in plan.helpers:
            procs.start_module(name, module, args)
        if cuts is not None:
            procs.start_module("tick_file", "afford_bringup.launch.tick_file", [str(cuts.tick_path)], host=(hosts, 0))
        deadline = time.monotonic() + timeout_s
        started = last = time.monotonic()
        reported, exited = set(), []
        todo = list(plan.actions)  # in order; a restart_sim waits after_s after the one before it
        while procs.procs["sim"].poll() is None or (todo and todo[0].do == "restart_sim"):
            if time.monotonic() > deadline:
                raise AffordError(f"the team did not finish within {timeout_s:.0f} s (logs in {run_dir})")
            tick = watch.poll(0.02) if watch else -1
            while todo and _due(todo[0], tick, last):
                a = todo.pop(0)
                last = time.monotonic()
                if a.do in ("kill", "kill_sim"):
                    with contextlib.suppress(ProcessLookupError):
                        os.killpg(procs.procs[a.who].pid, signal.SIGKILL)
                    procs.procs[a.who].wait()
                    reported.add(a.who)
                elif a.do == "start":
                    start_robot(a.who)
                    reported.discard(a.who)
                elif a.do == "restart_sim":
                    procs.start_module("sim.1", "sim_node.sim_node", ros_args, host=sim_host)
                    procs.procs["sim"] = procs.procs["sim.1"]
                plan.applied.append([tick, a.do, a.who, round(time.monotonic() - started, 3)])
            for name, p in procs.procs.items():
                if name != "sim" and name not in reported and name not in aliases and p.poll() not in (None, 0):
                    reported.add(name)
                    print(f"warning: {name} exited with code {p.returncode}:\n{procs.log_tail(name)}", file=sys.stderr)
                    exited.append([name, p.returncode, _last_line(procs.log_tail(name, 50))])
            if cuts is not None:
                cuts.poll()
            if watch is None:
                time.sleep(0.05)
        sim = procs.procs["sim"]
        if sim.returncode != 0:
            said = [line for line in procs.log_tail("sim", 200).splitlines() if line.startswith("sim_node: error: ")]
            if said:
                raise AffordError(f"the simulator stopped: {said[-1].removeprefix('sim_node: error: ')}")
            raise AffordError(f"the simulator exited with code {sim.returncode}:\n{procs.log_tail('sim')}")
        return exited
    finally:
        if watch is not None:
            watch.close()
        procs.stop()
        clean_stale_shm()


def _run_single_process(config: TeamConfig, params: dict, timeout_s: float, verbose: bool) -> None:
    import rclpy
    from rclpy.parameter import Parameter

    from afford_nodes.robot_node import RobotNode
    from afford_nodes.team_hub import TeamHub
    from sim_node.heap import freeze_startup_objects
    from sim_node.ros_io import spin_until, wait_acked
    from sim_node.sim_node import SimNode

    def overrides(values: dict):
        return [Parameter(k, value=v) for k, v in values.items()]

    # The nodes' INFO lines go to the terminal here; keep it to warnings unless asked.
    rclpy.init(args=[] if verbose else ["--ros-args", "--log-level", "warn"])
    nodes = []
    try:
        sim = SimNode(parameter_overrides=overrides(params["/sim"]))
        nodes.append(sim)
        hub = TeamHub()  # the robots share one subscription per teammate topic (a container)
        nodes.append(hub.node)
        for robot in config.scenario.robots:
            values = dict(params[f"/{robot.name}/robot_node"])
            nodes.append(RobotNode(hub=hub, namespace=f"/{robot.name}", parameter_overrides=overrides(values)))
        freeze_startup_objects()  # as a node process does (sim_node/heap.py)
        deadline = time.monotonic() + timeout_s
        spin_until(nodes, lambda: sim.finished or sim.error is not None or time.monotonic() > deadline)
        if sim.error is not None:
            raise AffordError(f"the simulator stopped: {sim.error}")
        if not sim.finished:
            raise AffordError(f"the team did not finish within {timeout_s:.0f} s")
        for node in nodes:
            wait_acked(node)
    finally:
        for node in reversed(nodes):  # the robots before the hub they use
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


def run_team(
    config: TeamConfig,
    single_process: bool = False,
    run_dir: str | Path | None = None,
    verbose: bool = False,
    start_timeout_s: float = START_TIMEOUT_S,
    record: str | Path | None = None,
    foxglove: int | None = None,
    await_nodes: tuple[str, ...] = (),
    plan: Plan | None = None,
    hosts: int = 0,
    discovery: str = "auto",
    partitions: tuple[tuple[int, int, int], ...] = (),
    placement: dict[str, int] | None = None,
) -> dict:
    """Run every episode of `config` as ROS nodes; returns the result JSON object.
    `record`: a bag directory to record the run into from its first message (bags.recorder).
    `foxglove`: a port on localhost to serve the run to the Foxglove app (bags.foxglove).
    `await_nodes`: names of the user's own nodes that must subscribe to /clock,
    /world/targets and every pose before tick 0 (the simulator's await_subscribers; the
    run fails if one has not after start_timeout_s).
    `plan`: faults to inject (afford faults); what was done lands in plan.applied.
    `hosts`: K > 0 runs the team on K simulated hosts (hosts.py; the simulator on host 0,
    the robots in K contiguous blocks), discovering each other by `discovery`
    (multicast; peers: unicast to every host's address; server: a discovery server on
    host 0). On this host, `discovery` "server" runs a Fast DDS discovery server for the
    team (discovery_server.py; the robots are told their teammates' names) instead of
    simple discovery; "auto" (the default) is multicast unless the team has more robot
    processes than simple discovery starts here (choose_discovery); the result's
    `discovery` says which ran. `partitions`: (host, tick
    from, tick to): host's link cut at `from` and restored at `to` (realtime stepping);
    the result's `partitions` lists [tick, "cut" | "restore", host] as done. `placement`:
    {robot: host} for robots placed otherwise than in blocks (afford faults' partition)."""
    keep = run_dir is not None
    run_dir = Path(run_dir) if keep else Path(tempfile.mkdtemp(prefix="afford_team_"))
    run_dir.mkdir(parents=True, exist_ok=True)
    try:
        discovery = choose_discovery(config, discovery, single_process, hosts, plan)
        where = _Hosts(hosts, discovery, tuple(partitions), tuple(sorted((placement or {}).items())))
        _check_hosts(config, where)
        serving = _check_discovery(where, single_process, plan)
        with discovery_server.running(run_dir, serving) as dds_env:
            result = _run(config, run_dir, single_process, verbose, start_timeout_s, record, foxglove, await_nodes, plan, where, dds_env)
    except BaseException as exc:
        if not keep and isinstance(exc, AffordError) and any(run_dir.glob("*.log")):
            raise AffordError(f"{exc}\n(the run's logs are kept in {run_dir})") from None
        if not keep:
            shutil.rmtree(run_dir, ignore_errors=True)
        raise
    result["discovery"] = discovery
    if keep:
        result["run_dir"] = str(run_dir)
    else:
        shutil.rmtree(run_dir, ignore_errors=True)
    return result


@dataclass(frozen=True)
class _Hosts:
    k: int = 0
    discovery: str = "multicast"
    partitions: tuple[tuple[int, int, int], ...] = ()  # (host, tick cut, tick restored)
    placement: tuple[tuple[str, int], ...] = ()  # (robot, host) off the block layout


class _Partitions:
    """Cuts and restores of hosts' links at ticks, read from the tick file that a helper
    node on host 0 writes (tick_file.py); what was done goes into `applied`."""

    def __init__(self, hosts: SimulatedHosts, partitions, tick_path: Path):
        self.hosts, self.tick_path = hosts, tick_path
        self.todo = sorted([(a, "cut", k) for k, a, _ in partitions] + [(b, "restore", k) for k, _, b in partitions])
        self.applied: list[list] = []

    def poll(self) -> None:
        from .tick_file import read_tick

        tick = read_tick(self.tick_path)
        while self.todo and tick >= self.todo[0][0]:
            _, do, k = self.todo.pop(0)
            (self.hosts.cut if do == "cut" else self.hosts.restore)(k)
            self.applied.append([tick, do, k])


def choose_discovery(config: TeamConfig, discovery: str, single_process: bool = False, hosts: int = 0, plan=None) -> str:
    """The DDS discovery a team runs under: `discovery` as asked, "auto" resolved. A team
    of more robot processes than simple discovery starts on this machine's cores gets a
    discovery server (with a note on stderr), or is refused at once where it cannot."""
    if discovery not in DISCOVERY:
        raise AffordError(f"discovery: expected one of {', '.join(DISCOVERY)}, got {discovery!r}")
    cores = os.cpu_count() or 1
    limit = SIMPLE_DISCOVERY_PROCESSES_PER_CORE * cores
    processes = 0 if single_process or hosts else len(config.process_groups())
    if processes <= limit or discovery not in ("auto", "multicast"):
        return "multicast" if discovery == "auto" else discovery
    what = f"{processes} robot processes do not start under simple discovery on {cores} cores (at most {limit} do)"
    if plan is not None:
        raise AffordError(f"{what}, and faults need one process per robot without a discovery server: use at most {limit} robots")
    if discovery == "multicast":
        raise AffordError(f"--discovery multicast: {what}; use --discovery server, or composition: {{robots_per_process: K}} in the team config")
    print(f"note: {what}; running them under a discovery server (--discovery server)", file=sys.stderr, flush=True)
    return "server"


def _check_hosts(config: TeamConfig, where: _Hosts) -> None:
    """More simulated hosts than robots would leave hosts with nothing to run."""
    robots = len(config.scenario.robots)
    if where.k > robots:
        raise AffordError(f"--hosts {where.k}: the team has {robots} robots; at most {robots} hosts (each runs a block of robots)")


def _check_discovery(where: _Hosts, single_process: bool, plan: Plan | None) -> bool:
    """Whether the team gets a discovery server of its own (AffordError: not with these)."""
    if where.discovery == "peers" and not where.k:
        raise AffordError("--discovery peers sends discovery to every simulated host's address: give --hosts")
    if where.discovery != "server":
        return False
    clash = [what for what, on in (("--single-process", single_process), ("faults", plan is not None)) if on]
    if clash:
        raise AffordError(f"--discovery server serves a team of processes, not with {clash[0]}")
    return not where.k  # on simulated hosts, the server is on host 0 (_run)


def _run(
    config, run_dir, single_process, verbose, start_timeout_s, record, foxglove, await_nodes, plan=None, where=_Hosts(),
    dds_env: dict | None = None,
) -> dict:  # fmt: skip
    params = node_parameters(config, run_dir, start_timeout_s)
    if where.discovery == "server":  # a discovery-server client is told of the endpoints it matches: robots subscribe by name
        for name in config.scenario.robot_names:
            node = params[f"/{name}/robot_node"]
            node["teammates"] = node["teammates"] or ",".join(config.scenario.robot_names)  # a config's own list stands
    if where.k:
        clash = [what for what, on in (("--single-process", single_process), ("--record", record), ("--foxglove", foxglove is not None),
                                       ("--await", bool(await_nodes)), ("faults", plan is not None)) if on]  # fmt: skip
        if clash:
            raise AffordError(f"--hosts runs every node on simulated hosts; {clash[0]} needs them on this one")
    for robot, k in where.placement:
        if robot not in config.scenario.robot_names or not 0 <= k < where.k:
            raise AffordError(f"placement: {robot} on host {k}: no such robot, or no such host (0..{where.k - 1})")
    for k, a, b in where.partitions:
        if not where.k:
            raise AffordError("--partition cuts a simulated host's link: give --hosts")
        if config.stepping != "realtime":
            raise AffordError("--partition needs realtime stepping (stepping: {mode: realtime}): a lockstep team waits for the lost")
        if not (0 <= k < where.k and 0 <= a < b):
            raise AffordError(f"--partition {k}:{a}:{b}: expected HOST:FROM:TO with HOST in 0..{where.k - 1} and FROM < TO")
    if plan is not None:
        if single_process or config.robots_per_process > 1:
            raise AffordError("faults are injected into teams of one process per node (no --single-process, no composition)")
        for robot, value in plan.capability.items():
            params[f"/{robot}/robot_node"]["capability"] = float(value)
        for node, values in plan.params.items():
            params[node].update(values)
        if plan.late:
            params["/sim"]["late_robots"] = sorted(plan.late)
    awaited = list(await_nodes)
    recording = live = None
    names = [r.name for r in config.scenario.robots]
    talking = sorted({t for t in (_exchange_topic(rc.policy) for rc in config.robots.values()) if t})
    team = {"world": config.scenario.world, "exchanges": talking, "python_path": list(config.python_path), "dds_env": dds_env}
    if foxglove is not None:
        from afford_bringup.bags.foxglove import NODE_NAME as FOXGLOVE_NODE
        from afford_bringup.bags.recorder import TeamRecording

        awaited.append(FOXGLOVE_NODE)
        live = TeamRecording(None, names, run_dir, foxglove_port=foxglove, **team)
    if record:
        from afford_bringup.bags.recorder import NODE_NAME, TeamRecording

        awaited.append(NODE_NAME)
        try:
            recording = TeamRecording(record, names, run_dir, **team)
        except BaseException:
            if live is not None:
                live.stop()
            raise
    awaited += plan.awaited if plan is not None else []
    if plan is not None and plan.actions:
        awaited.append(WATCH_NODE)  # the launcher's own tick watch (_TickWatch)
    if awaited:
        params["/sim"]["await_subscribers"] = awaited
    params_file = run_dir / "params.yaml"
    params_file.write_text(yaml.safe_dump({k: {"ros__parameters": v} for k, v in params.items()}, sort_keys=False))
    steps = sum(s.max_steps for s in config.scenarios)
    per_tick = config.deadline_s if config.stepping == "lockstep" else 1.0 / config.rate_hz
    timeout_s = start_timeout_s + 30.0 + steps * (per_tick + 0.05)
    started = time.perf_counter()
    hosts = cuts = None
    exited: list[list] = []  # robot processes that died: [name, exit code, their last log line]
    try:
        if single_process:
            os.environ.update({k: v for k, v in ros_environment().items() if k.startswith(("ROS_", "RMW_"))})
            _run_single_process(config, params, timeout_s, verbose)
        else:
            try:
                hosts = SimulatedHosts(where.k, run_dir, where.discovery, dict(where.placement)) if where.k else None
                cuts = _Partitions(hosts, where.partitions, run_dir / "tick") if where.partitions else None
                serving = hosts is not None and where.discovery == "server"
                on_host_0 = {"address": hosts.addresses[0], "port": HOST_SERVER_PORT, "wrap": partial(hosts.command, 0)} if serving else {}
                with discovery_server.running(run_dir, serving, **on_host_0) as host_dds:
                    exited = _run_processes(config, run_dir, params_file, verbose, timeout_s, plan, hosts, cuts, dds_env or host_dds)
            except OSError as exc:
                raise AffordError(f"simulated hosts: {exc}") from None
            finally:
                if hosts is not None:
                    hosts.close()
    except BaseException:
        for helper in (recording, live):
            if helper is not None:
                helper.stop()
        raise
    if recording is not None:
        recording.finish(episodes=len(config.scenarios))
    if live is not None:
        live.finish(episodes=len(config.scenarios))
    result_path = run_dir / "result.json"
    if not result_path.exists():
        raise AffordError("the simulator wrote no result")
    result = json.loads(result_path.read_text())
    result["run_wall_time_s"] = time.perf_counter() - started
    if exited:
        result["exited"] = exited
    if cuts is not None:
        result["partitions"] = cuts.applied
    if record:
        result["bag"] = str(record)
        result["recorder_cpu_s"] = recording.cpu_s
    return result


def _last_line(log: str) -> str:
    """What a process that died said last (the exception's line of a traceback)."""
    lines = [line.strip() for line in log.splitlines() if line.strip()]
    return lines[-1] if lines else ""


def _exchange_topic(policy: str) -> str | None:
    from policies.exchange import exchange_topic
    from policies.registry import policy_class

    return exchange_topic(policy_class(policy))
