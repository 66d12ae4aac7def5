"""Evaluation on unseen scenarios: Tables 2 and 3's figures for any policy (`afford eval`,
`afford study`)."""

from __future__ import annotations

import time

EVAL_SEED_BASE = 1_000_000  # `afford eval` scenarios: seeds from here, never drawn in training


def evaluate(policy, scenarios, rewards, timing_episodes: int = 50) -> dict:
    """Target rate, steps and reward on `scenarios` (batched by team size), and the wall
    time of playing an episode alone (mean over the first `timing_episodes`). The policy
    is reset before each batch and each episode."""
    from sim_node.episode import rollout, rollout_batch

    groups: dict[tuple, list] = {}
    for s in scenarios:
        groups.setdefault((len(s.robots), len(s.targets)), []).append(s)
    done = steps = reward = visited = total = 0.0
    for group in groups.values():
        policy.reset()
        stats = rollout_batch(group, policy.act, rewards, compact=policy.stateless)
        visited += float(stats["completed"].sum())
        total += sum(len(s.targets) for s in group)
        steps += float(stats["steps"].float().sum())
        reward += stats["avg_reward"] * len(group)
        done += len(group)
    times = []
    policy.reset()
    rollout(scenarios[0], policy.act, rewards)  # first-call costs (allocator, lazy init) are not an episode's
    for s in scenarios[:timing_episodes]:
        policy.reset()
        start = time.perf_counter()
        rollout(s, policy.act, rewards)
        times.append(time.perf_counter() - start)
    mean_t = sum(times) / len(times)
    std_t = (sum((t - mean_t) ** 2 for t in times) / len(times)) ** 0.5
    return {
        "episodes": int(done),
        "target_rate": visited / total,
        "avg_steps": steps / done,
        "avg_reward": reward / done,
        "exec_time_s": mean_t,
        "exec_time_std_s": std_t,
    }
