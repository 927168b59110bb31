from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from diagnosis.change.fusion import FusionConfig, coverage_sums, fuse, query_values, window_sums
from diagnosis.evidence.engine import QueryResults
from toolkit.image.masks import evidence_masks, window_masks

H = W = 12


@st.composite
def query_sets(draw):
    m = draw(st.integers(1, 6))
    windows = []
    for _ in range(m):
        h, w = draw(st.integers(1, H)), draw(st.integers(1, W))
        windows.append([draw(st.integers(0, H - h)), draw(st.integers(0, W - w)), h, w])
    ranks = draw(st.lists(st.integers(1, 9), min_size=m, max_size=m))
    probs = draw(st.lists(st.floats(0.01, 1.0), min_size=m, max_size=m))
    ents = draw(st.lists(st.floats(0.0, 2.0), min_size=m, max_size=m))
    mode = draw(st.sampled_from(["keep", "erase"]))
    return QueryResults(
        torch.tensor([ranks]),
        torch.tensor([ents], dtype=torch.float32),
        torch.tensor([probs], dtype=torch.float32),
        torch.tensor([windows]),
        mode,
    )


def naive_fuse(results: QueryResults, config: FusionConfig) -> np.ndarray:
    """Per pixel, the definition: fuse the queries whose evidence region covers it."""
    ev = evidence_masks(window_masks(results.windows[0], H, W), results.mode).numpy()
    out = np.zeros((H, W))
    for i in range(H):
        for j in range(W):
            vals = []
            for q in range(results.windows.shape[1]):
                if not ev[q, i, j]:
                    continue
                e = float(results.entropy[0, q])
                if config.entropy_policy == "ignore" and e > config.entropy_threshold:
                    continue
                bonus = config.entropy_policy == "bonus" and e > config.entropy_threshold
                if config.evidence == "rank":
                    vals.append(float(results.ranks[0, q]) + bonus)
                else:
                    vals.append(-np.log(float(results.target_prob[0, q])) + bonus)
            if not vals:
                out[i, j] = 1.0 if config.evidence == "rank" else 0.0
            elif config.evidence == "continuous":
                out[i, j] = np.mean(vals)
            elif config.rank_fusion == "mean":
                out[i, j] = 1.0 / np.mean([1.0 / v for v in vals])
            else:
                out[i, j] = 1.0 / np.sum([1.0 / v for v in vals])
    return out


CONFIGS = [
    FusionConfig(evidence=e, rank_fusion=f, entropy_policy=p)
    for e in ("rank", "continuous")
    for f in ("mean", "sum")
    for p in ("bonus", "ignore", "none")
    if not (e == "continuous" and f == "sum")
]


@settings(max_examples=60, deadline=None)
@given(query_sets(), st.sampled_from(CONFIGS))
def test_fuse_matches_the_per_pixel_definition(results: QueryResults, config: FusionConfig) -> None:
    fused = fuse(results, H, W, config)[0].numpy()
    assert np.allclose(fused, naive_fuse(results, config), rtol=1e-5, atol=1e-5)


@settings(max_examples=40, deadline=None)
@given(query_sets())
def test_window_sums_equal_mask_sums(results: QueryResults) -> None:
    amounts = results.target_prob
    masks = window_masks(results.windows[0], H, W).double()
    expected = (amounts[0, :, None, None].double() * masks).sum(0)
    assert torch.allclose(window_sums(results.windows, amounts, H, W)[0], expected)
    ev = evidence_masks(window_masks(results.windows[0], H, W), results.mode).double()
    cover = coverage_sums(results.windows, amounts, results.mode, H, W)[0]
    assert torch.allclose(cover, (amounts[0, :, None, None].double() * ev).sum(0))


def test_known_example() -> None:
    # Two keep windows overlapping on one pixel column: ranks 1 and 3.
    # Overlap: 1 / mean(1/1, 1/3) = 1 / (2/3) = 1.5; left only: 1; right only: 3.
    results = QueryResults(
        torch.tensor([[1, 3]]),
        torch.zeros(1, 2),
        torch.tensor([[0.9, 0.1]]),
        torch.tensor([[[0, 0, 1, 2], [0, 1, 1, 2]]]),
        "keep",
    )
    fused = fuse(results, 1, 4, FusionConfig(evidence="rank", entropy_policy="none"))
    assert fused[0, 0].tolist() == [1.0, 1.5, 3.0, 1.0]  # last pixel uncovered: prior 1


def test_bonus_makes_uncertain_queries_count_as_failures() -> None:
    results = QueryResults(
        torch.tensor([[1, 1]]),
        torch.tensor([[0.2, 1.5]]),
        torch.tensor([[0.9, 0.9]]),
        torch.zeros(1, 2, 4, dtype=torch.long),
        "keep",
    )
    value, weight = query_values(results, FusionConfig(evidence="rank", entropy_policy="bonus"))
    assert value.tolist() == [[1.0, 2.0]] and weight.tolist() == [[1.0, 1.0]]
    _, weight = query_values(results, FusionConfig(entropy_policy="ignore"))
    assert weight.tolist() == [[1.0, 0.0]]


def test_inactive_queries_are_left_out() -> None:
    results = QueryResults(
        torch.tensor([[5, 1]]),
        torch.zeros(1, 2),
        torch.ones(1, 2),
        torch.tensor([[[0, 0, 2, 2], [0, 0, 2, 2]]]),
        "keep",
    )
    cfg = FusionConfig(evidence="rank", entropy_policy="none")
    both = fuse(results, 2, 2, cfg)
    only_second = fuse(results, 2, 2, cfg, active=torch.tensor([[False, True]]))
    assert both[0, 0, 0] == pytest.approx(1 / ((1 / 5 + 1) / 2))
    assert only_second[0, 0, 0] == 1.0
