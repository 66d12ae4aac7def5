"""One policy object for the robots of a process that run the same stateless policy with
the same settings (Policy.stateless): a container then stacks their views and asks it
once (batched_decisions.py). A policy with state gets an object for each robot."""

from __future__ import annotations

import os

from policies.base import Policy
from policies.registry import make_policy, options_of


class SharedPolicies:
    def __init__(self):
        self._built: dict[tuple, Policy] = {}

    def get(self, name: str, values: dict) -> Policy:
        """Policy `name` with option `values`: the object robots of this process share
        when it is stateless (its files as they are now: a checkpoint rewritten since is
        loaded anew), a new one otherwise."""
        key = (name, tuple(sorted(values.items())), _file_stamps(name, values))
        if key in self._built:
            return self._built[key]
        policy = make_policy(name, values)
        if policy.stateless:
            self._built[key] = policy
        return policy


def _file_stamps(name: str, values: dict) -> tuple:
    stamps = []
    for opt in options_of(name):
        path = values.get(opt.name) if opt.path else None
        if path:
            stat = os.stat(path)
            stamps.append((opt.name, stat.st_size, stat.st_mtime_ns))
    return tuple(stamps)
