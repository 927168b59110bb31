"""Change ground truth: grids and labelling rules (hand-made), from data (KITTI 09 with an
inserted object) and exact from the simulator (tiny world), and how well the two agree."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from toolkit.core.errors import ConfigError
from toolkit.core.geometry import yaw_of
from toolkit.datasets import open_session
from toolkit.datasets.scan import Scan, Session
from toolkit.image.bev import BEVConfig, cell_indices, mnth_image
from toolkit.image.stacks import level_points
from toolkit.score.metrics import agreement
from toolkit.truth.groundtruth import (
    CellTruth,
    GroundTruthConfig,
    cells_of,
    changed_cells,
    height_grid,
    in_band,
    register,
    rejected,
    relabel,
    seen_cells,
    sweep_th,
    truth_exact,
    truth_from_data,
    truth_from_scan,
    truth_grid,
)
from toolkit.truth.registration import RegistrationConfig
from toolkit.truth.registration import register as register_in_registration

KITTI_BEV = BEVConfig(height_offset_m=1.73)  # HDL-64E ~1.73 m above ground (KITTI devkit)


def test_register_is_importable_from_groundtruth() -> None:
    assert register is register_in_registration


# ----------------------------------------------------------------------------- grids
def test_truth_grid_covers_the_image_window() -> None:
    # 128 px x 0.6 m = 76.8 m = 256 cells of 0.3 m (seed 000's evaluation grid).
    grid = truth_grid(BEVConfig(height_offset_m=1.73), 0.3)
    assert (grid.size, grid.resolution_m, grid.height_offset_m) == (256, 0.3, 1.73)
    assert (grid.z_min_m, grid.z_max_m) == (0.5, 1.5)
    with pytest.raises(ConfigError, match=r"cell_m=0.7 does not divide the image window 76.8 m"):
        truth_grid(BEVConfig(), 0.7)


def test_height_grid_known_values() -> None:
    # 256 cells of 0.3 m, offset 0: a point at x = y = 0.15 m falls in row = floor(128 - 0.5)
    # = 127, col 127; z = 1.0 m -> MNTH (1.0 - 0.5) / 1.0 = 0.5. A point at exactly z_min is
    # occupied with MNTH 0; one at z = 2 m is outside the band.
    grid = truth_grid(BEVConfig(), 0.3)
    points = np.array([[0.15, 0.15, 1.0], [-3.0, 0.15, 0.5], [6.0, 6.0, 2.0]], np.float32)
    heights, occupied = height_grid(points, grid)
    assert heights[127, 127] == 0.5 and occupied[127, 127]
    assert occupied[138, 127] and heights[138, 127] == 0.0  # row floor(128 + 10) = 138
    assert occupied.sum() == 2 and np.count_nonzero(heights) == 1


@settings(max_examples=30, deadline=None)
@given(hnp.arrays(np.float32, (50, 3), elements=st.floats(-40, 40, width=32)), st.floats(-2, 2))
def test_in_band_is_mnth_window(points: np.ndarray, offset: float) -> None:
    # Dropping the points in_band rejects leaves the MNTH image unchanged, and the rejected
    # ones alone give an empty image: both use one float32 height test.
    bev = truth_grid(BEVConfig(height_offset_m=offset), 0.3)
    band = in_band(points, bev)
    assert np.array_equal(mnth_image(points[band], bev), mnth_image(points, bev))
    assert not mnth_image(points[~band], bev).any()


def test_seen_cells_shadow_model() -> None:
    # 4 x 4 cells of 10 m (offset 0, band [0.5, 1.5]), sensor at the centre; cell centres at
    # x, y in {15, 5, -5, -15} for rows / cols 0..3. 90-degree azimuth bins. An in-band return
    # at (12, 5) (13 m) and a ground return at (16, 8) (17.9 m) share the bin [0, 90) deg:
    # it is seen up to min(17.9, 13) + one cell = 23 m, so all four cells with x, y > 0 are
    # (the farthest centre, (15, 15), is 21.2 m away). The other bins hold no return (reach 0):
    # seen up to 10 m, i.e. the centres (5, -5), (-5, 5), (-5, -5) at 7.1 m.
    grid = BEVConfig(size=4, resolution_m=10.0)
    points = np.array([[12.0, 5.0, 1.0], [16.0, 8.0, 0.0]], np.float32)
    seen = seen_cells(points, np.zeros(2), grid, 90.0)
    expected = np.zeros((4, 4), dtype=bool)
    expected[:2, :2] = True
    expected[1, 2] = expected[2, 1] = expected[2, 2] = True
    assert np.array_equal(seen, expected)
    # Move the in-band return to 4 m: it now shadows the (15, *) and (*, 15) cells of the bin.
    points[0] = (4.0, 1.0, 1.0)
    shadowed = seen_cells(points, np.zeros(2), grid, 90.0)
    assert shadowed[1, 1] and not shadowed[0, 0] and not shadowed[0, 1] and not shadowed[1, 0]


# ----------------------------------------------------------------------------- labels
def test_changed_cells_hand_made() -> None:
    # 8 x 8 grids, TH 20 %: (0, 0) live 0.8 vs map 0.5 -> |0.3| > 0.2 changed; (0, 1) 0.8 vs
    # 0.7 -> 0.1 not; (2, 2) live-only 0.9 vs empty 0 -> changed; (4, 4) live-only 0.1 ->
    # 0.1 not; (6, 6) map-only 0.6 -> changed.
    live, mapped = np.zeros((8, 8), np.float32), np.zeros((8, 8), np.float32)
    live[0, 0], mapped[0, 0] = 0.8, 0.5
    live[0, 1], mapped[0, 1] = 0.8, 0.7
    live[2, 2], live[4, 4], mapped[6, 6] = 0.9, 0.1, 0.6
    live_occ, map_occ = live > 0, mapped > 0
    literal = changed_cells(live, mapped, live_occ, map_occ, 20.0)
    assert sorted(zip(*np.nonzero(literal))) == [(0, 0), (2, 2), (6, 6)]
    # Tolerance 1 cell: (0, 0) finds map 0.7 at (0, 1), within 0.1 -> no change; the map cell
    # (0, 0) = 0.5 finds live 0.8 at (0,0)/(0,1) only (0.3 > 0.2): still changed from the map side.
    tolerant = changed_cells(live, mapped, live_occ, map_occ, 20.0, tolerance_cells=1)
    assert sorted(zip(*np.nonzero(tolerant))) == [(0, 0), (2, 2), (6, 6)]
    # A live 0.55 at (1, 0): the map 0.5 at (0, 0) now has a match (0.05) one cell away, and
    # the new live cell matches the map 0.5 too.
    live[1, 0] = 0.55
    live_occ = live > 0
    tolerant = changed_cells(live, mapped, live_occ, map_occ, 20.0, tolerance_cells=1)
    assert sorted(zip(*np.nonzero(tolerant))) == [(2, 2), (6, 6)]
    # Visibility: the live scan could not see (6, 6), the map could not see (2, 2).
    live_seen, map_seen = np.ones((8, 8), dtype=bool), np.ones((8, 8), dtype=bool)
    live_seen[6, 6] = map_seen[2, 2] = False
    hidden = changed_cells(live, mapped, live_occ, map_occ, 20.0, 1, live_seen, map_seen)
    assert not hidden.any()
    live_seen[6, 6] = True
    assert sorted(
        zip(
            *np.nonzero(
                changed_cells(live, mapped, live_occ, map_occ, 20.0, 1, live_seen, map_seen)
            )
        )
    ) == [(6, 6)]


grids = hnp.arrays(
    np.float32,
    (12, 12),
    elements=st.sampled_from([float(np.float32(v)) for v in (0.0, 0.1, 0.3, 0.55, 0.9)]),
)


@settings(max_examples=40, deadline=None)
@given(grids, grids, st.sampled_from([4.0, 8.0, 20.0, 40.0, 60.0]))
def test_literal_rule_is_the_seeds_definition(
    live: np.ndarray, mapped: np.ndarray, th: float
) -> None:
    # Reference (seeds 000/001): occupied in either and |live - map| > TH% of the max (1).
    occupied = (live > 0) | (mapped > 0)
    reference = occupied & (np.abs(live - mapped) > th / 100)
    assert np.array_equal(changed_cells(live, mapped, live > 0, mapped > 0, th), reference)


@settings(max_examples=40, deadline=None)
@given(grids, grids, st.integers(0, 2))
def test_labels_shrink_with_threshold_and_tolerance(
    live: np.ndarray, mapped: np.ndarray, tol: int
) -> None:
    def label(th: float, t: int) -> np.ndarray:
        return changed_cells(live, mapped, live > 0, mapped > 0, th, t)

    assert not (label(40.0, tol) & ~label(20.0, tol)).any()  # higher TH: a subset
    assert not (label(20.0, tol + 1) & ~label(20.0, tol)).any()  # more tolerance: a subset
    assert not (label(20.0, tol) & ~((live > 0) | (mapped > 0))).any()  # only occupied cells


def make_truth(changed: np.ndarray, occupied: np.ndarray, **kw: Any) -> CellTruth:
    """A data-sourced truth around hand-made grids (heights: 1 where changed, else 0)."""
    height = changed.astype(np.float32)
    fields: dict[str, Any] = dict(
        changed=changed, live_height=height, map_height=np.zeros_like(height),
        live_occupied=occupied, map_occupied=np.zeros_like(occupied),
        live_seen=np.ones_like(occupied), map_seen=np.ones_like(occupied), cell_m=0.3,
        source="data", th_percent=20.0, tolerance_cells=0, scan_index=0, stamp=0,
        registration=None, T_world_sensor=np.eye(4),
    )  # fmt: skip
    fields.update(kw)
    return CellTruth(**fields)


def test_relabel_and_sweep_th() -> None:
    # Live heights 0.3 and 0.5 over an empty map: changed at TH 20 (both), at TH 40 (0.5 only),
    # at TH 60 none.
    live = np.zeros((4, 4), np.float32)
    live[0, 0], live[1, 1] = 0.3, 0.5
    truth = make_truth(live > 0, live > 0, live_height=live)
    sweep = sweep_th([truth], (20.0, 40.0, 60.0))
    assert [int(v[0].changed.sum()) for v in sweep.values()] == [2, 1, 0]
    assert sweep[40.0][0].th_percent == 40.0 and truth.th_percent == 20.0  # a copy
    assert truth.change_ratio == 1.0 and sweep[40.0][0].change_ratio == 0.5
    with pytest.raises(ValueError, match="exact truth has no TH to sweep"):
        relabel(make_truth(live > 0, live > 0, source="exact"), 20.0)


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("cell_m", 0.0, r"GroundTruthConfig.cell_m must be a number > 0 \(got 0.0\)"),
        ("th_percent", 120.0, r"th_percent must be a number in \[0, 100\] \(got 120.0\)"),
        ("k_nearest", 0, r"k_nearest must be an integer >= 1 \(got 0\)"),
    ],
)
def test_bad_config_raises(field: str, value: object, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        GroundTruthConfig(**{field: value})  # type: ignore[arg-type]


# ----------------------------------------------------------------------------- from data
@pytest.fixture(scope="module")
def kitti(shared_path: Callable[[str], Path]) -> Session:
    return open_session(
        "kitti", shared_path("kitti09_seq09_f3_f10-14").parent, "kitti09_seq09_f3_f10-14"
    )


def box_points(centre_xy: tuple[float, float], rng: np.random.Generator) -> np.ndarray:
    """float32 [3000, 4]: a 4 m x 2 m box of points 0.6-1.4 m above the ground at
    ``centre_xy`` (KITTI sensor frame, 1.73 m above the ground): an object that appeared."""
    n = 3000
    return np.c_[
        rng.uniform(-2, 2, n) + centre_xy[0],
        rng.uniform(-1, 1, n) + centre_xy[1],
        rng.uniform(0.6, 1.4, n) - 1.73,
        np.zeros(n),
    ].astype(np.float32)


def test_kitti_inserted_box_is_the_change(kitti: Session) -> None:
    # Live = frame 11, map = frames 10 and 12 (same drive, 0.4 m apart: almost nothing
    # changed). A box inserted into the live scan where it holds nothing in the band must
    # become changed cells -- all of them without the visibility model, the ones the map scan
    # could see with it -- and nothing else may change.
    names = [p.stem for p in kitti.paths]
    map_session = kitti.subset([names.index("000010"), names.index("000012")])
    live = kitti[names.index("000011")]
    box = box_points((8.0, -6.0), np.random.default_rng(0))
    boxed = Scan(np.concatenate([live.points, box]), live.pose, live.stamp, live.session)
    footprint = cells_of(
        level_points(box, live.pose), np.ones(len(box), bool), truth_grid(KITTI_BEV, 0.3)
    )
    assert footprint.sum() > 80  # ~13 x 7 cells of 0.3 m
    for visibility in (False, True):
        config = GroundTruthConfig(
            visibility=visibility, registration=RegistrationConfig(global_fallback=False)
        )
        base = truth_from_scan(live, map_session, KITTI_BEV, config)
        assert base.accepted and base.fitness > 0.8 and base.source == "data"
        assert base.change_ratio < 0.05 and not (base.changed & ~base.occupied).any()
        assert not base.live_occupied[footprint].any()  # the box goes where the band is empty
        truth = truth_from_scan(boxed, map_session, KITTI_BEV, config)
        expected = footprint & truth.map_seen
        assert expected.sum() > 0.7 * footprint.sum()
        assert not (truth.changed[footprint] ^ expected[footprint]).any()
        # Elsewhere the labels stay, up to a few cells: the box moves the registration ~2 mm.
        assert (truth.changed ^ base.changed)[~footprint].sum() <= 5


def test_rejections_are_reported_not_fatal(kitti: Session) -> None:
    names = [p.stem for p in kitti.paths]
    map_session = kitti.subset([names.index("000010")])
    config = GroundTruthConfig(radius_m=1.0, registration=RegistrationConfig(global_fallback=False))
    live_idx = [names.index("000011"), names.index("000003")]  # 0.4 m and ~2.7 m from frame 10
    truths = truth_from_data(kitti, live_idx, map_session, KITTI_BEV, config, progress=False)
    assert [t.accepted for t in truths] == [True, False]
    assert rejected(truths) == [(live_idx[1], "no map scan within 1 m")]
    noise = np.random.default_rng(0).uniform(-30, 30, (5000, 4)).astype(np.float32)
    live = kitti[names.index("000011")]
    bad = truth_from_scan(
        Scan(noise, live.pose, live.stamp, "noise"), map_session, KITTI_BEV, config
    )
    assert not bad.accepted and bad.reason.startswith("fitness")
    assert np.array_equal(bad.T_world_sensor, live.pose)  # grids use the prior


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
