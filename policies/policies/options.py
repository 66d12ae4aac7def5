"""The policies' options, in the one schema of every setting (sim_node.options.Option,
re-exported here for users' policies). A policy class lists its options
(Policy.options) and takes them as keyword arguments of the same names; from that one
list come the team YAML keys, the robot node's ROS parameters (description, read-only
unless live), the command-line flags of `afford solve`, `afford eval`, `afford render` and
`afford replay --as`, and the validation of every one of them. Adding an option to a
policy is one Option in its `options` and the keyword in its constructor.

Options that several policies share (rho, delta, the planners' score and lam, ...) are
defined once below and listed by each policy that takes them.
"""

from __future__ import annotations

from sim_node.options import Option, at_least_one, check_values, defaults, non_negative, positive, unit_interval  # noqa: F401

from .affordance_params import DELTA, RHO

# --------------------------------------------------------------------------- shared options

RHO_OPTION = Option("rho", float, RHO, "Algorithm 1 neighbour radius (arena units)", live=True, check=positive)
DELTA_OPTION = Option("delta", float, DELTA, "Algorithm 1 distance floor (the visit radius)", live=True, check=positive)
EUCLIDEAN_OPTION = Option("euclidean", bool, False, "affordance: straight-line distances even on a grid", live=True)
CHECKPOINT_OPTION = Option("checkpoint", str, "", "a learned policy's checkpoint file", live=True, path=True)
SAMPLE_OPTION = Option("sample", bool, False, "mappo: sample actions instead of argmax (seeded)", live=True)
SCORE_OPTION = Option(
    "score", str, "tdr", "cbba/sga: tdr (time-discounted reward) or time (marginal path time)", choices=("tdr", "time")
)
LAM_OPTION = Option("lam", float, 0.95, "cbba/sga: discount of the time-discounted reward", check=unit_interval)
BUNDLE_LIMIT_OPTION = Option("bundle_limit", int, 0, "cbba/sga: most targets per robot (0: no limit)", check=non_negative)
COMM_RANGE_OPTION = Option("comm_range", float, 0.0, "cbba: neighbour range of the bids graph (0: complete)", check=non_negative)
WARP_OPTION = Option("warp", bool, False, "cbba/sga: bid warping (bids never rise along a bundle)")
TIME_LIMIT_OPTION = Option("time_limit", float, 10.0, "exact: seconds per MILP solve", check=positive)
EFFORT_OPTION = Option(
    "effort", int, 40000, "lns: search work per plan (route evaluations; counted, not timed, so teammates agree)", check=positive
)

# Each built-in policy's options, here rather than only on its class so that the registry
# (and with it every CLI flag) knows them without importing the policy (torch, scipy).
AFFORDANCE_OPTIONS = (RHO_OPTION, DELTA_OPTION, EUCLIDEAN_OPTION)
SGA_OPTIONS = (SCORE_OPTION, LAM_OPTION, BUNDLE_LIMIT_OPTION, WARP_OPTION)
CBBA_OPTIONS = (SCORE_OPTION, LAM_OPTION, BUNDLE_LIMIT_OPTION, COMM_RANGE_OPTION, WARP_OPTION)
EXACT_OPTIONS = (TIME_LIMIT_OPTION,)
LATENCY_OPTION = Option(
    "latency_weight", float, 0.5, "lns: weight of the mean arrival time beside the makespan (0: only on ties)", check=non_negative
)
LNS_OPTIONS = (EFFORT_OPTION, LATENCY_OPTION)
CANDIDATES_OPTION = Option(
    "candidates", int, 4, "rollout: targets each robot tries besides the heuristic's (its most afforded)", check=non_negative
)
HORIZON_OPTION = Option("horizon", int, 120, "rollout: ticks a simulation runs at most", check=positive)
ROLLOUT_OPTIONS = (CANDIDATES_OPTION, HORIZON_OPTION)
MAPPO_OPTIONS = (CHECKPOINT_OPTION, SAMPLE_OPTION)
