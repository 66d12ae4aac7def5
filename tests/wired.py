"""A team of brains wired to the simulator's stepping without ROS: what a lockstep or
realtime ROS team does, tick by tick, with the messages handed over in the simulator's
order (targets, then every pose) and each node's injected link in its brain or stepping.
A robot that cannot answer makes the tick wait for its deadline (lockstep), a robot that
waits for a teammate's lost pose waits out its teammate_wait_s; both take no wall time here."""

from __future__ import annotations

from afford_nodes.brain import LOOK, WAIT, Brain
from afford_nodes.decisions import decide, prepare
from afford_nodes.settings import robot_options
from afford_nodes.teammates import TeamTable
from sim_node import messages
from sim_node.links import Links
from sim_node.scenario import Scenario
from sim_node.stepping import Stepping


def settings(**values) -> dict:
    return {**{o.name: o.default for o in robot_options().values()}, "policy": "affordance", **values}


def play(scenario: Scenario, lockstep: bool = True, links: dict | None = None, late: dict | None = None,
         policies: dict | None = None, shared: bool = True, max_missed: int = 3) -> dict:  # fmt: skip
    """One episode's result; `links`: link_drop, link_delay_ticks, link_seed of every node;
    `late`: robot -> the tick its node starts at; `policies`: robot -> policy name."""
    links, late, policies = links or {}, late or {}, policies or {}
    names = scenario.robot_names
    tables: dict = {}
    provider = (lambda hearing: tables.setdefault(hearing, TeamTable())) if shared else None
    brains = {
        r.name: Brain(r.name, r.capability, settings(policy=policies.get(r.name, "affordance"), **links), tables=provider)
        for r in scenario.robots
    }  # fmt: skip
    sim_links = Links(links.get("link_drop", 0.0), links.get("link_delay_ticks", 0), links.get("link_seed", 0), "sim")
    stepping = Stepping(names, lockstep, max_missed, late=set(late), links=sim_links)
    stepping.start(scenario)
    started: set[str] = set()

    def running(tick: int) -> list[Brain]:
        for name in names:
            if name not in started and tick >= late.get(name, 0):
                started.add(name)
                for b in brains.values():  # it joins the graph: everyone meets everyone there
                    if b.name in started:
                        b.meet(frozenset(started))
                for b in brains.values():
                    if b.name in started:
                        for other in started - {b.name}:
                            b.hear_mate_capability(other, brains[other].capability)
        return [brains[n] for n in names if n in started]

    def decide_ready(team: list[Brain]) -> bool:
        """The ready brains decide together; True when that completed a lockstep tick."""
        due, waiting = [], []
        for b in team:
            tick = b.ready()
            if tick == LOOK:
                b.descriptions_looked_up(frozenset(), float("inf"))
                tick = b.ready()
            (waiting if tick == WAIT else due if tick is not None else []).append(b)
        completed = False
        if due:
            pending, _ = prepare(due)
            for a in decide(pending):
                vx, vy = a.brain.command(a.tick, a.action)
                completed |= stepping.command(names.index(a.brain.name), a.tick, vx, vy)
        if not due and waiting:  # their teammate waits run out
            for b in waiting:
                b.wait_over()
            return decide_ready(team)
        return completed

    while not stepping.done:
        world = stepping.world
        tick = stepping.tick
        team = running(tick)
        completed = stepping.published()
        cloud = messages.cloud_to_targets(messages.targets_to_cloud(
            tick, world.target_positions[0], world.requirements[0], world.visited[0], world.visited_by[0]))  # fmt: skip
        for b in team:
            b.hear_targets(cloud, at=0.0)
        for name, (x, y) in zip(names, world.positions[0].tolist()):
            for b in team:
                if b.name == name:
                    b.hear_own_pose(tick, x, y)
                else:
                    b.hear_mate_pose(name, tick, x, y)
        completed |= decide_ready(team)
        if lockstep and not completed:
            stepping.deadline()
        elif not lockstep:
            stepping.rate()
        stepping.step()
    return stepping.result()
