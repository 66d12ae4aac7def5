"""Where a robot is when its command takes effect, from poses that come late.

A robot hears its own pose some ticks late (a slow link) and its commands reach the
world some ticks late too. Steering from the stale pose overshoots and circles its
targets; so the robot predicts (a Smith predictor): it carries its last pose forward
through the world's own dynamics with the commands it sent, to the tick at which the
command it sends now will act, and marks the targets it will have visited on the way
(Algorithm 2, the world's own rule: rewards.visit_and_reward): otherwise, for the ticks
the link holds, it would go on steering to a target it has already done.

The command latency is not told to the robot; it is read off its own poses. The step
from tick t-1 to t applied the command sent d ticks before, for the d the link has: each
new pose is compared with the pose each hypothesis d = 0..MAX_LAG predicts, and the
hypothesis with the least (decayed) error is the estimate. With no delay, d = 0 and a
pose of the targets' tick, nothing changes: lockstep play is exactly as before.

A pose is weighed when the estimate is next read, not when it comes, so that a container
weighs the poses of all the robots it is about to decide for in one batched integrate
(weigh(), team_hub): the same numbers as one robot at a time, in the same order.
"""

from __future__ import annotations

import numpy as np
import torch

from sim_node.dynamics import DT
from sim_node.rewards import VISIT_RADIUS, visit_and_reward

MAX_LAG = 8  # ticks of command latency it can find; a longer one is carried as 8
KEEP = 64  # ticks of history kept
DECAY = 0.8  # weight of the older errors


class OwnMotion:
    def __init__(self, dynamics):
        self.dynamics = dynamics
        self.poses: dict[int, tuple[float, float]] = {}  # tick -> own position heard
        self.sent: dict[int, tuple[float, float]] = {}  # tick answered -> command sent
        self.errors = np.zeros(MAX_LAG + 1, dtype=np.float32)  # decayed error of each latency hypothesis
        self._lag = 0
        self._unweighed: list[tuple] = []  # (previous two positions, commands by hypothesis, position), oldest first

    @property
    def lag(self) -> int:
        """The estimated command latency (ticks), every pose heard weighed."""
        if self._unweighed:
            weigh([self])
        return self._lag

    def reset(self) -> None:
        self.poses.clear()
        self.sent.clear()
        self.errors = np.zeros(MAX_LAG + 1, dtype=np.float32)
        self._lag = 0
        self._unweighed.clear()

    def command(self, tick: int, vx: float, vy: float) -> None:
        self.sent[tick] = (vx, vy)
        self.sent.pop(tick - KEEP, None)

    def pose(self, tick: int, x: float, y: float) -> None:
        """Its own pose of `tick`; with the two before it, it tells the latency."""
        self.poses[tick] = (x, y)
        self.poses.pop(tick - KEEP, None)
        p1, p2 = self.poses.get(tick - 1), self.poses.get(tick - 2)
        if p1 is None or p2 is None:
            return
        commands = [self.sent.get(tick - 1 - d, (0.0, 0.0)) for d in range(MAX_LAG + 1)]
        if len(set(commands)) == 1:
            return  # the same command whatever the latency: no evidence (and no tensor work)
        self._unweighed.append((p1, p2, commands, (x, y)))

    def predict(self, tick: int, now: int):
        """(position, previous position, their tick, path) when a command sent at `now`
        acts, from its pose of `tick` (and the one before, for its velocity); path: the
        positions [K, 2] it passes after `tick`, up to that one."""
        return predict_together([(self, tick, now)])[0]

    def visits_on(self, path: torch.Tensor, capability: float, targets) -> np.ndarray:
        """The targets' visited flags once this robot has gone along `path`."""
        return visits_together([(self.dynamics, path, capability, targets)])[0]

    def reckon(self, tick: int, now: int, capability: float, targets):
        """((tick, x, y), (tick - 1, x, y), targets) to answer `now` from: where it will be
        when that command acts, from its pose of `tick`, and the targets as it will have
        visited them by then."""
        return reckon_together([(self, tick, now, capability, targets)])[0]


def reckon_together(requests: list[tuple]) -> list[tuple]:
    """OwnMotion.reckon of several robots (motion, tick, now, capability, targets): a
    container's robots that fall behind predict together, one integrate a tick for all of
    them and one distance check for all their paths, instead of a few dozen small torch
    calls each (18% of a 25-robot container's time at 100 robots on 4 hosts, measured);
    the same numbers as one by one (the rows are independent: each robot moves alone)."""
    predicted = predict_together([(m, tick, now) for m, tick, now, _, _ in requests])
    visits = visits_together([(m.dynamics, path, c, t) for (m, _, _, c, t), (_, _, _, path) in zip(requests, predicted)])
    return [
        ((at, x, y), (at - 1, px, py), targets._replace(visited=v))
        for ((x, y), (px, py), at, _), v, (_, _, _, _, targets) in zip(predicted, visits, requests)
    ]


def predict_together(requests: list[tuple]) -> list[tuple]:
    """OwnMotion.predict(tick, now) of several motions (motion, tick, now), each world's
    dynamics integrating all of them at once, tick after tick."""
    out: list = [None] * len(requests)
    groups: dict[int, list] = {}
    for k, (m, tick, now) in enumerate(requests):
        lag = m.lag
        here = m.poses[tick]
        before = m.poses.get(tick - 1, here)
        if now + lag <= tick:
            out[k] = (here, before, tick, torch.zeros(0, 2))
        else:
            groups.setdefault(id(m.dynamics), []).append((k, m, tick, lag, now + lag, here, before))
    for group in groups.values():
        pos = torch.tensor([[here] for *_, here, _ in group])  # [R, 1, 2]: one robot a row
        vel = (pos - torch.tensor([[before] for *_, before in group])) / DT
        steps, dynamics = max(goal - tick for _, _, tick, _, goal, _, _ in group), group[0][1].dynamics
        path = []
        for s in range(steps):  # (a row past its goal goes on moving: not read)
            commands = torch.tensor([[m.sent.get(tick + s - lag, (0.0, 0.0))] for _, m, tick, lag, *_ in group])
            pos, vel = dynamics.integrate(pos, vel, commands)
            path.append(pos[:, 0])
        paths = torch.stack(path, dim=1)  # [R, steps, 2]
        for row, (k, _, tick, _, goal, here, _) in enumerate(group):
            own = paths[row, : goal - tick]
            prev = own[-2].tolist() if len(own) > 1 else here
            out[k] = (tuple(own[-1].tolist()), tuple(prev), goal, own)
    return out


def visits_together(requests: list[tuple]) -> list[np.ndarray]:
    """The targets' visited flags after each path (dynamics, path [K, 2], capability,
    targets): OwnMotion.visits_on of each, the paths that come near no target they could
    visit found in one distance computation per world and targets."""
    out: list = [None] * len(requests)
    groups: dict[tuple, list] = {}
    for k, (dynamics, path, _, targets) in enumerate(requests):
        if len(path) == 0:
            out[k] = np.asarray(targets.visited)
        else:
            groups.setdefault((id(dynamics), id(targets)), []).append(k)
    for members in groups.values():
        dynamics, _, _, targets = requests[members[0]]
        target_positions = torch.as_tensor(targets.positions).unsqueeze(0)
        requirements = torch.as_tensor(targets.requirements)
        longest = max(len(requests[k][1]) for k in members)
        # each path padded with its own last point, which changes none of its distances' minima
        padded = torch.stack([_pad(requests[k][1], longest) for k in members])  # [R, K, 2]
        reach = dynamics.distances(padded, target_positions)  # [R, K, M]
        capabilities = torch.tensor([requests[k][2] for k in members], dtype=requirements.dtype)
        near = ((reach < VISIT_RADIUS) & (requirements <= capabilities.view(-1, 1, 1))).flatten(1).any(1).tolist()
        visited = np.asarray(targets.visited)
        # Algorithm 2 visits only within its radius of an affordable target: where no point
        # of a path comes that close, nothing changes; the others' points in one call.
        close = [(row, k) for row, k in enumerate(members) if near[row]]
        for k in members:
            out[k] = visited
        if close:
            points = [reach[row, : len(requests[k][1])] for row, k in close]
            flags = _visits_near(points, [requests[k][2] for _, k in close], requirements, visited)
            for (_, k), f in zip(close, flags):
                out[k] = f
    return out


def _pad(path: torch.Tensor, length: int) -> torch.Tensor:
    return torch.cat([path, path[-1:].expand(length - len(path), -1)]) if len(path) < length else path


def _visits_near(reaches: list[torch.Tensor], capabilities: list[float], requirements: torch.Tensor, visited: np.ndarray) -> list[np.ndarray]:
    """The flags after each robot's path (its distances to the targets at each point,
    reach [K, M], and its capability). Alone on its path, at each point a robot visits its
    nearest affordable target when that is near and unvisited. Whether it was visited
    decides only whether it is visited anew, so the flags after the path are those before
    it and every point's near nearest: Algorithm 2 on each point at once, each against the
    flags before, and the points of all the robots in one call (the rows are independent:
    the same numbers as robot by robot; a container's robots that fall behind had a call
    each, 12% of its time at 100 robots on 4 hosts, measured)."""
    counts = [len(r) for r in reaches]
    flags = torch.as_tensor(visited).unsqueeze(0)
    points = sum(counts)
    caps = torch.tensor([c for c, k in zip(capabilities, counts) for _ in range(k)], dtype=requirements.dtype).view(points, 1)
    _, winner, _, _ = visit_and_reward(
        torch.cat(reaches).unsqueeze(1), caps, requirements.unsqueeze(0).expand(points, -1), flags.expand(points, -1),
        torch.zeros(points, 1),
    )  # fmt: skip
    done = winner >= 0  # [P, M]
    return [(flags[0] | part.any(0)).numpy() for part in done.split(counts)]


def weigh(motions: list[OwnMotion]) -> None:
    """Weigh the poses the motions have not weighed yet against every latency hypothesis:
    the oldest of each together, one integrate per world's dynamics for all of them, and
    their errors decayed and summed as one array (per-motion torch calls add up over a
    container's robots). A motion listed twice is weighed once (a hub behind its executor
    can hold one robot ready for two ticks)."""
    hypotheses = MAX_LAG + 1
    motions = list({id(m): m for m in motions}.values())
    while True:
        groups: dict[int, list[OwnMotion]] = {}
        for m in motions:
            if m._unweighed:
                groups.setdefault(id(m.dynamics), []).append(m)
        if not groups:
            return
        for group in groups.values():
            items = [m._unweighed.pop(0) for m in group]
            shape = (len(items), hypotheses, 2)
            p1 = torch.tensor([p1 for p1, _, _, _ in items]).unsqueeze(1)  # [R, 1, 2], every hypothesis's start
            vel = (p1 - torch.tensor([p2 for _, p2, _, _ in items]).unsqueeze(1)) / DT
            commands = torch.tensor([c for _, _, c, _ in items])  # [R, L, 2]
            # each hypothesis a row of its own, [R * L, 1, 2]: a world with contacts
            # (MpeDynamics) must not push one robot's hypotheses apart as if they were robots
            alone = (-1, 1, 2)
            predicted, _ = group[0].dynamics.integrate(p1.expand(shape).reshape(alone), vel.expand(shape).reshape(alone), commands.view(alone))
            error = (predicted.view(shape) - torch.tensor([[xy] for _, _, _, xy in items])).norm(dim=-1).numpy()  # [R, L]
            # where the predictions did not differ (a wall) there is no evidence
            evidence = error.max(axis=-1) - error.min(axis=-1) >= 1e-6
            summed = np.stack([m.errors for m in group]) * np.float32(DECAY) + error
            lags = summed.argmin(axis=-1).tolist()
            for m, row, lag, weighed in zip(group, summed, lags, evidence.tolist()):
                if weighed:
                    m.errors, m._lag = row, lag
