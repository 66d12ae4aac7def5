"""Pictures of an episode, drawn like the paper's Figure 1: robots coloured by capability
(blues), targets by requirement (reds), visited targets grey with the index of the robot
that completed them, each robot's trail, and its affordance shown as lines to the targets
it can afford, thicker and more opaque the higher the affordance.

Frames come from a bag (the topics of one recorded episode) or from playing a scenario
in-process with a team config's policies. Output by suffix: .png (the final frame),
.gif (every frame, pillow), .mp4 (H.264 through imageio-ffmpeg's bundled ffmpeg).
"""

from __future__ import annotations

import re
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim_node.errors import ConfigError

from .bag_format import BagError, BagReader

FORMATS = (".png", ".gif", ".mp4")


@dataclass
class Frame:
    tick: int
    positions: np.ndarray  # [N, 2]
    target_positions: np.ndarray  # [M, 2]
    requirements: np.ndarray  # [M]
    visited_by: np.ndarray  # [M], robot index or -1
    affordance: np.ndarray | None  # [N, M], rows of NaN where unknown


@dataclass
class Episode:
    names: list[str]
    capabilities: np.ndarray  # [N]
    frames: list[Frame]
    title: str


# --------------------------------------------------------------------------- sources


def _split_ticks(items):
    """[(tick, value)] in recorded order -> one dict tick->value per episode."""
    out, last = [], None
    for tick, value in items:
        if last is None or tick < last:
            out.append({})
        out[-1][tick] = value
        last = tick
    return out


def episode_from_bag(bag: str, episode: int = 0) -> Episode:
    from sim_node import ros_io

    from .counterfactual import map_topic

    reader = BagReader(bag)
    if map_topic() in reader.topics:
        raise ConfigError(f"{bag} is a grid-world run; render draws continuous-world episodes only")
    if "/world/targets" not in reader.topics:
        raise BagError(f"{bag} has no /world/targets; nothing to draw")
    robots = (t.split("/")[1] for t in reader.topics if t.count("/") == 2 and t.endswith("/pose"))
    names = sorted(robots, key=lambda n: [int(p) if p.isdigit() else p for p in re.split(r"(\d+)", n)])
    if not names:
        raise BagError(f"{bag} has no /<robot>/pose topic; nothing to draw")

    def cloud(msg):
        tick, pos, req, _ = ros_io.cloud_to_targets(msg)
        raw = np.frombuffer(bytes(msg.data), dtype=np.float32).reshape(-1, 6)
        return tick, (pos, req, raw[:, 5].astype(int))

    targets = _split_ticks([cloud(m) for _, m in reader.decoded("/world/targets")])
    if episode >= len(targets):
        raise ConfigError(f"--episode {episode}: the bag holds {len(targets)} episode(s)")
    targets = targets[episode]
    poses, affs = {}, {}
    for name in names:
        p = _split_ticks([(t, (x, y)) for t, x, y in (ros_io.read_pose(m) for _, m in reader.decoded(f"/{name}/pose"))])
        poses[name] = p[episode] if episode < len(p) else {}
        cmd_topic, aff_topic = f"/{name}/cmd_vel", f"/{name}/affordance"
        if cmd_topic in reader.topics and aff_topic in reader.topics:
            ticks = [ros_io.read_command(m)[0] for _, m in reader.decoded(cmd_topic)]
            values = [np.asarray(m.data, dtype=np.float32) for _, m in reader.decoded(aff_topic)]
            a = _split_ticks(list(zip(ticks, values)))  # one affordance right before each command
            affs[name] = a[episode] if episode < len(a) else {}
    caps = []
    for name in names:
        topic = f"/{name}/capability"
        caps.append(reader.decoded(topic)[-1][1].data if topic in reader.topics and reader.topics[topic].count else np.nan)
    frames = []
    for tick in sorted(targets):
        if not all(tick in poses[n] for n in names):
            continue
        pos, req, by = targets[tick]
        m = len(req)
        aff = np.full((len(names), m), np.nan, dtype=np.float32)
        for i, n in enumerate(names):
            v = affs.get(n, {}).get(tick)
            if v is not None and len(v) == m:
                aff[i] = v
        frames.append(Frame(tick, np.array([poses[n][tick] for n in names]), pos, req, by, aff))
    if not frames:
        raise BagError(f"{bag}: no tick has both the targets and every robot's pose")
    return Episode(names, np.array(caps, dtype=np.float32), frames, f"{Path(bag).name}, episode {episode}")


def episode_from_scenario(scenario_path: str, team: str | None, planner: str) -> Episode:
    from policies.base import team_affordance
    from sim_node.scenario import load
    from sim_node.world import ContinuousWorld

    from .cli import solve_policy

    scenario = load(scenario_path)
    if getattr(scenario, "world", "continuous") != "continuous":
        raise ConfigError(f"{scenario_path}: only continuous-world scenarios can be rendered")
    policy = solve_policy(scenario, planner, team, None)
    policy.reset()
    world = ContinuousWorld.from_scenarios([scenario])
    frames = []
    while True:
        view = world.view()
        aff = team_affordance(view)[0].numpy().copy()
        frames.append(
            Frame(int(world.t[0]), world.positions[0].numpy().copy(), world.target_positions[0].numpy().copy(),
                  world.requirements[0].numpy().copy(), world.visited_by[0].numpy().copy(), aff)
        )  # fmt: skip
        if bool(world.done[0]):
            break
        world.step(policy.act(view))
    label = f"team {Path(team).name}" if team else f"planner {planner}"
    return Episode(scenario.robot_names, world.capabilities[0].numpy().copy(), frames, f"{Path(scenario_path).name}, {label}")


# --------------------------------------------------------------------------- drawing


def _figure():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.0, 6.6), dpi=100)
    return fig, ax


def draw(ax, ep: Episode, k: int) -> None:
    from matplotlib import colormaps, colors
    from matplotlib.patches import Circle

    f = ep.frames[k]
    norm = colors.Normalize(0.2, 1.0)
    def blues(v):  # skip the near-white end so that every robot stays visible
        return colormaps["Blues"](0.3 + 0.7 * v)

    def reds(v):
        return colormaps["Reds"](0.25 + 0.75 * v)

    ax.clear()
    ax.set_xlim(-1.05, 1.05)
    ax.set_ylim(-1.05, 1.05)
    ax.set_aspect("equal")
    ax.grid(alpha=0.2)
    n = len(ep.names)
    caps = np.nan_to_num(ep.capabilities, nan=0.6)
    # affordance lines: only to targets the robot can afford and that are still open
    if f.affordance is not None:
        top = np.nanmax(f.affordance) if np.isfinite(f.affordance).any() else 0.0
        for i in range(n):
            for j in range(len(f.requirements)):
                a = f.affordance[i, j]
                if not np.isfinite(a) or a <= 0 or f.visited_by[j] >= 0 or caps[i] < f.requirements[j]:
                    continue
                w = float(a / top) if top > 0 else 0.0
                ax.plot(*zip(f.positions[i], f.target_positions[j]), color=blues(norm(caps[i])),
                        lw=0.5 + 3.5 * w, alpha=0.15 + 0.6 * w, zorder=1)  # fmt: skip
    # trails
    trail = np.stack([fr.positions for fr in ep.frames[: k + 1]])  # [T, N, 2]
    for i in range(n):
        ax.plot(trail[:, i, 0], trail[:, i, 1], color=blues(norm(caps[i])), lw=1.5, ls="-", alpha=0.8, zorder=2)
    # targets
    for j, ((x, y), req) in enumerate(zip(f.target_positions, f.requirements)):
        done = f.visited_by[j] >= 0
        color = (0.75, 0.75, 0.75) if done else reds(norm(req))
        ax.scatter([x], [y], s=220, marker="s", color=color, edgecolor="k", lw=0.6, zorder=3)
        ax.add_patch(Circle((x, y), 0.1, fill=False, ls="--", lw=0.4, zorder=3))  # the visit radius
        label = f"\u2713{int(f.visited_by[j])}" if done else f"{req:.2f}"
        ax.annotate(label, (x, y), xytext=(0, -15), textcoords="offset points", ha="center", fontsize=7, zorder=5)
    # robots
    for i, ((x, y), cap) in enumerate(zip(f.positions, caps)):
        ax.scatter([x], [y], s=160, marker="o", color=blues(norm(cap)), edgecolor="k", lw=0.8, zorder=4)
        ax.annotate(f"{i}", (x, y), ha="center", va="center", fontsize=7, color="w" if cap > 0.6 else "k", zorder=5)
    done = int((f.visited_by >= 0).sum())
    ax.set_title(f"{ep.title}\ntick {f.tick}: {done}/{len(f.requirements)} targets", fontsize=9)


def _legend(fig, ax) -> None:
    from matplotlib import cm, colormaps, colors

    norm = colors.Normalize(0.2, 1.0)
    for cmap, label, where in (("Blues", "robot capability", "right"), ("Reds", "target requirement", "bottom")):
        sm = cm.ScalarMappable(norm=norm, cmap=colors.ListedColormap(colormaps[cmap](np.linspace(0.3, 1.0, 64))))
        fig.colorbar(sm, ax=ax, fraction=0.04, pad=0.08 if where == "bottom" else 0.02, label=label, location=where)


def _have_ffmpeg() -> bool:
    """imageio-ffmpeg (pinned) ships an ffmpeg binary; a system ffmpeg does as well."""
    try:
        import imageio_ffmpeg

        return bool(imageio_ffmpeg.get_ffmpeg_exe())
    except (ImportError, RuntimeError):
        return shutil.which("ffmpeg") is not None


def render(ep: Episode, out: str, fps: float = 10.0) -> dict:
    path = Path(out)
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise ConfigError(f"--out {out}: expected a .png, .gif or .mp4 file name")
    if suffix == ".mp4" and not _have_ffmpeg():
        raise ConfigError("--out *.mp4 needs an ffmpeg encoder (none on PATH, imageio-ffmpeg not installed); use .gif")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = _figure()
    _legend(fig, ax)
    if suffix == ".png":
        draw(ax, ep, len(ep.frames) - 1)
        fig.savefig(path)
        frames = 1
    else:
        import imageio.v2 as imageio

        images = []
        for k in range(len(ep.frames)):
            draw(ax, ep, k)
            fig.canvas.draw()
            images.append(np.asarray(fig.canvas.buffer_rgba())[..., :3].copy())
        if suffix == ".gif":
            imageio.mimsave(path, images, duration=1.0 / fps, loop=0)
        else:
            imageio.mimsave(path, images, fps=fps)
        frames = len(images)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return {"out": str(path), "frames": frames, "ticks": [ep.frames[0].tick, ep.frames[-1].tick]}
