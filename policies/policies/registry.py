"""Policy names as users write them (team configs, `afford solve --planner`, `afford eval
--policy`, the robot node's `policy` parameter, `afford policy ROBOT NAME`), and how each
is built.

A name is a built-in policy (greedy, affordance, sga, cbba, exact, lns, mappo) or a user's
class as `module:Class` (`my_pkg.my_module:MyPolicy`): the module is imported from the
Python path (the current directory is on it), and the class must be a policies.Policy
that lists its options (policies.options) and takes them as keyword arguments. Every
problem is one ConfigError naming the policy: a module that does not import, a missing
class, a class that is not a Policy, an option it does not have, a bad value.
"""

from __future__ import annotations

import functools
import importlib
import inspect
import re
import sys
from typing import TYPE_CHECKING

from sim_node.errors import AffordError, ConfigError

from . import options as opts
from .options import Option, check_values, defaults

if TYPE_CHECKING:
    from .base import Policy

# name: (module, class, options). The options are known without importing the module, so
# the CLI builds its flags without torch (`afford --help` in a fraction of a second);
# test_plugins holds each class's options equal to its entry.
BUILTIN = {
    "greedy": ("policies.heuristics", "Greedy", ()),
    "affordance": ("policies.heuristics", "AffordanceHeuristic", opts.AFFORDANCE_OPTIONS),
    "sga": ("policies.sga", "SGAPolicy", opts.SGA_OPTIONS),
    "cbba": ("policies.cbba", "CBBAPolicy", opts.CBBA_OPTIONS),
    "exact": ("policies.exact", "ExactPolicy", opts.EXACT_OPTIONS),
    "lns": ("policies.lns", "LNSPolicy", opts.LNS_OPTIONS),
    "rollout": ("policies.rollout", "RolloutPolicy", opts.ROLLOUT_OPTIONS),
    "mappo": ("policies.mappo_policy", "MappoPolicy", opts.MAPPO_OPTIONS),
}
POLICY_NAMES = tuple(BUILTIN)
_DOTTED = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*$")
_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def is_builtin(name: str) -> bool:
    return name in BUILTIN


@functools.cache
def policy_class(name: str) -> type[Policy]:
    """The class of a policy name (built-in or `module:Class`)."""
    from .base import Policy

    if name in BUILTIN:
        module, cls_name, _ = BUILTIN[name]
        return getattr(importlib.import_module(module), cls_name)
    if ":" not in name:
        raise ConfigError(
            f"unknown policy {name!r}; known policies: {', '.join(POLICY_NAMES)}, or your own class as module:Class"
        )
    module, _, cls_name = name.partition(":")
    if not _DOTTED.match(module) or not _IDENT.match(cls_name):
        raise ConfigError(f"policy {name!r}: expected module:Class, like my_pkg.my_policy:MyPolicy")
    if "" not in sys.path:
        sys.path.append("")  # the current directory, as `python -m` has it
    try:
        mod = importlib.import_module(module)
    except ImportError as exc:
        raise ConfigError(f"policy {name!r}: cannot import {module} ({type(exc).__name__}: {exc})") from None
    except Exception as exc:  # the user's module raised while importing
        raise ConfigError(f"policy {name!r}: importing {module} failed ({type(exc).__name__}: {exc})") from None
    cls = getattr(mod, cls_name, None)
    if cls is None:
        raise ConfigError(f"policy {name!r}: module {module} has no {cls_name}")
    if not (isinstance(cls, type) and issubclass(cls, Policy)):
        raise ConfigError(f"policy {name!r}: {cls_name} is not a Policy (subclass policies.Policy)")
    if inspect.isabstract(cls):
        missing = ", ".join(sorted(cls.__abstractmethods__))
        raise ConfigError(f"policy {name!r}: {cls_name} does not implement {missing}")
    opts = cls.options
    if not (isinstance(opts, tuple) and all(isinstance(o, Option) for o in opts)):
        raise ConfigError(f"policy {name!r}: {cls_name}.options must be a tuple of policies.Option")
    return cls


def check_policy_name(name: str) -> None:
    policy_class(name)


def options_of(name: str) -> tuple[Option, ...]:
    return BUILTIN[name][2] if name in BUILTIN else policy_class(name).options


@functools.cache
def builtin_options() -> dict[str, Option]:
    """Every option of the built-in policies, by name (shared ones listed once)."""
    out: dict[str, Option] = {}
    for name in POLICY_NAMES:
        for opt in options_of(name):
            if out.setdefault(opt.name, opt) != opt:
                raise TypeError(f"two built-in policies define option {opt.name} differently")
    return out


def check_options(name: str, values: dict, where: str = "") -> dict:
    """`values` validated for policy `name`; an option it does not have is an error."""
    return check_values(options_of(name), values, where, f"policy {name}")


def make_policy(name: str, values: dict | None = None) -> Policy:
    """Build policy `name` with option values (missing ones take their defaults)."""
    cls = policy_class(name)
    given = check_options(name, values or {})
    kwargs = {**defaults(cls.options), **given}
    if name in BUILTIN:
        return cls(**kwargs)
    try:
        inspect.signature(cls).bind(**kwargs)
    except TypeError as exc:
        raise ConfigError(f"policy {name!r}: its constructor does not take its options ({exc})") from None
    try:
        return cls(**kwargs)
    except AffordError:
        raise
    except Exception as exc:  # a user's constructor failed: say so, in one line
        raise ConfigError(f"policy {name!r}: building it failed ({type(exc).__name__}: {exc})") from None


def check_plays(policy: Policy, world: str, where: str = "", team: tuple[int, int] | None = None) -> None:
    """A ConfigError when `policy` (or a member of a team of policies) cannot play `world`,
    or (a policy with a `check_team(robots, targets)` method, such as a paper-network MAPPO
    actor) a team of `team` = (robots, targets)."""
    from .team import TeamPolicy

    at = f"{where}: " if where else ""
    for p in policy.policies if isinstance(policy, TeamPolicy) else [policy]:
        if p.worlds is not None and world not in p.worlds:
            raise ConfigError(f"{at}policy {p.name} plays {' or '.join(p.worlds)} worlds only, not {world}")
        if team is not None and hasattr(p, "check_team"):
            try:
                p.check_team(*team)
            except ConfigError as exc:
                raise ConfigError(f"{at}{exc}") from None
