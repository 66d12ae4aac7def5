"""MAPPO training on the batched continuous world (no ROS, no per-environment loop).

Centralised training, decentralised execution: one actor shared by all robots (parameter
sharing) sees each robot's own observation; one critic, also shared, sees the global
state from that robot's seat (MAPPO's agent-specific global state). PPO's clipped
objective with an entropy bonus (Eq. 5), the clipped value loss (Eq. 6) on normalised
returns (running mean/std, MAPPO's ValueNorm), GAE, per-batch advantage normalisation.

Environments that finish are replaced at once by new ones drawn from the training
generator (seeded by the run's seed); evaluation uses separate seeded scenarios
(generate_continuous with seeds from EVAL_SEED_BASE), never a training draw.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import io
import json
import os
import shutil
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path

import torch
from torch import nn

from sim_node.episode import rollout_batch
from sim_node.errors import ConfigError
from sim_node.heap import keep_freed_memory
from sim_node.scenario import generate_continuous, sample_continuous
from sim_node.world import World
from sim_node.world_kinds import KINDS

from . import mappo_checkpoint as ckpt
from .mappo_config import TrainConfig
from .mappo_net import allow_onednn_in_compiled_graphs, init_output, traced_for_compile
from .mappo_policy import MappoPolicy
from .observations import FlatObservation, Observation, critic_state, observe_as, paper_state

COMPILE_FROM_STEPS = 100_000
PROCESS_OPTIONS = ("compile", "threads")  # how a process trains, not what: a resumed run takes them anew
TRAIN_EVAL_SEED_BASE = 900_000  # evaluation during training; `afford eval` defaults elsewhere
# The entity network's minibatch gradient is summed over pieces of at most this many rows:
# the attention's [rows, entities, 64] tensors of a piece stay in cache, where the whole
# minibatch's are memory-bound. The same gradient (to float rounding) and one optimiser step
# per minibatch (the fastest piece size of a sweep, docs/mappo.md). The paper network has no
# such tensors: its minibatch is split only for the threads (one piece each runs faster).
UPDATE_PIECE_ROWS = 2400
# Pieces are spread over the update's threads only from this many rows each: below it the
# threads mostly take turns at Python's GIL.
THREAD_PIECE_ROWS = 600
# The compiled graphs in C++ (inductor's cpp_wrapper): its kernels then run without holding
# Python's GIL, so the update's pieces run at once on its threads (with Python's wrapper,
# each fused kernel holds the GIL and the threads take turns).
_COMPILE_OPTIONS = {"cpp_wrapper": True}
# The cores a run of `threads` 0 uses: torch's own choice, read before any trainer sets it.
CORES = torch.get_num_threads()


class ValueNorm(nn.Module):
    """Running mean and variance of the returns (debiased EMA, as in MAPPO)."""

    def __init__(self, beta: float = 0.99999):
        super().__init__()
        self.beta = beta
        self.register_buffer("mean", torch.zeros(()))
        self.register_buffer("mean_sq", torch.zeros(()))
        self.register_buffer("debias", torch.zeros(()))

    def stats(self):
        d = self.debias.clamp(min=1e-5)
        mean = self.mean / d
        var = (self.mean_sq / d - mean**2).clamp(min=1e-2)
        return mean, var.sqrt()

    def update(self, x: torch.Tensor) -> None:
        w = self.beta
        self.mean.mul_(w).add_(x.mean() * (1 - w))
        self.mean_sq.mul_(w).add_((x**2).mean() * (1 - w))
        self.debias.mul_(w).add_(1 - w)

    def normalize(self, x):
        mean, std = self.stats()
        return (x - mean) / std

    def denormalize(self, x):
        mean, std = self.stats()
        return x * std + mean


class TrainingWorlds:
    """A batch of continuous (or mpe) worlds that refills finished environments in place:
    config.envs environments of config.robots x config.targets."""

    def __init__(self, config: TrainConfig, generator: torch.Generator):
        self.config, self.gen = config, generator
        self.dynamics = KINDS[config.world].dynamics([])
        self.world = self._fresh(config.envs)

    @classmethod
    def of_size(cls, config: TrainConfig, size: tuple[int, int], generator: torch.Generator) -> TrainingWorlds:
        """The worlds of one size of config's mix (config.envs_of(robots) environments)."""
        return cls(replace(config, robots=size[0], targets=size[1], envs=config.envs_of(size[0]), sizes=""), generator)

    def _fresh(self, count: int) -> World:
        c = self.config
        pos, cap, tpos, req = sample_continuous(count, c.robots, c.targets, self.gen, world=c.world)
        return World(pos, cap, tpos, req, max_steps=c.max_steps, rewards=c.rewards(), dynamics=self.dynamics)

    def refill(self, done: torch.Tensor) -> None:
        rows = done.nonzero().squeeze(-1)
        if rows.numel() == 0:
            return
        fresh = self._fresh(rows.numel())
        w, b = self.world, self.world.batch
        for name, value in vars(fresh).items():
            if isinstance(value, torch.Tensor) and value.dim() > 0 and value.shape[0] == rows.numel():
                current = getattr(w, name)
                if isinstance(current, torch.Tensor) and current.dim() > 0 and current.shape[0] == b:
                    current[rows] = value


@dataclass
class Rollout:
    obs: Observation | FlatObservation  # [T*E*N, ...]
    state: Observation | FlatObservation
    actions: torch.Tensor
    logp: torch.Tensor
    values: torch.Tensor  # normalised-space predictions
    returns: torch.Tensor  # normalised-space targets
    advantages: torch.Tensor


def compiles(config: TrainConfig) -> bool:
    """Whether the update of `config` is compiled: where it pays, and a C++ compiler at hand
    (inductor builds its kernels with one; without it the update runs eager, said once).
    It pays for runs of COMPILE_FROM_STEPS env steps or more: a shorter run does not win
    back a first compile on a machine (docs/mappo.md)."""
    if not (config.compile and config.total_steps >= COMPILE_FROM_STEPS):
        return False
    if not any(shutil.which(c) for c in (os.environ.get("CXX", "c++"), "g++", "clang++")):
        _say_once("note: no C++ compiler found (torch.compile needs one): the PPO update runs eager")
        return False
    return True


def _values(critic: nn.Module, state) -> torch.Tensor:
    with torch.no_grad():  # (grad mode is per thread)
        return critic(state).squeeze(-1)


def _pool(workers: int) -> ThreadPoolExecutor:
    """Threads of one torch thread each for the update's pieces (one pool per size, shared;
    a forked child makes its own: it has none of its parent's threads)."""
    return _pool_of(workers, os.getpid())


@functools.cache
def _pool_of(workers: int, pid: int) -> ThreadPoolExecutor:
    return ThreadPoolExecutor(workers, thread_name_prefix="afford-update", initializer=torch.set_num_threads, initargs=(1,))


def _fields(observation) -> list[torch.Tensor]:
    return [getattr(observation, f.name) for f in dataclasses.fields(observation)]


class _Losses(nn.Module):
    """A trainer's _losses_of as a module over its actor and critic (for functional_call)."""

    def __init__(self, trainer: Trainer, minibatch: int):
        super().__init__()
        self.actor, self.critic, self.trainer_losses, self.minibatch = trainer.actor, trainer.critic, trainer._losses_of, minibatch

    def forward(self, obs, state, *rest):
        return self.trainer_losses(obs, state, *rest, self.minibatch)


@functools.cache
def _say_once(text: str) -> None:
    print(text, file=sys.stderr)


class Trainer:
    def __init__(self, config: TrainConfig, resume: dict | None = None, compile: bool | None = None):
        """compile: None, where it pays (compiles()); True or False: so (a benchmark's peers)."""
        self.config = config.validate()
        # glibc's heap kept, as the afford command keeps it, for a trainer made from Python too:
        # else each minibatch faults in megabytes of fresh pages, its threads in turn on one mm
        keep_freed_memory()
        # The update's pieces run on `workers` threads of one torch thread each, and so does
        # all else: ops on two torch threads wait at every op for both cores, and where
        # another process holds one (any busy machine) each op waits for its turn there.
        self.workers = config.threads or CORES
        self.torch_threads = 1 if self.workers > 1 else self.workers  # (a benchmark's peer sets its own)
        torch.set_num_threads(self.torch_threads)
        torch.manual_seed(config.seed)
        self.gen = torch.Generator().manual_seed(config.seed)
        self.actor = ckpt.make_actor(config)
        self.critic = ckpt.make_critic(config)
        init_output(self.actor.mlp[-1], 0.01)
        init_output(self.critic.mlp[-1], 1.0)
        self.value_norm = ValueNorm()
        params = list(self.actor.parameters()) + list(self.critic.parameters())
        # fused: one kernel for all parameters instead of ten small ops each
        self.optimizer = torch.optim.Adam(params, lr=config.lr, eps=1e-5, fused=True)
        self.env_steps, self.updates, self.wall_s, self.history = 0, 0, 0.0, []
        if resume is not None:
            self.actor.load_state_dict(resume["actor"])
            self.critic.load_state_dict(resume["critic"])
            self.optimizer.load_state_dict(resume["optimizer"])
            for group in self.optimizer.param_groups:  # (loading takes the saved flag: a checkpoint of before)
                group["fused"] = True
            self.value_norm.load_state_dict(resume["value_norm"])
            self.env_steps, self.wall_s = resume["env_steps"], resume["wall_s"]
            self.updates = resume.get("updates", 0)
            self.history = list(resume.get("history", []))
            if "generator" in resume:
                self.gen.set_state(resume["generator"])
        # one batch of worlds per size of the mix (made when first played), an update a size in turn
        self.size_worlds: dict[tuple[int, int], TrainingWorlds] = {}
        self.worlds = self._worlds_of_update(self.updates)
        self.eval_scenarios = self._eval_scenarios((config.robots, config.targets))
        # a mix is also evaluated at each of its sizes (argmax steps and target rate, per size)
        self.size_eval = {s: self._eval_scenarios(s) for s in config.team_sizes} if config.sizes else {}
        # The update compiled: a piece's forward and backward, both networks and the losses,
        # in one graph (piece_gradient). The evaluation, whose batch shapes vary, stays eager.
        # (afford bench train sets a peer's piece_rows to a whole minibatch)
        self.piece_rows = UPDATE_PIECE_ROWS if config.net == "entity" else sys.maxsize
        self._seen_lengths: set[int] = set()  # piece lengths the losses ran at (compiled: have compiled)
        self._seen_value_rows: set[int] = set()  # and the rollouts' states the critic valued in halves
        self._gradient_graphs: dict[tuple, nn.Module] = {}  # compiled: piece_gradient's graph per input shapes
        self._tracing = threading.Lock()
        self._compile_options = dict(_COMPILE_OPTIONS)  # (the graphs compile at their first update)
        self._compiled_nets: dict[int, tuple[nn.Module, nn.Module]] = {}
        self._observe_view = self._observe_of
        self._step = self._step_of
        self.compiled = compiles(config) if compile is None else compile
        if self.compiled:
            # The encoders' autograd.Function made torch skip its on-disk cache of the traced
            # forward and backward, so each process compiled anew. Its key hashes the
            # Function's traced backward, so editing it misses the cache (checked).
            torch._functorch.config.autograd_cache_allow_custom_autograd_functions = True
            allow_onednn_in_compiled_graphs()
            self._observe_view = torch.compile(self._observe_of, dynamic=False, options=_COMPILE_OPTIONS)
            # (with Python's wrapper: the rollout runs on one thread, and the C++ one calls the
            # sample's multinomial through a generic fallback, with a warning at each compile)
            self._step = torch.compile(self._step_of, dynamic=False)

    def _eval_scenarios(self, size: tuple[int, int]) -> list:
        c = self.config
        return [
            generate_continuous(size[0], size[1], seed=TRAIN_EVAL_SEED_BASE + k, max_steps=c.max_steps, world=c.world)
            for k in range(c.eval_episodes)
        ]

    def _worlds_of_update(self, update: int) -> TrainingWorlds:
        sizes = self.config.team_sizes
        if len(sizes) == 1 and not self.config.sizes:
            return self.size_worlds.setdefault(sizes[0], TrainingWorlds(self.config, self.gen))
        size = sizes[update % len(sizes)]
        if size not in self.size_worlds:
            self.size_worlds[size] = TrainingWorlds.of_size(self.config, size, self.gen)
        return self.size_worlds[size]

    # ------------------------------------------------------------------ rollout

    def _observe(self, world: World):
        return self._observe_view(world.view(), world.t)

    def _observe_of(self, view, t: torch.Tensor):
        c = self.config
        obs = observe_as(c.net, view, c.layout, c.rho, c.delta)
        elapsed = t.float() / c.max_steps
        state = paper_state(view, obs, elapsed) if c.net == "paper" else critic_state(view, obs, elapsed, c.critic_features)
        return obs.flat(), state.flat()

    @torch.no_grad()
    def collect(self) -> Rollout:
        c = self.config
        torch.set_num_threads(self.torch_threads)
        self.worlds = self._worlds_of_update(self.updates)
        e, n, t_len = self.worlds.config.envs, self.worlds.config.robots, c.rollout
        obs_list, state_list = [], []
        actions = torch.zeros(t_len, e * n, dtype=torch.long)
        logp = torch.zeros(t_len, e * n)
        values = torch.zeros(t_len + 1, e * n)
        rewards = torch.zeros(t_len, e * n)
        dones = torch.zeros(t_len, e * n)
        critic = self._rollout_net(self.critic)
        for t in range(t_len):
            obs, state, actions[t], logp[t], rewards[t], dones[t], done = self._step(self.worlds.world)
            obs_list.append(obs)
            state_list.append(state)
            self.worlds.refill(done)
        _, state = self._observe(self.worlds.world)
        # The critic's values (for GAE only: acting does not wait for them) of all the states
        # at once, in halves on the update's threads: fewer, larger calls.
        states, rows = type(state).cat([*state_list, state]), values.numel()
        halves = [slice(0, rows // 2), slice(rows // 2, rows)]
        if self.workers > 1 and rows >= 2 * THREAD_PIECE_ROWS and rows in self._seen_value_rows:
            parts = list(_pool(self.workers).map(lambda h: _values(critic, states.index(h)), halves))
        else:  # (a new shape compiles: on this thread, once)
            parts = [_values(critic, states.index(h)) for h in halves]
            self._seen_value_rows.add(rows)
        values.copy_(torch.cat(parts).view_as(values))
        self.env_steps += t_len * e

        # GAE in return space: denormalise the critic's predictions first.
        v = self.value_norm.denormalize(values)
        adv = torch.zeros(t_len, e * n)
        last = torch.zeros(e * n)
        for t in reversed(range(t_len)):
            live = 1.0 - dones[t]
            delta = rewards[t] + c.gamma * v[t + 1] * live - v[t]
            last = delta + c.gamma * c.gae_lambda * live * last
            adv[t] = last
        returns = adv + v[:-1]
        self.value_norm.update(returns)
        return Rollout(
            obs=type(obs_list[0]).cat(obs_list),
            state=states.index(slice(0, t_len * e * n)),
            actions=actions.reshape(-1),
            logp=logp.reshape(-1),
            values=values[:-1].reshape(-1),
            returns=self.value_norm.normalize(returns).reshape(-1),
            advantages=adv.reshape(-1),
        )

    def _step_of(self, world: World):
        """A rollout step, in one graph where compiled (World.step is many small ops; the
        sample is torch's multinomial there too, from the same generator): the observation,
        state, sampled actions and their log-probabilities, the robots' rewards and dones,
        and the environments that finished."""
        obs, state = self._observe_of(world.view(), world.t)
        log_probs, probs = self._policy_of(obs)
        a = torch.multinomial(probs, 1, True).squeeze(-1)  # (Categorical's sample)
        step = world.step(a.view(world.batch, -1))
        n = a.shape[0] // world.batch
        logp = log_probs.gather(-1, a.unsqueeze(-1)).squeeze(-1)
        return obs, state, a, logp, step.rewards.reshape(-1), step.done.repeat_interleave(n).float(), step.done

    def _policy_of(self, obs) -> tuple[torch.Tensor, torch.Tensor]:
        """The actor's log-probabilities and probabilities, as Categorical(logits=...) forms them."""
        logits = self.actor(obs)
        log_probs = logits - logits.logsumexp(-1, keepdim=True)
        return log_probs, log_probs.softmax(-1)

    def _rollout_net(self, net: nn.Module) -> nn.Module:
        """`net`, compiled where the update is (one graph per team size): the rollout's
        attention then runs fused, as the update's does."""
        if not self.compiled:
            return net
        cached = self._compiled_nets.get(id(net))
        if cached is None or cached[0] is not net:
            cached = self._compiled_nets[id(net)] = (net, torch.compile(net, dynamic=False, options=_COMPILE_OPTIONS))
        return cached[1]

    # ------------------------------------------------------------------ update

    def update(self, batch: Rollout) -> dict:
        c = self.config
        torch.set_num_threads(self.torch_threads)
        total = batch.actions.numel()
        adv = (batch.advantages - batch.advantages.mean()) / (batch.advantages.std() + 1e-8)
        size = total // c.minibatches
        stats = {"policy_loss": 0.0, "value_loss": 0.0, "entropy": 0.0}
        count = 0
        params = list(self.actor.parameters()) + list(self.critic.parameters())

        def gradient_of(rows, piece):
            # each piece's share of the minibatch's mean losses, and its gradient
            part = piece if c.minibatches > 1 else slice(int(piece[0]), int(piece[-1]) + 1)  # a view
            grads, losses = self.piece_gradient(batch, adv, part, len(rows), params)
            return grads, losses.tolist()

        for _ in range(c.epochs):
            # one minibatch is the whole batch: its losses are means, so the order of its rows
            # does not matter, and in their own order its pieces are views, not copies
            order = torch.randperm(total, generator=self.gen) if c.minibatches > 1 else torch.arange(total)
            for k in range(c.minibatches):
                rows = order[k * size : (k + 1) * size]
                spread = min(self.workers, len(rows) // THREAD_PIECE_ROWS)
                pieces = rows.tensor_split(max(spread, -(-len(rows) // self.piece_rows), 1))
                work = functools.partial(gradient_of, rows)
                lengths = {len(p) for p in pieces}
                if spread > 1 and lengths <= self._seen_lengths:
                    results = list(_pool(self.workers).map(work, pieces))
                else:  # a new shape compiles: on this thread, once
                    results = [work(p) for p in pieces]
                    self._seen_lengths |= lengths
                # summed in piece order, as one backward per piece would accumulate them, and laid
                # out as the parameter (fused Adam reads a transposed gradient as if it were not)
                for p, *grads in zip(params, *(r[0] for r in results)):
                    grads = [g for g in grads if g is not None]
                    p.grad = functools.reduce(torch.Tensor.add_, grads[1:], grads[0]).contiguous() if grads else None
                for _, losses in results:
                    for key, x in zip(stats, losses):
                        stats[key] += x
                nn.utils.clip_grad_norm_(params, c.max_grad_norm)
                self.optimizer.step()
                count += 1
        self.updates += 1
        return {k: v / count for k, v in stats.items()}

    def piece_gradient(self, batch: Rollout, adv: torch.Tensor, rows, minibatch: int, params: list) -> tuple[tuple, torch.Tensor]:
        """The gradient of `rows`' share of a minibatch of `minibatch` rows' loss (one tensor a
        parameter of `params`, the actor's then the critic's; None for one it does not use)
        and that share of the minibatch's (policy loss, value loss, entropy). Compiled: the
        forward and backward in one graph, traced (make_fx) and compiled once per input
        shapes; its call runs no autograd, so nothing is saved for a backward and no tensor
        of it is Python's."""
        b = batch
        inputs = (b.obs.index(rows), b.state.index(rows), b.actions[rows], b.logp[rows], adv[rows], b.values[rows], b.returns[rows])
        if not self.compiled:
            loss, losses = self._losses_of(*inputs, minibatch)
            return torch.autograd.grad(loss, params, allow_unused=True), losses.detach()
        obs, state, *rest = inputs
        tensors = [*_fields(obs), *_fields(state), *rest]
        key = (minibatch, *((t.shape, t.stride()) for t in tensors))
        graph = self._gradient_graphs.get(key)
        if graph is None:
            with self._tracing:  # (a piece of new shapes on each thread: traced once)
                if key not in self._gradient_graphs:
                    self._gradient_graphs[key] = self._gradient_graph(type(obs), type(state), minibatch, params, tensors)
            graph = self._gradient_graphs[key]
        with torch.no_grad():  # (the graph holds the backward: no autograd around it)
            *grads, losses = graph(*params, *tensors)
        return tuple(grads), losses

    def _gradient_graph(self, obs_type, state_type, minibatch: int, params: list, tensors: list) -> nn.Module:
        """piece_gradient's forward and backward as one compiled graph of (parameters, the
        piece's tensors) -> (gradients, losses)."""
        from torch.fx.experimental.proxy_tensor import make_fx

        losses_of = _Losses(self, minibatch)
        names = [n for n, _ in losses_of.named_parameters()]
        n_obs, n_state = len(dataclasses.fields(obs_type)), len(dataclasses.fields(state_type))

        def gradient(*args):
            ps, xs = [p.detach().requires_grad_() for p in args[: len(params)]], args[len(params) :]
            obs, state = obs_type(*xs[:n_obs]), state_type(*xs[n_obs : n_obs + n_state])
            with torch.enable_grad():
                loss, losses = torch.func.functional_call(losses_of, dict(zip(names, ps)), (obs, state, *xs[n_obs + n_state :]))
                grads = torch.autograd.grad(loss, ps, allow_unused=True)
            return (*grads, losses.detach())

        with traced_for_compile():
            traced = make_fx(gradient)(*(p.detach() for p in params), *tensors)
        return torch.compile(traced, dynamic=False, options=self._compile_options)

    def _losses_of(self, obs, state, actions, logp, a, old, ret, minibatch: int) -> tuple[torch.Tensor, torch.Tensor]:
        c = self.config
        dist = torch.distributions.Categorical(logits=self.actor(obs))
        ratio = (dist.log_prob(actions) - logp).exp()
        policy_loss = -torch.min(ratio * a, ratio.clamp(1 - c.clip, 1 + c.clip) * a).mean()
        value = self.critic(state).squeeze(-1)
        clipped = old + (value - old).clamp(-c.clip, c.clip)
        value_loss = torch.max((value - ret) ** 2, (clipped - ret) ** 2).mean()
        losses = torch.stack([policy_loss, value_loss, dist.entropy().mean()]) * (actions.shape[0] / minibatch)
        return losses[0] - c.entropy * losses[2] + c.value_coef * losses[1], losses.detach()

    # ------------------------------------------------------------------ evaluation, saving

    @torch.no_grad()
    def evaluate(self) -> dict:
        row = {"env_steps": self.env_steps, "updates": self.updates, "wall_s": round(self.wall_s, 2)}
        for mode in ("sample", "argmax") if self.config.eval_argmax else ("sample",):
            policy = _LivePolicy(self.actor, self.config, sample=mode == "sample")
            stats = rollout_batch(self.eval_scenarios, policy.act, self.config.rewards(), compact=policy.stateless)
            row[f"{mode}_targets"] = round(float(stats["completed"].float().mean()), 4)
            row[f"{mode}_target_rate"] = round(stats["target_rate"], 4)
            row[f"{mode}_steps"] = round(stats["avg_steps"], 2)
            row[f"{mode}_reward"] = round(stats["avg_reward"], 3)
        policy = _LivePolicy(self.actor, self.config, sample=False)
        for (n, m), scenarios in self.size_eval.items():
            stats = rollout_batch(scenarios, policy.act, self.config.rewards(), compact=policy.stateless)
            row[f"argmax_steps_{n}x{m}"] = round(stats["avg_steps"], 2)
            row[f"argmax_target_rate_{n}x{m}"] = round(stats["target_rate"], 4)
        return row

    def payload(self) -> dict:
        c = self.config
        return {
            "format": ckpt.FORMAT,
            "version": ckpt.VERSION,
            "config": c.to_dict(),
            "variant": c.variant,
            "layout": c.layout,
            "features": ckpt.features(c),
            "trained_for": {"robots": c.robots, "targets": c.targets, **({"sizes": [list(s) for s in c.team_sizes]} if c.sizes else {})},
            "revision": ckpt.revision(),
            "env_steps": self.env_steps,
            "updates": self.updates,
            "wall_s": self.wall_s,
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "value_norm": self.value_norm.state_dict(),
            "generator": self.gen.get_state(),
            "history": self.history,
        }


class _LivePolicy(MappoPolicy):
    """The actor being trained, as a Policy, without a file."""

    def __init__(self, actor, config, sample):
        self.actor, self.config, self.sample = actor, config, sample
        self._seed = 0
        self._generator = torch.Generator().manual_seed(0)


def resumed_config(path: str, given: dict) -> tuple[TrainConfig, list[str]]:
    """The config a run resumed from checkpoint `path` trains with: the checkpoint's own
    settings, with those in `given` (TrainConfig fields a user set) applied on top; and a
    note for each setting `given` changes. A change to what makes the run what it is (an
    identity option: variant, network, team, world, ...) is a ConfigError."""
    from .mappo_config import TRAIN_OPTION

    saved = ckpt.load(path)["config"]
    old = TrainConfig.from_dict(saved).validate()
    changed = {k: v for k, v in given.items() if getattr(old, k) != v}
    refused = [k for k in changed if TRAIN_OPTION[k].identity]
    if refused:
        said = ", ".join(f"{TRAIN_OPTION[k].flag} {getattr(old, k)} (given {changed[k]})" for k in refused)
        raise ConfigError(f"{path}: the run was trained with {said}; a resumed run keeps them (train a new one instead)")
    notes = [
        f"{TRAIN_OPTION[k].flag} {v} replaces the checkpoint's {getattr(old, k)}"
        for k, v in changed.items() if k != "total_steps" and k not in PROCESS_OPTIONS
    ]  # fmt: skip
    # how this process runs (compiling, threads) is not a setting of the run: the flags' or the defaults
    local = {o.name: given.get(o.name, o.default) for o in TRAIN_OPTION.values() if o.name in PROCESS_OPTIONS}
    merged = TrainConfig.from_dict({**old.to_dict(), **given, **local}).validate()
    return merged, notes


def planned_steps(config: TrainConfig, done: int = 0, updates: int = 0) -> int:
    """The env steps a run of `config` ends at, from `done` after `updates` updates: whole
    updates (an update collects envs x rollout env steps; in a mix of sizes, its size's),
    so config.total_steps rounded up."""
    if done >= config.total_steps:
        return done
    if not config.sizes:
        per = config.steps_per_update
        return done + -(-(config.total_steps - done) // per) * per
    while done < config.total_steps:
        done += config.steps_of_update(updates)
        updates += 1
    return done


def train(config: TrainConfig, out: str | Path, log: str | Path | None = None, resume: str | None = None, progress=True):
    """Train until config.total_steps env steps in all, rounded up to whole updates
    (planned_steps; a resumed run counts the steps it was trained before); saves `out`
    after each evaluation.

    Returns the evaluation history (a list of dicts, also in the CSV/JSON log)."""
    from .mappo_config import TRAIN_OPTIONS

    called = time.perf_counter()  # a row's elapsed_s: since this call, evaluations and compiling included
    resume_data = None
    if resume:
        resume_data = ckpt.load(resume)
        old = TrainConfig.from_dict(resume_data["config"])
        keys = [o.name for o in TRAIN_OPTIONS if o.identity and o.name != "seed"]
        if any(getattr(old, k) != getattr(config, k) for k in keys):
            differ = [k for k in keys if getattr(old, k) != getattr(config, k)]
            said = lambda c: ", ".join(f"{k} {getattr(c, k)}" for k in differ)  # noqa: E731
            raise ConfigError(f"{resume}: trained as {said(old)}; cannot resume it as {said(config)}")
    trainer = Trainer(config, resume_data)
    out = Path(out)
    log = Path(log) if log else out.with_suffix(".csv")
    end = planned_steps(config, trainer.env_steps, trainer.updates)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=end, initial=trainer.env_steps, unit="step", dynamic_ncols=True)
    next_eval = (trainer.env_steps // config.eval_every + 1) * config.eval_every
    if not trainer.history:
        trainer.history.append({**trainer.evaluate(), "elapsed_s": round(time.perf_counter() - called, 2)})
    while trainer.env_steps < config.total_steps:
        start = time.perf_counter()
        before = trainer.env_steps
        batch = trainer.collect()
        losses = trainer.update(batch)
        trainer.wall_s += time.perf_counter() - start
        if bar is not None:
            bar.update(trainer.env_steps - before)
        if trainer.env_steps >= next_eval or trainer.env_steps >= config.total_steps:
            row = {**trainer.evaluate(), **{k: round(v, 5) for k, v in losses.items()}}
            row["elapsed_s"] = round(time.perf_counter() - called, 2)
            trainer.history.append(row)
            next_eval = (trainer.env_steps // config.eval_every + 1) * config.eval_every
            if bar is not None:
                bar.set_postfix(targets=row["sample_targets"], steps=row["sample_steps"], argmax=row.get("argmax_steps"))
            ckpt.save(out, trainer.payload())
            _write_log(log, trainer.history)
    if bar is not None:
        bar.close()
    ckpt.save(out, trainer.payload())
    _write_log(log, trainer.history)
    return trainer.history


def _write_log(path: Path, history: list[dict]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    first = ("env_steps", "updates", "wall_s", "elapsed_s")
    keys = sorted({k for row in history for k in row}, key=lambda k: (first.index(k) if k in first else 4, k))
    table = io.StringIO(newline="")
    w = csv.DictWriter(table, fieldnames=keys)
    w.writeheader()
    w.writerows(history)
    _write_whole(path, table.getvalue())
    _write_whole(path.with_suffix(".json"), json.dumps(history, indent=1) + "\n")


def _write_whole(path: Path, text: str) -> None:
    """Written whole or not at all: a run stopped while writing resumes with its last
    complete log."""
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="") as f:
        f.write(text)
    tmp.replace(path)
