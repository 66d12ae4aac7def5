"""`afford study claim`: does the affordance observation halve the samples? The paper's
claim (1.6-1.9x fewer training steps to its thresholds) tested on its own terms, as a
factorial design (no torch here; the runs train through study.runner):

- core: network {paper, entity} x observation {baseline, affordance}, CORE seeds each, in
  the continuous world, the paper's hyperparameters and the study's reading of the rest
  (Algorithm 2 alone, one minibatch per epoch, 15-step rollouts);
- one factor at a time on the paper network, FACTOR seeds each: the reward (with the
  completion bonus), the batch (minibatches of 128 samples), the rollout (3 steps; the
  whole episode), the world (mpe).

Each cell trains both observations; the claim is their ratio (baseline / affordance) of
env steps, PPO updates and seconds to each threshold (claim_report.py).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

OBSERVATIONS = ("baseline", "affordance")


@dataclass(frozen=True)
class Cell:
    key: str
    label: str  # what differs from the paper network's base reading
    group: str  # core or factor
    changes: dict = field(default_factory=dict)  # TrainConfig fields (and `bonus`, `minibatch_samples`)
    budget: float = 1.0  # its runs' env steps, as a share of the settings' steps


CELLS = (
    # the entity network passes the paper's thresholds by about 80,000 env steps, 128-sample
    # minibatches sooner still; the paper network's 15-step runs need far more (docs/claim.md)
    Cell("entity", "entity network", "core", {"net": "entity"}, budget=0.5),
    Cell("paper", "paper network", "core", {"net": "paper"}),
    Cell("paper_bonus", "paper network, rewards with the completion bonus", "factor", {"net": "paper", "bonus": True}),
    Cell("paper_mb128", "paper network, minibatches of 128 samples", "factor", {"net": "paper", "minibatch_samples": 128},
         budget=0.5),
    Cell("paper_rollout3", "paper network, 3-step rollouts", "factor", {"net": "paper", "rollout": 3}),
    Cell("paper_rollout_full", "paper network, whole-episode rollouts", "factor", {"net": "paper", "rollout": "episode"}),
    Cell("paper_mpe", "paper network, mpe world", "factor", {"net": "paper", "world": "mpe"}),
)  # fmt: skip
CELL = {c.key: c for c in CELLS}


@dataclass(frozen=True)
class ClaimSettings:
    """The study's size; FULL is what `afford study claim` runs, QUICK its test size."""

    core_seeds: int = 5
    factor_seeds: int = 3
    steps: int = 299_520  # env steps per run (156 updates of 128 x 15), times its cell's budget
    envs: int = 128
    rollout: int = 15
    eval_every: int = 1_920  # env steps between evaluations, the same grid in every cell
    eval_episodes: int = 100
    max_steps: int = 200
    workers: int = 2
    compile: bool = True

    def to_dict(self) -> dict:
        return asdict(self)


FULL = ClaimSettings()
QUICK = ClaimSettings(core_seeds=2, factor_seeds=1, steps=480, envs=16, rollout=15, eval_every=240, eval_episodes=4,
                      max_steps=40, workers=2, compile=False)  # fmt: skip


@dataclass(frozen=True)
class ClaimRun:
    cell: Cell
    observation: str
    seed: int
    steps: int

    @property
    def name(self) -> str:
        return f"{self.cell.key}_{self.observation}_s{self.seed}"

    def train_config(self, settings: ClaimSettings) -> dict:
        c = dict(self.cell.changes)
        bonus = c.pop("bonus", False)
        samples = c.pop("minibatch_samples", None)
        rollout = c.pop("rollout", settings.rollout)
        rollout = settings.max_steps if rollout == "episode" else rollout
        variant = {"baseline": "global", "affordance": "global_affordance"}[self.observation] if bonus else self.observation
        per_update = settings.envs * rollout
        config = {
            "variant": variant, "seed": self.seed, "total_steps": self.steps, "envs": settings.envs, "rollout": rollout,
            "eval_every": max(settings.eval_every, per_update), "eval_episodes": settings.eval_episodes,
            "max_steps": settings.max_steps, "eval_argmax": False, "compile": settings.compile, "threads": 1, **c,
        }  # fmt: skip
        if samples:
            config["minibatches"] = max(1, per_update * 5 // samples)  # 5 robots' samples per env step
        return config


def runs(settings: ClaimSettings) -> list[ClaimRun]:
    out = []
    for cell in CELLS:
        seeds = settings.core_seeds if cell.group == "core" else settings.factor_seeds
        steps = round(settings.steps * cell.budget / settings.eval_every) * settings.eval_every
        out += [ClaimRun(cell, obs, s, steps) for s in range(seeds) for obs in OBSERVATIONS]
    # the slow cells first, so that two workers finish together more often
    slow = {"paper_mb128": 0, "entity": 1}
    return sorted(out, key=lambda r: slow.get(r.cell.key, 2))
