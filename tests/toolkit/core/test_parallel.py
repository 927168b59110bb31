"""auto_workers, idle_cores and can_fork: two processes only with work and a core to spare."""

from __future__ import annotations

import os
import sys
from collections.abc import Callable

import pytest

from toolkit.core import parallel
from toolkit.core.parallel import auto_workers, can_fork, idle_cores


@pytest.mark.parametrize(
    ("jobs", "cpus", "idle", "workers"),
    [
        (1, 8, 8.0, 1),  # too little work
        (2, 8, 8.0, 2),
        (100, 1, 1.0, 1),  # one core
        (100, 2, 1.5, 2),
        (100, 2, 1.4, 1),  # less than 1.5 cores idle
        (100, 16, 0.2, 1),  # a busy machine
    ],
)
def test_auto_workers(
    monkeypatch: pytest.MonkeyPatch, jobs: int, cpus: int, idle: float, workers: int
) -> None:
    monkeypatch.setattr(parallel.os, "cpu_count", lambda: cpus)
    monkeypatch.setattr(parallel, "idle_cores", lambda: idle)
    assert auto_workers(jobs) == workers


def test_min_jobs_sets_the_threshold(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(parallel.os, "cpu_count", lambda: 8)
    monkeypatch.setattr(parallel, "idle_cores", lambda: 8.0)
    assert auto_workers(3, min_jobs=4) == 1 and auto_workers(4, min_jobs=4) == 2


def _stat_reads(lines: list[str]) -> Callable[[], str]:
    """A /proc/stat stand-in whose first line changes on every read."""
    reads = iter(lines)
    return lambda: next(reads) + "\ncpu0 1 2 3\n"


def test_idle_cores_counts_the_idle_share_now(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(parallel.os, "cpu_count", lambda: 4)
    monkeypatch.setattr(parallel.os, "getloadavg", lambda: (9.0, 9.0, 9.0))  # not read
    # 400 jiffies pass: 300 idle + 20 iowait -> 0.8 of 4 cores = 3.2 idle
    stat = _stat_reads(["cpu 100 0 50 1000 10 0 0 0", "cpu 160 0 70 1300 30 0 0 0"])
    assert idle_cores(stat, window_s=0.0) == pytest.approx(3.2)


def test_idle_cores_falls_back_to_the_load_average(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(parallel.os, "cpu_count", lambda: 2)
    monkeypatch.setattr(parallel.os, "getloadavg", lambda: (1.6, 1.0, 1.0))

    def unreadable() -> str:
        raise OSError("no /proc here")

    assert idle_cores(unreadable, window_s=0.0) == pytest.approx(1.4)
    garbled = _stat_reads(["intr 1 2 3"])
    assert idle_cores(garbled, window_s=0.0) == pytest.approx(1.4)


def test_idle_cores_on_this_machine_is_a_share_of_its_cores() -> None:
    assert 0.0 <= idle_cores(window_s=0.05) <= (os.cpu_count() or 1)


@pytest.mark.skipif(not hasattr(os, "fork"), reason="no fork on this platform")
def test_no_fork_once_open3d_is_loaded(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delitem(sys.modules, "open3d", raising=False)
    assert can_fork()
    monkeypatch.setitem(sys.modules, "open3d", object())
    assert not can_fork()
