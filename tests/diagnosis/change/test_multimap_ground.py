from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from diagnosis.change.multimap_ground import (
    GroundConfig,
    ground_scores,
    ground_table,
    pixel_places,
    pixel_squares,
)
from toolkit.core.errors import ConfigError
from toolkit.image.places import PlaceConfig, PlaceTable

# Four 10 m cells around the origin; ids follow the sorted cells:
# (-1, -1) -> 0, (-1, 0) -> 1, (0, -1) -> 2, (0, 0) -> 3.
PLACES = PlaceTable(
    PlaceConfig(cell_m=10.0, min_images=1),
    np.array([[-1, -1], [-1, 0], [0, -1], [0, 0]]),
    np.ones(4, dtype=np.int64),
)


def pose(x: float, y: float, yaw: float) -> np.ndarray:
    out = np.eye(4)
    out[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    out[:2, 3] = x, y
    return out


def test_pixel_places_follow_the_pose() -> None:
    # A 4 x 4 image at 5 m: pixel (i, j) is centred at x = 5 (1.5 - i), y = 5 (1.5 - j), so
    # the top-left 2 x 2 pixels (x, y > 0) lie in cell (0, 0) = place 3, the top-right in
    # (0, -1) = 2, the bottom-left in (-1, 0) = 1, the bottom-right in (-1, -1) = 0.
    poses = np.stack([pose(0, 0, 0), pose(0, 0, np.pi / 2), pose(100, 0, 0)])
    labels = pixel_places(poses, PLACES, 4, 5.0)
    assert labels.shape == (3, 4, 4) and labels.dtype == np.int64
    assert labels[0].tolist() == [[3, 3, 2, 2]] * 2 + [[1, 1, 0, 0]] * 2
    # Turned 90 deg left, the sensor's +x points to world +y: (x, y) -> (-y, x), so the
    # top-left pixel (7.5, 7.5) lands at (-7.5, 7.5), cell (-1, 0) = place 1.
    assert labels[1].tolist() == [[1, 1, 3, 3]] * 2 + [[0, 0, 2, 2]] * 2
    assert (labels[2] == -1).all()  # 100 m away, on no place
    with pytest.raises(ValueError, match=r"poses must be \[B, 4, 4\]"):
        pixel_places(np.eye(4), PLACES, 4, 5.0)


def test_evidence_on_one_place_scores_only_that_place() -> None:
    labels = pixel_places(pose(0, 0, 0)[None], PLACES, 4, 5.0)
    evidence = (labels == 2).astype(np.float32) * 0.8
    counted = np.ones_like(labels, dtype=bool)
    ids = np.array([0, 1, 2, 3])
    mean = ground_scores(evidence, labels, counted, ids, GroundConfig(reduce="mean"), 5.0)
    assert mean.tolist() == pytest.approx([0, 0, 0.8, 0])
    # area: 4 pixels x 0.8 x 25 m^2, one query sees the place -> 80 m^2.
    area = ground_scores(evidence, labels, counted, ids, GroundConfig(reduce="area"), 5.0)
    assert area.tolist() == pytest.approx([0, 0, 80.0, 0])
    above = GroundConfig(reduce="above", threshold=0.9)  # 0.8 is not above 0.9
    assert ground_scores(evidence, labels, counted, ids, above, 5.0).tolist() == [0, 0, 0, 0]
    # Rows follow place_ids, not the label order; a place no pixel reaches scores 0.
    by_mean = GroundConfig(reduce="mean")
    some = ground_scores(evidence, labels, counted, np.array([2, 7]), by_mean, 5.0)
    assert some.tolist() == pytest.approx([0.8, 0.0])


def test_only_counted_pixels_and_seeing_queries_count() -> None:
    # Two queries over the same ground; only the first query's top-left pixel is counted
    # (evidence 1): mean over place 3's counted pixels = 1; area divides by the one query
    # that has a counted pixel on place 3: 1 x 25 m^2 / 1.
    labels = np.repeat(pixel_places(pose(0, 0, 0)[None], PLACES, 4, 5.0), 2, axis=0)
    evidence = np.ones((2, 4, 4), dtype=np.float32)
    counted = np.zeros((2, 4, 4), dtype=bool)
    counted[0, 0, 0] = True
    ids = np.arange(4)
    mean = GroundConfig(reduce="mean")
    assert ground_scores(evidence, labels, counted, ids, mean, 5.0)[3] == 1.0
    area = ground_scores(evidence, labels, counted, ids, GroundConfig(reduce="area"), 5.0)
    assert area.tolist() == pytest.approx([0, 0, 0, 25.0])
    counted[1, 0, 0] = True  # a second seeing query halves the per-query area
    area = ground_scores(evidence, labels, counted, ids, GroundConfig(reduce="area"), 5.0)
    assert area[3] == pytest.approx(25.0)
    evidence[1] = 0.0
    assert ground_scores(evidence, labels, counted, ids, GroundConfig(reduce="area"), 5.0)[
        3
    ] == pytest.approx(12.5)
    with pytest.raises(ValueError, match="must have one shape"):
        ground_scores(evidence[:1], labels, counted, ids, GroundConfig(), 5.0)
    with pytest.raises(ConfigError, match="reduce must be"):
        GroundConfig(reduce="max")  # type: ignore[arg-type]


def test_union_averages_each_square_over_the_queries_that_show_it() -> None:
    # Queries 0 and 1 show the same ground (one pose), with evidence 1 and 0: each square's
    # mean is 0.5, so place 3's four squares give 4 x 0.5 x 25 m^2 = 50 m^2, whatever the
    # number of queries. Query 2, 10 m further along x, has its top rows at x = 17.5, 12.5
    # (cell ix 1, no place) and its bottom rows at x = 7.5, 2.5: the squares of queries 0
    # and 1's top rows (places 3 and 2), where it adds evidence 1: their mean becomes 2/3.
    poses = np.stack([pose(0, 0, 0), pose(0, 0, 0), pose(10, 0, 0)])
    labels = pixel_places(poses, PLACES, 4, 5.0)
    squares = pixel_squares(poses, 4, 5.0)
    assert (squares[0] == squares[1]).all() and (squares[2, 2:] == squares[0, :2]).all()
    evidence = np.zeros((3, 4, 4), dtype=np.float32)
    evidence[0] = 1.0
    counted = np.ones_like(evidence, dtype=bool)
    ids = np.arange(4)
    union = GroundConfig(reduce="union")
    two = ground_scores(evidence[:2], labels[:2], counted[:2], ids, union, 5.0, squares[:2])
    assert two.tolist() == pytest.approx([50.0] * 4)
    evidence[2] = 1.0
    three = ground_scores(evidence, labels, counted, ids, union, 5.0, squares)
    # places 2 and 3: four squares each at (1 + 0 + 1) / 3; places 0 and 1 still 0.5 each.
    assert three.tolist() == pytest.approx([50.0, 50.0, 100 * 2 / 3, 100 * 2 / 3])
    with pytest.raises(ValueError, match="union needs"):
        ground_scores(evidence, labels, counted, ids, union, 5.0)


def test_table_blames_the_map_whose_own_place_changed() -> None:
    # Query 0 sits in place 3, query 1 in place 0 (both see all four places). Map b shows
    # evidence 1 on place 3's ground only; map a none. So b is the suspect at place 3 (its
    # score 1 is the largest pair), and query 0 is inconsistent with b (its own place's
    # evidence 1 > median 0.5 over the two maps) while query 1 is consistent with both.
    labels = np.repeat(pixel_places(pose(0, 0, 0)[None], PLACES, 4, 5.0), 2, axis=0)
    occupied = np.ones((2, 4, 4), dtype=bool)
    ev_b = (labels == 3).astype(np.float32)
    maps = {"a": (np.zeros_like(ev_b), occupied), "b": (ev_b, occupied)}
    mean = GroundConfig(reduce="mean")
    out = ground_table(maps, labels, np.array([3, 0]), 5.0, mean, query_set="a held-out")
    assert out.maps == ["a", "b"] and out.places.tolist() == [0, 3]
    assert out.inconsistency.tolist() == [[0.0, 0.0], [0.0, 1.0]]
    assert out.counts.tolist() == [1, 1] and out.query_session == "a"
    assert out.consistent.tolist() == [[True, False], [True, True]]
    assert out.flagged == []  # each place has one query, fewer than min_queries (3)
    with pytest.raises(ConfigError, match="at least two maps"):
        ground_table({"a": maps["a"]}, labels, np.array([3, 0]), 5.0)


def test_ground_diagnosis_on_the_tiny_world(tiny_stacks: Path) -> None:
    """The raw twin difference (no network) against each map's own twins, end to end: a
    table of the queried places x maps; by the default union, each an area of evidence in
    [0, 1] over the ground seen, so at most the place's cell."""
    from diagnosis.change.multimap_ground import ground_diagnosis
    from toolkit.image.preprocess import open_stacks

    stacks = open_stacks(tiny_stacks)
    maps = list(stacks.stacks)[:3]
    out = ground_diagnosis(stacks, {m: (None, None) for m in maps}, ground=GroundConfig(twins=2))
    assert out.maps == maps and out.query_set.endswith("held-out")
    assert out.inconsistency.shape == (len(out.places), 3) and len(out.places) > 0
    assert np.isfinite(out.inconsistency).all()
    cell_m2 = stacks.places.config.cell_m**2
    assert ((out.inconsistency >= 0) & (out.inconsistency <= cell_m2)).all()
    assert out.inconsistency.max() > 0
    assert out.consistent.shape == (out.counts.sum(), 3)
    with pytest.raises(ConfigError, match="no session"):
        ground_diagnosis(stacks, {"nowhere": (None, None), maps[0]: (None, None)})


def test_ground_maps_read_the_query_sessions_nearby_scans(
    tiny_stacks: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Evidence with live_views through an untrained network: the nearby scans' free space is
    cast once for every map of one setting, only ever adds removed evidence (somewhere more),
    and the table of other per-map evidence on the same pixels is ground_table's."""
    import torch

    import diagnosis.evidence.visibility as visibility
    from diagnosis.change.multimap_ground import ground_maps
    from diagnosis.evidence.registry import EvidenceConfig
    from diagnosis.localizer.classifier import ClassifierConfig, ClassifierLocalizer, build_model
    from toolkit.image.preprocess import open_stacks

    stacks = open_stacks(tiny_stacks)
    names = list(stacks.stacks)[:3]
    shape = stacks.stacks[names[0]].float_images(np.array([0])).shape[1:]
    torch.manual_seed(0)
    net = build_model(ClassifierConfig(), shape[0], len(stacks.places))
    loc = ClassifierLocalizer(net, stacks.places, tuple(shape))
    casts = []
    real = visibility.live_seen_free
    monkeypatch.setattr(
        visibility, "live_seen_free", lambda *a, **k: casts.append(a[2:]) or real(*a, **k)
    )
    ground = GroundConfig(twins=2)
    plain = ground_maps(stacks, {m: (EvidenceConfig(), loc) for m in names}, ground=ground)
    live = EvidenceConfig(live_views=2)
    wide = ground_maps(stacks, {m: (live, loc) for m in names}, ground=ground)
    assert casts == [(2, live.seen_reach_m)]  # once for the three maps
    assert plain.query_set == wide.query_set and np.array_equal(plain.squares, wide.squares)
    for m in names:
        (a, occ_a), (b, occ_b) = plain.evidence[m], wide.evidence[m]
        assert np.array_equal(occ_a, occ_b)
        assert (b >= a - 1e-5).all()
    assert any((wide.evidence[m][0] > plain.evidence[m][0] + 1e-3).any() for m in names)
    occupied = {m: (o.astype(np.float32), o) for m, (_, o) in plain.evidence.items()}
    table = plain.table(evidence=occupied)
    direct = ground_table(
        occupied, plain.pixel_place, plain.targets, plain.resolution_m, squares=plain.squares,
        query_set=plain.query_set,
    )  # fmt: skip
    assert np.array_equal(table.inconsistency, direct.inconsistency)
    cell_m2 = stacks.places.config.cell_m**2
    assert (table.inconsistency > 0).any() and (table.inconsistency <= cell_m2 + 1e-6).all()
