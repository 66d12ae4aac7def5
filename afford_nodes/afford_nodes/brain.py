"""One robot's logic without ROS: the messages it hears in, the command it decides out.

A Brain holds what the robot knows and how it decides: the teammate model
(teammates.TeamModel: who is in the team, whom to wait for, the evidence rule), its own
pose and motion over a slow link (dead_reckoning.OwnMotion), the targets and the world's
dynamics, the injected link fault of its receive path (sim_node.links), and its policy.
Its node (robot_node.py) turns topics into the hear_* calls and publishes what it decides;
a container's hub (team_hub.py) does that for several brains and decides them together
(decisions.py). Tests drive it with plain values.

Ready at tick t: its own pose of tick t and the targets of tick t (or later: it answers
from a predicted pose then), every teammate's pose of tick t heard or waited for
(teammate_wait_s), and the world's description (a grid's map) when one is published.

A policy that raises takes no robot down: the brain says so (`events`, for the node's
/diagnostics and the simulator's result) and falls back to the policy it ran before, or
to standing still when it has none, and the team plays on. A live swap to a policy that
raises on the robot's current view is refused.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import NamedTuple

import torch

from policies.base import Policy, team_affordance
from policies.exchange import exchange_topic
from policies.registry import check_plays, make_policy, options_of
from sim_node import messages, topics
from sim_node.dynamics import ACTIONS, ContinuousDynamics
from sim_node.errors import AffordError, PolicyError
from sim_node.links import Links
from sim_node.rewards import VISIT_RADIUS

from .dead_reckoning import OwnMotion
from .settings import robot_options, roster
from .teammates import TeamModel, TeamTable
from .view import Heard, team_view

WAIT = "wait"  # ready(): teammates are awaited (the node starts its wait timer)
LOOK = "look"  # ready(): tick 0, the published descriptions must be looked up first


class Pending(NamedTuple):
    """A decision about to be taken: the brain, the tick it answers, what its view is
    built from."""

    brain: Brain
    tick: int
    heard: Heard


class Stay(Policy):
    """What a robot falls back to when its policy fails and it had none before."""

    name = "stay"
    stateless = True

    def act(self, view, egos=None):
        return torch.zeros(view.capabilities.shape if egos is None else egos.shape, dtype=torch.long)


class Brain:
    def __init__(
        self,
        name: str,
        capability: float,
        settings: dict,
        build: Callable[[str, dict], Policy] = make_policy,
        tables: Callable[[tuple], TeamTable] | None = None,
        log=None,
        report: Callable[[int, str], None] | None = None,
    ):
        """`settings`: every setting of the robot (settings.robot_options, `policy` among
        them); `build(name, values)` makes a policy (a container's shared_policies);
        `tables(hearing)` the team table that robots hearing alike share (a container's
        hub), for a robot with no injected link fault; `log`: info/warning/error lines;
        `report(tick, text)`: told of each policy that fails (the node's /diagnostics)."""
        self.name, self.capability, self.log = name, capability, log or _Quiet()
        self._report = report
        self.settings = dict(settings)
        self._build = build
        self.policy_name, self.policy = settings["policy"], self._make(settings["policy"], {})
        self._previous: tuple[str, Policy] | None = None  # what it falls back to
        self.radio = Links(settings["link_drop"], settings["link_delay_ticks"], settings["link_seed"], name)
        self.roster = roster(settings["teammates"])  # None: teammates from the graph
        hearing = (settings["evidence"], self.roster, settings["pose_reliability"])
        table = tables(hearing) if tables is not None and not self.radio.active else None
        self.model = TeamModel(name, stale_ticks=settings["stale_ticks"], table=table)
        self.dynamics = ContinuousDynamics  # until a world's description says otherwise
        self.motion = OwnMotion(self.dynamics)
        self.targets: messages.Targets | None = None  # the last valid cloud
        self.targets_at: float | None = None  # when it came (time.monotonic())
        self.pose: tuple[int, float, float] | None = None
        self.prev_pose: tuple[int, float, float] | None = None
        self.now = 0  # the targets' tick: what time it is
        self.descriptions_heard: set[str] = set()  # description topics heard
        self.descriptions_published: frozenset[str] = frozenset()  # description topics with a publisher
        self.capabilities: dict[str, float] = {}  # teammates' last capabilities heard
        self.on_new_episode: list[Callable[[], None]] = []  # (the node's exchange links)
        self.events: list[tuple[int, str]] = []  # (tick, what): policies that failed
        self._acted_tick = self._waited_tick = -1
        self._look_due = False
        self._pending: tuple[str, Policy] | None = None  # a checked swap, applied by apply()

    # ------------------------------------------------------------------ what it hears

    def hear_targets(self, targets: messages.Targets, at: float | None = None) -> None:
        """The world's targets of a tick (messages.MessageError when they break the
        contract: within an episode targets stay put and ticks do not go back)."""
        if (problem := messages.episode_problem(self.targets, targets)) is not None:
            raise messages.MessageError(problem)
        self.targets, self.targets_at = targets, time.monotonic() if at is None else at
        self._look_due = targets.tick == 0  # a new episode: the graph may have changed
        if targets.tick < self.now:  # ticks start again: a new episode
            self.radio.reset()
        self.now = targets.tick  # the targets are not delayed: they say what time it is
        self.radio.release(self.now)

    def hear_own_pose(self, tick: int, x: float, y: float) -> None:
        self._via_radio(topics.POSE.path(self.name), tick, lambda: self._take_own_pose(tick, x, y))

    def hear_mate_pose(self, name: str, tick: int, x: float, y: float) -> None:
        """A teammate's pose (a container's hub sets those of robots with no link fault
        straight into their shared table instead)."""
        if self.radio.active:
            self._via_radio(topics.POSE.path(name), tick, lambda: self.model.set_pose(name, tick, x, y))
        else:
            self.model.set_pose(name, tick, x, y)

    def hear_mate_capability(self, name: str, value: float) -> None:
        def deliver():
            self.capabilities[name] = value
            self.model.set_capability(name, value)

        self._via_radio(topics.CAPABILITY.path(name), self.now, deliver)  # no stamp: delayed from its arrival

    def hear_description(self, kind, msg) -> None:
        """A world kind's description (a grid's map; messages.MessageError if malformed)."""
        self.dynamics = self.motion.dynamics = kind.dynamics_from_description(msg, self.dynamics)
        self.descriptions_heard.add(kind.description_topic)

    def descriptions_looked_up(self, found: frozenset[str], looked_at: float) -> None:
        """The description topics that have a publisher, looked up at `looked_at`."""
        self.descriptions_published = found
        if self.targets_at is not None and looked_at >= self.targets_at:
            self._look_due = False

    def meet(self, present: frozenset[str]) -> tuple[list[str], list[str]]:
        """The robots now publishing in the graph (itself among them, maybe): (joined,
        left), the teammates whose topics to hear and to let go of."""
        tick = self.pose[0] if self.pose else 0
        present = present - {self.name}
        held = set(self.model.held)
        joined, left = sorted(present - held), sorted(held - present)
        for name in joined:
            self.model.discover(name, tick)
            if name in self.capabilities:  # a listed teammate's, heard before it was seen
                self.model.set_capability(name, self.capabilities[name])
        for name in left:
            if self.roster is None:
                self.capabilities.pop(name, None)
            self.model.forget(name)
            self.log.info(f"teammate {name} left at tick {tick}")
        return joined, left

    def forget_team(self) -> None:
        for name in list(self.model.held):
            self.model.forget(name)  # (a team table its process's robots share lets go of them)

    def wait_over(self) -> None:
        """Its teammate wait ran out: it decides with whom it has heard."""
        if self.pose is not None:
            self._waited_tick = self.pose[0]

    def _via_radio(self, topic: str, tick: int, deliver) -> None:
        if self.radio.active:
            self.radio[topic].send(tick, deliver, self.now)
        else:
            deliver()

    def _take_own_pose(self, tick: int, x: float, y: float) -> None:
        if self.pose is not None and tick == 0 < self.pose[0]:
            self._new_episode(0)  # every episode starts at tick 0
        if self.pose is None or tick > self.pose[0]:
            self.prev_pose, self.pose = self.pose, (tick, x, y)
            self.motion.pose(tick, x, y)

    def _new_episode(self, tick: int) -> None:
        for reset in self.on_new_episode:
            reset()
        self.pose = self.prev_pose = None
        if self.targets is not None and self.targets.tick > tick:
            # the old episode's (its tick-0 cloud may come after its poses): answering with
            # them, it would answer the old episode's last tick and never the new tick 0
            self.targets = None
        self._acted_tick = self._waited_tick = -1
        self.motion.reset()
        self.model.new_episode(tick)
        self.policy.reset()

    # ------------------------------------------------------------------ deciding

    def ready(self) -> int | str | None:
        """The tick to decide for now (it is then not ready again for that tick), WAIT
        while teammates are awaited, LOOK when the published descriptions must be looked
        up first (descriptions_looked_up), or None."""
        if self.pose is None or self.targets is None:
            return None
        tick = self.pose[0]
        if tick == self._acted_tick or self.targets.tick < tick:  # newer targets: a late own pose
            return None
        if self._waited_tick != tick and self.model.waits(tick):
            return WAIT
        if tick == 0 and self._look_due:
            return LOOK
        if self.descriptions_published - self.descriptions_heard:
            return None  # e.g. a grid world: wait for its map (latched, it comes)
        self._acted_tick = tick
        return tick

    def reckoning(self) -> tuple | None:
        """What its motion must reckon (dead_reckoning.reckon's arguments) before it
        answers, or None. Its own pose is of the targets' tick and its commands act at
        once, except over a slow link (or a late robot): then it answers the targets' tick
        from where it will be when that command acts, with the targets it will have
        visited by then (dead_reckoning.py)."""
        tick, now = self.pose[0], self.targets.tick
        if now <= tick and self.motion.lag == 0:
            return None
        return tick, now, self.capability, self.targets

    @property
    def acts_at(self) -> int:
        """The tick its answer now acts at: over an injected delay of K ticks the answer
        to tick t acts at t + K (docs/faults.md); a team YAML gives every node the same
        delay, so a robot reads it off its own link settings."""
        return self.targets.tick + self.radio.delay_ticks

    def prepare(self, reckoned: tuple | None = None) -> Pending:
        """Its decision for the tick ready() gave: the evidence of the targets weighed,
        its own pose as it will be when the command acts (`reckoned`: reckoning()'s
        prediction, made with a container's others)."""
        tick = self.pose[0]
        if self.settings["evidence"]:
            for name, belief in self.model.observe(self.targets, VISIT_RADIUS):
                self.log.warning(
                    f"{name} stood on a target it claims to afford and left it unvisited: believing its capability"
                    f" below {belief:.4g} from tick {tick}"
                )
        pose, prev, targets, now = self.pose, self.prev_pose, self.targets, tick
        asked = self.reckoning()
        if asked is not None:
            pose, prev, targets = reckoned if reckoned is not None else self.motion.reckon(*asked)
            now = asked[1]
        return Pending(self, now, Heard(self.name, self.capability, pose, prev, self.model.members(tick), targets, self.dynamics))

    def start_exchange(self, pending: Pending, talking: list[str]):
        """The exchange its talking policy must run before it answers (policies.exchange),
        or None; talking: the robots whose nodes publish on the policy's topic."""
        if exchange_topic(self.policy) is None:
            return None
        view, ego, names = team_view(*pending.heard)
        try:
            return self.policy.start_exchange(view, ego, names, talking)
        except Exception as exc:  # noqa: BLE001 (a user's policy may raise anything)
            self.policy_failed(exc, pending.tick)
            return None

    def affordance(self, view, egos) -> torch.Tensor:
        """The affordance vectors it publishes, of its rows `egos` of `view`: [B, M]."""
        return team_affordance(view, self.settings["rho"], self.settings["delta"], egos=egos)

    def command(self, tick: int, action: int) -> tuple[float, float]:
        """Its command for `tick`: the velocity of `action`, remembered by its motion."""
        vx, vy = ACTIONS[action].tolist()
        self.motion.command(tick, vx, vy)
        return vx, vy

    def policy_failed(self, exc: Exception, tick: int) -> str:
        """Its policy raised at `tick`: fall back to the one before it (or to standing
        still), and say so (returned, and kept in `events`)."""
        failed = self.policy_name
        self.policy_name, self.policy = self._previous if self._previous is not None else ("stay", Stay())
        self._previous = None
        text = f"policy {failed} raised {_one_line(exc)} at tick {tick}; falling back to {self.policy_name}"
        self.events.append((tick, text))
        self.log.error(text)
        if self._report is not None:
            self._report(tick, text)
        return text

    # ------------------------------------------------------------------ settings

    def check(self, changed: dict) -> str | None:
        """Why the settings `changed` are refused, or None (the swap they make is kept for
        apply()). A new policy is built, checked against the world, and asked once about
        the robot's current view: one that raises is refused."""
        self._pending = None
        known = robot_options(self.settings["policy"])
        try:
            for name, value in changed.items():
                if name in known:
                    known[name].validate(value, name)
            policy = changed.get("policy", self.policy_name)
            if "policy" in changed or any(o.name in changed for o in options_of(policy)):
                built = self._make(policy, changed)
                check_plays(built, self.dynamics.name, "this world")
                self._try(built, policy)
                self._pending = (policy, built)
        except AffordError as exc:
            return str(exc)
        return None

    def apply(self, changed: dict) -> str | None:
        """Take settings `changed`, checked by check(); the line to log when the policy
        changed."""
        self.settings.update(changed)
        if self._pending is None:
            return None
        self._previous = (self.policy_name, self.policy)
        self.policy_name, self.policy = self._pending
        self._pending = None
        return f"policy is now {self.policy_name}"

    def _make(self, name: str, changed: dict) -> Policy:
        values = {o.name: changed.get(o.name, self.settings.get(o.name, o.default)) for o in options_of(name)}
        return self._build(name, values)

    def _try(self, policy: Policy, name: str) -> None:
        """Ask `policy` about the current view once (then reset: it keeps nothing of it)."""
        if self.pose is None or self.targets is None:
            return
        tick = self.pose[0]
        heard = Heard(self.name, self.capability, self.pose, self.prev_pose, self.model.members(tick), self.targets, self.dynamics)
        view, ego, _ = team_view(*heard)
        try:
            policy.act(view, torch.tensor([ego]))
        except Exception as exc:  # noqa: BLE001 (a user's policy may raise anything)
            raise AffordError(f"policy {name} fails on this robot's view: {_one_line(exc)}") from None
        policy.reset()


def _one_line(exc: Exception) -> str:
    if isinstance(exc, PolicyError):  # a user's policy: what it raised, and where
        return exc.raised
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


class _Quiet:
    def info(self, _):
        pass

    warning = error = info
