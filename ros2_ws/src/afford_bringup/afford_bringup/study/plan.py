"""What `afford study paper` trains and evaluates: every run of the paper's results
section, as data (no torch here).

A run is one training seed of one model: a variant (observation x reward), a reading of
the global reward, a world and a critic. The groups say which table or figure a run feeds:

- main: the four variants as the code reads them by default (global = completion bonus
  alone), continuous world: Table 1, Figures 2 and 4, Tables 2 and 3;
- global_step: the two global variants under the other reading (completion bonus plus
  Appendix D.1.1's step bonus): Table 3's second reading, Figure 5;
- step_bonus: the step bonus alone (baseline observation), Figure 5's other model;
- mpe: affordance and baseline in the world faithful to MPE's simple_spread;
- ablation: affordance and baseline with the critic's derived features left out.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

THRESHOLDS = {"targets": (4.75, "above"), "steps": (100.0, "below"), "reward": (20.0, "above")}


@dataclass(frozen=True)
class Settings:
    """The study's size; FULL is what `afford study paper` runs, QUICK its test size."""

    seeds: int = 3
    steps: int = 150_000  # env steps per run (main and global_step groups)
    side_steps: int = 150_000  # env steps per run of the mpe, ablation and step_bonus groups
    envs: int = 128
    rollout: int = 15
    eval_episodes: int = 100  # evaluation during training, every update (envs x rollout env steps)
    test_episodes: int = 500  # Tables 2 and 3: unseen scenarios
    timing_episodes: int = 50
    max_steps: int = 200  # the episode cap (docs/foundation.md)
    workers: int = 2  # runs trained side by side, one torch thread each
    compile: bool = True

    def to_dict(self) -> dict:
        return asdict(self)


FULL = Settings()
QUICK = Settings(
    seeds=2, steps=480, side_steps=240, envs=16, rollout=15, eval_episodes=4, test_episodes=8, timing_episodes=2,
    max_steps=40, compile=False,
)  # fmt: skip


@dataclass(frozen=True)
class Model:
    key: str
    label: str
    group: str
    variant: str
    world: str = "continuous"
    step_bonus: bool = False
    critic_features: bool = True


MODELS = (
    Model("affordance", "Affordance MAPPO", "main", "affordance"),
    Model("baseline", "Baseline MAPPO", "main", "baseline"),
    Model("global_affordance", "Aff+GlobalBonus MAPPO (bonus alone)", "main", "global_affordance"),
    Model("global", "GlobalBonus MAPPO (bonus alone)", "main", "global"),
    Model("global_affordance_step", "Aff+GlobalBonus MAPPO (bonus + step bonus)", "global_step", "global_affordance", step_bonus=True),
    Model("global_step", "GlobalBonus MAPPO (bonus + step bonus)", "global_step", "global", step_bonus=True),
    Model("step_bonus", "Step bonus MAPPO (baseline observation)", "step_bonus", "baseline", step_bonus=True),
    Model("mpe_affordance", "Affordance MAPPO, mpe world", "mpe", "affordance", world="mpe"),
    Model("mpe_baseline", "Baseline MAPPO, mpe world", "mpe", "baseline", world="mpe"),
    Model("ablation_affordance", "Affordance MAPPO, critic without derived features", "ablation", "affordance", critic_features=False),
    Model("ablation_baseline", "Baseline MAPPO, critic without derived features", "ablation", "baseline", critic_features=False),
)  # fmt: skip
BY_KEY = {m.key: m for m in MODELS}


@dataclass(frozen=True)
class Run:
    model: Model
    seed: int
    steps: int

    @property
    def name(self) -> str:
        return f"{self.model.key}_s{self.seed}"

    def train_config(self, settings: Settings) -> dict:
        """TrainConfig fields (the paper's hyperparameters are TrainConfig's defaults)."""
        m = self.model
        return {
            "variant": m.variant, "seed": self.seed, "world": m.world, "step_bonus": m.step_bonus,
            "critic_features": m.critic_features, "total_steps": self.steps, "envs": settings.envs,
            "rollout": settings.rollout, "eval_every": settings.envs * settings.rollout, "max_steps": settings.max_steps,
            "eval_episodes": settings.eval_episodes, "eval_argmax": False, "compile": settings.compile, "threads": 1,
        }  # fmt: skip


def runs(settings: Settings) -> list[Run]:
    """Every run, the long main ones first (two workers finish together more often)."""
    out = []
    for m in MODELS:
        steps = settings.steps if m.group in ("main", "global_step") else settings.side_steps
        seeds = 1 if m.group == "step_bonus" else settings.seeds  # Figure 5 shows one run per model
        out += [Run(m, s, steps) for s in range(seeds)]
    return sorted(out, key=lambda r: -r.steps)
