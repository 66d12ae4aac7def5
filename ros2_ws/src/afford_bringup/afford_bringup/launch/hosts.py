"""Simulated hosts: Linux network namespaces joined by veth links to a bridge.

Host k is the namespace `afh<pid>_<k>`, with one interface `eth0` at 10.<a>.<b>.<k + 1>/24,
whose peer `afv<pid>_<k>` is a port of the bridge `afbr<pid>` in the root namespace. The
bridge and its ports carry no address (IPv4 none given, IPv6 link-local turned off) and no
other port: a packet sent in a host namespace can only reach the other host namespaces,
never this machine's own interfaces. Each host's DDS is bound to its eth0 by a Fast DDS
profile written for it (UDPv4 only: no shared memory between hosts, no data sharing), with
multicast discovery and user data on the bridge (the simulator's process a profile of
its own, its readers off the data group: what it reads has it for only reader) or, where
`discovery="peers"`, unicast to every host's
address (what a network without multicast needs; ROS_STATIC_PEERS does the same for real
machines, README), or where `discovery="server"` a discovery server on host 0 (the
launcher starts it: discovery_server.py), again without multicast.

Names carry the launcher's pid, so that a later run can tell and remove what a killed one
left (sweep_stale). Everything goes in close(), which the launcher calls in a finally: after
the run, Ctrl-C, or an error.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

DATA_GROUP = "239.255.0.1"  # readers' multicast locator (the well-known user-data port)
_NS = re.compile(r"^afh(\d+)_\d+$")
_BRIDGE = re.compile(r"^afbr(\d+)$")


def hosts_refused() -> str | None:
    """Why simulated hosts cannot be made here (None: they can)."""
    if os.geteuid() != 0:
        return "simulated hosts need root (ip netns)"
    if shutil.which("ip") is None:
        return "simulated hosts need the `ip` command (iproute2)"
    probe = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True)
    if probe.returncode != 0:
        return f"ip netns is refused here: {probe.stderr.strip() or probe.returncode}"
    return None


def _ip(*args: str, ns: str | None = None, check: bool = True) -> subprocess.CompletedProcess:
    argv = ["ip", *(["-n", ns] if ns else []), *args]
    done = subprocess.run(argv, capture_output=True, text=True)
    if check and done.returncode != 0:
        raise OSError(f"{' '.join(argv)}: {done.stderr.strip()}")
    return done


def _alive(pid: int) -> bool:
    return Path(f"/proc/{pid}").exists()


def sweep_stale() -> list[str]:
    """Remove the namespaces and bridges of launchers that are gone; returns their names."""
    removed = []
    for line in _ip("netns", "list", check=False).stdout.splitlines():
        name = line.split()[0] if line.split() else ""
        m = _NS.match(name)
        if m and not _alive(int(m.group(1))):
            _ip("netns", "delete", name, check=False)
            removed.append(name)
    for line in _ip("-o", "link", "show", "type", "bridge", check=False).stdout.splitlines():
        name = line.split(":")[1].strip().split("@")[0]
        m = _BRIDGE.match(name)
        if m and not _alive(int(m.group(1))):
            _ip("link", "delete", name, check=False)
            removed.append(name)
    return removed


class SimulatedHosts:
    """K host namespaces on one bridge; run a process on host k with command(k, argv);
    cut(k) takes host k off the bridge (its link down: it hears nobody, nobody hears it),
    restore(k) puts it back."""

    def __init__(self, k: int, run_dir: Path, discovery: str = "multicast", placement: dict[str, int] | None = None):
        why = hosts_refused()
        if why:
            raise OSError(why)
        if discovery not in ("multicast", "peers", "server"):
            raise ValueError(f"discovery: expected multicast, peers or server, got {discovery!r}")
        sweep_stale()
        pid = os.getpid()
        self.k, self.discovery = k, discovery
        self.placement = dict(placement or {})
        self.bridge = f"afbr{pid}"
        self.namespaces = [f"afh{pid}_{i}" for i in range(k)]
        a, b = 100 + pid % 100, (pid // 100) % 250
        self.addresses = [f"10.{a}.{b}.{i + 1}" for i in range(k)]
        self.profiles = [Path(run_dir) / f"fastdds_host{i}.xml" for i in range(k)]
        self.simulator_profile = Path(run_dir) / "fastdds_host0_simulator.xml"  # the simulator's, on host 0
        self._made: list[tuple[str, ...]] = []
        try:
            self._make()
        except BaseException:
            self.close()
            raise

    def _make(self) -> None:
        _ip("link", "add", self.bridge, "type", "bridge")
        self._made.append(("link", self.bridge))
        _ip("link", "set", self.bridge, "addrgenmode", "none")  # no IPv6 link-local address in the root namespace
        _ip("link", "set", self.bridge, "up")
        for i, (ns, address) in enumerate(zip(self.namespaces, self.addresses)):
            veth = self._veth(i)
            _ip("netns", "add", ns)
            self._made.append(("netns", ns))
            _ip("link", "add", veth, "type", "veth", "peer", "name", "eth0", "netns", ns)
            self._made.append(("link", veth))
            _ip("link", "set", veth, "addrgenmode", "none")
            _ip("link", "set", veth, "master", self.bridge)
            _ip("link", "set", veth, "up")
            _ip("link", "set", "lo", "up", ns=ns)
            _ip("addr", "add", f"{address}/24", "dev", "eth0", ns=ns)
            _ip("link", "set", "eth0", "up", ns=ns)
            if self.discovery == "multicast":  # without the route, multicast is unreachable: a network without it
                _ip("route", "add", "224.0.0.0/4", "dev", "eth0", ns=ns)
            self.profiles[i].write_text(self._profile(address))
        self.simulator_profile.write_text(self._profile(self.addresses[0], readers_multicast=False))

    def _profile(self, address: str, readers_multicast: bool = True) -> str:
        """The DDS profile of a process at `address`. Its readers listen on the multicast
        data group where discovery is by multicast, so that what the simulator sends to
        every host (poses, targets, clock) goes once to the group; except the simulator's
        readers: what it reads (every robot's commands) has it for only reader, and in the
        group every host's participant would take each command off its socket and match
        it against its 200 readers before dropping it (the robots' commands were half the
        group's samples; measured in docs/scale.md)."""
        peers = ""
        if self.discovery == "peers":
            locators = "".join(
                f"<locator><udpv4><address>{a}</address></udpv4></locator>" for a in self.addresses
            )  # fmt: skip
            peers = f"<initialPeersList>{locators}</initialPeersList>"
        multicast = ""
        if self.discovery == "multicast" and readers_multicast:
            multicast = f"""
      <multicastLocatorList><locator><udpv4><address>{DATA_GROUP}</address></udpv4></locator></multicastLocatorList>"""
        return f"""<?xml version="1.0" encoding="UTF-8" ?>
<!-- A simulated host's DDS (afford_bringup/launch/hosts.py): UDPv4 on {address} only. -->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>host_udp</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList><address>{address}</address></interfaceWhiteList>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="afford_host" is_default_profile="true">
      <rtps>
        <userTransports><transport_id>host_udp</transport_id></userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <builtin>
          <discovery_config>
            <leaseDuration><sec>5</sec></leaseDuration>
            <leaseAnnouncement><sec>1</sec></leaseAnnouncement>
          </discovery_config>
          {peers}
        </builtin>
      </rtps>
    </participant>
    <data_writer profile_name="afford_host_writer" is_default_profile="true">
      <qos><data_sharing><kind>OFF</kind></data_sharing></qos>
    </data_writer>
    <data_reader profile_name="afford_host_reader" is_default_profile="true">
      <qos><data_sharing><kind>OFF</kind></data_sharing></qos>{multicast}
    </data_reader>
  </profiles>
</dds>
"""

    def environment(self, k: int, base: dict[str, str], role: str = "robots") -> dict[str, str]:
        """The environment of a process on host k: its DDS profile, discovery beyond
        localhost; `role` "simulator" (on host 0) for the simulator's profile."""
        if role not in ("robots", "simulator") or (role == "simulator" and k != 0):
            raise ValueError(f"role: expected robots, or simulator on host 0, got {role!r} on host {k}")
        env = dict(base)
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(self.simulator_profile if role == "simulator" else self.profiles[k])
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
        env.pop("ROS_STATIC_PEERS", None)
        env.pop("ROS_LOCALHOST_ONLY", None)
        return env

    def command(self, k: int, argv: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.namespaces[k], *argv]

    def _veth(self, k: int) -> str:
        return f"afv{os.getpid()}_{k}"

    def cut(self, k: int) -> None:
        _ip("link", "set", self._veth(k), "down")

    def restore(self, k: int) -> None:
        _ip("link", "set", self._veth(k), "up")

    def host_of(self, names: list[str]) -> dict[str, int]:
        """Host of each robot: the team in K contiguous blocks, in team order, unless the
        placement names its host."""
        n = len(names)
        return {name: self.placement.get(name, i * self.k // n) for i, name in enumerate(names)}

    def close(self) -> None:
        for kind, name in reversed(self._made):
            if kind == "netns":
                _ip("netns", "delete", name, check=False)
            else:
                _ip("link", "delete", name, check=False)
        self._made.clear()
