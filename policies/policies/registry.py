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
    euclidean: bool = False  # affordance: straight-line distances even on a grid
    score: str = "tdr"  # cbba, sga: "tdr" (time-discounted reward) or "time" (marginal path time)
    lam: float = 0.95  # cbba, sga: discount of the time-discounted reward
    bundle_limit: int = 0  # cbba, sga: most tasks per robot (0: no limit)
    comm_range: float = 0.0  # cbba: neighbour distance of the communication graph (0: complete)
    warp: bool = False  # cbba, sga: bid warping (bids never rise along a bundle)
    time_limit: float = 10.0  # exact: seconds per solve
    sample: bool = False  # mappo: sample actions instead of argmax (evaluation only)


_FACTORIES = {
    "greedy": lambda o: Greedy(),
    "affordance": lambda o: AffordanceHeuristic(rho=o.rho, delta=o.delta, euclidean=o.euclidean),
    "sga": lambda o: _planner("sga", o),
    "cbba": lambda o: _planner("cbba", o),
    "exact": lambda o: _planner("exact", o),
    "mappo": lambda o: _mappo(o),
}
POLICY_NAMES = tuple(_FACTORIES)


def _mappo(options: PolicyOptions) -> Policy:
    from .mappo_policy import MappoPolicy  # torch networks load only when asked for

    return MappoPolicy(options.checkpoint, sample=options.sample)


def _planner(name: str, o: PolicyOptions) -> Policy:
    """The planners of policies.plans: SGA, CBBA and the exact MILP."""
    if o.score not in ("tdr", "time"):
        raise ConfigError(f"score: expected 'tdr' or 'time', got {o.score!r}")
    if not 0.0 < o.lam < 1.0:
        raise ConfigError(f"lam: expected a discount in (0, 1), got {o.lam}")
    if o.bundle_limit < 0 or o.comm_range < 0 or o.time_limit <= 0:
        raise ConfigError("bundle_limit and comm_range must be >= 0 and time_limit > 0")
    if name == "sga":
        from .sga import SGAPolicy

        return SGAPolicy(o.score, o.lam, o.bundle_limit, o.warp)
    if name == "cbba":
        from .cbba import CBBAPolicy

        return CBBAPolicy(o.score, o.lam, o.bundle_limit, o.comm_range, o.warp)
    from .exact import ExactPolicy

    return ExactPolicy(o.time_limit)


def check_policy_name(name: str) -> None:
    if name not in _FACTORIES:
        raise ConfigError(f"unknown policy {name!r}; known policies: {', '.join(POLICY_NAMES)}")


def make_policy(name: str, options: PolicyOptions = PolicyOptions()) -> Policy:
    check_policy_name(name)
    return _FACTORIES[name](options)
