from __future__ import annotations

import numpy as np
import pytest
import torch

from diagnosis.evidence.engine import localize, run_queries
from diagnosis.localizer.protocol import entropy, place_columns, rank_of
from tests.diagnosis.fakes import StaticFractionLocalizer, scene
from toolkit.image.masks import evidence_masks, random_windows, window_masks


class TestHelpers:
    def test_rank_counts_strictly_better_places(self) -> None:
        probs = torch.tensor([[0.5, 0.3, 0.2], [0.2, 0.4, 0.4], [1 / 3, 1 / 3, 1 / 3]])
        # row 0: place 1 is second; row 1: place 2 ties with 1 -> both rank 1; row 2: flat.
        assert rank_of(probs, torch.tensor([1, 2, 0])).tolist() == [2, 1, 1]

    def test_entropy_known_values(self) -> None:
        # A flat PDV over 4 places has entropy ln 4; a one-hot PDV has 0.
        e = entropy(torch.tensor([[0.25] * 4, [1.0, 0, 0, 0]]))
        assert torch.allclose(e, torch.tensor([float(np.log(4.0)), 0.0]), atol=1e-6)

    def test_unknown_place_is_an_error(self) -> None:
        with pytest.raises(ValueError, match=r"place id\(s\) \[7\] unknown to the localizer"):
            place_columns(np.array([0, 3, 5]), np.array([3, 7]))
        assert place_columns(np.array([0, 3, 5]), np.array([5, 0])).tolist() == [2, 0]


class TestRunQueries:
    def naive(self, loc, images, targets, windows, mode):
        """One localizer call per query, masks built one by one."""
        ranks = []
        for b in range(len(images)):
            for win in windows[b]:
                keep = evidence_masks(window_masks(win[None], *images.shape[2:]), mode)[0]
                pdv = loc.predict(images[b : b + 1] * keep)
                ranks.append(int(rank_of(pdv, torch.tensor([targets[b]]))[0]))
        return np.array(ranks).reshape(len(images), -1)

    @pytest.mark.parametrize("mode", ["keep", "erase"])
    @pytest.mark.parametrize("chunk", [1, 5, 1000])
    def test_matches_one_by_one_queries(self, mode: str, chunk: int) -> None:
        loc = StaticFractionLocalizer()
        images = torch.cat([scene(), scene(changed=(8, 8, 8, 8))])
        gen = torch.Generator().manual_seed(0)
        windows = torch.stack([random_windows(7, 16, 16, 6, gen) for _ in range(2)])
        out = run_queries(loc, images, np.zeros(2, int), windows, mode, chunk_size=chunk)
        assert out.ranks.shape == (2, 7)
        expected = self.naive(loc, images, np.zeros(2, int), windows, mode)
        assert np.array_equal(out.ranks.numpy(), expected)
        assert loc.calls == -(-14 // chunk) + 2 * 7  # engine chunks + the naive calls

    def test_known_answer_for_a_window_on_the_change(self) -> None:
        # Keep-window exactly on the changed 6x6 block: no static pixel -> p0 = 0 while the
        # three other places get 1/3 each, so place 0 ranks 4th.
        # Window on pure static structure: p0 = 1, rank 1, entropy 0.
        loc = StaticFractionLocalizer()
        windows = torch.tensor([[2, 2, 6, 6], [10, 10, 4, 4]])
        out = run_queries(loc, scene(), np.array([0]), windows, "keep")
        assert out.ranks.tolist() == [[4, 1]]
        assert out.target_prob[0].tolist() == [0.0, 1.0]
        assert out.entropy[0, 1] == 0.0

    def test_errors(self) -> None:
        loc = StaticFractionLocalizer()
        with pytest.raises(ValueError, match=r"expected images \[B, 1, 16, 16\]"):
            run_queries(
                loc, torch.zeros(1, 1, 8, 8), [0], torch.zeros(1, 4, dtype=torch.long), "keep"
            )
        with pytest.raises(ValueError, match="unknown mask mode"):
            run_queries(loc, scene(), [0], torch.zeros(1, 4, dtype=torch.long), "blur")  # type: ignore[arg-type]
        with pytest.raises(ValueError, match="unknown to the localizer"):
            run_queries(loc, scene(), [9], torch.zeros(1, 4, dtype=torch.long), "keep")


def test_localize_accuracy() -> None:
    loc = StaticFractionLocalizer()
    # A fully changed image ranks place 0 last-equal (p0 = 0): top-1 fails, top-5 holds.
    images = torch.cat([scene(changed=(0, 0, 0, 0)), scene(changed=(0, 0, 16, 16))])
    out = localize(loc, images, np.zeros(2, int))
    assert out == {"top1": 0.5, "top5": 1.0, "n": 2.0}


def test_keep_pdv_returns_the_whole_answers() -> None:
    loc = StaticFractionLocalizer()
    windows = torch.tensor([[2, 2, 6, 6], [10, 10, 4, 4]])
    out = run_queries(loc, scene(), np.array([0]), windows, "keep", keep_pdv=True, chunk_size=1)
    assert out.pdv is not None and out.pdv.shape == (1, 2, 4)
    # the window on the change: p0 = 0, the rest 1/3 each; on static structure: one-hot
    torch.testing.assert_close(out.pdv[0, 0], torch.tensor([0.0, 1 / 3, 1 / 3, 1 / 3]))
    torch.testing.assert_close(out.pdv[0, 1], torch.tensor([1.0, 0.0, 0.0, 0.0]))
    assert run_queries(loc, scene(), np.array([0]), windows, "keep").pdv is None
    both = type(out).concat([out, out.select(slice(0, 1))])
    assert both.pdv is not None and both.pdv.shape == (2, 2, 4)
