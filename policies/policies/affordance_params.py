"""Algorithm 1's two parameters, kept apart from policies.affordance (torch) so that the
options and the CLI know their defaults without it. Why these values: affordance.py."""

import math

DELTA = 0.1  # the distance floor: the visit radius
RHO = 2.0 * math.sqrt(2.0)  # the neighbour radius: the continuous arena's diagonal
