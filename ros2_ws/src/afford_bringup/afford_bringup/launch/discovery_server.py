"""A Fast DDS discovery server for a team (`afford team --discovery server`).

Simple discovery tells every participant of every endpoint: at 50 robot processes about
300,000 endpoint announcements, and the participants' discovery sockets overflow
(docs/scale.md). Under a discovery server a client is told only of the endpoints that
match its own, so a robot that subscribes to its listed teammates' topics (the robot
node's `teammates` parameter, which the launcher fills with the team's names) learns of
about 100 endpoints instead of 6,000. The simulator and the recorder look at the whole
graph (who subscribes to what, every topic), so they are super clients, told of every
endpoint.

The pip wheels ship the server as `<venv>/bin/fast-discovery-server`, linked against
libraries that sit in the venv's lib folder and in `ros_fastrtps.libs`; a full ROS install
has `fastdds discovery` instead. No rclpy here.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import socket
import subprocess
import sys
import sysconfig
import time
from pathlib import Path

from sim_node.errors import AffordError

SUPER_CLIENT = {"ROS_SUPER_CLIENT": "TRUE"}  # Fast DDS's variable: a client told of every endpoint


def server_command(address: str, port: int) -> tuple[list[str], dict[str, str]]:
    """The command line of a discovery server listening on UDP address:port, and the
    variables it needs in its environment."""
    wheel = Path(sys.executable).parent / "fast-discovery-server"
    if wheel.is_file():
        libs = [Path(sys.prefix) / "lib", Path(sysconfig.get_paths()["purelib"]) / "ros_fastrtps.libs"]
        path = os.pathsep.join([*map(str, libs), *filter(None, os.environ.get("LD_LIBRARY_PATH", "").split(os.pathsep))])
        return [str(wheel), "-i", "0", "-l", address, "-p", str(port)], {"LD_LIBRARY_PATH": path}
    if shutil.which("fastdds"):
        return ["fastdds", "discovery", "--server-id", "0", "--udp-address", address, "--udp-port", str(port)], {}
    raise AffordError(
        f"--discovery server: no Fast DDS discovery server found ({wheel} or `fastdds` on PATH); "
        "install the requirements into this venv"
    )


def free_udp_port(address: str = "127.0.0.1") -> int:
    """A UDP port nobody listens on at `address` now (the server takes it a moment later)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((address, 0))
        return s.getsockname()[1]


def client_environment(locator: str) -> dict[str, str]:
    """What a process's environment gets to be a super client of the server at `locator`
    (address:port); a robot's drops ROS_SUPER_CLIENT (robot_environment)."""
    return {"ROS_DISCOVERY_SERVER": locator, **SUPER_CLIENT}


def robot_environment(env: dict[str, str]) -> dict[str, str]:
    """A robot process's environment: a plain client where `env` names a discovery server
    (it is told only of its teammates' endpoints, its `teammates` listing them)."""
    return {k: v for k, v in env.items() if k != "ROS_SUPER_CLIENT"} if env.get("ROS_DISCOVERY_SERVER") else env


@contextlib.contextmanager
def running(run_dir: Path, on: bool = True, address: str = "127.0.0.1", port: int | None = None, wrap=None):
    """A discovery server on `address` (at `port`, default a free one) for as long as the
    block runs (stopped after it, on an error or Ctrl-C too; its log is
    run_dir/discovery_server.log); yields what the team's environments get
    (client_environment), or {} when not `on`. `wrap(argv)`: the command that runs argv
    where the address is (a simulated host's namespace)."""
    if not on:
        yield {}
        return
    from .processes import die_with_parent, stop_group

    port = port or free_udp_port(address)
    argv, needs = server_command(address, port)
    argv = wrap(argv) if wrap else argv
    log_path = Path(run_dir) / "discovery_server.log"
    with open(log_path, "wb") as log:
        proc = subprocess.Popen(
            argv, env={**os.environ, **needs}, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            preexec_fn=die_with_parent,
        )  # fmt: skip
        try:
            time.sleep(0.2)  # a server that cannot start (its port taken, a library missing) is gone by then
            if proc.poll() is not None:
                log.flush()
                said = log_path.read_text(errors="replace").strip().splitlines()[-5:]
                raise AffordError(f"the discovery server exited with code {proc.returncode}: {' '.join(argv)}\n" + "\n".join(said))
            yield client_environment(f"{address}:{port}")
        finally:
            stop_group(proc)
