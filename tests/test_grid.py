"""The grid world (sim_node.grid): maps, distance fields against networkx, moves, visits
and makespan by hand, exclusive cells, grid scenarios and their errors, the five patterns."""

from __future__ import annotations

import json
from pathlib import Path

import networkx as nx
import numpy as np
import pytest
import torch
from conftest import REPO

from sim_node.errors import MapError, ScenarioError
from sim_node.grid import GridDynamics, from_obstacles, grid_graph, load_movingai, parse_movingai
from sim_node.grid_patterns import PATTERNS, generate_grid, save_grid
from sim_node.scenario import load, validate
from sim_node.world import make_world

MAPS = REPO / "ros2_ws" / "maps"
STAY, PX, NX, PY, NY = range(5)


def grid_scenario(robots, targets, width=5, height=4, obstacles=(), max_steps=50, **grid):
    """robots: [(x, y, capability)], targets: [(x, y, requirement)]."""
    return {
        "world": "grid",
        "grid": {"width": width, "height": height, "obstacles": [list(c) for c in obstacles], **grid},
        "robots": [{"name": f"robot_{i}", "x": x, "y": y, "capability": c} for i, (x, y, c) in enumerate(robots)],
        "targets": [{"x": x, "y": y, "requirement": a} for x, y, a in targets],
        "max_steps": max_steps,
    }


WALL = [(2, 0), (2, 1), (2, 2)]  # a wall with a gap in the bottom row of a 5 x 4 grid


# --------------------------------------------------------------------------- maps


def test_movingai_maps_load_with_their_sizes_and_cells():
    room = load_movingai(MAPS / "room-32-32-4.map")
    assert (room.width, room.height) == (32, 32)
    assert int(room.blocked.sum()) == 342  # '@' count of the file
    text = (MAPS / "room-32-32-4.map").read_text().splitlines()[4:]
    ys, xs = np.nonzero(room.blocked)
    assert all(text[y][x] == "@" for x, y in zip(xs[:50], ys[:50]))
    house = load_movingai(MAPS / "warehouse.map")  # no 'type octile' line; 'T' blocked
    assert (house.width, house.height) == (35, 21) and int(house.blocked.sum()) == 100


def test_movingai_crlf_and_free_characters():
    grid = parse_movingai("type octile\r\nheight 2\r\nwidth 3\r\nmap\r\n.G@\r\nTSW\r\n")
    assert grid.blocked.tolist() == [[False, False, True], [True, False, True]]


@pytest.mark.parametrize(
    "text, message",
    [
        ("type octile\nheight 2\nwidth 3\n.G@\n...\n", "line 4: expected 'type', 'height', 'width' or 'map', got '.G@'"),
        ("type octile\nheight 1\nwidth 1\n", "no 'map' line"),
        ("type octile\nwidth 3\nmap\n...\n...\n", "no 'height' line"),
        ("type octile\nheight two\nwidth 3\nmap\n...\n...\n", "height: expected a positive integer"),
        ("type octile\nheight 2\nwidth 3\nmap\n...\n", "height 2, but the map has 1 rows"),
        ("type octile\nheight 2\nwidth 3\nmap\n...\n....\n", "line 6: row has 4 characters"),
        ("type octile\nheight 2\nwidth 3\nmap\n...\n.x.\n", "line 6, column 2: unknown map character 'x'"),
        ("type hex\nheight 1\nwidth 1\nmap\n.\n", "type: expected 'octile'"),
        ("colour red\nheight 1\nwidth 1\nmap\n.\n", "line 1: expected 'type', 'height', 'width' or 'map'"),
    ],
)
def test_malformed_map_is_one_clear_error(text, message):
    with pytest.raises(MapError, match="bad.map: .*" + message.replace("(", r"\(")):
        parse_movingai(text, "bad.map")


# --------------------------------------------------------------------------- paths


@pytest.mark.parametrize("seed", range(4))
def test_distance_fields_equal_networkx_shortest_paths(seed):
    rng = np.random.default_rng(seed)
    w, h = int(rng.integers(5, 14)), int(rng.integers(5, 14))
    blocked = rng.random((h, w)) < 0.25
    grid = from_obstacles(w, h, [(x, y) for y, x in zip(*np.nonzero(blocked))])
    g = nx.grid_2d_graph(w, h)  # nodes (x, y)
    g.remove_nodes_from([(int(x), int(y)) for y, x in zip(*np.nonzero(blocked))])
    dyn = GridDynamics(grid)
    free = [(x, y) for x, y in g.nodes]
    sources = [free[k] for k in rng.choice(len(free), size=5, replace=False)]
    fields = dyn.fields([y * w + x for x, y in sources])
    for field, src in zip(fields, sources):
        ref = nx.single_source_shortest_path_length(g, src)
        for y in range(h):
            for x in range(w):
                expected = ref.get((x, y), np.inf)
                assert field[y * w + x] == expected, (src, (x, y))


def test_grid_graph_is_4_connected_without_blocked_cells():
    grid = from_obstacles(3, 2, [(1, 0)])
    a = grid_graph(grid).toarray()
    # cells: 0 1 2 / 3 4 5; (1, 0) = cell 1 blocked
    edges = {(i, j) for i, j in zip(*np.nonzero(a)) if i < j}
    assert edges == {(0, 3), (2, 5), (3, 4), (4, 5)}


def test_distances_and_steer_follow_the_wall_gap():
    s = validate(grid_scenario([(0, 0, 0.9)], [(4, 0, 0.5)], obstacles=WALL))
    w = make_world([s])
    assert w.view().distances().tolist() == [[[10.0]]]  # down 3, right 4, up 3
    actions = []
    while not bool(w.done.all()):
        a = w.dynamics.steer(w.positions, w.prev_positions, w.target_positions, torch.ones(1, 1, dtype=torch.bool))
        actions.append(int(a[0, 0]))
        w.step(a)
    assert actions == [PX, PY, PY, PY, PX, PX, PX, NY, NY, NY]  # ties: ACTIONS order
    assert int(w.visit_tick[0, 0]) == 10 and float(w.travel.sum()) == 10.0


# --------------------------------------------------------------------------- world


def test_moves_blocked_cells_edges_and_commands():
    s = validate(grid_scenario([(1, 0, 0.9), (0, 3, 0.9)], [(4, 3, 0.5)], obstacles=WALL))
    w = make_world([s])
    w.step(torch.tensor([[PX, NX]]))  # (1,0) -> (2,0) is blocked; (0,3) -> (-1,3) is off the grid
    assert w.positions.tolist() == [[[1.0, 0.0], [0.0, 3.0]]]
    w.step(torch.tensor([[[0.3, 0.6], [0.7, -0.7]]]))  # +y (larger component); tie: along x
    assert w.positions.tolist() == [[[1.0, 1.0], [1.0, 3.0]]]
    w.step(torch.tensor([[[0.45, 0.0], [-0.2, -0.49]]]))  # both components under 0.5: no move
    assert w.positions.tolist() == [[[1.0, 1.0], [1.0, 3.0]]]
    assert w.velocities.abs().sum() == 0


def test_makespan_counts_moves_and_start_cell_targets_count_at_zero():
    # robot_0 needs 3 moves to target 1, then 7 more to target 0: finishes at 10.
    # robot_1 starts on target 2 (visited at tick 0); it cannot afford the others.
    s = validate(
        grid_scenario(
            [(0, 0, 0.9), (4, 3, 0.35)], [(4, 0, 0.8), (0, 3, 0.4), (4, 3, 0.3)], obstacles=WALL, max_steps=30
        )
    )
    from policies.registry import make_policy
    from sim_node.episode import rollout

    result, _ = rollout(s, make_policy("greedy").act)
    assert result.visits == [[0, 2, 1], [3, 1, 0], [10, 0, 0]]
    assert (result.makespan, result.steps, result.travel) == (10, 10, 10.0)


def test_robots_share_cells_by_default_and_not_with_exclusive_cells():
    robots = [(0, 0, 0.9), (2, 0, 0.9), (1, 1, 0.9)]
    targets = [(4, 3, 0.5)]
    shared = make_world([validate(grid_scenario(robots, targets))])
    shared.step(torch.tensor([[PX, NX, NY]]))  # all three into (1, 0)
    assert shared.positions[0].tolist() == [[1.0, 0.0]] * 3
    excl = make_world([validate(grid_scenario(robots, targets, exclusive_cells=True))])
    excl.step(torch.tensor([[PX, NX, NY]]))  # the lowest index wins (1, 0)
    assert excl.positions[0].tolist() == [[1.0, 0.0], [2.0, 0.0], [1.0, 1.0]]
    excl.step(torch.tensor([[PX, NX, STAY]]))  # a swap is refused: both stay
    assert excl.positions[0].tolist() == [[1.0, 0.0], [2.0, 0.0], [1.0, 1.0]]
    excl.step(torch.tensor([[PY, STAY, NY]]))  # robot_0 (1,0) <-> robot_2 (1,1): a swap, both stay
    assert excl.positions[0].tolist() == [[1.0, 0.0], [2.0, 0.0], [1.0, 1.0]]
    excl.step(torch.tensor([[STAY, PY, NX]]))  # free cells: both move
    assert excl.positions[0].tolist() == [[1.0, 0.0], [2.0, 1.0], [0.0, 1.0]]
    excl.step(torch.tensor([[PY, NX, STAY]]))  # robot_0 and robot_1 both into (1, 1): the lower index wins
    assert excl.positions[0].tolist() == [[1.0, 1.0], [2.0, 1.0], [0.0, 1.0]]
    excl.step(torch.tensor([[PX, PY, PX]]))  # a chain: robot_1 leaves (2, 1), robot_0 follows, robot_2 too
    assert excl.positions[0].tolist() == [[2.0, 1.0], [2.0, 2.0], [1.0, 1.0]]
    excl.step(torch.tensor([[PY, STAY, PX]]))  # robot_0 into (2, 2) held by robot_1: refused, and so
    assert excl.positions[0].tolist() == [[2.0, 1.0], [2.0, 2.0], [1.0, 1.0]]  # robot_2's move into (2, 1)


# --------------------------------------------------------------------------- scenarios


def test_grid_scenario_round_trip_keeps_integer_cells(tmp_path):
    s = validate(grid_scenario([(0, 0, 0.9)], [(4, 3, 0.5)], obstacles=WALL))
    path = tmp_path / "s.json"
    save_grid(s, path)
    data = json.loads(path.read_text())
    assert data["robots"][0]["x"] == 0 and isinstance(data["robots"][0]["x"], int)
    assert data["grid"]["obstacles"] == [list(c) for c in WALL]
    assert load(path).to_dict() == s.to_dict()


def test_map_file_is_relative_to_the_scenario_file(tmp_path):
    (tmp_path / "maps").mkdir()
    (tmp_path / "maps" / "tiny.map").write_text("type octile\nheight 2\nwidth 3\nmap\n.@.\n...\n")
    data = grid_scenario([(0, 0, 0.9)], [(2, 0, 0.5)])
    data["grid"] = {"map_file": "maps/tiny.map"}
    (tmp_path / "s.json").write_text(json.dumps(data))
    s = load(tmp_path / "s.json")
    assert s.grid_map.blocked.tolist() == [[False, True, False], [False, False, False]]
    assert make_world([s]).view().distances().tolist() == [[[4.0]]]


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda d: d["robots"][0].update(x=2, y=1), r"robots\[0\]: robot on blocked cell \(2, 1\)"),
        (lambda d: d["targets"][0].update(x=2, y=0), r"targets\[0\]: target on blocked cell \(2, 0\)"),
        (lambda d: d["robots"][0].update(x=0.5), r"robots\[0\]\.x: expected an integer cell coordinate, got 0\.5"),
        (lambda d: d["targets"][0].update(x=5), r"targets\[0\]: cell \(5, 0\) is outside the 5 x 4 grid"),
        (lambda d: d["targets"][0].update(requirement=0.95), r"targets\[0\]\.requirement: 0\.95 exceeds every robot"),
        (lambda d: d["grid"]["obstacles"].append([1, 3]), r"targets\[0\]: cell \(4, 0\) cannot be reached by any robot that can afford it"),
        (lambda d: d["targets"].append({"x": 4, "y": 0, "requirement": 0.85}), r"targets\[1\]: can never be visited: .* targets\[0\] at the same"),
        (lambda d: d["grid"].update(depth=3), r"grid: unknown key 'depth'"),
        (lambda d: d["grid"].update(map_file="x.map"), r"grid: give either map_file or width/height/obstacles"),
        (lambda d: d["grid"].pop("width"), r"grid: missing key 'width'"),
        (lambda d: d["grid"]["obstacles"].append([9, 9]), r"grid\.obstacles\[3\]: cell \(9, 9\) is outside"),
        (lambda d: d.pop("grid"), r"grid: missing \(a grid world needs its grid object\)"),
    ],
)
def test_bad_grid_scenarios_fail_with_one_clear_error(change, message):
    data = grid_scenario([(0, 0, 0.9), (0, 3, 0.4)], [(4, 0, 0.8)], obstacles=WALL)
    change(data)
    with pytest.raises(ScenarioError, match=message):
        validate(data, source="s.json")


@pytest.mark.parametrize("world", ["grid", "continuous"])
def test_two_targets_at_one_place_are_each_done_by_a_robot_that_can_complete_it(world):
    """Two tasks at one place needing different capabilities: the visit rule (closest
    affordable target, lower index on ties) has the strong robot take the demanding one
    (listed first) and leaves the other to the weak robot; every planner plans so, and
    the strong robot goes on to its next target instead of waiting on the shared cell."""
    from policies.registry import POLICY_NAMES, make_policy
    from sim_node.episode import rollout

    data = grid_scenario([(0, 0, 0.9), (0, 2, 0.5)], [(4, 1, 0.8), (4, 1, 0.4), (4, 3, 0.85)], max_steps=40)
    if world == "continuous":
        data.pop("grid")
        data["world"] = "continuous"
        for e in data["robots"] + data["targets"]:  # cells as arena points, 0.4 apart
            e["x"], e["y"] = -0.8 + 0.4 * e["x"], -0.6 + 0.4 * e["y"]
    s = validate(data)
    for name in (p for p in POLICY_NAMES if p != "mappo"):
        result, _ = rollout(s, make_policy(name).act)
        assert result.targets_completed == 3, name
        assert {j: r for _, j, r in result.visits} == {0: 0, 1: 1, 2: 0}, name
    reordered = dict(data, targets=[data["targets"][1], data["targets"][0], data["targets"][2]])
    with pytest.raises(ScenarioError, match=r"targets\[1\]: can never be visited: .* targets\[0\] at the same position"):
        validate(reordered, source="s.json")


def test_completable_under_the_visit_rule():
    from sim_node.rewards import completable, shares_positions

    caps = torch.tensor([[0.9, 0.5, 0.3]])
    reqs = torch.tensor([[0.8, 0.4, 0.2, 0.3]])
    xy = torch.tensor([[[1.0, 1.0], [1.0, 1.0], [2.0, 0.0], [1.0, 1.0]]])  # 0, 1 and 3 share a cell
    assert shares_positions(xy) and not shares_positions(xy[:, 1:3])
    assert completable(caps, reqs, xy)[0].tolist() == [
        [True, False, True, False],  # affords 0 first there
        [False, True, True, False],  # affords 1 first there
        [False, False, True, True],  # affords only 3 there
    ]


def test_unreachable_for_the_capable_robot_only():
    # The weak robot can reach the target but cannot afford it; the strong one is walled off.
    data = grid_scenario([(0, 0, 0.9), (4, 3, 0.4)], [(4, 0, 0.8)], obstacles=WALL + [(2, 3)])
    with pytest.raises(ScenarioError, match=r"cannot be reached by any robot that can afford it.*capable robots: 1"):
        validate(data, source="s.json")


def test_bad_map_file_in_a_scenario_names_both(tmp_path):
    (tmp_path / "bad.map").write_text("type octile\nheight 1\nwidth 2\nmap\n.?\n")
    data = grid_scenario([(0, 0, 0.9)], [(1, 0, 0.5)])
    data["grid"] = {"map_file": "bad.map"}
    with pytest.raises(MapError, match=r"s\.json: grid\.map_file: .*bad\.map: line 5, column 2: unknown map character"):
        validate(data, source="s.json", base_dir=tmp_path)
    data["grid"] = {"map_file": "missing.map"}
    with pytest.raises(MapError, match=r"missing\.map: cannot read map file"):
        validate(data, source="s.json", base_dir=tmp_path)


# --------------------------------------------------------------------------- patterns


@pytest.mark.parametrize("pattern", PATTERNS)
def test_patterns_are_seeded_feasible_and_distinct(pattern):
    a = generate_grid(pattern, 6, 12, 24, 20, obstacles=0.15, seed=5)
    b = generate_grid(pattern, 6, 12, 24, 20, obstacles=0.15, seed=5)
    c = generate_grid(pattern, 6, 12, 24, 20, obstacles=0.15, seed=6)
    assert a.to_dict() == b.to_dict() and a.to_dict() != c.to_dict()
    cells = [(t.x, t.y) for t in a.targets]
    assert len(set(cells)) == 12
    assert not {(r.x, r.y) for r in a.robots} & set(cells)
    d = make_world([a]).view().distances()[0]  # every robot reaches every target
    assert torch.isfinite(d).all()
    assert max(t.requirement for t in a.targets) <= max(r.capability for r in a.robots)


def test_pattern_regions():
    w, h = 32, 32
    per = generate_grid("perimeter", 4, 20, w, h, seed=1)
    assert all(min(t.x, t.y, w - 1 - t.x, h - 1 - t.y) < 2 for t in per.targets)
    cor = generate_grid("corridor", 4, 20, w, h, seed=1)
    xs, ys = {t.x for t in cor.targets}, {t.y for t in cor.targets}
    assert min(max(xs) - min(xs), max(ys) - min(ys)) < 3  # a band 3 cells wide
    uni = generate_grid("uniform", 4, 20, w, h, seed=1)
    assert max(t.x for t in uni.targets) - min(t.x for t in uni.targets) > 10


def test_quadrant_and_clustered_bundle_high_requirements():
    for seed in range(3):
        s = generate_grid("quadrant", 5, 16, 32, 32, seed=seed)
        reqs = np.array([t.requirement for t in s.targets])
        top = max(r.capability for r in s.robots)
        high = reqs >= top - (top - 0.3) / 3
        quads = {(t.x >= 16, t.y >= 16) for t, hi in zip(s.targets, high) if hi}
        assert high.any() and len(quads) == 1  # all high-requirement targets share a quadrant
        others = {(t.x >= 16, t.y >= 16) for t, hi in zip(s.targets, high) if not hi}
        assert not quads & others
        c = generate_grid("clustered", 5, 16, 32, 32, seed=seed)
        pts = np.array([[t.x, t.y] for t in c.targets], dtype=float)
        creq = np.array([t.requirement for t in c.targets])
        ctop = max(r.capability for r in c.robots)
        chigh = creq >= ctop - (ctop - 0.3) / 3
        if chigh.sum() >= 2:  # high ones sit closer together than the spread of all targets
            spread = lambda p: np.linalg.norm(p - p.mean(0), axis=1).mean()  # noqa: E731
            assert spread(pts[chigh]) < spread(pts)
    loose = generate_grid("quadrant", 5, 16, 32, 32, seed=0, bundle=False)
    assert loose.to_dict() != generate_grid("quadrant", 5, 16, 32, 32, seed=0).to_dict()


def test_pattern_on_a_movingai_map(tmp_path):
    s = generate_grid("clustered", 4, 10, map_file=MAPS / "maze-32-32-2.map", seed=2)
    grid = load_movingai(MAPS / "maze-32-32-2.map")
    assert all(grid.free(int(t.x), int(t.y)) for t in s.targets)
    save_grid(s, tmp_path / "s.json")
    written = json.loads((tmp_path / "s.json").read_text())["grid"]["map_file"]
    assert not Path(written).is_absolute()
    assert load(tmp_path / "s.json").to_dict() == s.to_dict()
