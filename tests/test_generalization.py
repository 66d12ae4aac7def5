"""`afford study generalization` and `afford study mixed-teams` in their quick forms: every
size and mix played on the same scenarios, each figure traceable to its episodes, the
bounds below every episode, the ROS sample equal to the in-process episodes."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

from afford_bringup.study import episodes as ep
from afford_bringup.study import generalization, mixed_teams
from policies.registry import make_policy


@pytest.fixture(scope="module")
def quick_generalization(tmp_path_factory):
    out = tmp_path_factory.mktemp("generalization")
    generalization.run(out, generalization.QUICK, progress=False)
    return out


def test_every_size_has_every_policy_on_the_same_scenarios(quick_generalization):
    res = json.loads((quick_generalization / "results.json").read_text())
    sizes = [r["size"] for r in res["sizes"]]
    assert sizes == [ep.size_name(s) for s in generalization.QUICK.sizes]
    for r, size in zip(res["sizes"], generalization.QUICK.sizes):
        policies = r["policies"]
        planners = {p for p, most in generalization.QUICK.planners if size[0] * size[1] <= most}
        assert set(policies) == {"greedy", "affordance", generalization.SHIPPED, "best known"} | planners
        group = ep.scenarios(size, generalization.QUICK.episodes)
        # each row is its policy's episodes on exactly these scenarios
        again = ep.play(make_policy("greedy"), group)
        assert policies["greedy"]["steps"] == again["steps"]
        for label, row in policies.items():
            assert all(s >= lo for s, lo in zip(row["steps"], r["lower"])), label
            assert row["avg_steps"] == pytest.approx(sum(row["steps"]) / len(row["steps"]))
        best = policies["best known"]["steps"]
        assert all(b <= u for b, u in zip(best, r["upper"]))
        for label in {"greedy", "affordance", generalization.SHIPPED} | planners:
            row = policies[label]
            done = [c == size[1] for c in row["completed"]]
            assert all(b <= s for b, s, d in zip(best, row["steps"], done) if d)
        actor, reference = policies[generalization.SHIPPED], policies["affordance"]
        gap = actor["minus_reference"]
        assert gap["mean"] == pytest.approx(actor["avg_steps"] - reference["avg_steps"])
        assert gap["low"] <= gap["mean"] <= gap["high"]


def test_the_report_and_the_plot(quick_generalization):
    report = (quick_generalization / "report.md").read_text()
    for size in generalization.QUICK.sizes:
        assert f"| {ep.size_name(size)} |" in report
    assert (quick_generalization / "generalization.png").stat().st_size > 10_000


def test_a_second_run_reads_the_bounds_it_kept(quick_generalization, monkeypatch):
    import policies.bounds

    def never(*args, **kwargs):
        raise AssertionError("a kept bound was solved again")

    monkeypatch.setattr(policies.bounds, "lower_bounds", never)
    again = generalization.run(quick_generalization, generalization.QUICK, progress=False)
    before = json.loads((quick_generalization / "results.json").read_text())
    assert [r["lower"] for r in again["sizes"]] == [r["lower"] for r in before["sizes"]]


def test_a_second_run_replays_only_what_changed(quick_generalization, tmp_path, monkeypatch):
    """Each size's results are kept with what they depend on: the same players reuse them
    (a stopped study goes on where it was); another player set plays again."""
    import shutil

    out = tmp_path / "study"
    shutil.copytree(quick_generalization, out)
    calls = []
    real = ep.play
    monkeypatch.setattr(ep, "play", lambda policy, group: calls.append(policy) or real(policy, group))
    again = generalization.run(out, generalization.QUICK, progress=False)
    assert calls == []
    before = json.loads((quick_generalization / "results.json").read_text())
    assert again["sizes"] == before["sizes"]
    fewer = replace(generalization.QUICK, planners=())
    generalization.run(out, fewer, progress=False)
    assert len(calls) >= len(fewer.sizes) * len(generalization.HEURISTICS)


def test_a_size_an_actor_cannot_take_is_reported_not_played(tmp_path, monkeypatch):
    monkeypatch.setattr(generalization, "refusal", lambda policy, size: "takes 5 x 5 only" if size != (5, 5) and policy.name == "mappo" else None)
    settings = generalization.Settings(sizes=((3, 3), (5, 5)), episodes=3, bound_time_limit=0.5, workers=1)
    res = generalization.run(tmp_path, settings, progress=False)
    small, native = res["sizes"]
    assert small["policies"][generalization.SHIPPED] == {"refused": "takes 5 x 5 only"}
    assert "steps" in native["policies"][generalization.SHIPPED]
    assert "cannot take this size" in (tmp_path / "report.md").read_text()


def test_mixed_teams_quick_with_a_ros_sample(tmp_path, ros_env):
    res = mixed_teams.run(tmp_path, mixed_teams.QUICK, progress=False)
    group = ep.scenarios(mixed_teams.TEAM, mixed_teams.QUICK.episodes)
    checkpoints = mixed_teams._checkpoints(mixed_teams.QUICK)
    for partner, rows in res["teams"].items():
        assert [r["k"] for r in rows] == list(range(6))
        # k = 0 is the partner's pure team, k = 5 the affordance actor's
        alone = ep.play(make_policy(**_built(partner, checkpoints)), group)
        assert rows[0]["steps"] == alone["steps"]
        actor = ep.play(make_policy("mappo", {"checkpoint": checkpoints["mappo"]}), group)
        assert rows[5]["steps"] == actor["steps"]
        for row in rows[1:5]:
            pure = (rows[0]["steps"], rows[5]["steps"])
            slower = sum(s > max(a, b) for s, a, b in zip(row["steps"], *pure)) / len(row["steps"])
            assert row["slower_than_both_share"] == pytest.approx(slower)
    assert res["ros"] and all(r["equal"] == r["episodes"] and r["missed_deadlines"] == 0 for r in res["ros"])
    assert "ROS teams" in (tmp_path / "report.md").read_text()
    assert (tmp_path / "mixed_teams.png").stat().st_size > 10_000


def _built(partner: str, checkpoints: dict) -> dict:
    entry = mixed_teams._robot(partner, checkpoints)
    return {"name": entry.pop("policy"), "values": entry}


def test_a_window_of_the_policys_own_size_is_the_policy_itself():
    from policies.windowed import Windowed
    from sim_node.episode import rollout_batch

    actor = make_policy("mappo", {"checkpoint": mixed_teams._checkpoints(mixed_teams.QUICK)["mappo"]})
    group = ep.scenarios((5, 5), 20)
    alone, windowed = rollout_batch(group, actor.act), rollout_batch(group, Windowed(actor, 5, 5).act)
    assert windowed["steps"].tolist() == alone["steps"].tolist()


def test_windows_hold_the_nearest_and_phantoms_that_change_nothing():
    import torch

    from policies.affordance import affordance
    from policies.windowed import windows
    from sim_node.world import make_world

    view = make_world(ep.scenarios((3, 7), 2)).view()
    view.visited[0, 1] = True
    sub = windows(view, 5, 4)  # 2 phantom teammates, 4 of 7 targets
    assert sub.positions.shape == (6, 5, 2) and sub.target_positions.shape == (6, 4, 2)
    assert torch.equal(sub.positions[:, 0], view.positions.reshape(6, 2))  # each ego first
    assert bool((sub.capabilities[:, 3:] == 0).all()) and bool((sub.positions[:, 3:] == sub.positions[:, :1]).all())
    # robot 0 of environment 0 sees its four nearest unvisited targets, in target order
    d = (view.target_positions[0] - view.positions[0, 0]).norm(dim=-1).masked_fill(view.visited[0], 1e9)
    nearest = d.topk(4, largest=False).indices.sort().values
    assert torch.equal(sub.target_positions[0], view.target_positions[0, nearest])
    # the phantoms leave the ego's affordance for its real targets as it is without them
    small = windows(view, 3, 4)
    a = affordance(sub.positions, sub.capabilities, sub.target_positions, sub.requirements, sub.visited)[:, 0]
    b = affordance(small.positions, small.capabilities, small.target_positions, small.requirements, small.visited)[:, 0]
    assert torch.allclose(a, b)


def test_the_study_verb_runs_them_and_refuses_what_is_not_theirs(tmp_path):
    from conftest import afford_here, one_error

    ran = afford_here("study", "generalization", "--quick", "--sizes", "2x3", "--episodes", "3", "--out", str(tmp_path / "g"),
                      "--no-planners", "--no-progress")  # fmt: skip
    assert ran.returncode == 0, ran.stderr
    res = json.loads((tmp_path / "g" / "results.json").read_text())
    assert [r["size"] for r in res["sizes"]] == ["2x3"] and res["sizes"][0]["episodes"] == 3
    played = res["sizes"][0]["policies"]
    assert {"greedy", "affordance"} <= set(played) and "exact" not in played  # (--quick alone plays exact at 2x3)
    one_error(afford_here("study", "paper", "--out", str(tmp_path / "p"), "--actor", "a=b"), "--actor", "study generalization")
    one_error(afford_here("study", "generalization", "--out", str(tmp_path / "x"), "--seeds", "2"), "--seeds")
    one_error(afford_here("study", "generalization", "--out", str(tmp_path / "x"), "--sizes", "5y5"), "--sizes", "5y5")
    one_error(afford_here("study", "generalization", "--out", str(tmp_path / "x"), "--actor", "a"), "LABEL=CHECKPOINT")
    one_error(afford_here("study", "generalization", "--out", str(tmp_path / "x"), "--actor", "a=/no/such.pt"), "no such file")
    one_error(afford_here("study", "mixed-teams", "--out", str(tmp_path / "x"), "--episodes", "0"), "--episodes")
    one_error(afford_here("study", "mixed-teams", "--out", str(tmp_path / "x"), "--sizes", "5x5"), "--sizes", "mixed-teams")
    one_error(afford_here("study", "mixed-teams", "--out", str(tmp_path / "x"), "--no-planners"), "--no-planners", "mixed-teams")
    (tmp_path / "file").write_text("")
    one_error(afford_here("study", "mixed-teams", "--out", str(tmp_path / "file")), "is a file")


def test_eval_reports_the_steps_against_the_makespan_bound(tmp_path):
    from conftest import afford_here

    from policies.bounds import lower_bound

    ran = afford_here("eval", "--policy", "greedy", "--episodes", "12", "--json", str(tmp_path / "e.json"), "--no-progress")
    assert ran.returncode == 0, ran.stderr
    assert "steps / makespan lower bound: mean" in ran.stdout
    res = json.loads((tmp_path / "e.json").read_text())
    lower = [lower_bound(s).lower for s in ep.scenarios((5, 5), 12)]
    ratio = [s / lo for s, lo in zip(res["episode_steps"], lower)]
    assert res["bound_ratio_mean"] == pytest.approx(sum(ratio) / 12) and res["bound_ratio_worst"] == pytest.approx(max(ratio))
    assert min(ratio) >= 1.0
    skipped = afford_here("eval", "--policy", "greedy", "--episodes", "3", "--no-bound", "--no-progress")
    assert "makespan" not in skipped.stdout


def test_training_on_a_mix_of_sizes_plays_each_in_turn(tmp_path):
    import torch

    from policies.mappo_config import TrainConfig
    from policies.mappo_train import Trainer, planned_steps, train

    config = TrainConfig(sizes="3x3,5x10", envs=8, rollout=4, epochs=1, eval_episodes=2, total_steps=200, max_steps=20, compile=False)
    trainer = Trainer(config)
    played = []
    for _ in range(4):
        batch = trainer.collect()
        played.append((trainer.worlds.config.robots, trainer.worlds.config.targets, batch.actions.numel()))
        trainer.update(batch)
    # 8 envs x 5 robots of samples a tick: 13 envs of 3 robots, 8 of 5
    assert played == [(3, 3, 13 * 3 * 4), (5, 10, 8 * 5 * 4)] * 2
    assert trainer.env_steps == 2 * (13 + 8) * 4
    assert planned_steps(config) == 13 * 4 + 8 * 4 + 13 * 4 + 8 * 4 + 13 * 4  # whole updates past 200
    history = train(config, tmp_path / "mix.pt", progress=False)
    assert history[-1]["env_steps"] == planned_steps(config)
    assert {"argmax_steps_3x3", "argmax_steps_5x10", "argmax_target_rate_5x10"} <= set(history[-1])
    saved = torch.load(tmp_path / "mix.pt", weights_only=False)
    assert saved["trained_for"]["sizes"] == [[3, 3], [5, 10]]
    with pytest.raises(Exception, match="sizes"):
        TrainConfig(sizes="3x3,5").validate()
