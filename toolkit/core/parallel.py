"""Worker pools for the CPU-bound steps (simulating scans, rasterising stacks).

A step runs in two processes when there is enough work and the machine has a core to spare
(load average, this process included), else in this process; results never depend on it.
Forked workers start in milliseconds but must not be forked from a process whose open3d/TBB
thread pool runs (:func:`can_fork`); spawned ones are always safe and start in ~2 s.
"""

from __future__ import annotations

import multiprocessing
import os
import sys


def can_fork() -> bool:
    """Whether work may run in forked processes (``fork`` exists, open3d not loaded yet)."""
    return "fork" in multiprocessing.get_all_start_methods() and "open3d" not in sys.modules


def auto_workers(jobs: int, min_jobs: int = 2) -> int:
    """2 workers for ``jobs >= min_jobs`` units of work when two cores are idle, else 1."""
    cpus = os.cpu_count() or 1
    if jobs < min_jobs or cpus < 2:
        return 1
    busy = max(os.getloadavg()[0] - 1.0, 0.0)  # Unix load average
    return 2 if cpus - busy >= 1.5 else 1
