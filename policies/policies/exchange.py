"""What a policy that talks adds to Policy (CBBA's consensus over /cbba/bids is one).

A talking policy names its topic (`exchange_topic`), says how to check a payload received
on it (`check_payload`), and at the ticks where it must agree with its teammates returns
an Exchange from `start_exchange` before it acts. A robot node carries any such exchange
over ROS the same way (afford_nodes.exchange_link); the in-process rollout never asks (a
planner there plans for the whole team at once).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Protocol, runtime_checkable

from sim_node.world import TeamView


class Exchange(ABC):
    """A conversation in rounds among the robots whose policies talk, begun at one tick.
    Each round every participant sends one payload (a JSON object) and waits for everyone
    else's of the same round."""

    participants: list[str]  # robot names in team order, this robot among them
    round: int = 0  # the round whose payloads are being exchanged (1, 2, ...)

    @abstractmethod
    def outgoing(self) -> dict:
        """Begin the next round; this robot's payload for it."""

    @abstractmethod
    def incoming(self, payloads: dict[str, dict]) -> bool:
        """Every other participant's payload of the current round, by robot name (each one
        passed the policy's check_payload). True when the exchange is over."""

    @abstractmethod
    def finish(self, heard_everyone: bool) -> None:
        """Hand the outcome to the policy; heard_everyone is False when teammates fell
        silent and the exchange ends with what this robot has."""

    def take_notes(self) -> list[str]:
        """Lines for the robot's log that came up since the last call (odd payloads)."""
        return []


@runtime_checkable
class Talking(Protocol):
    """A Policy that talks: these three besides act() and reset()."""

    exchange_topic: str

    @staticmethod
    def check_payload(sender: str, payload: dict) -> None:
        """Raise ValueError (naming what is wrong) for a malformed payload received on
        exchange_topic: it is dropped on arrival."""

    def start_exchange(self, view: TeamView, ego: int, names: list[str], talking: list[str]) -> Exchange | None:
        """The exchange robot `ego` (its row of the batch-1 view; names: the view's robots
        in order; talking: those whose nodes publish on exchange_topic) must run before it
        acts at this tick, or None to act at once."""


def exchange_topic(policy) -> str | None:
    """The topic a policy (or policy class) talks on, or None when it does not talk."""
    return (getattr(policy, "exchange_topic", None) or None) if isinstance(policy, Talking) else None
