"""The settings of `afford distill` (policies.distill), without torch: the CLI's flags
and their defaults come from here."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

SIZES = ((3, 3), (5, 5), (5, 10), (10, 10), (15, 15), (20, 40))


@dataclass(frozen=True)
class DistillConfig:
    teacher: str = "rollout"
    teacher_options: dict = field(default_factory=dict)
    sizes: tuple[tuple[int, int], ...] = SIZES
    envs: int = 64  # environments of 5 robots an iteration; a size of N robots plays envs x 5 / N
    iterations: int = 60
    teacher_iterations: int = 6  # the teacher drives these first iterations' episodes (fewer and fewer)
    steps_per_iteration: int = 150  # gradient steps, each on a minibatch of one size's states
    batch: int = 512
    lr: float = 3e-4
    lr_end: float | None = None  # a cosine decay from lr to this over the iterations (None: lr throughout)
    keep: int = 60_000  # labelled states kept per size (the newest)
    hidden: int = 0  # widen the actor to this many units first, keeping its function (0: as it is)
    balance: bool = False  # each entry of `sizes` weighs the same in the draw (else each kept state does)
    eval_every: int = 6
    eval_episodes: int = 50
    min_target_rate: float = 0.99
    keep_best: bool = True  # False: the last actor, whatever its validation
    max_steps: int = 80  # collected episodes end here (a stuck actor's later states cost the teacher most)
    minutes: float = 0.0  # stop after this many minutes (0: no limit); the best actor so far is kept
    threads: int = 1  # the teacher's small batched simulations run fastest on one
    seed: int = 0

    def envs_of(self, robots: int) -> int:
        return max(4, round(self.envs * 5 / robots))

    def to_dict(self) -> dict:
        return asdict(self)
