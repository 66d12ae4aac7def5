"""Short tables for people (the JSON is for machines)."""

from __future__ import annotations

import json
from pathlib import Path


def result_table(result: dict, title: str = "") -> str:
    lines = [title] if title else []
    episodes = result.get("episodes")
    if episodes:
        lines.append(f"{'episode':>7} {'targets':>9} {'steps':>6} {'makespan':>9} {'wall s':>8}")
        for k, e in enumerate(episodes):
            lines.append(
                f"{k:>7} {e['targets_completed']:>4}/{e['targets_total']:<4} {e['steps']:>6} {e['makespan']:>9}"
                f" {e.get('wall_time_s', 0.0):>8.3f}"
            )
    lines.append(f"targets completed  {result['targets_completed']}/{result['targets_total']}")
    lines.append(f"steps              {result['steps']}")
    lines.append(f"makespan           {result['makespan']}")
    wall = result.get("run_wall_time_s", result.get("wall_time_s"))
    if wall is not None:
        lines.append(f"wall time          {wall:.2f} s")
    missed = result.get("missed_deadlines") or {}
    if not missed and episodes:
        for e in episodes:
            for name, c in (e.get("missed_deadlines") or {}).items():
                missed[name] = missed.get(name, 0) + c
    lines.append(f"{'robot':<12} {'credit':>6}" + (f" {'missed deadlines':>17}" if missed else ""))
    for name, credit in result["credit"].items():
        extra = f" {missed.get(name, 0):>17}" if missed else ""
        lines.append(f"{name:<12} {credit:>6}{extra}")
    return "\n".join(lines)


def _can_write(folder: Path) -> bool:
    """Whether a file can be made in `folder`: asked of the file system itself, since
    access() says yes to root, and on some file systems (sysfs) where nobody can."""
    import os
    import tempfile

    if not os.access(folder, os.W_OK | os.X_OK):
        return False
    try:
        with tempfile.TemporaryFile(dir=folder):
            return True
    except OSError:
        return False


def check_out(path: str | Path | None, flag: str = "--json") -> None:
    """Fail now, before any work, if an output file cannot be written where asked."""
    if not path:
        return
    import os

    from sim_node.errors import ConfigError

    p = Path(path)
    parent = p.parent if str(p.parent) else Path(".")
    if p.is_dir():
        raise ConfigError(f"{flag} {path}: is a directory, expected a file name")
    if not parent.is_dir():
        raise ConfigError(f"{flag} {path}: folder {parent} does not exist")
    if not _can_write(parent) or (p.exists() and not os.access(p, os.W_OK)):
        raise ConfigError(f"{flag} {path}: not writable")


def check_out_dir(path: str | Path | None, flag: str, new: bool = False) -> None:
    """Fail now, before any work, if an output folder cannot be made (or written) where
    asked; a `new` one must not exist yet. Missing parents are fine (they are made)."""
    if not path:
        return
    from sim_node.errors import ConfigError

    p = Path(path).absolute()
    if p.exists():
        if new:
            raise ConfigError(f"{flag} {path}: already exists; choose a new path")
        if not p.is_dir():
            raise ConfigError(f"{flag} {path}: is a file, expected a folder")
        folder = p
    else:
        folder = next(a for a in p.parents if a.exists())
        if not folder.is_dir():
            raise ConfigError(f"{flag} {path}: {folder} is a file, not a folder")
    if not _can_write(folder):
        raise ConfigError(f"{flag} {path}: folder {folder} is not writable")


def write_json(path: str | Path | None, data: dict, flag: str = "--json") -> None:
    if path:
        from sim_node.errors import ConfigError

        try:
            Path(path).write_text(json.dumps(data, indent=2) + "\n")
        except OSError as exc:
            raise ConfigError(f"{flag} {path}: cannot write ({exc.strerror})") from None


def failures(result: dict) -> list[str]:
    """One line for each robot that died or whose policy fell back during the run."""
    episodes = result.get("episodes", [result])
    lines = [f"{robot} fell back at tick {tick} (episode {k}): {why}"
             for k, e in enumerate(episodes) for tick, robot, what, *rest in e.get("robot_events", []) if what == "fell_back"
             for why in rest[:1]]  # fmt: skip
    lines += [f"{name} died (exit code {code}): {said}" for name, code, said in result.get("exited", [])]
    return lines
