"""Policy names as users write them (team configs, `afford solve --planner`, the robot
node's `policy` parameter), and how each is built."""

from __future__ import annotations

from dataclasses import dataclass

from sim_node.errors import ConfigError

from .affordance import DELTA, RHO
from .base import Policy
from .heuristics import AffordanceHeuristic, Greedy


@dataclass(frozen=True)
class PolicyOptions:
    """Everything a policy may be configured with; each policy takes what it needs."""

    rho: float = RHO
    delta: float = DELTA
    checkpoint: str = ""


_FACTORIES = {
    "greedy": lambda o: Greedy(),
    "affordance": lambda o: AffordanceHeuristic(rho=o.rho, delta=o.delta),
}
POLICY_NAMES = tuple(_FACTORIES)


def check_policy_name(name: str) -> None:
    if name not in _FACTORIES:
        raise ConfigError(f"unknown policy {name!r}; known policies: {', '.join(POLICY_NAMES)}")


def make_policy(name: str, options: PolicyOptions = PolicyOptions()) -> Policy:
    check_policy_name(name)
    return _FACTORIES[name](options)
