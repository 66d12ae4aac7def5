"""`afford bench train`: env steps per second of a full PPO iteration (rollout and
update) with the paper's hyperparameters (TrainConfig's defaults: 128 environments,
10 epochs, lr 3e-4, 5 robots x 5 targets), where the time goes, and the bound the
machine puts on it.

Measured in one run, so the ratios mean something on a noisy machine:
- `before`: the recipe before the study (50-step rollouts, 4 minibatches, eager);
- `eager` and `compiled` (torch.compile of the update: both networks and the losses in one
  graph), the update's pieces on two threads of one torch thread each (the default);
  `compiled` is interleaved with its peer of before, the update on two torch threads;
- `one_thread`: one compiled run of one thread (what each of the study's runs is)
  against the same with nn.Linear's own backward in the entity and ego encoders (the
  network before NarrowInputLinear) and against the same with each minibatch's gradient
  taken at once instead of in cache-sized pieces (mappo_train.UPDATE_PIECE_ROWS), their
  iterations interleaved;
- `side_by_side`: what `afford study` does, one one-thread run per core at once (the
  total env steps per second of all of them);
- `mlp_peer`: the same PPO iteration with a plain 2 x 64 MLP actor and critic over the
  flattened observation (the network of BenchMARL's and MAPPO's MPE baselines), eager;
- `paper`: the paper network (`--net paper`: the flat observation, attention over the
  teammates, two 64-unit layers), eager and compiled, and compiled with the update on two
  torch threads (before);
- `alone`: each network's iteration (compiled; eager with --quick) in fresh processes of its
  own (bench/train_alone.py), as `afford train` runs it: this bench's process holds a dozen
  trainers, which slow each other's rows; the bound's share below is of the fastest row;
- `benchmarl` (with `--peer benchmarl`): BenchMARL's MAPPO on VMAS simple_spread, 5 agents,
  2 x 64 MLPs, the same iteration shape (bench/benchmarl_peer.py), and the ratio of our
  paper network's env steps per second to it, the two interleaved (an iteration of ours at
  each of BenchMARL's batches; BenchMARL on torch's default threads, one a core);
- `learning` (with `--learning STEPS`): our network and the MLP peer trained with the
  study's recipe (two threads, evaluated on 100 sampled episodes every 1,920 env steps)
  up to STEPS env steps each, and ours again with 3-step rollouts (SHORT_ROLLOUT, the
  paper's other hyperparameters unchanged): the env steps and training seconds at which
  each first has 4.75 targets and episodes under 100 steps, or None (a cheaper network is
  faster only if it learns as fast);
- `profile`: seconds per part of one iteration (rollout, and per network part of an
  update's forward and backward) and the top operators of an update;
- `bound`: FLOPs per env step of the update (counted by torch's FlopCounterMode) against
  the machine's measured matrix-multiply rate: the env steps per second that a perfect
  implementation of this network and these hyperparameters could not exceed; and its
  products-only floor (bench/matmul_bound.py): the update's own products, each at its
  best rate alone, and nothing else.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time

ALONE_ROUNDS = 2


def add_options(parser) -> None:
    from afford_bringup.argtypes import count

    parser.add_argument("--iterations", type=count, default=4, help="timed PPO iterations per configuration (default 4)")
    parser.add_argument("--variant", default="affordance", help="the variant trained (default affordance)")
    parser.add_argument("--learning", type=count, metavar="STEPS", default=None,
                        help="also train ours and the MLP peer up to STEPS env steps each: when each passes the thresholds")  # fmt: skip
    parser.add_argument("--peer", choices=["benchmarl"], help="also run BenchMARL's MAPPO on VMAS simple_spread in the"
                        " same iteration shape (pip install -r requirements-bench.txt)")  # fmt: skip
    parser.add_argument("--quick", action="store_true", help="a tiny batch, no compile and no side-by-side runs (for tests)")


def _config(args, **extra):
    from policies.mappo_config import TrainConfig

    small = {"envs": 8} if args.quick else {}
    base = {"compile": False, "threads": min(2, os.cpu_count() or 1)}
    return TrainConfig(variant=args.variant, seed=0, **small, **{**base, **extra}).validate()


def _iterations(trainer, iterations: int) -> dict:
    """Median seconds of rollout and update over `iterations` after one warm-up."""
    return _interleaved({"one": trainer}, iterations)["one"]


def _interleaved(trainers: dict, iterations: int) -> dict:
    """_iterations for several trainers, one iteration of each in turn (a peer in the same
    minutes: this machine's speed drifts by tens of percent)."""
    times = {name: ([], []) for name in trainers}
    for trainer in trainers.values():
        trainer.update(trainer.collect())  # warm-up (and compilation)
    for _ in range(iterations):
        for name, trainer in trainers.items():
            start = time.perf_counter()
            batch = trainer.collect()
            middle = time.perf_counter()
            trainer.update(batch)
            times[name][0].append(middle - start)
            times[name][1].append(time.perf_counter() - middle)
    out = {}
    for name, (collect, update) in times.items():
        c, u = sorted(collect)[len(collect) // 2], sorted(update)[len(update) // 2]
        steps = trainers[name].config.envs * trainers[name].config.rollout
        out[name] = {"env_steps_per_s": steps / (c + u), "rollout_s": c, "update_s": u, "env_steps_per_iteration": steps}
    return out


def _alone(args) -> dict:
    """Each network's iteration in a fresh process of its own (bench/train_alone.py), the
    networks in turn, ALONE_ROUNDS processes each: the faster (a stalled core slows one)."""
    from . import train_alone

    rounds = 1 if args.quick else ALONE_ROUNDS
    runs = {"paper": [], "entity": []}
    for _ in range(rounds):
        for net, seen in runs.items():
            seen.append(train_alone.measure(net, args.iterations, variant=args.variant, quick=args.quick))
    return {net: max(seen, key=lambda r: r["env_steps_per_s"]) for net, seen in runs.items()}


def _whole_minibatch(args):
    """A compiled one-thread trainer that takes each minibatch's gradient at once, not in pieces."""
    from policies.mappo_train import Trainer

    trainer = Trainer(_config(args, compile=True, threads=1))
    trainer.piece_rows = trainer.config.envs * trainer.config.rollout * trainer.config.robots
    return trainer


def _on_torch_threads(args, **extra):
    """A trainer as before: one thread runs the update's pieces, each op on two torch threads."""
    from policies.mappo_train import Trainer

    trainer = Trainer(_config(args, threads=1, **extra))
    trainer.torch_threads = 2
    return trainer


def _with_autograd_linear(make):
    """make() with the encoders built from nn.Linear (autograd's own weight gradient)."""
    import torch

    from policies import mappo_net

    fast = mappo_net.Linear
    mappo_net.Linear = torch.nn.Linear
    try:
        return make()
    finally:
        mappo_net.Linear = fast


def _one_run(args_tuple) -> dict:
    from argparse import Namespace

    from afford_bringup.worker_threads import one_torch_thread

    one_torch_thread()

    from policies.mappo_train import Trainer

    args, compiled = args_tuple
    args = Namespace(**args)
    start = time.perf_counter()
    trainer = Trainer(_config(args, compile=compiled, threads=1))
    figures = _iterations(trainer, args.iterations)
    figures["wall_s"] = time.perf_counter() - start
    return figures


def _side_by_side(args, workers: int) -> dict:
    import multiprocessing

    from afford_bringup.worker_threads import one_omp_thread

    context = multiprocessing.get_context("spawn")
    with one_omp_thread(), context.Pool(workers) as pool:
        results = pool.map(_one_run, [(vars(args) | {"func": None}, True)] * workers)
    return {
        "workers": workers,
        "env_steps_per_s": sum(r["env_steps_per_s"] for r in results),
        "per_run_env_steps_per_s": [round(r["env_steps_per_s"], 1) for r in results],
    }


def _mlp_peer(args) -> dict:
    from policies.mappo_train import Trainer

    return _iterations(_with_mlp_networks(Trainer(_config(args))), args.iterations)


# Rollout length of the `learning` row that reaches the thresholds fastest: the paper gives
# 128 environments and 10 epochs but no rollout length, and shorter rollouts update more
# often per env step; 3 was the fastest of a sweep (docs/mappo.md has it).
SHORT_ROLLOUT = 3


def _learning(args, steps: int) -> dict:
    """Train ours (with the study's 15-step rollouts and with SHORT_ROLLOUT-step ones) and
    the MLP peer until both thresholds (4.75 targets, under 100 steps, sampled actions) or
    `steps` env steps. Each is evaluated on the same grid, every study update's worth of
    env steps (1,920), so none passes by being looked at more often."""
    from afford_bringup.study.plan import FULL, THRESHOLDS
    from policies.mappo_train import Trainer

    def passed(row):
        return row["sample_targets"] >= THRESHOLDS["targets"][0] and row["sample_steps"] <= THRESHOLDS["steps"][0]

    recipe = {"eval_episodes": FULL.eval_episodes, "eval_argmax": False}
    if args.quick:
        recipe["eval_episodes"] = 4
    grid = _config(args).envs * FULL.rollout
    compile = not args.quick
    out = {}
    for name, make in (("ours", lambda: Trainer(_config(args, compile=compile, rollout=FULL.rollout, **recipe))),
                       ("ours_short_rollouts", lambda: Trainer(_config(args, compile=compile, rollout=SHORT_ROLLOUT, **recipe))),
                       ("mlp_peer", lambda: _with_mlp_networks(Trainer(_config(args, rollout=FULL.rollout, **recipe))))):  # fmt: skip
        trainer, updates, row, next_look = make(), [], None, grid
        while trainer.env_steps < steps:
            start = time.perf_counter()
            trainer.update(trainer.collect())
            updates.append(time.perf_counter() - start)
            if trainer.env_steps < next_look:
                continue
            next_look += grid
            row = trainer.evaluate()
            if passed(row):
                break
        out[name] = {
            "rollout": trainer.config.rollout,
            "passed_at_env_steps": row["env_steps"] if row and passed(row) else None,
            "train_s": round(sum(updates), 1),
            # the first one compiles the update (from torch's on-disk cache after a first run)
            "first_update_s": round(updates[0], 2),
            "updates": len(updates),
            "env_steps": trainer.env_steps,
            "last": {k: row[k] for k in ("sample_targets", "sample_steps")} if row else None,
        }
    return out


def _with_mlp_networks(trainer):
    """The trainer with 2 x 64 MLPs over the flattened observation as actor and critic."""
    import torch

    from policies.mappo_net import init_output

    batch = trainer.collect()

    def width(o):
        return o.ego.shape[-1] + o.targets[0].numel() + o.mates[0].numel()

    class Flat(torch.nn.Module):
        """A plain 2 x 64 MLP (tanh, as MAPPO's) over the flattened entities."""

        def __init__(self, inputs, out):
            super().__init__()
            nn = torch.nn
            self.mlp = nn.Sequential(nn.Linear(inputs, 64), nn.Tanh(), nn.Linear(64, 64), nn.Tanh(), nn.Linear(64, out))

        def forward(self, o):
            return self.mlp(torch.cat([o.ego, o.targets.flatten(1), o.mates.flatten(1)], dim=-1))

    trainer.actor = Flat(width(batch.obs), 5)
    trainer.critic = Flat(width(batch.state), 1)
    init_output(trainer.actor.mlp[-1], 0.01)  # as the trainer's own networks
    init_output(trainer.critic.mlp[-1], 1.0)
    params = list(trainer.actor.parameters()) + list(trainer.critic.parameters())
    trainer.optimizer = torch.optim.Adam(params, lr=trainer.config.lr, eps=1e-5)
    trainer.env_steps = 0  # the batch above was a look at the shapes
    return trainer


def _profile(args) -> dict:
    import torch
    from torch.profiler import ProfilerActivity, profile
    from torch.utils.flop_counter import FlopCounterMode

    from policies.mappo_train import Trainer

    from . import matmul_bound

    trainer = Trainer(_config(args, threads=1))  # (the profiler sees the calling thread's ops only)
    batch = trainer.collect()
    a, c = trainer.actor, trainer.critic

    def fwd_bwd(net, obs):
        net(obs).sum().backward()

    ego = a.ego(batch.obs.ego).detach().requires_grad_()
    mlp_in = torch.randn(batch.actions.numel(), 3 * trainer.config.hidden, requires_grad=True)
    # Each whole and its parts timed in turn, repeat after repeat (the machine's speed drifts:
    # parts timed minutes apart from their whole could add up to more than it).
    parts = _timed_in_turn({
        "actor forward+backward": lambda: fwd_bwd(a, batch.obs),
        "critic forward+backward": lambda: fwd_bwd(c, batch.state),
        "actor target attention": lambda: a.targets(ego, batch.obs.targets).sum().backward(),
        "actor teammate attention": lambda: a.mates(ego, batch.obs.mates).sum().backward(),
        "actor MLP (two 64-unit layers)": lambda: a.mlp(mlp_in).sum().backward(),
    })  # fmt: skip
    inner = sum(v for k, v in parts.items() if k.startswith("actor ") and "forward" not in k)
    parts["actor rest (ego encoder, concatenation, heads)"] = parts["actor forward+backward"] - inner
    rows = batch.actions.numel()
    matmul_bound.count_onednn_flops()
    with FlopCounterMode(display=False) as counter:
        fwd_bwd(a, batch.obs)
        fwd_bwd(c, batch.state)
    flops_per_sample = counter.get_total_flops() / rows
    products = matmul_bound.products_of(lambda: trainer.update(batch))
    prof = profile(activities=[ProfilerActivity.CPU])
    with _no_stderr():  # kineto prints a `USDT: ... profiler_start` line at start and stop
        prof.start()
    trainer.update(batch)
    with _no_stderr():
        prof.stop()
    ops = sorted(prof.key_averages(), key=lambda e: -e.self_cpu_time_total)[:8]
    top = [{"op": e.key, "self_s": round(e.self_cpu_time_total / 1e6, 3), "calls": e.count} for e in ops]
    return {"per_minibatch_s": {k: round(v, 4) for k, v in parts.items()}, "rows_per_minibatch": rows,
            "flops_per_sample_pass": flops_per_sample, "top_update_ops": top, "update_products": products,
            "iterations": {net: _iteration_profile(args, net) for net in ("entity", "paper")}}  # fmt: skip


def _iteration_profile(args, net: str) -> dict:
    """One compiled one-thread iteration of `net` under torch.profiler (after two warm-ups):
    the rollout's and the update's seconds and the update's matrix products (mm, addmm, bmm)."""
    from policies import mappo_train

    # with Python's wrapper around the compiled graphs: in C++ their matrix products are not seen
    options, mappo_train._COMPILE_OPTIONS = mappo_train._COMPILE_OPTIONS, {}
    try:
        trainer = mappo_train.Trainer(_config(args, net=net, compile=not args.quick, threads=1))
        return _profiled_iteration(trainer)
    finally:
        mappo_train._COMPILE_OPTIONS = options


def _profiled_iteration(trainer) -> dict:
    from torch.profiler import ProfilerActivity, profile

    for _ in range(2):
        trainer.update(trainer.collect())
    start = time.perf_counter()
    batch = trainer.collect()
    seconds = {"rollout_s": time.perf_counter() - start}
    prof = profile(activities=[ProfilerActivity.CPU])
    with _no_stderr():
        prof.start()
    start = time.perf_counter()
    trainer.update(batch)
    seconds["update_s"] = time.perf_counter() - start
    with _no_stderr():
        prof.stop()
    products = ("aten::mm", "aten::addmm", "aten::bmm", "mkldnn::_linear_pointwise")
    matmul = sum(e.self_cpu_time_total for e in prof.key_averages() if e.key in products)
    return {**seconds, "update_matmul_s": matmul / 1e6}


@contextlib.contextmanager
def _no_stderr():
    """File descriptor 2 to /dev/null for the block (C++ code writes there, not to sys.stderr)."""
    sys.stderr.flush()
    saved, null = os.dup(2), os.open(os.devnull, os.O_WRONLY)
    os.dup2(null, 2)
    try:
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(null)


def _timed_in_turn(fns: dict, repeat: int = 7) -> dict:
    """Median seconds of each function, one call of each in turn per repeat, after a warm-up."""
    times = {k: [] for k in fns}
    for fn in fns.values():
        fn()
    for _ in range(repeat):
        for k, fn in fns.items():
            start = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - start)
    return {k: sorted(v)[repeat // 2] for k, v in times.items()}


def run(args) -> dict:
    import torch

    from policies.mappo_train import Trainer

    cores = min(2, os.cpu_count() or 1)
    torch.set_num_threads(cores)
    # Its compiled peers (piece and whole-minibatch shapes, nn.Linear's encoders, one and two
    # threads) are more graphs of EntityNet.forward than dynamo's default 8: past that the
    # later ones would run eager and be timed as if compiled.
    torch._dynamo.config.recompile_limit = max(torch._dynamo.config.recompile_limit, 64)
    config = _config(args)
    out = {"config": {k: getattr(config, k) for k in ("variant", "envs", "rollout", "epochs", "minibatches", "lr", "robots", "targets")}}
    out["before"] = _iterations(Trainer(_config(args, rollout=50, minibatches=4)), args.iterations)
    print(f"before      {out['before']['env_steps_per_s']:>8.0f} env steps/s  (50-step rollouts, 4 minibatches, eager)")
    out["eager"] = _iterations(Trainer(config), args.iterations)
    print(f"eager       {out['eager']['env_steps_per_s']:>8.0f} env steps/s  (rollout {out['eager']['rollout_s']:.2f} s,"
          f" update {out['eager']['update_s']:.2f} s per {out['eager']['env_steps_per_iteration']} env steps)")  # fmt: skip
    if not args.quick:
        compiled = _interleaved({"ours": Trainer(_config(args, compile=True)),
                                 "torch_threads": _on_torch_threads(args, compile=True)}, args.iterations)  # fmt: skip
        out["compiled"], out["compiled_on_torch_threads"] = compiled["ours"], compiled["torch_threads"]
        print(f"compiled    {out['compiled']['env_steps_per_s']:>8.0f} env steps/s  (the update on two torch threads as"
              f" before, interleaved: {compiled['torch_threads']['env_steps_per_s']:.0f})")  # fmt: skip
        out["one_thread"] = _interleaved(
            {"ours": Trainer(_config(args, compile=True, threads=1)),
             "nn_linear": _with_autograd_linear(lambda: Trainer(_config(args, compile=True, threads=1))),
             "whole_minibatch": _whole_minibatch(args)},
            args.iterations + 2,
        )  # fmt: skip
        ours, peer, whole = (out["one_thread"][k] for k in ("ours", "nn_linear", "whole_minibatch"))
        print(f"one thread  {ours['env_steps_per_s']:>8.0f} env steps/s  (update {ours['update_s']:.2f} s; with nn.Linear's"
              f" backward in the encoders {peer['env_steps_per_s']:.0f}, update {peer['update_s']:.2f} s; each minibatch's"
              f" gradient at once {whole['env_steps_per_s']:.0f}, update {whole['update_s']:.2f} s; interleaved)")  # fmt: skip
        workers = os.cpu_count() or 1
        out["side_by_side"] = _side_by_side(args, workers)
        print(f"side by side {out['side_by_side']['env_steps_per_s']:>7.0f} env steps/s ({workers} one-thread compiled runs)")
    out["mlp_peer"] = _mlp_peer(args)
    print(f"MLP peer    {out['mlp_peer']['env_steps_per_s']:>8.0f} env steps/s  (2 x 64 MLPs, same PPO iteration, eager)")
    paper = {"eager": Trainer(_config(args, net="paper"))}
    if not args.quick:
        paper["compiled"] = Trainer(_config(args, net="paper", compile=True))
        paper["compiled on two torch threads"] = _on_torch_threads(args, net="paper", compile=True)
    out["paper"] = _interleaved(paper, args.iterations)
    print("paper net   " + ", ".join(f"{r['env_steps_per_s']:.0f} env steps/s {k}" for k, r in out["paper"].items())
          + "  (--net paper: the flat observation, attention over teammates, two 64-unit layers)")  # fmt: skip
    out["alone"] = _alone(args)
    print("alone       " + ", ".join(f"{net} net {r['env_steps_per_s']:.0f} env steps/s" for net, r in out["alone"].items())
          + f"  ({'eager' if args.quick else 'compiled'}, each network in fresh processes of its own, as `afford train`"
          " runs it)")  # fmt: skip
    if args.peer == "benchmarl":
        from . import benchmarl_peer

        missing = benchmarl_peer.available()
        if missing:
            out["benchmarl"] = {"skipped": missing}
            print(f"BenchMARL   skipped: {missing}")
        else:
            # The ratio from the two interleaved, an iteration of ours at each of BenchMARL's
            # batches: a drift of the machine's speed then slows both alike.
            _, best = max((out["paper"][k]["env_steps_per_s"], k) for k in ("eager", "compiled") if k in out["paper"])
            ours = paper[best]
            times = []

            def one_of_ours():
                start = time.perf_counter()
                ours.update(ours.collect())
                times.append(time.perf_counter() - start)

            out["benchmarl"] = benchmarl_peer.run(config.envs, config.rollout, config.epochs, config.minibatches, config.lr,
                                                  args.iterations, threads=cores, between=one_of_ours)  # fmt: skip
            beside = config.envs * config.rollout / sorted(times)[len(times) // 2]
            out["benchmarl"].update(threads=cores, paper=best, paper_env_steps_per_s=beside,
                                    paper_over_benchmarl=beside / out["benchmarl"]["env_steps_per_s"])  # fmt: skip
            print(f"BenchMARL   {out['benchmarl']['env_steps_per_s']:>8.0f} env steps/s  (MAPPO, VMAS simple_spread, 5 agents,"
                  f" 2 x 64 MLPs, {config.envs} envs x {config.rollout} steps, {config.epochs} epochs, {config.minibatches}"
                  f" minibatch(es), {cores} torch threads); the paper net {best}, an iteration of it at each of BenchMARL's"
                  f" batches, {beside:.0f}: {out['benchmarl']['paper_over_benchmarl']:.2f}x it (goal 2x)")  # fmt: skip
    if args.learning:
        out["learning"] = _learning(args, args.learning)
        for name, r in out["learning"].items():
            at = f"at {r['passed_at_env_steps']:,} env steps" if r["passed_at_env_steps"] else f"not within {r['env_steps']:,} env steps"
            print(f"learning {name:<19} ({r['rollout']}-step rollouts) 4.75 targets and < 100 steps {at},"
                  f" {r['train_s']} s of training, {r['first_update_s']} s of it the first update (last: {r['last']})")  # fmt: skip
    out["profile"] = _profile(args)
    per = out["profile"]["per_minibatch_s"]
    print(f"where an eager update's time goes, per minibatch of {out['profile']['rows_per_minibatch']} samples:")
    for part in ("actor forward+backward", "critic forward+backward"):
        print(f"  {part:<48} {per[part] * 1000:>7.1f} ms")
    print("  the actor's forward+backward in parts:")
    rest = "actor rest (ego encoder, concatenation, heads)"
    for part, seconds in per.items():
        if part.startswith("actor ") and "forward" not in part and part != rest:
            print(f"    {part.removeprefix('actor '):<46} {seconds * 1000:>7.1f} ms")
    if per[rest] * 1000 >= 0.05:
        print(f"    {rest.removeprefix('actor '):<46} {per[rest] * 1000:>7.1f} ms")
    else:
        # At small batches a backward's fixed cost is most of a part's time, and the whole pays it once.
        print(f"    {rest.removeprefix('actor '):<46} no more than the parts' own overhead"
              " (each part is timed with a backward of its own)")  # fmt: skip
    for op in out["profile"]["top_update_ops"]:
        print(f"  {op['op']:<34} {op['self_s']:>7.3f} s self in one update ({op['calls']} calls)")
    for net, r in out["profile"]["iterations"].items():
        print(f"one {'eager' if args.quick else 'compiled'} one-thread iteration of the {net} network: rollout {r['rollout_s'] * 1000:.0f} ms, update"
              f" {r['update_s'] * 1000:.0f} ms, of which matrix products {r['update_matmul_s'] * 1000:.0f} ms"
              " (torch.profiler, self time of mm/addmm/bmm and oneDNN's linear)")  # fmt: skip
    from . import matmul_bound

    rates, measured = matmul_bound.gemm_rates(out["profile"]["rows_per_minibatch"], cores)
    gflops = max(rates.values())
    per_env_step = out["profile"]["flops_per_sample_pass"] * config.epochs * config.robots
    out["bound"] = {
        "matmul_gflops": gflops,
        "matmul_gflops_by_library": rates,
        "matmul_gflops_measured": measured,
        "update_flops_per_env_step": per_env_step,
        "env_steps_per_s_at_matmul_peak": gflops * 1e9 / per_env_step,
    }
    said = ", ".join(f"{k.replace('_', ' ')} {v:.0f} (one product on {cores} threads {m['on_cores']:.0f}, one thread"
                     f" {m['one_core']:.0f})" for (k, v), m in zip(rates.items(), measured.values()))  # fmt: skip
    print(f"bound: {per_env_step / 1e6:.1f} MFLOP of update per env step ({config.epochs} epochs x {config.robots} robots);"
          f" at this machine's best matrix-multiply rate ({said} GFLOP/s) no implementation of this network passes"
          f" {out['bound']['env_steps_per_s_at_matmul_peak']:.0f} env steps/s")  # fmt: skip
    floor = matmul_bound.products_floor(out["profile"].pop("update_products"), cores)
    floor["env_steps_per_s"] = config.envs * config.rollout / floor["seconds"]
    floor["share_of_bound"] = floor["env_steps_per_s"] / out["bound"]["env_steps_per_s_at_matmul_peak"]
    out["bound"]["products_floor"] = floor
    in_update = out["profile"]["iterations"]["entity"]["update_matmul_s"]
    print(f"products-only floor: the update's {floor['products']} matrix products ({floor['shapes']} shapes), each alone at its"
          f" best one-thread rate (operands in cache, either orientation, either library), split perfectly over"
          f" {floor['cores']} cores: {floor['env_steps_per_s']:.0f} env steps/s, {100 * floor['share_of_bound']:.0f}% of the"
          f" bound; in the one-thread update above they take {in_update * 1000:.0f} ms, alone {floor['one_thread_s'] * 1000:.0f} ms")  # fmt: skip
    fastest = max([(out[k]["env_steps_per_s"], k) for k in ("eager", "compiled") if k in out]
                  + [(out["alone"]["entity"]["env_steps_per_s"], "alone in its process")])  # fmt: skip
    out["bound"]["entity_share"] = fastest[0] / out["bound"]["env_steps_per_s_at_matmul_peak"]
    floor["entity_share"] = fastest[0] / floor["env_steps_per_s"]
    print(f"the entity network's iteration ({fastest[1]}) is {100 * out['bound']['entity_share']:.0f}% of that bound (goal 60%),"
          f" {100 * floor['entity_share']:.0f}% of the products-only floor")  # fmt: skip
    return out
