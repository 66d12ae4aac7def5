"""The simulator node's settings (its ROS parameters), in the one schema of every setting
(options.Option); those a team YAML sets name their key (`team`). No ROS here."""

from __future__ import annotations

from .links import LINK_SETTINGS
from .options import Option, at_least_one, positive
from .topics import RELIABILITY

STEPPING_MODES = ("lockstep", "realtime")

# Poses are written (simulator) and read (robots) with one reliability.
POSE_RELIABILITY = Option(
    "pose_reliability", str, "reliable", "poses: reliable, or best_effort as a radio link wants", choices=RELIABILITY,
    team="links.pose",
)  # fmt: skip

SIM_SETTINGS: tuple[Option, ...] = (
    Option("scenario_files", list, (), "scenario JSON files, one per episode"),
    Option("scenario_file", str, "", "one scenario JSON file (played `episodes` times)"),
    Option("episodes", int, 1, "episodes to play when scenario_file is given", check=at_least_one, team="episodes"),
    Option("stepping", str, "lockstep", "lockstep (step once every robot answered, or at the deadline) or realtime"
           " (step at rate_hz)", choices=STEPPING_MODES, team="stepping.mode"),
    Option("deadline_s", float, 1.0, "lockstep: wall seconds to wait for commands", check=positive, team="stepping.deadline_s"),
    Option("rate_hz", float, 10.0, "realtime: ticks per wall second", check=positive, team="stepping.rate_hz"),
    Option("max_missed", int, 3, "deadlines missed in a row before a robot is not awaited", check=at_least_one),
    Option("start_timeout_s", float, 60.0, "wait this long for the team before starting", check=positive),
    Option("result_file", str, "", "write the result JSON here after each episode"),
    Option("markers", bool, True, "publish /viz/markers (to someone who subscribes)"),
    Option("exit_when_done", bool, True, "shut down after the last episode"),
    Option("await_subscribers", list, (), "nodes (a recorder) to subscribe to the world first"),
    Option("late_robots", list, (), "robots that join later: not waited for at the start"),
    POSE_RELIABILITY,
    *LINK_SETTINGS,
)  # fmt: skip
