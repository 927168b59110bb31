"""Worker pools for the CPU-bound steps (simulating scans, rasterising stacks).

A step runs in two processes when there is enough work and the machine has a core to spare
now, else in this process; results never depend on it. "Now" is the share of CPU time the
kernel counted idle over a quarter of a second (``/proc/stat``), not the load average: that
one trails by a minute, so a run started just after other work (``make demo`` after its
``pip install``) saw a busy machine and simulated in one process, twice as long.
Forked workers start in milliseconds but must not be forked from a process whose open3d/TBB
thread pool runs (:func:`can_fork`); spawned ones are always safe and start in ~2 s.
"""

from __future__ import annotations

import multiprocessing
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

#: How long :func:`idle_cores` watches the CPU counters.
IDLE_WINDOW_S = 0.25


def can_fork() -> bool:
    """Whether work may run in forked processes (``fork`` exists, open3d not loaded yet)."""
    return "fork" in multiprocessing.get_all_start_methods() and "open3d" not in sys.modules


def _proc_stat() -> str:
    return Path("/proc/stat").read_text()


def _cpu_times(read: Callable[[], str]) -> tuple[int, int] | None:
    """(idle, total) jiffies of all CPUs from ``/proc/stat``'s first line, None if unreadable."""
    try:
        fields = read().split("\n", 1)[0].split()
        if fields[0] != "cpu":
            return None
        ticks = [int(v) for v in fields[1:9]]  # user nice system idle iowait irq softirq steal
    except (OSError, IndexError, ValueError):
        return None
    return ticks[3] + ticks[4], sum(ticks)


def idle_cores(read: Callable[[], str] = _proc_stat, window_s: float = IDLE_WINDOW_S) -> float:
    """Cores idle now: the idle share of CPU time over ``window_s`` times the core count (this
    process sleeps meanwhile, so it is not counted); where ``/proc/stat`` cannot be read, the
    cores the 1-minute load average leaves free, this process's own load not counted."""
    cpus = os.cpu_count() or 1
    before = _cpu_times(read)
    if before is not None:
        time.sleep(window_s)
        after = _cpu_times(read)
        if after is not None and after[1] > before[1]:
            return cpus * (after[0] - before[0]) / (after[1] - before[1])
    return cpus - max(os.getloadavg()[0] - 1.0, 0.0)


def auto_workers(jobs: int, min_jobs: int = 2) -> int:
    """2 workers for ``jobs >= min_jobs`` units of work when 1.5 cores are idle, else 1."""
    if jobs < min_jobs or (os.cpu_count() or 1) < 2:
        return 1
    return 2 if idle_cores() >= 1.5 else 1
