"""A CBBA robot node's side of the consensus: bids on /cbba/bids (sim_node.grid_ros).

When the robot's CBBA policy has to plan at tick t (its first tick, or the world departed
from the plan), the link runs policies.cbba.CBBASession: it publishes its round-r message,
waits for the round-r messages of every other CBBA robot of the team, runs consensus,
and repeats until the session ends; then it hands the plan to the policy (PlanPolicy.adopt)
and calls back so the node answers tick t. The participants are the team's robots whose
nodes publish /cbba/bids, in team order: the rows the in-process TeamPolicy gives its CBBA
policy, so a lockstep ROS team plans exactly as `afford solve --team`. Robots of other
policies never see these messages. A session that hears from nobody for `wait_s` ends
with the robot's own bundle as it stands (logged).
"""

from __future__ import annotations

from typing import Callable

from rclpy.clock import Clock, ClockType
from std_msgs.msg import String

from policies.cbba import CBBASession, Message
from policies.plans import NONE, instance_of
from sim_node import ros_io
from sim_node.grid_ros import BIDS_TOPIC, QOS_BIDS, bids_to_msg, msg_to_bids


class CBBALink:
    def __init__(self, node, robot: str, finish: Callable[[int], None], wait_s: float = 2.0):
        self.node, self.robot, self.finish = node, robot, finish
        self.pub = node.create_publisher(String, BIDS_TOPIC, QOS_BIDS)
        self.sub = node.create_subscription(String, BIDS_TOPIC, self._on_bids, QOS_BIDS)
        self.inbox: dict[tuple[int, int], dict[str, dict]] = {}
        self.session: CBBASession | None = None
        self.tick = -1
        self._warn = ros_io.RateLimitedWarnings(node.get_logger())
        self._timer = node.create_timer(wait_s, self._on_timeout, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._timer.cancel()

    def participants(self, names: list[str]) -> list[str]:
        talking = {i.node_namespace.strip("/") for i in self.node.get_publishers_info_by_topic(BIDS_TOPIC)}
        return [n for n in names if n in talking or n == self.robot]

    def start(self, tick: int, view, names: list[str], policy) -> bool:
        """Begin consensus if the policy must plan at this tick; True: the command will
        come from the finish callback."""
        if not policy.needs_plan(view, 0):
            return False
        agents = self.participants(names)
        rows = [names.index(a) for a in agents]
        inst = instance_of(view, 0, rows)
        self.session = CBBASession(inst, agents.index(self.robot), policy.score, policy.bundle_limit, policy.comm_range, policy.warp)
        self.tick, self.agents, self.rows, self.view, self.policy = tick, agents, rows, view, policy
        self.inbox = {k: v for k, v in self.inbox.items() if k[0] >= tick}
        self._timer.reset()
        self._send(self.session.next_message())
        self._progress()
        return True

    def _send(self, msg: Message) -> None:
        s = self.session
        self.pub.publish(bids_to_msg(self.robot, self.tick, s.round, self.agents, s.inst.tasks, msg.y, msg.z, msg.s, msg.changed))

    def _on_bids(self, msg: String) -> None:
        try:
            bid = msg_to_bids(msg)
        except ros_io.MessageError as exc:
            self._warn.drop(BIDS_TOPIC, str(exc))
            return
        if bid["robot"] == self.robot or bid["tick"] < self.tick:
            return
        self.inbox.setdefault((bid["tick"], bid["round"]), {})[bid["robot"]] = bid
        self._progress()

    def _progress(self) -> None:
        while self.session is not None:
            s = self.session
            got = self.inbox.get((self.tick, s.round), {})
            others = [a for a in self.agents if a != self.robot]
            if not all(a in got for a in others):
                return
            tasks = s.inst.tasks.tolist()
            bad = [a for a in others if got[a]["agents"] != self.agents or got[a]["tasks"] != tasks]
            if bad:
                self._warn.drop(BIDS_TOPIC, f"{bad[0]} plans with other agents or targets; using its bids anyway")
            messages = {
                self.agents.index(a): Message(self.agents.index(a), got[a]["y"], got[a]["z"], got[a]["s"], got[a]["changed"])
                for a in others
            }
            self.inbox.pop((self.tick, s.round), None)
            self._timer.reset()
            if s.finish_round(messages):
                self._adopt()
                return
            self._send(s.next_message())

    def _on_timeout(self) -> None:
        if self.session is None:
            self._timer.cancel()
            return
        self.node.get_logger().warning(
            f"CBBA at tick {self.tick}: no bids from every teammate in time (round {self.session.round}); using my own bundle"
        )
        self._adopt()

    def _adopt(self) -> None:
        s, self.session = self.session, None
        self._timer.cancel()
        tasks = s.inst.tasks
        ego_row = self.rows[s.agent.i]
        owner = {int(tasks[j]): self.rows[int(w)] for j, w in enumerate(s.winners()) if w != NONE}
        every_visit = self.policy.replan_every_visit or not s.converged
        self.policy.adopt(self.view, 0, {ego_row: [int(tasks[j]) for j in s.agent.path]}, owner, every_visit)
        self.policy.stats.rounds += s.rounds
        self.policy.stats.messages += s.rounds * len(self.agents)
        self.finish(self.tick)

    def reset(self) -> None:
        """A new episode: ticks restart at 0."""
        self.session, self.tick, self.inbox = None, -1, {}
        self._timer.cancel()
