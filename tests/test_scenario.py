"""Scenarios (sim_node.scenario): seeded generation, the JSON file contract, and the
error messages for bad files (each must name the problem and the field)."""

from __future__ import annotations

import copy
import json

import pytest
import torch

from sim_node.errors import AffordError, ScenarioError
from sim_node.scenario import (
    CAPABILITY_RANGE,
    Scenario,
    generate_continuous,
    load,
    sample_continuous,
    save,
    validate,
)

GOOD = {
    "world": "continuous",
    "robots": [
        {"name": "robot_0", "x": 0.1, "y": -0.4, "capability": 0.72},
        {"name": "robot_1", "x": -0.5, "y": 0.3, "capability": 0.45},
    ],
    "targets": [
        {"x": 0.5, "y": 0.5, "requirement": 0.61},
        {"x": -0.2, "y": 0.9, "requirement": 0.3},
    ],
    "max_steps": 200,
    "seed": 7,
}


def good():
    return copy.deepcopy(GOOD)


def write(tmp_path, data, name="s.json"):
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return path


# --------------------------------------------------------------------------- generation


def test_same_seed_same_scenario():
    assert generate_continuous(5, 5, seed=3) == generate_continuous(5, 5, seed=3)


def test_different_seed_different_scenario():
    a, b = generate_continuous(5, 5, seed=3), generate_continuous(5, 5, seed=4)
    assert a.robots != b.robots
    assert a.targets != b.targets
    assert (a.seed, b.seed) == (3, 4)


def test_generated_shape_names_and_max_steps():
    s = generate_continuous(4, 6, seed=1, max_steps=77)
    assert s.world == "continuous"
    assert s.robot_names == ["robot_0", "robot_1", "robot_2", "robot_3"]
    assert len(s.targets) == 6
    assert s.max_steps == 77


def test_generated_values_in_range_and_every_target_affordable():
    lo, hi = CAPABILITY_RANGE
    assert (lo, hi) == (0.3, 1.0)
    for seed in range(100):
        s = generate_continuous(5, 5, seed=seed)
        caps = [r.capability for r in s.robots]
        assert all(lo <= c <= hi for c in caps)
        assert all(t.requirement > 0 for t in s.targets)
        # Every target affordable, also in float32 as the world compares.
        top = torch.tensor(caps, dtype=torch.float32).max()
        assert all(torch.tensor(t.requirement, dtype=torch.float32) <= top for t in s.targets)
        assert all(abs(r.x) <= 1 and abs(r.y) <= 1 for r in s.robots)
        assert all(abs(t.x) <= 0.95 and abs(t.y) <= 0.95 for t in s.targets)


def test_sampled_batches_uniform_and_affordable():
    g = torch.Generator().manual_seed(0)
    pos, cap, tpos, req = sample_continuous(2000, 5, 5, g)
    assert pos.shape == (2000, 5, 2) and tpos.shape == (2000, 5, 2)
    assert cap.min() >= 0.3 and cap.max() <= 1.0
    # U(0.3, 1): mean 0.65, and the sample covers the range.
    assert cap.mean().item() == pytest.approx(0.65, abs=0.01)
    assert cap.min() < 0.31 and cap.max() > 0.99
    assert (req <= cap.max(dim=1, keepdim=True).values).all()
    assert (req >= 0.3).all()
    # a_j ~ U(0.3, max_i b_i) (module docstring), not U(0.3, 1) clipped at max_i b_i:
    # no pile-up at the top, and the mean is halfway between 0.3 and the instance's top.
    top = cap.max(dim=1, keepdim=True).values.expand_as(req)
    assert (req == top).float().mean().item() < 0.01
    assert ((req - 0.3) / (top - 0.3)).mean().item() == pytest.approx(0.5, abs=0.02)
    # Not everything is affordable by everyone: the instances are heterogeneous.
    assert (req > cap.min(dim=1, keepdim=True).values).any()


def test_generation_rejects_bad_sizes():
    with pytest.raises(ScenarioError, match="max_steps must be at least 1"):
        generate_continuous(2, 2, seed=0, max_steps=0)
    with pytest.raises(ScenarioError, match="at least one robot and one target"):
        generate_continuous(0, 2, seed=0)


# --------------------------------------------------------------------------- files


def test_save_load_round_trip(tmp_path):
    s = generate_continuous(5, 5, seed=9, max_steps=150)
    path = tmp_path / "scenario.json"
    save(s, path)
    assert load(path) == s
    data = json.loads(path.read_text())
    assert list(data) == ["world", "robots", "targets", "max_steps", "seed"]
    assert data["robots"][0] == {
        "name": "robot_0",
        "x": s.robots[0].x,
        "y": s.robots[0].y,
        "capability": s.robots[0].capability,
    }


def test_load_good_file(tmp_path):
    s = load(write(tmp_path, good()))
    assert isinstance(s, Scenario)
    assert s.robot_names == ["robot_0", "robot_1"]
    assert [(t.x, t.y, t.requirement) for t in s.targets] == [(0.5, 0.5, 0.61), (-0.2, 0.9, 0.3)]
    assert (s.max_steps, s.seed) == (200, 7)


def test_optional_keys_default():
    data = good()
    del data["max_steps"], data["seed"]
    s = validate(data)
    assert s.max_steps == 200 and s.seed is None


# --------------------------------------------------------------------------- bad input


def test_scenario_error_is_a_user_error():
    assert issubclass(ScenarioError, AffordError)


def test_unknown_top_level_key(tmp_path):
    data = good()
    data["colour"] = "red"
    with pytest.raises(ScenarioError, match=r"unknown key 'colour'"):
        load(write(tmp_path, data))


def test_unknown_robot_key():
    data = good()
    data["robots"][1]["speed"] = 2
    with pytest.raises(ScenarioError, match=r"robots\[1\]: unknown key 'speed'"):
        validate(data)


def test_missing_key():
    data = good()
    del data["robots"][1]["capability"]
    with pytest.raises(ScenarioError, match=r"robots\[1\]: missing key 'capability'"):
        validate(data)
    data = good()
    del data["targets"]
    with pytest.raises(ScenarioError, match=r"missing key 'targets'"):
        validate(data)


def test_wrong_type_string_capability():
    data = good()
    data["robots"][0]["capability"] = "0.5"
    with pytest.raises(ScenarioError, match=r"robots\[0\]\.capability: expected a number, got '0\.5'"):
        validate(data)


def test_bool_is_not_a_number():
    data = good()
    data["targets"][0]["x"] = True
    with pytest.raises(ScenarioError, match=r"targets\[0\]\.x: expected a number"):
        validate(data)


def test_nan_in_json(tmp_path):
    text = json.dumps(good()).replace('"capability": 0.45', '"capability": NaN')
    assert "NaN" in text
    with pytest.raises(ScenarioError, match=r"robots\[1\]\.capability: must be finite"):
        load(write(tmp_path, text))


def test_infinity_in_json(tmp_path):
    text = json.dumps(good()).replace('"y": 0.9', '"y": Infinity')
    with pytest.raises(ScenarioError, match=r"targets\[1\]\.y: must be finite"):
        load(write(tmp_path, text))


def test_out_of_arena_target_position():
    data = good()
    data["targets"][0]["x"] = 1.5
    with pytest.raises(ScenarioError, match=r"targets\[0\]: position \(1\.5, 0\.5\) is outside the arena"):
        validate(data)


def test_out_of_arena_robot_position():
    data = good()
    data["robots"][1]["y"] = -1.01
    with pytest.raises(ScenarioError, match=r"robots\[1\]: position \(-0\.5, -1\.01\) is outside the arena"):
        validate(data)


def test_arena_edge_is_inside():
    data = good()
    data["robots"][0]["x"] = 1.0
    data["targets"][1]["y"] = -1.0
    assert validate(data).robots[0].x == 1.0


def test_requirement_above_every_capability():
    data = good()
    data["targets"][1]["requirement"] = 0.8  # max capability is 0.72
    with pytest.raises(ScenarioError, match=r"targets\[1\]\.requirement: 0\.8 exceeds every robot's capability"):
        validate(data)


def test_requirement_equal_to_top_capability_is_allowed():
    data = good()
    data["targets"][1]["requirement"] = 0.72
    assert validate(data).targets[1].requirement == 0.72


@pytest.mark.parametrize("req", [0, -0.2])
def test_non_positive_requirement(req):
    data = good()
    data["targets"][0]["requirement"] = req
    with pytest.raises(ScenarioError, match=r"targets\[0\]\.requirement: must be > 0"):
        validate(data)


def test_negative_capability():
    data = good()
    data["robots"][1]["capability"] = -0.1
    with pytest.raises(ScenarioError, match=r"robots\[1\]\.capability: must be >= 0"):
        validate(data)


def test_duplicate_robot_name():
    data = good()
    data["robots"][1]["name"] = "robot_0"
    with pytest.raises(ScenarioError, match=r"robots: name 'robot_0' is used twice"):
        validate(data)


@pytest.mark.parametrize("name", ["robot 1", "1robot", "", "robot-1", "/robot_1", 3])
def test_invalid_robot_name(name):
    data = good()
    data["robots"][1]["name"] = name
    with pytest.raises(ScenarioError, match=r"robots\[1\]\.name: expected a ROS name token"):
        validate(data)


@pytest.mark.parametrize("steps", [0, -5, 2.5, True, "200"])
def test_bad_max_steps(steps):
    data = good()
    data["max_steps"] = steps
    with pytest.raises(ScenarioError, match=r"max_steps: expected a positive integer"):
        validate(data)


def test_bad_seed():
    data = good()
    data["seed"] = "seven"
    with pytest.raises(ScenarioError, match=r"seed: expected an integer or null"):
        validate(data)


def test_unknown_world():
    data = good()
    data["world"] = "ocean"
    with pytest.raises(ScenarioError, match=r"world: expected one of continuous, mpe, grid, got 'ocean'"):
        validate(data)


def test_empty_lists():
    data = good()
    data["robots"] = []
    with pytest.raises(ScenarioError, match=r"robots: expected a non-empty list"):
        validate(data)
    data = good()
    data["targets"] = {}
    with pytest.raises(ScenarioError, match=r"targets: expected a non-empty list"):
        validate(data)


def test_top_level_not_an_object(tmp_path):
    with pytest.raises(ScenarioError, match=r"expected an object, got list"):
        load(write(tmp_path, "[1, 2]"))


def test_unreadable_file(tmp_path):
    path = tmp_path / "missing.json"
    with pytest.raises(ScenarioError, match=r"missing\.json: cannot read scenario file"):
        load(path)
    with pytest.raises(ScenarioError, match=r"cannot read scenario file"):
        load(tmp_path)  # a directory


def test_invalid_json(tmp_path):
    path = write(tmp_path, '{"world": "continuous",\n "robots": [', name="broken.json")
    with pytest.raises(ScenarioError, match=r"broken\.json: not valid JSON \(line 2"):
        load(path)


def test_error_names_the_file(tmp_path):
    data = good()
    data["robots"][0]["capability"] = "high"
    path = write(tmp_path, data, name="team_a.json")
    with pytest.raises(ScenarioError) as info:
        load(path)
    assert str(info.value).startswith(str(path) + ": robots[0].capability")
