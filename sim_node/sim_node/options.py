"""Option: the one schema of every setting (no ROS).

An Option names a setting, its type, default and help, whether it may change while a
node runs (`live`), how a value is checked, and where a team YAML sets it (`team`). From
the options of each layer come the nodes' ROS parameters (declared with the help as
description, read-only unless live: ros_io.declare_options), the team YAML keys and
their checks (launch/team_config), the command-line flags (`afford solve`, `afford
train`, ...), and the settings table of docs/settings.md (`python -m
afford_bringup.settings_table`); each default is written once, here or beside its owner:
the simulator's in sim_node.settings, the injected link's in sim_node.links, the robot
node's in afford_nodes.settings, the policies' in policies.options, training's in
policies.mappo_config.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import ConfigError

_TYPE_WORDS = {bool: "true or false", int: "an integer", float: "a number", str: "a string", list: "a list of strings"}


@dataclass(frozen=True)
class Option:
    name: str
    type: type  # bool, int, float, str, or list (of strings)
    default: Any
    help: str
    live: bool = False  # may be set on a running node (a robot's policy is rebuilt with it)
    check: Callable[[Any], str | None] | None = None  # returns what is wrong, or None
    choices: tuple = ()
    path: bool = False  # a file that must exist (a team YAML's relative path: relative to the YAML)
    team: str = ""  # where a team YAML sets it ("stepping.rate_hz"), "" where it does not

    def __post_init__(self):
        if self.type not in _TYPE_WORDS:
            raise TypeError(f"option {self.name}: type must be bool, int, float, str or list, not {self.type!r}")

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
        if kind is list and isinstance(value, tuple):
            value = list(value)
        if not isinstance(value, kind) or (kind is not bool and isinstance(value, bool)):
            raise ConfigError(f"{at}: expected {_TYPE_WORDS[kind]}, got {value!r}")
        if kind is list and not all(isinstance(v, str) for v in value):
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
        """A value typed on a command line (`--option name=value`; a list: comma-separated)."""
        if self.type is list:
            return self.validate([v for v in (p.strip() for p in text.split(",")) if v], where)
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


def at_least_one(value) -> str | None:
    return None if value >= 1 else "must be at least 1"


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


