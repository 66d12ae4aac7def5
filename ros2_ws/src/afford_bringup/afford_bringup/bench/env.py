"""`afford bench env`: environment steps per second of the batched world (5 robots,
5 targets, affordance observations included) beside VMAS simple_spread (5 agents) and
PettingZoo mpe2 simple_spread_v3 (N=5), measured in the same run.

An environment step is one step of one environment (all its robots acting). Each system
gets random discrete actions; batched systems are timed over a range of batch sizes and
report their best. `afford` is the compiled world (torch.compile), `afford_eager` the
same code without compilation. The peers are benchmark-only dependencies (`make bench-env` installs
requirements-bench.txt); a peer that is not installed is reported as missing.
"""

from __future__ import annotations

import time

BATCHES = (64, 256, 1024, 4096)


def add_options(parser) -> None:
    from afford_bringup.argtypes import positive

    parser.add_argument("--seconds", type=positive, default=2.0, help="seconds timed per system and batch size (default 2)")


def run(args) -> dict:
    return bench_env(seconds=args.seconds)


def _timed(step, count_per_call: int, seconds: float) -> float:
    step()  # warm-up
    calls, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        step()
        calls += 1
    return calls * count_per_call / (time.perf_counter() - start)


def _observe_and_step(world, actions):
    from policies.observations import observe

    obs = observe(world.view(), "affordance")
    return obs, world.step(actions).done


def bench_afford(envs: int, seconds: float, compiled: bool = True) -> float:
    """The world's own step and observation builder; `compiled` runs them through
    torch.compile (inductor fuses the [B, N, N, M] affordance arithmetic into a few C++
    loops; the first call compiles, which the warm-up absorbs)."""
    import torch

    from policies.mappo_config import TrainConfig
    from policies.mappo_train import TrainingWorlds

    config = TrainConfig(envs=envs, robots=5, targets=5)
    gen = torch.Generator().manual_seed(0)
    worlds = TrainingWorlds(config, gen)
    fn = torch.compile(_observe_and_step, dynamic=False) if compiled else _observe_and_step

    def step():
        actions = torch.randint(0, 5, (envs, 5), generator=gen)
        _, done = fn(worlds.world, actions)
        worlds.refill(done)

    return _timed(step, envs, seconds)


def bench_afford_eager(envs: int, seconds: float) -> float:
    return bench_afford(envs, seconds, compiled=False)


def bench_vmas(envs: int, seconds: float) -> float:
    import torch
    import vmas

    env = vmas.make_env("simple_spread", num_envs=envs, device="cpu", continuous_actions=False, n_agents=5, seed=0)
    env.reset()

    def step():
        env.step([torch.randint(0, 5, (envs,)) for _ in range(5)])

    return _timed(step, envs, seconds)


def bench_mpe2(seconds: float) -> float:
    import torch
    from mpe2 import simple_spread_v3

    env = simple_spread_v3.parallel_env(N=5, max_cycles=25, continuous_actions=False)
    env.reset(seed=0)
    rng = torch.Generator().manual_seed(0)

    def step():
        if not env.agents:
            env.reset()
        env.step({a: int(torch.randint(0, 5, (1,), generator=rng)) for a in env.agents})

    return _timed(step, 1, seconds)


def bench_env(seconds: float = 2.0, batches: tuple[int, ...] = BATCHES) -> dict:
    results: dict[str, float | None] = {}
    detail: dict[str, dict] = {}
    print(f"{'system':>8} {'batch':>6} {'env steps/s':>12}")
    for name, fn in (("afford", bench_afford), ("afford_eager", bench_afford_eager), ("vmas", bench_vmas)):
        detail[name] = {}
        try:
            for b in batches:
                detail[name][b] = fn(b, seconds)
                print(f"{name:>8} {b:>6} {detail[name][b]:>12.0f}", flush=True)
            results[name] = max(detail[name].values())
        except ImportError:
            print(f"{name:>8}: not installed (make bench-env installs it)")
            results[name] = None
    try:
        results["mpe2"] = bench_mpe2(seconds)
        print(f"{'mpe2':>8} {1:>6} {results['mpe2']:>12.0f}")
    except ImportError:
        print("    mpe2: not installed (make bench-env installs it)")
        results["mpe2"] = None
    a, v, m = results["afford"], results["vmas"], results["mpe2"]
    if a and v:
        print(f"afford / vmas (best batch each): {a / v:.2f}x")
    if a and m:
        print(f"afford / mpe2: {a / m:.0f}x")
    return {"env_steps_per_s": results, "by_batch": {k: {str(b): s for b, s in d.items()} for k, d in detail.items()}}
