"""`afford study paper`: train every run of the plan, evaluate each on the unseen
scenarios, then write the report. Resumable at every step: a run's checkpoint is saved
after each of its evaluations, a finished run leaves `runs/NAME.done`, an evaluated one
`tests/NAME.json`, so a second call does only what is missing (and continues a run from its
last checkpoint).

Runs train side by side in worker processes (spawned, one torch thread each: on a 2-core
machine two one-thread runs do more env steps per second than one two-thread run, since
much of an update is memory-bound elementwise work). Wall-clock seconds in the logs are
each run's own training time (rollouts and updates, not evaluations) on one core.
"""

from __future__ import annotations

import contextlib
import datetime
import json
import multiprocessing
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path

from afford_bringup.worker_threads import one_omp_thread, one_torch_thread

from .plan import Run, Settings, runs


def _train(run: Run, settings: Settings, folder: str) -> str:
    import torch

    from policies.mappo_config import TrainConfig
    from policies.mappo_train import train

    torch._dynamo.reset()  # a fresh compile per run (a worker trains several)
    out = Path(folder) / "runs" / f"{run.name}.pt"
    config = TrainConfig(**run.train_config(settings)).validate()
    train(config, out, resume=str(out) if out.exists() else None, progress=False)
    (out.with_suffix(".done")).write_text("done\n")
    return run.name


def _test(run: Run, settings: Settings, folder: str) -> str:
    from afford_bringup.evaluation import EVAL_SEED_BASE, evaluate
    from policies.mappo_policy import MappoPolicy
    from sim_node.scenario import generate_continuous

    folder = Path(folder)
    policy = MappoPolicy(str(folder / "runs" / f"{run.name}.pt"))
    c = policy.config
    scenarios = [
        generate_continuous(c.robots, c.targets, seed=EVAL_SEED_BASE + k, max_steps=c.max_steps, world=c.world)
        for k in range(settings.test_episodes)
    ]
    result = evaluate(policy, scenarios, c.rewards(), timing_episodes=settings.timing_episodes)
    result.update(run=run.name, model=run.model.key, seed=run.seed, env_steps_trained=c.total_steps)
    path = folder / "tests" / f"{run.name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(result, indent=1) + "\n")
    tmp.replace(path)
    return run.name


def _trained_in_full(run: Run, folder: Path) -> bool:
    """Finished (its .done marker) for at least the env steps the plan asks now (a study
    given more steps trains its runs further)."""
    return (folder / "runs" / f"{run.name}.done").exists() and _trained(run, folder) >= run.steps


def _trained(run: Run, folder: Path) -> int:
    """Env steps in the run's log so far (0 when not started)."""
    try:
        history = json.loads((folder / "runs" / f"{run.name}.json").read_text())
        return int(history[-1]["env_steps"])
    except (OSError, ValueError, KeyError, IndexError):
        return 0


def run_study(folder: str | Path, settings: Settings, progress: bool = True) -> dict:
    """Train and test everything missing in `folder`; returns the report's results."""
    from .report import write_report

    folder = Path(folder)
    (folder / "runs").mkdir(parents=True, exist_ok=True)
    (folder / "settings.json").write_text(json.dumps(settings.to_dict(), indent=1) + "\n")
    plan = runs(settings)
    to_train = [r for r in plan if not _trained_in_full(r, folder)]
    to_test = [r for r in plan if r in to_train or not (folder / "tests" / f"{r.name}.json").exists()]
    with _timed_call(folder) as wall:
        if to_train or to_test:
            _work(folder, settings, plan, to_train, to_test, progress)
        results = write_report(folder, settings, plan)
    return {**results, **wall}


def _work(folder: Path, settings: Settings, plan: list[Run], to_train: list[Run], to_test: list[Run], progress: bool,
          test: bool = True):  # fmt: skip
    """Train `to_train` and test `to_test` (and, with `test`, each run once trained) in
    settings.workers processes; a run is anything with a name, steps and train_config()."""
    bar = None
    total = sum(r.steps for r in plan)
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, unit="env step", dynamic_ncols=True, desc="training")
        bar.update(sum(min(_trained(r, folder), r.steps) for r in plan))
    context = multiprocessing.get_context("spawn")
    with one_omp_thread(), ProcessPoolExecutor(settings.workers, mp_context=context, initializer=one_torch_thread) as pool:
        try:
            training = {pool.submit(_train, r, settings, str(folder)): r for r in to_train}
            pending = dict(training)
            pending |= {pool.submit(_test, r, settings, str(folder)): r for r in to_test if r not in to_train}
            seen = {r.name: min(_trained(r, folder), r.steps) for r in plan}
            while pending:
                done, _ = wait(pending, timeout=2.0, return_when=FIRST_COMPLETED)
                for future in done:
                    run = pending.pop(future)
                    future.result()  # a failed run stops the study with its error
                    if future in training and test:  # trained (further): its test is due (again)
                        pending[pool.submit(_test, run, settings, str(folder))] = run
                if bar is not None:
                    for r in plan:
                        now = min(_trained(r, folder), r.steps)
                        bar.update(now - seen[r.name])
                        seen[r.name] = now
                    bar.set_postfix(runs_left=sum(1 for r in plan if not _trained_in_full(r, folder)))
        except BaseException:  # Ctrl-C, SIGTERM (the CLI's KeyboardInterrupt) or a failed run
            _stop_now(pool)
            raise
        finally:
            if bar is not None:
                bar.close()


def _stop_now(pool: ProcessPoolExecutor) -> None:
    """Stop the workers now: leaving the `with` block alone waits for every queued run to be
    trained (an interrupted full study went on to its end), and cancelling the queue still
    waits for the runs under way (minutes each). The runs resume from their last
    checkpoint and log, each written whole or not at all. ProcessPoolExecutor has no public
    way to end its workers before Python 3.14's terminate_workers(); its process table is
    the one there is."""
    processes = list((getattr(pool, "_processes", None) or {}).values())  # (shutdown forgets them)
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        process.terminate()


def run_claim(folder: str | Path, settings, progress: bool = True) -> dict:
    """`afford study claim`: train every run of the claim's plan that is missing in
    `folder` (resuming the unfinished ones), then write its report."""
    from .claim import runs as claim_runs
    from .claim_report import write_report

    folder = Path(folder)
    (folder / "runs").mkdir(parents=True, exist_ok=True)
    (folder / "settings.json").write_text(json.dumps(settings.to_dict(), indent=1) + "\n")
    plan = claim_runs(settings)
    to_train = [r for r in plan if not _trained_in_full(r, folder)]
    with _timed_call(folder) as wall:
        if to_train:
            _work(folder, settings, plan, to_train, [], progress, test=False)
        results = write_report(folder, settings, plan, wall.so_far())
    _refresh_paper_report(folder)
    return {**results, **wall}


def _refresh_paper_report(folder: Path) -> None:
    """A claim study in PAPER/claim puts its tables into the paper study's report there
    (the paper study does so too when it writes its report after the claim's)."""
    from .plan import Settings
    from .report import rewrite_report

    paper = folder.parent
    try:
        results = json.loads((paper / "results.json").read_text())
        settings = Settings(**json.loads((paper / "settings.json").read_text()))
    except (OSError, ValueError, TypeError):
        return
    if "table1" in results:
        rewrite_report(paper, settings, results)


CALLS = "calls.json"  # each call's wall seconds: a study resumed over several calls adds them up


class _Wall(dict):
    """This call's wall time, and the study's: every call's, from folder/calls.json."""

    def __init__(self, folder: Path):
        super().__init__()
        self.folder, self.started = folder, time.perf_counter()
        self.at = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
        try:
            self.before = list(json.loads((folder / CALLS).read_text()))
        except (OSError, ValueError):
            self.before = []

    def so_far(self) -> dict:
        """study_wall_s (all calls, this one up to now), its calls and this call's seconds."""
        now = round(time.perf_counter() - self.started, 1)
        total = sum(c["wall_s"] for c in self.before) + now
        return {"study_wall_s": round(total, 1), "calls": len(self.before) + 1, "study_wall_s_this_call": now}

    def record(self, finished: bool) -> None:
        self.update(self.so_far())
        calls = self.before + [{"started": self.at, "wall_s": self["study_wall_s_this_call"], "finished": finished}]
        tmp = self.folder / (CALLS + ".tmp")
        tmp.write_text(json.dumps(calls, indent=1) + "\n")
        tmp.replace(self.folder / CALLS)


@contextlib.contextmanager
def _timed_call(folder: Path):
    """Time this call of a study (its work and report) and add it to folder/calls.json
    however it ends (an interrupted call took its minutes too)."""
    wall, finished = _Wall(folder), False
    try:
        yield wall
        finished = True
    finally:
        wall.record(finished)
