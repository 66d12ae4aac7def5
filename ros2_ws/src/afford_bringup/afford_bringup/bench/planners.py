"""`afford bench planners`: the paper's Table 4 experiments on the grid world, as a suite.

    afford bench planners --suite quick|paper|maps [--seeds K] [--out DIR]

quick: one level, one experiment, two patterns, one seed, and the optimality experiment
on two sizes (seconds; a test runs it). paper: Table 4's four experiments x five patterns
x three congestion levels, the optimality experiment (3-6 robots x 4-8 targets against
the MILP's proven optimum), for greedy, the affordance heuristic (path and straight-line
distances), CBBA, SGA and lns. maps: Table 4 x five patterns on the standard maps
(ros2_ws/maps). Every part can be narrowed or changed with its flag (--worlds,
--experiments, --patterns, --planners).

DIR gets results.csv (one row per world, experiment, size, pattern, seed and planner),
summary.json (means with 95% confidence intervals) and fig7_WORLD.png, Figure 7's panels
with the gap to the optimum. Tasks run on every core (--workers), each a configuration's
seeds as one batch; rows are kept in DIR as tasks finish, so a run that stops resumes
where it was (the same settings, the same DIR).
"""

from __future__ import annotations

import csv
import json
import os
import tempfile
import time
from pathlib import Path

from .planner_suite import (
    EXPERIMENTS,
    LEVELS,
    MAPS,
    Task,
    parse_planner,
    path_vs_straight,
    reference,
    run_task,
    suite,
    tasks,
    world_of,
)  # fmt: skip

ROW_FIELDS = (
    "world", "experiment", "robots", "targets", "pattern", "seed", "planner", "completed", "total", "completion",
    "steps", "throughput", "finished", "makespan", "travel", "plan_ms_per_decision", "plan_ms_peak", "messages", "rounds",
)  # fmt: skip
RESULT_FIELDS = (*ROW_FIELDS, "gap", "gap_to")
REF_FIELDS = ("world", "experiment", "robots", "targets", "pattern", "seed", "reference", "kind")
_SCENARIO = ("world", "experiment", "robots", "targets", "pattern", "seed")


def add_options(parser) -> None:
    from afford_bringup.argtypes import count
    from sim_node.choices import GRID_PATTERNS as PATTERNS

    g = parser
    g.add_argument("--suite", choices=["quick", "paper", "maps"], default="quick", help="what to run (default quick)")
    g.add_argument("--seeds", type=count, help="scenarios per configuration (default: the suite's, 1 or 3)")
    g.add_argument("--out", metavar="DIR", help="write results.csv, summary.json and the figures here (and resume from it)")
    g.add_argument("--worlds", nargs="+", metavar="WORLD", help=f"levels ({', '.join(LEVELS)}) or maps ({', '.join(MAPS)})")
    g.add_argument("--experiments", nargs="+", choices=sorted(EXPERIMENTS), help="default: the suite's")
    g.add_argument("--patterns", nargs="+", choices=PATTERNS, help="default: all five")
    g.add_argument(
        "--planners", nargs="+", metavar="PLANNER",
        help="default: the suite's; a name, module:Class, or name/option=value,... (affordance/euclidean=true)",
    )  # fmt: skip
    g.add_argument("--no-optimality", dest="optimality", action="store_false", default=None, help="skip the small instances")
    g.add_argument("--workers", type=count, help="processes (default: every core)")
    g.add_argument("--no-progress", dest="no_progress", action="store_true", help="no progress bar")


def settings_of(args) -> dict:
    from sim_node.choices import GRID_PATTERNS as PATTERNS
    from sim_node.errors import ConfigError

    s = suite(args.suite)
    for key in ("worlds", "experiments", "patterns", "planners", "seeds"):
        value = getattr(args, key, None)
        if value:
            s[key] = list(value) if isinstance(value, list) else value
    if getattr(args, "optimality", None) is False:
        s["optimality"] = False
    s["patterns"] = s["patterns"] or list(PATTERNS)
    s["suite"] = args.suite
    for p in s["planners"]:
        parse_planner(p)
    for w in s["worlds"]:
        if w not in LEVELS:
            try:
                world_of(w)
            except Exception as exc:
                raise ConfigError(f"--worlds {w}: not a level ({', '.join(LEVELS)}) nor a map of ros2_ws/maps ({exc})") from None
    return s


def _read(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _append(path: Path, fields: tuple[str, ...], rows: list[dict]) -> None:
    new = not path.exists()
    with path.open("a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
        if new:
            w.writeheader()
        w.writerows(rows)


def _prepare(folder: Path, settings: dict) -> None:
    """A folder with this run's settings, or the same settings as a run it resumes."""
    from sim_node.errors import ConfigError

    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "settings.json"
    mine = {k: v for k, v in settings.items() if k != "workers"}
    if path.exists():
        try:
            theirs = json.loads(path.read_text())
        except ValueError:
            theirs = None
        if theirs != mine:
            raise ConfigError(
                f"--out {folder}: holds a run with other settings (its settings.json); resume it with the same"
                " options, or give another folder"
            )
    else:
        path.write_text(json.dumps(mine, indent=1) + "\n")


def _work_order(t: Task) -> tuple:
    big = LEVELS.get(t.world, (40, 0))[0]
    return (-(t.robots * t.targets * big), t.planner == "lns", t.key)


def _pool_run(jobs: list, workers: int, progress: bool, label: str, on_result) -> None:
    """Run (function, args) jobs on `workers` processes, calling on_result(job, result)
    as each finishes."""
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    from afford_bringup.study.runner import _stop_now
    from afford_bringup.worker_threads import one_omp_thread, one_torch_thread

    if not jobs:
        return
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), unit="task", dynamic_ncols=True, desc=label)
    context = multiprocessing.get_context("spawn")
    with one_omp_thread(), ProcessPoolExecutor(workers, mp_context=context, initializer=one_torch_thread) as pool:
        try:
            pending = {pool.submit(fn, *a): (fn, a) for fn, a in jobs}
            while pending:
                done, _ = wait(pending, timeout=2.0, return_when=FIRST_COMPLETED)
                for future in done:
                    job = pending.pop(future)
                    on_result(job, future.result())
                    if bar is not None:
                        bar.update(1)
        except BaseException:
            _stop_now(pool)
            raise
        finally:
            if bar is not None:
                bar.close()


def measure(settings: dict, folder: Path, workers: int, progress: bool = True) -> list[dict]:
    """Every task not yet in folder/rows.csv, then the references the rows need; returns
    the rows joined with their gap to the optimum (or to the MILP's bound)."""
    rows_path, refs_path = folder / "rows.csv", folder / "optima.csv"
    done = {(r["world"], r["experiment"], int(r["robots"]), int(r["targets"]), r["pattern"], r["planner"]) for r in _read(rows_path)}
    todo = sorted((t for t in tasks(settings) if t.key not in done), key=_work_order)
    _pool_run(
        [(run_task, (t, settings["seeds"])) for t in todo], workers, progress, "planner tasks",
        lambda job, rows: _append(rows_path, ROW_FIELDS, rows),
    )  # fmt: skip
    rows = _read(rows_path)
    have = {tuple(r[k] for k in _SCENARIO) for r in _read(refs_path)}
    wanted = {}
    for r in rows:  # the optimality experiment's scenarios, and every finished episode's
        key = tuple(r[k] for k in _SCENARIO)
        if key not in have and (r["experiment"] == "optimality" or r["finished"] == "1"):
            wanted[key] = key
    jobs = [
        (reference, (w, e, int(n), int(m), p, int(s)))
        for w, e, n, m, p, s in sorted(wanted, key=lambda k: (-int(k[3]), k))
    ]  # fmt: skip
    _pool_run(jobs, workers, progress, "optima", lambda job, ref: _append(refs_path, REF_FIELDS, [ref]))
    refs = {tuple(r[k] for k in _SCENARIO): r for r in _read(refs_path)}
    out = []
    for r in rows:
        ref = refs.get(tuple(r[k] for k in _SCENARIO))
        r = dict(r)
        r["gap"] = r["gap_to"] = ""
        if ref is not None and r["finished"] == "1" and float(ref["reference"]) > 0:
            r["gap"] = float(r["makespan"]) / float(ref["reference"]) - 1.0
            r["gap_to"] = ref["kind"]
        elif ref is not None and r["finished"] == "1":
            r["gap"], r["gap_to"] = 0.0, ref["kind"]
        out.append(r)
    return out


def run(args) -> dict:
    from afford_bringup.report import check_out_dir

    from . import planner_report

    check_out_dir(args.out, "--out")
    settings = settings_of(args)
    workers = args.workers or os.cpu_count() or 1
    keep = args.out is not None
    scratch = None
    if keep:
        folder = Path(args.out)
    else:
        scratch = tempfile.TemporaryDirectory(prefix="afford_bench_planners_")
        folder = Path(scratch.name)
    _prepare(folder, settings)
    start = time.perf_counter()
    try:
        rows = measure(settings, folder, workers, progress=not args.no_progress)
        data = planner_report.summary(rows, settings)
        data["path_vs_straight"] = {w: path_vs_straight(w) for w in settings["worlds"]}
        data["wall_s_this_call"] = round(time.perf_counter() - start, 1)
        data["workers"] = workers
        print(planner_report.tables(data))
        if keep:
            with (folder / "results.csv").open("w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=RESULT_FIELDS, extrasaction="ignore")
                w.writeheader()
                w.writerows(rows)
            (folder / "summary.json").write_text(json.dumps(data, indent=1) + "\n")
            pictures = planner_report.charts(data, rows, folder)
            print(f"{folder}: results.csv, summary.json, " + ", ".join(p.name for p in pictures))
        else:
            print("(--out DIR keeps results.csv, summary.json and the figures, and resumes a stopped run)")
        print(f"{data['wall_s_this_call']:.0f} s on {workers} worker{'s' if workers != 1 else ''}")
    finally:
        if scratch is not None:
            scratch.cleanup()
    return data
