"""`afford team`: start a simulator and every robot of a team config, run the episodes,
stop everything, return the result.

By default each node is its own process (`python -m sim_node.sim_node`,
`python -m afford_nodes.robot_node` with `--ros-args`, a namespace per robot and one
generated ROS parameter file), the way `ros2 launch` would start them. Children run in
their own process groups and die with the launcher (PR_SET_PDEATHSIG); Ctrl-C or SIGTERM
stops them all (SIGINT, then SIGKILL after a grace period), and stale Fast DDS segments are
removed from /dev/shm afterwards. `single_process=True` composes all nodes in this process
on one executor instead.
"""

from __future__ import annotations

import ctypes
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from sim_node.errors import AffordError
from sim_node.scenario import save

from .shm import clean_stale_shm
from .team_config import TeamConfig

GRACE_S = 5.0
_PR_SET_PDEATHSIG = 1


def ros_environment() -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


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
        }
    }
    for robot in config.scenario.robots:
        rc = config.robots[robot.name]
        params[f"/{robot.name}/robot_node"] = {
            "use_sim_time": True,
            "capability": float(robot.capability),
            "policy": rc.policy,
            "checkpoint": rc.checkpoint,
            "rho": float(rc.rho),
            "delta": float(rc.delta),
            "stale_ticks": int(rc.stale_ticks),
            "teammate_wait_s": float(rc.teammate_wait_s),
            "score": rc.score,
            "lam": float(rc.lam),
            "bundle_limit": int(rc.bundle_limit),
            "comm_range": float(rc.comm_range),
            "time_limit": float(rc.time_limit),
        }
    return params


def _die_with_parent() -> None:
    os.setpgrp()
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass


class _Processes:
    def __init__(self, run_dir: Path, verbose: bool):
        self.run_dir, self.verbose = run_dir, verbose
        self.procs: dict[str, subprocess.Popen] = {}
        self._logs = []

    def start(self, name: str, argv: list[str], env: dict) -> None:
        log = None if self.verbose else open(self.run_dir / f"{name}.log", "wb")
        if log is not None:
            self._logs.append(log)
        self.procs[name] = subprocess.Popen(
            argv, env=env, stdout=log, stderr=subprocess.STDOUT if log else None, preexec_fn=_die_with_parent
        )

    def log_tail(self, name: str, lines: int = 15) -> str:
        path = self.run_dir / f"{name}.log"
        if not path.exists():
            return ""
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])

    def stop(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGINT)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + GRACE_S
        for p in self.procs.values():
            try:
                p.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.wait()
        for log in self._logs:
            log.close()


def _run_processes(config: TeamConfig, run_dir: Path, params_file: Path, verbose: bool, timeout_s: float) -> None:
    env = ros_environment()
    procs = _Processes(run_dir, verbose)
    ros_args = ["--ros-args", "--params-file", str(params_file)]
    try:
        procs.start("sim", [sys.executable, "-m", "sim_node.sim_node", *ros_args], env)
        for robot in config.scenario.robots:
            argv = [sys.executable, "-m", "afford_nodes.robot_node", "--ros-args", "-r", f"__ns:=/{robot.name}"]
            procs.start(robot.name, argv + ros_args[1:], env)
        sim = procs.procs["sim"]
        deadline = time.monotonic() + timeout_s
        reported = set()
        while sim.poll() is None:
            if time.monotonic() > deadline:
                raise AffordError(f"the team did not finish within {timeout_s:.0f} s (logs in {run_dir})")
            for name, p in procs.procs.items():
                if name != "sim" and name not in reported and p.poll() not in (None, 0):
                    reported.add(name)
                    print(f"warning: {name} exited with code {p.returncode}:\n{procs.log_tail(name)}", file=sys.stderr)
            time.sleep(0.05)
        if sim.returncode != 0:
            raise AffordError(f"the simulator exited with code {sim.returncode}:\n{procs.log_tail('sim')}")
    finally:
        procs.stop()
        clean_stale_shm()


def _run_single_process(config: TeamConfig, params: dict, timeout_s: float, verbose: bool) -> None:
    import rclpy
    from rclpy.parameter import Parameter

    from afford_nodes.robot_node import RobotNode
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
        for robot in config.scenario.robots:
            values = dict(params[f"/{robot.name}/robot_node"])
            nodes.append(RobotNode(namespace=f"/{robot.name}", parameter_overrides=overrides(values)))
        deadline = time.monotonic() + timeout_s
        spin_until(nodes, lambda: sim.finished or time.monotonic() > deadline)
        if not sim.finished:
            raise AffordError(f"the team did not finish within {timeout_s:.0f} s")
        for node in nodes:
            wait_acked(node)
    finally:
        for node in nodes:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


def run_team(
    config: TeamConfig,
    single_process: bool = False,
    run_dir: str | Path | None = None,
    verbose: bool = False,
    start_timeout_s: float = 30.0,
    record: str | Path | None = None,
    foxglove: int | None = None,
    await_nodes: tuple[str, ...] = (),
) -> dict:
    """Run every episode of `config` as ROS nodes; returns the result JSON object.
    `record`: a bag directory to record the run into from its first message (recorder.py).
    `foxglove`: a port on localhost to serve the run to the Foxglove app (foxglove_view.py).
    `await_nodes`: names of the user's own nodes that must subscribe to /clock,
    /world/targets and every pose before tick 0 (the simulator's await_subscribers)."""
    run_dir = Path(run_dir) if run_dir else Path(tempfile.mkdtemp(prefix="afford_team_"))
    run_dir.mkdir(parents=True, exist_ok=True)
    params = node_parameters(config, run_dir, start_timeout_s)
    if await_nodes:
        params["/sim"]["await_subscribers"] = list(await_nodes)
    recording = live = None
    names = [r.name for r in config.scenario.robots]
    team_kind = {"grid": config.scenario.world == "grid", "cbba": any(r.policy == "cbba" for r in config.robots.values())}
    if foxglove is not None:
        from .foxglove_view import NODE_NAME as FOXGLOVE_NODE
        from .recorder import TeamRecording

        params["/sim"]["await_subscribers"] = params["/sim"].get("await_subscribers", []) + [FOXGLOVE_NODE]
        live = TeamRecording(None, names, run_dir, foxglove_port=foxglove, **team_kind)
    if record:
        from .recorder import NODE_NAME, TeamRecording

        params["/sim"]["await_subscribers"] = params["/sim"].get("await_subscribers", []) + [NODE_NAME]
        try:
            recording = TeamRecording(record, names, run_dir, **team_kind)
        except BaseException:
            if live is not None:
                live.stop()
            raise
    params_file = run_dir / "params.yaml"
    params_file.write_text(yaml.safe_dump({k: {"ros__parameters": v} for k, v in params.items()}, sort_keys=False))
    steps = sum(s.max_steps for s in config.scenarios)
    per_tick = config.deadline_s if config.stepping == "lockstep" else 1.0 / config.rate_hz
    timeout_s = start_timeout_s + 30.0 + steps * (per_tick + 0.05)
    started = time.perf_counter()
    try:
        if single_process:
            os.environ.update({k: v for k, v in ros_environment().items() if k.startswith(("ROS_", "RMW_"))})
            _run_single_process(config, params, timeout_s, verbose)
        else:
            _run_processes(config, run_dir, params_file, verbose, timeout_s)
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
        raise AffordError(f"the simulator wrote no result (logs in {run_dir})")
    result = json.loads(result_path.read_text())
    result["run_wall_time_s"] = time.perf_counter() - started
    result["run_dir"] = str(run_dir)
    if record:
        result["bag"] = str(record)
        result["recorder_cpu_s"] = recording.cpu_s
    return result
