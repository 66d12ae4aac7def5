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
`net` is the network and the observation it sees: `entity` (attention over target and
teammate entities, any team size) or `paper` (the paper's flat observation at the trained
team size).

Every setting is an Option (policies.options) in TRAIN_OPTIONS: TrainConfig's fields,
their checks and `afford train`'s flags all come from that one list.
"""

from __future__ import annotations

import re
from dataclasses import asdict, dataclass, fields
from typing import TYPE_CHECKING

from sim_node.errors import ConfigError

from .affordance_params import DELTA, RHO
from .options import Option, non_negative, positive

if TYPE_CHECKING:  # sim_node.rewards imports torch; the CLI reads TrainConfig's defaults without it
    from sim_node.rewards import RewardConfig

VARIANTS = {
    "baseline": ("baseline", False),
    "affordance": ("affordance", False),
    "global": ("baseline", True),
    "global_affordance": ("affordance", True),
}
NETS = ("entity", "paper")  # the network, and with it the observation (docs/mappo.md)
WORLDS = ("continuous", "mpe")  # sim_node.scenario.TARGET_SPREAD's worlds (a test holds it), without importing torch


@dataclass(frozen=True)
class TrainOption(Option):
    """An Option of training. `cli` spells its flag where that is not --name (a switch
    whose default is on is --no-...); `identity` options make the run what it is, so a
    resumed run may not change them."""

    cli: str = ""
    identity: bool = False

    @property
    def flag(self) -> str:
        return self.cli or super().flag


def _at_least_one(value) -> str | None:
    return None if value >= 1 else "must be at least 1"


def _unit(value) -> str | None:
    return None if 0 < value <= 1 else "must be in (0, 1]"


_SIZE = re.compile(r"^([1-9][0-9]*)x([1-9][0-9]*)$")


def parse_sizes(text: str) -> list[tuple[int, int]]:
    """'3x3,5x10' -> [(3, 3), (5, 10)] (robots x targets); ValueError naming a bad one."""
    sizes = []
    for part in (p.strip() for p in text.split(",") if p.strip()):
        m = _SIZE.match(part)
        if not m:
            raise ValueError(f"expected robots x targets like 5x10, not {part!r}")
        sizes.append((int(m.group(1)), int(m.group(2))))
    return sizes


def _sizes(value: str) -> str | None:
    try:
        parse_sizes(value)
    except ValueError as exc:
        return str(exc)
    return None


TRAIN_OPTIONS = (
    TrainOption("variant", str, "affordance", "observation layout x reward structure", choices=tuple(VARIANTS), identity=True),
    TrainOption("net", str, "entity", "network and observation: entity (attention over target and teammate entities, any"
                " team size) or paper (the paper's flat observation, fixed team size; docs/mappo.md)",
                choices=NETS, identity=True),  # fmt: skip
    TrainOption("seed", int, 0, "seed of the networks, the scenarios and the sampling", identity=True),
    TrainOption("robots", int, 5, "robots per training scenario", check=_at_least_one, identity=True),
    TrainOption("targets", int, 5, "targets per training scenario", check=_at_least_one, identity=True),
    TrainOption("sizes", str, "", "a mix of team sizes to train on, robots x targets, comma-separated (3x3,5x5,20x40):"
                " each update plays the next size in turn, with envs x robots / N environments of N robots (the same"
                " samples an update); empty: robots x targets alone (docs/generalization.md)", check=_sizes),  # fmt: skip
    TrainOption("total_steps", int, 300_000, "environment steps to train in all, in whole updates (envs x rollout);"
                " with --resume, the total including the steps already trained", check=_at_least_one, cli="--steps"),  # fmt: skip
    TrainOption("envs", int, 128, "environments stepped together (the paper's batch 128)", check=_at_least_one),
    TrainOption("rollout", int, 15, "steps per environment per update (the paper does not say; 3 reaches the"
                " thresholds soonest, 15 ends better: docs/mappo.md)", check=_at_least_one),  # fmt: skip
    TrainOption("epochs", int, 10, "PPO epochs per update", check=_at_least_one),
    TrainOption("minibatches", int, 1, "minibatches per epoch", check=_at_least_one),
    TrainOption("lr", float, 3e-4, "Adam learning rate (actor and critic)", check=positive),
    TrainOption("gamma", float, 0.99, "discount factor", check=_unit),
    TrainOption("gae_lambda", float, 0.95, "GAE lambda", check=_unit),
    TrainOption("clip", float, 0.2, "PPO clip range", check=positive),
    TrainOption("entropy", float, 0.01, "entropy bonus coefficient", check=non_negative),
    TrainOption("value_coef", float, 1.0, "value loss coefficient", check=non_negative),
    TrainOption("max_grad_norm", float, 10.0, "gradient norm clip", check=positive),
    TrainOption("hidden", int, 64, "units of each hidden layer and of the attention (the paper's 64)",
                check=_at_least_one, identity=True),  # fmt: skip
    TrainOption("max_steps", int, 200, "episode step limit", check=_at_least_one),
    TrainOption("step_bonus", bool, False, "Appendix D.1.1's step bonus in the rewards (with a global variant: the"
                " paper's 'global reward' read as step bonus plus completion bonus)", identity=True),  # fmt: skip
    TrainOption("eval_every", int, 100_000, "env steps between evaluations", check=_at_least_one),
    TrainOption("eval_episodes", int, 100, "episodes per evaluation", check=_at_least_one),
    TrainOption("threads", int, 0, "threads the PPO update runs on, each op on one of them (0: as many as torch would use)",
                check=non_negative),
    TrainOption("world", str, "continuous", "continuous: the clamped arena; mpe: MPE's simple_spread (open arena,"
                " colliding agents)", choices=WORLDS, identity=True),  # fmt: skip
    TrainOption("critic_features", bool, True, "the entity critic's derived target features (nearest other able robot,"
                " fraction able); off: the ablation", cli="--no-critic-features", identity=True),  # fmt: skip
    TrainOption("compile", bool, True, "torch.compile the PPO update, networks and losses as one graph (the same maths)"
                " where it pays: runs of 100,000 env steps or more (a first compile on a machine takes 13-30 s, then it"
                " comes from disk); shorter runs are faster eager", cli="--no-compile"),  # fmt: skip
    TrainOption("eval_argmax", bool, True, "evaluate argmax actions too, not only sampled ones (off: half the"
                " evaluation time)", cli="--no-argmax-eval"),  # fmt: skip
    TrainOption("rho", float, RHO, "Algorithm 1 neighbour radius of the affordance observation", check=positive,
                identity=True),  # fmt: skip
    TrainOption("delta", float, DELTA, "Algorithm 1 distance floor and the visit radius of the rewards", check=positive,
                identity=True),  # fmt: skip
)
TRAIN_OPTION = {o.name: o for o in TRAIN_OPTIONS}


def _fields_from_options(cls):
    """cls as a dataclass whose fields are TRAIN_OPTIONS, in order, with their defaults."""
    cls.__annotations__ = {o.name: o.type.__name__ for o in TRAIN_OPTIONS}
    for o in TRAIN_OPTIONS:
        setattr(cls, o.name, o.default)
    return dataclass(cls)


@_fields_from_options
class TrainConfig:
    @property
    def layout(self) -> str:
        return VARIANTS[self.variant][0]

    def rewards(self) -> RewardConfig:
        from sim_node.rewards import RewardConfig

        return RewardConfig(step_bonus=self.step_bonus, global_bonus=VARIANTS[self.variant][1], delta=self.delta)

    def validate(self) -> TrainConfig:
        for o in TRAIN_OPTIONS:
            setattr(self, o.name, o.validate(getattr(self, o.name), o.name))
        if (self.envs * self.rollout * self.robots) < self.minibatches:
            raise ConfigError("minibatches: fewer samples per update than minibatches")
        if self.sizes and self.net == "paper":
            raise ConfigError("sizes: the paper network takes one team size (train it with --robots and --targets)")
        if self.net == "paper" and not self.critic_features:
            raise ConfigError("critic_features: the paper network's critic has no derived features to leave out")
        return self

    @property
    def team_sizes(self) -> list[tuple[int, int]]:
        """The sizes an update plays, in turn: the mix of `sizes`, else robots x targets."""
        return parse_sizes(self.sizes) or [(self.robots, self.targets)]

    def envs_of(self, robots: int) -> int:
        """Environments an update of `robots` robots plays: as many robot samples as envs x robots."""
        return max(1, round(self.envs * self.robots / robots)) if self.sizes else self.envs

    @property
    def steps_per_update(self) -> int:
        return self.envs * self.rollout

    def steps_of_update(self, update: int) -> int:
        """Env steps that update number `update` collects (its size's envs x rollout)."""
        sizes = self.team_sizes
        return self.envs_of(sizes[update % len(sizes)][0]) * self.rollout

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> TrainConfig:
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in known})
