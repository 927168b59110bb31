"""auto_workers and can_fork: two processes only with work and a core to spare."""

from __future__ import annotations

import os
import sys

import pytest

from toolkit.core import parallel
from toolkit.core.parallel import auto_workers, can_fork


@pytest.mark.parametrize(
    ("jobs", "cpus", "load", "workers"),
    [
        (1, 8, 0.0, 1),  # too little work
        (2, 8, 0.0, 2),
        (100, 1, 0.0, 1),  # one core
        (100, 2, 1.0, 2),  # this process's own load is not counted: 2 - 0 idle
        (100, 2, 1.6, 1),  # 2 - 0.6 = 1.4 < 1.5 cores idle
        (100, 16, 20.0, 1),  # a busy machine
    ],
)
def test_auto_workers(
    monkeypatch: pytest.MonkeyPatch, jobs: int, cpus: int, load: float, workers: int
) -> None:
    monkeypatch.setattr(parallel.os, "cpu_count", lambda: cpus)
    monkeypatch.setattr(parallel.os, "getloadavg", lambda: (load, load, load))
    assert auto_workers(jobs) == workers


def test_min_jobs_sets_the_threshold(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(parallel.os, "cpu_count", lambda: 8)
    monkeypatch.setattr(parallel.os, "getloadavg", lambda: (0.0, 0.0, 0.0))
    assert auto_workers(3, min_jobs=4) == 1 and auto_workers(4, min_jobs=4) == 2


@pytest.mark.skipif(not hasattr(os, "fork"), reason="no fork on this platform")
def test_no_fork_once_open3d_is_loaded(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delitem(sys.modules, "open3d", raising=False)
    assert can_fork()
    monkeypatch.setitem(sys.modules, "open3d", object())
    assert not can_fork()
