"""The robot node's teammate model: who is in the team, who to wait for, stale teammates,
episode restarts. Pure Python, fed the way the node feeds it."""

from afford_nodes.teammates import TeamModel, natural_key


def model_with(*names, stale_ticks=3):
    m = TeamModel("robot_0", stale_ticks=stale_ticks)
    for n in names:
        m.discover(n, 0)
    return m


def test_natural_order():
    assert sorted(["robot_10", "robot_2", "robot_1"], key=natural_key) == ["robot_1", "robot_2", "robot_10"]


def test_ego_is_never_a_teammate():
    m = model_with("robot_0", "robot_1")
    assert list(m.mates) == ["robot_1"]


def test_member_needs_capability_and_pose():
    m = model_with("robot_1")
    m.set_pose("robot_1", 0, 0.1, 0.2)
    assert m.members(0) == []  # no capability yet
    assert m.waiting_for(0) == ["robot_1"]
    m.set_capability("robot_1", 0.7)
    assert [t.name for t in m.members(0)] == ["robot_1"]
    assert m.waiting_for(0) == []


def test_waits_for_the_current_tick_pose_only():
    m = model_with("robot_1", "robot_2")
    for n in ("robot_1", "robot_2"):
        m.set_capability(n, 0.5)
        m.set_pose(n, 4, 0.0, 0.0)
    m.set_pose("robot_1", 5, 0.3, 0.0)
    assert m.waiting_for(5) == ["robot_2"]
    # robot_2's tick-4 pose still counts at tick 5 (not stale yet)
    assert [t.name for t in m.members(5)] == ["robot_1", "robot_2"]


def test_stale_teammate_drops_out_and_is_not_waited_for():
    m = model_with("robot_1", stale_ticks=3)
    m.set_capability("robot_1", 0.5)
    m.set_pose("robot_1", 2, 0.0, 0.0)
    assert [t.name for t in m.members(5)] == ["robot_1"]  # 3 ticks old: still in
    assert m.members(6) == []  # 4 ticks old: dropped
    assert m.waiting_for(6) == []


def test_a_pose_from_the_future_is_not_used_yet():
    m = model_with("robot_1")
    m.set_capability("robot_1", 0.5)
    m.set_pose("robot_1", 7, 0.0, 0.0)
    assert m.members(6) == []


def test_new_episode_forgets_old_poses_but_keeps_early_new_ones():
    m = model_with("robot_1", "robot_2")
    for n in ("robot_1", "robot_2"):
        m.set_capability(n, 0.5)
        m.set_pose(n, 30, 0.0, 0.0)
    m.set_pose("robot_2", 0, 0.5, 0.5)  # the new episode's tick 0 arrived before the ego's
    m.new_episode(0)
    assert m.mates["robot_1"].pose_tick is None
    assert (m.mates["robot_2"].pose_tick, m.mates["robot_2"].x) == (0, 0.5)
    assert m.waiting_for(0) == ["robot_1"]
    assert [t.name for t in m.members(0)] == ["robot_2"]
    assert m.mates["robot_1"].capability == 0.5  # capabilities survive episodes


def test_forget():
    m = model_with("robot_1")
    m.forget("robot_1")
    m.set_pose("robot_1", 0, 0.0, 0.0)  # a late message from a teammate that left
    assert m.mates == {}


def test_evidence_lowers_the_belief_of_a_mate_that_stands_on_a_target_it_claims():
    import numpy as np

    from sim_node.messages import Targets

    m = TeamModel("robot_0")
    for name, cap, (x, y) in [("robot_1", 0.9, (0.0, 0.0)), ("robot_2", 0.9, (0.5, 0.5)), ("robot_3", 0.2, (0.0, 0.0)),
                              ("robot_4", 0.9, (1.0, 1.0)), ("robot_5", 0.9, (0.0, 0.3))]:  # fmt: skip
        m.discover(name, 0)
        m.set_capability(name, cap)
        m.set_pose(name, 4, x, y)
    targets = Targets(
        4, np.array([[0.0, 0.01], [1.0, 1.0], [0.0, 0.5]], np.float32), np.array([0.5, 0.5, 0.5], np.float32),
        np.array([False, True, False]), np.array([-1, 2, -1]),
    )  # fmt: skip
    # robot_1 on target 0 it affords, unvisited: caught; robot_2 and robot_5 too far from theirs;
    # robot_3 does not claim it (0.2 < 0.5); robot_4 stands on a visited one
    lowered = m.observe(targets, visit_radius=0.05)
    assert [name for name, _ in lowered] == ["robot_1"]
    assert lowered[0][1] == float(np.nextafter(np.float32(0.5), np.float32(0))) == m.mates["robot_1"].believed
    assert m.mates["robot_2"].believed == 0.9 and m.observe(targets._replace(tick=5), 0.05) == []  # poses of another tick
    # a second robot weighing the same targets message (a container: the distances are remembered)
    other = TeamModel("robot_9")
    for name, cap, (x, y) in [("robot_1", 0.9, (0.0, 0.0)), ("robot_4", 0.9, (0.0, 0.5))]:
        other.discover(name, 0)
        other.set_capability(name, cap)
        other.set_pose(name, 4, x, y)
    assert m.observe(targets, 0.05) == []  # believed below the requirement now
    assert [name for name, _ in other.observe(targets, 0.05)] == ["robot_1", "robot_4"]  # robot_4 on target 2, new here


def _shared(egos, names, stale_ticks=3):
    from afford_nodes.teammates import TeamTable

    table = TeamTable()
    models = [TeamModel(ego, stale_ticks=stale_ticks, table=table) for ego in egos]
    for m in models:
        for n in names:
            m.discover(n, 0)
            m.set_capability(n, 0.5)
    return table, models


def test_robots_sharing_a_team_table_each_see_the_teammates_they_found_never_themselves():
    """A container's robots share one table of teammates (a pose set once is everyone's),
    but each sees only the teammates it discovered, without itself, and forgetting one is
    its own: the table lets go of a teammate when no robot holds it."""
    table, (a, b) = _shared(["robot_0", "robot_1"], ["robot_0", "robot_1", "robot_2"])
    assert sorted(a.mates) == ["robot_1", "robot_2"] and sorted(b.mates) == ["robot_0", "robot_2"]
    for name, x in [("robot_0", 0.1), ("robot_1", 0.2), ("robot_2", 0.3)]:
        table.set_pose(name, 0, x, 0.0)
    assert [m.name for m in a.members(0)] == ["robot_1", "robot_2"] and [m.name for m in b.members(0)] == ["robot_0", "robot_2"]
    assert a.members(0).shared is b.members(0).shared and (a.members(0).row, b.members(0).row) == (0, 1)
    assert not a.waits(0) and not b.waits(0)
    a.forget("robot_2")
    assert list(a.mates) == ["robot_1"] and "robot_2" in b.mates and [m.name for m in a.members(0)] == ["robot_1"]
    b.forget("robot_2")
    assert "robot_2" not in table.mates
    table.set_pose("robot_2", 1, 0.0, 0.0)  # a late pose of a teammate nobody holds
    assert "robot_2" not in table.mates and a.waiting_for(1) == ["robot_1"]


def test_a_robot_sharing_a_table_resumes_its_wait_only_while_the_poses_are_of_its_tick():
    """waits() resumes its scan where it stopped; with the table shared, a pose that another
    robot's message brought still makes a teammate done at the old tick awaited again."""
    table, (a, b) = _shared(["robot_0", "robot_1"], ["robot_0", "robot_1", "robot_2", "robot_3"])
    table.set_pose("robot_3", 3, 0.0, 0.0)
    for name in ("robot_0", "robot_1", "robot_2"):
        table.set_pose(name, 4, 0.0, 0.0)
    assert a.waits(4) and a.waiting_for(4) == ["robot_3"] and a._scan[1] == 2  # robot_1, robot_2 done
    table.set_pose("robot_3", 4, 0.0, 0.0)
    assert not a.waits(4) and not b.waits(4)
    table.set_pose("robot_2", 5, 0.0, 0.0)  # a pose of the next tick: robot_2 is awaited at 4 again
    assert a.waits(4) and a.waiting_for(4) == ["robot_2"]
    assert b.waits(5) and sorted(b.waiting_for(5)) == ["robot_0", "robot_3"]


def test_evidence_is_weighed_once_per_message_for_a_shared_table_and_told_to_each_robot():
    """The table weighs a targets message once (again only when a pose, a capability or a
    teammate changed); every robot is told of each belief lowered once, not of its own."""
    import numpy as np

    import afford_nodes.teammates as teammates
    from sim_node.messages import Targets

    table, (a, b) = _shared(["robot_0", "robot_1"], ["robot_0", "robot_1", "robot_2"])
    for name in ("robot_0", "robot_1", "robot_2"):
        table.set_pose(name, 4, 0.0, 0.0)
    table.set_pose("robot_2", 4, 0.9, 0.9)
    targets = Targets(4, np.array([[0.0, 0.01], [0.9, 0.9]], np.float32), np.array([0.4, 0.9], np.float32),
                      np.array([False, False]), np.array([-1, -1]))  # fmt: skip
    asked = []
    real = teammates._closest_targets
    teammates._closest_targets = lambda t, p: (asked.append(len(p)), real(t, p))[1]
    try:
        assert [n for n, _ in a.observe(targets, 0.05)] == ["robot_1"]  # robot_0 itself on target 0: not told
        assert [n for n, _ in b.observe(targets, 0.05)] == ["robot_0"]
        assert a.observe(targets, 0.05) == [] and b.observe(targets, 0.05) == [] and asked == [3]
        table.set_capability("robot_2", 0.95)  # robot_2 now claims target 1, on which it stands
        assert [n for n, _ in a.observe(targets, 0.05)] == [n for n, _ in b.observe(targets, 0.05)] == ["robot_2"]
        assert asked == [3, 3]
    finally:
        teammates._closest_targets = real
    assert a.mates["robot_2"] is b.mates["robot_2"] and a.mates["robot_2"].believed < 0.9


def test_views_of_robots_sharing_a_table_equal_the_views_from_their_own_models():
    """team_views builds the rows of robots whose members come from one table once
    (teammates.Members): the same view, rows and names as from a model of each one's own."""
    import numpy as np
    import torch

    from afford_nodes.view import Heard, team_views
    from sim_node.messages import Targets

    rng = np.random.default_rng(3)
    names = [f"robot_{i}" for i in (0, 1, 2, 5, 10, 11)]
    egos = ["robot_10", "robot_1", "robot_2"]
    caps = {n: float(rng.random()) for n in names}
    poses = {n: (float(rng.random()), float(rng.random())) for n in names}
    table, shared = _shared(egos, names)
    own = [TeamModel(ego) for ego in egos]
    for m in own:
        for n in names:
            m.discover(n, 0)
    for models in (shared, own):
        for m in models:
            for n in names:
                m.set_capability(n, caps[n])
                m.set_pose(n, 2, *poses[n])
    table.mates["robot_5"].bound = own[0].mates["robot_5"].bound = own[1].mates["robot_5"].bound = own[2].mates["robot_5"].bound = 0.01
    targets = Targets(2, rng.random((4, 2)).astype(np.float32), rng.random(4).astype(np.float32), np.zeros(4, bool), -np.ones(4, int))
    out = []
    for models in (shared, own):
        heard = [Heard(m.ego, 0.3 + k, (2, 0.1 * k, -0.2), (1, 0.0, 0.0), m.members(2), targets) for k, m in enumerate(models)]
        out.append(team_views(heard))
    (v1, rows1, names1), (v2, rows2, names2) = out
    assert all(type(m.members(2)).__name__ == "Members" for m in shared)
    assert rows1 == rows2 == [4, 1, 2] and names1 == names2
    for field in ("positions", "prev_positions", "capabilities"):
        assert torch.equal(getattr(v1, field), getattr(v2, field)), field
    assert v1.capabilities[0, 3].item() == np.float32(0.01)


def test_views_built_together_are_each_robots_own_stacked():
    """A container builds the views of the robots it decides together at once
    (view.team_views): each one's rows, names and numbers as its own team_view."""
    import numpy as np
    import torch
    from conftest import stack_views

    from afford_nodes.teammates import Teammate
    from afford_nodes.view import Heard, team_view, team_views
    from sim_node.messages import Targets

    rng = np.random.default_rng(5)
    heard = []
    for k, ego in enumerate(["robot_3", "robot_0", "robot_10"]):
        names = [n for n in ("robot_0", "robot_2", "robot_3", "robot_10") if n != ego]
        mates = [Teammate(n, 0, capability=float(rng.random()), pose_tick=4, x=float(rng.random()), y=float(rng.random())) for n in names]
        prev = (3, 0.1 * k, 0.2) if k != 1 else None
        targets = Targets(4, rng.random((5, 2)).astype(np.float32), (rng.random(5) + 0.1).astype(np.float32), rng.random(5) < 0.4, -np.ones(5, int))
        heard.append(Heard(ego, 0.3 + 0.1 * k, (4, 0.5, -0.5 * k), prev, mates, targets))
    view, rows, names = team_views(heard)
    alone = [team_view(*h) for h in heard]
    assert rows == [a[1] for a in alone] == [2, 0, 3] and names == [a[2] for a in alone]
    one = stack_views([a[0] for a in alone])
    for field in ("positions", "prev_positions", "capabilities", "target_positions", "requirements", "visited"):
        assert torch.equal(getattr(view, field), getattr(one, field)), field
    assert view.prev_positions[0, 2].tolist() == [0.0, 0.20000000298023224] and torch.equal(view.prev_positions[1], view.positions[1])


def test_a_discovery_server_client_that_would_hear_part_of_its_team_is_warned():
    from afford_nodes.graph import discovery_server_warning

    assert discovery_server_warning({}) is None  # simple discovery
    assert discovery_server_warning({"ROS_DISCOVERY_SERVER": "10.0.0.1:11811", "ROS_SUPER_CLIENT": "TRUE"}) is None
    assert discovery_server_warning({"ROS_DISCOVERY_SERVER": "10.0.0.1:11811", "ROS_SUPER_CLIENT": "1"}) is None
    for super_client in ("", "FALSE", "yes"):
        said = discovery_server_warning({"ROS_DISCOVERY_SERVER": "10.0.0.1:11811", "ROS_SUPER_CLIENT": super_client})
        assert said is not None and "ROS_SUPER_CLIENT=TRUE" in said
    # a robot told its teammates' names subscribes to them by name: it hears them all as a plain client
    assert discovery_server_warning({"ROS_DISCOVERY_SERVER": "10.0.0.1:11811"}, listed=True) is None


def _rows_by_sorting(h):
    """A robot's view rows the plain way: every robot's (name, x, y, capability), sorted."""
    rows = sorted([(m.name, m.x, m.y, m.believed) for m in h.mates] + [(h.ego, h.pose[1], h.pose[2], h.capability)],
                  key=lambda r: natural_key(r[0]))  # fmt: skip
    return rows, [r[0] for r in rows].index(h.ego)


def test_views_are_the_rows_of_the_team_in_name_order():
    """team_views fills its arrays in the order members() gives (sorting mates that come in
    another, as a replay's may): every robot's rows equal the plainly sorted ones, its own
    previous position in its row only, float32 as torch rounds them."""
    import random

    import numpy as np
    import torch

    from afford_nodes.view import Heard, team_views
    from sim_node import messages

    rng = random.Random(0)
    for _ in range(100):
        n, m = rng.randint(1, 25), rng.randint(1, 8)
        targets = messages.Targets(3, np.random.rand(m, 2).astype(np.float32), np.random.rand(m).astype(np.float32),
                                   np.random.rand(m) < 0.3, -np.ones(m, np.int64))  # fmt: skip
        names = [f"robot_{i}" for i in rng.sample(range(200), n)]
        poses = {name: (rng.uniform(-1, 1), rng.uniform(-1, 1)) for name in names}
        heard = []
        for ego in rng.sample(names, min(n, 5)):
            model = TeamModel(ego)
            for name in names:
                if name != ego:
                    model.discover(name, 0)
                    model.set_capability(name, rng.random())
                    model.set_pose(name, 3, *poses[name])
            mates = model.members(3)
            if rng.random() < 0.3:
                rng.shuffle(mates)
            prev = rng.choice([None, (2, 0.1, 0.2), (1, 0.3, 0.4)])
            heard.append(Heard(ego, rng.random(), (3, *poses[ego]), prev, mates, targets))
        view, egos, names_of = team_views(heard)
        for k, h in enumerate(heard):
            rows, row = _rows_by_sorting(h)
            assert egos[k] == row and names_of[k] == [r[0] for r in rows]
            xy = torch.tensor([[r[1], r[2]] for r in rows], dtype=torch.float32)
            assert torch.equal(view.positions[k], xy)
            assert torch.equal(view.capabilities[k], torch.tensor([r[3] for r in rows], dtype=torch.float32))
            if h.prev_pose is not None and h.prev_pose[0] == 2:
                xy[row] = torch.tensor(h.prev_pose[1:], dtype=torch.float32)
            assert torch.equal(view.prev_positions[k], xy)
