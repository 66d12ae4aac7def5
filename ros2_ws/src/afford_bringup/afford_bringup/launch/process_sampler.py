"""CPU and memory of this process and every process it started, sampled from /proc in a
background thread: CPU seconds (user + system) at each sample, to take over a window,
and the peak PSS summed over the processes (each shared page counted once overall, so
the sum is what the team really holds)."""

from __future__ import annotations

import bisect
import os
import threading
import time
from pathlib import Path

from .processes import proc_stat


def _pss_kb(pid: int) -> int:
    try:
        for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
            if line.startswith("Pss:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def tree(root: int) -> dict[int, float]:
    """CPU seconds (its own, not its waited children's) of root and its live descendants, by pid."""
    stats = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            st = proc_stat(int(entry))
            if st is not None:
                stats[int(entry)] = st
    keep, frontier = {root}, [root]
    children: dict[int, list[int]] = {}
    for pid, (ppid, _) in stats.items():
        children.setdefault(ppid, []).append(pid)
    while frontier:
        for child in children.get(frontier.pop(), ()):
            if child not in keep:
                keep.add(child)
                frontier.append(child)
    return {pid: stats[pid][1] for pid in keep if pid in stats}


class ProcessSampler:
    def __init__(self, period_s: float = 0.25, pss_every: int = 8):
        self.period_s, self.pss_every = period_s, pss_every
        self.times: list[float] = []
        self.cpu: list[float] = []  # total CPU seconds at each sample
        self.peak_pss_mb = 0.0
        self.peak_processes = 0
        self._seen: dict[int, float] = {}  # pid -> last CPU seconds (a process that exits keeps its last)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def __enter__(self) -> ProcessSampler:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()

    def _loop(self) -> None:
        k = 0
        while not self._stop.is_set():
            cpu = tree(os.getpid())
            self._seen.update(cpu)
            self.times.append(time.monotonic())
            self.cpu.append(sum(self._seen.values()))
            self.peak_processes = max(self.peak_processes, len(cpu))
            if k % self.pss_every == 0:
                self.peak_pss_mb = max(self.peak_pss_mb, sum(_pss_kb(pid) for pid in cpu) / 1024)
            k += 1
            self._stop.wait(self.period_s)

    def cpu_between(self, start: float, end: float) -> float:
        """CPU seconds used between two time.monotonic() instants (nearest samples)."""
        if not self.times:
            return 0.0

        def at(t: float) -> float:
            i = min(bisect.bisect_left(self.times, t), len(self.times) - 1)
            return self.cpu[i]

        return at(end) - at(start)
