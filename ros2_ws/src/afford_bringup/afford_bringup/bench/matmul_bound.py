"""The matrix-multiply side of `afford bench train`: the machine's best fp32 GEMM rate (the
bound's), FLOP counting of oneDNN's linear, and the products-only floor.

The bound takes every FLOP of the update at one rate, that of the network's widest layer
[rows, 192] @ [192, 64]. The floor asks what that rate means for this update: it records
the update's own products (every shape, as many times as one update runs it), times each
alone, its operands already in cache, at its best rate in either orientation (A @ B or
(B^T @ A^T)^T) through the faster of torch's default BLAS and oneDNN, and adds them up as
if split perfectly over the cores. An implementation that computes these products and
nothing else (no rollout, no elementwise work, no autograd) could not pass it.
"""

from __future__ import annotations

import math
import time
from collections import Counter


def _onednn():
    import torch

    from policies import mappo_net

    return mappo_net._ONEDNN if torch.backends.mkldnn.is_available() else None


def _best_rate(products: dict, flops: int, rounds: int = 5, repeat: int = 30) -> tuple[float, str]:
    """(GFLOP/s, name) of the fastest of `products` (callables of `flops` FLOPs each): the
    best round of each, since a rate here is a peak (a round that another process shares a
    core with runs at a fraction of it)."""
    best, name = 0.0, ""
    for key, product in products.items():
        for _ in range(3):
            product()
        for _ in range(rounds):
            start = time.perf_counter()
            for _ in range(repeat):
                product()
            rate = flops * repeat / (time.perf_counter() - start) / 1e9
            if rate > best:
                best, name = rate, key
    return best, name


def gemm_rates(rows: int, cores: int) -> tuple[dict, dict]:
    """{library: rate} of [rows, 192] @ [192, 64] on `cores` cores, through torch's default
    BLAS and through oneDNN (the networks' gemm; absent where torch has no oneDNN): the
    better of one product on `cores` torch threads and `cores` times its one-thread rate
    (the trainer runs a product per core; and one busy core stalls a product split over
    both, which must not lower a bound). Also {library: {"on_cores": .., "one_core": ..}}."""
    import torch

    x, w = torch.randn(rows, 192), torch.randn(192, 64)
    products = {"default_blas": lambda: x @ w}
    onednn = _onednn()
    if onednn is not None:
        wt = w.t().contiguous()
        products["onednn"] = lambda: onednn(x, wt, None, "none", [], "")
    threads, measured = torch.get_num_threads(), {}
    try:
        for name, product in products.items():
            measured[name] = {}
            for mode, n in (("on_cores", cores), ("one_core", 1)):
                torch.set_num_threads(n)
                measured[name][mode] = _best_rate({name: product}, 2 * rows * 192 * 64)[0]
    finally:
        torch.set_num_threads(threads)
    return {name: max(m["on_cores"], cores * m["one_core"]) for name, m in measured.items()}, measured


def count_onednn_flops() -> None:
    """FlopCounterMode counts oneDNN's linear (the networks' gemm) as the GEMM it is."""
    import torch
    from torch.utils import flop_counter

    op = getattr(torch.ops.mkldnn, "_linear_pointwise", None)
    if op is None or op.default in flop_counter.flop_registry:
        return

    @flop_counter.register_flop_formula(op)
    def _flops(a_shape, w_shape, *args, **kwargs) -> int:
        return 2 * math.prod(a_shape[:-1]) * a_shape[-1] * w_shape[0]


def products_of(work) -> Counter:
    """{(m, k, n): count} of the matrix products [m, k] @ [k, n] that work() runs, forward
    and backward (on its own thread: the recording sees that thread's ops; for an update, a
    one-thread trainer's)."""
    import torch
    from torch.utils._python_dispatch import TorchDispatchMode

    aten = torch.ops.aten
    shapes = {
        aten.mm.default: lambda a: (a[0].shape[0], a[0].shape[1], a[1].shape[1]),
        aten.addmm.default: lambda a: (a[1].shape[0], a[1].shape[1], a[2].shape[1]),
        aten.bmm.default: lambda a: (a[0].shape[0] * a[0].shape[1], a[0].shape[2], a[1].shape[2]),
    }
    onednn = _onednn()
    if onednn is not None:
        shapes[onednn.default] = lambda a: (math.prod(a[0].shape[:-1]), a[0].shape[-1], a[1].shape[0])
    seen = Counter()

    class Record(TorchDispatchMode):
        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            if func in shapes:
                seen[shapes[func](args)] += 1
            return func(*args, **(kwargs or {}))

    with Record():
        work()
    return seen


def _product_rate(m: int, k: int, n: int) -> float:
    """GFLOP/s of [m, k] @ [k, n] alone, on one thread, operands in cache: the best of both
    orientations and both libraries."""
    import torch

    a, b = torch.randn(m, k), torch.randn(k, n)
    at, bt = a.t().contiguous(), b.t().contiguous()
    products = {"a@b": lambda: a @ b, "(bt@at)t": lambda: bt @ at}
    onednn = _onednn()
    if onednn is not None:  # x @ w^T for w [n, k] dense or the transpose of a dense one
        for name, x, w in (("a@b", a, bt), ("a@b", a, b.t()), ("(bt@at)t", bt, a), ("(bt@at)t", bt, at.t())):
            try:
                onednn(x, w, None, "none", [], "")
            except RuntimeError:  # a layout it refuses
                continue
            products[f"onednn {name} {tuple(w.stride())}"] = lambda x=x, w=w: onednn(x, w, None, "none", [], "")
    flops = 2 * m * k * n
    return _best_rate(products, flops, repeat=max(3, min(1000, int(1e8 // max(flops, 1)))))[0]


def products_floor(products: Counter, cores: int) -> dict:
    """The seconds of `products` ({(m, k, n): count}) each at its best one-thread rate, on
    one thread and split perfectly over `cores`."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        one_thread = sum(count * 2 * m * k * n / (_product_rate(m, k, n) * 1e9) for (m, k, n), count in products.items() if m * k * n)
    finally:
        torch.set_num_threads(threads)
    return {
        "products": sum(products.values()),
        "shapes": len(products),
        "flops": sum(count * 2 * m * k * n for (m, k, n), count in products.items()),
        "one_thread_s": one_thread,
        "cores": cores,
        "seconds": one_thread / cores,
    }
