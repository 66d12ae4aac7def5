"""The paper study: the mpe world, the critic ablation, `afford study paper --quick` end
to end (results, report, resume, refusal of other settings) and `afford bench train`."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import afford_here

from policies.mappo_checkpoint import make_critic
from policies.mappo_config import TrainConfig
from policies.mappo_train import Trainer, train
from policies.observations import critic_state, observe
from sim_node.dynamics import MpeDynamics, contact_forces
from sim_node.errors import ConfigError, ScenarioError
from sim_node.scenario import generate_continuous, sample_continuous, validate
from sim_node.world import World


def _mpe_collision_force(a, b, size=0.15, contact_force=1e2, margin=1e-3):
    """MPE core.World.get_collision_force, written from its definition in numpy."""
    delta = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    dist = np.sqrt(np.sum(np.square(delta)))
    penetration = np.logaddexp(0, -(dist - 2 * size) / margin) * margin
    return contact_force * delta / dist * penetration


def test_contact_forces_are_mpe_s():
    pos = torch.tensor([[[0.0, 0.0], [0.2, 0.05], [0.9, -0.9], [0.05, 0.25]]])
    got = contact_forces(pos)[0].numpy()
    points = pos[0].numpy()
    for i in range(4):
        want = sum((_mpe_collision_force(points[i], points[j]) for j in range(4) if j != i), np.zeros(2))
        assert np.allclose(got[i], want, atol=1e-4), (i, got[i], want)
    assert np.allclose(got[2], 0.0)  # far from everyone
    assert np.allclose(got.sum(0), 0.0, atol=1e-4)  # action and reaction


def test_mpe_world_is_open_and_pushes_robots_apart():
    # Two robots closer than two radii, standing still: MPE pushes them apart; the
    # continuous world (points, no contacts) leaves them where they are.
    pos = torch.tensor([[[0.0, 0.0], [0.1, 0.0]]])
    cap, tpos, req = torch.tensor([[1.0, 1.0]]), torch.tensor([[[0.9, 0.9]]]), torch.tensor([[0.5]])
    stay = torch.zeros(1, 2, dtype=torch.long)
    mpe = World(pos.clone(), cap, tpos, req, max_steps=10, dynamics=MpeDynamics)
    plain = World(pos.clone(), cap, tpos, req, max_steps=10)
    for _ in range(5):
        mpe.step(stay)
        plain.step(stay)
    gap = float((mpe.positions[0, 1] - mpe.positions[0, 0]).norm())
    assert gap > 0.1 + 0.05 and float(mpe.positions[0, 0, 0]) < 0 < float(mpe.positions[0, 1, 0])
    assert torch.equal(plain.positions, pos)
    # Open arena: pushed toward +x for a while, a robot leaves [-1, 1] (clamped otherwise).
    start = torch.tensor([[[0.9, 0.0]]])
    open_w = World(start.clone(), cap[:, :1], tpos, req, max_steps=20, dynamics=MpeDynamics)
    walled = World(start.clone(), cap[:, :1], tpos, req, max_steps=20)
    for _ in range(6):
        open_w.step(torch.ones(1, 1, dtype=torch.long))
        walled.step(torch.ones(1, 1, dtype=torch.long))
    assert float(open_w.positions[0, 0, 0]) > 1.0 and float(walled.positions[0, 0, 0]) == 1.0


def test_mpe_scenarios_spread_targets_like_pettingzoo():
    gen = torch.Generator().manual_seed(0)
    _, _, near, _ = sample_continuous(2000, 5, 5, gen)
    _, _, far, _ = sample_continuous(2000, 5, 5, torch.Generator().manual_seed(0), world="mpe")
    assert float(near.abs().max()) <= 0.95 and float(far.abs().max()) > 0.99
    assert torch.allclose(far * 0.95, near)  # the same draws, scaled
    s = generate_continuous(5, 5, seed=3, world="mpe")
    assert s.world == "mpe" and World.from_scenarios([s]).dynamics is MpeDynamics
    data = s.to_dict()
    data["robots"][0]["x"] = 1.7  # open arena: a file may put a robot outside [-1, 1]
    assert validate(data).robots[0].x == 1.7
    data["world"] = "continuous"
    with pytest.raises(ScenarioError, match="outside the arena"):
        validate(data)
    with pytest.raises(ScenarioError, match="generated scenarios are continuous or mpe"):
        sample_continuous(1, 2, 2, gen, world="grid")


def test_scenario_cli_writes_an_mpe_scenario(tmp_path):
    ran = afford_here("scenario", "--world", "mpe", "--seed", "4", "--out", str(tmp_path / "s.json"))
    assert ran.returncode == 0, ran.stderr
    assert json.loads((tmp_path / "s.json").read_text())["world"] == "mpe"


def test_critic_ablation_drops_exactly_the_derived_features():
    world = World.from_scenarios([generate_continuous(4, 3, seed=2)])
    view = world.view()
    obs = observe(view, "affordance")
    full = critic_state(view, obs, torch.zeros(1))
    bare = critic_state(view, obs, torch.zeros(1), derived=False)
    assert full.targets.shape[-1] == obs.targets.shape[-1] + 2 and torch.equal(bare.targets, obs.targets)
    assert torch.equal(full.ego, bare.ego)  # the elapsed fraction stays: it is state, not a derived feature
    with_f = make_critic(TrainConfig())
    without = make_critic(TrainConfig(critic_features=False))
    assert with_f.targets.encode[0].in_features == without.targets.encode[0].in_features + 2


def test_resume_refuses_another_world_or_critic(tmp_path):
    config = TrainConfig(robots=2, targets=2, envs=4, rollout=3, epochs=1, total_steps=12, eval_every=12, eval_episodes=1,
                         compile=False)  # fmt: skip
    train(config, tmp_path / "r.pt", progress=False)
    for change in ({"world": "mpe"}, {"critic_features": False}):
        other = TrainConfig(**{**config.to_dict(), **change, "total_steps": 24})
        with pytest.raises(ConfigError, match="cannot resume"):
            train(other, tmp_path / "x.pt", resume=str(tmp_path / "r.pt"), progress=False)


def test_training_in_the_mpe_world_counts_updates(tmp_path):
    config = TrainConfig(world="mpe", robots=3, targets=3, envs=4, rollout=5, epochs=1, total_steps=40, compile=False,
                         eval_every=20, eval_episodes=2, eval_argmax=False)  # fmt: skip
    history = train(config, tmp_path / "m.pt", progress=False)
    assert [r["updates"] for r in history] == [0, 1, 2]
    assert [r["env_steps"] for r in history] == [0, 20, 40]
    assert "argmax_targets" not in history[-1] and "sample_targets" in history[-1]
    trainer = Trainer(config)
    assert trainer.worlds.world.dynamics is MpeDynamics and all(s.world == "mpe" for s in trainer.eval_scenarios)


def test_train_config_refuses_a_world_it_cannot_train_on():
    from policies.mappo_config import WORLDS
    from sim_node.scenario import TARGET_SPREAD

    assert set(WORLDS) == set(TARGET_SPREAD)
    with pytest.raises(ConfigError, match="world: expected one of continuous, mpe, got .grid."):
        TrainConfig(world="grid").validate()


@pytest.fixture(scope="module")
def quick_study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study") / "quick"
    ran = afford_here("study", "paper", "--quick", "--out", str(out), "--no-progress")
    assert ran.returncode == 0, ran.stderr
    return out


def test_quick_study_writes_every_table_and_figure(quick_study):
    res = json.loads((quick_study / "results.json").read_text())
    assert set(res) >= {"table1", "table2", "table3", "figures"}
    assert set(res["table2"]) == {"affordance", "baseline"}
    # Table 3: the four variants and the global variants' second reading.
    assert set(res["table3"]) == {"affordance", "baseline", "global", "global_affordance", "global_step", "global_affordance_step"}
    for row in res["table3"].values():
        rate = row["target_rate"]
        assert len(rate["per_seed"]) == 2 and rate["mean"] == pytest.approx(sum(rate["per_seed"]) / 2)
        assert rate["std"] == pytest.approx(abs(rate["per_seed"][0] - rate["per_seed"][1]) / 2)
    for key in ("affordance", "baseline", "mpe_affordance", "ablation_baseline"):
        for metric in ("targets", "steps", "reward"):
            assert set(res["table1"][key][metric]) == {"env_steps", "updates", "wall_s"}
    # Each per-seed value comes from that run's own test file.
    test = json.loads((quick_study / "tests" / "baseline_s1.json").read_text())
    assert res["table2"]["baseline"]["avg_steps"]["per_seed"][1] == test["avg_steps"]
    for name in ("fig2", "fig4", "fig5", "mpe", "ablation"):
        assert (quick_study / res["figures"]["files"][name]).stat().st_size > 10_000
    report = (quick_study / "report.md").read_text()
    for text in ("Table 1", "Table 2", "Table 3", "Figure 5", "98.2", "71.7", "mpe", "Ablation"):
        assert text in report
    # quick episodes are capped at 40 steps: the 100-step threshold is met before training, said plainly
    assert "met before training (episodes are capped at 40 steps)" in report and "reaches it at 0 env steps" not in report
    assert "100 steps: 0 against" not in report


def test_a_study_stopped_by_sigterm_stops_at_once_and_resumes(tmp_path):
    """`kill PID` (SIGTERM to the study's process only, as a supervisor or `timeout`
    sends it) stops the study and its training workers at once, not after the runs still
    queued (the whole study, in the full one); run again, it finishes from what was saved."""
    import os
    import signal
    import subprocess
    import sys
    import time
    import uuid

    from conftest import REPO

    out, mark = tmp_path / "study", uuid.uuid4().hex
    env = {**os.environ, "AFFORD_TEST_MARK": mark}
    command = [sys.executable, "-m", "afford_bringup.cli", "study", "paper", "--quick", "--out", str(out), "--no-progress"]
    study = subprocess.Popen(command, env=env, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not list((out / "runs").glob("*.json")) and time.monotonic() < deadline and study.poll() is None:
        time.sleep(0.2)  # a run under way: its workers are training
    assert study.poll() is None, "the quick study ended before it could be stopped"
    study.send_signal(signal.SIGTERM)
    stopped = time.monotonic()
    _, err = study.communicate(timeout=30)
    assert study.returncode == 130 and "interrupted" in err, err
    assert time.monotonic() - stopped < 5.0  # (it used to train every queued run first: 12 s here)

    def marked():
        for proc in Path("/proc").glob("[0-9]*"):
            try:
                if mark.encode() in (proc / "environ").read_bytes():
                    yield proc.name
            except OSError:
                continue

    time.sleep(0.5)
    assert not list(marked())  # no worker left training
    ran = subprocess.run(command, env=env, cwd=REPO, capture_output=True, text=True, timeout=600)
    assert ran.returncode == 0, ran.stderr
    assert set(json.loads((out / "results.json").read_text())) >= {"table1", "table2", "table3"}


def test_quick_study_resumes_only_what_is_missing(quick_study):
    tests = sorted((quick_study / "tests").glob("*.json"))
    before = {p.name: p.stat().st_mtime_ns for p in tests}
    ckpt_before = (quick_study / "runs" / "affordance_s0.pt").stat().st_mtime_ns
    (quick_study / "tests" / "global_s1.json").unlink()
    (quick_study / "runs" / "affordance_s0.done").unlink()  # trained in full: resuming adds nothing
    ran = afford_here("study", "paper", "--quick", "--out", str(quick_study), "--no-progress")
    assert ran.returncode == 0, ran.stderr
    after = {p.name: p.stat().st_mtime_ns for p in (quick_study / "tests").glob("*.json")}
    assert set(after) == set(before)
    # The deleted test again, and the run without its marker (trained in full: tested anew, not trained further).
    assert sorted(k for k in before if after[k] != before[k]) == ["affordance_s0.json", "global_s1.json"]
    data = torch.load(quick_study / "runs" / "affordance_s0.pt", weights_only=True)
    assert data["env_steps"] == 480 and (quick_study / "runs" / "affordance_s0.done").exists()
    assert (quick_study / "runs" / "affordance_s0.pt").stat().st_mtime_ns >= ckpt_before


def test_study_refuses_other_settings_in_the_same_folder(quick_study):
    ran = afford_here("study", "paper", "--quick", "--seeds", "1", "--out", str(quick_study), "--no-progress")
    assert ran.returncode == 2 and "seeds differ" in ran.stderr
    ran = afford_here("study", "paper", "--quick", "--side-steps", "120", "--out", str(quick_study), "--no-progress")
    assert ran.returncode == 2 and "side_steps differ" in ran.stderr  # fewer steps: another study


def test_more_steps_train_a_study_s_runs_further(quick_study):
    """--side-steps above the study's: the side runs go on from their checkpoints (and are
    tested again); the main runs are left as they are."""
    main_before = (quick_study / "tests" / "baseline_s0.json").stat().st_mtime_ns
    ran = afford_here("study", "paper", "--quick", "--side-steps", "480", "--out", str(quick_study), "--no-progress")
    assert ran.returncode == 0, ran.stderr
    history = json.loads((quick_study / "runs" / "mpe_affordance_s1.json").read_text())
    assert [r["env_steps"] for r in history] == [0, 240, 480]  # the first two rows are the first call's
    test = json.loads((quick_study / "tests" / "mpe_affordance_s1.json").read_text())
    assert test["env_steps_trained"] == 480
    assert (quick_study / "tests" / "baseline_s0.json").stat().st_mtime_ns == main_before
    assert json.loads((quick_study / "settings.json").read_text())["side_steps"] == 480


def test_eval_plays_an_mpe_checkpoint_in_its_world(quick_study, tmp_path):
    ran = afford_here("eval", "--checkpoint", str(quick_study / "runs" / "mpe_baseline_s0.pt"), "--episodes", "3",
                      "--json", str(tmp_path / "e.json"))  # fmt: skip
    assert ran.returncode == 0, ran.stderr
    assert json.loads((tmp_path / "e.json").read_text())["world"] == "mpe"


def test_bench_train_reports_figures_and_the_bound(tmp_path, capfd):
    ran = afford_here("bench", "train", "--quick", "--iterations", "1", "--learning", "240", "--json", str(tmp_path / "b.json"))
    assert ran.returncode == 0, ran.stderr
    assert "USDT" not in capfd.readouterr().err  # the profiler's own start and stop lines stay out
    res = json.loads((tmp_path / "b.json").read_text())
    # two updates of 120 env steps each (8 environments x 15 steps), or ten of 24 with
    # 3-step rollouts: all evaluated at 120 and 240 env steps, the grid of the 15-step updates
    for name, updates in (("ours", 2), ("mlp_peer", 2), ("ours_short_rollouts", 10)):
        learned = res["learning"][name]
        assert learned["env_steps"] == 240 and learned["updates"] == updates and learned["passed_at_env_steps"] is None
        assert learned["train_s"] >= learned["first_update_s"] > 0
        assert 0 <= learned["last"]["sample_targets"] <= 5
    assert res["config"]["epochs"] == 10 and res["config"]["lr"] == 3e-4
    for key in ("before", "eager", "mlp_peer"):
        r = res[key]
        assert r["env_steps_per_s"] == pytest.approx(r["env_steps_per_iteration"] / (r["rollout_s"] + r["update_s"]))
    b = res["bound"]
    assert b["env_steps_per_s_at_matmul_peak"] == pytest.approx(b["matmul_gflops"] * 1e9 / b["update_flops_per_env_step"])
    assert b["matmul_gflops"] == max(b["matmul_gflops_by_library"].values())  # the best of the GEMMs at hand
    # FLOPs of one sample's actor and critic passes: far more than the MLPs' alone.
    assert 1e5 < res["profile"]["flops_per_sample_pass"] < 1e7
    assert math.isfinite(b["matmul_gflops"]) and "env steps/s" in ran.stdout
    # the floor's products are the update's: the FLOPs the bound counts (to the attention's
    # weight products, formed once a call), on the bench's cores
    floor, env_steps = b["products_floor"], res["config"]["envs"] * res["config"]["rollout"]
    assert floor["flops"] / env_steps == pytest.approx(b["update_flops_per_env_step"], rel=0.02)
    assert floor["seconds"] == pytest.approx(floor["one_thread_s"] / floor["cores"])
    # a library's rate: one product on both cores, or one a core (a busy core stalls the former)
    for library, m in b["matmul_gflops_measured"].items():
        assert b["matmul_gflops_by_library"][library] == max(m["on_cores"], floor["cores"] * m["one_core"]) > 0
    assert floor["env_steps_per_s"] == pytest.approx(env_steps / floor["seconds"])
    assert floor["share_of_bound"] == pytest.approx(floor["env_steps_per_s"] / b["env_steps_per_s_at_matmul_peak"])
    # each network alone in a process of its own, the fastest entity row the share's (--quick: eager)
    for net in ("paper", "entity"):
        r = res["alone"][net]
        assert r["env_steps_per_iteration"] == env_steps
        assert r["env_steps_per_s"] == pytest.approx(env_steps / (r["rollout_s"] + r["update_s"]))
    fastest = max(res["eager"]["env_steps_per_s"], res["alone"]["entity"]["env_steps_per_s"])
    assert floor["entity_share"] == pytest.approx(fastest / floor["env_steps_per_s"])
    # the actor's parts, timed in turn with it, and what is left of it: the parts of one whole
    per = res["profile"]["per_minibatch_s"]
    parts = [k for k in per if k.startswith("actor ") and "forward" not in k]
    assert len(parts) == 4 and sum(per[k] for k in parts) == pytest.approx(per["actor forward+backward"], abs=1e-3)
    assert res["paper"]["eager"]["env_steps_per_s"] > 0
    assert not re.search(r"-\d+\.\d ms", ran.stdout), ran.stdout  # no part of the profile printed below 0


def test_the_floor_records_every_product_of_a_forward_and_backward_and_times_each():
    from afford_bringup.bench.matmul_bound import products_floor, products_of

    x, w = torch.randn(32, 8, requires_grad=True), torch.randn(4, 8, requires_grad=True)
    seen = products_of(lambda: torch.nn.functional.linear(x, w, torch.zeros(4)).sum().backward())
    # the forward, the input gradient and the weight gradient
    assert seen == {(32, 8, 4): 1, (32, 4, 8): 1, (4, 32, 8): 1}
    floor = products_floor(seen + seen, cores=2)
    assert floor["products"] == 6 and floor["shapes"] == 3 and floor["flops"] == 6 * 2 * 32 * 8 * 4
    assert floor["one_thread_s"] > 0 and floor["seconds"] == floor["one_thread_s"] / 2


def test_train_ab_refuses_a_folder_that_is_not_a_checkout_in_one_line(tmp_path, capsys):
    from afford_bringup.bench import train_ab

    with pytest.raises(SystemExit) as exited:
        train_ab.main([str(tmp_path)])
    assert exited.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith(f"afford: error: {tmp_path}: not a checkout of this project") and err.count("\n") == 1


def test_a_failed_measurement_alone_in_its_process_is_one_error_line(capsys):
    from afford_bringup.bench import train_alone

    with pytest.raises(SystemExit) as exited:
        train_alone.measure("nosuchnet", 1, quick=True, where="here")
    assert exited.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("afford: error: here: the measurement of the nosuchnet network failed: ") and err.count("\n") == 1
    assert "nosuchnet" in err.split("failed: ")[1]  # the child's own last line: what it refused


def test_bench_train_peer_has_autograds_linear_and_both_are_timed_in_turn():
    from afford_bringup.bench.train import _interleaved, _with_autograd_linear
    from policies import mappo_net
    from policies.mappo_config import TrainConfig
    from policies.mappo_train import Trainer

    config = TrainConfig(variant="affordance", envs=4, rollout=3, epochs=1, compile=False).validate()
    peer = _with_autograd_linear(lambda: Trainer(config))
    assert type(peer.actor.targets.encode[0]) is torch.nn.Linear and type(peer.critic.ego[0]) is torch.nn.Linear
    assert mappo_net.Linear is not torch.nn.Linear  # restored
    ours = Trainer(config)
    assert isinstance(ours.actor.targets.encode[0], mappo_net.Linear)
    res = _interleaved({"ours": ours, "peer": peer}, 2)
    assert ours.updates == peer.updates == 3 and set(res) == {"ours", "peer"}
    for r in res.values():
        assert r["env_steps_per_s"] == pytest.approx(r["env_steps_per_iteration"] / (r["rollout_s"] + r["update_s"]))


def test_a_ros_team_plays_the_mpe_world_as_in_process(tmp_path, ros_env):
    """The simulator node and the robot nodes take the mpe world from the scenario: a
    lockstep team's visits equal the in-process rollout's, and they differ from the
    continuous world's on the same seeds (targets spread wider, robots collide)."""
    import yaml
    from conftest import afford

    from afford_bringup.launch.team_config import in_process_policy, load_team
    from sim_node.episode import rollout

    def team(world):
        config = {"scenario": {"world": world, "robots": 5, "targets": 6, "seed": 8}, "episodes": 2,
                  "stepping": {"mode": "lockstep", "deadline_s": 2.0}, "default": {"policy": "greedy"}}  # fmt: skip
        path = tmp_path / f"{world}.yaml"
        path.write_text(yaml.safe_dump(config))
        return path

    def in_process(path):
        out = []
        for scenario in load_team(path).scenarios:
            policy = in_process_policy(scenario, team=str(path))
            policy.reset()
            out.append(rollout(scenario, policy.act)[0].to_dict())
        return out

    path = team("mpe")
    proc = afford("team", str(path), "--single-process", "--json", str(tmp_path / "r.json"), env=ros_env)
    assert proc.returncode == 0, proc.stderr
    ros = json.loads((tmp_path / "r.json").read_text())["episodes"]
    expected = in_process(path)
    assert [e["visits"] for e in ros] == [e["visits"] for e in expected]
    assert [e["steps"] for e in ros] == [e["steps"] for e in expected]
    assert [e["visits"] for e in expected] != [e["visits"] for e in in_process(team("continuous"))]


def test_a_threshold_counts_first_and_held():
    from afford_bringup.study.claim_report import crossing

    rows = [{"env_steps": 100 * i, "sample_targets": t} for i, t in enumerate([3, 4.8, 4.7, 4.8, 4.9, 4.8, 4.8, 4.9, 4.0])]
    assert crossing(rows, "sample_targets", 4.75, "above", 1)["env_steps"] == 100
    assert crossing(rows, "sample_targets", 4.75, "above", 5)["env_steps"] == 300  # 300..700 all above
    assert crossing(rows, "sample_targets", 4.75, "above", 7) is None
    assert crossing(rows, "sample_targets", 3.5, "below", 1)["env_steps"] == 0


def test_bootstrap_ratio_of_means_and_its_interval():
    from afford_bringup.study.claim_report import bootstrap_ratio

    mean, lo, hi = bootstrap_ratio([200, 200, 200], [100, 100, 100])
    assert (mean, lo, hi) == (2.0, 2.0, 2.0)  # no spread, no interval
    mean, lo, hi = bootstrap_ratio([150, 250, 200], [100, 90, 110])
    assert mean == pytest.approx(2.0) and lo < 2.0 < hi and lo > 1.2 and hi < 3.0


def test_the_claim_cells_read_the_paper_one_factor_at_a_time():
    from afford_bringup.study.claim import CELL, FULL, ClaimRun

    def config(cell, obs="baseline"):
        return ClaimRun(CELL[cell], obs, 0, FULL.steps).train_config(FULL)

    base = config("paper")
    assert base["net"] == "paper" and base["rollout"] == 15 and base.get("minibatches", 1) == 1
    assert config("entity")["net"] == "entity"
    assert config("paper_bonus")["variant"] == "global" and config("paper_bonus", "affordance")["variant"] == "global_affordance"
    assert config("paper_mb128")["minibatches"] == 128 * 15 * 5 // 128  # 9,600 samples in minibatches of 128
    assert config("paper_rollout3")["rollout"] == 3 and config("paper_rollout_full")["rollout"] == FULL.max_steps
    assert config("paper_mpe")["world"] == "mpe"
    for cell in CELL:  # the one factor is all that differs from the paper network's base
        changed = {k for k in base if config(cell).get(k) != base[k]} | (set(config(cell)) - set(base))
        assert len(changed) <= 1 or cell == "paper_rollout_full", (cell, changed)


def test_quick_claim_study_reports_every_cell_threshold_and_rule(quick_study):
    out = quick_study / "claim"  # where the paper study's report looks for it
    ran = afford_here("study", "claim", "--quick", "--out", str(out), "--no-progress")
    assert ran.returncode == 0, ran.stderr
    res = json.loads((out / "results.json").read_text())
    assert set(res["cells"]) == {"entity", "paper", "paper_bonus", "paper_mb128", "paper_rollout3", "paper_rollout_full", "paper_mpe"}
    for cell in res["cells"].values():
        assert set(cell["thresholds"]) == {"targets", "steps", "reward", "targets_scaled", "steps_scaled", "reward_scaled"}
        for rules in cell["thresholds"].values():
            assert set(rules) == {"first", "held"}
            for entry in rules.values():
                for obs in ("baseline", "affordance"):
                    assert set(entry[obs]) >= {"updates", "wall_s"}
                    if entry["ratio"]["env_steps"] != {"undefined": True}:  # (a scaled reward below 0)
                        assert len(entry[obs]["env_steps"]) == cell["seeds"][obs]
        if cell["final"]["reward"] <= 0:
            assert cell["thresholds"]["reward_scaled"]["first"]["ratio"]["env_steps"] == {"undefined": True}
    # quick episodes are capped at 40 steps: 100 steps is met before any training, and said so
    steps = res["cells"]["paper"]["thresholds"]["steps"]["first"]
    assert steps["ratio"]["env_steps"] == {"before_training": True}
    report = (out / "report.md").read_text()
    assert "## Verdict" in report and "met before training" in report and "at 0 env steps" not in report
    for name in res["figures"].values():
        assert (out / name).stat().st_size > 10_000
    # the paper study's report there now has the claim's verdict and tables
    paper_report = (quick_study / "report.md").read_text()
    assert "(`afford study claim`, [claim/report.md](claim/report.md))" in paper_report and res["verdict"][:80] in paper_report
    # every call's wall time adds up, an interrupted one's too (calls.json)
    calls = json.loads((out / "calls.json").read_text())
    assert len(calls) == 1 and calls[0]["finished"] and 0 < calls[0]["wall_s"] < 600
    assert "wall time in all (1 call of `afford study claim`" in report
    calls.insert(0, {"started": "2026-01-01T00:00:00+00:00", "wall_s": 600.0, "finished": False})
    (out / "calls.json").write_text(json.dumps(calls))
    again = afford_here("study", "claim", "--quick", "--out", str(out), "--no-progress")
    assert again.returncode == 0, again.stderr
    calls = json.loads((out / "calls.json").read_text())
    assert len(calls) == 3 and json.loads((out / "results.json").read_text())["wall"]["study_wall_s"] >= 600
    assert "(3 calls of `afford study claim`" in (out / "report.md").read_text()
