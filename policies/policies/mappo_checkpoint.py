"""MAPPO checkpoints: one file with the networks and everything needed to use them.

A checkpoint is a torch file holding a plain dict (loaded with weights_only=True):
format, format version, the training config (variant, observation layout, robots and
targets it was trained for, hyperparameters), entity feature sizes, the project revision,
the actor's (and for resuming the critic's, optimizer's and value normaliser's) state,
env steps and wall seconds trained, and the evaluation history.
"""

from __future__ import annotations

import functools
import subprocess
from pathlib import Path

import torch

from sim_node.errors import AffordError

from .mappo_config import TrainConfig
from .mappo_net import EntityNet
from .observations import EGO_FEATURES, MATE_FEATURES, target_features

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


def features(layout: str) -> dict[str, int]:
    return {"ego": EGO_FEATURES, "target": target_features(layout), "mate": MATE_FEATURES}


def make_actor(layout: str, hidden: int) -> EntityNet:
    f = features(layout)
    return EntityNet(f["ego"], f["target"], f["mate"], 5, hidden)


def save(path: str | Path, payload: dict) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)  # never a half-written checkpoint under the real name


def load(path: str | Path) -> dict:
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds for truncated or foreign files
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(exc).__name__}: {str(exc)[:120]})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not an afford MAPPO checkpoint (format {FORMAT!r} expected)")
    if data.get("version") != VERSION:
        raise CheckpointError(f"{path}: checkpoint format version {data.get('version')}, this code reads {VERSION}")
    config = TrainConfig.from_dict(data.get("config", {}))
    expected = features(config.layout)
    if data.get("layout") != config.layout or data.get("features") != expected:
        raise CheckpointError(
            f"{path}: observation layout {data.get('layout')!r} with entity features {data.get('features')}"
            f" does not match variant {config.variant!r}, which needs {config.layout!r} with {expected}"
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
    actor = make_actor(config.layout, config.hidden)
    try:
        actor.load_state_dict(data["actor"])
    except (RuntimeError, KeyError) as exc:
        raise CheckpointError(f"{path}: actor weights do not fit the network ({str(exc).splitlines()[0]})") from None
    actor.eval()
    return actor, config
