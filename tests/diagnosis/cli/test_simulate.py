"""``mapdiag simulate`` (diagnosis.cli.simulate)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from diagnosis.cli import _command_parser
from tests.fixtures.cli import BASE, error_line


def test_the_documented_grid_minimum_builds_a_route(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Regression: ``--grid-nodes 3 3``, the documented minimum, always failed ("longest
    self-avoiding route found: 0 m"): the route drives the inner intersections only."""
    from toolkit.sim.config import sim_config
    from toolkit.sim.route import build_roads

    build_roads(sim_config("tiny", grid_nodes=(4, 4)), np.random.default_rng(0))
    line = error_line(["simulate", *BASE["simulate"], "--grid-nodes", "3", "3"], capsys, tmp_path)
    assert "--grid-nodes needs at least 4 x 4 intersections" in line, line
    help_text = " ".join(_command_parser("simulate").format_help().split())
    assert ">= 4 each" in help_text
