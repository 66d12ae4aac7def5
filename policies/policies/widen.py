"""A wider entity network computing the same function (Net2Net's function-preserving
widening: Chen, Goodfellow and Shlens 2016), so that distillation can give an actor more
units without losing what it already plays.

Each hidden layer gets new units with freshly drawn incoming weights; every weight from a
new unit into an old one, and into the attention's query, starts at zero, so the old units,
the attention scores and the outputs are unchanged, while the gradients reach every new
weight. The attention's 1/sqrt(hidden) scale is made up for in the query.
"""

from __future__ import annotations

import torch

from .mappo_net import EntityAttention, EntityNet


def _grow(old: torch.Tensor, fresh: torch.Tensor, rows_new: str, cols_new: str) -> torch.Tensor:
    """`fresh` (the wide layer's own initial weights) with `old` in its top-left block; the
    new rows and columns kept fresh or zeroed ("fresh" / "zero")."""
    out = fresh.clone()
    r, *c = old.shape
    if rows_new == "zero":
        out[r:] = 0
    if c and cols_new == "zero":
        out[:, c[0] :] = 0
    if c:
        out[:r, : c[0]] = old
    else:
        out[:r] = old
    return out


def _linear(old: torch.nn.Linear, wide: torch.nn.Linear, rows_new: str = "fresh", cols_new: str = "zero", scale: float = 1.0) -> None:
    with torch.no_grad():
        wide.weight.copy_(_grow(old.weight * scale, wide.weight, rows_new, cols_new))
        wide.bias.copy_(_grow(old.bias * scale, wide.bias, rows_new, cols_new))


def _attention(old: EntityAttention, wide: EntityAttention) -> None:
    _linear(old.encode[0], wide.encode[0])
    _linear(old.query, wide.query, rows_new="zero", scale=old.scale / wide.scale)
    _linear(old.key, wide.key)


def widen(old: EntityNet, hidden: int, seed: int = 0) -> EntityNet:
    """An EntityNet of `hidden` units (at least old's) whose outputs equal `old`'s."""
    width = old.mlp[2].in_features
    if hidden < width:
        raise ValueError(f"widen: {hidden} units, fewer than the network's {width}")
    ego, target, mate = old.ego[0].in_features, old.targets.encode[0].in_features, old.mates.encode[0].in_features
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        wide = EntityNet(ego, target, mate, old.mlp[4].out_features, hidden)
    _linear(old.ego[0], wide.ego[0])
    _attention(old.targets, wide.targets)
    _attention(old.mates, wide.mates)
    # the first layer reads [ego, targets, mates]: each block's old columns go to its place
    first, wfirst = old.mlp[0], wide.mlp[0]
    with torch.no_grad():
        weight = wfirst.weight.clone()
        weight[:width] = 0
        for block in range(3):
            weight[:width, block * hidden : block * hidden + width] = first.weight[:, block * width : (block + 1) * width]
        wfirst.weight.copy_(weight)
        wfirst.bias.copy_(_grow(first.bias, wfirst.bias, "fresh", "zero"))
    _linear(old.mlp[2], wide.mlp[2])
    with torch.no_grad():  # the output layer: no new outputs, zero weights from the new units
        wide.mlp[4].weight.copy_(_grow(old.mlp[4].weight, wide.mlp[4].weight, "fresh", "zero"))
        wide.mlp[4].bias.copy_(old.mlp[4].bias)
    return wide


def widen_adam(state: dict, old_params: list, new_params: list) -> dict:
    """Adam's state for the widened parameters: each moment in its old block, zeros around."""
    out = {"param_groups": state["param_groups"], "state": {}}
    for i, (old, new) in enumerate(zip(old_params, new_params, strict=True)):
        if i not in state["state"]:
            continue
        s = dict(state["state"][i])
        for key in ("exp_avg", "exp_avg_sq"):
            grown = torch.zeros_like(new)
            grown[tuple(slice(0, n) for n in old.shape)] = s[key]
            s[key] = grown
        out["state"][i] = s
    return out
