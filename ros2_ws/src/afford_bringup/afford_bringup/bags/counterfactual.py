"""Counterfactual replay and rescoring of a bag: no ROS, no simulator.

Counterfactual: feed one robot's recorded inputs to another policy, tick by tick, and
report where its decision differs from the one the robot made. For every tick the robot
answered (its /<r>/cmd_vel stamped t), its view is rebuilt from what it subscribes to:
its own pose at t and t-1, /world/targets at t, each teammate's latest pose up to t and
capability, the world's description (a grid's map), through the robot node's own
TeamModel and view.team_view, so the view is built by the same code as on the robot. The
policy under test decides on that view; the recorded decision is the action of its
cmd_vel. As a check of the reconstruction, the view's affordance (Algorithm 1 with
rho/delta) is compared with what the robot published on /<r>/affordance for that tick.

Rescore: play each recorded episode again in the world from its recorded inputs alone.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch

from afford_nodes.teammates import TeamModel, natural_key
from afford_nodes.view import team_view
from sim_node import messages, topics
from sim_node.dynamics import ACTION_NAMES, ContinuousDynamics, action_of
from sim_node.rewards import VISIT_RADIUS
from sim_node.world_kinds import KINDS

from .format import BagError, BagReader


def split_episodes(stamped: list[tuple[int, object]]) -> list[list[tuple[int, object]]]:
    """Split (tick, value) in recorded order where ticks restart (a new episode at tick 0)."""
    out: list[list] = []
    last = None
    for tick, value in stamped:
        if last is None or tick < last:
            out.append([])
        out[-1].append((tick, value))
        last = tick
    return out


def bag_world(reader: BagReader) -> str:
    """The world kind a bag was recorded in: the kind whose description topic it holds,
    continuous when there is none."""
    for kind in KINDS.values():
        if kind.description_topic and kind.description_topic in reader.topics:
            return kind.name
    return "continuous"


def bag_dynamics(reader: BagReader):
    """The world's Dynamics as a robot node sets it: from the last recorded description
    (a grid's /world/map) of the bag's world kind, continuous when there is none."""
    for kind in KINDS.values():
        topic = kind.description_topic
        if topic and topic in reader.topics and reader.topics[topic].count:
            return kind.dynamics_from_description(reader.decoded(topic)[-1][1], None)
    return ContinuousDynamics


def bag_robots(reader: BagReader) -> list[str]:
    """Robots with a capability topic in the bag, in team order."""
    return sorted(topics.robots_in(reader.topics), key=natural_key)


class _Recorded:
    """A bag's contract topics, read once and split into episodes by tick."""

    def __init__(self, reader: BagReader):
        self.reader = reader
        self.robots = bag_robots(reader)
        self.dynamics = bag_dynamics(reader)

        def by_tick(topic, read):
            if topic not in reader.topics:
                return []
            return split_episodes([(v[0], v) for v in (read(m) for _, m in reader.decoded(topic))])

        self.poses = {r: by_tick(topics.POSE.path(r), messages.read_pose) for r in self.robots}
        self.caps = {r: messages.read_capability(reader.decoded(topics.CAPABILITY.path(r))[-1][1]) for r in self.robots}
        self.targets = by_tick(topics.TARGETS.path(), messages.cloud_to_targets)
        self.commands = {r: by_tick(topics.CMD_VEL.path(r), messages.read_command) for r in self.robots}
        # What the world scores with: the scenario's capability, which the simulator reports
        # for a robot whose published one differs (/diagnostics, afford/capability).
        self.true_caps = dict(self.caps)
        if topics.DIAGNOSTICS.path() in reader.topics:
            for _, msg in reader.decoded(topics.DIAGNOSTICS.path()):
                for status in msg.status:
                    if status.name == "afford/capability":
                        values = {kv.key: kv.value for kv in status.values}
                        self.true_caps[values["robot"]] = float(values["scenario"])

    def at(self, series: list, episode: int) -> dict:
        return dict(series[episode]) if episode < len(series) else {}

    def view(self, robot: str, episode: int, tick: int, poses: dict, bounds: dict | None = None):
        """The view robot `robot` had at `tick` (teammates: their latest pose up to tick).
        With `bounds` (teammate -> evidence bound, carried from tick to tick as the node
        carries its model), this tick's evidence is weighed first, as the node does."""
        own = poses[robot]
        model = TeamModel(robot, stale_ticks=1 << 30)
        for mate, ticks in poses.items():
            if mate == robot:
                continue
            model.discover(mate, 0)
            model.set_capability(mate, self.caps[mate])
            past = [t for t in ticks if t <= tick]
            if past:
                model.set_pose(mate, *ticks[max(past)])
        targets = self.at(self.targets, episode)[tick]
        if bounds is not None:
            for name, bound in bounds.items():
                model.mates[name].bound = bound
            bounds.update(model.observe(targets, VISIT_RADIUS))
        return team_view(robot, self.caps[robot], own[tick], own.get(tick - 1), model.members(tick), targets, self.dynamics)


def counterfactual(bag: str, robot: str, policy, rho: float, delta: float, label: str) -> dict:
    """Decisions of `policy` (a built Policy) on `robot`'s recorded inputs, beside the
    recorded ones; the affordance check uses rho and delta."""
    from policies.base import team_affordance
    from policies.registry import check_plays

    reader = BagReader(bag)
    check_plays(policy, bag_world(reader), f"{bag}: --policy {label}")
    for topic in (topics.POSE.path(robot), topics.CMD_VEL.path(robot), topics.CAPABILITY.path(robot), topics.TARGETS.path()):
        if topic not in reader.topics:
            robots = ", ".join(topics.robots_in(reader.topics)) or "none"
            raise BagError(f"{bag} has no {topic}; robots recorded in it: {robots}")
    rec = _Recorded(reader)
    first = next((t for episode in rec.targets for _, t in episode), None)
    if first is not None:  # and the team it was recorded with (a fixed-size actor's check)
        check_plays(policy, bag_world(reader), f"{bag}: --policy {label}", team=(len(rec.robots), len(first.requirements)))
    aff_topic = topics.AFFORDANCE.path(robot)
    affordances = [msg.data for _, msg in reader.decoded(aff_topic)] if aff_topic in reader.topics else []

    rows, aff_error, aff_index, bounds = [], 0.0, 0, {}
    for episode, answered in enumerate(rec.commands[robot]):
        poses = {r: rec.at(rec.poses[r], episode) for r in rec.robots}
        targets = rec.at(rec.targets, episode)
        policy.reset()
        for tick, (_, vx, vy) in answered:
            aff_index += 1  # the robot publishes one affordance right before each command
            if tick not in poses[robot] or tick not in targets:
                continue  # the robot answered a tick that was not recorded
            view, ego, _ = rec.view(robot, episode, tick, poses, bounds)
            chosen = int(policy.act(view)[0, ego])
            recorded = action_of(vx, vy)
            aff = team_affordance(view, rho, delta)[0, ego].numpy()
            published = affordances[aff_index - 1] if aff_index <= len(affordances) else None
            if published is not None and len(published) == len(aff):
                aff_error = max(aff_error, float(np.abs(np.asarray(published) - aff).max()))
            rows.append(
                {
                    "episode": episode,
                    "tick": tick,
                    "recorded": ACTION_NAMES[recorded],
                    "counterfactual": ACTION_NAMES[chosen],
                    "differs": chosen != recorded,
                    "best_target": int(np.argmax(aff)) if aff.size and aff.max() > 0 else -1,
                }
            )
    if not rows:
        raise BagError(f"{bag}: no tick where {robot} answered has its pose and targets recorded")
    differ = [r for r in rows if r["differs"]]
    return {
        "bag": str(reader.path),
        "robot": robot,
        "policy": label,
        "decisions": len(rows),
        "differences": len(differ),
        "affordance_max_abs_error": aff_error if affordances else None,
        "ticks": rows,
    }


def counterfactual_table(result: dict) -> str:
    lines = [f"{'episode':>7} {'tick':>5} {'recorded':>9} {result['policy']:>14}"]
    for r in result["ticks"]:
        if r["differs"]:
            lines.append(f"{r['episode']:>7} {r['tick']:>5} {r['recorded']:>9} {r['counterfactual']:>14}")
    if len(lines) == 1:
        lines = []
    share = result["differences"] / result["decisions"]
    lines.append(
        f"{result['robot']} under {result['policy']}: {result['differences']} of {result['decisions']}"
        f" decisions differ from the recording ({share:.0%})"
    )
    err = result["affordance_max_abs_error"]
    if err is not None:
        lines.append(f"rebuilt affordance vs recorded /{result['robot']}/affordance: max abs difference {err:.2e}")
    return "\n".join(lines)


def rescore(bag: str) -> list[dict]:
    """Play each recorded episode again in the world from its recorded inputs alone: start
    poses (tick 0), capabilities (the scenario's, where the simulator reported a robot
    claiming another), targets and the world's description as recorded, each
    tick every robot's recorded cmd_vel for that tick (none: stay), for as many ticks as
    were recorded. Returns the result fields (targets_completed, targets_total, steps,
    makespan, credit, visits) per episode, to hold against the recorded /diagnostics."""
    from sim_node.episode import EpisodeResult, play
    from sim_node.world import World

    reader = BagReader(bag)
    rec = _Recorded(reader)
    robots = [r for r in rec.robots if topics.POSE.path(r) in reader.topics]
    if not robots or topics.TARGETS.path() not in reader.topics:
        raise BagError(f"{bag}: rescoring needs /world/targets and the robots' pose and capability topics")
    results = []
    for k, episode in enumerate(rec.targets):
        last_tick = max(t for t, _ in episode)
        poses = {r: rec.at(rec.poses[r], k) for r in robots}
        start, _, names = rec.view(robots[0], k, 0, poses)
        truth = torch.tensor([[rec.true_caps[n] for n in names]], dtype=torch.float32)
        world = World.from_view(replace(start, capabilities=truth), max_steps=torch.tensor([last_tick]))
        answers = [rec.at(rec.commands[r], k) for r in names]

        def recorded(view, world=world, answers=answers, names=names):
            t = int(world.t[0])
            command = torch.zeros(1, len(names), 2)
            for i, a in enumerate(answers):
                if t in a:
                    command[0, i, 0], command[0, i, 1] = a[t][1], a[t][2]
            return command

        play(world, recorded)
        shape = _Shape(names, len(start.requirements[0]))
        results.append(EpisodeResult.from_world(world, shape).to_dict())
    return results


class _Shape:
    """What EpisodeResult.from_world reads of a scenario: robot names and target count."""

    def __init__(self, robots: list[str], targets: int):
        self.robot_names, self.targets = robots, range(targets)
