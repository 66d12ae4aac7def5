"""The kinds of world, by the name a scenario's "world" field gives: what each checks in
a scenario, which Dynamics it runs, and what robots must hear of it on ROS before they
can decide (a grid's map). Everything that differs between worlds is here, so a third
world is one more WorldKind in this module.

- continuous: the paper's MAPPO arena (positions inside [-1, 1]^2, MPE dynamics);
- mpe: MPE's simple_spread itself (open arena, agents of radius 0.15 that collide);
- grid: Appendix E's occupancy grid (sim_node.grid, sim_node.grid_scenario): integer
  cells, path-length distances, the map published latched on /world/map.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from pathlib import Path
from typing import Any

from .choices import WORLD_NAMES
from .dynamics import ARENA, ContinuousDynamics, Dynamics, MpeDynamics
from .errors import ScenarioError


class WorldKind(ABC):
    name: str
    data_key: str | None = None  # the scenario key holding this world's own data
    integer_positions = False  # positions are integer cells (scenario files write ints)
    description_topic: str | None = None  # what robots wait for before deciding (topics.MAP)

    @abstractmethod
    def check(self, data: Any, robots: list, targets: list, source: str, base_dir: Path | None):
        """Validate the world-specific parts of a scenario (ScenarioError naming the field);
        returns (normalised world data for the file, its parsed form for Scenario)."""

    @abstractmethod
    def dynamics(self, scenarios: list) -> Dynamics:
        """The Dynamics of a batch of this kind's scenarios (one for the whole batch)."""

    def description(self, scenarios: list):
        """The message robots need to decide in this world (None: nothing to hear)."""
        return None

    def dynamics_from_description(self, msg, current: Dynamics | None) -> Dynamics:
        """A robot's Dynamics from the description message (messages.MessageError if
        malformed); `current` is kept when the message describes the same world. Kinds
        without a description topic are never asked."""
        return current if current is not None else self.dynamics([])


class Continuous(WorldKind):
    name = "continuous"

    def check(self, data, robots, targets, source, base_dir):
        for what, items in (("robots", robots), ("targets", targets)):
            for k, e in enumerate(items):
                if abs(e.x) > ARENA or abs(e.y) > ARENA:
                    raise ScenarioError(
                        f"{source}: {what}[{k}]: position ({e.x}, {e.y}) is outside the arena [-{ARENA}, {ARENA}]^2"
                    )
        return None, None

    def dynamics(self, scenarios):
        return ContinuousDynamics


class Mpe(WorldKind):
    """MPE's simple_spread as PettingZoo has it: an open arena (positions anywhere),
    agents of radius 0.15 with contact forces, targets drawn from U(-1, 1)^2."""

    name = "mpe"

    def check(self, data, robots, targets, source, base_dir):
        return None, None  # open arena: any finite position (checked for every world)

    def dynamics(self, scenarios):
        return MpeDynamics


class Grid(WorldKind):
    name = "grid"
    data_key = "grid"
    integer_positions = True
    description_topic = "/world/map"

    def check(self, data, robots, targets, source, base_dir):
        from .grid_scenario import check_grid

        return check_grid(data, robots, targets, source, base_dir)

    def dynamics(self, scenarios):
        from .grid import GridDynamics

        maps = [s.grid_map for s in scenarios]
        if any(m is None for m in maps):
            raise ValueError("every scenario of a grid batch needs its grid map")
        if any(not maps[0].same_as(m) for m in maps[1:]):
            raise ValueError("a grid batch needs one map for every scenario")
        exclusive = {bool(s.grid.get("exclusive_cells", False)) for s in scenarios}
        if len(exclusive) != 1:
            raise ValueError("a grid batch needs one exclusive_cells setting")
        return GridDynamics(maps[0], exclusive=exclusive.pop())

    def description(self, scenarios):
        from .messages import map_to_msg

        self.dynamics(scenarios)  # one map for the whole run
        return map_to_msg(scenarios[0].grid_map)

    def dynamics_from_description(self, msg, current):
        from .grid import GridDynamics
        from .messages import msg_to_map

        grid = msg_to_map(msg)
        if isinstance(current, GridDynamics) and current.grid.same_as(grid):
            return current
        return GridDynamics(grid)


KINDS: dict[str, WorldKind] = {k.name: k for k in (Continuous(), Mpe(), Grid())}
WORLDS = tuple(KINDS)
assert WORLDS == WORLD_NAMES, "sim_node.choices names every world kind"
CONTINUOUS_SPACE = ("continuous", "mpe")  # worlds of generated continuous scenarios (sample_continuous)


def kind_of(scenarios: list) -> WorldKind:
    """The one kind of a batch (or a run) of scenarios."""
    names = {s.world for s in scenarios}
    if len(names) != 1:
        raise ValueError(f"a batch needs one kind of world, got {sorted(names)}")
    return KINDS[names.pop()]
