"""`afford bench scale`: how a team's costs grow with its size, and where real time ends.

For each team size (targets twice the robots), policy and mode (`single-process`: every
node composed in one process; `processes`: one process per node; `hosts`: the team split
over --hosts simulated hosts, `afford team --hosts`, each host's robots in one container) it runs one lockstep episode (ticks per
second) and one realtime episode at --rate-hz (missed deadlines, decision latency,
achieved rate, messages and CPU per tick, memory, start-up); the realtime one first, so
that a size whose episode does not finish still has its memory in the row. CPU and memory are sampled
from /proc over the launcher and every process it started (process_sampler); CPU per
tick is taken over the realtime episode's window only (start-up excluded), memory is
the peak PSS summed over the processes. Before each row it times a fixed piece of work,
Algorithm 1 for a container's 25 egos of a 100-robot team on one thread (`machine_ms`):
this machine's speed drifts by half between sittings, and a row is comparable with
another sitting's at a like value only.
"""

from __future__ import annotations

import time

MODES = ("single-process", "processes", "hosts")
LEGEND = """columns: lock t/s = lockstep ticks per second; then the realtime episode at --rate-hz: rt Hz = ticks a second
  reached, missed = robot-ticks without a command by the tick's end, p50/p99 ms = decision latency (a tick published
  to a robot's command for it received), msg/tick = DDS deliveries a tick, cpu s/t = CPU seconds a tick over every
  process, PSS MB = peak memory of them all (proportional set size), start s = launch to tick 0; mach ms = this
  machine's speed before the row (ms of Algorithm 1 for 25 egos of a 100-robot team on one thread; lower is faster)"""
PSS_PER_PROCESS_MB = 160  # a robot node process (rclpy + torch), for the "memory allows" check


def add_options(parser) -> None:
    from afford_bringup.argtypes import count, positive

    parser.add_argument("--robots", type=count, nargs="+", default=[5, 15, 30, 50, 100], help="team sizes (default 5 15 30 50 100)")
    parser.add_argument("--modes", nargs="+", choices=MODES, default=["single-process", "processes"], help="default single-process processes")
    parser.add_argument(
        "--policies", nargs="+", choices=("affordance", "mappo"), default=["affordance", "mappo"],
        help="the robots' policy: the affordance heuristic, the shipped affordance MAPPO actor (default both)",
    )  # fmt: skip
    parser.add_argument("--steps", type=count, default=60, help="max ticks of each episode (default 60)")
    parser.add_argument("--rate-hz", type=positive, default=10.0, help="realtime rate (default 10)")
    parser.add_argument("--hosts", type=count, default=4, help="simulated hosts of the hosts mode (default 4)")
    parser.add_argument(
        "--checkpoint", default="policies/checkpoints/affordance_mappo.pt", help="the mappo robots' actor (default: the shipped one)"
    )
    parser.add_argument(
        "--discovery", choices=("auto", "multicast", "server"), default="auto",
        help="DDS discovery of the processes and hosts modes: simple (multicast), a discovery server, or auto (the"
        " default): as afford team --discovery auto, the server for more robot processes than simple discovery starts here",
    )  # fmt: skip
    parser.add_argument("--png", metavar="FILE", help="plot latency, CPU and messages per tick against robots here")
    parser.add_argument("--start-timeout", type=positive, default=120.0, help="seconds to wait for a team (default 120)")


def run(args) -> dict:
    from pathlib import Path

    from afford_bringup.launch.hosts import hosts_refused
    from afford_bringup.report import check_out
    from sim_node.errors import AffordError, ConfigError

    check_out(args.png, "--png")
    rows = []
    header = (f"{'robots':>6} {'mode':>14} {'policy':>10} {'lock t/s':>8} {'rt Hz':>6} {'missed':>7} {'p50 ms':>7}"
              f" {'p99 ms':>7} {'msg/tick':>8} {'cpu s/t':>7} {'PSS MB':>7} {'start s':>7} {'mach ms':>7}")  # fmt: skip
    print(LEGEND)
    print(header, flush=True)
    checkpoint = Path(args.checkpoint).resolve()
    if "mappo" in args.policies and not checkpoint.is_file():
        raise ConfigError(f"--checkpoint {args.checkpoint}: no such file (run from the repository, or name the actor)")
    for n in args.robots:
        for mode in args.modes:
            why = _cannot(mode, n, args, hosts_refused)
            if why:
                print(f"{n:>6} {mode:>14} skipped: {why}", flush=True)
                rows.append({"robots": n, "mode": mode, "skipped": why})
                continue
            for policy in args.policies:
                speed = machine_ms()
                try:
                    row = {**measure(n, mode, policy, args, checkpoint), "machine_ms": speed}
                except (AffordError, _Failed) as exc:  # a size past what this mode can play: say so, go on
                    row = {"robots": n, "mode": mode, "policy": policy, "failed": str(exc).splitlines()[0],
                           **getattr(exc, "measured", {})}  # fmt: skip
                    held = f" (PSS {row['pss_mb']:.0f} MB at its peak)" if "pss_mb" in row else ""
                    print(f"{n:>6} {mode:>14} {policy:>10} failed: {row['failed']}{held}", flush=True)
                else:
                    print(_line(row), flush=True)
                rows.append(row)
    if args.png:
        plot(rows, args.png)
        print(f"plot written to {args.png}")
    return {"scale": rows, "rate_hz": args.rate_hz, "steps": args.steps}


def plot(rows: list[dict], path: str) -> None:
    """Decision latency (p50, p99), CPU seconds and messages per tick against team size,
    one line per mode and policy; the N^2 law beside the messages."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    done = [r for r in rows if "skipped" not in r and "failed" not in r]
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
    for key in sorted({(r["mode"], r["policy"]) for r in done}):
        mine = sorted((r for r in done if (r["mode"], r["policy"]) == key), key=lambda r: r["robots"])
        n = [r["robots"] for r in mine]
        label = f"{key[0]}, {key[1]}"
        line = axes[0].plot(n, [r["latency_ms_p50"] for r in mine], "o-", label=f"{label} p50")[0]
        axes[0].plot(n, [r["latency_ms_p99"] for r in mine], "x--", color=line.get_color(), label=f"{label} p99")
        axes[1].plot(n, [r["cpu_s_per_tick"] for r in mine], "o-", label=label)
        axes[2].plot(n, [r["messages_per_tick"] for r in mine], "o-", label=label)
    if done:
        big = max(done, key=lambda r: (r["mode"] == "processes", r["robots"]))
        ns = sorted({r["robots"] for r in done})
        axes[2].plot(ns, [big["messages_per_tick"] * (x / big["robots"]) ** 2 for x in ns], "k:", label="~ N^2")
    for ax, title in zip(axes, ("decision latency (ms)", "CPU seconds per tick", "messages per tick")):
        ax.set_xlabel("robots")
        ax.set_title(title)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    axes[0].axhline(100, color="grey", lw=0.8)  # one tick at 10 Hz
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _cannot(mode: str, n: int, args, hosts_refused) -> str | None:
    if mode == "processes":
        need = (n + 2) * PSS_PER_PROCESS_MB
        avail = _mem_available_mb()
        if need > 0.8 * avail:
            return f"about {need / 1024:.1f} GB for {n + 1} processes, {avail / 1024:.1f} GB available"
    if mode == "hosts":
        return hosts_refused()
    return None


def _config(n: int, policy: str, args, checkpoint, stepping: dict, per_process: int = 1):
    from afford_bringup.launch.team_config import parse

    default = {"policy": policy} if policy != "mappo" else {"policy": "mappo", "checkpoint": str(checkpoint)}
    return parse(
        {"scenario": {"robots": n, "targets": 2 * n, "seed": 1000, "max_steps": args.steps}, "stepping": stepping,
         "default": default, "composition": {"robots_per_process": per_process}},
        source="bench scale",
    )  # fmt: skip


class _Failed(Exception):
    """A run that did not finish, with what was measured of it."""

    def __init__(self, exc, sampler, n: int):
        super().__init__(str(exc))
        self.measured = {"pss_mb": round(sampler.peak_pss_mb, 1), "pss_mb_per_robot": round(sampler.peak_pss_mb / n, 1),
                         "processes": sampler.peak_processes}  # fmt: skip


def measure(n: int, mode: str, policy: str, args, checkpoint) -> dict:
    from afford_bringup.launch.launcher import run_team
    from afford_bringup.launch.process_sampler import ProcessSampler
    from sim_node.errors import AffordError

    kwargs = {"single_process": mode == "single-process", "start_timeout_s": args.start_timeout}
    per_process = 1
    if mode == "hosts":  # each host's robots in one container, as a fleet would compose them
        k = min(args.hosts, n)  # a host per robot at most
        kwargs["hosts"], per_process = k, -(-n // k)
    kwargs["discovery"] = args.discovery if mode != "single-process" else "multicast"
    launched = time.monotonic()
    with ProcessSampler() as sampler:  # the realtime episode first: memory and start-up even if it fails
        realtime = {"mode": "realtime", "rate_hz": args.rate_hz}
        try:
            rt = run_team(_config(n, policy, args, checkpoint, realtime, per_process), **kwargs)
        except AffordError as exc:
            raise _Failed(exc, sampler, n) from None
    try:
        lock = run_team(_config(n, policy, args, checkpoint, {"mode": "lockstep"}, per_process), **kwargs)
    except AffordError as exc:  # the realtime figures stand
        lock = {"failed": str(exc).splitlines()[0]}
    start, wall = rt["started_monotonic_s"], rt["wall_time_s"]
    missed = sum(rt["missed_deadlines"].values())
    return {
        "robots": n,
        "mode": mode,
        "policy": policy,
        "discovery": rt["discovery"],
        "targets": 2 * n,
        "lockstep_ticks_per_s": round(lock["steps"] / lock["wall_time_s"], 2) if "failed" not in lock else None,
        **({"lockstep_failed": lock["failed"]} if "failed" in lock else {}),
        "realtime_hz": round(rt["steps"] / wall, 2),
        "ticks": rt["steps"],
        "missed_share": round(missed / max(1, rt["steps"] * n), 4),
        "missed_by_tick": rt.get("missed_by_tick", []),
        "latency_ms_p50": rt["latency_ms"].get("p50"),
        "latency_ms_p99": rt["latency_ms"].get("p99"),
        "messages_per_tick": rt["messages_per_tick"],
        "cpu_s_per_tick": round(sampler.cpu_between(start, start + wall) / max(1, rt["steps"]), 4),
        "pss_mb": round(sampler.peak_pss_mb, 1),
        "pss_mb_per_robot": round(sampler.peak_pss_mb / n, 1),
        "processes": sampler.peak_processes,
        "startup_s": round(start - launched, 2),
    }


def _line(r: dict) -> str:
    def f(v, spec):
        return "-" if v is None else format(v, spec)

    return (
        f"{r['robots']:>6} {r['mode']:>14} {r['policy']:>10} {f(r['lockstep_ticks_per_s'], '8.1f')} {f(r['realtime_hz'], '6.2f')}"
        f" {100 * r['missed_share']:>6.2f}% {f(r['latency_ms_p50'], '7.1f')} {f(r['latency_ms_p99'], '7.1f')}"
        f" {r['messages_per_tick']:>8.0f} {r['cpu_s_per_tick']:>7.3f} {r['pss_mb']:>7.0f} {r['startup_s']:>7.1f}"
        f" {r['machine_ms']:>7.2f}"
    )


def machine_ms() -> float:
    """This machine's speed now: milliseconds of Algorithm 1 for 25 egos of a 100-robot
    team and 200 targets (what a container of the hosts mode computes a tick), one thread,
    the best of 5 rounds of 20 calls."""
    import timeit

    import torch

    from policies.affordance import affordance

    g = torch.Generator().manual_seed(0)
    inputs = (torch.rand(1, 100, 2, generator=g) * 2 - 1, torch.rand(1, 100, generator=g) + 0.1,
              torch.rand(1, 200, 2, generator=g) * 2 - 1, torch.rand(1, 200, generator=g) * 0.9 + 0.05,
              torch.zeros(1, 200, dtype=torch.bool))  # fmt: skip
    egos = torch.arange(25)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        best = min(timeit.repeat(lambda: affordance(*inputs, egos=egos), number=20, repeat=5)) / 20
    finally:
        torch.set_num_threads(threads)
    return round(1000 * best, 2)


def _mem_available_mb() -> float:
    from pathlib import Path

    for line in Path("/proc/meminfo").read_text().splitlines():
        if line.startswith("MemAvailable:"):
            return int(line.split()[1]) / 1024
    return float("inf")
