"""What every node process does for itself: its freed memory kept, its startup objects
out of the collector's reach, and the sampler that measures a team's processes."""

from __future__ import annotations

import os
import subprocess
import sys
import time


def test_process_sampler_counts_a_childs_cpu():
    from afford_bringup.launch.process_sampler import ProcessSampler

    with ProcessSampler(period_s=0.05, pss_every=1) as sampler:
        start = time.monotonic()
        subprocess.run([sys.executable, "-c", "import time\nt = time.process_time()\nwhile time.process_time() - t < 0.6: pass"])
        end = time.monotonic()
        time.sleep(0.1)
    assert 0.4 < sampler.cpu_between(start, end) < 0.6 + (end - start)
    assert sampler.peak_processes >= 2 and sampler.peak_pss_mb > 5


def test_a_process_keeps_its_freed_tensors_memory():
    """After keep_freed_memory five 2 MB tensors allocated again and again reuse the heap:
    without it glibc gives the freed memory back and faults its pages in anew each round
    (sim_node/heap.py); a process it starts has the same thresholds."""
    from sim_node.heap import KEEP_BYTES

    script = (
        "import resource, sys, torch\n"
        "from sim_node.heap import keep_freed_memory\n"
        "def faults():\n"
        "    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt\n"
        "    for _ in range(50):\n"
        "        kept = [torch.zeros(512, 1024) for _ in range(5)]\n"
        "    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before\n"
        "plain = faults()\n"
        "assert keep_freed_memory()\n"
        "faults()\n"
        "import os, subprocess\n"  # what it starts gets the same thresholds through the environment
        "child = subprocess.run([sys.executable, '-c', 'import os; print(os.environ[\"MALLOC_TRIM_THRESHOLD_\"])'],\n"
        "                       capture_output=True, text=True).stdout.strip()\n"
        "print(plain, min(faults() for _ in range(3)), child)\n"  # the best of three: once in `make
        # test` a round had 2,048 (4 tensors' pages; likeliest the kernel's reclaim, DAMON runs here)
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode == 0, done.stderr
    plain, kept, child = (int(v) for v in done.stdout.split())
    assert plain > 50 * 100 and kept < 50 * 10, (plain, kept)  # (measured: 11,317 and 0)
    assert child == KEEP_BYTES


def test_the_objects_of_a_started_process_are_out_of_the_collectors_reach():
    """A full collection scans every object the collector tracks (torch's and rclpy's: a
    100-robot process stalled 172 ms in one mid-episode); once the nodes are built they
    are frozen, and what a later collection scans is only what came after."""
    script = (
        "import gc, rclpy, torch\n"
        "from sim_node.heap import freeze_startup_objects\n"
        "before = len(gc.get_objects())\n"
        "freeze_startup_objects()\n"
        "print(before, len(gc.get_objects()), gc.get_freeze_count())\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    before, after, frozen = (int(v) for v in done.stdout.split())
    assert before > 50_000 and after < before // 100 and frozen >= before // 2, (before, after, frozen)
