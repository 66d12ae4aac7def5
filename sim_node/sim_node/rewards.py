"""The visit rule and rewards of the paper's Algorithm 2, batched over environments.

Read exactly as written:
- every robot starts the step with c_step (line 1);
- robot i looks only at its *closest affordable* target j* (b_i >= a_j, visited or not,
  lines 3-8); if d(i, j*) < delta it completes j* when unvisited (line 11 *replaces* the
  step penalty with c_completion) or else gets c_revisit (line 16, also a replacement);
- robots are processed in index order, so when two robots reach the same unvisited target
  in one step the lower index completes it and the other pays the revisit penalty. The
  vectorised form below reproduces that loop exactly (a robot's j* does not depend on V);
- step bonus (lines 20-28): every robot not terminated gets 0.2 * (visited fraction);
  "terminated" is the episode's termination (all targets visited) after this step's visits;
- global bonus (lines 29-35): on the step the last target is visited, each robot gets
  c_bonus * C[i] / |T| where C[i] counts the targets it completed.

Two targets may share a position (two tasks at one place). The rule then makes robot i
look at the lower index of the ones it affords there, visited or not, so it can complete
a target only if it affords no lower-index target at the same position (completable):
what scenarios are checked against and what planners plan with.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

VISIT_RADIUS = 0.1  # delta: a robot closer than this to its closest affordable target visits it


@dataclass(frozen=True)
class RewardConfig:
    step: float = -0.05  # c_step
    completion: float = 10.0  # c_completion
    revisit: float = -0.1  # c_revisit
    delta: float = VISIT_RADIUS
    step_bonus: bool = False  # use_step_bonus_rewards (Appendix D.1.1)
    global_bonus: bool = False  # use_global_bonus_rewards
    team_coef: float = 0.2  # r_team = team_coef * rho
    bonus: float = 5.0  # c_bonus

    @classmethod
    def global_rewards(cls) -> RewardConfig:
        """The paper's 'global team rewards' variant: step bonus plus global bonus."""
        return cls(step_bonus=True, global_bonus=True)


def completable(capabilities: torch.Tensor, requirements: torch.Tensor, target_positions: torch.Tensor) -> torch.Tensor:
    """[B, N, M] bool: robot i can ever complete target j under the visit rule: it affords
    j (b_i >= a_j) and no lower-index target at j's position (one it would look at first).
    capabilities [B, N], requirements [B, M], target_positions [B, M, 2]."""
    affordable = capabilities.unsqueeze(-1) >= requirements.unsqueeze(1)
    if not shares_positions(target_positions):
        return affordable
    m = target_positions.shape[1]
    same = (target_positions.unsqueeze(2) == target_positions.unsqueeze(1)).all(-1)  # [B, k, j]
    before = same & torch.ones(m, m, dtype=torch.bool, device=same.device).triu(1)  # k < j at one position
    shadowed = (affordable.to(torch.float32) @ before.to(torch.float32)) > 0  # [B, N, j]: affords some such k
    return affordable & ~shadowed


def visitors(robots, targets) -> torch.Tensor:
    """[N, M] bool: scenario robot i (a RobotSpec) can ever complete target j (a
    TargetSpec): completable, compared in float32 as the world compares."""
    caps = torch.tensor([[r.capability for r in robots]], dtype=torch.float32)
    reqs = torch.tensor([[t.requirement for t in targets]], dtype=torch.float32)
    xy = torch.tensor([[[t.x, t.y] for t in targets]], dtype=torch.float32)
    return completable(caps, reqs, xy)[0]


def shares_positions(target_positions: torch.Tensor) -> bool:
    """Whether two targets of some environment share a position ([B, M, 2]); sorted, so
    a scale run's 200 targets cost a sort, not 40,000 comparisons."""
    if target_positions.shape[1] < 2:
        return False
    y = target_positions[..., 1].sort(dim=-1, stable=True)
    x = target_positions[..., 0].gather(-1, y.indices).sort(dim=-1, stable=True)
    ys = y.values.gather(-1, x.indices)
    return bool(((x.values[:, 1:] == x.values[:, :-1]) & (ys[:, 1:] == ys[:, :-1])).any())


def visit_and_reward(
    distances: torch.Tensor,
    capabilities: torch.Tensor,
    requirements: torch.Tensor,
    visited: torch.Tensor,
    credit: torch.Tensor,
    config: RewardConfig = RewardConfig(),
):
    """Apply Algorithm 2 to one step of a batch.

    distances [B, N, M] robot-to-target, capabilities [B, N], requirements [B, M],
    visited [B, M] bool, credit [B, N] (C, completed count). Returns
    (rewards [B, N], winner [B, M] long: the robot completing each target this step, -1
    if none, new visited, new credit). Inputs are not modified.
    """
    n = capabilities.shape[1]
    affordable = capabilities.unsqueeze(-1) >= requirements.unsqueeze(1)  # [B, N, M]
    masked = torch.where(affordable, distances, torch.full_like(distances, torch.inf))
    j_star = masked.argmin(dim=-1)  # [B, N]; first index on ties
    d_star = masked.gather(-1, j_star.unsqueeze(-1)).squeeze(-1)
    near = d_star < config.delta  # never true when nothing is affordable (inf)
    claims = near & ~visited.gather(-1, j_star)  # [B, N] robot reaches an unvisited j*
    claim_m = torch.zeros_like(affordable).scatter_(-1, j_star.unsqueeze(-1), claims.unsqueeze(-1))
    index = torch.arange(n, device=distances.device).view(1, n, 1)
    first = torch.where(claim_m, index, n).min(dim=1).values  # [B, M], n when unclaimed
    completes = (claim_m & (index == first.unsqueeze(1))).any(-1)  # [B, N]
    revisits = near & ~completes

    rewards = torch.full(capabilities.shape, config.step, dtype=distances.dtype, device=distances.device)
    rewards = torch.where(completes, torch.full_like(rewards, config.completion), rewards)
    rewards = torch.where(revisits, torch.full_like(rewards, config.revisit), rewards)

    winner = torch.where(first < n, first, -1)
    visited = visited | (winner >= 0)
    credit = credit + completes.to(credit.dtype)
    all_done = visited.all(-1, keepdim=True)  # [B, 1]
    if config.step_bonus:
        ratio = visited.to(rewards.dtype).mean(-1, keepdim=True)
        rewards = rewards + torch.where(all_done, 0.0, config.team_coef * ratio)
    if config.global_bonus:
        share = credit.to(rewards.dtype) / visited.shape[-1]
        rewards = rewards + torch.where(all_done, config.bonus * share, 0.0)
    return rewards, winner, visited, credit
