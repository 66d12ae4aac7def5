"""Distillation of a teacher policy into a MAPPO actor (DAgger: Ross, Gordon and Bagnell
2011), for `afford distill`.

An actor that observes the affordance heuristic's inputs learns, by PPO alone, to play
about as well as the heuristic and not better (docs/generalization.md). A teacher that
is a function of the same view but plays better (policies.rollout: the heuristic
improved by simulating the world forward) can be imitated: each iteration plays episodes
of one team size of the mix (the teacher drives the first iterations' episodes, then the
actor alone, so the states are the actor's own), labels every live robot's observation
with the teacher's action, keeps the labelled states of each size, and trains the actor
on them (cross-entropy). The actor kept is the one that did best on validation scenarios
(the trainer's own evaluation seeds, never `afford eval`'s) relative to the affordance
heuristic there, among those completing at least `min_target_rate` of targets.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import torch

from sim_node.scenario import generate_continuous, sample_continuous
from sim_node.world import World

from . import mappo_checkpoint as ckpt
from .distill_config import DistillConfig
from .mappo_config import TrainConfig
from .observations import Observation, observe


def _teacher(config: DistillConfig):
    from .registry import make_policy

    return make_policy(config.teacher, config.teacher_options)


def step_size(config: DistillConfig, it: int) -> float:
    """Adam's step size in iteration `it` (1-based): config.lr, or a cosine from lr in the
    first to lr_end in the last (a constant step keeps the actor moving among nearby ones)."""
    if config.lr_end is None or config.iterations < 2:
        return config.lr
    frac = (it - 1) / (config.iterations - 1)
    return config.lr_end + 0.5 * (config.lr - config.lr_end) * (1 + math.cos(math.pi * frac))


def widened(data: dict, train_config: TrainConfig, actor, hidden: int, seed: int):
    """`data` and its actor with `hidden` units, the same function (policies.widen): the
    critic and Adam's moments widened alike, so the checkpoint still resumes training."""
    from .widen import widen, widen_adam

    critic = ckpt.make_critic(train_config)
    critic.load_state_dict(data["critic"])
    wide_actor, wide_critic = widen(actor, hidden, seed), widen(critic, hidden, seed + 1)
    old = [*actor.parameters(), *critic.parameters()]
    new = [*wide_actor.parameters(), *wide_critic.parameters()]
    grown = {**data, "config": {**data["config"], "hidden": hidden}, "actor": wide_actor.state_dict(),
             "critic": wide_critic.state_dict(), "optimizer": widen_adam(data["optimizer"], old, new)}  # fmt: skip
    return grown, wide_actor


def play_labelled(world: World, teacher, student, obs_of, share: float, gen: torch.Generator):
    """Play `world` to its end; in each environment the teacher drives with probability
    `share` (drawn once per environment), else the student. Returns the live robots'
    observations (flat) and the teacher's action for each."""
    n = world.capabilities.shape[1]
    drives = torch.rand(world.batch, 1, generator=gen) < share
    seen, labels = [], []
    while not bool(world.done.all()):
        view = world.view()
        live = (~world.done).nonzero().squeeze(-1)
        part = view.rows(live)
        label = teacher.act(part)  # [L, N]
        obs = obs_of(part)
        seen.append(obs.flat())
        labels.append(label.reshape(-1))
        act = torch.zeros(world.batch, n, dtype=torch.long)
        with torch.no_grad():
            mine = student.act(part)
        act[live] = torch.where(drives[live], label, mine)
        world.step(act)
    return Observation.cat(seen), torch.cat(labels)


def validate(student, heuristic_steps: dict, scenarios: dict) -> dict:
    """Per size: the student's argmax target rate and mean steps, and its steps over the
    heuristic's on the same validation scenarios."""
    from sim_node.episode import rollout_batch

    row = {}
    for size, group in scenarios.items():
        stats = rollout_batch(group, student.act, compact=True)
        row[f"{size[0]}x{size[1]}"] = {
            "target_rate": round(stats["target_rate"], 4),
            "steps": round(stats["avg_steps"], 3),
            "vs_heuristic": round(stats["avg_steps"] / heuristic_steps[size], 4),
        }
    return row


def draw_weights(config: DistillConfig, kept: dict) -> torch.Tensor | None:
    """The chance that a gradient step's minibatch comes from each kept size: its share of
    the kept states, or with `balance` its share of the entries of `config.sizes` (so a
    3-robot size weighs as much as a 20-robot one), and then only once every size has
    states (None before: a first iteration on one size alone pulls the others' actions)."""
    if not config.balance:
        return torch.tensor([float(len(y)) for _, y in kept.values()])
    if set(kept) != set(config.sizes):
        return None
    return torch.tensor([float(config.sizes.count(size)) for size in kept])


def score(row: dict, min_target_rate: float) -> float:
    """The worst size's steps over the heuristic's (inf where a size misses the target rate):
    the goal is to beat the heuristic at every size."""
    sizes = [r for r in row.values() if isinstance(r, dict)]
    if any(r["target_rate"] < min_target_rate for r in sizes):
        return float("inf")
    return max(r["vs_heuristic"] for r in sizes)


def distill(init: str | Path, out: str | Path, config: DistillConfig, progress: bool = True) -> dict:
    """Train the actor of checkpoint `init` on `config.teacher`'s actions; write the best
    actor (with `init`'s other contents, and a `distilled` record) to `out`."""
    from sim_node.episode import rollout_batch

    from .mappo_train import TRAIN_EVAL_SEED_BASE, _LivePolicy
    from .registry import make_policy

    torch.set_num_threads(config.threads)
    data = ckpt.load(init)
    train_config = TrainConfig.from_dict(data["config"])
    if train_config.net != "entity":
        from sim_node.errors import ConfigError

        raise ConfigError(f"{init}: a {train_config.net}-network actor; distillation over team sizes needs the entity network")
    actor = ckpt.make_actor(train_config)
    actor.load_state_dict(data["actor"])
    if config.hidden and config.hidden < train_config.hidden:
        from sim_node.errors import ConfigError

        raise ConfigError(f"--hidden: {config.hidden} units, fewer than {init}'s {train_config.hidden}")
    if config.hidden and config.hidden != train_config.hidden:
        data, actor = widened(data, train_config, actor, config.hidden, config.seed)
        train_config = TrainConfig.from_dict(data["config"])
    optimizer = torch.optim.Adam(actor.parameters(), lr=config.lr)
    gen = torch.Generator().manual_seed(config.seed)
    teacher = _teacher(config)
    student = _LivePolicy(actor, train_config, sample=False)
    heuristic = make_policy("affordance")
    scenarios = {
        s: [generate_continuous(s[0], s[1], seed=TRAIN_EVAL_SEED_BASE + k, max_steps=train_config.max_steps)
            for k in range(config.eval_episodes)]
        for s in config.sizes
    }  # fmt: skip
    heuristic_steps = {s: rollout_batch(g, heuristic.act, compact=True)["avg_steps"] for s, g in scenarios.items()}

    def obs_of(view):
        return observe(view, train_config.layout, train_config.rho, train_config.delta)

    kept: dict[tuple[int, int], tuple[Observation, torch.Tensor]] = {}
    history = [{"iteration": 0, "states": 0, **validate(student, heuristic_steps, scenarios)}]
    best = (score(history[0], config.min_target_rate), 0, {k: v.clone() for k, v in actor.state_dict().items()})
    started, states, loss = time.perf_counter(), 0, torch.tensor(float("nan"))
    say = print if progress else (lambda *a, **k: None)
    say(f"start: {history[0]}", flush=True)
    for it in range(1, config.iterations + 1):
        if config.minutes and time.perf_counter() - started > 60 * config.minutes:
            say(f"stopped after {config.minutes} minutes", flush=True)
            break
        size = config.sizes[(it - 1) % len(config.sizes)]
        for group in optimizer.param_groups:
            group["lr"] = step_size(config, it)
        share = max(0.0, 1.0 - (it - 1) / config.teacher_iterations) if config.teacher_iterations else 0.0
        pos, cap, tpos, req = sample_continuous(config.envs_of(size[0]), size[0], size[1], gen)
        world = World(pos, cap, tpos, req, max_steps=min(config.max_steps, train_config.max_steps))
        actor.eval()
        t0 = time.perf_counter()
        obs, labels = play_labelled(world, teacher, student, obs_of, share, gen)
        t1 = time.perf_counter()
        new = len(labels)
        states += new
        if size in kept:
            old_obs, old_labels = kept[size]
            obs, labels = Observation.cat([old_obs, obs]), torch.cat([old_labels, labels])
        kept[size] = (obs.index(slice(-config.keep, None)), labels[-config.keep :])
        actor.train()
        weights = draw_weights(config, kept)
        pools = list(kept.values())
        for _ in range(config.steps_per_iteration if weights is not None else 0):
            o, y = pools[int(torch.multinomial(weights, 1, generator=gen))]
            rows = torch.randint(len(y), (min(config.batch, len(y)),), generator=gen)
            loss = torch.nn.functional.cross_entropy(actor(o.index(rows)), y[rows])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        actor.eval()
        say(f"{it}: {size[0]}x{size[1]}, {new} states, teacher share {share:.2f},"
            f" played {t1 - t0:.1f} s, trained {time.perf_counter() - t1:.1f} s", flush=True)
        if it % config.eval_every == 0 or it == config.iterations:
            row = {"iteration": it, "states": states, "loss": round(loss.item(), 4),
                   "elapsed_s": round(time.perf_counter() - started, 1), **validate(student, heuristic_steps, scenarios)}  # fmt: skip
            history.append(row)
            s = score(row, config.min_target_rate)
            if s < best[0] or not config.keep_best:
                best = (s, it, {k: v.clone() for k, v in actor.state_dict().items()})
            say(f"{it}: worst steps/heuristic {s:.4f} (best {best[0]:.4f} at {best[1]}) {row}", flush=True)
            write(out, init, data, config, history, best, heuristic_steps, states)
    return write(out, init, data, config, history, best, heuristic_steps, states)


def write(out, init, data: dict, config: DistillConfig, history: list, best: tuple, heuristic_steps: dict, states: int) -> dict:
    """Save the best actor so far (with `init`'s other contents and a `distilled` record)
    to `out`; called at every validation, so a run stopped early leaves its best actor."""
    record = {
        "init": str(init), "config": config.to_dict(), "history": history, "best_iteration": best[1],
        "best_score": best[0], "heuristic_steps": {f"{s[0]}x{s[1]}": round(v, 3) for s, v in heuristic_steps.items()},
        "states": states, "revision": ckpt.revision(),
    }  # fmt: skip
    earlier = data.get("distilled", [])
    ckpt.save(out, {**data, "actor": best[2], "distilled": [*earlier, record]})
    return record
