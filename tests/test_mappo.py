"""MAPPO pieces: observations, networks, checkpoints (and their errors), the trainer's
maths, the PettingZoo env, and the shipped checkpoints' behaviour."""

from __future__ import annotations

import copy
import math
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
import torch
from conftest import afford_here

from policies import mappo_checkpoint as ckpt
from policies.affordance import affordance
from policies.mappo_config import TrainConfig
from policies.mappo_policy import MappoPolicy
from policies.mappo_train import Trainer, ValueNorm
from policies.observations import critic_state, observe, target_features
from sim_node.errors import AffordError, ConfigError
from sim_node.scenario import generate_continuous
from sim_node.world import World

REPO = Path(__file__).resolve().parents[1]
SHIPPED = REPO / "policies" / "checkpoints"


def world_of(n=3, m=4, seed=5):
    return World.from_scenarios([generate_continuous(n, m, seed=seed)])


def test_observation_layout_and_values():
    w = world_of()
    v = w.view()
    base, aff = observe(v, "baseline"), observe(v, "affordance")
    assert base.ego.shape == (1, 3, 5) and base.targets.shape == (1, 3, 4, 6) and base.mates.shape == (1, 3, 2, 4)
    assert aff.targets.shape == (1, 3, 4, target_features("affordance"))
    # ego 1, target 2: relative position, distance, requirement, own capability, visited
    p, t = v.positions[0, 1], v.target_positions[0, 2]
    assert torch.allclose(base.targets[0, 1, 2, :2], t - p)
    assert math.isclose(float(base.targets[0, 1, 2, 2]), float((t - p).norm()), rel_tol=1e-6)
    assert float(base.targets[0, 1, 2, 3]) == float(v.requirements[0, 2])
    assert float(base.targets[0, 1, 2, 4]) == float(v.capabilities[0, 1])
    # teammates of ego 1 are robots 0 and 2, in that order
    assert torch.allclose(base.mates[0, 1, 1, :2], v.positions[0, 2] - p)
    assert float(base.mates[0, 1, 0, 3]) == float(v.capabilities[0, 0])
    # the affordance column is Algorithm 1's row for the ego
    alpha = affordance(v.positions, v.capabilities, v.target_positions, v.requirements, v.visited)
    assert torch.allclose(aff.targets[0, :, :, -1], alpha[0])
    assert torch.equal(aff.targets[..., :6], base.targets)


def test_velocity_is_last_displacement_over_dt():
    w = world_of()
    w.step(torch.tensor([[1, 3, 0]]))
    v = w.view()
    ego = observe(v, "baseline").ego
    assert torch.allclose(ego[0, :, 2:4], (v.positions[0] - v.prev_positions[0]) / 0.1)
    assert float(ego[0, 2, 2:4].abs().sum()) == 0.0  # robot 2 stayed


def test_critic_state_adds_time_and_competition():
    w = world_of()
    v = w.view()
    obs = observe(v, "baseline")
    st = critic_state(v, obs, torch.tensor([0.25]))
    assert st.ego.shape[-1] == obs.ego.shape[-1] + 1 and float(st.ego[0, 0, -1]) == 0.25
    assert st.targets.shape[-1] == obs.targets.shape[-1] + 2


def test_the_paper_observation_is_the_papers_list_at_a_fixed_team_size():
    from policies.observations import PaperLayout, observe_paper, paper_state

    w = world_of(n=3, m=4)
    w.step(torch.tensor([[1, 3, 0]]))
    v = w.view()
    base, aff = observe_paper(v, "baseline"), observe_paper(v, "affordance")
    lay = PaperLayout(3, 4, affordance=False)
    assert base.x.shape == (1, 3, lay.features) == (1, 3, 2 * 2 + 2 * 4 + 2 + 4 + 5 + 4)
    assert aff.x.shape[-1] == PaperLayout(3, 4, affordance=True).features == lay.features + 4
    x, p = base.x[0, 1], v.positions[0]
    # agent positions (teammates 0 and 2, relative), target positions (relative), agent
    # capabilities, target requirements, ego attributes, visited: the paper's order
    assert torch.allclose(x[lay.mate_positions], torch.cat([p[0] - p[1], p[2] - p[1]]))
    assert torch.allclose(x[4:12], (v.target_positions[0] - p[1]).flatten())
    assert torch.equal(x[lay.mate_capabilities], v.capabilities[0, [0, 2]])
    assert torch.equal(x[14:18], v.requirements[0])
    assert torch.allclose(x[lay.ego], torch.cat([p[1], (p[1] - v.prev_positions[0, 1]) / 0.1, v.capabilities[0, 1:2]]))
    assert torch.equal(x[23:27], v.visited[0].float())
    alpha = affordance(v.positions, v.capabilities, v.target_positions, v.requirements, v.visited)
    assert torch.allclose(aff.x[0, :, -4:], alpha[0]) and torch.equal(aff.x[..., :-4], base.x)
    # one robot's vector is its row (one ego per environment of stacked views)
    assert torch.equal(observe_paper(v, "affordance", egos=torch.tensor([2])).x[0, 0], aff.x[0, 2])
    state = paper_state(v, base, torch.tensor([0.5]))
    assert state.x.shape[-1] == lay.critic_features and float(state.x[0, 0, -1]) == 0.5


def test_a_paper_network_actor_refuses_a_team_it_was_not_trained_for(tmp_path):
    from policies.registry import check_plays

    config = TrainConfig(net="paper", robots=3, targets=4, envs=4, rollout=4, eval_episodes=2, total_steps=16)
    trainer = Trainer(config)
    trainer.update(trainer.collect())
    path = tmp_path / "p.pt"
    ckpt.save(path, trainer.payload())
    policy = MappoPolicy(str(path))
    assert policy.act(world_of(3, 4).view()).shape == (1, 3)
    assert ckpt.load(path)["features"] == {"flat": 31, "robots": 3, "targets": 4}
    for n, m in ((5, 4), (3, 5)):
        with pytest.raises(ConfigError, match=f"trained for 3 robots x 4 targets .* cannot play {n} robots x {m} targets"):
            policy.act(world_of(n, m).view())
        with pytest.raises(ConfigError, match="team.yaml: .*cannot play"):
            check_plays(policy, "continuous", "team.yaml", team=(n, m))
    check_plays(policy, "continuous", team=(3, 4))


def test_one_network_for_any_team_size(tmp_path):
    trainer = Trainer(TrainConfig(robots=3, targets=3, envs=4, rollout=4, eval_episodes=2, total_steps=16))
    path = tmp_path / "a.pt"
    ckpt.save(path, trainer.payload())
    policy = MappoPolicy(str(path))
    for n, m in ((1, 1), (3, 3), (7, 9)):
        w = world_of(n, m, seed=n)
        actions = policy.act(w.view())
        assert actions.shape == (1, n) and actions.dtype == torch.long and int(actions.max()) < 5


@pytest.mark.parametrize("compiled", [False, True])
@pytest.mark.parametrize("inputs,outputs", [(9, 64), (192, 64), (64, 5)])
def test_the_networks_linear_gives_nn_linears_gradients(compiled, inputs, outputs, monkeypatch):
    """The networks' Linear runs its products through oneDNN (where torch has it) and forms
    a narrow layer's weight gradient the other way round; its output and the gradients of
    weight, bias and input are nn.Linear's, eager and compiled."""
    from policies import mappo_net

    torch.manual_seed(0)
    fast, ref = mappo_net.Linear(inputs, outputs), torch.nn.Linear(inputs, outputs)
    ref.load_state_dict(fast.state_dict())  # the same parameter names: checkpoints load in either
    x = torch.randn(6000, 5, inputs, requires_grad=True)  # (products of over EAGER_FROM multiply-adds)
    w = torch.randn(6000, 5, outputs)
    calls = []
    if mappo_net._ONEDNN is not None and not compiled:
        onednn = mappo_net._ONEDNN
        monkeypatch.setattr(mappo_net, "_ONEDNN", lambda *a: calls.append(1) or onednn(*a))
    if compiled:
        mappo_net.allow_onednn_in_compiled_graphs()
    torch.testing.assert_close(fast(x), ref(x), rtol=1e-5, atol=1e-5)
    grads = []
    for layer in (fast, ref):
        x.grad = None
        fn = lambda v, layer=layer: (torch.relu(layer(v)) * w).sum()  # noqa: E731
        (torch.compile(fn) if compiled and layer is fast else fn)(x).backward()
        grads.append((layer.weight.grad, layer.bias.grad, x.grad.clone()))
    for got, want in zip(*grads):
        torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-3)
    assert grads[0][0].abs().sum() > 0
    assert len(calls) == (4 if mappo_net._ONEDNN is not None and not compiled else 0)  # forward twice, two gradients
    empty = torch.zeros(3, 0, inputs, requires_grad=True)  # no entities: an empty product, zero gradients
    fast(empty).sum().backward()
    assert fast(empty).shape == (3, 0, outputs) and not fast.weight.grad.isnan().any()


def test_a_narrow_product_of_a_transposed_weight_is_the_product():
    """gemm makes a narrow weight that is a transposed view dense first (the paper network's
    folded first layer forms its input gradient so, of a column slice): the same product."""
    from policies import mappo_net

    torch.manual_seed(0)
    a, weight = torch.randn(2400, 64), torch.randn(64, 48)
    w = weight[:, -3:].t()
    assert not w.is_contiguous() and a.shape[0] * a.shape[1] * w.shape[0] < mappo_net.ONEDNN_FROM
    torch.testing.assert_close(mappo_net.gemm(a, w), a @ weight[:, -3:], rtol=1e-5, atol=1e-4)
    torch.testing.assert_close(mappo_net.gemm(a, w, torch.ones(3)), a @ weight[:, -3:] + 1, rtol=1e-5, atol=1e-4)


def test_the_entity_network_is_the_mlp_of_the_ego_and_both_attentions_written_plainly():
    """EntityNet folds each attention's query and key projections into one map of the ego's
    embedding: its output and every parameter's gradient are those of scaled dot-product
    attention written plainly, and with no teammates the teammate context is zero."""
    from policies.mappo_net import EntityNet
    from policies.observations import Observation

    torch.manual_seed(2)
    net = EntityNet(6, 9, 4, 5).double()
    rows = 3000  # (products large enough for the networks' own autograd.Function)

    def plain(obs):
        e = net.ego(obs.ego)
        context = [e]
        for attention, entities in ((net.targets, obs.targets), (net.mates, obs.mates)):
            if entities.shape[1] == 0:
                context.append(torch.zeros_like(e))
                continue
            v = attention.encode(entities)
            q, k = attention.query(e), attention.key(v)
            weights = (torch.einsum("rh,rkh->rk", q, k) / 8.0).softmax(-1)
            context.append(torch.einsum("rk,rkh->rh", weights, v))
        return net.mlp(torch.cat(context, -1))

    for mates in (4, 0):
        obs = Observation(*(torch.randn(rows, *shape, dtype=torch.float64) for shape in ((6,), (5, 9), (mates, 4))))
        got, want = net(obs), plain(obs)
        torch.testing.assert_close(got, want, rtol=1e-10, atol=1e-12)
        w = torch.randn_like(want)
        params = [p for name, p in net.named_parameters() if mates or not name.startswith("mates.")]
        for a, b in zip(torch.autograd.grad((got * w).sum(), params), torch.autograd.grad((want * w).sum(), params)):
            torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)


def test_the_compiled_rollout_collects_the_eager_rollout():
    """A compiled trainer steps its worlds in the rollout's graph and samples there (torch's
    multinomial from the same generator): the same actions, rewards and episode ends as the
    eager rollout, and the same log-probabilities, values and returns within float
    rounding, over steps where environments finish and are replaced."""
    config = TrainConfig(envs=16, rollout=30, max_steps=12, seed=2, threads=1, eval_episodes=1)
    eager = Trainer(config, compile=False).collect()  # (each trainer seeds torch's generator anew)
    compiled = Trainer(config, compile=True).collect()
    assert torch.equal(compiled.actions, eager.actions)
    for name in ("logp", "values", "returns", "advantages"):
        torch.testing.assert_close(getattr(compiled, name), getattr(eager, name), rtol=1e-5, atol=1e-5)
    assert eager.returns.abs().max() > 0


def _one_update(trainer, piece_rows: int):
    """(the update's logged losses, the parameters after it, their gradients) of one update
    of `trainer` over its first rollout, its minibatches summed over pieces of `piece_rows`."""
    trainer.piece_rows = piece_rows
    stats = trainer.update(trainer.collect())
    params = list(trainer.actor.parameters()) + list(trainer.critic.parameters())
    return stats, [p.detach().clone() for p in params], [p.grad.clone() for p in params]


def _assert_same_update(want, got, loss_rel: float, atol: float) -> None:
    """Two _one_update results: the same logged losses (within loss_rel), gradients and
    parameters after the step (within atol), and gradients that are not all zero."""
    (w_stats, w_params, w_grads), (g_stats, g_params, g_grads) = want, got
    for name in w_stats:
        assert g_stats[name] == pytest.approx(w_stats[name], rel=loss_rel, abs=1e-6)
    for a, b in zip(w_grads + w_params, g_grads + g_params):
        torch.testing.assert_close(b, a, rtol=1e-4, atol=atol)
    assert any(g.abs().sum() > 0 for g in w_grads)


@pytest.mark.parametrize("minibatches", [1, 2])
def test_an_update_in_pieces_takes_the_whole_minibatchs_step(minibatches):
    """The update sums each minibatch's gradient over pieces of rows (cache-sized); the
    gradient, the step taken and the logged losses are those of the whole minibatch at
    once, within float rounding, whether the pieces are views (one minibatch) or gathered
    rows (several)."""
    config = TrainConfig(envs=8, rollout=5, epochs=2, minibatches=minibatches, eval_episodes=1, seed=3, compile=False)
    whole, pieces = [_one_update(Trainer(config), piece_rows) for piece_rows in (10_000, 37)]  # one piece a minibatch; 3 to 6
    _assert_same_update(whole, pieces, loss_rel=1e-5, atol=1e-6)
    start = Trainer(config)  # the step moved the parameters: the comparison is not of untouched ones
    assert any(not torch.equal(a, b) for a, b in zip(whole[1], [p.detach() for p in start.actor.parameters()]))


@pytest.mark.parametrize("net,envs", [("entity", 4), ("paper", 4), ("entity", 16)])
def test_the_compiled_update_takes_the_eager_step(net, envs):
    """--compile puts each piece's forward and backward (both networks, the losses, their
    gradients) in one compiled graph: its losses, gradients and step are the eager update's,
    within float rounding, over a batch of two pieces (the graph sees each piece's tensors,
    not its bounds) and two epochs (the second on the parameters the first stepped), small
    (autograd's own layers) and large (the layers' autograd.Functions traced into the graph:
    600-row pieces)."""
    config = TrainConfig(net=net, envs=envs, rollout=3 if envs == 4 else 15, epochs=2, eval_episodes=1, seed=5, compile=False)
    rows = config.envs * config.rollout * config.robots // 2
    eager, compiled = [_one_update(Trainer(replace(config, compile=c)), rows) for c in (False, True)]
    _assert_same_update(eager, compiled, loss_rel=1e-4, atol=1e-5)


@pytest.mark.parametrize("net,max_grad_norm", [("entity", 10.0), ("paper", 10.0), ("entity", 0.05)])
def test_an_update_takes_adams_steps_on_the_whole_minibatchs_loss(net, max_grad_norm):
    """The update (pieces, gradients summed and handed to fused Adam) against PPO written
    plainly: each epoch one backward of the whole batch's losses, the norm clipped, Adam's
    step. Several epochs, so a gradient Adam misreads (a transposed one, say) shows; and a
    clip that binds at every epoch."""
    config = TrainConfig(net=net, envs=16, rollout=15, epochs=3, eval_episodes=1, seed=6, compile=False, threads=2,
                         max_grad_norm=max_grad_norm)  # fmt: skip
    trainer, plain = Trainer(config), Trainer(config)
    batch = trainer.collect()
    trainer.piece_rows = 400
    trainer.update(batch)
    params = list(plain.actor.parameters()) + list(plain.critic.parameters())
    adv = (batch.advantages - batch.advantages.mean()) / (batch.advantages.std() + 1e-8)
    b, every = batch, slice(None)
    for _ in range(config.epochs):
        plain.optimizer.zero_grad()
        loss, (policy, value, entropy) = plain._losses_of(b.obs.index(every), b.state.index(every), b.actions, b.logp,
                                                          adv, b.values, b.returns, b.actions.numel())  # fmt: skip
        torch.testing.assert_close(loss, policy - config.entropy * entropy + config.value_coef * value)
        loss.backward()
        norm = torch.nn.utils.clip_grad_norm_(params, config.max_grad_norm)
        assert (norm > config.max_grad_norm) == (max_grad_norm < 1)  # (the clip binds where it should)
        plain.optimizer.step()
    for got, want in zip(list(trainer.actor.parameters()) + list(trainer.critic.parameters()), params):
        torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("compile", [False, True])
def test_an_update_on_two_threads_takes_the_one_thread_step(compile, monkeypatch):
    """--threads 2 runs a minibatch's pieces on two threads (one torch thread each) and sums
    their gradients in piece order: the losses, gradients and step of the one-thread
    update, within float rounding, compiled or eager, over several updates (the first
    runs each new piece shape on the calling thread, the next ones on the pool)."""
    config = TrainConfig(envs=16, rollout=15, epochs=2, eval_episodes=1, seed=4, compile=False)  # 1,200 rows: two threads' worth
    from policies import mappo_train

    pooled, pool = [], mappo_train._pool
    monkeypatch.setattr(mappo_train, "_pool", lambda n: pooled.append(n) or pool(n))
    runs = {}
    for threads in (1, 2):  # one after the other: a trainer seeds torch's global generator, its rollouts draw from it
        trainer = Trainer(replace(config, threads=threads), compile=compile)
        runs[threads] = [_one_update(trainer, 400) for _ in range(2)]
        assert trainer.workers == threads
    for one, two in zip(runs[1], runs[2]):
        _assert_same_update(one, two, loss_rel=1e-5, atol=1e-5)
    assert pooled and set(pooled) == {2}  # the two-thread run's later minibatches ran on the pool


# A warm update's page faults, in a process of its own (no other test's threads fault there).
_WARM_UPDATE_FAULTS = """
import resource
from policies.mappo_config import TrainConfig
from policies.mappo_train import Trainer
trainer = Trainer(TrainConfig(envs=16, rollout=15, epochs=2, eval_episodes=1, seed=4, compile=False, threads=2))
for _ in range(5):  # (the first ones grow the heap to the update's peak)
    trainer.update(trainer.collect())
faults = []
for _ in range(5):  # (their median: which of glibc's arenas a pool thread takes varies)
    batch = trainer.collect()
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    trainer.update(batch)
    faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
print(sorted(faults)[2])
"""


def test_a_warm_update_takes_its_memory_from_what_the_last_one_freed():
    """A trainer made from Python keeps the memory its update frees, as the afford command
    does (sim_node/heap.py): a warm update page-faults a fraction of what it does with
    glibc's defaults, which map and zero its large tensors afresh each time."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}  # (glibc reads them at start)

    def faults(**extra) -> int:
        run = subprocess.run([sys.executable, "-c", _WARM_UPDATE_FAULTS], env={**env, **extra}, capture_output=True, text=True)
        assert run.returncode == 0, run.stderr[-2000:]
        return int(run.stdout.split()[-1])

    kept, default = faults(), faults(AFFORD_KEEP_FREED_MEMORY="0")
    assert kept * 4 < default, (kept, default)


@pytest.mark.parametrize("net", ["entity", "paper"])
def test_the_compiled_rollout_observes_and_acts_as_the_eager_one(net):
    """A compiled trainer compiles the rollout's observation, actor and critic too: the
    same observations, logits and values as eager, within float rounding."""
    config = TrainConfig(net=net, envs=16, rollout=4, seed=2, threads=1, eval_episodes=1)
    eager, compiled = Trainer(config, compile=False), Trainer(config, compile=True)
    world = eager.worlds.world
    (obs, state), (c_obs, c_state) = eager._observe(world), compiled._observe(world)
    for a, b in zip([*vars(obs).values(), *vars(state).values()], [*vars(c_obs).values(), *vars(c_state).values()]):
        torch.testing.assert_close(b, a, rtol=1e-5, atol=1e-5)
    with torch.no_grad():
        dist = torch.distributions.Categorical(logits=eager.actor(obs))
        got = eager._policy_of(obs)
        torch.testing.assert_close(got[0], dist.logits, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(got[1], dist.probs, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(compiled._rollout_net(compiled.critic)(state), eager.critic(state), rtol=1e-5, atol=1e-5)
        # a rollout step's observation, state, policy, sample and world step in one graph: the
        # same as apart (the same draw from the same generator state)
        torch.manual_seed(7)
        got = compiled._step(copy.deepcopy(world))
        torch.manual_seed(7)
        want = eager._step(copy.deepcopy(world))
        assert torch.equal(got[2], want[2]) and all(torch.equal(a, b) for a, b in zip(got[4:], want[4:]))
        torch.testing.assert_close(got[3], dist.log_prob(want[2]), rtol=1e-5, atol=1e-5)
        for a, b in zip(got[:2], (obs, state)):
            for x, y in zip(vars(a).values(), vars(b).values()):
                torch.testing.assert_close(x, y, rtol=1e-5, atol=1e-5)
    assert compiled._rollout_net(compiled.critic) is not compiled.critic  # (the compiled module, not the eager one)


def test_the_rollout_samples_as_categorical_and_values_every_state():
    """The rollout samples actions as Categorical(logits=actor(obs)).sample() does (the same
    draws from the same generator state) and takes the critic's values of all its states at
    once after the steps (in halves on two threads): each is the critic's value of its state."""
    trainer = Trainer(TrainConfig(envs=64, rollout=4, seed=3, threads=2, eval_episodes=1), compile=False)
    obs, _ = trainer._observe(trainer.worlds.world)
    with torch.no_grad():
        torch.manual_seed(5)
        want = torch.distributions.Categorical(logits=trainer.actor(obs)).sample()
        torch.manual_seed(5)
        got = torch.multinomial(trainer._policy_of(obs)[1], 1, True).squeeze(-1)
    assert torch.equal(got, want)
    batch = trainer.collect()
    with torch.no_grad():
        values = trainer.critic(batch.state).squeeze(-1)
    torch.testing.assert_close(batch.values, values, rtol=1e-5, atol=1e-5)


def test_value_norm_tracks_mean_and_std():
    vn = ValueNorm(beta=0.9)
    g = torch.Generator().manual_seed(0)
    for _ in range(400):
        vn.update(3.0 + 2.0 * torch.randn(1000, generator=g))
    mean, std = vn.stats()
    assert abs(float(mean) - 3.0) < 0.1 and abs(float(std) - 2.0) < 0.1
    x = torch.tensor([1.0, 5.0])
    assert torch.allclose(vn.denormalize(vn.normalize(x)), x, atol=1e-5)


def test_gae_on_a_hand_worked_rollout():
    """Two steps, one env, one robot, the episode ending after step 2."""
    config = TrainConfig(robots=1, targets=1, envs=1, rollout=2, minibatches=1, gamma=0.9, gae_lambda=0.5, eval_episodes=1)
    trainer = Trainer(config)
    trainer.critic = _Constant([1.0, 2.0, 4.0])
    trainer.value_norm = _Identity()
    rewards = iter([torch.tensor([[0.5]]), torch.tensor([[10.0]])])
    dones = iter([False, True])

    class FakeWorld:
        t = torch.zeros(1)
        batch = 1

        def view(self):
            return world_of(1, 1).view()

        def step(self, actions):
            from types import SimpleNamespace

            return SimpleNamespace(rewards=next(rewards), done=torch.tensor([next(dones)]))

    trainer.worlds.world = FakeWorld()
    trainer.worlds.refill = lambda done: None
    batch = trainer.collect()
    # delta_1 = 10 - 2 = 8 (terminal), A_1 = 8; delta_0 = 0.5 + 0.9 * 2 - 1 = 1.3, A_0 = 1.3 + 0.45 * 8
    assert torch.allclose(batch.advantages, torch.tensor([1.3 + 0.45 * 8, 8.0]))
    assert torch.allclose(batch.returns, torch.tensor([1.3 + 0.45 * 8 + 1.0, 10.0]))


class _Constant(torch.nn.Module):
    def __init__(self, values):
        super().__init__()
        self.values = list(values)

    def forward(self, obs):  # the next values, one a row (the rollout asks about all its states at once)
        rows = obs.ego.shape[0]
        out, self.values = torch.tensor(self.values[:rows]).unsqueeze(-1), self.values[rows:]
        return out


class _Identity:
    def normalize(self, x):
        return x

    def denormalize(self, x):
        return x

    def update(self, x):
        pass


def test_training_improves_a_tiny_team(tmp_path):
    """Two robots, two targets: 24 updates take the actor from ~0.5 to nearly 2 targets
    (measured: 1.96 targets in 24 steps, from 0.5 in 59)."""
    steps = 64 * 25 * 24
    config = TrainConfig(
        variant="affordance", robots=2, targets=2, envs=64, rollout=25, epochs=4, minibatches=4, lr=1e-3,
        total_steps=steps, eval_every=steps, eval_episodes=50, max_steps=60, seed=1, compile=False,
    )
    from policies.mappo_train import train

    history = train(config, tmp_path / "t.pt", progress=False)
    first, last = history[0], history[-1]
    assert first["sample_targets"] < 1.0
    assert last["sample_targets"] > 1.6 and last["sample_steps"] < 40
    assert last["sample_reward"] > first["sample_reward"] + 10.0
    assert (tmp_path / "t.csv").exists() and (tmp_path / "t.json").exists()
    data = ckpt.load(tmp_path / "t.pt")
    assert data["config"]["variant"] == "affordance" and data["trained_for"] == {"robots": 2, "targets": 2}
    assert data["env_steps"] == config.total_steps


def test_a_run_trains_whole_updates():
    from policies.mappo_train import planned_steps

    config = TrainConfig(envs=128, rollout=15, total_steps=4000)
    assert planned_steps(config) == 5760 and planned_steps(config, done=3840) == 5760
    assert planned_steps(replace(config, total_steps=3840)) == 3840 and planned_steps(config, done=7680) == 7680


def test_resume_takes_the_checkpoints_settings(tmp_path):
    """A resumed run keeps its settings without repeating them; a flag that changes a
    hyperparameter is applied with a note; one that changes what the run is, refused."""
    first = afford_here(
        "train", "--robots", "2", "--targets", "2", "--envs", "8", "--rollout", "5", "--epochs", "1", "--steps", "40",
        "--eval-every", "40", "--eval-episodes", "2", "--max-steps", "30", "--no-argmax-eval", "--out", str(tmp_path / "r.pt"),
        "--no-progress", "--no-compile",
    )  # fmt: skip
    assert first.returncode == 0, first.stderr
    again = afford_here(
        "train", "--resume", str(tmp_path / "r.pt"), "--steps", "80", "--lr", "1e-3", "--no-progress", "--no-compile"
    )
    assert again.returncode == 0, again.stderr
    assert "note: --lr 0.001 replaces the checkpoint's 0.0003" in again.stderr and again.stderr.count("note:") == 1
    data = ckpt.load(tmp_path / "r.pt")  # written in place: --out defaults to the resumed file
    assert data["env_steps"] == 80 and data["config"]["lr"] == 1e-3
    assert {k: data["config"][k] for k in ("robots", "max_steps", "eval_episodes", "eval_argmax", "envs")} == {
        "robots": 2, "max_steps": 30, "eval_episodes": 2, "eval_argmax": False, "envs": 8}  # fmt: skip
    refused = afford_here("train", "--resume", str(tmp_path / "r.pt"), "--net", "paper", "--targets", "3")
    assert refused.returncode == 2 and "Traceback" not in refused.stderr
    assert "trained with --net entity (given paper), --targets 2 (given 3)" in refused.stderr


def test_resume_continues_the_step_count(tmp_path):
    from policies.mappo_train import train

    config = TrainConfig(robots=2, targets=2, envs=8, rollout=5, epochs=1, total_steps=80, eval_every=80, eval_episodes=2,
                         compile=False)  # fmt: skip
    train(config, tmp_path / "r.pt", progress=False)
    more = TrainConfig(**{**config.to_dict(), "total_steps": 160})
    history = train(more, tmp_path / "r.pt", resume=str(tmp_path / "r.pt"), progress=False)
    assert history[-1]["env_steps"] == 160 and ckpt.load(tmp_path / "r.pt")["env_steps"] == 160
    # a checkpoint saved before the optimiser was fused resumes with the fused one
    shipped = ckpt.load(SHIPPED / "affordance_mappo.pt")
    assert shipped["optimizer"]["param_groups"][0].get("fused") is not True
    resumed = Trainer(TrainConfig.from_dict(shipped["config"]), shipped)
    assert resumed.env_steps == shipped["env_steps"] and all(g["fused"] is True for g in resumed.optimizer.param_groups)
    with pytest.raises(ConfigError, match="cannot resume"):
        train(TrainConfig(**{**more.to_dict(), "variant": "baseline"}), tmp_path / "x.pt", resume=str(tmp_path / "r.pt"))


@pytest.mark.parametrize(
    "change, message",
    [
        ({"robots": 0}, "robots: must be at least 1"),
        ({"total_steps": -5}, "total_steps: must be at least 1"),
        ({"variant": "quantum"}, "variant: expected one of baseline, affordance"),
        ({"lr": 0.0}, "lr: must be positive"),
        ({"gamma": 1.5}, "gamma: must be in"),
        ({"net": "paper", "critic_features": False}, "no derived features"),
    ],
)
def test_impossible_train_config(change, message):
    with pytest.raises(ConfigError, match=message):
        TrainConfig(**change).validate()


def _payload(tmp_path, **changes):
    trainer = Trainer(TrainConfig(robots=2, targets=2, envs=2, rollout=2, eval_episodes=1))
    data = trainer.payload()
    data.update(changes)
    path = tmp_path / "c.pt"
    torch.save(data, path)
    return path


def test_checkpoint_errors(tmp_path):
    with pytest.raises(AffordError, match="no such checkpoint"):
        MappoPolicy(str(tmp_path / "missing.pt"))
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint at all")
    with pytest.raises(AffordError, match="not a readable checkpoint"):
        MappoPolicy(str(junk))
    good = _payload(tmp_path)
    truncated = tmp_path / "half.pt"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(AffordError, match="not a readable checkpoint"):
        MappoPolicy(str(truncated))
    torch.save({"weights": torch.zeros(3)}, tmp_path / "other.pt")
    with pytest.raises(AffordError, match="not an afford MAPPO checkpoint"):
        MappoPolicy(str(tmp_path / "other.pt"))
    with pytest.raises(AffordError, match="observation layout 'baseline'"):
        MappoPolicy(str(_payload(tmp_path, layout="baseline")))  # an affordance-variant file
    with pytest.raises(AffordError, match="input sizes"):
        MappoPolicy(str(_payload(tmp_path, features={"ego": 5, "target": 9, "mate": 4})))
    with pytest.raises(AffordError, match="expected 'baseline'"):
        ckpt.load_actor(_payload(tmp_path), expect_layout="baseline")
    with pytest.raises(AffordError, match="needs a checkpoint"):
        MappoPolicy("")
    log = tmp_path / "run.csv"  # the log beside a checkpoint, given in its place
    log.write_text("env_steps,updates,wall_s\n0,0,0\n")
    with pytest.raises(AffordError, match=r"run.csv: not a readable checkpoint \(a training log"):
        MappoPolicy(str(log))


def test_pettingzoo_parallel_api():
    from pettingzoo.test import parallel_api_test

    from policies.pettingzoo_env import parallel_env

    parallel_api_test(parallel_env(robots=3, targets=4), num_cycles=250)
    env = parallel_env(robots=2, targets=2, layout="baseline", scenario=generate_continuous(2, 2, seed=4))
    obs, _ = env.reset(seed=1)
    assert set(obs) == {"robot_0", "robot_1"} and obs["robot_0"].shape == (5 + 2 * 6 + 4,)
    total = 0.0
    while env.agents:
        obs, rewards, term, trunc, infos = env.step({a: 0 for a in env.agents})
        total += sum(rewards.values())
    assert any(trunc.values()) and not any(term.values())  # standing still never finishes


@pytest.mark.parametrize("name", ["affordance_mappo.pt", "baseline_mappo.pt"])
def test_shipped_checkpoints_complete_unseen_scenarios(name):
    """50 unseen scenarios (the full 500-episode figures are in docs/mappo.md)."""
    from sim_node.episode import rollout_batch

    policy = MappoPolicy(str(SHIPPED / name))
    assert policy.config.robots == 5 and policy.config.targets == 5
    scenarios = [generate_continuous(5, 5, seed=2_000_000 + k) for k in range(50)]
    stats = rollout_batch(scenarios, policy.act)
    assert stats["target_rate"] >= 0.96 and stats["avg_steps"] <= 45


def test_compact_play_asks_only_about_unfinished_episodes_and_changes_no_result():
    """Evaluation stops computing finished episodes (play's compact): the argmax actor's
    and a heuristic's results are the same numbers, and act sees fewer rows once some are done."""
    from policies.heuristics import Greedy
    from sim_node.episode import rollout_batch

    scenarios = [generate_continuous(5, 5, seed=3_000_000 + k) for k in range(40)]
    for policy in (MappoPolicy(str(SHIPPED / "affordance_mappo.pt")), Greedy()):
        assert policy.stateless
        rows = []

        def act(view, policy=policy, rows=rows):
            rows.append(view.positions.shape[0])
            return policy.act(view)

        full = rollout_batch(scenarios, policy.act)
        part = rollout_batch(scenarios, act, compact=True)
        assert torch.equal(full["steps"], part["steps"]) and torch.equal(full["completed"], part["completed"])
        assert math.isclose(full["avg_reward"], part["avg_reward"], rel_tol=1e-9)
        # one row per unfinished environment, each tick (the steps before tick t + 1 > steps)
        assert rows == [int((full["steps"] > t).sum()) for t in range(len(rows))] and rows[-1] < rows[0]


def _afford(*args):
    return subprocess.run(
        [sys.executable, "-m", "afford_bringup.cli", *args], capture_output=True, text=True, timeout=300, cwd=REPO
    )


@pytest.mark.parametrize(
    "args, message",
    [
        (["--robots", "0"], "argument --robots: must be at least 1, got 0"),
        (["--steps", "0"], "argument --steps: must be at least 1, got 0"),
        (["--lr", "0"], "argument --lr: must be positive"),
        (["--net", "mlp"], "argument --net: expected one of entity, paper"),
    ],
)
def test_train_refuses_an_impossible_config_before_any_work(tmp_path, args, message):
    proc = afford_here("train", *args, "--out", str(tmp_path / "x.pt"))
    assert proc.returncode == 2 and message in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "x.pt").exists()


def test_eval_json_matches_the_batched_rollout(tmp_path):
    from policies.heuristics import Greedy
    from sim_node.episode import rollout_batch

    proc = _afford("eval", "--policy", "greedy", "--episodes", "30", "--seed", "5000", "--json", str(tmp_path / "e.json"))
    assert proc.returncode == 0, proc.stderr
    import json

    result = json.loads((tmp_path / "e.json").read_text())
    for key in ("target_rate", "avg_steps", "avg_reward", "exec_time_s", "episodes"):
        assert key in result
    stats = rollout_batch([generate_continuous(5, 5, seed=5000 + k) for k in range(30)], Greedy().act)
    assert result["episodes"] == 30
    assert math.isclose(result["target_rate"], stats["target_rate"]) and math.isclose(result["avg_steps"], stats["avg_steps"], rel_tol=1e-6)
    assert "target rate" in proc.stdout and "greedy" in proc.stdout


def test_eval_with_a_bad_checkpoint(tmp_path):
    junk = tmp_path / "junk.pt"
    junk.write_text("hello")
    proc = afford_here("eval", "--checkpoint", str(junk))
    assert proc.returncode == 2 and "not a readable checkpoint" in proc.stderr and "Traceback" not in proc.stderr


def test_curves_thresholds_and_plot(tmp_path):
    log = tmp_path / "run.csv"
    log.write_text(
        "env_steps,wall_s,sample_targets,sample_steps,sample_reward\n"
        "0,0,1.0,200,-20\n10000,5,4.8,120,10\n20000,11,4.9,90,25\n"
    )
    proc = _afford("curves", str(log), "--label", "mine", "--out", str(tmp_path / "c.png"), "--json", str(tmp_path / "t.json"))
    assert proc.returncode == 0, proc.stderr
    import json

    table = json.loads((tmp_path / "t.json").read_text())["mine"]
    assert table["targets"] == {"env_steps": 10000.0, "wall_s": 5.0}  # 4.8 >= 4.75 first at 10k
    assert table["steps"] == {"env_steps": 20000.0, "wall_s": 11.0}  # 90 <= 100 first at 20k
    assert table["reward"] == {"env_steps": 20000.0, "wall_s": 11.0}
    assert (tmp_path / "c.png").stat().st_size > 10_000
    other = tmp_path / "other.csv"
    other.write_text("a,b\n1,2\n")
    bad = _afford("curves", str(other), "--out", str(tmp_path / "d.png"))
    assert bad.returncode == 2 and "not a training log" in bad.stderr


def test_eval_on_a_folder_of_scenarios(tmp_path):
    import json

    from sim_node.scenario import save

    for k, (n, m) in enumerate([(3, 4), (3, 4), (5, 5)]):
        save(generate_continuous(n, m, seed=70 + k), tmp_path / f"s{k}.json")
    proc = _afford(
        "eval", "--checkpoint", str(SHIPPED / "affordance_mappo.pt"), "--scenarios", str(tmp_path), "--json", str(tmp_path / "r.json")
    )
    assert proc.returncode == 0, proc.stderr
    result = json.loads((tmp_path / "r.json").read_text())
    assert result["episodes"] == 3 and result["seed"] is None and 0.9 <= result["target_rate"] <= 1.0
    empty = tmp_path / "empty"
    empty.mkdir()
    proc = _afford("eval", "--policy", "greedy", "--scenarios", str(empty))
    assert proc.returncode == 2 and "no scenario JSON files" in proc.stderr


@pytest.mark.parametrize("inputs", [42, 51])  # the actor's vector, the critic's
def test_the_paper_network_is_the_mlp_of_the_vector_and_the_attention_context(inputs):
    """PaperNet folds the value projection into the first layer (two linear maps in a row)
    and forms that layer's input gradient only for the attention's columns: its output and
    every parameter's gradient are those of mlp([x, value(attention)]) written plainly."""
    from policies.mappo_net import PaperNet
    from policies.observations import FlatObservation, PaperLayout

    torch.manual_seed(1)
    lay = PaperLayout(5, 5, affordance=True)
    net = PaperNet(lay, inputs, 5).double()
    x = torch.randn(4000, inputs, dtype=torch.float64)  # (a batch large enough for the folded layer's own backward)

    def plain(x):
        mates = torch.cat([x[:, lay.mate_positions].reshape(-1, 4, 2), x[:, lay.mate_capabilities].unsqueeze(-1)], -1)
        q, k, v = net.query(x[:, lay.ego]), net.key(mates), net.value(mates)
        weights = (torch.einsum("rh,rkh->rk", q, k) / 8.0).softmax(-1)
        return net.mlp(torch.cat([x, torch.einsum("rk,rkh->rh", weights, v)], -1))

    got, want = net(FlatObservation(x)), plain(x)
    torch.testing.assert_close(got, want, rtol=1e-10, atol=1e-12)
    w = torch.randn_like(want)
    for a, b in zip(torch.autograd.grad((got * w).sum(), list(net.parameters())),
                    torch.autograd.grad((want * w).sum(), list(net.parameters()))):  # fmt: skip
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)


def test_the_paper_networks_attention_is_softmax_of_query_dot_key_over_values():
    from policies.mappo_net import PaperNet
    from policies.observations import PaperLayout

    torch.manual_seed(0)
    net = PaperNet(PaperLayout(5, 5, affordance=True), 42, 5)
    ego, mates = torch.randn(7, 5), torch.randn(7, 4, 3)
    q, k, v = net.query(ego), net.key(mates), net.value(mates)  # [7, 64], [7, 4, 64], [7, 4, 64]
    weights = (torch.einsum("rh,rkh->rk", q, k) / 8.0).softmax(-1)
    assert torch.allclose(net.attend(ego, mates), torch.einsum("rk,rkh->rh", weights, v), atol=1e-5)
