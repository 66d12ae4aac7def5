"""Errors a user can cause and fix: each carries one message that names the problem."""


class AffordError(Exception):
    """Base of every user-facing error; the command line prints it without a traceback."""


class ScenarioError(AffordError):
    """A scenario file or generation request is malformed or infeasible."""


class ConfigError(AffordError):
    """A team config, command-line option or node parameter is invalid."""


class MapError(ScenarioError):
    """A grid map (a MovingAI .map file or a scenario's grid object) is malformed."""
