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

import contextlib
import math
import threading

import torch
from torch import nn

from .observations import FlatObservation, Observation, PaperLayout

HIDDEN = 64


# oneDNN's fp32 GEMM (in torch's CPU build) where torch has it: on CPUs where torch's default
# BLAS takes a narrower vector path (AVX2 on an AVX-512 AMD CPU) it runs at about twice the rate,
# in the same fp32 arithmetic (docs/mappo.md).
_ONEDNN = torch.ops.mkldnn._linear_pointwise if torch.backends.mkldnn.is_available() else None


# Multiply-adds from which a product goes through oneDNN: below, its call costs more than
# it saves (and it refuses an empty product).
ONEDNN_FROM = 1 << 20
EAGER_FROM = 1 << 23
NARROW = 8  # output columns up to which a smaller product's weight is made dense first
_onednn_compiled = False  # whether compiled graphs may call it (allow_onednn_in_compiled_graphs)
_traced = threading.local()  # .on: this thread is tracing ops for a compiled graph (traced_for_compile)


def compiling() -> bool:
    """Whether the ops run now are being put in a compiled graph: torch.compile's tracing, or
    traced_for_compile's."""
    return torch.compiler.is_compiling() or getattr(_traced, "on", False)


@contextlib.contextmanager
def traced_for_compile():
    """The networks take their compiled paths for the block (the layers' own autograd.Functions
    from ONEDNN_FROM, oneDNN only where compiled graphs may call it): for ops traced here (by
    make_fx) into a graph that is then compiled."""
    _traced.on = True
    try:
        yield
    finally:
        _traced.on = False


def allow_onednn_in_compiled_graphs() -> None:
    """Let graphs compiled from now on call oneDNN's linear as the op it is (an extern
    kernel, as a GEMM): the compiler lowers it only for frozen weights and refuses a
    training graph's. Without this, a compiled gemm is torch's own."""
    global _onednn_compiled
    if _ONEDNN is None or _onednn_compiled:
        return
    try:
        from torch._inductor import lowering, mkldnn_lowerings  # noqa: F401 (this import registers the lowerings replaced)

        extern = lowering.fallback_handler(_ONEDNN.default, add_to_fallback_set=False)
        relu = lowering.lowerings[torch.ops.aten.relu.default]
        sums = {"add": lowering.lowerings[torch.ops.aten.add.Tensor], "sub": lowering.lowerings[torch.ops.aten.sub.Tensor]}

        # The compiler's fusions of a linear with the ReLU or the sum after it are undone: the
        # kernels beside it fuse them faster than oneDNN's post-ops do.
        def linear(x, w, b, attr, scalars, algorithm):
            if attr == "relu":
                return relu(extern(x, w, b, "none", [], ""))
            return extern(x, w, b, attr, scalars, algorithm)

        def linear_and_sum(x, other, w, b, attr):
            return sums[attr](extern(x, w, b, "none", [], ""), other)

        lowering.lowerings[_ONEDNN.default], lowering.lowerings[_ONEDNN.binary] = linear, linear_and_sum
        # its operands as traced (a transposed view stays one, as oneDNN takes it), not copied
        lowering.add_layout_constraint(_ONEDNN.default, lowering.constrain_to_fx_strides)
        _onednn_compiled = True
    except (ImportError, AttributeError, KeyError):
        pass


def _dense(t: torch.Tensor) -> bool:
    return t.is_contiguous() or t.t().is_contiguous()


def gemm(a: torch.Tensor, w: torch.Tensor, bias: torch.Tensor | None = None) -> torch.Tensor:
    """a @ w^T (+ bias) for a [m, k], w [n, k], each dense or the transpose of a dense one
    (oneDNN's fast kernels take no other strides: a column slice is copied first)."""
    if (_ONEDNN is not None and a.dtype == torch.float32 and a.shape[0] * a.shape[1] * w.shape[0] >= ONEDNN_FROM
            and (_onednn_compiled or not compiling())):  # fmt: skip
        a, w = (t if _dense(t) else t.contiguous() for t in (a, w))
        return _ONEDNN(a, w, bias, "none", [], "")
    if w.shape[0] <= NARROW and not w.is_contiguous():
        w = w.contiguous()  # (a few rows: torch's BLAS runs a narrow product of a transposed view slowly)
    return nn.functional.linear(a, w, bias)


def _weight_gradient(x: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
    """g^T x for x [R, k], g [R, n]: the product over the rows with its narrow side as the
    output's rows (for a layer of few inputs, an entity's 4 to 9 features, (x^T g)^T runs
    several times faster than g^T x), that side's rows transposed first (oneDNN copies a
    transposed first operand, slowly; compiled, the transpose is a fused kernel)."""
    if x.shape[-1] < g.shape[-1]:
        return gemm(x.t().contiguous(), g.t()).t()
    return gemm(g.t().contiguous(), x.t())


class _Linear(torch.autograd.Function):
    """x @ w^T + b (x [..., k]) with its three products through gemm (the weight gradient
    as _weight_gradient's)."""

    @staticmethod
    def forward(ctx, x, weight, bias):
        ctx.save_for_backward(x, weight)
        return gemm(x.reshape(-1, x.shape[-1]), weight, bias).reshape(*x.shape[:-1], weight.shape[0])

    @staticmethod
    def backward(ctx, grad):
        x, weight = ctx.saved_tensors
        g, rows = grad.reshape(-1, grad.shape[-1]), x.reshape(-1, x.shape[-1])
        grad_x = gemm(g, weight.t()).reshape(x.shape) if ctx.needs_input_grad[0] else None
        grad_w = _weight_gradient(rows, g)
        return grad_x, grad_w, g.sum(0) if ctx.needs_input_grad[2] else None


def _own_backward(multiply_adds: int) -> bool:
    """Whether a layer of this many multiply-adds takes the autograd.Functions here: from
    ONEDNN_FROM compiled, from EAGER_FROM eager (a Python autograd.Function's own cost)."""
    return multiply_adds >= (ONEDNN_FROM if compiling() else EAGER_FROM)


def linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None = None) -> torch.Tensor:
    """x @ w^T + b: through _Linear where _own_backward, else autograd's own linear."""
    if _own_backward(x.numel() * weight.shape[0]):
        return _Linear.apply(x, weight, bias)
    return nn.functional.linear(x, weight, bias)


class Linear(nn.Linear):
    """nn.Linear (the same parameters, so the same checkpoints) through linear above."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return linear(x, self.weight, self.bias)


class _FirstLayer(torch.autograd.Function):
    """[x, p] @ w^T + b for an input x that needs no gradient (the observation) beside a
    narrow p that does: the input gradient is formed for p's columns only, and the weight
    gradient as _Linear's."""

    @staticmethod
    def forward(ctx, x, p, weight, bias):
        inputs = torch.cat([x, p], dim=-1)
        ctx.save_for_backward(inputs, weight)
        ctx.p_columns = p.shape[-1]
        return gemm(inputs, weight, bias)

    @staticmethod
    def backward(ctx, grad):
        inputs, weight = ctx.saved_tensors
        grad_x = gemm(grad, weight[:, : -ctx.p_columns].t()) if ctx.needs_input_grad[0] else None
        grad_p = gemm(grad, weight[:, -ctx.p_columns :].t()) if ctx.needs_input_grad[1] else None
        return grad_x, grad_p, _weight_gradient(inputs, grad), grad.sum(0)


class EntityAttention(nn.Module):
    def __init__(self, entity_features: int, hidden: int):
        super().__init__()
        self.encode = nn.Sequential(Linear(entity_features, hidden), nn.ReLU())
        self.query = Linear(hidden, hidden)
        self.key = Linear(hidden, hidden)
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
        u = linear(ego, wk.t() @ wq, bq @ wk)  # [R, H]
        bias = ego @ (wq.t() @ bk) + bq @ bk  # [R]
        # Broadcast products, not einsum or bmm: their backward is slower on CPU.
        scores = ((values * u.unsqueeze(1)).sum(-1) + bias.unsqueeze(-1)) * self.scale
        weights = scores.softmax(dim=-1)
        return (weights.unsqueeze(-1) * values).sum(1)


class EntityNet(nn.Module):
    """ego [R, Fe], targets [R, M, Ft], mates [R, K, Fm] -> [R, out]."""

    def __init__(self, ego_features: int, target_features: int, mate_features: int, out: int, hidden: int = HIDDEN):
        super().__init__()
        self.ego = nn.Sequential(Linear(ego_features, hidden), nn.ReLU())
        self.targets = EntityAttention(target_features, hidden)
        self.mates = EntityAttention(mate_features, hidden)
        self.mlp = nn.Sequential(
            Linear(3 * hidden, hidden), nn.ReLU(), Linear(hidden, hidden), nn.ReLU(), Linear(hidden, out)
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
        self.query = Linear(layout.ego.stop - layout.ego.start, hidden)
        self.key = Linear(3, hidden)
        self.value = Linear(3, hidden)
        self.scale = 1.0 / math.sqrt(hidden)
        self.mlp = nn.Sequential(
            Linear(inputs + hidden, hidden), nn.ReLU(), Linear(hidden, hidden), nn.ReLU(), Linear(hidden, out)
        )

    def forward(self, obs: FlatObservation) -> torch.Tensor:
        x, lay = obs.x, self.layout
        first = self.mlp[0]
        wx, wc = first.weight[:, : x.shape[-1]], first.weight[:, x.shape[-1] :]
        if not lay.mates:  # no teammates: the context is zero
            return self.mlp[1:](linear(x, wx, first.bias))
        mates = torch.cat([x[:, lay.mate_positions].reshape(-1, lay.mates, 2),
                           x[:, lay.mate_capabilities].unsqueeze(-1)], dim=-1)  # [R, N-1, 3]  # fmt: skip
        # The context value(pooled) feeds the first layer straight: two linear maps in a row
        # are one, so the layer sees [x, pooled] (3 columns, not 64) through W_c W_v, W_c b_v.
        pooled = self.pool(x[:, lay.ego], mates)
        weight = torch.cat([wx, wc @ self.value.weight], dim=1)
        bias = first.bias + wc @ self.value.bias
        if not _own_backward(x.numel() * weight.shape[0]):
            return self.mlp[1:](nn.functional.linear(torch.cat([x, pooled], dim=-1), weight, bias))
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
        u = linear(ego, wk.t() @ wq, wk.t() @ bq)  # [R, 3]
        c = ego @ (wq.t() @ bk) + bq @ bk  # [R]
        scores = ((mates * u.unsqueeze(1)).sum(-1) + c.unsqueeze(-1)) * self.scale  # [R, K]
        return (scores.softmax(-1).unsqueeze(-1) * mates).sum(1)


def init_output(layer: nn.Linear, gain: float) -> None:
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)
