"""`afford faults`: play a team on K scenarios with no fault, then under each fault, and
measure what the team keeps: targets completed against targets that some live, honest
robot can still afford, steps, missed deadlines, and the time from the fault to the
team's recovery (every live robot's model agrees with the truth again, read from their
logs: "teammate X left at tick T", "... believing its capability below B from tick T").

The faults (a victim robot: --robot, by default the most capable one, or weakest; at --tick):
  die          SIGKILL of the victim's process
  restart      killed, started again 10 ticks later with the same name
  late         the victim's node starts only at the tick (the start does not wait for it)
  sim_restart  SIGKILL of the simulator; a new one plays the scenario again a second later
  liar         the victim publishes capability 1.0 instead of its own
  liar_blind   the same, with its teammates' evidence rule off (what the correction saves)
  garbage      thousands of malformed messages per topic (saboteurs.Garbage, 100 a tick)
  impostor     a node answering the victim's pose with "stay" on its cmd_vel
  dropP        every node drops P% of the pose, capability and command messages it receives
  delayK       every node holds them K ticks (sim_node/links.py; `links:` in a team YAML)
  partition    the victim alone on a second simulated host, whose link is cut at the tick
               and restored PARTITION_TICKS later (launch/hosts.py; needs root and
               realtime stepping)
Process faults need one process per node; each run ends on its own and cleans up after
itself (launcher: process groups, /dev/shm, the temporary run folder).
"""

from __future__ import annotations

import re
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from sim_node.errors import ConfigError

if TYPE_CHECKING:  # the launcher is imported where it runs: `afford faults --help` lists FAULTS without torch
    from .launcher import Plan
    from .team_config import TeamConfig

RESTART_TICKS = 10
PARTITION_TICKS = 20
GARBAGE_PER_TICK = 100


@dataclass(frozen=True)
class Fault:
    name: str
    text: str
    link: dict | None = None  # loss and delay injected into every node (link_* parameters)
    robot_params: dict | None = None  # set on every robot node

    def plan(self, config: TeamConfig, robot: str, tick: int) -> Plan:
        from .launcher import Action, Plan

        names = config.scenario.robot_names
        p = Plan()
        if self.name == "die":
            p.actions = [Action(tick, "kill", robot)]
        elif self.name == "restart":
            p.actions = [Action(tick, "kill", robot), Action(tick + RESTART_TICKS, "start", robot)]
        elif self.name == "late":
            p.late, p.actions = {robot}, [Action(tick, "start", robot)]
        elif self.name == "sim_restart":
            p.actions = [Action(tick, "kill_sim"), Action(tick, "restart_sim", after_s=1.0)]
        elif self.name.startswith("liar"):
            p.capability = {robot: 1.0}
        elif self.name == "garbage":
            mate = next(n for n in names if n != robot) if len(names) > 1 else robot
            args = ["garbage", robot, mate, ",".join(names), "--per-tick", str(GARBAGE_PER_TICK)]
            p.helpers, p.awaited = [("garbage", "afford_bringup.launch.saboteurs", args)], ["garbage"]
        elif self.name == "impostor":
            p.helpers = [("impostor", "afford_bringup.launch.saboteurs", ["impostor", robot, ",".join(names)])]
            p.awaited = ["impostor"]
        if self.link:
            p.params = {"/sim": dict(self.link), **{f"/{n}/robot_node": dict(self.link) for n in names}}
        for n in names if self.robot_params else ():
            p.params.setdefault(f"/{n}/robot_node", {}).update(self.robot_params)
        return p

    def dead(self, robot: str) -> set[str]:
        """Robots not live at the end."""
        return {robot} if self.name == "die" else set()

    def dishonest(self, robot: str) -> set[str]:
        return {robot} if self.name.startswith("liar") else set()


FAULTS = {
    f.name: f
    for f in (
        Fault("none", "no fault"),
        Fault("die", "the victim's process is killed"),
        Fault("restart", f"killed, started again {RESTART_TICKS} ticks later"),
        Fault("late", "the victim joins at the tick"),
        Fault("sim_restart", "the simulator is killed and started again"),
        Fault("liar", "the victim claims capability 1.0"),
        Fault("liar_blind", "the same, teammates blind to the evidence", robot_params={"evidence": False}),
        Fault("garbage", f"{GARBAGE_PER_TICK} malformed messages per topic and tick"),
        Fault("impostor", "another node commands the victim"),
        Fault("partition", f"the victim's host cut off for {PARTITION_TICKS} ticks"),
        *(Fault(f"drop{p}", f"{p}% of received messages lost", {"link_drop": p / 100}) for p in (5, 10, 20, 30)),
        *(Fault(f"delay{k}", f"received messages {k} ticks late", {"link_delay_ticks": k}) for k in (1, 2, 3, 4, 5)),
    )
}


def team_for_seed(data: dict, source: str, relative_to: Path, seed: int) -> TeamConfig:
    """The team config with its generated scenario's seed set to `seed` (a scenario file
    plays as it is, for every seed)."""
    raw = dict(data)
    if isinstance(raw.get("scenario"), dict):
        raw["scenario"] = {**raw["scenario"], "seed": seed}
    raw["episodes"] = 1
    from .team_config import parse

    return parse(raw, source=source, relative_to=relative_to)


_LEFT = re.compile(r"teammate (\w+) left at tick (\d+)")
_DOUBT = re.compile(r"(\w+) stood on a target .* from tick (\d+)")


def recovery_tick(run_dir: Path, fault: Fault, robot: str, live: list[str]) -> int | None:
    """The last tick at which a live robot's model came to agree with the truth about the
    victim (it left, or is believed below what it claims); None if some live robot never did."""
    pattern = _LEFT if fault.name == "die" else _DOUBT if fault.name == "liar" else None
    if pattern is None:
        return None
    ticks = []
    for name in live:
        logs = sorted(run_dir.glob(f"{name}*.log"))
        found = [int(m.group(2)) for log in logs for m in pattern.finditer(log.read_text(errors="replace")) if m.group(1) == robot]
        if not found:
            return None
        ticks.append(min(found))
    return max(ticks) if ticks else None


def run_fault(config: TeamConfig, fault: Fault, seed: int, robot: str, tick: int) -> dict:
    from .launcher import run_team

    plan = fault.plan(config, robot, tick)
    scenario = config.scenario
    with tempfile.TemporaryDirectory(prefix="afford_faults_") as folder:
        if fault.name == "partition":  # the victim alone on host 1; the simulator and the rest on host 0
            placement = {n: int(n == robot) for n in scenario.robot_names}
            cut = ((1, tick, tick + PARTITION_TICKS),)
            result = run_team(config, run_dir=folder, hosts=2, partitions=cut, placement=placement)
            plan.applied = [(t, f"{what} host 1") for t, what, _ in result.get("partitions", [])]
        else:
            result = run_team(config, run_dir=folder, plan=plan)
        gone = fault.dead(robot) | fault.dishonest(robot)
        live = [r.name for r in scenario.robots if r.name not in gone]
        recovered = recovery_tick(Path(folder), fault, robot, live)
    top = max((r.capability for r in scenario.robots if r.name in live), default=0.0)
    affordable = sum(t.requirement <= top for t in scenario.targets)
    events = result.get("robot_events", [])
    applied = plan.applied[0][0] if plan.applied else (0 if fault.name == "liar" else None)
    if fault.name in ("restart", "late", "partition"):  # recovered when the victim answers again
        applied = plan.applied[-1][0] if plan.applied else None
        back = [e[0] for e in events if e[1] == robot and e[2] in ("back", "joined") and e[0] >= (applied or 0)]
        recovered = back[0] if back else None
    return {
        "fault": fault.name,
        "seed": seed,
        "robot": robot if fault.name != "none" else None,
        "fault_tick": applied if applied is not None and applied >= 0 else None,
        "targets_completed": result["targets_completed"],
        "targets_total": result["targets_total"],
        "targets_affordable_by_live": affordable,
        "steps": result["steps"],
        "missed_deadlines": sum(result["missed_deadlines"].values()),
        "recovery_ticks": recovered - applied if recovered is not None and applied is not None else None,
        "robot_events": events,
        "applied": plan.applied,
    }


def victim(config: TeamConfig, robot: str | None) -> str:
    names = config.scenario.robot_names
    if robot in (None, "weakest"):
        pick = max if robot is None else min
        return pick(config.scenario.robots, key=lambda r: r.capability).name
    if robot not in names:
        raise ConfigError(f"--robot {robot}: no robot of that name in the team (robots: {', '.join(names)})")
    return robot


def table(rows: list[dict]) -> str:
    head = f"{'fault':<12} {'seed':>5} {'targets':>9} {'affordable':>10} {'steps':>6} {'missed':>6} {'recovery':>9}"
    lines = [head]
    for r in rows:
        rec = "-" if r["recovery_ticks"] is None else f"{r['recovery_ticks']} ticks"
        lines.append(
            f"{r['fault']:<12} {r['seed']:>5} {r['targets_completed']:>4}/{r['targets_total']:<4}"
            f" {r['targets_affordable_by_live']:>10} {r['steps']:>6} {r['missed_deadlines']:>6} {rec:>9}"
        )
    return "\n".join(lines)
