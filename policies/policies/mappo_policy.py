"""The trained MAPPO actor as a Policy: observation (the one builder) -> actor -> action.

Actions are the actor's most likely ones by default ("argmax"): deterministic, so a
lockstep ROS team equals the in-process rollout. `sample=True` draws from the actor's
distribution with a seeded generator instead (evaluation only).

An actor of the `paper` network reads a vector laid out for the team size it was trained
for; it refuses another team (check_team, and act) instead of guessing.
"""

from __future__ import annotations

import torch

from sim_node.errors import ConfigError
from sim_node.world import TeamView

from .base import Policy
from .mappo_checkpoint import CheckpointError, load_actor
from .observations import observe_as
from .options import MAPPO_OPTIONS


class MappoPolicy(Policy):
    name = "mappo"
    options = MAPPO_OPTIONS
    worlds = ("continuous", "mpe")  # the actors are trained on these (the same observation)
    stateless = True  # (a sampling one's generator draws for whatever rows it is asked about)

    def __init__(self, checkpoint: str, sample: bool = False, seed: int = 0):
        if not checkpoint:
            raise CheckpointError("policy mappo needs a checkpoint (set `checkpoint:` or --checkpoint)")
        self.actor, self.config = load_actor(checkpoint)
        self.checkpoint = checkpoint
        self.sample = sample
        self._seed = seed
        self._generator = torch.Generator().manual_seed(seed)

    def reset(self) -> None:
        self._generator.manual_seed(self._seed)  # sampled episodes replay from their start

    def check_team(self, robots: int, targets: int) -> None:
        """A ConfigError when this actor cannot play a team of `robots` x `targets`."""
        c = self.config
        if c.net == "paper" and (robots, targets) != (c.robots, c.targets):
            raise ConfigError(
                f"{self.checkpoint}: a paper-network actor, trained for {c.robots} robots x {c.targets} targets (its"
                f" observation has that size), cannot play {robots} robots x {targets} targets; train one for this"
                " team (--net paper --robots N --targets M) or use an entity-network actor (any team size)"
            )

    def _observe(self, view: TeamView, egos: torch.Tensor | None):
        self.check_team(view.capabilities.shape[1], view.requirements.shape[1])
        return observe_as(self.config.net, view, self.config.layout, self.config.rho, self.config.delta, egos)

    @torch.no_grad()
    def act(self, view: TeamView, egos: torch.Tensor | None = None) -> torch.Tensor:
        return self._choose(self._observe(view, egos)).view(view.capabilities.shape if egos is None else (-1,))

    def _choose(self, obs) -> torch.Tensor:
        logits = self.actor(obs.flat())
        if self.sample:
            return torch.multinomial(logits.softmax(-1), 1, generator=self._generator).squeeze(-1)
        return logits.argmax(-1)

