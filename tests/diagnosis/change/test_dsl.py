from __future__ import annotations

import numpy as np
import pytest
import torch

from diagnosis.change.dsl import STRATEGIES, DSLConfig, DSLState, run_dsl
from tests.diagnosis.fakes import StaticFractionLocalizer, scene
from toolkit.core.errors import ConfigError
from toolkit.image.masks import roi_layout


def test_roi_layout_is_the_documented_24() -> None:
    rois = roi_layout(16, 16)
    assert rois.shape == (24, 4)
    assert rois[:16, 2:].unique().tolist() == [4]  # 4 x 4 tiles of 4 px
    assert rois[16:, 2:].unique().tolist() == [8]  # half-size windows
    assert [8 - 4, 8 - 4] not in rois[16:, :2].tolist()  # the centred one is left out


@pytest.fixture
def images() -> torch.Tensor:
    # Image 0 is fully static; image 1 has a changed block in its top-left quadrant.
    return torch.cat([scene(changed=(0, 0, 0, 0)), scene(changed=(0, 0, 8, 8))])


@pytest.mark.parametrize("name", sorted(STRATEGIES))
def test_every_strategy_runs_within_budget(name: str, images: torch.Tensor) -> None:
    result = run_dsl(StaticFractionLocalizer(), images, np.zeros(2, int), DSLConfig(name, 0.25))
    expected = 48 if name == "FULL" else 12  # 25% of 2 x 24 candidates
    assert result.n_queries == expected == int(result.active.sum())
    assert len({tuple(q) for q in result.order.tolist()}) == expected  # no repeats
    assert result.maps.shape == (2, 16, 16)


def test_full_maps_find_the_changed_quadrant(images: torch.Tensor) -> None:
    result = run_dsl(StaticFractionLocalizer(), images, np.zeros(2, int), DSLConfig("FULL"))
    m = result.maps[1]
    assert m[:8, :8].mean() > m[8:, 8:].mean()
    assert torch.all(result.maps[0] == result.maps[0].min())  # nothing changed in image 0


def test_chain_keeps_to_an_image_while_queries_succeed() -> None:
    state = DSLState(np.zeros((3, 24), bool), np.zeros((24, 2)), np.random.default_rng(0))
    state.images, state.rois, state.ranks, state.followed = [2], [5], [3], [False]
    state.visited[2, 5] = True
    for name in ("RANK>1", "RANK>1 CHAIN", "RANK>1 CHAIN SPATIAL"):
        image, roi, followed = STRATEGIES[name](state)  # type: ignore[misc]
        assert image == 2 and roi != 5 and followed
    # RANK>1 follows once only: after a follow-up, it draws at random again.
    state.followed = [True]
    draws = {STRATEGIES["RANK>1"](state)[2] for _ in range(20)}  # type: ignore[misc]
    assert draws == {False}


def test_spatial_picks_the_nearest_unvisited_roi() -> None:
    rois = roi_layout(16, 16).double()
    centers = (rois[:, :2] + rois[:, 2:] / 2).numpy()
    state = DSLState(np.zeros((1, 24), bool), centers, np.random.default_rng(0))
    state.images, state.rois, state.ranks, state.followed = [0], [0], [2], [False]
    state.visited[0, 0] = True
    # Tile 0 is centred at (2, 2); tiles 1 and 4 are 4 px away, the half-size window 16
    # (top-left quadrant, centre (4, 4)) only sqrt(8) = 2.8 px: it comes next.
    assert STRATEGIES["RANK>1 CHAIN SPATIAL"](state)[1] == 16  # type: ignore[misc]
    state.visited[0, 16] = True
    assert STRATEGIES["RANK>1 CHAIN SPATIAL"](state)[1] in (1, 4)  # type: ignore[misc]


def test_rank_above_average() -> None:
    state = DSLState(np.zeros((1, 24), bool), np.zeros((24, 2)), np.random.default_rng(0))
    state.ranks = [1, 1, 2]
    assert state.success("avg") and state.success("1")
    state.ranks = [3, 3, 2]
    assert not state.success("avg") and state.success("1")


def test_errors(images: torch.Tensor) -> None:
    with pytest.raises(
        ValueError, match=r"DSLConfig.strategy must be one of FULL, .* \(got 'BEST'\)"
    ):
        DSLConfig("BEST")
    with pytest.raises(
        ValueError, match=r"DSLConfig.query_fraction must be a number in \(0, 1\] \(got 0.0\)"
    ):
        DSLConfig(query_fraction=0.0)
    with pytest.raises(ValueError, match="no query at all"):
        run_dsl(
            StaticFractionLocalizer(), images[:1], [0], DSLConfig("RANDOM", query_fraction=0.01)
        )


def test_a_budget_of_no_query_is_a_user_error(images: torch.Tensor) -> None:
    """Regression: ``detect --method dsl --budget 0.001`` died with a ValueError traceback."""
    with pytest.raises(ConfigError, match=r"DSL query fraction 0.01 of 1 images x 24 .* is 0.042"):
        run_dsl(
            StaticFractionLocalizer(), images[:1], [0], DSLConfig("RANDOM", query_fraction=0.01)
        )


@pytest.mark.parametrize("name", ["RANDOM", "RANK>1", "RANK>AVG", "RANK>1 CHAIN SPATIAL"])
def test_replayed_answers_give_the_live_result(name: str, images: torch.Tensor) -> None:
    loc = StaticFractionLocalizer()
    full = run_dsl(loc, images, np.zeros(2, int), DSLConfig("FULL")).queries
    live = run_dsl(loc, images, np.zeros(2, int), DSLConfig(name, 0.3, seed=4))
    replay = run_dsl(loc, images, np.zeros(2, int), DSLConfig(name, 0.3, seed=4), answers=full)
    assert np.array_equal(live.order, replay.order)
    assert torch.equal(live.maps, replay.maps)


@pytest.mark.parametrize("kind", ["twin-answers", "twin-features"])
def test_twin_evidence_finds_the_changed_quadrant(kind: str, images: torch.Tensor) -> None:
    from diagnosis.evidence.registry import EvidenceConfig

    twins = torch.cat([scene(changed=(0, 0, 0, 0))] * 2)  # the map: nothing changed
    cfg = DSLConfig("FULL", evidence=EvidenceConfig(kind=kind, tolerance_m=0, twins=1))
    result = run_dsl(StaticFractionLocalizer(), images, np.zeros(2, int), cfg, twins=twins)
    m = result.maps[1]
    assert m[:8, :8].mean() > 0 and float(m[8:, 8:].max()) == 0.0
    assert float(result.maps[0].abs().max()) == 0.0  # image 0 equals its twin
    assert result.calls_per_candidate == (2 if kind == "twin-answers" else 0)


def test_twin_answers_replay_equals_live(images: torch.Tensor) -> None:
    from diagnosis.evidence.registry import EvidenceConfig

    loc = StaticFractionLocalizer()
    twins = torch.cat([scene(changed=(0, 0, 0, 0))] * 2)
    ev = EvidenceConfig(kind="twin-answers")
    chain = DSLConfig("RANK>1 CHAIN", 0.3, seed=2, evidence=ev)
    live = run_dsl(loc, images, np.zeros(2, int), chain, twins=twins)
    full = run_dsl(loc, images, np.zeros(2, int), DSLConfig("FULL", evidence=ev), twins=twins)
    assert full.values is not None
    from diagnosis.evidence.registry import EvidenceInputs, ask
    from toolkit.image.masks import roi_layout

    x = EvidenceInputs(
        loc,
        images,
        torch.zeros(2, dtype=torch.long),
        roi_layout(16, 16)[None].expand(2, -1, -1),
        "keep",
        twins,
    )
    answers = {"live": ask(x), "twin": ask(x, "twin")}
    replay = run_dsl(loc, images, np.zeros(2, int), chain, answers=answers, twins=twins)
    assert np.array_equal(live.order, replay.order)
    torch.testing.assert_close(live.maps, replay.maps)
