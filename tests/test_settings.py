"""The one schema of settings (sim_node.options.Option): the docs' tables are generated
from it, the simulator declares its parameters from it, and a team YAML's sections are
checked by it, each default written once."""

from __future__ import annotations

import pytest
from conftest import REPO


def test_the_settings_tables_are_the_schema():
    from afford_bringup.settings_table import written

    text = (REPO / "docs" / "settings.md").read_text()
    assert text == written(text), "docs/settings.md is stale: python -m afford_bringup.settings_table --write"


def test_every_simulator_setting_is_a_parameter_with_its_help_and_a_bad_value_is_one_line(ros_env):
    import rclpy
    from rclpy.parameter import Parameter

    from sim_node.errors import AffordError
    from sim_node.settings import SIM_SETTINGS
    from sim_node.sim_node import SimNode

    scenario = str(REPO / "ros2_ws" / "demo_scenario.json")
    rclpy.init(args=[])
    try:
        node = SimNode(parameter_overrides=[Parameter("scenario_file", value=scenario), Parameter("rate_hz", value=5.0)])
        try:
            for opt in SIM_SETTINGS:
                d = node.describe_parameter(opt.name)
                assert d.description == opt.help and d.read_only == (not opt.live), opt.name
            assert node.get_parameter("rate_hz").value == 5.0
        finally:
            node.destroy_node()
        for name, value, text in [
            ("stepping", "warp", "parameter stepping: expected one of lockstep, realtime, got 'warp'"),
            ("link_drop", 1.5, "parameter link_drop: expected a fraction in [0, 1), got 1.5"),
            ("deadline_s", 3, "parameter deadline_s: expected a number with a decimal point (1.0, not 1), got 3"),
            ("late_robots", "robot_0", "parameter late_robots: expected a list of strings, got 'robot_0'"),
        ]:
            with pytest.raises(AffordError, match=text.replace("(", r"\(").replace(")", r"\)").replace("[", r"\[")):
                SimNode(parameter_overrides=[Parameter("scenario_file", value=scenario), Parameter(name, value=value)])
    finally:
        rclpy.shutdown()


def test_a_team_yaml_section_is_checked_by_the_settings_it_names():
    from afford_bringup.launch.team_config import SECTIONS, TeamConfig, parse
    from sim_node.errors import ConfigError
    from sim_node.settings import SIM_SETTINGS

    assert {k: list(v) for k, v in SECTIONS.items()} == {
        "": ["episodes"], "stepping": ["mode", "deadline_s", "rate_hz"], "links": ["pose", "drop", "delay_ticks", "seed"],
        "composition": ["robots_per_process"],
    }  # fmt: skip
    base = {"scenario": {"robots": 3}}
    config = parse(base)
    sim = {o.name: o.default for o in SIM_SETTINGS}
    assert (config.stepping, config.deadline_s, config.rate_hz) == (sim["stepping"], sim["deadline_s"], sim["rate_hz"])
    assert (TeamConfig.deadline_s, TeamConfig.rate_hz) == (sim["deadline_s"], sim["rate_hz"])  # the defaults, once
    config = parse({**base, "stepping": {"mode": "realtime", "rate_hz": 4}, "links": {"drop": 0.2, "pose": "best_effort"}})
    assert config.rate_hz == 4.0 and config.links == {"link_drop": 0.2, "pose_reliability": "best_effort"}
    assert all(rc.values["link_drop"] == 0.2 for rc in config.robots.values())  # every node's receive path
    for bad, text in [
        ({"stepping": {"mode": "lockstep", "rate_hz": 2}}, "stepping.rate_hz: unknown key for lockstep"),
        ({"links": {"drop": 1.5}}, "links.drop: expected a fraction in [0, 1), got 1.5"),
        ({"links": {"pose": "sometimes"}}, "links.pose: expected one of reliable, best_effort"),
        ({"episodes": 0}, "episodes: must be at least 1, got 0"),
    ]:
        with pytest.raises(ConfigError, match=text.replace("[", r"\[").replace("(", r"\(").replace(")", r"\)")):
            parse({**base, **bad})
