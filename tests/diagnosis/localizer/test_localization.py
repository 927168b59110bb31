"""Localization evaluation: its config checks and the report's classifier table."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from diagnosis.localizer.localization import (
    LocalizationReport,
    LocalizeConfig,
    QuerySet,
    refine_poses,
)
from toolkit.image.preprocess import open_stacks
from toolkit.image.stacks import ImageStack


def test_radii_must_be_positive() -> None:
    with pytest.raises(ValueError, match="radii_m"):
        LocalizeConfig(radii_m=(5.0, 0.0))
    with pytest.raises(ValueError, match="boundary_m"):
        LocalizeConfig(boundary_m=-1.0)


def test_the_classifier_table_shows_each_query_set() -> None:
    report = LocalizationReport(
        classifier={
            "WI held-out": {"n": 40, "top1": 0.75, "top5": 1.0, "top1_far": 0.8, "n_far": 30}
        }
    )
    lines = report.render().splitlines()
    assert lines[0] == "classifier place accuracy"
    assert lines[2] == f"{'WI held-out':<24}{40:>6}{'0.750':>8}{'1.000':>8}{'0.800':>11}{30:>7}"
    assert report.to_dict() == {"classifier": report.classifier, "recall": {}, "refinement": {}}


class _NearestPose:
    """A retrieval stand-in that returns the map image nearest the query's true pose among
    those at least 2 m from it: what the refine step does with a right coarse answer a few
    metres off, whatever the descriptor."""

    def __init__(self, query: ImageStack, database: ImageStack, items: np.ndarray) -> None:
        self.query, self.database, self.items = query, database, items
        self.images = torch.from_numpy(query.float_images(items))
        n = len(database.scan_index)
        self.index = SimpleNamespace(
            session_names=[database.session], sessions=np.zeros(n, np.int64),
            image_index=np.arange(n),
        )  # fmt: skip

    def neighbours(self, images: torch.Tensor, k: int) -> tuple[np.ndarray, np.ndarray]:
        same = (images[:, None] == self.images[None]).flatten(2).all(2)  # [B, items]
        picks = self.items[same.int().argmax(1).numpy()]
        xy, db = self.query.poses[picks, :2, 3], self.database.poses[:, :2, 3]
        d = np.linalg.norm(xy[:, None] - db[None], axis=2)
        d[d < 2.0] = np.inf
        return d.min(1, keepdims=True), d.argmin(1)[:, None]


@pytest.mark.parametrize("method", ["icp", "kiss-icp"])
def test_refine_brings_a_right_coarse_pose_closer(tiny_stacks: Path, method: str) -> None:
    """From a near map scan's pose (2-3 m off), either registration brings the median pose
    error down by at least 40% (it accepts half the scans here)."""
    stacks = open_stacks(tiny_stacks)
    query, database = stacks.stacks["2012-03-31"], stacks.stacks[stacks.map_session]
    qs = QuerySet("2012-03-31", query, np.arange(0, len(query.scan_index), 7))
    loc = _NearestPose(query, database, qs.indices)
    out = refine_poses(stacks, loc, qs, 6, method)  # type: ignore[arg-type]
    # measured: 3 of 6 accepted by either, median 2.11 m -> 1.11 (icp) / 1.14 (kiss-icp)
    assert out["n"] == 6 and out["accepted"] >= 3
    assert out["t_after_m"] < 0.6 * out["t_before_m"]
    assert out["r_after_deg"] < out["r_before_deg"]
