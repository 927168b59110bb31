"""Change ground truth from data: its configuration, and KITTI 09 with an inserted object
(toolkit.truth.groundtruth)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from toolkit.core.errors import ConfigError
from toolkit.datasets import open_session
from toolkit.datasets.scan import Scan, Session
from toolkit.image.bev import BEVConfig
from toolkit.image.stacks import level_points
from toolkit.truth.cells import (
    cells_of,
    truth_grid,
)
from toolkit.truth.groundtruth import GroundTruthConfig, rejected, truth_from_data, truth_from_scan
from toolkit.truth.registration import RegistrationConfig

KITTI_BEV = BEVConfig(height_offset_m=1.73)  # HDL-64E ~1.73 m above ground (KITTI devkit)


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
