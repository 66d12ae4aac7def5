"""How a robot decides (no ROS inside). What a user's own policy needs:

    from policies import GoalPolicy, Option, Policy, team_affordance
    from policies.options import RHO_OPTION, positive

Policy (base.py) is the interface, GoalPolicy (heuristics.py) a policy that picks a goal
target and lets the world steer to it, Option (options.py) how a policy declares its
settings; `policy: my_module:MyClass` in a team YAML runs it (registry.py).
"""

from __future__ import annotations

import importlib

# Imported on first use (PEP 562): `policies.registry` and `policies.options` stay free of
# torch, so the CLI parses its flags without it.
_LAZY = {
    "Exchange": "exchange", "Talking": "exchange", "Policy": "base", "team_affordance": "base", "GoalPolicy": "heuristics",
    "Option": "options",
}  # fmt: skip
__all__ = sorted(_LAZY)


def __getattr__(name: str):
    if name not in _LAZY:
        raise AttributeError(f"module 'policies' has no attribute {name!r}")
    return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
