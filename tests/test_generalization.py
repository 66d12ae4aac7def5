"""`afford study generalization` and `afford study mixed-teams` in their quick forms: every
size and mix played on the same scenarios, each figure traceable to its episodes, the
bounds below every episode, the ROS sample equal to the in-process episodes."""

from __future__ import annotations

import json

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
        assert set(policies) == {"greedy", "affordance", generalization.SHIPPED, "best known"}
        group = ep.scenarios(size, generalization.QUICK.episodes)
        # each row is its policy's episodes on exactly these scenarios
        again = ep.play(make_policy("greedy"), group)
        assert policies["greedy"]["steps"] == again["steps"]
        for label, row in policies.items():
            assert all(s >= lo for s, lo in zip(row["steps"], r["lower"])), label
            assert row["avg_steps"] == pytest.approx(sum(row["steps"]) / len(row["steps"]))
        best = policies["best known"]["steps"]
        assert all(b <= u for b, u in zip(best, r["upper"]))
        for label in ("greedy", "affordance", generalization.SHIPPED):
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
