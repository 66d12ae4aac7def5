"""What the nodes say on /diagnostics (diagnostic_msgs, no rclpy): the simulator's
episode summary (`afford/episode`), robot events (`afford/robot`), claims and intruders
(`afford/capability`, `afford/intruder`), and a robot's policy that failed
(`afford/policy`, from the robot node, which the simulator takes into its result).
"""

from __future__ import annotations

import json

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from . import messages
from .stepping import event_text

OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR
POLICY = "afford/policy"


def status(name: str, level, text: str, hardware_id: str = "sim", **values) -> DiagnosticStatus:
    return DiagnosticStatus(
        level=level, name=name, message=text, hardware_id=hardware_id,
        values=[KeyValue(key=k, value=str(v)) for k, v in values.items()],
    )  # fmt: skip


def robot_events(unsaid: list[tuple[int, str, str]], max_missed: int) -> tuple[DiagnosticArray, list[tuple[str, str]]]:
    """Robot events (tick, robot, what) as one DiagnosticArray, a status for each robot,
    and one (level, line) for each kind and tick: under load a 100-robot team loses and
    gets back dozens of robots a tick."""
    statuses, lines = [], {}
    for tick, name, what in unsaid:
        lines.setdefault((tick, what), []).append(name)
        statuses.append(status("afford/robot", WARN if what == "lost" else OK, event_text([name], what, tick, max_missed),
                               robot=name, event=what, tick=tick))  # fmt: skip
    said = [("warning" if what == "lost" else "info", event_text(names, what, tick, max_missed)) for (tick, what), names in lines.items()]
    return DiagnosticArray(status=statuses), said


def episode_summary(result: dict, episode: int) -> DiagnosticArray:
    values = {
        "episode": episode,
        "targets_completed": result["targets_completed"],
        "targets_total": result["targets_total"],
        "steps": result["steps"],
        "makespan": result["makespan"],
        "wall_time_s": round(result["wall_time_s"], 6),
        "visits": json.dumps(result["visits"]),
        "robot_events": json.dumps(result["robot_events"]),
        **{f"credit/{n}": c for n, c in result["credit"].items()},
        **{f"missed_deadlines/{n}": c for n, c in result["missed_deadlines"].items()},
    }
    done = result["targets_completed"] == result["targets_total"]
    text = f"{result['targets_completed']}/{result['targets_total']} targets in {result['steps']} steps"
    msg = DiagnosticArray(status=[status("afford/episode", OK if done else WARN, text, **values)])
    msg.header.stamp = messages.tick_stamp(result["steps"])
    return msg


def policy_failed(robot: str, tick: int, text: str) -> DiagnosticStatus:
    """A robot node's report that its policy raised and it fell back."""
    return status(POLICY, ERROR, f"{robot}: {text}", hardware_id=robot, robot=robot, tick=tick)


def policy_failures(msg: DiagnosticArray) -> list[tuple[str, int, str]]:
    """(robot, tick, text) of every afford/policy status of a message (others: none)."""
    out = []
    for s in msg.status:
        values = {kv.key: kv.value for kv in s.values}
        if s.name == POLICY and "robot" in values and values.get("tick", "").isdigit():
            out.append((values["robot"], int(values["tick"]), s.message.removeprefix(f"{values['robot']}: ")))
    return out
