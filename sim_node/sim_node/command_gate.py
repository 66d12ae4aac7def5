"""Whose commands move a robot (no ROS here: the simulator node hands in its Graph and
each command's sender GID, sender_subscription.py).

A robot is commanded only by the publisher its node owns; node names are not
authentication (docs/faults.md). The owner is, first, the publisher of its cmd_vel whose
node lives in the robot's namespace (else the only publisher). It keeps the robot while
the robot answers; once the robot is lost (it stopped answering: killed, restarting), a
publisher in the robot's namespace that speaks takes over (the restarted node), and any
publisher once the owner has left the graph. Every other publisher on the topic is an
intruder: its commands are ignored, and each is reported once.
"""

from __future__ import annotations

from . import topics
from .start_gate import Graph

REFUSE_AGAIN_S = 0.5  # a sender refused is asked about again (a graph query) at most this often


class CommandGate:
    def __init__(self, names: list[str]):
        self.names = list(names)
        self.owners: dict[str, bytes] = {}  # robot -> GID of its cmd_vel publisher
        self._intruders: set[tuple[str, str, str]] = set()  # (robot, node, gid) reported
        self._refused: dict[bytes, float] = {}  # sender -> when it was last refused
        self.notes: list[str] = []  # owners that changed, to log
        self.reports: list[tuple[str, str, str]] = []  # (robot, intruder node, text) to report

    def accepts(self, graph: Graph, n: str, sender: bytes, lost: bool, now: float) -> bool:
        """Whether a command on robot n's cmd_vel from `sender` moves it (`lost`: robot n
        has stopped answering)."""
        if sender == self.owners.get(n):
            return True
        if now - self._refused.get(sender, -1.0) < REFUSE_AGAIN_S and n in self.owners:
            return False
        if self.commander(graph, n, lost, sender=sender) == sender:
            return True
        self._refused[sender] = now
        self.check(graph, n, lost)
        return False

    def commander(self, graph: Graph, n: str, lost: bool, infos=None, sender: bytes | None = None) -> bytes | None:
        """GID of the publisher that commands robot n (None while undecided)."""
        owner = self.owners.get(n)
        if owner is not None and not lost:
            return owner
        infos = graph.publishers(topics.CMD_VEL.path(n)) if infos is None else infos
        known = {e.gid[:16]: e.namespace for e in infos}
        own = [g for g, ns in known.items() if ns == f"/{n}"]
        # "the only publisher" only once every publisher's node is known
        alone = len(known) == 1 and all(ns.startswith("/") for ns in known.values())
        if owner is None:
            chosen = own[0] if len(own) == 1 else next(iter(known)) if alone else None
        elif sender is not None and sender != owner and (sender in own or (owner not in known and alone)):
            chosen = sender
        else:
            chosen = owner
        if chosen is not None and chosen != owner:
            if owner is not None:
                self.notes.append(f"{n}: taking its commands from a new publisher in {known.get(chosen, '?')} (its node restarted?)")
            self.owners[n] = chosen
            self._intruders = {x for x in self._intruders if x[0] != n}  # a new owner: report the others again
        return chosen

    def check(self, graph: Graph, n: str, lost: bool) -> None:
        """Every publisher of robot n's cmd_vel other than its owner, not reported yet, into
        `reports`: its commands are ignored."""
        infos = graph.publishers(topics.CMD_VEL.path(n))
        owner = self.commander(graph, n, lost, infos)
        if owner is None:
            return
        node_of = {e.gid[:16]: f"{e.namespace.rstrip('/')}/{e.node}" for e in infos}
        for gid, who in node_of.items():
            if gid == owner or not who.startswith("/") or (n, who, gid.hex()) in self._intruders:
                continue  # (who: "_NODE_NAME_UNKNOWN_/..." until its node is discovered)
            self._intruders.add((n, who, gid.hex()))
            topic = topics.CMD_VEL.path(n)
            owned_by = node_of.get(owner, "(gone)")
            self.reports.append((n, who, f"{who} publishes on {topic}, which {n}'s node {owned_by} commands: its commands are ignored"))
