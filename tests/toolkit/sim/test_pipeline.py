"""simulate() end to end: files, determinism, the NCLT layout, frames, skips, the CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from diagnosis.cli import main
from tests.fixtures.sim import EXACT, Tiny, file_hashes, true_pose_of
from toolkit.core.errors import ConfigError
from toolkit.core.geometry import pose_error
from toolkit.datasets import open_session
from toolkit.datasets.nclt import read_groundtruth, read_velodyne_sync
from toolkit.sim import (
    MAP_SEASON,
    SEASONS,
    World,
    sim_config,
    simulate,
)
from toolkit.sim.pipeline import band_cells
from toolkit.sim.world import ScanReturns


class TestConfig:
    def test_negative_seed_is_refused_before_anything_is_written(self, tmp_path: Path) -> None:
        with pytest.raises(ConfigError, match="seed must be a non-negative integer, got -1"):
            simulate(tmp_path / "w", "tiny", seed=-1, progress=False)
        assert not (tmp_path / "w").exists()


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


class TestNcltLayout:
    def test_reader_opens_every_season(self, tiny: Tiny, tiny_loaded: World) -> None:
        root, summary = tiny.root, tiny.summary
        lo, hi = tiny_loaded.bounds()
        for season in SEASONS:
            session = open_session("nclt", root, season)
            assert len(session) == summary.scans[season] > 80
            expected = 3 if season == MAP_SEASON else 1
            assert int(session.traversals.max()) + 1 == expected
            xy = session.positions[:, :2]
            assert (xy > lo).all() and (xy < hi).all()
            # The body origin rides 0.5 m above the terrain (+ the written pose noise).
            ground = tiny_loaded.terrain.height(xy)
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


class TestOutputs:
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


def test_band_cells_keep_a_point_at_the_window_edge_inside() -> None:
    """Regression: `--azimuth-step-deg 0.16` died with IndexError (index 65608 of 65536): a
    band point just inside +38.4 m rounded onto cell 256."""
    edge = np.nextafter(np.float32(38.4), np.float32(0.0))
    xyz = np.array([[edge, edge, 0.5], [-38.4, 0.0, 0.5], [38.4, 0.0, 0.5], [0.0, 0.0, 3.0]],
                   np.float32)  # fmt: skip
    n = len(xyz)
    scan = ScanReturns(xyz, np.zeros(n, np.uint8), np.zeros(n, np.int64), np.zeros(n, np.uint8),
                       np.arange(n), np.eye(4))  # fmt: skip
    band, cells = band_cells(scan, 0.5)
    # The edge point's float32 cell coordinate rounds to 256: outside the window, not a crash.
    assert (np.float32(edge) + np.float32(38.4)) / np.float32(0.3) >= 256
    assert band.tolist() == [False, True, False, False]
    assert cells.max() < 256 * 256 and cells.min() >= 0


def test_band_cells_agree_with_the_sensor_frame_points() -> None:
    from toolkit.sim import World

    world = World(sim_config("tiny", route_length_m=60.0), 2)
    scan = world.scan("2012-08-04", 0, 5)
    band, cells = band_cells(scan, 0.5)
    xyz = scan.xyz
    h = xyz[:, 2] + 0.5
    ij = np.floor((xyz[:, :2] + 38.4) / 0.3)
    ref = (h >= 0.5) & (h <= 1.5) & (ij >= 0).all(axis=1) & (ij < 256).all(axis=1)
    assert ref.sum() > 100
    # The one-row height and the band-only xy may differ from the full transform by an ulp.
    assert (band != ref).sum() <= 2
    same = band & ref
    ij_band = ij[band]
    np.testing.assert_array_equal(
        cells[same[band]], (ij_band[:, 0] * 256 + ij_band[:, 1])[same[band]].astype(np.int64)
    )
