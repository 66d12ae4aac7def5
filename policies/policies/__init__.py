"""How a robot decides (no ROS inside). What a user's own policy needs:

    from policies import GoalPolicy, Option, Policy, team_affordance
    from policies.options import RHO_OPTION, positive

Policy (base.py) is the interface, GoalPolicy (heuristics.py) a policy that picks a goal
target and lets the world steer to it, Option (options.py) how a policy declares its
settings; `policy: my_module:MyClass` in a team YAML runs it (registry.py).
"""

from .base import Exchange, Policy, team_affordance
from .heuristics import GoalPolicy
from .options import Option

__all__ = ["Exchange", "GoalPolicy", "Option", "Policy", "team_affordance"]
