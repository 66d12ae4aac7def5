"""Options: the one schema of everything a policy (or a robot node) can be configured with.

An Option names a setting, its type, default and help, whether it may change while a
robot runs (`live`), and how a value is checked. A policy class lists its options
(Policy.options) and takes them as keyword arguments of the same names; from that one
list come the team YAML keys, the robot node's ROS parameters (description, read-only
unless live), the command-line flags of `afford solve`, `afford eval`, `afford render` and
`afford replay --as`, and the validation of every one of them. Adding an option to a
policy is one Option in its `options` and the keyword in its constructor.

Options that several policies share (rho, delta, the planners' score and lam, ...) are
defined once below and listed by each policy that takes them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sim_node.errors import ConfigError

from .affordance_params import DELTA, RHO

_TYPE_WORDS = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}


@dataclass(frozen=True)
class Option:
    name: str
    type: type  # bool, int, float or str
    default: Any
    help: str
    live: bool = False  # may be set on a running robot (its policy is rebuilt with it)
    check: Callable[[Any], str | None] | None = None  # returns what is wrong, or None
    choices: tuple = ()
    path: bool = False  # a file that must exist (a team YAML's relative path: relative to the YAML)

    def __post_init__(self):
        if self.type not in _TYPE_WORDS:
            raise TypeError(f"option {self.name}: type must be bool, int, float or str, not {self.type!r}")

    @property
    def flag(self) -> str:
        return "--" + self.name.replace("_", "-")

    def validate(self, value: Any, where: str = "") -> Any:
        """The value, checked and of the option's type (an int is a valid float); a
        ConfigError naming `where` (or the option) otherwise."""
        at = where or self.name
        kind = self.type
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if not isinstance(value, kind) or (kind is not bool and isinstance(value, bool)):
            raise ConfigError(f"{at}: expected {_TYPE_WORDS[kind]}, got {value!r}")
        if kind is float and not math.isfinite(value):
            raise ConfigError(f"{at}: must be finite, got {value!r}")
        if self.choices and value not in self.choices:
            raise ConfigError(f"{at}: expected one of {', '.join(map(str, self.choices))}, got {value!r}")
        problem = self.check(value) if self.check else None
        if problem:
            raise ConfigError(f"{at}: {problem}, got {value!r}")
        if self.path and value and not Path(value).is_file():
            raise ConfigError(f"{at}: no such file {value}")
        return value

    def parse(self, text: str, where: str = "") -> Any:
        """A value typed on a command line (`--option name=value`)."""
        if self.type is bool:
            lowered = text.strip().lower()
            if lowered not in ("true", "false", "1", "0", "yes", "no"):
                raise ConfigError(f"{where or self.name}: expected true or false, got {text!r}")
            return self.validate(lowered in ("true", "1", "yes"), where)
        try:
            value = self.type(text)
        except ValueError:
            raise ConfigError(f"{where or self.name}: expected {_TYPE_WORDS[self.type]}, got {text!r}") from None
        return self.validate(value, where)


def positive(value) -> str | None:
    return None if value > 0 else "must be positive"


def non_negative(value) -> str | None:
    return None if value >= 0 else "must be >= 0"


def unit_interval(value) -> str | None:
    return None if 0.0 < value < 1.0 else "expected a value in (0, 1)"


def check_values(options: tuple[Option, ...], values: dict, where: str, owner: str) -> dict:
    """Every value of `values` validated against `options` (keyed by name); an unknown name
    is a ConfigError that lists what `owner` takes."""
    known = {o.name: o for o in options}
    out = {}
    for name, value in values.items():
        if name not in known:
            allowed = ", ".join(known) or "none"
            raise ConfigError(f"{where}{name}: {owner} has no option {name!r} (its options: {allowed})")
        out[name] = known[name].validate(value, f"{where}{name}")
    return out


def defaults(options: tuple[Option, ...]) -> dict:
    return {o.name: o.default for o in options}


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
MAPPO_OPTIONS = (CHECKPOINT_OPTION, SAMPLE_OPTION)
