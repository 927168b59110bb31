"""Baselines: raw downsampled BEV and Scan Context retrieval, through the shared recall code."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from retrieval.baselines import (
    RawBEVConfig,
    ScanContextDatabase,
    build_raw_bev_index,
    image_ranker,
    rank_all,
    raw_bev_embed,
    raw_bev_localizer,
    scan_context_ranker,
)
from retrieval.evaluate import default_exclusion, recall_at_n
from retrieval.localizer import RetrievalLocalizer
from tests.synthetic import place_pattern_stack, write_stack
from toolkit.core.errors import DatasetError
from toolkit.core.geometry import invert, planar_pose, transform_points
from toolkit.datasets.scan import Session
from toolkit.image.places import PlaceConfig, PlaceTable
from toolkit.image.scancontext import ScanContextConfig, scan_context
from toolkit.image.stacks import ImageStack


def four_places() -> PlaceTable:
    cells = np.stack([np.arange(4), np.zeros(4, np.int64)], axis=1)
    return PlaceTable(PlaceConfig(), cells, np.full(4, 20))


class TestRawBEV:
    def test_area_downsampling_known_values(self) -> None:
        # 4 x 4 image of 0..15 -> 2 x 2 block means:
        # [[0, 1, 4, 5], [2, 3, 6, 7], [8, 9, 12, 13], [10, 11, 14, 15]] -> 2.5, 4.5, 10.5, 12.5.
        image = torch.arange(16.0).reshape(1, 1, 4, 4)
        np.testing.assert_allclose(raw_bev_embed(2)(image).numpy(), [[2.5, 4.5, 10.5, 12.5]])
        assert raw_bev_embed(32)(torch.zeros(3, 1, 128, 128)).shape == (3, 1024)
        assert raw_bev_embed(8)(torch.zeros(2, 3, 16, 16)).shape == (2, 192)

    def test_held_out_traversal_finds_its_place(self, tmp_path: Path) -> None:
        stack = place_pattern_stack(tmp_path / "s", n_places=4, per_place=8, traversals=3)
        db = np.flatnonzero(stack.traversals < 2)
        test = np.flatnonzero(stack.traversals == 2)
        index = build_raw_bev_index(stack, db, RawBEVConfig(size=16))
        assert len(index) == len(db) and index.dim == 256 and index.config.metric == "l1"
        loc = raw_bev_localizer(stack, db, four_places(), RawBEVConfig(size=16), k=5)
        ranked = rank_all(image_ranker(loc.neighbours, stack, 5), test, batch_size=7)
        assert ranked.shape == (len(test), 5)
        np.testing.assert_array_equal(index.places[ranked[:, 0]], stack.places[test])
        # Places are 40 m apart and every image of a place shows the same pattern, so at
        # 25 m recall@1 is perfect (within a place the position is not identifiable).
        res = recall_at_n(stack.xy[test], ranked, index.xy, radii_m=(25,), n_max=5)
        np.testing.assert_allclose(res.values, 1.0)
        pdv = loc.predict(torch.from_numpy(stack.float_images(test)))
        np.testing.assert_array_equal(pdv.argmax(1).numpy(), stack.places[test])

    def test_same_traversal_exclusion_stops_self_retrieval(self, tmp_path: Path) -> None:
        # Queries are database images themselves: unexcluded, each retrieves itself (0 m);
        # with the own-traversal exclusion the best answer comes from the other traversal.
        stack = place_pattern_stack(tmp_path / "s", n_places=4, per_place=8, traversals=2)
        db = np.arange(len(stack))
        index = build_raw_bev_index(stack, db, RawBEVConfig(size=16))
        loc = RetrievalLocalizer(raw_bev_embed(16), index, four_places(), stack.shape, k=20)
        queries = db[::5]
        ranked = rank_all(image_ranker(loc.neighbours, stack, 20), queries)
        np.testing.assert_array_equal(ranked[:, 0], queries)
        excl = default_exclusion(
            stack.session, stack.traversals[queries], index.item_sessions, index.traversals
        )
        assert "own traversal" in excl.description
        res = recall_at_n(
            stack.xy[queries], ranked, index.xy, radii_m=(0.1, 25), n_max=5, exclusion=excl
        )
        plain = recall_at_n(stack.xy[queries], ranked, index.xy, radii_m=(0.1, 25), n_max=5)
        np.testing.assert_allclose(plain.values[0], 1.0)  # itself, 0 m away
        # Traversals are 0.5 m apart: nothing of the other traversal lies within 0.1 m.
        assert res.protocol.without_positive[0] == len(queries)
        np.testing.assert_allclose(res.values[1], 1.0)  # the other traversal, same place

    def test_bad_size_raises(self) -> None:
        with pytest.raises(ValueError, match="size must be >= 1"):
            RawBEVConfig(size=0)


def pillar_world(seed: int = 0) -> np.ndarray:
    """World points ``[N, 3]``: 150 random vertical pillars (0.2 m point spacing) in a
    200 x 60 m strip, heights 1-6 m above a ground at z = 0."""
    rng = np.random.default_rng(seed)
    centres = np.stack([rng.uniform(-20, 220, 150), rng.uniform(-30, 30, 150)], axis=1)
    heights = rng.uniform(1.0, 6.0, 150)
    pts = [
        np.column_stack(
            [
                np.full(int(h / 0.2), c[0]),
                np.full(int(h / 0.2), c[1]),
                np.arange(0, h, 0.2)[: int(h / 0.2)],
            ]
        )
        for c, h in zip(centres, heights)
    ]
    return np.concatenate(pts)


def cloud_at(world: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """The world points within 80 m seen from ``pose`` (sensor 2 m above the ground)."""
    sensor = pose.copy()
    sensor[2, 3] = 2.0
    local = transform_points(invert(sensor), world)
    keep = np.hypot(local[:, 0], local[:, 1]) < 80
    return np.column_stack([local[keep], np.zeros(keep.sum())]).astype(np.float32)


def lidar_fixture(tmp_path: Path) -> tuple[Session, ImageStack, np.ndarray]:
    """A session of pillar scans: database every 4 m at yaw 0 (traversal 0), then queries 1.5
    m beside the path at headings 0.7 rad and pi (traversal 1). The stack's images are blank:
    Scan Context reads the clouds through ``stack.scan_index``."""
    world = pillar_world()
    xs = np.arange(0.0, 200.0, 4.0)
    q_xs = np.array([10.0, 50.0, 90.0, 130.0, 170.0])
    poses = [planar_pose(x, 0.0, 0.0) for x in xs]
    poses += [planar_pose(x, 1.5, 0.7 if i % 2 else np.pi) for i, x in enumerate(q_xs)]
    poses_arr = np.stack(poses)
    clouds = {f"{i}.bin": cloud_at(world, p) for i, p in enumerate(poses_arr)}
    paths = [Path(f"{i}.bin") for i in range(len(poses_arr))]
    stamps = np.arange(len(paths), dtype=np.int64) * 100_000
    stamps[len(xs) :] += 10**9  # a long gap: the queries are another traversal
    session = Session("world", "test", paths, stamps, poses_arr, lambda p: clouds[p.name])
    traversals = np.r_[np.zeros(len(xs), int), np.ones(len(q_xs), int)]
    stack = write_stack(
        tmp_path / "stack",
        np.zeros((len(paths), 1, 4, 4), np.uint8),
        poses_arr,
        traversals,
        np.full(len(paths), -1),
        session="world",
    )
    return session, stack, np.arange(len(xs))


class TestScanContext:
    def test_database_scan_retrieves_itself_first(self, tmp_path: Path) -> None:
        session, stack, db = lidar_fixture(tmp_path)
        database = ScanContextDatabase.from_stack(session, stack, db)
        assert len(database) == len(db) and database.descriptors.shape[1:] == (20, 60)
        descs = database.descriptors[[0, 17, 33]]
        dist, idx = database.search(descs, 3)
        np.testing.assert_array_equal(idx[:, 0], [0, 17, 33])
        np.testing.assert_allclose(dist[:, 0], 0.0, atol=1e-9)
        assert (np.diff(dist, axis=1) >= 0).all()

    def test_rotated_queries_beside_the_path_find_the_place(self, tmp_path: Path) -> None:
        # Ring keys are yaw invariant and the distance searches column shifts, so queries at
        # headings 0.7 rad and pi still retrieve a database scan within 4 m (the spacing).
        session, stack, db = lidar_fixture(tmp_path)
        database = ScanContextDatabase.from_stack(session, stack, db)
        queries = np.flatnonzero(stack.traversals == 1)
        ranked = rank_all(scan_context_ranker(database, session, stack, 10), queries, 2)
        assert ranked.shape == (5, 10)
        res = recall_at_n(stack.xy[queries], ranked, database.xy, radii_m=(4, 25), n_max=10)
        np.testing.assert_allclose(res.values[:, 0], [1.0, 1.0])

    def test_more_ranks_than_candidates_rerank_more_ring_key_neighbours(
        self, tmp_path: Path
    ) -> None:
        session, stack, db = lidar_fixture(tmp_path)
        database = ScanContextDatabase.from_stack(session, stack, db, candidates=3)
        dist, idx = database.search(database.descriptors[:2], 8)
        assert (idx >= 0).all() and len(set(idx[0])) == 8  # 8 ranks from 3 candidates
        assert (np.diff(dist, axis=1) >= 0).all()  # ... re-ranked by Scan Context distance
        # A database scan is its own best match either way (distance 0).
        _, i3 = database.search(database.descriptors[:2], 1)
        np.testing.assert_array_equal(i3[:, 0], [0, 1])
        np.testing.assert_array_equal(idx[:, 0], [0, 1])

    def test_short_database_pads(self) -> None:
        config = ScanContextConfig()
        cloud = np.random.default_rng(0).uniform(-20, 20, (200, 3)).astype(np.float32)
        database = ScanContextDatabase(scan_context(cloud, config)[None], np.eye(4)[None], config)
        dist, idx = database.search(scan_context(cloud, config)[None], 4)
        np.testing.assert_array_equal(idx, [[0, -1, -1, -1]])
        assert np.isinf(dist[0, 1:]).all()

    def test_errors(self, tmp_path: Path) -> None:
        session, stack, db = lidar_fixture(tmp_path)
        database = ScanContextDatabase.from_stack(session, stack, db[:5])
        with pytest.raises(ValueError, match=r"queries must be \[B, 20, 60\]"):
            database.search(np.zeros((1, 20, 30)), 1)
        with pytest.raises(ValueError, match=r"descriptors must be \[D, 20, 60\]"):
            ScanContextDatabase(np.zeros((2, 10, 60)), np.tile(np.eye(4), (2, 1, 1)))
        other = Session("elsewhere", "test", [], np.zeros(0), np.zeros((0, 4, 4)), lambda p: p)
        with pytest.raises(DatasetError, match="not the source of stack"):
            ScanContextDatabase.from_stack(other, stack, db[:2])
