"""Errors a user can cause and fix: each carries one message that names the problem."""


class AffordError(Exception):
    """Base of every user-facing error; the command line prints it without a traceback."""


class ScenarioError(AffordError):
    """A scenario file or generation request is malformed or infeasible."""


class ConfigError(AffordError):
    """A team config, command-line option or node parameter is invalid."""


class MapError(ScenarioError):
    """A grid map (a MovingAI .map file or a scenario's grid object) is malformed."""


class PolicyError(AffordError):
    """A user's policy raised while deciding: `raised` says what, in one line, and where."""

    def __init__(self, policy: str, raised: str):
        super().__init__(f"policy {policy} raised {raised}")
        self.policy, self.raised = policy, raised
