"""The exact change truth written with a world (load_truth, WorldTruth)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.fixtures.sim import STATIC_KINDS, Tiny, true_pose_of
from toolkit.core.errors import DatasetError
from toolkit.datasets import open_session
from toolkit.sim import (
    MAP_SEASON,
    SEASONS,
    load_truth,
    load_world,
)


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
