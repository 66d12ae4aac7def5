"""The robot node's settings: its own (teammate model, graph polling, the rho and delta of
the affordance it publishes) and, through the registry, every built-in policy's options.
One schema (policies.options.Option) for the team YAML keys, the node's ROS parameters
and their checks. No ROS here.
"""

from __future__ import annotations

import re

from policies.options import DELTA_OPTION, RHO_OPTION, Option, non_negative, positive
from policies.registry import builtin_options, options_of
from sim_node import links
from sim_node.scenario import ROBOT_NAME


def roster(text: str) -> frozenset[str] | None:
    """The robots a `teammates` setting lists (comma- or space-separated), or None when it
    is empty: teammates are then found in the ROS graph."""
    names = frozenset(re.split(r"[\s,]+", text.strip())) - {""}
    return names or None


def _roster_problem(text: str) -> str | None:
    bad = sorted(n for n in roster(text) or () if not ROBOT_NAME.match(n))
    return f"not a robot name: {bad[0]!r}" if bad else None

# The injected link (sim_node/links.py), the simulator's commands taking the same settings.
LINK_SETTINGS: tuple[Option, ...] = tuple(
    Option(name, type(default), default, text, check=lambda v, n=name: links.problem(n, v))
    for name, (default, text) in links.PARAMETERS.items()
)

NODE_SETTINGS: tuple[Option, ...] = (
    Option("stale_ticks", int, 3, "drop a teammate whose pose is older than this many ticks", check=non_negative),
    Option("teammate_wait_s", float, 0.3, "longest wait for teammates' poses (wall seconds)", check=positive),
    Option("graph_period_s", float, 0.2, "how often to look for teammates in the ROS graph (s)", check=positive),
    Option("graph_quiet_period_s", float, 1.0, "how often at least while the graph does not change (s; graph.py)",
           check=positive),
    Option("teammates", str, "", "the only robots to hear, comma-separated (empty: any robot found in the ROS graph; "
           "set it under a discovery server, whose clients are not told of others' endpoints)", check=_roster_problem),
    Option("evidence", bool, True, "believe a teammate less when it stands on a target it claims to afford and leaves it"),
    Option("pose_reliability", str, "reliable", "poses read reliable or best_effort (as the simulator writes them)",
           choices=("reliable", "best_effort")),
    RHO_OPTION,  # also the published /<r>/affordance's
    DELTA_OPTION,
    *LINK_SETTINGS,
)


def robot_options(policy: str | None = None) -> dict[str, Option]:
    """Everything a robot can be set with: its node settings, every built-in policy's
    options (a robot can be switched to any of them live), and `policy`'s own."""
    out = {o.name: o for o in NODE_SETTINGS}
    out.update({k: v for k, v in builtin_options().items() if k not in out})
    if policy is not None:
        out.update({o.name: o for o in options_of(policy) if o.name not in out})
    return out
