"""Exact change truth from the simulator (tiny world), and how well the truth from data
agrees with it (toolkit.truth.exact)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from toolkit.core.errors import ConfigError
from toolkit.core.geometry import yaw_of
from toolkit.datasets import open_session
from toolkit.datasets.scan import Scan, Session
from toolkit.image.bev import BEVConfig, cell_indices
from toolkit.image.stacks import level_points
from toolkit.score.metrics import agreement
from toolkit.truth.cells import (
    CellTruth,
    cells_of,
    in_band,
    truth_grid,
)
from toolkit.truth.exact import truth_exact
from toolkit.truth.groundtruth import GroundTruthConfig, truth_from_data


# ----------------------------------------------------------------------------- simulator
@pytest.fixture(scope="module")
def sim_world(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    try:
        from toolkit.sim import load_true_poses, load_truth, load_world, simulate
    except ImportError as exc:  # the simulator is another engineer's work in progress
        pytest.skip(f"toolkit.sim is not available ({exc})")
    root = tmp_path_factory.mktemp("gt_tiny")
    simulate(root, "tiny", 0, progress=False, workers=1, render=False)
    truth = load_truth(root)
    return {
        "root": root,
        "truth": truth,
        "world": load_world(root),
        "bev": BEVConfig(height_offset_m=truth.body_height_m),  # sim: height = z + body height
        "poses": lambda season: load_true_poses(root, season),
    }


def exact_truths(
    sim: dict[str, Any], season: str, indices: list[int]
) -> tuple[Session, list[CellTruth]]:
    session = open_session("nclt", sim["root"], season)
    stamps, poses = sim["poses"](season)
    out = []
    for i in indices:
        scan = session[i]
        true_pose = poses[np.searchsorted(stamps, scan.stamp)]
        out.append(
            truth_exact(scan, sim["truth"], sim["world"], sim["truth"].map_season, season,
                        sim["bev"], true_pose=true_pose, scan_index=i)
        )  # fmt: skip
    return session, out


def cell_world_xy(truth: CellTruth, pose: np.ndarray) -> np.ndarray:
    """World xy ``[G, G, 2]`` of the cell centres (levelled frame: world = Rz(yaw) p + t)."""
    g = truth.changed.shape[0]
    c = (g / 2 - (np.arange(g) + 0.5)) * truth.cell_m
    x, y = np.meshgrid(c, c, indexing="ij")
    yaw = float(yaw_of(pose))
    return np.stack(
        [
            np.cos(yaw) * x - np.sin(yaw) * y + pose[0, 3],
            np.sin(yaw) * x + np.cos(yaw) * y + pose[1, 3],
        ],
        axis=-1,
    )


def test_exact_truth_covers_changed_footprints(sim_world: dict[str, Any]) -> None:
    wt = sim_world["truth"]
    season = "2012-03-31"
    session, truths = exact_truths(sim_world, season, [10, 40, 70])
    changed_ids = wt.changed_ids(wt.map_season, season)
    grid = truth_grid(sim_world["bev"], 0.3)
    map_only = 0
    for truth in truths:
        scan = session[truth.scan_index]
        assert (
            truth.source == "exact"
            and truth.accepted
            and not (truth.changed & ~truth.occupied).any()
        )
        # Cells holding a pedestrian point are changed by definition; check the others.
        live, labels = level_points(scan.points, scan.pose), np.asarray(scan.labels)
        dynamic = cells_of(live, wt.is_dynamic(labels) & in_band(live, grid), grid)
        xy = cell_world_xy(truth, scan.pose)[truth.changed & ~dynamic]
        # The band is 0.5-1.5 m above the ground under the robot (the world has relief): test
        # the footprints at those world heights.
        ground = float(scan.pose[2, 3]) - wt.body_height_m
        band_z = [ground + z for z in (0.5, 0.75, 1.0, 1.25, 1.5)]
        inside = np.zeros(len(xy), dtype=bool)
        for obj in changed_ids:
            for z in band_z:
                inside |= wt.objects[int(obj)].contains(np.c_[xy, np.full(len(xy), z)], 0.5)
        assert inside.all()  # every changed cell lies on a changed object's footprint
        # Every changed object seen in the band inside the window gets changed cells on its
        # footprint.
        _, _, in_window = cell_indices(live[:, :2], grid.size, grid.resolution_m)
        visible = in_band(live, grid) & in_window & np.isin(labels, changed_ids)
        all_xy = cell_world_xy(truth, scan.pose)[truth.changed]
        for obj in np.unique(labels[visible]):
            record = wt.objects[int(obj)]
            layers = [np.c_[all_xy, np.full(len(all_xy), z)] for z in band_z]
            assert any(record.contains(p, 0.5).any() for p in layers)
        map_only += int((truth.changed & ~truth.live_occupied).sum())
    assert map_only > 0  # objects removed since the map season show up from the map side


def test_exact_truth_of_the_map_season_is_pedestrians_only(sim_world: dict[str, Any]) -> None:
    wt = sim_world["truth"]
    session, (truth,) = exact_truths(sim_world, wt.map_season, [30])
    scan = session[30]
    live = level_points(scan.points, scan.pose)
    grid = truth_grid(sim_world["bev"], 0.3)
    dynamic = cells_of(live, wt.is_dynamic(scan.labels) & in_band(live, grid), grid)
    assert not (truth.changed & ~dynamic).any()


def test_unchanged_kinds_drop_exactly_those_objects_from_the_truth(
    sim_world: dict[str, Any],
) -> None:
    wt = sim_world["truth"]
    season = "2012-08-04"
    session = open_session("nclt", sim_world["root"], season)
    stamps, poses = sim_world["poses"](season)
    grid = truth_grid(sim_world["bev"], 0.3)
    dropped = 0
    for i in (10, 40, 70):
        scan = session[i]
        pose = poses[np.searchsorted(stamps, scan.stamp)]

        def truth(cfg: GroundTruthConfig, scan: Scan = scan, pose: np.ndarray = pose) -> Any:
            return truth_exact(scan, wt, sim_world["world"], wt.map_season, season,
                               sim_world["bev"], cfg, true_pose=pose)  # fmt: skip

        full = truth(GroundTruthConfig())
        without = truth(GroundTruthConfig(unchanged_kinds=("crown",)))
        assert not (without.changed & ~full.changed).any()  # only ever fewer changed cells
        np.testing.assert_array_equal(without.live_occupied, full.live_occupied)
        # a cell the truth loses holds no changed live point of another kind
        live, labels = level_points(scan.points, scan.pose), np.asarray(scan.labels)
        kinds = wt.kinds(labels)
        other = wt.is_changed(labels, wt.map_season, season) & (kinds != "crown")
        kept_live = cells_of(live, other & in_band(live, grid), grid)
        assert not (kept_live & full.changed & ~without.changed).any()
        dropped += int((full.changed & ~without.changed).sum())
        # leaving out every kind that changes, on either side, leaves the pedestrians only
        _, map_labels = sim_world["world"].raycast(wt.map_season, pose)
        both = np.concatenate([labels, map_labels])
        movers = {str(k) for k in wt.kinds(both)[wt.is_changed(both, wt.map_season, season)]}
        rest = truth(GroundTruthConfig(unchanged_kinds=tuple(sorted(movers - {"pedestrian"}))))
        dynamic = cells_of(live, wt.is_dynamic(labels) & in_band(live, grid), grid)
        assert not (rest.changed & ~dynamic).any()
    assert dropped > 0  # summer crowns differ from the winter map's: the diagnostic bites
    with pytest.raises(ConfigError, match=r"\['oak'\] are not simulator kinds"):
        GroundTruthConfig(unchanged_kinds=("oak",))


def test_exact_truth_needs_labels(sim_world: dict[str, Any]) -> None:
    scan = Scan(np.zeros((10, 4), np.float32), np.eye(4), 0, "x")
    with pytest.raises(ValueError, match="needs a simulated scan with per-point labels"):
        truth_exact(scan, sim_world["truth"], sim_world["world"], "WI", "SP", sim_world["bev"])


def test_data_truth_agrees_with_exact_truth(sim_world: dict[str, Any]) -> None:
    # Measured on these 8 scans (tiny world, seed 0): default rule F1 ~0.6 against a chance
    # F1 of ~0.15; the seeds' literal cell-wise rule ~0.26 (see the module docstring).
    season = "2012-03-31"
    indices = list(range(4, 100, 12))
    session, exact = exact_truths(sim_world, season, indices)
    map_session = open_session("nclt", sim_world["root"], sim_world["truth"].map_season)
    data = truth_from_data(session, indices, map_session, sim_world["bev"], progress=False)
    assert all(t.accepted for t in data)
    default = agreement(data, exact)
    literal = agreement(
        truth_from_data(
            session, indices, map_session, sim_world["bev"],
            GroundTruthConfig(tolerance_cells=0, visibility=False), progress=False,
        ),
        exact,
    )  # fmt: skip
    assert default["images"] == len(indices)
    assert default["f1"] > 0.45 and default["f1"] > 2.5 * default["chance_f1"]
    assert default["precision"] > 2.5 * default["chance_precision"] and default["recall"] > 0.5
    assert literal["f1"] < default["f1"] - 0.15
