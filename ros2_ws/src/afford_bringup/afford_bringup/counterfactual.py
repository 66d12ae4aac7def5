"""Counterfactual replay: feed one robot's recorded inputs to another policy, tick by tick,
and report where its decision differs from the one the robot made. No world runs: the
other robots and the targets do what they did in the recording.

For every tick the robot answered (its /<r>/cmd_vel stamped t), its view is rebuilt from
what it subscribes to: its own pose at t and t-1, /world/targets at t, each teammate's
latest pose up to t and capability (through the robot node's own TeamModel and
RobotNode.team_view, so the view is built by the same code as on the robot). The policy
under test decides on that view; the recorded decision is the action of its cmd_vel.
As a check of the reconstruction, the view's affordance (Algorithm 1 with --rho/--delta)
is compared with what the robot published on /<r>/affordance for that tick.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import torch

from .bag_format import BagError, BagReader


def _action_of(vx: float, vy: float) -> int:
    from sim_node.world import ACTIONS

    return int((ACTIONS - torch.tensor([vx, vy])).norm(dim=-1).argmin())


def _episodes(stamped: list[tuple[int, object]]) -> list[list[tuple[int, object]]]:
    """Split (tick, msg) in recorded order where ticks restart (a new episode at tick 0)."""
    out: list[list] = []
    last = None
    for tick, msg in stamped:
        if last is None or tick < last:
            out.append([])
        out[-1].append((tick, msg))
        last = tick
    return out


def map_topic() -> str:
    from afford_nodes import robot_node

    return getattr(robot_node, "MAP_TOPIC", "/world/map")


def _dynamics(reader: BagReader):
    """The world's motion model as the robot node sets it: grid moves once a map was
    published (the last recorded /world/map), the continuous world otherwise."""
    from sim_node.world import ContinuousDynamics

    topic = map_topic()
    if topic not in reader.topics or not reader.topics[topic].count:
        return ContinuousDynamics
    from sim_node.grid import GridDynamics
    from sim_node.grid_ros import msg_to_map

    return GridDynamics(msg_to_map(reader.decoded(topic)[-1][1]))


def _robots(reader: BagReader) -> list[str]:
    return sorted(t.split("/")[1] for t in reader.topics if t.count("/") == 2 and t.endswith("/capability"))


def counterfactual(bag: str, robot: str, policy_name: str, options) -> dict:
    from afford_nodes.robot_node import RobotNode
    from afford_nodes.teammates import TeamModel
    from policies.base import team_affordance
    from policies.registry import make_policy
    from sim_node import ros_io
    from sim_node.world import ACTION_NAMES

    reader = BagReader(bag)
    robots = _robots(reader)
    for topic in (f"/{robot}/pose", f"/{robot}/cmd_vel", f"/{robot}/capability", "/world/targets"):
        if topic not in reader.topics:
            raise BagError(f"{bag} has no {topic}; robots recorded in it: {', '.join(robots) or 'none'}")
    policy = make_policy(policy_name, options)
    dynamics = _dynamics(reader)

    def by_tick(topic, read):
        return _episodes([(read(msg)[0], msg) for _, msg in reader.decoded(topic)])

    poses = {r: by_tick(f"/{r}/pose", ros_io.read_pose) for r in robots if f"/{r}/pose" in reader.topics}
    caps = {r: ros_io.read_capability(reader.decoded(f"/{r}/capability")[-1][1]) for r in robots}
    targets = by_tick("/world/targets", ros_io.cloud_to_targets)
    commands = by_tick(f"/{robot}/cmd_vel", ros_io.read_command)
    affordances = [msg.data for _, msg in reader.decoded(f"/{robot}/affordance")] if f"/{robot}/affordance" in reader.topics else []

    rows, aff_error, aff_index = [], 0.0, 0
    for episode, answered in enumerate(commands):
        pose_at = {r: {t: ros_io.read_pose(m) for t, m in eps[episode]} for r, eps in poses.items() if episode < len(eps)}
        targets_at = {t: ros_io.cloud_to_targets(m) for t, m in targets[episode]} if episode < len(targets) else {}
        policy.reset()
        for tick, msg in answered:
            _, vx, vy = ros_io.read_command(msg)
            aff_index += 1  # the robot publishes one affordance right before each command
            own = pose_at.get(robot, {})
            if tick not in own or tick not in targets_at:
                continue  # the robot answered a tick that was not recorded
            model = TeamModel(robot, stale_ticks=1 << 30)
            for mate, ticks in pose_at.items():
                if mate == robot:
                    continue
                past = [t for t in ticks if t <= tick]
                model.discover(mate, 0)
                model.set_capability(mate, caps[mate])
                if past:
                    _, x, y = ticks[max(past)]
                    model.set_pose(mate, max(past), x, y)
            shim = SimpleNamespace(
                robot=robot, model=model, _targets=targets_at[tick], _pose=own[tick],
                _prev_pose=own.get(tick - 1), _capability=caps[robot], _dynamics=dynamics,
            )  # fmt: skip
            view, ego = RobotNode.team_view(shim, tick)
            chosen = int(policy.act(view)[0, ego])
            recorded = _action_of(vx, vy)
            aff = team_affordance(view, options.rho, options.delta)[0, ego].numpy()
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
        "policy": policy_name,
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
    poses (tick 0), capabilities and targets as recorded, each tick every robot's recorded
    cmd_vel for that tick (none: stay), for as many ticks as were recorded. Returns the
    result fields (targets_completed, targets_total, steps, makespan, credit, visits) per
    episode, to hold against the recorded /diagnostics summary."""
    from sim_node import ros_io
    from sim_node.episode import EpisodeResult
    from afford_nodes.teammates import natural_key
    from sim_node.world import ContinuousWorld

    reader = BagReader(bag)
    if map_topic() in reader.topics:
        raise BagError(f"{bag} is a grid-world run; rescoring replays continuous-world episodes only")
    robots = [r for r in _robots(reader) if f"/{r}/pose" in reader.topics]
    if not robots or "/world/targets" not in reader.topics:
        raise BagError(f"{bag}: rescoring needs /world/targets and the robots' pose and capability topics")
    robots.sort(key=natural_key)
    poses = {r: _episodes([(ros_io.read_pose(m)[0], ros_io.read_pose(m)) for _, m in reader.decoded(f"/{r}/pose")]) for r in robots}
    caps = [ros_io.read_capability(reader.decoded(f"/{r}/capability")[-1][1]) for r in robots]
    clouds = _episodes([(ros_io.cloud_to_targets(m)[0], ros_io.cloud_to_targets(m)) for _, m in reader.decoded("/world/targets")])
    cmds = {
        r: _episodes([(ros_io.read_command(m)[0], ros_io.read_command(m)) for _, m in reader.decoded(f"/{r}/cmd_vel")])
        if f"/{r}/cmd_vel" in reader.topics else []
        for r in robots
    }  # fmt: skip
    results = []
    for k, episode in enumerate(clouds):
        start = dict(episode)[0]
        last_tick = max(t for t, _ in episode)
        f32 = torch.float32
        world = ContinuousWorld(
            positions=torch.tensor([[[dict(poses[r][k])[0][1], dict(poses[r][k])[0][2]] for r in robots]], dtype=f32),
            capabilities=torch.tensor([caps], dtype=f32),
            target_positions=torch.from_numpy(start[1]).unsqueeze(0).to(f32),
            requirements=torch.from_numpy(start[2]).unsqueeze(0).to(f32),
            max_steps=torch.tensor([last_tick]),
        )
        answers = [dict(cmds[r][k]) if k < len(cmds[r]) else {} for r in robots]
        while not bool(world.done[0]):
            t = int(world.t[0])
            command = torch.zeros(1, len(robots), 2)
            for i, a in enumerate(answers):
                if t in a:
                    command[0, i, 0], command[0, i, 1] = a[t][1], a[t][2]
            world.step(command)
        shape = SimpleNamespace(robot_names=robots, targets=list(range(len(start[2]))))
        results.append(EpisodeResult.from_world(world, shape).to_dict())
    return results
