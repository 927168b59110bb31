"""Fixtures of tests/toolkit/sim: the worlds are simulated once for the folder (package scope).
``tiny_loaded`` is the :class:`World` of ``tiny`` (``tiny_world``, the root fixture, is a
world folder: tests/conftest.py)."""

from __future__ import annotations

import io
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import pytest

from diagnosis.cli import main
from tests.fixtures.sim import EXACT, Tiny
from toolkit.sim import World, load_world, sim_config, simulate


@pytest.fixture(scope="package")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Tiny:
    """The tiny world of seed 3, written end to end by ``mapdiag simulate OUT --size tiny``."""
    root = tmp_path_factory.mktemp("tiny")
    printed = io.StringIO()
    with redirect_stdout(printed), redirect_stderr(io.StringIO()):
        assert main(["simulate", str(root), "--size", "tiny", "--seed", "3"]) == 0
    summary = simulate(root, "tiny", 3, progress=False)  # complete already: returns its summary
    return Tiny(root, summary, printed.getvalue())


@pytest.fixture(scope="package")
def tiny_loaded(tiny: Tiny) -> World:
    return load_world(tiny.root)


@pytest.fixture(scope="package")
def exact(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A short noise-free world (no dropout, range noise, pedestrians), in one process."""
    root = tmp_path_factory.mktemp("exact")
    simulate(root, "tiny", 5, config=sim_config("tiny", **EXACT), progress=False, workers=1)
    return root


@pytest.fixture(scope="package")
def exact_world(exact: Path) -> World:
    return load_world(exact)
