"""Synthetic world + simulated HDL-32E: determinism, NCLT layout, frames, exact change truth, CLI."""

from __future__ import annotations

import hashlib
import io
import json
import subprocess
import sys
from contextlib import redirect_stderr, redirect_stdout
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from diagnosis.cli import main
from toolkit.core.config import from_dict
from toolkit.core.errors import ConfigError, DatasetError
from toolkit.core.geometry import pose_error
from toolkit.datasets import open_session
from toolkit.datasets.nclt import read_groundtruth, read_velodyne_sync
from toolkit.sim import (
    MAP_SEASON,
    SEASONS,
    SimConfig,
    SimSummary,
    World,
    load_true_poses,
    load_truth,
    load_world,
    sim_config,
    simulate,
)
from toolkit.sim.seasons import occupancy_schedule

STATIC_KINDS = {"building", "wall", "fence", "hedge", "bush", "pole", "shelter", "window", "kerb"}
MOVABLE = ["car", "bench", "table", "bin", "planter"]


@dataclass(frozen=True)
class Tiny:
    root: Path
    summary: SimSummary
    printed: str


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Tiny:
    """The tiny world of seed 3, written end to end by ``mapdiag simulate OUT --size tiny``."""
    root = tmp_path_factory.mktemp("tiny")
    printed = io.StringIO()
    with redirect_stdout(printed), redirect_stderr(io.StringIO()):
        assert main(["simulate", str(root), "--size", "tiny", "--seed", "3"]) == 0
    summary = simulate(root, "tiny", 3, progress=False)  # complete already: returns its summary
    return Tiny(root, summary, printed.getvalue())


@pytest.fixture(scope="module")
def tiny_world(tiny: Tiny) -> World:
    return load_world(tiny.root)


EXACT = {
    "route_length_m": 40.0,
    "map_traversals": 1,
    "range_noise_m": 0.0,
    "dropout": 0.0,
    "detection_range_m": 1e6,  # every return detected: the written scan is the exact one
    "glass_return": 0.0,
    "pedestrians_per_scan": 0.0,
    "terrain_relief_m": 0.0,  # flat ground at z = 0 (TestFrames)
    "terrain_slope": 0.0,
}


@pytest.fixture(scope="module")
def exact(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A short noise-free world (no dropout, range noise, pedestrians), in one process."""
    root = tmp_path_factory.mktemp("exact")
    simulate(root, "tiny", 5, config=sim_config("tiny", **EXACT), progress=False, workers=1)
    return root


@pytest.fixture(scope="module")
def exact_world(exact: Path) -> World:
    return load_world(exact)


def file_hashes(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def true_pose_of(root: Path, season: str, stamps: np.ndarray) -> np.ndarray:
    utime, poses = load_true_poses(root, season)
    index = np.searchsorted(utime, stamps)
    np.testing.assert_array_equal(utime[index], stamps)
    return poses[index]


class TestConfig:
    def test_presets_resolve_and_unknown_size_raises(self) -> None:
        assert sim_config("tiny").map_traversals == 3
        assert sim_config("small").map_traversals == 5
        with pytest.raises(ConfigError, match="unknown world size 'huge'"):
            sim_config("huge")

    def test_bad_values_name_the_field(self) -> None:
        with pytest.raises(
            ConfigError, match=r"SimConfig.change_rate must be in \[0, 1\] \(got 1.5\)"
        ):
            SimConfig(change_rate=1.5)
        with pytest.raises(ConfigError, match="traversal_gap_s"):
            SimConfig(traversal_gap_s=100.0)
        with pytest.raises(ConfigError, match="valid options"):
            from_dict(SimConfig, {"change_rat": 0.1})

    def test_negative_seed_is_refused_before_anything_is_written(self, tmp_path: Path) -> None:
        with pytest.raises(ConfigError, match="seed must be a non-negative integer, got -1"):
            simulate(tmp_path / "w", "tiny", seed=-1, progress=False)
        assert not (tmp_path / "w").exists()

    def test_route_that_does_not_fit_raises(self) -> None:
        with pytest.raises(ConfigError, match="route_length_m"):
            World(sim_config("tiny", route_length_m=5000.0), 0)


class TestDeterminism:
    def test_same_seed_gives_identical_files(self, tiny: Tiny, tmp_path: Path) -> None:
        simulate(tmp_path, "tiny", 3, progress=False, workers=1)
        first, second = file_hashes(tiny.root), file_hashes(tmp_path)
        assert len(first) > 1200  # every scan, its ids, the CSVs, the truth, the picture
        assert first.keys() == second.keys()
        assert [k for k in first if first[k] != second[k]] == []

    def test_files_do_not_depend_on_the_number_of_processes(
        self, exact: Path, tmp_path: Path
    ) -> None:
        # A fresh interpreter has not loaded open3d, so workers=2 really forks two processes.
        script = (
            "import json, sys; from toolkit.sim import sim_config, simulate; "
            "simulate(sys.argv[1], 'tiny', 5, config=sim_config('tiny', **json.loads(sys.argv[2])),"
            " progress=False, workers=2)"
        )
        cwd = Path(__file__).resolve().parents[3]
        subprocess.run(
            [sys.executable, "-c", script, str(tmp_path), json.dumps(EXACT)], check=True, cwd=cwd
        )
        first, second = file_hashes(exact), file_hashes(tmp_path)
        assert first.keys() == second.keys()
        assert [k for k in first if first[k] != second[k]] == []

    def test_different_seed_gives_a_different_world(self, tiny_world: World) -> None:
        other = World(sim_config("tiny"), 1)
        assert other.digest() != tiny_world.digest()
        assert not np.allclose(other.roads.nodes, tiny_world.roads.nodes)


class TestNcltLayout:
    def test_reader_opens_every_season(self, tiny: Tiny, tiny_world: World) -> None:
        root, summary = tiny.root, tiny.summary
        lo, hi = tiny_world.bounds()
        for season in SEASONS:
            session = open_session("nclt", root, season)
            assert len(session) == summary.scans[season] > 80
            expected = 3 if season == MAP_SEASON else 1
            assert int(session.traversals.max()) + 1 == expected
            xy = session.positions[:, :2]
            assert (xy > lo).all() and (xy < hi).all()
            # The body origin rides 0.5 m above the terrain (+ the written pose noise).
            ground = tiny_world.terrain.height(xy)
            np.testing.assert_allclose(session.positions[:, 2] - ground, 0.5, atol=0.15)

    def test_reader_poses_are_noisy_copies_of_the_true_poses(self, tiny: Tiny) -> None:
        root = tiny.root
        session = open_session("nclt", root, "2012-08-04")
        truth = true_pose_of(root, "2012-08-04", session.stamps)
        dt, dr = pose_error(session.poses, truth)
        # Written with sigma 0.05 m / 0.2 deg (AR(1), interpolated): errors are non-zero and small.
        assert 0.005 < float(np.median(dt)) < 0.15 and float(dt.max()) < 0.3
        assert float(np.degrees(dr.max())) < 1.2

    def test_ground_truth_rows_are_at_10_hz_between_scans(self, tiny: Tiny) -> None:
        root = tiny.root
        utime, _ = read_groundtruth(root / "ground_truth" / f"groundtruth_{MAP_SEASON}.csv")
        steps = np.diff(utime)
        within = steps[steps < 300_000_000]
        np.testing.assert_array_equal(within, 100_000)  # 10 Hz
        assert (steps > 600_000_000).sum() == 2  # 3 traversals, > 10 min apart
        session = open_session("nclt", root, MAP_SEASON)
        assert len(utime) > 5 * len(session)
        assert not np.isin(session.stamps, utime).all()  # the reader has to interpolate

    def test_velodyne_frame_is_nclt_z_down(self, tiny: Tiny) -> None:
        root = tiny.root
        path = sorted((root / MAP_SEASON / "velodyne_sync").glob("*.bin"))[3]
        raw = read_velodyne_sync(path)
        assert raw[:, 4].min() >= 0 and raw[:, 4].max() <= 31
        # Most returns are ground, 1.46 m *below* the Velodyne: positive z in its z-down frame.
        assert float(np.median(raw[:, 2])) > 1.0


class TestFrames:
    def test_points_read_back_match_the_raycast_to_nclt_quantisation(
        self, exact: Path, exact_world: World
    ) -> None:
        world = exact_world
        for season in SEASONS:
            session = open_session("nclt", exact, season)
            poses = true_pose_of(exact, season, session.stamps)
            for i in (0, len(session) // 2, len(session) - 1):
                scan = session[i]
                points, labels = world.raycast(season, poses[i])
                assert points.dtype == np.float32 and labels.dtype == np.int64
                assert scan.points.shape == points.shape
                # 5 mm grid per Velodyne axis: at most 2.5 mm per axis, 4.33 mm in norm.
                err = np.linalg.norm(scan.points[:, :3] - points[:, :3], axis=1)
                assert float(err.max()) <= 0.005
                np.testing.assert_array_equal(scan.labels, labels)
                assert float(np.abs(scan.points[:, 3] - points[:, 3]).mean()) < 3.0

    def test_ground_lies_body_height_below_the_sensor(
        self, exact: Path, exact_world: World
    ) -> None:
        world = exact_world
        _, poses = load_true_poses(exact, MAP_SEASON)
        points, labels = world.raycast(MAP_SEASON, poses[5])
        ground = points[labels == 0]
        # Level pose, flat ground at world z = 0, body origin 0.5 m up: sensor z = -0.5 m.
        np.testing.assert_allclose(ground[:, 2], -world.config.body_height_m, atol=1e-3)
        # Lowest beam: -30.67 deg from 0.5 + 0.957 m (+-0.8 deg mount roll) reaches the ground
        # at 1.457 / sin(30.67 deg) = 2.86 m (2.78-2.93 m).
        scan = world.cast(MAP_SEASON, poses[5])
        lowest = np.linalg.norm(scan.xyz_velodyne, axis=1)[(scan.laser == 0) & (scan.labels == 0)]
        assert 2.7 < float(lowest.min()) and float(lowest.max()) < 3.0

    def test_raycast_rejects_a_bad_pose(self, exact_world: World) -> None:
        with pytest.raises(ConfigError, match="T_world_sensor"):
            exact_world.raycast(MAP_SEASON, np.eye(3))


class TestChangeTruth:
    def test_changed_ids_are_the_objects_present_in_exactly_one_season(self, tiny: Tiny) -> None:
        truth = load_truth(tiny.root)
        assert truth.map_season == MAP_SEASON and truth.seasons == SEASONS
        for a in SEASONS:
            for b in SEASONS:
                expected = sorted(
                    i for i, o in truth.objects.items() if (a in o.seasons) != (b in o.seasons)
                )
                np.testing.assert_array_equal(truth.changed_ids(a, b), expected)
        kinds = {truth.objects[int(i)].kind for i in truth.changed_ids("WI", "SU")}
        assert {"car", "bicycle", "crown", "construction_fence", "container", "cabin"} <= kinds
        assert not kinds & STATIC_KINDS

    def test_every_labelled_point_lies_in_its_object(self, tiny: Tiny) -> None:
        root = tiny.root
        truth = load_truth(root)
        season = "2012-11-17"
        changed = truth.changed_ids(MAP_SEASON, season)
        session = open_session("nclt", root, season)
        poses = true_pose_of(root, season, session.stamps)
        n_changed = 0
        for i in range(0, len(session), 15):
            scan = session[i]
            world_xyz = scan.points[:, :3].astype(np.float64) @ poses[i][:3, :3].T + poses[i][:3, 3]
            labels = scan.labels
            assert labels is not None
            static = ~truth.is_dynamic(labels)
            ground = world_xyz[labels == 0]
            # On the terrain (meshed every 4 m: < 1 cm from the height field), up to noise.
            relief = load_world(root).terrain.height(ground[:, :2])
            np.testing.assert_allclose(ground[:, 2], relief, atol=0.12)
            for oid in np.unique(labels[static & (labels > 0)]):
                sel = labels == oid
                # Range noise 2 cm (6 sigma) + 5 mm quantisation.
                inside = truth.objects[int(oid)].contains(world_xyz[sel], margin_m=0.13)
                assert inside.all(), f"object {oid} ({truth.objects[int(oid)].kind})"
                n_changed += int(sel.sum()) if oid in changed else 0
        assert n_changed > 100

    def test_pedestrians_are_present_unique_per_scan_and_always_changed(self, tiny: Tiny) -> None:
        root, summary = tiny.root, tiny.summary
        truth = load_truth(root)
        session = open_session("nclt", root, MAP_SEASON)
        seen: set[int] = set()
        n_dynamic = 0
        for i in range(0, len(session), 4):
            labels = session[i].labels
            assert labels is not None
            dynamic = truth.is_dynamic(labels)
            same = truth.is_changed(labels, MAP_SEASON, MAP_SEASON)
            np.testing.assert_array_equal(same, dynamic)  # nothing else changes within a season
            assert set(truth.kinds(labels[dynamic])) <= {"pedestrian"}
            ids = set(np.unique(labels[dynamic]).tolist())
            assert not ids & seen
            seen |= ids
            n_dynamic += int(dynamic.sum())
        assert n_dynamic > 0
        # Within the map season only pedestrians are changed points.
        assert summary.changed_point_fraction[MAP_SEASON] == pytest.approx(
            summary.pedestrian_point_fraction[MAP_SEASON]
        )

    def test_load_truth_of_a_folder_without_a_world_raises(self, tmp_path: Path) -> None:
        with pytest.raises(DatasetError, match="world.json"):
            load_truth(tmp_path)


class TestChangeRate:
    def test_schedule_changes_exactly_the_rate(self) -> None:
        # 100 slots at occupancy 0.5 -> 50 instances; a rate of 0.2 removes round(0.2 * 50) = 10
        # per season step and as many arrive, so every season holds 50.
        rng = np.random.default_rng(0)
        schedule = occupancy_schedule(100, 0.5, 0.2, rng)
        present = [{(s, k0) for s, k0, k1 in schedule if k0 <= k <= k1} for k in range(4)]
        assert [len(p) for p in present] == [50, 50, 50, 50]
        assert [len(present[k] - present[k + 1]) for k in range(3)] == [10, 10, 10]

    def test_changed_point_fraction_grows_with_change_rate(self) -> None:
        # From WI to SP a rate r swaps r of the cars and furniture: changed points on them scale
        # about with r; foliage and the construction site change alike for every rate.
        fractions, movable = [], []
        for rate in (0.05, 0.6):
            world = World(sim_config("tiny", change_rate=rate), 0)
            changed_lut = world.present("SP") ^ world.present(MAP_SEASON)
            movable_lut = np.isin([world.kind_of(i) for i in range(world.n_objects)], MOVABLE)
            changed = moved = total = 0
            for pose in world.traversals["2012-03-31"][0].poses[::6]:
                _, labels = world.raycast("SP", pose)
                changed += int(changed_lut[labels].sum())
                moved += int((changed_lut & movable_lut)[labels].sum())
                total += len(labels)
            fractions.append(changed / total)
            movable.append(moved / total)
        assert fractions[1] > fractions[0]
        assert movable[1] > 4 * movable[0] > 0


class TestOutputs:
    def test_summary_counts(self, tiny: Tiny) -> None:
        summary = tiny.summary
        assert summary.places >= 6
        assert summary.traversals == {s: 3 if s == MAP_SEASON else 1 for s in SEASONS}
        assert summary.body_height_m == 0.5
        assert all(summary.changed_objects[f"{MAP_SEASON}/{s}"] > 0 for s in SEASONS[1:])
        assert (
            summary.changed_point_fraction["2012-08-04"]
            > summary.changed_point_fraction[MAP_SEASON]
        )

    def test_png_is_written(self, tiny: Tiny) -> None:
        data = (tiny.root / "sim" / "world.png").read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000

    def test_a_different_config_into_a_complete_world_raises(self, tiny: Tiny) -> None:
        with pytest.raises(ConfigError, match="overwrite"):
            simulate(tiny.root, "tiny", 1, progress=False)


class TestCli:
    def test_simulate_prints_a_summary_and_a_second_call_skips(
        self, tiny: Tiny, capsys: pytest.CaptureFixture[str]
    ) -> None:
        assert "places (40 m cells" in tiny.printed and "picture:" in tiny.printed
        for season in SEASONS:
            assert season in tiny.printed
        marker = tiny.root / "sim" / "complete.json"
        stamp = marker.stat().st_mtime_ns
        assert main(["simulate", str(tiny.root), "--size", "tiny", "--seed", "3"]) == 0
        assert "already complete" in capsys.readouterr().out
        assert marker.stat().st_mtime_ns == stamp

    def test_another_config_into_a_complete_world_is_a_one_line_error(
        self, tiny: Tiny, capsys: pytest.CaptureFixture[str]
    ) -> None:
        argv = ["simulate", str(tiny.root), "--size", "tiny", "--seed", "3", "--change-rate", "0.5"]
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert "overwrite" in err and err.count("\n") == 1
