"""The trained MAPPO actor as a Policy: observation (the one builder) -> actor -> action.

Actions are the actor's most likely ones by default ("argmax"): deterministic, so a
lockstep ROS team equals the in-process rollout. `sample=True` draws from the actor's
distribution with a seeded generator instead (evaluation only).
"""

from __future__ import annotations

import os

import torch

from sim_node.world import TeamView

from .base import Policy
from .mappo_checkpoint import CheckpointError, load_actor
from .observations import observe
from .options import MAPPO_OPTIONS


class MappoPolicy(Policy):
    name = "mappo"
    options = MAPPO_OPTIONS
    worlds = ("continuous", "mpe")  # the actors are trained on these (the same observation)

    def __init__(self, checkpoint: str, sample: bool = False, seed: int = 0):
        if not checkpoint:
            raise CheckpointError("policy mappo needs a checkpoint (set `checkpoint:` or --checkpoint)")
        self.actor, self.config = load_actor(checkpoint)
        self.checkpoint = checkpoint
        stat = os.stat(checkpoint)
        self._file_stamp = (stat.st_size, stat.st_mtime_ns)
        self.sample = sample
        self._seed = seed
        self._generator = torch.Generator().manual_seed(seed)

    def reset(self) -> None:
        self._generator.manual_seed(self._seed)  # sampled episodes replay from their start

    @torch.no_grad()
    def act(self, view: TeamView) -> torch.Tensor:
        b, n = view.capabilities.shape
        return self._choose(observe(view, self.config.layout, self.config.rho, self.config.delta)).view(b, n)

    @torch.no_grad()
    def act_one(self, view: TeamView, ego: int) -> int:
        return int(self.act_rows(view, torch.tensor([ego]))[0])

    @torch.no_grad()
    def act_rows(self, view: TeamView, egos: torch.Tensor) -> torch.Tensor:
        return self._choose(observe(view, self.config.layout, self.config.rho, self.config.delta, egos.view(-1)))

    def batch_key(self):
        """Argmax actors of the same checkpoint file as loaded (path, size, mtime) act alike;
        sampling ones draw from each robot's own generator and are never batched."""
        return None if self.sample else (MappoPolicy, self.checkpoint, self._file_stamp)

    def acts_per_environment(self) -> bool:
        return True  # sampling too: its generator is shared by the batch, not kept per environment

    def _choose(self, obs) -> torch.Tensor:
        logits = self.actor(obs.flat())
        if self.sample:
            return torch.multinomial(logits.softmax(-1), 1, generator=self._generator).squeeze(-1)
        return logits.argmax(-1)

