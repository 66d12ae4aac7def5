"""MAPPO checkpoints: one file with the networks and everything needed to use them.

A checkpoint is a torch file holding a plain dict (loaded with weights_only=True):
format, format version, the training config (variant, network, observation layout, robots
and targets it was trained for, hyperparameters: every setting of the run, which
`--resume` takes back), the network's input sizes, the project revision,
the actor's (and for resuming the critic's, optimizer's and value normaliser's) state,
env steps and wall seconds trained, and the evaluation history.
"""

from __future__ import annotations

import functools
import subprocess
import zipfile
from pathlib import Path

import torch

from sim_node.errors import AffordError

from .mappo_config import TrainConfig
from .mappo_net import EntityNet, PaperNet
from .observations import CRITIC_EGO_EXTRA, EGO_FEATURES, MATE_FEATURES, PaperLayout, critic_target_extra, target_features

FORMAT = "afford-mappo"
VERSION = 1


class CheckpointError(AffordError):
    """A checkpoint file is missing, unreadable or not what the user asked for."""


@functools.cache  # a git subprocess per save would fork the trainer after every evaluation
def revision() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=5, cwd=Path(__file__).parent
        )
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def features(config: TrainConfig) -> dict[str, int]:
    """The actor's input sizes: per entity (entity network), or of the flat vector and the
    team it is laid out for (paper network)."""
    if config.net == "paper":
        lay = paper_layout(config)
        return {"flat": lay.features, "robots": lay.robots, "targets": lay.targets}
    return {"ego": EGO_FEATURES, "target": target_features(config.layout), "mate": MATE_FEATURES}


def paper_layout(config: TrainConfig) -> PaperLayout:
    return PaperLayout(config.robots, config.targets, config.layout == "affordance")


def make_actor(config: TrainConfig) -> EntityNet | PaperNet:
    if config.net == "paper":
        lay = paper_layout(config)
        return PaperNet(lay, lay.features, 5, config.hidden)
    f = features(config)
    return EntityNet(f["ego"], f["target"], f["mate"], 5, config.hidden)


def make_critic(config: TrainConfig) -> EntityNet | PaperNet:
    if config.net == "paper":
        lay = paper_layout(config)
        return PaperNet(lay, lay.critic_features, 1, config.hidden)
    f = features(config)
    extra = critic_target_extra(config.critic_features)
    return EntityNet(f["ego"] + CRITIC_EGO_EXTRA, f["target"] + extra, f["mate"], 1, config.hidden)


def save(path: str | Path, payload: dict) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)  # never a half-written checkpoint under the real name


def _kind_of(path: Path) -> str:
    head = path.open("rb").read(4096)
    if not head:
        return "an empty file"
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError:
        return "a truncated checkpoint or another kind of file"
    return "a training log, the CSV beside a checkpoint" if text.startswith("env_steps") else "a text file"


def load(path: str | Path) -> dict:
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"{path}: no such checkpoint file")
    if path.is_dir():
        raise CheckpointError(f"{path}: a folder, not a checkpoint file")
    if not zipfile.is_zipfile(path):  # what torch.save writes; torch's own error for a text file is a pickle's
        raise CheckpointError(f"{path}: not a readable checkpoint ({_kind_of(path)}; afford train writes .pt files)")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds for truncated or foreign files
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(exc).__name__}: {str(exc)[:120]})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not an afford MAPPO checkpoint (format {FORMAT!r} expected)")
    if data.get("version") != VERSION:
        raise CheckpointError(f"{path}: checkpoint format version {data.get('version')}, this code reads {VERSION}")
    config = TrainConfig.from_dict(data.get("config", {}))
    expected = features(config)
    if data.get("layout") != config.layout or data.get("features") != expected:
        raise CheckpointError(
            f"{path}: observation layout {data.get('layout')!r} with input sizes {data.get('features')}"
            f" does not match variant {config.variant!r} on the {config.net} network, which needs {config.layout!r}"
            f" with {expected}"
        )
    return data


def load_actor(path: str | Path, expect_layout: str | None = None, expect_variant: str | None = None):
    """(actor in eval mode, TrainConfig) from a checkpoint, checked against expectations."""
    data = load(path)
    config = TrainConfig.from_dict(data["config"])
    if expect_layout is not None and config.layout != expect_layout:
        raise CheckpointError(
            f"{path}: trained with the {config.layout!r} observation layout, expected {expect_layout!r}"
        )
    if expect_variant is not None and config.variant != expect_variant:
        raise CheckpointError(f"{path}: a {config.variant!r} checkpoint, expected {expect_variant!r}")
    actor = make_actor(config)
    try:
        actor.load_state_dict(data["actor"])
    except (RuntimeError, KeyError) as exc:
        raise CheckpointError(f"{path}: actor weights do not fit the network ({str(exc).splitlines()[0]})") from None
    actor.eval()
    return actor, config
