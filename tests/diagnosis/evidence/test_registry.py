from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from diagnosis.change.fusion import mean_fusion, region_means
from diagnosis.evidence.registry import EVIDENCE, EvidenceConfig, feature_distance, js_divergence
from toolkit.image.masks import evidence_masks, window_masks


class TestJS:
    def test_known_values(self) -> None:
        p = torch.tensor([[1.0, 0.0], [0.5, 0.5]])
        q = torch.tensor([[0.0, 1.0], [0.5, 0.5]])
        # disjoint one-hot answers: ln 2; identical answers: 0
        torch.testing.assert_close(js_divergence(p, q), torch.tensor([np.log(2.0), 0.0]).float())

    @settings(max_examples=40, deadline=None)
    @given(
        st.lists(st.floats(0.01, 1), min_size=3, max_size=3),
        st.lists(st.floats(0.01, 1), min_size=3, max_size=3),
    )
    def test_symmetric_bounded(self, a: list[float], b: list[float]) -> None:
        p = torch.tensor(a, dtype=torch.float64)
        q = torch.tensor(b, dtype=torch.float64)
        p, q = p / p.sum(), q / q.sum()
        d = float(js_divergence(p, q))
        assert d == pytest.approx(float(js_divergence(q, p)), abs=1e-12)
        assert -1e-12 <= d <= np.log(2.0) + 1e-12


class TestFeatureDistance:
    def test_opposite_and_equal_vectors(self) -> None:
        a = torch.zeros(1, 2, 1, 2)
        a[0, 0] = 1.0
        b = a.clone()
        b[0, :, 0, 1] = torch.tensor([-1.0, 0.0])
        d = feature_distance(a, b)
        torch.testing.assert_close(d, torch.tensor([[[0.0, 4.0]]]))  # |u - (-u)|^2 = 4

    def test_tolerance_forgives_a_one_cell_shift_only(self) -> None:
        a = torch.zeros(1, 2, 5, 5)
        a[:, 1] = 1.0  # "empty" everywhere
        a[0, :, 2, 2] = torch.tensor([1.0, 0.0])  # an object at (2, 2)
        b = torch.roll(a, 1, dims=3)  # the same object one cell over
        assert feature_distance(a, b, 0).max() == pytest.approx(2.0)
        assert feature_distance(a, b, 1).max() == pytest.approx(0.0)
        far = torch.roll(a, 2, dims=3)
        assert feature_distance(a, far, 1).max() == pytest.approx(2.0)

    @settings(max_examples=25, deadline=None)
    @given(st.integers(0, 2), st.integers(0, 10_000))
    def test_symmetric_nonnegative_zero_on_self(self, tol: int, seed: int) -> None:
        g = torch.Generator().manual_seed(seed)
        a, b = torch.randn(2, 3, 4, 4, generator=g), torch.randn(2, 3, 4, 4, generator=g)
        d = feature_distance(a, b, tol)
        torch.testing.assert_close(d, feature_distance(b, a, tol))
        assert (d >= -1e-6).all() and (d <= 4 + 1e-5).all()
        assert feature_distance(a, a, tol).abs().max() < 1e-5


class TestRegionMeans:
    @settings(max_examples=30, deadline=None)
    @given(st.integers(0, 10_000), st.sampled_from(["keep", "erase"]))
    def test_matches_masked_means(self, seed: int, mode: str) -> None:
        rng = np.random.default_rng(seed)
        maps = torch.from_numpy(rng.random((2, 7, 9)))
        tops, lefts = rng.integers(0, 6, (2, 3)), rng.integers(0, 8, (2, 3))
        hs, ws = rng.integers(1, 7 - tops + 1), rng.integers(1, 9 - lefts + 1)
        windows = torch.from_numpy(np.stack([tops, lefts, hs, ws], -1))
        got = region_means(maps, windows, mode)  # type: ignore[arg-type]
        for b in range(2):
            region = evidence_masks(window_masks(windows[b], 7, 9), mode)  # type: ignore[arg-type]
            want = [float(maps[b][r].mean()) if r.any() else 0.0 for r in region]
            np.testing.assert_allclose(got[b].numpy(), want, rtol=1e-5, atol=1e-6)

    def test_mean_fusion_known_answer(self) -> None:
        windows = torch.tensor([[[0, 0, 2, 2], [1, 1, 2, 2]]])
        values = torch.tensor([[1.0, 3.0]])
        m = mean_fusion(windows, values, torch.ones_like(values), "keep", 3, 3)
        assert m[0, 0, 0] == 1.0 and m[0, 1, 1] == 2.0 and m[0, 2, 2] == 3.0 and m[0, 0, 2] == 0.0


def test_registry_and_config() -> None:
    assert set(EVIDENCE) == {"failure", "twin-failure", "twin-answers", "twin-features", "learned"}
    assert EvidenceConfig().kind in EVIDENCE and EvidenceConfig().needs_twin
    assert not EvidenceConfig(kind="failure").needs_twin
    with pytest.raises(ValueError, match=">= 0"):
        EvidenceConfig(tolerance_m=-1)


def test_twin_features_region_occupied_ignores_empty_pixels() -> None:
    from diagnosis.change.fusion import FusionConfig
    from diagnosis.evidence.registry import EvidenceInputs, gather_evidence
    from tests.diagnosis.fakes import StaticFractionLocalizer, scene

    live = scene(changed=(0, 0, 4, 4))
    live[..., 8:, :] = 0.0  # the bottom half is empty in both images
    twin = scene(changed=(0, 0, 0, 0))
    twin[..., 8:, :] = 0.0
    windows = torch.tensor([[[0, 0, 16, 16]]])
    x = EvidenceInputs(
        StaticFractionLocalizer(), live, torch.zeros(1, dtype=torch.long), windows, "keep", twin
    )
    whole = gather_evidence(x, EvidenceConfig(tolerance_m=0, twins=1, region="all"), FusionConfig())
    occ = gather_evidence(x, EvidenceConfig(tolerance_m=0, twins=1), FusionConfig())
    # the same map; over occupied pixels only, the mean doubles (half the window is empty)
    torch.testing.assert_close(whole.maps, occ.maps)
    torch.testing.assert_close(occ.values, 2 * whole.values, rtol=1e-5, atol=1e-6)


def test_twin_features_forgive_what_any_view_of_the_map_shows() -> None:
    from diagnosis.change.fusion import FusionConfig
    from diagnosis.evidence.registry import EvidenceInputs, gather_evidence
    from tests.diagnosis.fakes import CHANGED, StaticFractionLocalizer, scene

    live = scene(changed=(0, 0, 0, 0))
    live[..., 2:5, 2:5] = CHANGED  # in the live image ...
    first = scene(changed=(0, 0, 0, 0))  # ... missing from the nearest view of the map,
    second = live.clone()  # ... present in the second: a viewpoint effect, not a change
    views = torch.stack([first, second], dim=1)
    x = EvidenceInputs(StaticFractionLocalizer(), live, torch.zeros(1, dtype=torch.long),
                       torch.tensor([[[0, 0, 16, 16]]]), "keep", views)  # fmt: skip
    one = gather_evidence(x, EvidenceConfig(tolerance_m=0, twins=1), FusionConfig())
    both = gather_evidence(x, EvidenceConfig(tolerance_m=0, twins=2), FusionConfig())
    assert one.maps[0, 3, 3] > 0 and float(both.maps.abs().max()) == 0.0
    with pytest.raises(ValueError, match="3 twins, 2 given"):
        gather_evidence(x, EvidenceConfig(twins=3), FusionConfig())
