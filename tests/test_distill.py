"""afford distill (policies.distill): the actor learns to act as its teacher does."""

from __future__ import annotations

import pytest
import torch

from policies.distill import DistillConfig, distill
from policies.observations import observe
from policies.registry import make_policy
from sim_node.scenario import generate_continuous
from sim_node.world import make_world

SHIPPED = "policies/checkpoints/affordance_mappo.pt"
PPO = "policies/checkpoints/affordance_mappo_ppo.pt"  # the 64-unit actor the shipped one was distilled from


def agreement(policy, teacher, size=(3, 3), count=24, seed=123_000) -> float:
    """The share of robot-ticks of the teacher's own episodes where the policy's action is the teacher's."""
    world = make_world([generate_continuous(*size, seed=seed + k) for k in range(count)])
    same = total = 0
    while not bool(world.done.all()):
        view = world.view()
        live = ~world.done
        label = teacher.act(view)
        same += int((policy.act(view) == label)[live].sum())
        total += int(live.sum()) * size[0]
        world.step(label)
    return same / total


def test_the_actor_learns_its_teachers_actions(tmp_path):
    """Greedy's actions differ from the PPO affordance actor's; a few iterations of DAgger on
    greedy make the actor agree with greedy far more often, and the checkpoint says how it
    was made. (By default the actor kept is the one closest to beating the affordance
    heuristic on validation; here the last.)"""
    greedy = make_policy("greedy")
    before = agreement(make_policy("mappo", {"checkpoint": PPO}), greedy)
    config = DistillConfig(teacher="greedy", sizes=((3, 3),), envs=48, iterations=4, teacher_iterations=2,
                           steps_per_iteration=60, eval_every=4, eval_episodes=4, lr=1e-3, keep_best=False)  # fmt: skip
    out = tmp_path / "greedy.pt"
    record = distill(PPO, out, config, progress=False)
    assert record["best_iteration"] == 4 and record["states"] > 0
    after = agreement(make_policy("mappo", {"checkpoint": str(out)}), greedy)
    assert after > before + 0.1, (before, after)
    saved = torch.load(out, weights_only=True)
    assert saved["distilled"][-1]["config"]["teacher"] == "greedy"


def test_a_run_stopped_midway_leaves_its_best_actor_so_far(tmp_path, monkeypatch):
    """The checkpoint is written at every validation: a run killed in iteration 3 of 4 has
    the actor of its validation at iteration 2 on disk, and says so."""
    import policies.distill as module

    played, play = [], module.play_labelled

    def stops_in_the_third(*args):
        played.append(1)
        if len(played) == 3:
            raise KeyboardInterrupt
        return play(*args)

    monkeypatch.setattr(module, "play_labelled", stops_in_the_third)
    config = DistillConfig(teacher="greedy", sizes=((3, 3),), envs=8, iterations=4, teacher_iterations=1,
                           steps_per_iteration=5, eval_every=2, eval_episodes=2, keep_best=False)  # fmt: skip
    out = tmp_path / "stopped.pt"
    with pytest.raises(KeyboardInterrupt):
        distill(PPO, out, config, progress=False)
    saved, init = (torch.load(p, weights_only=True) for p in (out, PPO))
    record = saved["distilled"][-1]
    assert record["best_iteration"] == 2 and [r["iteration"] for r in record["history"]] == [0, 2]
    assert any(not torch.equal(saved["actor"][k], v) for k, v in init["actor"].items())  # the trained actor, not init's


def test_the_step_size_decays_from_lr_to_lr_end():
    from policies.distill import step_size

    steady = DistillConfig(lr=5e-4, iterations=10)
    assert {step_size(steady, it) for it in range(1, 11)} == {5e-4}
    decays = DistillConfig(lr=5e-4, lr_end=5e-5, iterations=10)
    sizes = [step_size(decays, it) for it in range(1, 11)]
    assert sizes[0] == pytest.approx(5e-4) and sizes[-1] == pytest.approx(5e-5)
    assert all(a > b for a, b in zip(sizes, sizes[1:])) and sizes[4] > 2.75e-4 > sizes[5]  # the cosine's middle


def test_bad_teacher_and_options_are_one_line(tmp_path, capsys):
    from afford_bringup.cli import main

    for argv, said in (
        (["--teacher", "mappo"], "--teacher: a built-in policy other than mappo"),
        (["--teacher-option", "effort=3"], "--teacher-option: expected NAME=VALUE with NAME one of candidates, horizon"),
        (["--sizes", "5by5"], "--sizes: expected robots x targets like 5x10"),
        (["--hidden", "8"], "--hidden: 8 units, fewer than"),
    ):
        assert main(["distill", "--init", SHIPPED, "--out", str(tmp_path / "x.pt"), *argv]) == 2
        assert said in capsys.readouterr().err
    assert not (tmp_path / "x.pt").exists()


@pytest.mark.parametrize("size", [(3, 3), (5, 10)])
def test_observations_of_a_live_subset_are_the_rows_of_the_whole(size):
    """play_labelled observes only the live environments (view.rows): the same numbers as
    those environments' rows of the whole view's observation."""
    world = make_world([generate_continuous(*size, seed=5 + k) for k in range(4)])
    view = world.view()
    rows = torch.tensor([0, 2])
    whole, part = observe(view, "affordance"), observe(view.rows(rows), "affordance")
    for a, b in ((whole.ego[rows], part.ego), (whole.targets[rows], part.targets), (whole.mates[rows], part.mates)):
        assert torch.equal(a, b)


def test_balance_weighs_each_size_of_the_mix_alike_whatever_its_states():
    """By default a minibatch comes from a size in proportion to its kept states; with
    `balance`, in proportion to how often the mix names it, and not before every size of
    the mix has states."""
    from policies.distill import draw_weights

    kept = {(3, 3): (None, torch.zeros(100)), (20, 40): (None, torch.zeros(900))}
    plain = DistillConfig(sizes=((3, 3), (20, 40)))
    assert draw_weights(plain, kept).tolist() == [100.0, 900.0]
    balanced = DistillConfig(sizes=((3, 3), (20, 40), (3, 3)), balance=True)
    assert draw_weights(balanced, kept).tolist() == [2.0, 1.0]
    assert draw_weights(balanced, {(20, 40): kept[(20, 40)]}) is None


def test_a_widened_actor_plays_as_before_and_loads_as_a_policy(tmp_path):
    """--hidden 96 gives a checkpoint of 96-unit actor and critic whose actor's logits are
    the original's (on teams of several sizes), that `mappo` loads, and that resumes training."""
    from policies import mappo_checkpoint as ckpt
    from policies.mappo_config import TrainConfig
    from policies.mappo_train import Trainer

    config = DistillConfig(teacher="greedy", sizes=((3, 3),), envs=8, iterations=1, teacher_iterations=1,
                           steps_per_iteration=0, eval_episodes=2, hidden=96)  # fmt: skip
    out = tmp_path / "wide.pt"
    distill(PPO, out, config, progress=False)
    saved, init = ckpt.load(out), ckpt.load(PPO)
    assert saved["config"]["hidden"] == 96 and saved["actor"]["mlp.2.weight"].shape == (96, 96)
    narrow, wide = (ckpt.make_actor(TrainConfig.from_dict(d["config"])) for d in (init, saved))
    narrow.load_state_dict(init["actor"])
    wide.load_state_dict(saved["actor"])
    narrow_config = TrainConfig.from_dict(init["config"])
    for size in ((1, 2), (3, 3), (5, 5), (10, 12)):
        world = make_world([generate_continuous(*size, seed=77 + k) for k in range(3)])
        obs = observe(world.view(), narrow_config.layout, narrow_config.rho, narrow_config.delta).flat()
        assert torch.allclose(narrow(obs), wide(obs), atol=1e-4)
        assert not torch.allclose(narrow(obs), torch.zeros(()), atol=1e-3)
    world = make_world([generate_continuous(5, 5, seed=5)])
    assert torch.equal(make_policy("mappo", {"checkpoint": str(out)}).act(world.view()),
                       make_policy("mappo", {"checkpoint": PPO}).act(world.view()))  # fmt: skip
    Trainer(TrainConfig.from_dict(saved["config"]), resume=saved, compile=False)  # the critic and Adam's moments fit
