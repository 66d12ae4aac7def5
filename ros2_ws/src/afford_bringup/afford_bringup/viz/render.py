"""Pictures of an episode, drawn like the paper's Figure 1: robots coloured by capability
(blues), targets by requirement (reds), visited targets grey with the index of the robot
that completed them, each robot's trail, and its affordance shown as lines to the targets
it can afford, thicker and more opaque the higher the affordance.

Frames come from a bag (the topics of one recorded episode) or from playing a scenario
in-process with a team config's policies (sim_node.episode.play, a frame per tick). Both
worlds draw: a grid world on its map (blocked cells grey, y down as in MovingAI maps).
Output by suffix: .png (the final frame), .gif (every frame, pillow), .mp4 (H.264 through
imageio-ffmpeg's bundled ffmpeg). No ROS here.
"""

from __future__ import annotations

import functools
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from afford_bringup.bags.counterfactual import bag_dynamics, split_episodes
from afford_bringup.bags.format import BagError, BagReader
from afford_nodes.teammates import natural_key
from sim_node import messages, topics
from sim_node.errors import ConfigError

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
    grid: object = None  # sim_node.grid.GridMap of a grid world

    @functools.cached_property
    def reach(self) -> float:
        """Half the side of a view that holds the arena and everything the episode visits
        (an open mpe world goes past it), the same for every frame."""
        return max(1.0, *(float(np.abs(np.concatenate([f.positions, f.target_positions])).max()) for f in self.frames))


def _grid_of(dynamics):
    return getattr(dynamics, "grid", None)


# --------------------------------------------------------------------------- sources


def _by_episode(items) -> list[dict]:
    """[(tick, value)] in recorded order -> one dict tick->value per episode."""
    return [dict(e) for e in split_episodes(items)]


def episode_from_bag(bag: str, episode: int = 0) -> Episode:
    reader = BagReader(bag)
    if topics.TARGETS.path() not in reader.topics:
        raise BagError(f"{bag} has no {topics.TARGETS.path()}; nothing to draw")
    names = sorted({r for r in (topics.POSE.robot_of(t) for t in reader.topics) if r}, key=natural_key)
    if not names:
        raise BagError(f"{bag} has no /<robot>/pose topic; nothing to draw")

    def cloud(msg):
        t = messages.cloud_to_targets(msg)
        return t.tick, (t.positions, t.requirements, t.visited_by)

    targets = _by_episode([cloud(m) for _, m in reader.decoded(topics.TARGETS.path())])
    if episode >= len(targets):
        raise ConfigError(f"--episode {episode}: the bag holds {len(targets)} episode(s)")
    targets = targets[episode]
    poses, affs = {}, {}
    for name in names:
        read = (messages.read_pose(m) for _, m in reader.decoded(topics.POSE.path(name)))
        p = _by_episode([(t, (x, y)) for t, x, y in read])
        poses[name] = p[episode] if episode < len(p) else {}
        cmd_topic, aff_topic = topics.CMD_VEL.path(name), topics.AFFORDANCE.path(name)
        if cmd_topic in reader.topics and aff_topic in reader.topics:
            ticks = [messages.read_command(m)[0] for _, m in reader.decoded(cmd_topic)]
            values = [np.asarray(m.data, dtype=np.float32) for _, m in reader.decoded(aff_topic)]
            a = _by_episode(list(zip(ticks, values)))  # one affordance right before each command
            affs[name] = a[episode] if episode < len(a) else {}
    caps = []
    for name in names:
        topic = topics.CAPABILITY.path(name)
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
    title = f"{Path(bag).name}, episode {episode}"
    return Episode(names, np.array(caps, dtype=np.float32), frames, title, _grid_of(bag_dynamics(reader)))


def episode_from_scenario(scenario_path: str, policy, label: str) -> Episode:
    """Play a scenario in-process under `policy`, a frame per tick (the last included)."""
    from policies.base import team_affordance
    from sim_node.episode import play
    from sim_node.scenario import load
    from sim_node.world import make_world

    scenario = load(scenario_path)
    policy.reset()
    world = make_world([scenario])
    frames = []

    def frame(world, view):
        aff = team_affordance(view)[0].numpy().copy()
        frames.append(
            Frame(int(world.t[0]), world.positions[0].numpy().copy(), world.target_positions[0].numpy().copy(),
                  world.requirements[0].numpy().copy(), world.visited_by[0].numpy().copy(), aff)
        )  # fmt: skip

    play(world, policy.act, on_tick=frame)
    title = f"{Path(scenario_path).name}, {label}"
    return Episode(scenario.robot_names, world.capabilities[0].numpy().copy(), frames, title, _grid_of(world.dynamics))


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
    if ep.grid is None:
        # The arena, or all the episode visits in an open (mpe) world.
        reach = ep.reach
        ax.set_xlim(-reach - 0.05, reach + 0.05)
        ax.set_ylim(-reach - 0.05, reach + 0.05)
        ax.grid(alpha=0.2)
        robot_s, target_s, font, below = 160.0, 220.0, 7.0, 15.0
    else:  # cells on the map, (0, 0) top-left, y down
        g = ep.grid
        ax.imshow(np.where(g.blocked, 0.55, 1.0), cmap="gray", vmin=0, vmax=1, interpolation="nearest", zorder=0)
        ax.set_xlim(-0.5, g.width - 0.5)
        ax.set_ylim(g.height - 0.5, -0.5)
        cell = 330.0 / max(g.width, g.height)  # points per cell in this figure
        robot_s, target_s = max(9.0, (0.8 * cell) ** 2), max(12.0, (0.95 * cell) ** 2)
        font, below = min(7.0, max(3.0, 0.45 * cell)), max(4.0, 0.9 * cell)
    ax.set_aspect("equal")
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
        ax.scatter([x], [y], s=target_s, marker="s", color=color, edgecolor="k", lw=0.6, zorder=3)
        if ep.grid is None:
            ax.add_patch(Circle((x, y), 0.1, fill=False, ls="--", lw=0.4, zorder=3))  # the visit radius
        label = f"\u2713{int(f.visited_by[j])}" if done else f"{req:.2f}"
        ax.annotate(label, (x, y), xytext=(0, -below), textcoords="offset points", ha="center", fontsize=font, zorder=5)
    # robots
    for i, ((x, y), cap) in enumerate(zip(f.positions, caps)):
        ax.scatter([x], [y], s=robot_s, marker="o", color=blues(norm(cap)), edgecolor="k", lw=0.8, zorder=4)
        ax.annotate(f"{i}", (x, y), ha="center", va="center", fontsize=font, color="w" if cap > 0.6 else "k", zorder=5)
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
