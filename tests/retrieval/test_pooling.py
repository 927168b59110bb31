"""Pooling heads: GeM's known value, the rings of a feature map, ring GeM's turn invariance."""

from __future__ import annotations

import pytest
import torch

from retrieval.pooling import GeM, RingGeM, ring_index


def test_rings_of_a_4x4_map_by_hand() -> None:
    # cell centres lie 0.71 (the 4 inner cells), 1.58 (the 8 edge cells) and 2.12 (corners,
    # outside the inscribed circle of radius 2) cells from the centre
    ring = ring_index(4, 4, 2)
    assert ring.tolist() == [[-1, 1, 1, -1], [1, 0, 0, 1], [1, 0, 0, 1], [-1, 1, 1, -1]]
    assert (ring_index(4, 4, 1) == torch.where(ring >= 0, 0, -1)).all()
    with pytest.raises(ValueError, match="fewer than 3 rings"):
        ring_index(4, 4, 3)


def test_ring_gem_is_turn_invariant_and_keeps_distance() -> None:
    x = torch.rand(2, 5, 8, 8)
    pool = RingGeM(rings=3)
    out = pool(x)
    assert out.shape == (2, 15)
    torch.testing.assert_close(pool(torch.rot90(x, 1, dims=(2, 3))), out)  # a 90 deg turn
    torch.testing.assert_close(pool(torch.flip(x, dims=(2, 3))), out)  # 180 deg
    # one ring, p = 1: the mean of the cells inside the circle
    one = RingGeM(rings=1, p=1.0)(x)
    inside = ring_index(8, 8, 1) >= 0
    torch.testing.assert_close(one, x[:, :, inside].mean(dim=2))
    # the same features near or far from the centre pool differently (GeM cannot tell)
    near, far = torch.zeros(1, 1, 4, 4), torch.zeros(1, 1, 4, 4)
    near[0, 0, 1, 1], far[0, 0, 0, 1] = 1.0, 1.0
    assert not torch.allclose(pool_two(near), pool_two(far))
    with torch.no_grad():
        assert float(GeM(1.0)(near)) == pytest.approx(float(GeM(1.0)(far)))


def pool_two(x: torch.Tensor) -> torch.Tensor:
    return RingGeM(rings=2, p=1.0)(x)
