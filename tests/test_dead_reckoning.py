"""A robot's own motion over a slow link (afford_nodes/dead_reckoning.py): the command
latency it estimates, the pose it predicts, and the targets visited on the way; several
robots together the same as one by one."""

from __future__ import annotations

import pytest


def test_dead_reckoning_finds_the_command_latency_and_where_the_robot_will_be():
    """A robot whose commands act 3 ticks after it sends them and whose own pose comes 2
    ticks late (dead_reckoning.OwnMotion): from its poses and commands alone it finds the
    latency, and predicts where it will be when the command it sends now acts, as the
    world has it; with no latency it changes nothing."""
    from types import SimpleNamespace

    import numpy as np
    import pytest
    import torch

    from afford_nodes.dead_reckoning import OwnMotion
    from sim_node.dynamics import ACTIONS, ContinuousDynamics

    lag, late, ticks = 3, 2, 80
    rng = torch.Generator().manual_seed(0)
    sent = {t: ACTIONS[int(torch.randint(len(ACTIONS), (1,), generator=rng))].tolist() for t in range(ticks)}
    pos, vel, truth = torch.zeros(1, 1, 2), torch.zeros(1, 1, 2), []
    for t in range(ticks + lag + 1):  # the world applies at step t the command sent at t - lag
        truth.append(tuple(pos[0, 0].tolist()))
        pos, vel = ContinuousDynamics.integrate(pos, vel, torch.tensor([[sent.get(t - lag, [0.0, 0.0])]]))
    motion = OwnMotion(ContinuousDynamics)
    right = 0
    for now in range(late, ticks):
        motion.pose(now - late, *truth[now - late])  # what it hears at tick `now`
        where, before, at, path = motion.predict(now - late, now)
        if now > 30:
            assert motion.lag == lag and at == now + lag
            assert where == pytest.approx(truth[at], abs=1e-5) and before == pytest.approx(truth[at - 1], abs=1e-5)
            assert torch.allclose(path, torch.tensor(truth[now - late + 1 : at + 1]), atol=1e-5)
            right += 1
        motion.command(now, *sent[now])
    assert right == ticks - 31

    still = OwnMotion(ContinuousDynamics)  # no latency: its own pose, as heard
    for t in range(10):
        still.pose(t, 0.1 * t, 0.0)
        still.command(t, 1.0, 0.0)
    where, before, at, path = still.predict(9, 9)
    assert still.lag == 0 and (where, before, at, len(path)) == ((0.9, 0.0), (0.8, 0.0), 9, 0)

    # the targets it will have visited on the way, by the world's rule (its closest
    # affordable target within delta): the one on its path it can afford, not the other
    targets = SimpleNamespace(
        positions=np.array([[0.5, 0.0], [0.5, 0.05], [-0.5, 0.0]], dtype=np.float32),
        requirements=np.array([0.4, 0.9, 0.1], dtype=np.float32), visited=np.array([False, False, False]),
    )  # fmt: skip
    line = torch.tensor([[0.1 * k, 0.0] for k in range(1, 8)])
    assert still.visits_on(line, 0.5, targets).tolist() == [True, False, False]
    assert still.visits_on(line[:3], 0.5, targets).tolist() == [False, False, False]


def test_the_targets_visited_on_a_path_are_algorithm_2_point_by_point():
    """OwnMotion.visits_on takes Algorithm 2 at every point of the path at once; the flags
    equal those of the rule applied point after point, on random paths near targets."""
    from types import SimpleNamespace

    import torch

    from afford_nodes.dead_reckoning import OwnMotion
    from sim_node.dynamics import ContinuousDynamics
    from sim_node.rewards import visit_and_reward

    g = torch.Generator().manual_seed(4)
    motion, changed = OwnMotion(ContinuousDynamics), 0
    for _ in range(300):
        m, k = int(torch.randint(1, 7, (1,), generator=g)), int(torch.randint(1, 5, (1,), generator=g))
        positions = torch.rand(m, 2, generator=g) * 0.4
        targets = SimpleNamespace(
            positions=positions.numpy(), requirements=(torch.rand(m, generator=g) * 0.8 + 0.1).numpy(),
            visited=(torch.rand(m, generator=g) < 0.3).numpy(),
        )  # fmt: skip
        capability = float(torch.rand(1, generator=g))
        path = torch.rand(k, 2, generator=g) * 0.4  # within the targets' square: visits happen
        visited = torch.as_tensor(targets.visited).unsqueeze(0)
        for p in path:  # the rule point after point
            dist = ContinuousDynamics.distances(p.view(1, 1, 2), positions.unsqueeze(0))
            caps = torch.tensor([[capability]])
            _, _, visited, _ = visit_and_reward(dist, caps, torch.as_tensor(targets.requirements).unsqueeze(0), visited, torch.zeros(1, 1))
        together = motion.visits_on(path, capability, targets)
        assert together.tolist() == visited[0].tolist()
        changed += together.tolist() != targets.visited.tolist()
    assert changed > 50  # most cases visit something: the comparison is not of unchanged flags


def test_dead_reckoning_weighs_several_robots_poses_together_as_one_by_one():
    """A container weighs its robots' own poses in one batch (dead_reckoning.weigh): the
    same errors and latency estimates, bit for bit, as each robot weighing its own, also
    with a robot twice in the batch (a container's hub can hold one robot ready for two
    ticks when its executor is behind)."""
    import torch

    from afford_nodes.dead_reckoning import OwnMotion, weigh
    from sim_node.dynamics import ACTIONS, ContinuousDynamics

    rng = torch.Generator().manual_seed(3)
    alone = [OwnMotion(ContinuousDynamics) for _ in range(4)]
    together = [OwnMotion(ContinuousDynamics) for _ in range(4)]
    for t in range(40):
        for k in range(4):
            x, y = (torch.rand(2, generator=rng) * 2 - 1).tolist()
            command = ACTIONS[int(torch.randint(len(ACTIONS), (1,), generator=rng))].tolist()
            for m in (alone[k], together[k]):
                m.pose(t, x, y)
                m.command(t, *command)
            assert alone[k].lag >= 0  # reading the estimate weighs this robot's pose alone
        if t % 3 == 0:  # the others hold several poses each, weighed in order, together
            weigh(together + together[:2])
    weigh(together)
    for a, b in zip(alone, together):
        assert a.errors.tobytes() == b.errors.tobytes() and a.lag == b.lag
    assert any(m.errors.sum() > 0 for m in alone)


@pytest.mark.parametrize("world", ["continuous", "grid"])
def test_dead_reckoning_of_several_robots_together_equals_one_by_one(world):
    """A container's robots that answer from a predicted pose predict together
    (dead_reckoning.reckon_together): the same poses, paths and visited flags, bit for bit,
    as each robot's own reckon, for robots of different latencies, histories and horizons,
    some with nothing to predict, some passing targets they visit."""
    from types import SimpleNamespace

    import numpy as np
    import torch

    from afford_nodes.dead_reckoning import OwnMotion, reckon_together, weigh
    from sim_node.dynamics import ACTIONS, ContinuousDynamics

    if world == "grid":
        from sim_node.grid import GridDynamics, GridMap

        dynamics = GridDynamics(GridMap(np.zeros((12, 12), dtype=bool)))
        scale, offset, drift = 1.0, 2.0, 0.0  # whole cells
    else:
        dynamics, scale, offset, drift = ContinuousDynamics, 0.08, 0.0, 0.008
    g = torch.Generator().manual_seed(11)

    class Targets(SimpleNamespace):
        def _replace(self, **kw):
            return Targets(**{**vars(self), **kw})

    moved = visited = 0
    for _ in range(30):
        m = int(torch.randint(3, 9, (1,), generator=g))
        targets = Targets(
            positions=(torch.randint(0, 8, (m, 2), generator=g) * scale + offset).float().numpy(),
            requirements=(torch.rand(m, generator=g) * 0.8 + 0.1).numpy(),
            visited=(torch.rand(m, generator=g) < 0.3).numpy(),
        )  # fmt: skip
        motions, requests = [], []
        for r in range(6):
            motion = OwnMotion(dynamics)
            start = (torch.randint(0, 8, (2,), generator=g) * scale + offset).float()
            ticks = int(torch.randint(3, 20, (1,), generator=g))
            for t in range(ticks):
                motion.pose(t, *(start + t * drift * (r % 3)).tolist())
                motion.command(t, *ACTIONS[int(torch.randint(len(ACTIONS), (1,), generator=g))].tolist())
            motion.errors[int(torch.randint(0, 5, (1,), generator=g))] = -1.0  # a latency of 0 to 4
            weigh([motion])
            motion._lag = int(motion.errors.argmin())
            tick = ticks - 1
            now = tick + int(torch.randint(0, 4, (1,), generator=g)) * (r != 0)  # robot 0: maybe nothing to predict
            motions.append(motion)
            requests.append((motion, tick, now, float(torch.rand(1, generator=g)), targets))
        together = reckon_together(requests)
        for (motion, tick, now, capability, t), (pose, prev, after) in zip(requests, together):
            alone = motion.reckon(tick, now, capability, t)
            assert alone[0] == pose and alone[1] == prev
            assert np.array_equal(alone[2].visited, after.visited)
            moved += pose[0] > tick
            visited += not np.array_equal(after.visited, t.visited)
    assert moved > 60 and visited > 5  # predictions and visits on the way, not only poses as heard
