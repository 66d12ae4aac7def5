"""MAPPO training configuration: the paper's four variants and hyperparameters.

Variants (Appendix D): observation layout x reward structure.
- baseline:          baseline observation, standard rewards (Algorithm 2, no bonuses)
- affordance:        affordance-augmented observation, standard rewards
- global:            baseline observation, global team rewards
- global_affordance: affordance-augmented observation, global team rewards

"Global team rewards" is read as Algorithm 2 with use_global_bonus_rewards: the completion
bonus 5 x C_i / |T| when all targets are done. The step bonus (use_step_bonus_rewards) is a
separate flag, off by default: Appendix D.1.1 says the four variants were trained
without it after it made rewards fall as agents improved; `--step-bonus` reproduces that.

Defaults are Section 5's: lr 3e-4, gamma 0.99, GAE lambda 0.95, clip 0.2, entropy 0.01,
10 PPO epochs, two 64-unit layers. "Batch size 128" is read as 128 environments stepped
together per rollout: each update uses 128 envs x `rollout` steps x N robots samples, in
`minibatches` minibatches per epoch (a minibatch of 128 samples would make 10 epochs of
tiny CPU steps; the paper does not say which it meant). The rollout of 15 steps and one
minibatch follow MAPPO's own MPE configuration (short rollouts, num_mini_batch 1); 15
makes an update 1,920 env steps, so training can be evaluated every 2,000 env steps or
less, the resolution the sample-efficiency study needs.

`world` is continuous (the clamped arena) or mpe (MPE's simple_spread: open, colliding
agents). `critic_features` off drops the critic's two derived target features (the
nearest other able robot, the fraction of robots able): the ablation of docs/mappo.md.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import TYPE_CHECKING

from sim_node.errors import ConfigError

from .affordance_params import DELTA, RHO

if TYPE_CHECKING:  # sim_node.rewards imports torch; the CLI reads TrainConfig's defaults without it
    from sim_node.rewards import RewardConfig

VARIANTS = {
    "baseline": ("baseline", False),
    "affordance": ("affordance", False),
    "global": ("baseline", True),
    "global_affordance": ("affordance", True),
}


@dataclass
class TrainConfig:
    variant: str = "affordance"
    robots: int = 5
    targets: int = 5
    max_steps: int = 200
    envs: int = 128
    rollout: int = 15
    epochs: int = 10
    minibatches: int = 1
    lr: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip: float = 0.2
    entropy: float = 0.01
    value_coef: float = 1.0
    max_grad_norm: float = 10.0
    hidden: int = 64
    total_steps: int = 300_000  # environment steps (one step of one environment); see docs/mappo.md
    eval_every: int = 100_000
    eval_episodes: int = 100
    seed: int = 0
    step_bonus: bool = False
    rho: float = RHO
    delta: float = DELTA
    threads: int = 0  # torch threads; 0 leaves torch's default
    world: str = "continuous"
    critic_features: bool = True
    compile: bool = False  # torch.compile the PPO update's networks and losses as one graph (same maths, faster)
    eval_argmax: bool = True  # evaluate argmax actions too, not only sampled ones

    @property
    def layout(self) -> str:
        return VARIANTS[self.variant][0]

    def rewards(self) -> RewardConfig:
        from sim_node.rewards import RewardConfig

        return RewardConfig(step_bonus=self.step_bonus, global_bonus=VARIANTS[self.variant][1], delta=self.delta)

    def validate(self) -> TrainConfig:
        from sim_node.scenario import TARGET_SPREAD

        if self.world not in TARGET_SPREAD:
            raise ConfigError(f"world: MAPPO trains on {' or '.join(TARGET_SPREAD)} worlds, got {self.world!r}")
        if self.variant not in VARIANTS:
            raise ConfigError(f"unknown variant {self.variant!r}; known variants: {', '.join(VARIANTS)}")
        for name in ("robots", "targets", "max_steps", "envs", "rollout", "epochs", "minibatches", "hidden"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.total_steps < 1:
            raise ConfigError(f"total steps must be positive, got {self.total_steps}")
        if self.eval_every < 1 or self.eval_episodes < 1:
            raise ConfigError("eval_every and eval_episodes must be positive")
        for name in ("lr", "clip", "rho", "delta"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be positive, got {getattr(self, name)}")
        for name in ("gamma", "gae_lambda"):
            if not 0 < getattr(self, name) <= 1:
                raise ConfigError(f"{name} must be in (0, 1], got {getattr(self, name)}")
        if self.entropy < 0 or self.threads < 0:
            raise ConfigError("entropy and threads must not be negative")
        if (self.envs * self.rollout * self.robots) < self.minibatches:
            raise ConfigError("fewer samples per update than minibatches")
        from .observations import LAYOUTS  # here: the CLI reads TrainConfig's defaults without torch

        assert self.layout in LAYOUTS
        return self

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> TrainConfig:
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in known})
