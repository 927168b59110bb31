"""Seen-through evidence: hand-made BEV images with known answers, properties, and the fused
evidence on the tiny world."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from diagnosis.evidence.visibility import (
    added_evidence,
    removed_evidence,
    seen_free,
    twin_seen_free,
)

RES = 0.6
N = 64  # image side: the sensor at the corner of pixels (31, 31) and (32, 32)


def image(*boxes: tuple[int, int, int, int]) -> torch.Tensor:
    """A ``[1, 1, N, N]`` BEV image occupied in the boxes (row0, row1, col0, col1)."""
    out = torch.zeros(1, 1, N, N)
    for r0, r1, c0, c1 in boxes:
        out[0, 0, r0:r1, c0:c1] = 0.5
    return out


WALL = (4, 6, 16, 48)  # 26-27 rows ahead of the sensor, across every ray through BOX
BOX = (14, 17, 30, 34)  # an object 15-17 rows ahead, in front of the wall
NEAR = (24, 26, 26, 38)  # a nearer obstacle on the same rays
BOX_CELLS = (slice(14, 17), slice(30, 34))


def removed(live: torch.Tensor, twin: torch.Tensor, **cast: float) -> torch.Tensor:
    return removed_evidence(live, twin[:, None], RES, **cast)[0]  # type: ignore[arg-type]


def test_a_box_gone_in_front_of_a_wall_is_flagged_removed() -> None:
    # the twin shows the wall and the box; the live sensor sees the wall through where it stood
    flags = removed(image(WALL), image(WALL, BOX))
    assert bool((flags[BOX_CELLS] == 1).all())
    assert flags.sum() == 12  # exactly the box's 3 x 4 pixels: the wall is in both


def test_a_box_hidden_behind_a_nearer_live_obstacle_is_not_flagged() -> None:
    flags = removed(image(WALL, NEAR), image(WALL, BOX))
    assert flags[BOX_CELLS].sum() == 0
    assert flags.sum() == 0


def test_rays_that_hit_nothing_say_nothing() -> None:
    # no wall: the live rays through the box's pixels returned nothing in the band
    assert removed(image(), image(BOX)).sum() == 0
    # unless such a ray is trusted to have passed (reach_m): 17 rows * 0.6 m < 12 m
    assert removed(image(), image(BOX), reach_m=12.0)[BOX_CELLS].sum() == 12


def test_a_box_new_where_the_twin_saw_free_space_is_flagged_added() -> None:
    # the twin's sensor saw the wall through where the live image now holds the box
    live = image(WALL, BOX)
    flags = added_evidence(live, seen_free(image(WALL), RES)[:, None])[0]
    assert bool((flags[BOX_CELLS] == 1).all()) and flags.sum() == 12
    # behind a nearer obstacle of the twin the box's pixels were not seen: no flag
    hidden = added_evidence(live, seen_free(image(WALL, NEAR), RES)[:, None])[0]
    assert hidden.sum() == 0


def test_free_space_stops_a_margin_before_the_hit() -> None:
    free = seen_free(image(WALL), RES, margin_m=0.0)[0]
    # column 32 (just right of the sensor): rows 6..27 are before the wall (rows 4-5); the
    # pixels next to the sensor span sectors with no hit (sideways), so they are unknown
    assert bool(free[6:28, 32].all()) and not bool(free[:6, 32].any())
    # pixel centre 6.5 px from the hit at 6.0 (a 0.5 px gap): free with no margin, not at 0.6 m
    assert bool(free[6, 32]) and not bool(seen_free(image(WALL), RES, margin_m=0.6)[0, 6, 32])
    # behind the sensor there is nothing: unknown
    assert not bool(free[40:, 32].any())


def test_an_obstacle_leaves_no_gap_between_sectors() -> None:
    # a single-pixel post shadows the wall behind it at every sector count
    for sectors in (90, 360, 1440):
        free = seen_free(image(WALL, (20, 21, 31, 32)), RES, sectors=sectors)[0]
        assert not bool(free[8:20, 31].any()), sectors


def test_twin_free_space_is_its_own_sensors_warped() -> None:
    twin = image(WALL)
    pose = np.eye(4)[None]
    same = twin_seen_free(twin, pose, pose, RES)
    assert torch.equal(same, seen_free(twin, RES))
    # the twin's sensor 3 m (5 px) behind the live one: in the live frame what it saw lies
    # 5 rows nearer the live sensor (live row i shows twin row i - 5)
    back = pose.copy()
    back[0, 0, 3] = -3.0
    moved = twin_seen_free(twin, back, pose, RES)[0]
    own = seen_free(twin, RES)[0]
    assert own.any() and torch.equal(moved[7:, 20:44], own[2 : N - 5, 20:44])


def test_bad_inputs_are_clear_errors() -> None:
    with pytest.raises(ValueError, match=r"\[B, C, H, W\]"):
        seen_free(torch.zeros(4, 4), RES)
    with pytest.raises(ValueError, match="sectors >= 4"):
        seen_free(image(), RES, sectors=2)
    with pytest.raises(ValueError, match="twins"):
        removed_evidence(image(), image(), RES)
    with pytest.raises(ValueError, match=r"\[B, K, H, W\]"):
        added_evidence(image(), torch.zeros(1, N, N, dtype=torch.bool))


boxes = st.lists(
    st.tuples(st.integers(0, N - 1), st.integers(1, 6), st.integers(0, N - 1), st.integers(1, 6)),
    max_size=6,
)


def _image(spec: list[tuple[int, int, int, int]]) -> torch.Tensor:
    return image(*[(r, r + h, c, c + w) for r, h, c, w in spec])


@settings(max_examples=25, deadline=None)
@given(boxes, st.floats(0.0, 3.0), st.floats(0.0, 3.0))
def test_seen_free_is_never_occupied_and_shrinks_with_the_margin(
    spec: list[tuple[int, int, int, int]], a: float, b: float
) -> None:
    img = _image(spec)
    small, large = sorted((a, b))
    free_small = seen_free(img, RES, margin_m=small)
    free_large = seen_free(img, RES, margin_m=large)
    assert not bool((free_small & (img.amax(1) > 0)).any())
    assert not bool((free_large & ~free_small).any())  # flags are monotone in the margin


@settings(max_examples=25, deadline=None)
@given(boxes)
def test_free_space_ends_before_what_the_sensor_hit(spec: list[tuple[int, int, int, int]]) -> None:
    img = _image(spec)
    free = seen_free(img, RES)[0]
    if not (img > 0).any():
        assert not bool(free.any())  # nothing hit: nothing known
        return
    centre = torch.arange(N) + 0.5 - N / 2
    rng = torch.hypot(centre[:, None], centre[None, :])
    assert not bool((free & (rng >= rng[img[0, 0] > 0].max())).any())


def test_the_evidence_kinds_add_the_seen_through_map() -> None:
    from diagnosis.change.fusion import FusionConfig
    from diagnosis.evidence.registry import EvidenceConfig, EvidenceInputs, gather_evidence
    from tests.diagnosis.fakes import StaticFractionLocalizer

    live, twin = image(WALL), image(WALL, BOX)
    windows = torch.tensor([[[0, 0, N, N], [10, 26, 20, 36]]])
    x = EvidenceInputs(
        StaticFractionLocalizer(shape=(1, N, N)), live, torch.zeros(1, dtype=torch.long),
        windows, "keep", twin[:, None], RES,
    )  # fmt: skip
    plain = gather_evidence(x, EvidenceConfig(twins=1, seen_through=0.0), FusionConfig())
    fused = gather_evidence(
        x, EvidenceConfig(twins=1, seen_through=4.0, seen_reach_m=0.0), FusionConfig()
    )
    assert torch.allclose(fused.maps, plain.maps + 4.0 * removed(live, twin))
    assert bool(fused.values[0, 1] > plain.values[0, 1])  # the window over the box


def test_the_evidence_kinds_add_the_added_side_from_the_twins_free_space() -> None:
    from diagnosis.change.fusion import FusionConfig
    from diagnosis.evidence.registry import EvidenceConfig, EvidenceInputs, gather_evidence
    from tests.diagnosis.fakes import StaticFractionLocalizer

    live, twin = image(WALL, BOX), image(WALL)
    windows = torch.tensor([[[0, 0, N, N], [10, 26, 20, 36]]])
    seen = seen_free(twin, RES)[:, None]  # the twin's sensor saw the wall through the box
    blocked = seen_free(image(WALL, NEAR), RES)[:, None]  # its view of the box was blocked
    loc = StaticFractionLocalizer(shape=(1, N, N))

    def run(free: torch.Tensor | None, weight: float) -> torch.Tensor:
        x = EvidenceInputs(
            loc, live, torch.zeros(1, dtype=torch.long), windows, "keep", twin[:, None], RES,
            twin_free=free,
        )  # fmt: skip
        cfg = EvidenceConfig(twins=1, seen_through=0.0, seen_added=weight)
        return gather_evidence(x, cfg, FusionConfig()).maps[0]

    plain = run(None, 0.0)
    added = run(seen, 2.0) - plain
    assert torch.allclose(added[BOX_CELLS], torch.full((3, 4), 2.0))
    assert torch.isclose(added.sum(), torch.tensor(24.0))  # the box's 12 pixels, weight 2
    assert torch.equal(run(blocked, 2.0), plain)  # what the twin did not see is not flagged
    with pytest.raises(ValueError, match="twin_free"):  # weight set, no free space carried
        run(None, 1.0)
    with pytest.raises(ValueError, match="does not match"):
        run(seen[:, :, :8], 1.0)


def test_an_added_weight_is_refused_as_unread_by_other_kinds() -> None:
    from diagnosis.change.dsl import DSLConfig
    from diagnosis.change.dsl import unused_settings as dsl_unused
    from diagnosis.change.wfm import WFMConfig, unused_settings
    from diagnosis.evidence.registry import EvidenceConfig

    assert EvidenceConfig().seen_added == 0.0  # off by default
    for kind in ("failure", "twin-failure", "twin-answers"):
        other = EvidenceConfig(kind=kind)
        assert "evidence.seen_added" in unused_settings(WFMConfig(evidence=other))
        assert "evidence.seen_added" in dsl_unused(DSLConfig(evidence=other))
    for kind in ("twin-features", "learned"):
        mine = EvidenceConfig(kind=kind, seen_added=1.0)
        assert "evidence.seen_added" not in unused_settings(WFMConfig(evidence=mine))
        assert "evidence.seen_added" not in dsl_unused(DSLConfig(evidence=mine))


def test_seen_through_finds_removed_objects_on_the_tiny_world(tiny_stacks: Path) -> None:
    """The default evidence through an untrained network, alone and with the seen-through map:
    removed-object cell AP above the feature evidence alone and above random."""
    from diagnosis.change.detect import LiveConfig, live_indices
    from diagnosis.change.fusion import FusionConfig
    from diagnosis.change.wfm import WFMConfig, wfm_windows
    from diagnosis.evidence.registry import EvidenceConfig, EvidenceInputs, gather_evidence
    from diagnosis.evidence.twin import stack_twins
    from diagnosis.evidence.visibility import stack_twins_free
    from diagnosis.localizer.classifier import ClassifierConfig, ClassifierLocalizer, build_model
    from diagnosis.score.scoring import truths_for
    from toolkit.image.preprocess import open_stacks
    from toolkit.score.metrics import cell_level

    stacks = open_stacks(tiny_stacks)
    map_s = stacks.map_session
    live_s = next(s for s in sorted(stacks.stacks) if s != map_s)
    live = stacks.stacks[live_s]
    ids = live_indices(live, LiveConfig(every=4, max_images=8))
    truths = truths_for(stacks, map_s, live_s, ids, "exact", progress=False)
    images = torch.from_numpy(live.float_images(ids))
    twins = stack_twins(images, live.poses[ids], stacks.stacks[map_s], 5)
    torch.manual_seed(0)
    net = build_model(ClassifierConfig(), images.shape[1], len(stacks.places))
    loc = ClassifierLocalizer(net, stacks.places, tuple(images.shape[1:]))
    h, w = images.shape[-2:]
    x = EvidenceInputs(
        loc, images, torch.as_tensor(live.places[ids]), wfm_windows(WFMConfig(), ids, h, w),
        "keep", twins.views, live.bev.resolution_m,
    )  # fmt: skip
    add = added_evidence(images, stack_twins_free(twins, stacks.stacks[map_s], live.poses[ids]))
    carried = stack_twins(images, live.poses[ids], stacks.stacks[map_s], 5, free=True)
    assert carried.free is not None and twins.free is None  # ray cast only when asked
    assert torch.equal(carried.views, twins.views)
    assert torch.equal(added_evidence(images, carried.free), add)
    maps = {
        weight: gather_evidence(
            x, EvidenceConfig(seen_through=weight, seen_reach_m=40.0), FusionConfig()
        ).maps
        for weight in (0.0, 4.0)
    }
    scores = {
        w: cell_level(m.numpy(), truths, cells="occupied", side="removed") for w, m in maps.items()
    }
    assert scores[4.0].images_scored >= 3
    assert scores[4.0].mean_ap > 1.5 * scores[0.0].mean_ap
    assert scores[4.0].mean_ap > 3 * scores[4.0].mean_positive_rate
    # the added side, wired: live-occupied pixels the twins' own sensors saw free, carried by
    # stack_twins(free=True) into EvidenceInputs.twin_free; exactly the library functions' fusion
    x.twin_free = carried.free
    wired = gather_evidence(
        x, EvidenceConfig(seen_through=4.0, seen_reach_m=40.0, seen_added=1.0), FusionConfig()
    ).maps
    assert torch.allclose(wired, maps[4.0] + add, atol=1e-6)
    alone = cell_level(maps[4.0].numpy(), truths, cells="occupied", side="added")
    fused = cell_level(wired.numpy(), truths, cells="occupied", side="added")
    assert fused.mean_ap > alone.mean_ap > fused.mean_positive_rate
    # nearby live scans' free space (live_views): refused without it; it only adds evidence
    from diagnosis.evidence.visibility import live_seen_free

    more = EvidenceConfig(seen_through=4.0, seen_reach_m=40.0, live_views=4)
    with pytest.raises(ValueError, match="live_free"):
        gather_evidence(x, more, FusionConfig())
    x.live_free = live_seen_free(live, ids, 4, 40.0)
    wider = gather_evidence(x, more, FusionConfig()).maps
    assert bool((wider >= maps[4.0] - 1e-6).all()) and bool((wider > maps[4.0] + 1e-3).any())
    assert torch.equal(gather_evidence(x, EvidenceConfig(seen_through=4.0, seen_reach_m=40.0),
                                       FusionConfig()).maps, maps[4.0])  # fmt: skip


def test_a_reach_without_a_seen_through_weight_is_refused_as_unread() -> None:
    from diagnosis.change.dsl import DSLConfig
    from diagnosis.change.dsl import unused_settings as dsl_unused
    from diagnosis.change.wfm import WFMConfig, unused_settings
    from diagnosis.evidence.registry import EvidenceConfig

    off = EvidenceConfig(seen_through=0.0)
    assert "evidence.seen_reach_m" in unused_settings(WFMConfig(evidence=off))
    assert "evidence.seen_reach_m" in dsl_unused(DSLConfig(evidence=off))
    assert EvidenceConfig().seen_through == 4.0 and EvidenceConfig().seen_reach_m == 40.0
    on = EvidenceConfig(seen_through=4.0, seen_reach_m=40.0)
    assert not {"evidence.seen_through", "evidence.seen_reach_m"} & set(
        unused_settings(WFMConfig(evidence=on))
    )
    failure = unused_settings(WFMConfig(evidence=EvidenceConfig(kind="failure")))
    assert {"evidence.seen_through", "evidence.seen_reach_m"} <= set(failure)


def _scan_stack(tmp_path: Path, scans: list[tuple[float, torch.Tensor]]):
    """A live stack of ``(x [m], image [1, 1, N, N])`` scans, the sensor moved along x."""
    from tests.synthetic import write_stack
    from toolkit.image.bev import BEVConfig

    poses = np.repeat(np.eye(4)[None], len(scans), axis=0)
    poses[:, 0, 3] = [x for x, _ in scans]
    images = (torch.cat([im for _, im in scans]) * 255).round().numpy().astype(np.uint8)
    n = len(scans)
    return write_stack(
        tmp_path / "live", images, poses, np.zeros(n, np.int64), np.zeros(n, np.int64),
        bev=BEVConfig(size=N, resolution_m=RES),
    )  # fmt: skip


def test_a_box_hidden_from_one_scan_is_seen_through_from_the_next(tmp_path: Path) -> None:
    from diagnosis.evidence.visibility import live_seen_free

    here = image(WALL, NEAR, (20, 22, 40, 42))  # NEAR hides BOX's place; a post at (20, 40)
    # 6 m (10 px) on, the wall is 10 rows nearer and NEAR behind the sensor: BOX's place in
    # view and free; the post is gone (it moved): still not free where this scan saw it
    ahead = image((14, 16, 16, 48), (34, 36, 26, 38))
    close = image((6, 8, 16, 48))  # 1.2 m on: nearer than the 3 m spacing, never read
    twin = image(WALL, BOX)
    alone = _scan_stack(tmp_path / "a", [(0.0, here), (1.2, close)])
    both = _scan_stack(tmp_path / "b", [(0.0, here), (1.2, close), (6.0, ahead)])
    own = seen_free(here, RES)
    assert torch.equal(live_seen_free(both, np.array([0]), 0), own)  # no scan but its own
    assert torch.equal(live_seen_free(alone, np.array([0]), 4), own)  # the close one skipped
    free = live_seen_free(both, np.array([0]), 4)
    assert bool((free & own).eq(own).all())  # only more free space
    assert bool(free[0][BOX_CELLS].all()) and not own[0][BOX_CELLS].any()
    assert not free[0, 20:22, 40:42].any()  # what this scan saw occupied stays not free
    assert removed_evidence(here, twin[:, None], RES).sum() == 0
    flags = removed_evidence(here, twin[:, None], RES, free=free)[0]
    assert bool((flags[BOX_CELLS] == 1).all()) and flags.sum() == 12
    with pytest.raises(ValueError, match="live free space"):
        removed_evidence(here, twin[:, None], RES, free=free[0])


def test_live_views_need_the_live_free_space_and_a_seen_through_weight() -> None:
    from diagnosis.change.wfm import WFMConfig, unused_settings
    from diagnosis.evidence.registry import EvidenceConfig

    off = EvidenceConfig(seen_through=0.0, live_views=4)
    assert "evidence.live_views" in unused_settings(WFMConfig(evidence=off))
    assert "evidence.live_views" not in unused_settings(
        WFMConfig(evidence=EvidenceConfig(live_views=4))
    )
    assert EvidenceConfig().live_views == 0  # opt-in
