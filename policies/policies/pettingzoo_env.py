"""The continuous world as a PettingZoo ParallelEnv, for users who bring their own trainer.

    from policies.pettingzoo_env import parallel_env
    env = parallel_env(robots=5, targets=5, layout="affordance")
    obs, infos = env.reset(seed=0)
    obs, rewards, terminations, truncations, infos = env.step({a: 0 for a in env.agents})

Same world, rules and observations as training (batch of one World, the
observation builder of policies.observations flattened to a vector: ego, then targets,
then teammates). Each reset draws a new scenario from the env's seeded generator, or
plays `scenario=` (a Scenario) every time. It lives in `policies` rather than `sim_node`
because the observation uses Algorithm 1, and dependencies point sim_node <- policies.
"""

from __future__ import annotations

import functools

import numpy as np
import torch
from gymnasium import spaces
from pettingzoo import ParallelEnv

from sim_node.dynamics import ACTIONS
from sim_node.rewards import RewardConfig
from sim_node.scenario import DEFAULT_MAX_STEPS, Scenario, sample_continuous
from sim_node.world import World

from .observations import EGO_FEATURES, LAYOUTS, MATE_FEATURES, observe, target_features


class AffordParallelEnv(ParallelEnv):
    metadata = {"name": "afford_mrta_v0", "render_modes": []}

    def __init__(
        self,
        robots: int = 5,
        targets: int = 5,
        layout: str = "affordance",
        max_steps: int = DEFAULT_MAX_STEPS,
        rewards: RewardConfig | None = None,
        scenario: Scenario | None = None,
    ):
        if layout not in LAYOUTS:
            raise ValueError(f"unknown observation layout {layout!r}; known: {', '.join(LAYOUTS)}")
        if scenario is not None:
            robots, targets, max_steps = len(scenario.robots), len(scenario.targets), scenario.max_steps
        self.n, self.m, self.layout, self.max_steps = robots, targets, layout, max_steps
        self.reward_config = rewards or RewardConfig()
        self.scenario = scenario
        self.possible_agents = [f"robot_{i}" for i in range(robots)]
        self.agents: list[str] = []
        self._size = EGO_FEATURES + targets * target_features(layout) + (robots - 1) * MATE_FEATURES
        self._gen = torch.Generator().manual_seed(0)
        self.world: World | None = None

    @functools.cache  # noqa: B019  (PettingZoo's own pattern: one space object per agent)
    def observation_space(self, agent):
        return spaces.Box(-np.inf, np.inf, shape=(self._size,), dtype=np.float32)

    @functools.cache  # noqa: B019
    def action_space(self, agent):
        return spaces.Discrete(len(ACTIONS))

    def _observations(self) -> dict:
        obs = observe(self.world.view(), self.layout)
        flat = torch.cat([obs.ego[0], obs.targets[0].flatten(1), obs.mates[0].flatten(1)], dim=-1).numpy()
        return {a: flat[i].astype(np.float32) for i, a in enumerate(self.possible_agents) if a in self.agents}

    def reset(self, seed=None, options=None):
        if seed is not None:
            self._gen.manual_seed(int(seed))
        if self.scenario is not None:
            self.world = World.from_scenarios([self.scenario], self.reward_config)
        else:
            pos, cap, tpos, req = sample_continuous(1, self.n, self.m, self._gen)
            self.world = World(pos, cap, tpos, req, max_steps=self.max_steps, rewards=self.reward_config)
        self.agents = list(self.possible_agents)
        return self._observations(), {a: {} for a in self.agents}

    def step(self, actions):
        w = self.world
        index = torch.zeros(1, self.n, dtype=torch.long)
        for i, a in enumerate(self.possible_agents):
            if a in actions:
                index[0, i] = int(actions[a])
        step = w.step(index)
        all_visited = bool(w.visited.all())
        out_of_time = bool(w.t[0] >= self.max_steps) and not all_visited
        rewards = {a: float(step.rewards[0, i]) for i, a in enumerate(self.possible_agents) if a in self.agents}
        terminations = {a: all_visited for a in self.agents}
        truncations = {a: out_of_time for a in self.agents}
        infos = {a: {"targets_visited": int(w.visited.sum())} for a in self.agents}
        observations = self._observations()
        if all_visited or out_of_time:
            self.agents = []
        return observations, rewards, terminations, truncations, infos


def parallel_env(**kwargs) -> AffordParallelEnv:
    return AffordParallelEnv(**kwargs)
