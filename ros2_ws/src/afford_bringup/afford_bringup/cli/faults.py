"""`afford faults CONFIG`: the team of CONFIG on K scenarios, without a fault and under
each fault (afford_bringup.launch.faults), as a table and --json."""

from __future__ import annotations

from pathlib import Path

from afford_bringup.argtypes import at_least, count
from afford_bringup.report import check_out, write_json
from sim_node.errors import ConfigError


def _faults(args) -> int:
    import yaml

    from afford_bringup.launch.faults import FAULTS, run_fault, table, team_for_seed, victim
    from afford_bringup.launch.team_config import load_team

    check_out(args.json)
    names = [n.strip() for n in args.faults.split(",") if n.strip()]
    for n in names:
        if n not in FAULTS:
            raise ConfigError(f"--faults {n}: unknown fault; faults: {', '.join(FAULTS)}")
    path = Path(args.config)
    load_team(path)  # every problem of the file, said once, before any run
    data = yaml.safe_load(path.read_text())
    rows = []
    print(table([]), flush=True)  # the header; a row as each run ends
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        config = team_for_seed(data, str(path), path.parent, seed)
        robot = victim(config, args.robot)
        for name in ["none", *[n for n in names if n != "none"]]:
            rows.append(run_fault(config, FAULTS[name], seed, robot, args.tick))
            print(table(rows[-1:]).splitlines()[-1], flush=True)
    write_json(args.json, {"config": str(path), "tick": args.tick, "rows": rows})
    return 0


def add_verbs(verbs) -> None:
    from afford_bringup.launch.faults import FAULTS

    p = verbs.add_parser(
        "faults", help="play a team under faults and measure what it keeps",
        description="Play CONFIG's team on K scenarios with no fault, then under each fault; print targets completed,"
        " targets a live honest robot can afford, steps, missed deadlines and recovery time. Faults: "
        + "; ".join(f"{f.name}: {f.text}" for f in FAULTS.values() if f.name != "none") + ".",
    )  # fmt: skip
    p.add_argument("config", help="team config YAML (realtime stepping shows faults as a fleet meets them)")
    p.add_argument("--seeds", type=count, default=1, help="scenarios (seeds of a generated scenario) (default 1)")
    p.add_argument("--first-seed", type=int, default=0, help="the first seed (default 0)")
    p.add_argument("--faults", default=",".join(n for n in FAULTS if n != "none"), help="comma-separated faults (default: all)")
    p.add_argument("--robot", help="the victim: a robot's name, or weakest (default: the most capable robot)")
    p.add_argument("--tick", type=at_least(0), default=5, help="when the fault strikes (default tick 5)")
    p.add_argument("--json", metavar="PATH", help="write one row per fault and seed here")
    p.set_defaults(func=_faults, ros=True)
