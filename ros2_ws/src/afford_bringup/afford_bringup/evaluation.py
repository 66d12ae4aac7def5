"""Evaluation on unseen scenarios: Tables 2 and 3's figures for any policy (`afford eval`,
`afford study`)."""

from __future__ import annotations

import time

EVAL_SEED_BASE = 1_000_000  # `afford eval` scenarios: seeds from here, never drawn in training


def evaluate(policy, scenarios, rewards, timing_episodes: int = 50, progress: bool = False) -> dict:
    """Target rate, steps and reward on `scenarios` (batched by team size), each episode's
    steps (`episode_steps`, in the order of `scenarios`), and the wall time of playing an
    episode alone (mean over the first `timing_episodes`). The policy is reset before each
    batch and each episode. `progress`: a bar on stderr, of the batched episodes as they
    finish, then of the timed ones."""
    from tqdm import tqdm

    from sim_node.episode import play, rollout
    from sim_node.world import make_world

    groups: dict[tuple, list] = {}
    for k, s in enumerate(scenarios):
        groups.setdefault((len(s.robots), len(s.targets)), []).append((k, s))
    episode_steps = [0] * len(scenarios)
    timed = scenarios[:timing_episodes]
    bar = tqdm(total=len(scenarios) + len(timed), unit="episode", desc="evaluating", disable=not progress, dynamic_ncols=True)
    done = steps = reward = visited = total = 0.0
    for members in groups.values():
        group = [s for _, s in members]
        policy.reset()
        world = make_world(group, rewards)
        finished = [0]

        def count(world, view, finished=finished):
            now = int(world.done.sum())
            bar.update(now - finished[0])
            finished[0] = now

        reward += float(play(world, policy.act, on_tick=count, compact=policy.stateless).sum())
        visited += float(world.visited.sum())
        total += sum(len(s.targets) for s in group)
        steps += float(world.t.float().sum())
        for (k, _), t in zip(members, world.t.tolist()):
            episode_steps[k] = t
        done += len(group)
    times = []
    policy.reset()
    rollout(scenarios[0], policy.act, rewards)  # first-call costs (allocator, lazy init) are not an episode's
    bar.set_description("timing one episode at a time")
    for s in timed:
        policy.reset()
        start = time.perf_counter()
        rollout(s, policy.act, rewards)
        times.append(time.perf_counter() - start)
        bar.update()
    bar.close()
    mean_t = sum(times) / len(times)
    std_t = (sum((t - mean_t) ** 2 for t in times) / len(times)) ** 0.5
    return {
        "episodes": int(done),
        "target_rate": visited / total,
        "avg_steps": steps / done,
        "avg_reward": reward / done,
        "exec_time_s": mean_t,
        "exec_time_std_s": std_t,
        "episode_steps": episode_steps,
    }


def bound_ratios(scenarios, episode_steps: list, time_limit: float = 2.0, progress: bool = False) -> dict:
    """Each episode's steps against its scenario's makespan lower bound (policies.bounds):
    the mean and worst ratio and the mean bound; continuous scenarios only."""
    import os

    from tqdm import tqdm

    from policies.bounds import lower_bounds, ratios

    bar = tqdm(total=len(scenarios), unit="scenario", desc="makespan bounds", disable=not progress, dynamic_ncols=True)
    found = lower_bounds(scenarios, time_limit, workers=min(2, os.cpu_count() or 1), progress=bar.update)
    bar.close()
    lower = [b.lower for b in found]
    return {**ratios(episode_steps, lower), "bound_exact": sum(b.exact for b in found), "bound_time_limit_s": time_limit}
