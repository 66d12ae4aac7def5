"""The robot node's settings: its own (name, capability, policy, teammate model, graph
polling, the rho and delta of the affordance it publishes, the injected link) and,
through the registry, every built-in policy's options. One schema (sim_node.options.Option)
for the team YAML keys, the node's ROS parameters and their checks. No ROS here.
"""

from __future__ import annotations

import re

from policies.options import DELTA_OPTION, RHO_OPTION, Option, non_negative, positive
from policies.registry import POLICY_NAMES, builtin_options, options_of
from sim_node.errors import ConfigError
from sim_node.links import LINK_SETTINGS
from sim_node.scenario import ROBOT_NAME
from sim_node.settings import POSE_RELIABILITY


def roster(text: str) -> frozenset[str] | None:
    """The robots a `teammates` setting lists (comma- or space-separated), or None when it
    is empty: teammates are then found in the ROS graph."""
    names = frozenset(re.split(r"[\s,]+", text.strip())) - {""}
    return names or None


def _roster_problem(text: str) -> str | None:
    bad = sorted(n for n in roster(text) or () if not ROBOT_NAME.match(n))
    return f"not a robot name: {bad[0]!r}" if bad else None

# Who the robot is: the launcher gives them from the scenario, never a team YAML.
IDENTITY: tuple[Option, ...] = (
    Option("robot_name", str, "", "robot name when not run in a namespace"),
    Option("capability", float, 0.0, "this robot's capability b_i", check=non_negative),
)
POLICY = Option("policy", str, "affordance", f"decision policy: {', '.join(POLICY_NAMES)}, or your own as module:Class", live=True)
NODE_SETTINGS: tuple[Option, ...] = (
    POLICY,
    Option("stale_ticks", int, 3, "drop a teammate whose pose is older than this many ticks", check=non_negative),
    Option("teammate_wait_s", float, 0.3, "longest wait for teammates' poses (wall seconds)", check=positive),
    Option("graph_period_s", float, 0.2, "how often to look for teammates in the ROS graph (s)", check=positive),
    Option("graph_quiet_period_s", float, 1.0, "how often at least while the graph does not change (s; graph.py)",
           check=positive),
    Option("teammates", str, "", "the only robots to hear, comma-separated (empty: any robot found in the ROS graph; "
           "set it under a discovery server, whose clients are not told of others' endpoints)", check=_roster_problem),
    Option("evidence", bool, True, "believe a teammate less when it stands on a target it claims to afford and leaves it"),
    POSE_RELIABILITY,
    RHO_OPTION,  # also the published /<r>/affordance's
    DELTA_OPTION,
    *LINK_SETTINGS,
)  # fmt: skip
def robot_options(policy: str | None = None) -> dict[str, Option]:
    """Everything a robot can be set with besides who it is (IDENTITY): its node settings
    (`policy` among them), every built-in policy's options (a robot can be switched to
    any of them live), and `policy`'s own."""
    out = {o.name: o for o in NODE_SETTINGS}
    out.update({k: v for k, v in builtin_options().items() if k not in out})
    if policy is not None:
        out.update({o.name: o for o in options_of(policy) if o.name not in out})
    return out


def declare(declare_options, namespace: str) -> dict:
    """A robot node's settings, declared by declare_options(options) -> values (its ROS
    parameters): who it is, its policy, then what a robot of that policy takes (a user's
    class: its options too). Its name is its namespace's, or robot_name outside one."""
    values = declare_options([*IDENTITY, POLICY])
    values.update(declare_options([o for o in robot_options(values["policy"]).values() if o.name != "policy"]))
    values["robot_name"] = namespace.strip("/") or values["robot_name"]
    if not values["robot_name"]:
        raise ConfigError("run the robot node in a namespace (-r __ns:=/robot_0) or set robot_name")
    return values
