"""Occlusion heatmap of the descriptor (seed 002, Fig. 6)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from retrieval.descriptor import DescriptorConfig, build_descriptor
from retrieval.occlusion import (
    OcclusionConfig,
    occluder_offsets,
    occlusion_heatmap,
    occlusion_map,
    plot_occlusion,
)


class CornerProbe(nn.Module):
    """A 'descriptor' that only sees the top-left 8 x 8 pixels: Z = normalize([sum, 1])."""

    def embed(self, x: torch.Tensor) -> torch.Tensor:
        s = x[:, :, :8, :8].sum(dim=(1, 2, 3))
        return torch.nn.functional.normalize(torch.stack([s, torch.ones_like(s)], 1), dim=1)


def test_offsets_cover_the_border() -> None:
    np.testing.assert_array_equal(occluder_offsets(32, 16, 8), [0, 8, 16])
    np.testing.assert_array_equal(occluder_offsets(36, 16, 8), [0, 8, 16, 20])  # flush end
    np.testing.assert_array_equal(occluder_offsets(8, 16, 8), [0])


def test_heatmap_lights_up_what_the_descriptor_sees() -> None:
    # Image of ones; the probe reads only the top-left 8 x 8. Occluder 8 px, stride 8: only
    # the position at (0, 0) blanks that corner: Z goes from normalize([64, 1]) to [0, 1],
    # so the shift there is 1 - 1/sqrt(64^2 + 1) and 0 at every other position.
    image = torch.ones(1, 32, 32)
    result = occlusion_map(CornerProbe(), image, OcclusionConfig(patch_px=8, stride_px=8))
    expected = 1 - 1 / np.sqrt(64**2 + 1)
    assert result.coarse.shape == (4, 4)
    assert result.coarse[0, 0] == pytest.approx(expected, rel=1e-5)
    assert np.count_nonzero(result.coarse) == 1
    assert result.heatmap.shape == (32, 32) and result.heatmap.dtype == np.float32
    assert result.heatmap[:8, :8] == pytest.approx(expected, rel=1e-5)
    assert result.heatmap[8:, :].max() == 0 and result.heatmap[:, 8:].max() == 0


def test_overlapping_positions_average_and_l2_metric() -> None:
    # 16 px image, 8 px occluder, stride 4: offsets 0, 4, 8. Position (t, l) blanks
    # (8 - t)(8 - l) of the corner's 64 pixels for t, l in {0, 4} (sums 0, 32, 32, 48 left)
    # and none at offset 8. Pixel (5, 5) is covered by the four positions with t, l in
    # {0, 4}: its heat is their mean. For unit vectors |a - b| = sqrt(2 (1 - cos)) >= 1 - cos.
    image = torch.ones(1, 16, 16)
    cos = occlusion_map(CornerProbe(), image, OcclusionConfig(8, 4, metric="cosine"))
    l2 = occlusion_map(CornerProbe(), image, OcclusionConfig(8, 4, metric="l2"))
    assert cos.coarse.shape == (3, 3)
    assert cos.heatmap[5, 5] == pytest.approx(cos.coarse[:2, :2].mean(), rel=1e-5)
    assert bool((l2.coarse >= cos.coarse).all()) and l2.coarse[0, 0] > cos.coarse[0, 0]


def test_real_descriptor_chunked_equals_unchunked(tmp_path: Path) -> None:
    torch.manual_seed(0)
    g = build_descriptor(DescriptorConfig(width=8, dim=16), 1)
    image = torch.rand(1, 40, 48)
    a = occlusion_heatmap(g, image, OcclusionConfig(stride_px=8, batch_size=3))
    b = occlusion_heatmap(g, image, OcclusionConfig(stride_px=8, batch_size=64))
    assert a.shape == (40, 48) and bool((a >= 0).all()) and a.max() > 0
    np.testing.assert_allclose(a, b, atol=1e-6)
    assert g.training  # the caller's mode is restored

    fig = plot_occlusion(image, a, title="occlusion")
    out = tmp_path / "occlusion.png"
    fig.savefig(out)
    assert out.exists() and out.stat().st_size > 1000


def test_bad_inputs() -> None:
    with pytest.raises(ValueError, match=r"expected one image \[C, H, W\]"):
        occlusion_map(CornerProbe(), torch.ones(1, 1, 8, 8))
    with pytest.raises(ValueError, match="differ in size"):
        plot_occlusion(np.zeros((8, 8)), np.zeros((4, 4)))
    with pytest.raises(ValueError, match="patch_px, stride_px and batch_size"):
        OcclusionConfig(patch_px=0)
