"""Actor and critic networks, two of them (docs/mappo.md says what each sees):

- EntityNet (`entity`): the ego's embedding queries the target entities and the teammate
  entities (scaled dot-product attention, one head each, after Pu et al.'s attention-based
  MAPPO), and the paper's two-layer MLP of 64 hidden units (Section 5) sees [ego, target
  context, teammate context]. Nothing in the shapes depends on the number of robots or
  targets, so one network serves any team; with no teammates the teammate context is zero.
- PaperNet (`paper`): the paper's flat observation at a fixed team size; the ego's
  attributes query its teammates' features (offset and capability, read from the same
  vector) with one scaled dot-product attention head after Pu et al. (linear query, key
  and value), and the two 64-unit layers see [the whole vector, teammate context] (the
  value projection folded into the first layer: the same maps, less work).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from .observations import FlatObservation, Observation, PaperLayout

HIDDEN = 64


class _NarrowInputLinear(torch.autograd.Function):
    """x @ w^T + b whose weight gradient is formed as (x^T g)^T: for a layer of few inputs
    (an entity's 4 to 9 features) over tens of thousands of rows, the BLAS product g^T x
    that autograd's linear asks for runs several times slower on CPU than the same product
    the other way round (docs/mappo.md)."""

    @staticmethod
    def forward(ctx, x, weight, bias):
        ctx.save_for_backward(x, weight)
        return nn.functional.linear(x, weight, bias)

    @staticmethod
    def backward(ctx, grad):
        x, weight = ctx.saved_tensors
        g = grad.reshape(-1, grad.shape[-1])
        grad_x = grad @ weight if ctx.needs_input_grad[0] else None
        grad_w = (x.reshape(-1, x.shape[-1]).t() @ g).t()
        return grad_x, grad_w, g.sum(0)


class NarrowInputLinear(nn.Linear):
    """nn.Linear (the same parameters, so the same checkpoints) with the fast backward above."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return _NarrowInputLinear.apply(x, self.weight, self.bias)


class _FirstLayer(torch.autograd.Function):
    """[x, p] @ w^T + b for an input x that needs no gradient (the observation) beside a
    narrow p that does: the input gradient is formed for p's columns only, and the weight
    gradient as (x^T g)^T, as _NarrowInputLinear's."""

    @staticmethod
    def forward(ctx, x, p, weight, bias):
        inputs = torch.cat([x, p], dim=-1)
        ctx.save_for_backward(inputs, weight)
        ctx.p_columns = p.shape[-1]
        return nn.functional.linear(inputs, weight, bias)

    @staticmethod
    def backward(ctx, grad):
        inputs, weight = ctx.saved_tensors
        grad_x = grad @ weight[:, : -ctx.p_columns] if ctx.needs_input_grad[0] else None
        grad_p = grad @ weight[:, -ctx.p_columns :] if ctx.needs_input_grad[1] else None
        return grad_x, grad_p, (inputs.t() @ grad).t(), grad.sum(0)


class EntityAttention(nn.Module):
    def __init__(self, entity_features: int, hidden: int):
        super().__init__()
        self.encode = nn.Sequential(NarrowInputLinear(entity_features, hidden), nn.ReLU())
        self.query = nn.Linear(hidden, hidden)
        self.key = nn.Linear(hidden, hidden)
        self.scale = 1.0 / math.sqrt(hidden)

    def forward(self, ego: torch.Tensor, entities: torch.Tensor) -> torch.Tensor:
        """ego [R, H], entities [R, K, F] -> context [R, H] (zeros when K = 0)."""
        if entities.shape[1] == 0:
            return torch.zeros_like(ego)
        values = self.encode(entities)  # [R, K, H]
        # q . (W_k v + b_k) with q = W_q e + b_q is e^T (W_q^T W_k) v + ...: fold the two
        # projections into one 64x64 product per row (the same bilinear attention; the
        # product of the weights is formed once per call, and autograd sees through it).
        wq, bq, wk, bk = self.query.weight, self.query.bias, self.key.weight, self.key.bias
        u = ego @ (wq.t() @ wk) + bq @ wk  # [R, H]
        bias = ego @ (wq.t() @ bk) + bq @ bk  # [R]
        # Broadcast products, not einsum or bmm: their backward is slower on CPU.
        scores = ((values * u.unsqueeze(1)).sum(-1) + bias.unsqueeze(-1)) * self.scale
        weights = scores.softmax(dim=-1)
        return (weights.unsqueeze(-1) * values).sum(1)


class EntityNet(nn.Module):
    """ego [R, Fe], targets [R, M, Ft], mates [R, K, Fm] -> [R, out]."""

    def __init__(self, ego_features: int, target_features: int, mate_features: int, out: int, hidden: int = HIDDEN):
        super().__init__()
        self.ego = nn.Sequential(NarrowInputLinear(ego_features, hidden), nn.ReLU())
        self.targets = EntityAttention(target_features, hidden)
        self.mates = EntityAttention(mate_features, hidden)
        self.mlp = nn.Sequential(
            nn.Linear(3 * hidden, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, out)
        )

    def forward(self, obs: Observation) -> torch.Tensor:
        e = self.ego(obs.ego)
        return self.mlp(torch.cat([e, self.targets(e, obs.targets), self.mates(e, obs.mates)], dim=-1))


class PaperNet(nn.Module):
    """x [R, F] (observe_paper's vector, or paper_state's: extras after the actor's part)
    -> [R, out], for the team size of `layout`."""

    def __init__(self, layout: PaperLayout, inputs: int, out: int, hidden: int = HIDDEN):
        super().__init__()
        self.layout = layout
        self.query = nn.Linear(layout.ego.stop - layout.ego.start, hidden)
        self.key = nn.Linear(3, hidden)
        self.value = nn.Linear(3, hidden)
        self.scale = 1.0 / math.sqrt(hidden)
        self.mlp = nn.Sequential(
            nn.Linear(inputs + hidden, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, out)
        )

    def forward(self, obs: FlatObservation) -> torch.Tensor:
        x, lay = obs.x, self.layout
        first = self.mlp[0]
        wx, wc = first.weight[:, : x.shape[-1]], first.weight[:, x.shape[-1] :]
        if not lay.mates:  # no teammates: the context is zero
            return self.mlp[1:](_NarrowInputLinear.apply(x, wx, first.bias))
        mates = torch.cat([x[:, lay.mate_positions].reshape(-1, lay.mates, 2),
                           x[:, lay.mate_capabilities].unsqueeze(-1)], dim=-1)  # [R, N-1, 3]  # fmt: skip
        # The context value(pooled) feeds the first layer straight: two linear maps in a row
        # are one, so the layer sees [x, pooled] (3 columns, not 64) through W_c W_v, W_c b_v.
        pooled = self.pool(x[:, lay.ego], mates)
        weight = torch.cat([wx, wc @ self.value.weight], dim=1)
        bias = first.bias + wc @ self.value.bias
        return self.mlp[1:](_FirstLayer.apply(x, pooled, weight, bias))

    def attend(self, ego: torch.Tensor, mates: torch.Tensor) -> torch.Tensor:
        """The teammate context [R, H]: value(pool(ego, mates))."""
        return self.value(self.pool(ego, mates))

    def pool(self, ego: torch.Tensor, mates: torch.Tensor) -> torch.Tensor:
        """Scaled dot-product attention: sum_k softmax_k(q . key_k / sqrt(H)) value_k with
        q = query(ego), key_k = key(m_k), value_k = value(m_k), all linear, but formed on
        the teammates' 3 features instead of [R, K, H] products (the same numbers, a
        fraction of the work): q . (W_k m + b_k) = m . (W_k^T q) + b_k . q, and the weights
        sum to 1, so sum_k w_k value(m_k) = value(sum_k w_k m_k). Returns sum_k w_k m_k."""
        wq, bq, wk, bk = self.query.weight, self.query.bias, self.key.weight, self.key.bias
        u = ego @ (wk.t() @ wq).t() + wk.t() @ bq  # [R, 3]
        c = ego @ (wq.t() @ bk) + bq @ bk  # [R]
        scores = ((mates * u.unsqueeze(1)).sum(-1) + c.unsqueeze(-1)) * self.scale  # [R, K]
        return (scores.softmax(-1).unsqueeze(-1) * mates).sum(1)


def init_output(layer: nn.Linear, gain: float) -> None:
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)
