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
        self.errors = torch.zeros(MAX_LAG + 1)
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
        self.errors.zero_()
        self._lag = 0
        self._unweighed.clear()

    def command(self, tick: int, vx: float, vy: float) -> None:
        self.sent[tick] = (vx, vy)
        self.sent.pop(tick - KEEP, None)

    def _commands(self, ticks) -> torch.Tensor:
        return torch.tensor([[self.sent.get(t, (0.0, 0.0)) for t in ticks]])  # [1, H, 2]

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
        lag = self.lag
        goal = now + lag
        here = self.poses[tick]
        before = self.poses.get(tick - 1, here)
        if goal <= tick:
            return here, before, tick, torch.zeros(0, 2)
        pos = torch.tensor([[here]])
        vel = (pos - torch.tensor([[before]])) / DT
        path = []
        for t in range(tick, goal):
            pos, vel = self.dynamics.integrate(pos, vel, self._commands([t - lag]))
            path.append(pos[0, 0])
        prev = path[-2].tolist() if len(path) > 1 else here
        return tuple(path[-1].tolist()), tuple(prev), goal, torch.stack(path)

    def visits_on(self, path: torch.Tensor, capability: float, targets) -> np.ndarray:
        """The targets' visited flags once this robot has gone along `path`."""
        visited = torch.as_tensor(targets.visited).unsqueeze(0)
        if len(path) == 0:
            return visited[0].numpy()
        target_positions = torch.as_tensor(targets.positions).unsqueeze(0)
        requirements = torch.as_tensor(targets.requirements).unsqueeze(0)
        # Algorithm 2 visits only within its radius of an affordable target: where no point
        # of the path comes that close, nothing changes.
        reach = self.dynamics.distances(path.view(1, -1, 2), target_positions)[0]  # [K, M]
        if not bool(((reach < VISIT_RADIUS) & (requirements[0] <= capability)).any()):
            return visited[0].numpy()
        # Alone on its path, at each point it visits its nearest affordable target when that
        # is near and unvisited. Whether it was visited decides only whether it is visited
        # anew, so the flags after the path are those before it and every point's near
        # nearest: Algorithm 2 on the K points at once, each against the flags before.
        k = len(path)
        capabilities = torch.full((k, 1), capability, dtype=requirements.dtype)
        _, winner, _, _ = visit_and_reward(
            reach.unsqueeze(1), capabilities, requirements.expand(k, -1), visited.expand(k, -1), torch.zeros(k, 1)
        )  # fmt: skip
        return (visited[0] | (winner >= 0).any(0)).numpy()


def weigh(motions: list[OwnMotion]) -> None:
    """Weigh the poses the motions have not weighed yet against every latency hypothesis:
    the oldest of each together, one integrate per world's dynamics for all of them."""
    while True:
        groups: dict[int, list[OwnMotion]] = {}
        for m in motions:
            if m._unweighed:
                groups.setdefault(id(m.dynamics), []).append(m)
        if not groups:
            return
        for group in groups.values():
            items = [m._unweighed.pop(0) for m in group]
            hypotheses = MAX_LAG + 1
            start = torch.tensor([[p1] * hypotheses for p1, _, _, _ in items])  # [R, L, 2]
            vel = (start - torch.tensor([[p2] * hypotheses for _, p2, _, _ in items])) / DT
            predicted, _ = group[0].dynamics.integrate(start, vel, torch.tensor([c for _, _, c, _ in items]))
            error = (predicted - torch.tensor([[xy] for _, _, _, xy in items])).norm(dim=-1)  # [R, L]
            spread = (error.max(dim=-1).values - error.min(dim=-1).values).tolist()
            for m, e, differ in zip(group, error, spread):
                if differ < 1e-6:
                    continue  # the predictions did not differ (a wall): no evidence
                m.errors.mul_(DECAY).add_(e)
                m._lag = int(m.errors.argmin())
