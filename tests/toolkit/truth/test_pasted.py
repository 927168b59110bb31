"""Exact truth of a pasted folder: it marks the pasted objects' cells, added and removed."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.fixtures.paste import paste_world
from toolkit.core.errors import DatasetError
from toolkit.core.geometry import invert, transform_points
from toolkit.core.io import read_json
from toolkit.datasets import open_session
from toolkit.image.bev import BEVConfig, cell_indices
from toolkit.score.metrics import scored_cells
from toolkit.truth.cells import CellTruth
from toolkit.truth.groundtruth import GroundTruthConfig
from toolkit.truth.pasted import is_pasted, pasted_meta, truths_pasted, unobserved_changes

BEV = BEVConfig(size=128, resolution_m=0.3, height_offset_m=1.7)  # 38.4 m window


@pytest.fixture(scope="module")
def pasted(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return paste_world(tmp_path_factory.mktemp("pasted"))


@pytest.fixture(scope="module")
def truths(pasted: Path) -> list[CellTruth]:
    return truths_pasted(pasted, "kitti", "map", "live", [0, 1, 2], BEV)


def _footprint_cells(truth: CellTruth, obj: dict, grow_m: float) -> np.ndarray:
    """bool [G, G]: cells whose centre lies within the object's footprint circle + grow_m."""
    g = truth.changed.shape[0]
    centre = (g / 2 - (np.arange(g) + 0.5)) * truth.cell_m
    xy = transform_points(invert(truth.T_world_sensor), np.array([[obj["x_m"], obj["y_m"], 0.0]]))
    r = np.hypot(*obj["size_m"][:2]) / 2 + grow_m
    return np.hypot(centre[:, None] - xy[0, 0], centre[None, :] - xy[0, 1]) <= r


def test_the_truth_marks_exactly_the_pasted_cells(pasted: Path, truths: list[CellTruth]) -> None:
    added, removed = read_json(pasted / "paste.json")["objects"]
    for t in truths:
        assert t.source == "exact" and t.accepted and t.changed.any()
        near = _footprint_cells(t, added, t.cell_m) | _footprint_cells(t, removed, t.cell_m)
        assert not (t.changed & ~near).any()  # nothing changed away from the objects
        # the object's cells in the band are changed (the unobserved ones aside: none here)
        own = _footprint_cells(t, added, -0.3) & t.live_occupied
        assert own.any() and t.changed[own].mean() > 0.8


def test_a_pasted_into_map_object_is_removed(pasted: Path, truths: list[CellTruth]) -> None:
    added, removed = read_json(pasted / "paste.json")["objects"]
    for t in truths:
        at_removed = _footprint_cells(t, removed, t.cell_m)
        _, gone = scored_cells(t, "occupied", "removed")
        _, new = scored_cells(t, "occupied", "added")
        assert (gone & at_removed).any() and not (gone & ~at_removed).any()
        assert (t.map_occupied & gone).sum() >= 0.8 * gone.sum()  # the map shows it
        assert not (new & at_removed & ~_footprint_cells(t, added, t.cell_m)).any()


def test_unobserved_and_meta(pasted: Path, truths: list[CellTruth]) -> None:
    live = open_session("kitti", pasted, "live")
    assert unobserved_changes(live[0], pasted, BEV, truths[0], GroundTruthConfig()) == 0
    assert is_pasted(pasted) and not is_pasted(pasted / "live")
    with pytest.raises(DatasetError, match="not 'live' -> 'map'"):
        pasted_meta(pasted, "live", "map")
    rows, cols, _ = cell_indices(np.zeros((1, 2)), 128, 0.3)
    assert truths[0].live_seen[rows[0], cols[0]]  # the sensor's own cell is seen
