"""Algorithm 1 of the paper (affordance computation), batched over environments and egos.

Line by line, for ego i and target j:
  skip (alpha_j = 0) if j is visited or b_i < a_j                        (lines 6-9)
  beta_ij = b_i / a_j; d_ij = max(||p_i - p_j||, delta); alpha_j = beta_ij / d_ij  (11-15)
  for every teammate m != i with d_mj < rho and b_m >= a_j             (16-22)
      alpha_j *= (d_mj / rho) * (beta_ij / beta_mj)         if beta_mj > beta_ij  (26)
      alpha_j *= (d_mj / rho) * (1 + (beta_ij - beta_mj))   otherwise             (28)
  alpha /= sum(alpha) when the sum is positive                         (30-32)
Readings of the pseudo-code: d_mj is the teammate's raw distance (the delta clamp of line
13 applies to the ego's distance only); the teammate factors multiply in index order; a
teammate standing on the target (d_mj = 0) zeroes the ego's affordance for it. Where the
float product of a row's factors leaves the float range (from about 60 robots), that
row multiplies the same factors as a sum of their logs (docs/foundation.md).

rho (the neighbour radius) is not given in the paper. The default is the diagonal of the
continuous arena, 2 * sqrt(2): every capable teammate in the arena counts, weighted by
its closeness to the target. In a sweep (docs/foundation.md,
`python -m policies.rho_sweep`) small radii made the heuristic worse than greedy and the
diagonal made it 11-22% faster than greedy on 5x5, 10x10, 15x5 and 5x15 teams.
"""

from __future__ import annotations

import torch

from sim_node.dynamics import euclidean

from .affordance_params import DELTA as DELTA
from .affordance_params import RHO as RHO


def affordance(
    positions: torch.Tensor,
    capabilities: torch.Tensor,
    target_positions: torch.Tensor,
    requirements: torch.Tensor,
    visited: torch.Tensor,
    rho: float = RHO,
    delta: float = DELTA,
    distances: torch.Tensor | None = None,
    egos: torch.Tensor | None = None,
) -> torch.Tensor:
    """Affordance vectors of every robot: [B, N, M], row i is ego i's (normalised) vector.

    positions [B, N, 2], capabilities [B, N], target_positions [B, M, 2],
    requirements [B, M] (> 0), visited [B, M] bool. `distances` [B, N, M] replaces the
    Euclidean robot-to-target distances (the grid world passes path lengths). `egos`
    [B, K] (or [K], the same in every environment): only those robots' vectors, [B, K, M],
    the same numbers as their rows of the full result at O(K N M) instead of O(N^2 M).
    """
    if distances is None:
        distances = euclidean(positions, target_positions)
    b, n = capabilities.shape
    if egos is None:
        own_distances, own_capabilities = distances, capabilities
        itself = torch.eye(n, dtype=torch.bool, device=capabilities.device).view(1, n, n, 1)
    else:
        egos = egos.expand(b, -1)
        own_distances = distances.gather(1, egos.unsqueeze(-1).expand(-1, -1, distances.shape[-1]))
        own_capabilities = capabilities.gather(1, egos)
        itself = (egos.unsqueeze(-1) == torch.arange(n, device=egos.device)).unsqueeze(-1)  # [B, K, N, 1]
    return affordance_rows(
        own_distances, own_capabilities, visited.unsqueeze(1), capabilities, requirements, distances, itself, rho, delta
    )


def affordance_rows(
    own_distances: torch.Tensor,
    own_capabilities: torch.Tensor,
    own_visited: torch.Tensor,
    capabilities: torch.Tensor,
    requirements: torch.Tensor,
    distances: torch.Tensor,
    itself: torch.Tensor,
    rho: float = RHO,
    delta: float = DELTA,
) -> torch.Tensor:
    """Algorithm 1 for K egos given as their own rows, [B, K, M]: own_distances [B, K, M],
    own_capabilities [B, K], own_visited [B, K or 1, M], against the team's capabilities
    [B', N], requirements [B', M] and distances [B', N, M] (B' is B, or 1 for a team that
    every environment shares); itself [B or 1, K, N, 1] marks each ego's own row."""
    cap = capabilities.unsqueeze(-1)  # [B', N, 1]
    req = requirements.unsqueeze(1)  # [B', 1, M]
    able = cap >= req  # [B', N, M]
    beta = cap / req  # [B', N, M]
    beta_e = own_capabilities.unsqueeze(-1) / req  # [B, K, M]
    able_e = own_capabilities.unsqueeze(-1) >= req
    base = beta_e / own_distances.clamp(min=delta)  # lines 11-15
    if torch.compiler.is_compiling():
        return _compiled_rows(base, beta_e, able_e, own_visited, beta, able, distances, itself, rho)

    # Teammate m's effect on ego i for target j, as [B, i, m, M]: (d_m / rho) * (beta_i / beta_m)
    # where beta_m > beta_i, else (d_m / rho) * (1 + (beta_i - beta_m)); 1 for a teammate not
    # near or not able, and for the ego itself. Chosen with arithmetic, not torch.where or
    # masked_fill (whose bool-mask kernels are much slower here): lerp with a weight of exactly
    # 0 or 1, and x * 1 + 0 or x * 0 + 1, give each value bit for bit, as all of them are
    # finite (beta_m of a masked teammate is set to 1).
    beta_i = beta_e.unsqueeze(2)
    beta_m = torch.where(able, beta, 1.0).unsqueeze(1)
    d_m = distances.unsqueeze(1)
    diff = beta_i - beta_m
    higher = torch.sign(diff).neg_().clamp_(min=0.0)  # 1 where beta_m > beta_i, else 0
    factor = torch.lerp(diff.add_(1.0), beta_i / beta_m, higher).mul_(d_m / rho)
    counts = ((d_m < rho) & able.unsqueeze(1)).to(factor.dtype)  # only near, able others
    factor.mul_(counts).add_(1.0 - counts)
    mine = itself.to(factor.dtype)
    factor.mul_(1.0 - mine).add_(mine)
    alpha = base * factor.prod(dim=2)

    open_ = able_e & ~own_visited
    alpha = torch.where(open_, alpha, torch.zeros_like(alpha))
    redo = _out_of_range(alpha, open_)
    if bool(redo.any()):  # those rows: the factors multiplied as a sum of their logs
        logs = torch.where(open_, base.log() + factor.log_().sum(dim=2), -torch.inf)
        top = logs.amax(dim=-1, keepdim=True)
        alpha = torch.where(redo, torch.where(top > -torch.inf, (logs - top).exp(), 0.0), alpha)  # its largest: 1
    total = alpha.sum(dim=-1, keepdim=True)
    return torch.where(total > 0, alpha / torch.where(total > 0, total, 1.0), alpha)


def _compiled_rows(base, beta_e, able_e, own_visited, beta, able, distances, itself, rho) -> torch.Tensor:
    """affordance_rows under torch.compile: inductor fuses torch.where into its loops (the
    bool-mask kernels are slow eagerly only), and the teammates' factors are multiplied in
    float64, whose range holds a product of hundreds of them, instead of a data-dependent
    log-sum branch (a graph would compute the logs of every factor on every call). The
    same vectors as eagerly within float32 rounding (tests/test_affordance.py)."""
    beta_i, beta_m, d_m = beta_e.unsqueeze(2), beta.unsqueeze(1), distances.unsqueeze(1)
    scale = d_m / rho
    factor = torch.where(beta_m > beta_i, scale * (beta_i / beta_m), scale * (1.0 + (beta_i - beta_m)))
    near = (d_m < rho) & able.unsqueeze(1) & ~itself
    alpha = base.double() * torch.where(near, factor, 1.0).double().prod(dim=2)
    alpha = torch.where(able_e & ~own_visited, alpha, 0.0)
    total = alpha.sum(dim=-1, keepdim=True)
    return torch.where(total > 0, alpha / torch.where(total > 0, total, 1.0), alpha).to(base.dtype)


def _out_of_range(alpha: torch.Tensor, open_: torch.Tensor) -> torch.Tensor:
    """Rows [B, K, 1] where an open target's alpha is 0 or not finite: the
    product of the teammates' factors left the float range. Each far teammate's factor is
    below 1, and in float32 the product of a hundred of them is below 1e-45 (at 100 robots
    a fifth of the able robots of a generated scenario had an all-zero vector); a hundred
    factors of up to 1 + beta overflow. (A teammate standing on the target makes a true 0:
    the row is summed in logs too, and that target's log is -inf, its alpha 0 again.)"""
    lost = open_ & ((alpha == 0) | ~torch.isfinite(alpha))
    return lost.any(dim=-1, keepdim=True)
